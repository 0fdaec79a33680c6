"""OptMPNDS2 (She et al. 2021), a multi-party baseline (docs/method.md §8): non-dominated
sorting of the per-party Pareto-rank vectors (minimised)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.core import sorting
from mppn_jax.algorithms.base import Algorithm, RankInputs, accept_all, keep_epsilon, mp_front


def rank(inputs: RankInputs) -> jax.Array:
    """Pareto rank of ``−L`` (the rank vectors, minimised)."""
    return sorting.pareto_ranks(-inputs.party_ranks.astype(inputs.g.dtype), inputs.valid).astype(jnp.int32)


ALGORITHM = Algorithm(name="optmpnds2", rank=rank, accepts=accept_all, negotiate=keep_epsilon, scored_front=mp_front)
