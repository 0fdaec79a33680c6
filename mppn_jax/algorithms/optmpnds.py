"""OptMPNDS (Liu et al. 2020), a multi-party baseline (docs/method.md §8).

For front number FNo = 0, 1, …, the next multi-party front is the unassigned members whose
Pareto rank is FNo in every party; when there are none, the unassigned members whose largest
per-party rank is FNo. Members left after the last FNo (possible when a member's ranks differ
and an all-equal set took its FNo) rank after every front, by ``(max rank, rank sum)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.algorithms.base import Algorithm, RankInputs, accept_all, keep_epsilon, mp_front


def rank(inputs: RankInputs) -> jax.Array:
    """The OptMPNDS front number of every member."""
    ranks = inputs.party_ranks  # (n, K)
    n = ranks.shape[0]
    top = jnp.max(ranks, axis=1)
    total = jnp.sum(ranks, axis=1)
    unassigned_key = jnp.int32(n + 1)

    def body(fno, carry):
        key, r = carry
        free = inputs.valid & (key == unassigned_key)
        equal = free & jnp.all(ranks == fno, axis=1)
        chosen = jnp.where(jnp.any(equal), equal, free & (top == fno))
        return jnp.where(chosen, r, key), r + jnp.any(chosen).astype(jnp.int32)

    key, r = jax.lax.fori_loop(0, n, body, (jnp.full((n,), unassigned_key, jnp.int32), jnp.int32(0)))
    k = ranks.shape[1]
    leftover = r + top * (k * n + 1) + total  # after every front, lexicographic (top, total)
    return jnp.where(key == unassigned_key, leftover, key).astype(jnp.int32)


ALGORITHM = Algorithm(name="optmpnds", rank=rank, accepts=accept_all, negotiate=keep_epsilon, scored_front=mp_front)
