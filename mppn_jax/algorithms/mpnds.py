"""MPNDS, the ablation of MPPN without ε (paper §3.2; docs/method.md §4, §8): rank by
``Σ_k L_k`` only, every party accepts every valid member, ε never moves."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.algorithms.base import Algorithm, RankInputs, accept_all, keep_epsilon, mp_front, summed_ranks


def rank(inputs: RankInputs) -> jax.Array:
    """``Σ_k L_k``."""
    return summed_ranks(inputs).astype(jnp.int32)


ALGORITHM = Algorithm(name="mpnds", rank=rank, accepts=accept_all, negotiate=keep_epsilon, scored_front=mp_front)
