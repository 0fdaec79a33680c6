"""One MPPN-MORL generation as one pure, jit-once function (paper Alg. 2; SPEC §2–§7).

``make_engine(static, problem)`` returns pure functions over an immutable ``EvolutionState``:

- ``init(key, knobs, epsilon_init) -> state``: initial population, its evaluation, archive.
- ``step(state, key, knobs) -> (state, metrics)``: DE offspring → evaluation (rollouts) →
  C = P ∪ Q → normalisation → ε-acceptance against the reference → per-party fronts → ranking
  → environmental selection → negotiation update → archive → in-loop metrics.
- ``front(state, knobs) -> mask``: the negotiated front of the population (SPEC §6).

Nothing here talks to the host; the caller jits these once (``evolve`` does).
"""

from __future__ import annotations

from typing import Dict, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mppn_jax import archive as archive_lib
from mppn_jax import de, dominance, metrics, negotiation
from mppn_jax.config import Knobs, StaticConfig
from mppn_jax.negotiation import NegotiationState
from mppn_jax.problems import Problem
from mppn_jax.selection import RANKINGS, USES_EPSILON, RankInputs, environmental_selection


@struct.dataclass
class EvolutionState:
    """The whole run state between generations (fixed shapes).

    Attributes:
        generation: int32 scalar, generations completed.
        population: ``(N, D)`` parameters.
        fitness: ``(N, M)`` raw objectives.
        valid: ``(N,)`` bool, finite objectives.
        negotiation: ε and previous party HVs.
        archive: bounded MP-non-dominated archive.
    """

    generation: jax.Array
    population: jax.Array
    fitness: jax.Array
    valid: jax.Array
    negotiation: NegotiationState
    archive: archive_lib.Archive


class Engine(NamedTuple):
    init: callable
    step: callable
    front: callable


def normalise(f: jax.Array, low: jax.Array, high: jax.Array):
    """``g = (f - low) / (high - low)`` and the finite-row mask; invalid rows are zeroed.

    Returns:
        ``(g (n, M), valid (n,))``.
    """
    valid = jnp.all(jnp.isfinite(f), axis=1)
    g = jnp.where(valid[:, None], (f - low) / (high - low), 0.0)
    return g, valid


