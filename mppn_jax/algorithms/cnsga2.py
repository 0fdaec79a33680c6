"""Constrained NSGA-II, the "CMORL" baseline (paper Tables 1–2; docs/method.md §8).

Pareto ranks over party 0's (efficiency) objectives among the feasible members, then every
infeasible member after them by total violation (Deb's constraint-domination: feasible first,
then least violation; equal violations tie).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mppn_jax.core import sorting
from mppn_jax.algorithms.base import Algorithm, RankInputs, accept_all, keep_epsilon, mp_front


def rank(inputs: RankInputs) -> jax.Array:
    """Feasible members by efficiency Pareto rank, then the infeasible ones by violation."""
    n = inputs.g.shape[0]
    viol = inputs.violation
    feasible = inputs.valid & (viol <= 0)
    front = sorting.pareto_ranks(sorting.party_columns(inputs.g, inputs.partition[0]), feasible)
    infeasible = inputs.valid & ~feasible
    lower = jnp.sum(infeasible[None, :] & (viol[None, :] < viol[:, None]), axis=1)  # (n,)
    return jnp.where(feasible, front, n + lower).astype(jnp.int32)


ALGORITHM = Algorithm(name="cnsga2", rank=rank, accepts=accept_all, negotiate=keep_epsilon, scored_front=mp_front)
