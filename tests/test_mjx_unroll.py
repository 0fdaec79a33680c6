"""envs/mjx_unroll.py: both forms of the factorisations (element-wise up to ``max_size``,
column-oriented above) against numpy/scipy, control flow is rewritten through, no LAPACK call
is left at any size, and an MJX step is unchanged."""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from mujoco import mjx

import envs
from envs.mjx_unroll import unroll_small_ops
from tests.mjx_probe import FAST_COMPILE, primitive_names


def _primitives(fn, *args):
    return primitive_names(jax.make_jaxpr(fn)(*args))


def _spd(rng, batch, n):
    a = rng.standard_normal((batch, n, n))
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n)


# max_size 16 takes the element-wise form for these sizes, max_size 0 the column form.
@pytest.mark.parametrize("max_size", [16, 0])
@pytest.mark.parametrize("n", [1, 4, 9])
def test_cholesky_matches_numpy(n, max_size):
    a = _spd(np.random.default_rng(n), 6, n)
    fn = unroll_small_ops(jnp.linalg.cholesky, max_size=max_size)
    assert "cholesky" not in _primitives(fn, a[0].astype(np.float32))
    got = jax.jit(jax.vmap(fn))(jnp.asarray(a, jnp.float32))
    np.testing.assert_allclose(got, np.linalg.cholesky(a), rtol=2e-5, atol=2e-5)
    assert np.all(np.triu(np.asarray(got), 1) == 0)


@pytest.mark.parametrize("max_size", [16, 0])
def test_cholesky_of_an_indefinite_matrix_is_nan_like_lapack(max_size):
    a = jnp.array([[1.0, 2.0], [2.0, 1.0]])
    assert np.isnan(np.asarray(jnp.linalg.cholesky(a))).any()
    assert np.isnan(np.asarray(unroll_small_ops(jnp.linalg.cholesky, max_size=max_size)(a))).any()


@pytest.mark.parametrize("max_size", [16, 0])
def test_cholesky_reads_only_the_lower_triangle_like_lapack(max_size):
    a = _spd(np.random.default_rng(3), 1, 5)[0]
    junk = np.tril(a) + np.triu(np.full((5, 5), 7.0), 1)
    chol = functools.partial(jax.lax.linalg.cholesky, symmetrize_input=False)  # the bare primitive
    got = unroll_small_ops(chol, max_size=max_size)(jnp.asarray(junk, jnp.float32))
    np.testing.assert_allclose(got, np.linalg.cholesky(a), rtol=2e-5, atol=2e-5)


@pytest.mark.parametrize("max_size", [16, 0])
@pytest.mark.parametrize("left,lower,trans,unit", list(itertools.product([True, False], repeat=4)))
def test_triangular_solve_matches_scipy(left, lower, trans, unit, max_size):
    rng = np.random.default_rng(0)
    n, k = 7, 3
    a = rng.standard_normal((n, n)) + 4 * np.eye(n)
    a = np.tril(a) if lower else np.triu(a)
    # LAPACK reads only the named triangle: junk in the other one must not matter.
    a_in = a + (np.triu(np.full((n, n), 5.0), 1) if lower else np.tril(np.full((n, n), 5.0), -1))
    b = rng.standard_normal((n, k) if left else (k, n))

    def solve(a, b):
        return jax.lax.linalg.triangular_solve(a, b, left_side=left, lower=lower, transpose_a=trans,
                                               unit_diagonal=unit)

    fn = unroll_small_ops(solve, max_size=max_size)
    assert "triangular_solve" not in _primitives(fn, a_in.astype(np.float32), b.astype(np.float32))
    got = np.asarray(jax.jit(fn)(jnp.asarray(a_in, jnp.float32), jnp.asarray(b, jnp.float32)))
    a_eff = a.copy()
    if unit:
        np.fill_diagonal(a_eff, 1.0)
    op = a_eff.T if trans else a_eff
    want = np.linalg.solve(op, b) if left else np.linalg.solve(op.T, b.T).T  # X op(A) = B
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    if left:  # and against scipy's LAPACK wrapper directly
        ref = scipy.linalg.solve_triangular(a, b, lower=lower, trans=int(trans), unit_diagonal=unit)
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)


