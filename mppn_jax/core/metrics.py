"""Front-quality metrics: hypervolume, sparsity, MPHV / MPSP, adjusted Jain index.

Paper: §5.1 eq. 9-10 (hypervolume of a party front ``L_k`` above the party's reference point),
eq. 11 (MPHV), eq. 12 (sparsity SP), eq. 13 (MPSP); App. D.4 eq. 38-40 (scale-adjusted Jain
fairness index, here generalised to K parties). Compute cost as FLOPs (App. D.7) is ``mppn_jax.core.flops``.
docs/method.md §7 is the project's reading.

Conventions (docs/method.md §1): every objective is **maximised** and metrics work on normalised
objectives ``g = (f - low) / (high - low)``, so the HV reference point is the origin. Raw-unit HV
is the normalised HV times ``prod(high - low)`` over the party's objectives (:func:`raw_hv_scale`).

All array functions are pure JAX with fixed shapes: variable-size sets are a ``(n, m)`` array
plus an ``(n,)`` bool mask, so they jit once per shape and run inside the generation step.
Rows that are masked out **or contain a non-finite value** (NaN / ±inf) are ignored; ``jnp.where``
is applied before any arithmetic, so NaN in an ignored row never reaches the result. The
engine is expected to mask invalid rows itself; the non-finite guard is a second line of defence.
Only :func:`raw_hv_scale` is a host (numpy) helper.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.core import sorting
from mppn_jax.core.numerics import ordered_sum

__all__ = [
    "hypervolume",
    "sparsity",
    "front_metrics",
    "mphv",
    "mpsp",
    "adjusted_jain",
    "raw_hv_scale",
]


def _as_float(x: Any) -> jax.Array:
    """``x`` as a JAX floating array (integers/bools go to the default float dtype)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _valid_rows(points: jax.Array, mask: jax.Array | None) -> jax.Array:
    """Rows that are selected by ``mask`` and finite in every coordinate."""
    valid = jnp.all(jnp.isfinite(points), axis=-1)  # (n,)
    if mask is not None:
        valid = valid & jnp.asarray(mask, dtype=bool)
    return valid


def _hv_rec(p: jax.Array, m: jax.Array) -> jax.Array:
    """Exact HV of the masked rows of ``p`` (all entries finite and >= 0) w.r.t. the origin.

    Slicing along the last coordinate: with the rows sorted so that
    ``z_(1) >= ... >= z_(n) >= z_(n+1) = 0``, the set of rows whose last coordinate is ``>= t``
    for ``t`` in ``(z_(j+1), z_(j)]`` is exactly the first ``j`` sorted rows, so

        HV_d = sum_j (z_(j) - z_(j+1)) * HV_{d-1}(first j rows, last coordinate dropped).

    The sort uses the coordinate values only (never the mask): masked-out rows merely add
    breakpoints where the slice volume does not change, which keeps the formula exact and lets
    every ``argsort`` stay outside the ``vmap`` over ``j`` (unbatched). Base cases: ``d = 1`` is
    a max; ``d = 2`` is the sweep ``sum_j (y_(j) - y_(j+1)) * cummax_j(x)``. Cost:
    ``O(n^(d-1))`` elementwise work plus ``d - 1`` sorts of ``n`` values.

    Args:
        p: ``(n, d)`` non-negative finite coordinates.
        m: ``(n,)`` bool, rows that count.

    Returns:
        Scalar HV in ``p.dtype``.
    """
    n, d = p.shape
    zero = jnp.zeros((), p.dtype)
    if d == 1:
        return jnp.max(jnp.where(m, p[:, 0], zero))
    order = jnp.argsort(-p[:, -1])  # (n,) descending in the last coordinate
    ps = p[order]  # (n, d)
    ms = m[order]  # (n,)
    z = ps[:, -1]  # (n,)
    heights = z - jnp.concatenate([z[1:], jnp.zeros((1,), p.dtype)])  # (n,) >= 0
    if d == 2:
        x = jnp.where(ms, ps[:, 0], zero)  # (n,)
        return ordered_sum(heights * jax.lax.cummax(x, axis=0))
    idx = jnp.arange(n)
    prefix = (idx[None, :] <= idx[:, None]) & ms[None, :]  # (n, n): [j, i] row i in slice j
    rest = ps[:, :-1]  # (n, d-1), closed over -> the inner sort is not batched
    slices = jax.vmap(lambda mk: _hv_rec(rest, mk))(prefix)  # (n,)
    return ordered_sum(heights * slices)


