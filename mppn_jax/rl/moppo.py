"""The MOPPO hybrid's step inside the generation (paper App. D.5, Alg. 3 lines 5–10): which
offspring PPO refines (``moppo_subset``), for which party (``moppo_party``) and with which
simplex weights, between DE's variation and the evaluation; docs/method.md §10 gives the rules.

The state that persists across generations is ``MoppoState`` (the last generation's HV gains
and the party refined, checkpointed with the run state); PPO's own does not (``mppn_jax.rl.ppo``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mppn_jax.rl import ppo as ppo_lib

SUBSETS = ("consensus", "best")
PARTY_CHOICES = ("least_improved", "round_robin")


@dataclasses.dataclass(frozen=True)
class MoppoStatic:
    """The hybrid's static structure (hashable: part of ``StaticConfig``)."""

    ppo: ppo_lib.PPOStatic
    subset: str = "consensus"
    party_choice: str = "least_improved"


@struct.dataclass
class MoppoState:
    """What the hybrid carries from one generation to the next.

    Attributes:
        hv_gain: ``(K,)`` each party's HV change over the last generation (0 at the start).
        party: int32, the party refined in the last generation (-1 before the first).
    """

    hv_gain: jax.Array
    party: jax.Array


def initial_state(num_parties: int) -> MoppoState:
    return MoppoState(hv_gain=jnp.zeros((num_parties,), jnp.float32), party=jnp.int32(-1))


def choose_party(state: MoppoState, generation: jax.Array, num_parties: int, rule: str) -> jax.Array:
    """The party to refine for (int32); see the module docstring."""
    if rule == "round_robin":
        return (generation % num_parties).astype(jnp.int32)
    least = state.hv_gain <= jnp.min(state.hv_gain)  # (K,) the tied least-improved parties
    # Cyclic distance after the last party: the tie goes to the next one round the table.
    after = (jnp.arange(num_parties) - state.party - 1) % num_parties
    return jnp.argmin(jnp.where(least, after, num_parties)).astype(jnp.int32)


def choose_members(consensus: jax.Array, count: int, subset: str) -> jax.Array:
    """``(count,)`` int32 offspring indices to refine: consensus parents' first (``"consensus"``),
    then by parent index (= rank); ``"best"``: by parent index only."""
    n = consensus.shape[0]
    priority = jnp.where(consensus, 0, 1) if subset == "consensus" else jnp.zeros((n,), jnp.int32)
    return jnp.argsort(priority, stable=True)[:count].astype(jnp.int32)


class Refiner(NamedTuple):
    refine: callable
    next_state: callable


def make_refiner(static: MoppoStatic, problem, partition) -> Refiner:
    """The hybrid's two functions for the engine.

    ``refine(state, generation, key, offspring (N, D), consensus (N,), norm, knobs) ->
    (offspring (N, D), refined (N,) bool, metrics)`` and ``next_state(party, hv_gain) -> MoppoState``.
    """
    k = len(partition)
    s = static.ppo.members
    engine_ppo = ppo_lib.make_ppo(problem.env, problem.policy, static.ppo)
    table = jnp.asarray(ppo_lib.party_weight_table(partition, s))  # (K, S, M)

    def refine(state: MoppoState, generation, key, offspring, consensus, norm, knobs):
        party = choose_party(state, generation, k, static.party_choice)
        idx = choose_members(consensus, s, static.subset)  # (S,)
        weights = table[party] / (knobs.tables.high - knobs.tables.low)[None, :]  # (S, M) normalised units
        refined_theta, info = engine_ppo.refine(key, offspring[idx], weights, norm, knobs.ppo)
        refined = jnp.zeros((offspring.shape[0],), bool).at[idx].set(True)
        metrics = {
            "moppo_party": party,
            "moppo_refined_consensus": jnp.sum(consensus[idx]).astype(jnp.int32),
            **ppo_lib.info_means(info),
        }
        return offspring.at[idx].set(refined_theta), refined, metrics

    def next_state(party, hv_gain) -> MoppoState:
        return MoppoState(hv_gain=hv_gain.astype(jnp.float32), party=party)

    return Refiner(refine, next_state)