def test_rewrites_inside_control_flow_and_keeps_values():
    def fn(a, x):
        def body(c, _):
            l = jnp.linalg.cholesky(a + c * jnp.eye(3))
            y = jax.scipy.linalg.cho_solve((l, True), x)
            return c + 1.0, y

        c, ys = jax.lax.scan(body, 0.0, None, length=3)
        w = jax.lax.while_loop(lambda v: v[0] < 3, lambda v: (v[0] + 1, jax.scipy.linalg.solve_triangular(
            jnp.linalg.cholesky(a), v[1], lower=True) + 1.0), (0, x))[1]
        z = jax.lax.cond(c > 2.0, lambda: jnp.linalg.cholesky(a)[0], lambda: x)
        return ys, w, z

    a = jnp.asarray(_spd(np.random.default_rng(1), 1, 3)[0], jnp.float32)
    x = jnp.arange(3.0)
    fast = unroll_small_ops(fn)
    assert not {"cholesky", "triangular_solve"} & _primitives(fast, a, x)
    for got, want in zip(jax.jit(fast)(a, x), fn(a, x)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_no_lapack_call_is_left_at_any_size():
    # jaxlib's batched LAPACK kernels wait on XLA's intra-op pool from inside a pool thread;
    # with a device per core that deadlocked the MP-Humanoid rollout at N = 256.
    a = jnp.eye(30)
    fn = lambda a: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), jnp.ones(30))
    assert {"cholesky", "triangular_solve"} <= _primitives(fn, a)
    for max_size in (4, 16, 30):
        assert not {"cholesky", "triangular_solve"} & _primitives(unroll_small_ops(fn, max_size=max_size), a)


def test_a_literal_output_comes_back_as_a_jax_array():
    # MJX's Data carries constant leaves (contact geom ids); as jaxpr literals they came back
    # as numpy, and MJX's own indexing with a tracer then failed.
    fn = lambda x: (x + 1.0, jnp.asarray(np.full((2,), -1, np.int32)))
    index = lambda f: jax.jit(lambda x: f(x)[1][(x[0] > 0).astype(jnp.int32)])(jnp.ones(3))
    assert int(index(fn)) == -1
    assert int(index(unroll_small_ops(fn))) == -1


def test_mjx_step_is_unchanged_to_float32_rounding():
    # MP-Hopper: floor contacts, so the constraint solver factorises at every step, and the
    # cheapest such MJX step to trace (MP-HalfCheetah's test took 85 s of one core, mostly
    # tracing). The states are built without a jitted reset (one MJX trace fewer): mjx.step
    # runs the forward pass itself.
    env = envs.make("mp_hopper", backend="mjx")
    noise = np.random.default_rng(0).uniform(-0.1, 0.1, (4, env.mj_model.nq)).astype(np.float32)
    one = mjx.make_data(env.mjx_model)
    data = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (4,) + x.shape), one).replace(
        qpos=jnp.asarray(env.init_qpos + noise), ctrl=jnp.full((4, env.action_size), 0.7))
    step = functools.partial(mjx.step, env.mjx_model)
    fast = unroll_small_ops(step)

    def run(f):
        """Ten vmapped steps: the end state, and the primitives of the one trace."""
        traced = jax.jit(lambda d: jax.lax.scan(lambda d, _: (jax.vmap(f)(d), None), d, None, length=10)[0]).trace(data)
        return traced.lower().compile(compiler_options=FAST_COMPILE)(data), primitive_names(traced.jaxpr)  # a tolerance check

    (a, plain), (b, rewritten) = run(step), run(fast)
    assert {"cholesky", "triangular_solve"} <= plain  # MJX's own step factorises: the rewrite has work to do
    assert not {"cholesky", "triangular_solve"} & rewritten
    np.testing.assert_allclose(b.qpos, a.qpos, atol=1e-5)
    np.testing.assert_allclose(b.qvel, a.qvel, atol=1e-3)


# Every MJX env's reset and step call no LAPACK kernel either: tests/test_mujoco_envs.py checks
# the jaxpr its rollouts compile (test_mjx_rollout_calls_no_lapack_kernel).