def make_engine(static: StaticConfig, problem: Problem) -> Engine:
    """Build the pure ``init`` / ``step`` / ``front`` functions for a static structure.

    Args:
        static: hashable structure (sizes, algorithm, partition).
        problem: what to optimise.
    """
    n = static.population_size
    partition = static.partition
    member = negotiation.membership(partition, static.num_objectives)
    rank_fn = RANKINGS[static.algorithm]
    uses_eps = static.algorithm in USES_EPSILON
    raw_scale = (
        metrics.raw_hv_scale(problem.low, problem.high, partition)
        if problem.report_raw_units
        else np.ones((len(partition),))
    ).astype(np.float32)

    def party_hv(g, valid):
        return jnp.stack([metrics.hypervolume(dominance.party_columns(g, p), valid) for p in partition])

    def front_mask(g, valid, epsilon, knobs):
        """Negotiated front: MP-non-dominated members of the joint set (or of all, if empty)."""
        if uses_eps:
            ref = negotiation.reference_point(g, valid, knobs.ref_fixed, knobs.ref_values)
            accept = negotiation.acceptance(g, valid, ref, epsilon, member)  # (n, K)
            joint = jnp.all(accept, axis=1)
            # Hard-constraint parties (ε_max = 0, SPEC §3 / App. E.2) never yield: when the
            # joint set is empty the fallback is still limited to members they accept.
            hard = knobs.epsilon_max <= 0  # (K,)
            feasible = valid & jnp.all(accept | ~hard[None, :], axis=1)
            fallback = jnp.where(jnp.any(feasible), feasible, valid)
            base = jnp.where(jnp.any(joint), joint, fallback)
        else:
            base = valid
        nd = dominance.mp_nondominated(g, partition, base)
        return nd & ~dominance.duplicates(g, nd, static.duplicate_tol)

    def in_loop_metrics(g, valid, epsilon, knobs):
        mask = front_mask(g, valid, epsilon, knobs)
        pm = metrics.party_front_metrics(g, mask, partition, knobs.weights, raw_scale=jnp.asarray(raw_scale))
        hv_norm = pm["hv"] / raw_scale
        return {
            "mphv": pm["mphv"],
            "mpsp": pm["mpsp"],
            "hv": pm["hv"],
            "sp": pm["sp"],
            "mphv_normalised": jnp.sum(knobs.weights * hv_norm),
            "jain": metrics.adjusted_jain(hv_norm, knobs.jain_alpha),
            "front_size": jnp.sum(mask),
        }, mask

    def bounds(knobs):
        return (knobs.clip_low, knobs.clip_high) if static.clip else None

    def init(key, knobs: Knobs, epsilon_init) -> EvolutionState:
        key_pop, key_eval = jax.random.split(key)
        pop = problem.init(key_pop, n)
        if static.clip:
            pop = jnp.clip(pop, knobs.clip_low, knobs.clip_high)
        f = problem.evaluate(key_eval, pop).astype(jnp.float32)
        g, valid = normalise(f, knobs.low, knobs.high)
        arch = archive_lib.update(
            archive_lib.empty(static.archive_size, static.num_params, static.num_objectives),
            pop, f, valid, knobs.low, knobs.high, partition, static.duplicate_tol,
        )
        neg = NegotiationState(epsilon=jnp.asarray(epsilon_init, jnp.float32), prev_hv=party_hv(g, valid))
        return EvolutionState(jnp.int32(0), pop, f, valid, neg, arch)

    def step(state: EvolutionState, key, knobs: Knobs):
        key_var, key_eval = jax.random.split(key)
        offspring = de.de_rand_1_bin(key_var, state.population, knobs.F, knobs.CR, bounds(knobs))
        f_off = problem.evaluate(key_eval, offspring).astype(jnp.float32)  # (N, M)

        params_c = jnp.concatenate([state.population, offspring])  # (2N, D)
        f_c = jnp.concatenate([state.fitness, f_off])  # (2N, M)
        g_c, valid_c = normalise(f_c, knobs.low, knobs.high)

        eps = state.negotiation.epsilon
        ref = negotiation.reference_point(g_c, valid_c, knobs.ref_fixed, knobs.ref_values)
        accept = negotiation.acceptance(g_c, valid_c, ref, eps, member)  # (2N, K)
        if not uses_eps:
            accept = jnp.ones_like(accept) & valid_c[:, None]
        party_front = jnp.stack(
            [dominance.front_indices(dominance.party_columns(g_c, p), valid_c) for p in partition], axis=1
        )  # (2N, K)
        violation = jnp.sum(jnp.where(valid_c[:, None], jnp.maximum(knobs.thresholds - g_c, 0.0), 0.0), axis=1)
        inputs = RankInputs(g=g_c, valid=valid_c, party_front=party_front, accept=accept,
                            violation=violation, partition=partition)
        dup = dominance.duplicates(g_c, valid_c, static.duplicate_tol)
        sel = environmental_selection(inputs, rank_fn(inputs), dup)
        survivors = sel.order[:n]

        pop, fit, valid = params_c[survivors], f_c[survivors], valid_c[survivors]
        g = g_c[survivors]
        joint_size = jnp.sum(jnp.all(accept, axis=1))
        hv_pop = party_hv(g, valid)
        if uses_eps:
            neg = negotiation.update(
                state.negotiation, joint_size, hv_pop, knobs.tau, knobs.delta_epsilon,
                knobs.epsilon_min, knobs.epsilon_max,
            )
        else:
            neg = NegotiationState(epsilon=eps, prev_hv=hv_pop)
        arch = archive_lib.update(
            state.archive, offspring, f_off, valid_c[n:], knobs.low, knobs.high, partition, static.duplicate_tol
        )
        m, _ = in_loop_metrics(g, valid, neg.epsilon, knobs)
        m.update(
            epsilon=neg.epsilon,
            epsilon_used=eps,
            joint_size=joint_size,
            population_hv=hv_pop,
            num_invalid=jnp.sum(~valid_c),
            archive_size=jnp.sum(arch.valid),
        )
        new_state = EvolutionState(state.generation + 1, pop, fit, valid, neg, arch)
        return new_state, m

    def front(state: EvolutionState, knobs: Knobs):
        g, valid = normalise(state.fitness, knobs.low, knobs.high)
        valid = valid & state.valid
        m, mask = in_loop_metrics(g, valid, state.negotiation.epsilon, knobs)
        return mask, m

    return Engine(init=init, step=step, front=front)