def hypervolume(points: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Exact hypervolume (eq. 9-10) of the masked points w.r.t. the reference point 0.

    The Lebesgue measure of ``{w : 0 <= w <= p for some selected row p}`` (maximisation,
    normalised objectives). Coordinates are clipped with ``max(p, 0)``, so a point that is
    not strictly better than the reference in every objective adds nothing. Dominated and
    duplicate points do not change the value. Exact in any static dimension ``d >= 1`` by
    recursive slicing (see :func:`_hv_rec`); with ``n`` points the work is ``O(n^(d-1))``
    (plus sorts): cheap for ``n`` in the hundreds at ``d = 3``, ``n ~ 64`` at ``d = 4``.

    NaN / inf handling: a row with any non-finite coordinate is treated as masked out (it
    contributes nothing and cannot poison the result). Works in float32 and, with
    ``jax_enable_x64``, float64 (the input dtype is kept; integer input becomes float).

    Args:
        points: ``(n, d)`` normalised objective vectors (maximised).
        mask: optional ``(n,)`` bool; ``False`` rows are ignored. ``None`` = all rows.

    Returns:
        Scalar hypervolume, dtype of ``points``.
    """
    points = _as_float(points)
    if points.ndim != 2:
        raise ValueError(f"points must be (n, d), got shape {points.shape}")
    n, d = points.shape
    if n == 0 or d == 0:
        return jnp.zeros((), points.dtype)
    valid = _valid_rows(points, mask)  # (n,)
    p = jnp.where(valid[:, None], jnp.maximum(points, 0), 0).astype(points.dtype)  # (n, d)
    return _hv_rec(p, valid)


def sparsity(points: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Sparsity SP (eq. 12) of the masked rows; lower is more evenly spread.

    ``SP = 1/(|L| - 1) * sum_objectives sum_j (z_(j) - z_(j+1))^2`` with each objective sorted
    independently over the ``|L|`` selected rows; ``SP = 0`` when ``|L| < 2``. Fixed shape:
    unselected entries of a column are replaced by that column's largest selected value before
    the sort, so they land at the end and add zero-length gaps. Rows that are masked out or have
    a non-finite coordinate are not selected. No de-duplication here: a repeated point counts
    towards ``|L|`` (see :func:`front_metrics` for set semantics).

    Args:
        points: ``(n, m)`` objective vectors.
        mask: optional ``(n,)`` bool; ``None`` = all rows.

    Returns:
        Scalar SP, dtype of ``points``.
    """
    points = _as_float(points)
    n, _ = points.shape
    if n == 0:
        return jnp.zeros((), points.dtype)
    valid = _valid_rows(points, mask)  # (n,)
    count = jnp.sum(valid)  # ()
    col_max = jnp.max(jnp.where(valid[:, None], points, -jnp.inf), axis=0)  # (m,)
    fill = jnp.where(count > 0, col_max, 0).astype(points.dtype)  # (m,)
    v = jnp.sort(jnp.where(valid[:, None], points, fill[None, :]), axis=0)  # (n, m)
    total = ordered_sum(ordered_sum(jnp.diff(v, axis=0) ** 2))  # ()
    denom = jnp.maximum(count - 1, 1).astype(points.dtype)
    return jnp.where(count >= 2, total / denom, jnp.zeros((), points.dtype))


def mphv(hvs: jax.Array, weights: jax.Array) -> jax.Array:
    """Multi-party hypervolume (eq. 11): ``sum_k w_k * HV(L_k)`` of ``(K,)`` HVs and weights
    (the run's weights are ``1 - eps_init`` by default)."""
    return ordered_sum(_as_float(weights) * _as_float(hvs))


def mpsp(sps: jax.Array, weights: jax.Array) -> jax.Array:
    """Multi-party sparsity (eq. 13): ``sum_k w_k * SP(L_k)``, as :func:`mphv` weighs HVs."""
    return mphv(sps, weights)


def front_metrics(
    g: jax.Array,
    mask: jax.Array | None,
    partition: Sequence[Sequence[int]],
    weights: jax.Array,
    raw_scale: jax.Array | None = None,
    dedup: bool = True,
    duplicate_tol: float = sorting.DUPLICATE_TOL,
) -> dict[str, jax.Array]:
    """Per-party HV and SP of a reported front, and their weighted sums MPHV / MPSP.

    For each party ``k``: ``L_k`` = the party-k non-dominated subset of the selected rows in
    party k's (normalised) objectives (:func:`mppn_jax.core.sorting.nondominated`); then
    ``hv_k = hypervolume(L_k)`` and ``sp_k = sparsity(L_k)``. Filtering matters for SP only
    (HV ignores dominated points anyway). Rows non-finite in party k's columns are ignored
    for party k.

    ``dedup`` (default ``True``): ``L_k`` is a *set* (eq. 12's ``M`` counts solutions of the
    front), so rows whose party-k vector repeats an earlier member of ``L_k`` (within
    ``duplicate_tol``, by default the engine's :data:`mppn_jax.core.sorting.DUPLICATE_TOL`) are
    dropped before SP. Without it, ``c`` copies of a point add ``c - 1`` zero gaps and shrink SP
    by the larger ``|L| - 1``. HV is unaffected.

    Args:
        g: ``(n, M)`` normalised objectives (maximised, reference 0).
        mask: ``(n,)`` bool, rows of the reported front; ``None`` = all rows.
        partition: static objective indices per party, e.g. ``((0, 1), (2, 3))``.
        weights: ``(K,)`` party weights (the run's default is ``1 - eps_init``).
        raw_scale: optional ``(K,)`` factor multiplying each ``hv_k`` before aggregation, e.g.
            :func:`raw_hv_scale` to report HV in raw units (normalised HV x prod(high - low)).
            SP is always in normalised units.
        dedup: drop repeated vectors from ``L_k`` (see above).
        duplicate_tol: per-objective tolerance of "repeated" (normalised units); pass the run's
            ``Config.duplicate_tol`` so the metrics and the engine agree on what a copy is.

    Returns:
        ``{"hv": (K,), "sp": (K,), "mphv": (), "mpsp": (), "front_size": (K,) int32}``;
        ``hv`` (and ``mphv``) are scaled by ``raw_scale`` when given.
    """
    g = _as_float(g)
    n = g.shape[0]
    if mask is None:
        mask = jnp.ones((n,), bool)
    mask = jnp.asarray(mask, dtype=bool)
    hvs, sps, sizes = [], [], []
    for party in partition:
        cols = sorting.party_columns(g, party)  # (n, m_k)
        valid = mask & jnp.all(jnp.isfinite(cols), axis=-1)  # (n,)
        cols = jnp.where(valid[:, None], cols, 0)  # no NaN reaches the comparisons
        front = sorting.nondominated(cols, valid)  # (n,)
        if dedup:
            front = front & ~sorting.duplicates(cols, front, duplicate_tol)
        hvs.append(hypervolume(cols, front))
        sps.append(sparsity(cols, front))
        sizes.append(jnp.sum(front).astype(jnp.int32))
    hv = jnp.stack(hvs)  # (K,)
    sp = jnp.stack(sps)  # (K,)
    if raw_scale is not None:
        hv = hv * jnp.asarray(raw_scale, hv.dtype)
    return {
        "hv": hv,
        "sp": sp,
        "mphv": mphv(hv, weights),
        "mpsp": mpsp(sp, weights),
        "front_size": jnp.stack(sizes),
    }


def adjusted_jain(hvs: jax.Array, alpha: float | jax.Array) -> jax.Array:
    """Scale-adjusted Jain fairness index (App. D.4 eq. 38-40), generalised to K parties.

    ``J_classic = (sum_k hv_k)^2 / (K * sum_k hv_k^2)`` (0 when every hv is 0),
    ``S = sum_k hv_k / (sum_k hv_k + alpha)`` and ``J_adj = J_classic * S``. For K = 2 this
    is exactly eq. 38-40. ``alpha > 0`` sets the HV scale at which fairness starts to count.

    Args:
        hvs: ``(K,)`` non-negative per-party hypervolumes.
        alpha: threshold ``alpha > 0`` (scalar).

    Returns:
        Scalar in ``[0, 1)``.
    """
    hvs = _as_float(hvs)
    k = hvs.shape[0]
    s = ordered_sum(hvs)
    sq = ordered_sum(hvs**2)
    j_classic = jnp.where(sq > 0, s**2 / (k * jnp.where(sq > 0, sq, 1)), 0)
    den = s + jnp.asarray(alpha, hvs.dtype)
    scale = jnp.where(den > 0, s / jnp.where(den > 0, den, 1), 0)
    return (j_classic * scale).astype(hvs.dtype)


def raw_hv_scale(
    low: Sequence[float], high: Sequence[float], partition: Sequence[Sequence[int]]
) -> np.ndarray:
    """Per-party factor turning normalised HV into raw units: ``prod_{i in party} (high_i - low_i)``.

    Host (numpy) helper; pass the result as ``raw_scale`` to :func:`front_metrics`.

    Args:
        low: ``(M,)`` per-objective reference values.
        high: ``(M,)`` per-objective good values.
        partition: objective indices per party.

    Returns:
        ``(K,)`` float64 numpy array.
    """
    span = np.asarray(high, np.float64) - np.asarray(low, np.float64)  # (M,)
    return np.array([np.prod(span[list(party)]) for party in partition], np.float64)
