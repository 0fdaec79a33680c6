"""Re-express MJX's dense factorisations as element-wise code for XLA:CPU.

Under ``vmap`` over a population, XLA:CPU runs MJX's per-member ``cholesky`` and
``triangular_solve`` (the Newton solver's Hessian, the mass matrix) as jaxlib's batched LAPACK
kernels: one LAPACK call per member, each wrapped in layout transposes. For the small, static
sizes of the MP-MuJoCo models the same arithmetic written as element-wise operations over the
batch is much cheaper (docs/performance.md: 1.23x on the whole MP-HalfCheetah rollout at
N = 256). The LAPACK kernels also split the batch over XLA's intra-op thread pool and wait for
it from inside a pool thread: with one device per core that deadlocked the MP-Humanoid
rollout at N = 256 (on 1 device too), so no LAPACK call is left at any size.

``unroll_small_ops(fn)`` traces ``fn`` to a jaxpr and evaluates it again with these two
primitives replaced (the "custom jaxpr interpreter" pattern of the JAX documentation):

* up to ``max_size``: the Cholesky–Banachiewicz recurrence and forward/backward substitution,
  one expression per element (fastest, but the code grows as ``n³``);
* above it (the humanoid, nv = 27): right-looking Cholesky and column-oriented substitution,
  one vectorised update per column (the code grows as ``n``).

Both give NaN where the matrix is not positive definite, as LAPACK's result is unusable there
too. Higher-order primitives (``jit``, ``scan``, ``while``, ``cond``, custom-derivative calls)
are re-expressed with the matching ``lax`` control flow around rewritten bodies; every other
primitive is bound unchanged. It is meant for forward simulation: custom derivative rules are
inlined away. Rewriting ``dot_general`` and ``cumsum`` the same way was measured as well and
gained nothing. The arithmetic is the same up to summation order, so results agree with the
original to float32 rounding (``tests/test_mjx_unroll.py``).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

DEFAULT_MAX_SIZE = 16  # element-wise for every MP-MuJoCo model but the humanoid (nv = 27: compiles 2.4x slower)


def unroll_small_ops(fn: Callable, max_size: int = DEFAULT_MAX_SIZE) -> Callable:
    """``fn`` with its factorisations re-expressed without LAPACK (same signature).

    Args:
        fn: a function of array pytrees, traceable by ``jax.make_jaxpr``.
        max_size: matrices up to ``max_size × max_size`` are unrolled element by element
            (that code grows as ``n³``); larger ones get the column-oriented forms.

    Returns:
        A function with ``fn``'s signature and values (to float32 rounding). It retraces ``fn``
        at each call, so call it inside ``jit`` (it works under ``vmap``, ``scan`` etc.).
    """

    def wrapped(*args):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        outs = _Interpreter(max_size).closed(closed, jax.tree_util.tree_leaves(args))
        # An output that is a jaxpr constant or literal comes back as numpy; ``fn`` gave a jax array.
        outs = [jnp.asarray(o) if isinstance(o, np.ndarray) else o for o in outs]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)

    return wrapped


class _Interpreter:
    def __init__(self, max_size: int):
        self.max_size = max_size

    def eval(self, jaxpr, consts, args):
        env = {}

        def read(v):
            return v.val if isinstance(v, jcore.Literal) else env[v]

        env.update(zip(jaxpr.constvars, consts))
        env.update(zip(jaxpr.invars, args))
        for eqn in jaxpr.eqns:
            invals = [read(v) for v in eqn.invars]
            rule = getattr(self, "rule_" + eqn.primitive.name.replace("-", "_"), None)
            # Primitives without a rule (also ones with sub-jaxprs that are not bodies, such as
            # scatter's combiner) are bound unchanged.
            outs = rule(eqn, *invals) if rule is not None else eqn.primitive.bind(*invals, **eqn.params)
            if not eqn.primitive.multiple_results:
                outs = [outs]
            env.update(zip(eqn.outvars, outs))
        return [read(v) for v in jaxpr.outvars]

    def closed(self, cj, args):
        if isinstance(cj, jcore.ClosedJaxpr):
            return self.eval(cj.jaxpr, cj.consts, list(args))
        return self.eval(cj, [], list(args))

    # ---- control flow and calls: rewrite the bodies -----------------------------------------
    def rule_pjit(self, eqn, *args):
        return self.closed(eqn.params["jaxpr"], args)

    rule_jit = rule_remat = rule_checkpoint = rule_pjit

    def rule_closed_call(self, eqn, *args):
        return self.closed(eqn.params["call_jaxpr"], args)

    rule_core_call = rule_custom_jvp_call = rule_closed_call

    def rule_custom_vjp_call(self, eqn, *args):
        return self.closed(eqn.params.get("call_jaxpr", eqn.params.get("fun_jaxpr")), args)

    rule_custom_vjp_call_jaxpr = rule_custom_vjp_call

    def rule_scan(self, eqn, *args):
        p = eqn.params
        nc, ncar = p["num_consts"], p["num_carry"]
        consts, init, xs = args[:nc], args[nc:nc + ncar], args[nc + ncar:]

        def body(carry, x):
            out = self.closed(p["jaxpr"], (*consts, *carry, *x))
            return out[:ncar], out[ncar:]

        carry, ys = lax.scan(body, list(init), list(xs), length=p["length"], reverse=p["reverse"],
                             unroll=p["unroll"])
        return [*carry, *ys]

    def rule_while(self, eqn, *args):
        p = eqn.params
        cn, bn = p["cond_nconsts"], p["body_nconsts"]
        cconsts, bconsts, init = args[:cn], args[cn:cn + bn], args[cn + bn:]
        return lax.while_loop(lambda c: self.closed(p["cond_jaxpr"], (*cconsts, *c))[0],
                              lambda c: self.closed(p["body_jaxpr"], (*bconsts, *c)), list(init))

    def rule_cond(self, eqn, index, *ops):
        branches = [functools.partial(lambda b, *a: self.closed(b, a), b) for b in eqn.params["branches"]]
        return lax.switch(index, branches, *ops)

    # ---- the factorisations -----------------------------------------------------------------
    def rule_cholesky(self, eqn, a):
        small = a.shape[-1] <= self.max_size
        return _cholesky_elementwise(a) if small else _cholesky_columns(a)

    def rule_triangular_solve(self, eqn, a, b):
        p = eqn.params
        if jnp.iscomplexobj(a):
            return eqn.primitive.bind(a, b, **p)
        solve = _solve_left_elementwise if a.shape[-1] <= self.max_size else _solve_left_columns
        if not p["left_side"]:  # X op(A) = B  <=>  op(A)^T X^T = B^T
            x = solve(a, jnp.swapaxes(b, -1, -2), p["lower"], not p["transpose_a"], p["unit_diagonal"])
            return jnp.swapaxes(x, -1, -2)
        return solve(a, b, p["lower"], p["transpose_a"], p["unit_diagonal"])


def _cholesky_elementwise(a):
    """Lower Cholesky factor of ``a`` (..., n, n): the Cholesky–Banachiewicz recurrence, one
    expression per element (fastest for small ``n``; the code grows as ``n³``)."""
    n = a.shape[-1]
    L = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = a[..., i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = jnp.sqrt(s) if i == j else s / L[j][j]
    zero = jnp.zeros(a.shape[:-2], a.dtype)
    rows = [jnp.stack([L[i][j] if j <= i else zero for j in range(n)], axis=-1) for i in range(n)]
    return jnp.stack(rows, axis=-2)


def _cholesky_columns(a):
    """Lower Cholesky factor of ``a`` (..., n, n), right-looking: one rank-1 update per column.

    Each step works on whole ``(..., n, n)`` arrays, so the code grows as ``n`` (not ``n³``)
    and XLA emits a few fused loops per column. Only the lower triangle of ``a`` is read, and
    the upper triangle of the result is unspecified, as with LAPACK (``lax.linalg.cholesky``
    zeroes it after the primitive). A non-positive pivot gives NaN from that column on
    (LAPACK's result is unusable there too).
    """
    n = a.shape[-1]
    cols = []
    for k in range(n):
        c = a[..., :, k] / jnp.sqrt(a[..., k, k])[..., None]  # (..., n)
        cols.append(c)
        if k + 1 < n:
            a = a - c[..., :, None] * c[..., None, :]
    return jnp.stack(cols, axis=-1)


def _solve_left_elementwise(a, b, lower: bool, transpose: bool, unit: bool):
    """Solve ``op(A) X = B`` for triangular ``A`` (..., n, n) and ``B`` (..., n, k)."""
    n = a.shape[-1]
    at = (lambda i, j: a[..., j, i]) if transpose else (lambda i, j: a[..., i, j])
    forward = lower != transpose  # op(A) is lower triangular
    x = [None] * n
    for i in range(n) if forward else range(n - 1, -1, -1):
        s = b[..., i, :]
        for j in range(i) if forward else range(i + 1, n):
            s = s - at(i, j)[..., None] * x[j]
        x[i] = s if unit else s / at(i, i)[..., None]
    return jnp.stack(x, axis=-2)


def _solve_left_columns(a, b, lower: bool, transpose: bool, unit: bool):
    """Solve ``op(A) X = B`` for triangular ``A`` (..., n, n) and ``B`` (..., n, k).

    Column-oriented substitution: once ``x_i`` is known, its contribution is removed from all
    rows of ``B`` in one vectorised update. Only the triangle named by ``lower`` is read, as
    LAPACK does: the other triangle only changes rows that are already solved.
    """
    n = a.shape[-1]
    u = jnp.swapaxes(a, -1, -2) if transpose else a
    forward = lower != transpose  # op(A) is lower triangular
    x = [None] * n
    for i in range(n) if forward else range(n - 1, -1, -1):
        xi = b[..., i, :] if unit else b[..., i, :] / u[..., i, i][..., None]  # (..., k)
        x[i] = xi
        b = b - u[..., :, i, None] * xi[..., None, :]
    return jnp.stack(x, axis=-2)
