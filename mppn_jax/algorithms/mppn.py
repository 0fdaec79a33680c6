"""MPPN, the paper's algorithm (paper §3.2, Alg. 2 line 20; docs/method.md §4).

Rank by ``(group, Σ_k L_k)``, where ``group`` is the number of parties that do not accept x at
the current ε, and negotiate ε every generation (docs/method.md §3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.algorithms.base import Algorithm, RankInputs, epsilon_accepts, mp_front, negotiate_epsilon, summed_ranks


def rank(inputs: RankInputs) -> jax.Array:
    """``(group, Σ_k L_k)`` folded into one int32 key."""
    n, num_parties = inputs.party_ranks.shape
    group = num_parties - jnp.sum(inputs.accept, axis=1)  # (n,)
    # Lexicographic pair folded into one int: the rank sum is at most K * n.
    return (group * (num_parties * n + 1) + summed_ranks(inputs)).astype(jnp.int32)


ALGORITHM = Algorithm(name="mppn", rank=rank, accepts=epsilon_accepts, negotiate=negotiate_epsilon,
                      scored_front=mp_front)
