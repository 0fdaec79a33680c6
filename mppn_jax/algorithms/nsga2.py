"""NSGA-II with the safety objectives as extra objectives, the "MORL" baseline (paper Tables
1–2; docs/method.md §8): Pareto ranks over all M objectives in one space."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.core import sorting
from mppn_jax.algorithms.base import Algorithm, RankInputs, accept_all, keep_epsilon, mp_front


def rank(inputs: RankInputs) -> jax.Array:
    """Pareto rank over all M objectives."""
    return sorting.pareto_ranks(inputs.g, inputs.valid).astype(jnp.int32)


ALGORITHM = Algorithm(name="nsga2", rank=rank, accepts=accept_all, negotiate=keep_epsilon, scored_front=mp_front)
