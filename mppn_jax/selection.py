"""Ranking and environmental selection (SPEC §4; paper §3.2 MPNDS, Alg. 2 line 20).

Every ranking is a pure function ``RankInputs -> primary key (n,) int32`` (lower = better);
``environmental_selection`` then sorts the candidate set lexicographically by
``(invalid, duplicate, primary, −crowding, index)`` and keeps the first N. Crowding is NSGA-II's
distance over all M normalised objectives, computed within each stratum of equal primary key
among the unique valid members. New rankings (the baselines of SPEC §8) register in
``RANKINGS`` without touching the rest.
"""

from __future__ import annotations

from typing import Callable, Dict, NamedTuple, Tuple

import jax
import jax.numpy as jnp

from mppn_jax import dominance
from mppn_jax.numerics import divide, ordered_sum


class RankInputs(NamedTuple):
    """What a ranking may look at; all arrays are over the candidate set C (n = 2N).

    Attributes:
        g: ``(n, M)`` normalised objectives (invalid rows zeroed).
        valid: ``(n,)`` bool, finite objectives.
        party_front: ``(n, K)`` Pareto front index of each member in each party's objectives.
        accept: ``(n, K)`` ε-acceptance by each party (SPEC §2).
        violation: ``(n,)`` total constraint violation ``Σ_i max(0, d_i − g_i)`` over the
            safety objectives (normalised thresholds ``d``; 0 = feasible).
        partition: the objectives of each party (static); party 0 is efficiency.
    """

    g: jax.Array
    valid: jax.Array
    party_front: jax.Array
    accept: jax.Array
    violation: jax.Array = None
    partition: Tuple[Tuple[int, ...], ...] = ()


RankFn = Callable[[RankInputs], jax.Array]


def rank_mppn(inputs: RankInputs) -> jax.Array:
    """MPPN: ``(group, Σ_k L_k)`` with ``group`` = number of parties that do not accept x."""
    n, num_parties = inputs.party_front.shape
    group = num_parties - jnp.sum(inputs.accept, axis=1)  # (n,)
    level_sum = jnp.sum(inputs.party_front, axis=1)  # (n,)
    # Lexicographic pair folded into one int: level_sum <= K * n.
    return (group * (num_parties * n + 1) + level_sum).astype(jnp.int32)


def rank_mpnds(inputs: RankInputs) -> jax.Array:
    """MPNDS ablation (``mppn`` without ε): ``Σ_k L_k`` only."""
    return jnp.sum(inputs.party_front, axis=1).astype(jnp.int32)


def rank_nsga2(inputs: RankInputs) -> jax.Array:
    """NSGA-II, all M objectives in one space (safety as extra objectives, the "MORL" baseline)."""
    return dominance.front_indices(inputs.g, inputs.valid).astype(jnp.int32)


def rank_cnsga2(inputs: RankInputs) -> jax.Array:
    """Constrained NSGA-II ("CMORL"): Pareto fronts over party 0's (efficiency) objectives among
    the feasible members, then every infeasible member after them, by total violation (Deb's
    constraint-domination: feasible first, then least violation; equal violations tie)."""
    n = inputs.g.shape[0]
    viol = inputs.violation
    feasible = inputs.valid & (viol <= 0)
    front = dominance.front_indices(dominance.party_columns(inputs.g, inputs.partition[0]), feasible)
    infeasible = inputs.valid & ~feasible
    lower = jnp.sum(infeasible[None, :] & (viol[None, :] < viol[:, None]), axis=1)  # (n,)
    return jnp.where(feasible, front, n + lower).astype(jnp.int32)


def rank_optmpnds(inputs: RankInputs) -> jax.Array:
    """OptMPNDS (Liu et al. 2020), SPEC §8: for front number FNo = 0, 1, …, the next
    multi-party front is the unassigned members at level FNo in every party; when there are
    none, the unassigned members whose maximum per-party level is FNo. Members left after the
    last FNo (possible when a member's levels differ and an all-equal set took its FNo) rank
    after every front, by ``(max level, level sum)``."""
    levels = inputs.party_front  # (n, K)
    n = levels.shape[0]
    top = jnp.max(levels, axis=1)
    total = jnp.sum(levels, axis=1)
    unassigned_key = jnp.int32(n + 1)

    def body(fno, carry):
        rank, r = carry
        free = inputs.valid & (rank == unassigned_key)
        equal = free & jnp.all(levels == fno, axis=1)
        chosen = jnp.where(jnp.any(equal), equal, free & (top == fno))
        return jnp.where(chosen, r, rank), r + jnp.any(chosen).astype(jnp.int32)

    rank, r = jax.lax.fori_loop(0, n, body, (jnp.full((n,), unassigned_key, jnp.int32), jnp.int32(0)))
    k = levels.shape[1]
    leftover = r + top * (k * n + 1) + total  # after every front, lexicographic (top, total)
    return jnp.where(rank == unassigned_key, leftover, rank).astype(jnp.int32)


def rank_optmpnds2(inputs: RankInputs) -> jax.Array:
    """OptMPNDS2 (She et al. 2021): non-dominated sorting of the per-party level vectors
    (minimised)."""
    return dominance.front_indices(-inputs.party_front.astype(inputs.g.dtype), inputs.valid).astype(jnp.int32)


RANKINGS: Dict[str, RankFn] = {
    "mppn": rank_mppn,
    "mpnds": rank_mpnds,
    "nsga2": rank_nsga2,
    "cnsga2": rank_cnsga2,
    "optmpnds": rank_optmpnds,
    "optmpnds2": rank_optmpnds2,
}
# Rankings that negotiate: their ε is updated (SPEC §3) and their front is the joint set's.
USES_EPSILON = frozenset({"mppn"})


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


class Selection(NamedTuple):
    """Outcome of environmental selection.

    Attributes:
        order: ``(n,)`` candidate indices, best first; survivors are ``order[:N]``.
        primary: ``(n,)`` the ranking's key.
        duplicate: ``(n,)`` bool.
        crowding: ``(n,)`` crowding distance.
    """

    order: jax.Array
    primary: jax.Array
    duplicate: jax.Array
    crowding: jax.Array


def environmental_selection(
    inputs: RankInputs, primary: jax.Array, duplicate: jax.Array
) -> Selection:
    """Sort C by ``(invalid, duplicate, primary, −crowding, index)``.

    Args:
        inputs: the rank inputs (for ``g`` and ``valid``).
        primary: ``(n,)`` key from a ranking function.
        duplicate: ``(n,)`` bool from ``dominance.duplicates``.

    Returns:
        A ``Selection``.
    """
    valid = inputs.valid
    n = valid.shape[0]
    unique = valid & ~duplicate
    crowd = crowding_distance(inputs.g, primary, unique)
    idx = jnp.arange(n)
    order = jnp.lexsort((idx, -crowd, primary, duplicate.astype(jnp.int32), (~valid).astype(jnp.int32)))
    return Selection(order=order, primary=primary, duplicate=duplicate, crowding=crowd)
