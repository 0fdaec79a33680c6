"""MPPN, the paper's algorithm (paper §3.2, Alg. 2 line 20; docs/method.md §4).

Rank by ``(group, fill)``, where ``group`` is the number of parties that do not accept x at the
current ε, and negotiate ε every generation (docs/method.md §3). The fill key orders the members
inside each group (SPEC revision 3, §4; ``Config.fill``):

- ``"rank"`` (the default): NSGA-II's non-domination rank over all M normalised objectives among
  the valid members of C. Alg. 2 line 20 takes the ε-accepted members first and fills the
  remaining slots "by applying crowding distance selection on the rest of C", inside the NSGA-II
  skeleton of §3.3, whose crowded comparison is (front index, then crowding).
- ``"level_sum"``: ``Σ_k L_k``, §3.2's MPNDS aggregation (revision 2's key; its results stay
  reproducible with it).
- ``"crowding"``: no key; crowding alone within each group.

Selection breaks ties within equal keys by crowding distance, then by index.
"""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jnp

from mppn_jax.core import sorting
from mppn_jax.algorithms.base import Algorithm, RankInputs, epsilon_accepts, mp_front, negotiate_epsilon, summed_ranks

FILLS = ("rank", "level_sum", "crowding")
DEFAULT_FILL = "rank"
# What a run written before ``Config.fill`` existed (SPEC revision 2) ranked by.
LEGACY_FILL = "level_sum"


def group(inputs: RankInputs) -> jax.Array:
    """``(n,)`` the number of parties that do not accept each member (0 = the joint set)."""
    return inputs.party_ranks.shape[1] - jnp.sum(inputs.accept, axis=1)


def rank_by_nondomination(inputs: RankInputs) -> jax.Array:
    """``(group, NSGA-II rank over all M objectives)`` folded into one int32 key."""
    n = inputs.party_ranks.shape[0]
    # (n,): in [0, n) for valid members, n for invalid ones (sorted last by selection anyway);
    # at most n, so the fold below never reaches the next group.
    fronts = sorting.pareto_ranks(inputs.g, inputs.valid)
    return (group(inputs) * (n + 1) + fronts).astype(jnp.int32)


def rank_by_level_sum(inputs: RankInputs) -> jax.Array:
    """``(group, Σ_k L_k)`` folded into one int32 key (revision 2)."""
    n, num_parties = inputs.party_ranks.shape
    # Lexicographic pair folded into one int: the rank sum is at most K * n.
    return (group(inputs) * (num_parties * n + 1) + summed_ranks(inputs)).astype(jnp.int32)


def rank_by_group(inputs: RankInputs) -> jax.Array:
    """``group`` alone: crowding orders the members within each group."""
    return group(inputs).astype(jnp.int32)


RANKS = MappingProxyType({"rank": rank_by_nondomination, "level_sum": rank_by_level_sum, "crowding": rank_by_group})

# One value per fill key, built once, so a config's algorithm is always the same (hashable) value.
VARIANTS = MappingProxyType({
    fill: Algorithm(name="mppn", rank=RANKS[fill], accepts=epsilon_accepts, negotiate=negotiate_epsilon,
                    scored_front=mp_front)
    for fill in FILLS
})
ALGORITHM = VARIANTS[DEFAULT_FILL]
