"""Sorting a candidate set: dominance, Pareto ranks, duplicates, crowding distance.

Paper: Def. 3.1 (one-party Pareto dominance), Def. 3.2 (multi-party dominance), Def. 3.3
(MP-Pareto front); NSGA-II's crowding distance. docs/method.md §1: every objective is maximised, so ``a``
dominates ``b`` when ``a >= b`` everywhere and ``a > b`` somewhere.

Words: the *Pareto rank* of a row is its non-dominated-sorting front index (0 = non-dominated);
in one party's objectives it is the paper's "level" ``L_k(x)``. (The ε test of a party is
*acceptance*, in ``negotiation``.)

All functions take a ``valid`` mask instead of variable-length sets (EvoX ``non_dominate``
style): invalid rows (padding, NaN/inf objectives) neither dominate nor are counted.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from mppn_jax.core.numerics import divide, ordered_sum

# The one default tolerance (normalised units, per objective) within which two objective vectors
# are "the same solution" (docs/method.md §4). ``Config.duplicate_tol``, :func:`duplicates` and the
# metrics' de-duplication of a front (``metrics.front_metrics``) all default to it, so the
# engine's front and the metrics computed on it count the same set. (float32 values near 1 are
# 1.2e-7 apart, so a tolerance much below 1e-7 would only ever match bitwise copies.)
DUPLICATE_TOL = 1e-6


def dominance_matrix(points: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    """``D[i, j]`` is True when row ``i`` Pareto-dominates row ``j`` (maximisation).

    Args:
        points: ``(n, m)`` objective vectors.
        valid: ``(n,)`` bool mask; invalid rows take part in no dominance relation.

    Returns:
        ``(n, n)`` bool matrix.
    """
    geq = jnp.all(points[:, None, :] >= points[None, :, :], axis=-1)  # (n, n)
    gt = jnp.any(points[:, None, :] > points[None, :, :], axis=-1)  # (n, n)
    dom = geq & gt
    if valid is not None:
        dom = dom & valid[:, None] & valid[None, :]
    return dom


def pareto_ranks_from_matrix(dom: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    """Pareto rank (non-dominated-sorting front index, 0 = first front) from a dominance matrix.

    The Pareto rank of ``j`` equals the length of the longest dominance chain ending at ``j``
    (the fronts of NSGA-II's peeling), found by relaxing ``rank_j = max_{i dom j} rank_i + 1``
    to its fixed point; it needs at most ``n`` sweeps and usually a handful.

    Args:
        dom: ``(n, n)`` bool, ``dom[i, j]`` = i dominates j.
        valid: ``(n,)`` bool; invalid rows get rank ``n``.

    Returns:
        ``(n,)`` int32 Pareto ranks.
    """
    n = dom.shape[0]

    def relax(rank):
        cand = jnp.where(dom, rank[:, None] + 1, 0)  # (n, n)
        return jnp.max(cand, axis=0)

    def cond(carry):
        rank, prev, it = carry
        return jnp.any(rank != prev) & (it < n + 1)

    def body(carry):
        rank, _, it = carry
        return relax(rank), rank, it + 1

    rank0 = jnp.zeros((n,), jnp.int32)
    rank, _, _ = jax.lax.while_loop(cond, body, (relax(rank0), rank0, jnp.int32(1)))
    if valid is not None:
        rank = jnp.where(valid, rank, n)
    return rank.astype(jnp.int32)


def pareto_ranks(points: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    """Pareto rank of every row among all valid rows (0 = non-dominated).

    Args:
        points: ``(n, m)`` objective vectors (maximised).
        valid: ``(n,)`` bool mask; invalid rows get rank ``n``.

    Returns:
        ``(n,)`` int32.
    """
    return pareto_ranks_from_matrix(dominance_matrix(points, valid), valid)


def nondominated(points: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    """Mask of valid rows that no valid row Pareto-dominates.

    Args:
        points: ``(n, m)``.
        valid: ``(n,)`` bool.

    Returns:
        ``(n,)`` bool.
    """
    dom = dominance_matrix(points, valid)
    nd = ~jnp.any(dom, axis=0)
    return nd if valid is None else nd & valid


def party_columns(points: jax.Array, party: Sequence[int]) -> jax.Array:
    """Columns of ``points`` that belong to one party (static index list)."""
    return points[:, jnp.asarray(tuple(party), dtype=jnp.int32)]


def mp_dominance_matrix(
    points: jax.Array, partition: Sequence[Sequence[int]], valid: jax.Array | None = None
) -> jax.Array:
    """``D[i, j]``: row ``i`` multi-party dominates row ``j`` (Def. 3.2).

    ``i`` MP-dominates ``j`` iff ``i`` Pareto-dominates ``j`` in the objectives of every party.

    Args:
        points: ``(n, m)``.
        partition: objective indices per party (static).
        valid: ``(n,)`` bool.

    Returns:
        ``(n, n)`` bool.
    """
    dom = None
    for party in partition:
        d = dominance_matrix(party_columns(points, party), valid)
        dom = d if dom is None else dom & d
    return dom


def mp_nondominated(
    points: jax.Array, partition: Sequence[Sequence[int]], valid: jax.Array | None = None
) -> jax.Array:
    """Mask of valid rows that no valid row multi-party dominates (Def. 3.3)."""
    nd = ~jnp.any(mp_dominance_matrix(points, partition, valid), axis=0)
    return nd if valid is None else nd & valid


def duplicates(points: jax.Array, valid: jax.Array | None = None, atol: float = DUPLICATE_TOL) -> jax.Array:
    """Mask of rows whose objective vector equals an earlier valid row's within ``atol``.

    docs/method.md §4: duplicates are ranked after every unique member (pymoo's duplicate elimination).

    Args:
        points: ``(n, m)``.
        valid: ``(n,)`` bool; invalid rows are never "earlier copies" and are not flagged.
        atol: absolute tolerance per objective (default :data:`DUPLICATE_TOL`).

    Returns:
        ``(n,)`` bool.
    """
    n = points.shape[0]
    same = jnp.all(jnp.abs(points[:, None, :] - points[None, :, :]) <= atol, axis=-1)  # (n, n)
    earlier = jnp.arange(n)[None, :] < jnp.arange(n)[:, None]  # [i, j]: j < i
    same = same & earlier
    if valid is not None:
        same = same & valid[None, :] & valid[:, None]
    return jnp.any(same, axis=1)


def crowding_distance(g: jax.Array, stratum: jax.Array, include: jax.Array) -> jax.Array:
    """NSGA-II crowding distance within strata, fixed shape.

    For each objective, members of a stratum are sorted by value; interior members add
    ``(next − prev) / (max − min)`` of their stratum (0 when the stratum's range is 0),
    boundary members get +∞ (so strata of size ≤ 2 are all +∞). Ties break by index.

    Args:
        g: ``(n, M)`` objectives.
        stratum: ``(n,)`` int stratum id.
        include: ``(n,)`` bool; excluded rows get 0 and do not neighbour anyone.

    Returns:
        ``(n,)`` crowding distances.
    """
    n, m = g.shape
    idx = jnp.arange(n)
    # Every excluded row becomes a stratum of its own, after all real ones.
    big = jnp.max(jnp.where(include, stratum, 0)) + 1
    strat = jnp.where(include, stratum, big + idx)

    def per_objective(values):
        order = jnp.lexsort((idx, values, strat))  # primary key last
        s = strat[order]
        v = values[order]
        pos = jnp.arange(n)
        first = jnp.concatenate([jnp.array([True]), s[1:] != s[:-1]])
        last = jnp.concatenate([s[1:] != s[:-1], jnp.array([True])])
        start = jax.lax.cummax(jnp.where(first, pos, 0))
        end = jax.lax.cummin(jnp.where(last, pos, n - 1), reverse=True)
        span = v[end] - v[start]
        nxt = v[jnp.minimum(pos + 1, n - 1)]
        prv = v[jnp.maximum(pos - 1, 0)]
        interior = jnp.where(span > 0, divide(nxt - prv, jnp.where(span > 0, span, 1.0)), 0.0)
        d_sorted = jnp.where(first | last, jnp.inf, interior)
        return jnp.zeros((n,), g.dtype).at[order].set(d_sorted)

    dist = ordered_sum(jax.vmap(per_objective, in_axes=1, out_axes=0)(g), axis=0)  # (n,)
    return jnp.where(include, dist, 0.0)
