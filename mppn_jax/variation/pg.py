"""Policy-gradient variation ``"pg"``: a share of each generation's offspring made by
deterministic-policy-gradient steps on ``w · Q`` (SPEC rev 4 §5; docs/method.md §13).

PGA-MAP-Elites (Nilsson & Cully 2021) and MOME-PGX (Janmohamed, Pierrot & Cully 2023) in qdax
mix a policy-gradient emitter with a genetic one; this is that mixing on our structures:

- every transition the population's evaluation produced goes to a replay buffer in the run
  state (``mppn_jax.rl.replay``): no extra env steps;
- TD3 critics with one Q per objective, conditioned on the objective weights, learn from it
  every generation, inside the jitted step (``mppn_jax.rl.critic``);
- ``round(share · N)`` offspring are parents (binary tournament) moved by ``steps`` Adam steps
  up ``mean_s w · Q(s, π_θ(s), w)``, through the member's own network and the observation
  normaliser it is evaluated with; the rest come from the base operator (DE by default).

The weight ``w`` of each gradient offspring follows a rule (``pg_weights``): ``"party"`` (all
weight on one party's objectives, the parties taking turns), ``"simplex"`` (a uniform point of
the simplex) or ``"position"`` (the parent's own normalised objectives). The offspring are then
evaluated and selected like any other: the gradient proposes, the negotiation disposes.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Tuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mppn_jax import fields
from mppn_jax.core import obs_norm
from mppn_jax.errors import ConfigError
from mppn_jax.rl import critic as critic_lib
from mppn_jax.rl import replay
from mppn_jax.variation import registry
from mppn_jax.variation.base import Learning, Variation, stateful, tournament

WEIGHT_RULES = ("party", "simplex", "position")
# Gradient offspring moved together (one vmapped batch); their count is a knob, so they are
# taken in groups of this size up to it (the last group's extra rows are discarded).
GROUP = 8


@dataclasses.dataclass(frozen=True)
class PGStatic:
    """``pg``'s static structure (hashable; part of the run's ``StaticConfig``)."""

    base: Variation
    td3: critic_lib.TD3Static
    capacity: int
    weights: str
    partition: Tuple[Tuple[int, ...], ...]


@struct.dataclass
class PGKnobs:
    """``pg``'s numeric knobs (leaves: sweeping one never recompiles)."""

    base: Any  # the base operator's own knobs
    share: jax.Array  # fraction of the N offspring made by gradient steps
    steps: jax.Array  # int32: Adam steps per gradient offspring
    lr: jax.Array  # their learning rate
    td3: critic_lib.TD3Knobs


@struct.dataclass
class PGState:
    """What ``pg`` carries from one generation to the next (in the run state, checkpointed)."""

    buffer: replay.Buffer
    critic: critic_lib.TD3State


def weights_for(rule: str, key, parents_g, partition, n: int) -> jax.Array:
    """``(n, M)`` weights of the gradient offspring (module docstring), each on the simplex.

    Args:
        rule: one of :data:`WEIGHT_RULES`.
        key: PRNG key (``"simplex"``).
        parents_g: ``(n, M)`` the parents' normalised objectives (``"position"``).
        partition: the parties' objective indices (``"party"``).
        n: offspring.
    """
    m = parents_g.shape[1]
    if rule == "party":
        masks = jnp.stack([jnp.zeros((m,)).at[jnp.asarray(p)].set(1.0 / len(p)) for p in partition])  # (K, M)
        return masks[jnp.arange(n) % len(partition)]
    if rule == "simplex":
        return jax.random.dirichlet(key, jnp.ones((m,)), (n,))
    g = jnp.where(jnp.isfinite(parents_g), jnp.clip(parents_g, 0.0, None), 0.0)
    total = jnp.sum(g, axis=1, keepdims=True)
    return jnp.where(total > 0, g / jnp.where(total > 0, total, 1.0), 1.0 / m)


def make_objective(policy, td3: critic_lib.TD3):
    """``objective(critic, theta (D,), w (M,), s (B, O)) -> mean_s w · Q(s, π_θ(s), w)``: what a
    gradient offspring climbs, through the member's own network on normalised states ``s``."""

    def objective(critic, theta, w, s):
        params = policy.prepare(theta)
        act = jax.vmap(lambda o: policy.apply_prepared(params, o))(s)  # (B, A)
        q = td3.value(critic, s, act, jnp.broadcast_to(w, (s.shape[0], w.shape[0])))  # (B, M)
        return jnp.mean(q @ w)

    return objective


def make_climb(policy, td3: critic_lib.TD3, batch_size: int):
    """``climb(key, state, theta (G, D), w (G, M), norm, knobs) -> theta``: ``knobs.steps`` Adam
    steps up each row's objective (:func:`make_objective`), each step on a fresh batch of the
    buffer's states, normalised as the member's evaluation normalises them (none while the
    buffer is empty)."""
    objective = make_objective(policy, td3)

    def climb(key, state: PGState, theta, w, norm, knobs: PGKnobs):
        tx = optax.adam(knobs.lr)

        def body(i, carry):
            th, opt = carry
            batch = replay.sample(jax.random.fold_in(key, i), state.buffer, batch_size)
            s = batch.obs if norm is None else obs_norm.apply(norm, batch.obs)
            grads = jax.vmap(jax.grad(objective, argnums=1), in_axes=(None, 0, 0, None))(state.critic, th, w, s)
            step, opt = jax.vmap(lambda g, o, t: tx.update(-g, o, t))(grads, opt, th)  # ascent
            return optax.apply_updates(th, step), opt

        steps = jnp.where(state.buffer.size > 0, knobs.steps, 0)
        theta, _ = jax.lax.fori_loop(0, steps, body, (theta, jax.vmap(tx.init)(theta)))
        return theta

    return climb


def make_learning(problem, static) -> Learning:
    """``pg``'s pure functions for ``problem`` and the run's ``static`` (``StaticConfig``)."""
    pg: PGStatic = static.variation_static
    td3 = critic_lib.make_td3(pg.td3)
    climb = make_climb(problem.policy, td3, pg.td3.batch_size)
    n = static.population_size
    groups_max = -(-n // GROUP)

    def init(key, population, knobs: PGKnobs) -> PGState:
        t = pg.td3
        return PGState(replay.empty(pg.capacity, t.observation_size, t.action_size, t.num_objectives), td3.init(key))

    def vary(key, state: PGState, population, fitness, knobs: PGKnobs, bounds, context):
        k_base, k_par, k_w, k_pg = jax.random.split(key, 4)
        offspring = pg.base.apply(k_base, population, fitness, knobs.base, bounds)  # (N, D)
        count = jnp.clip(jnp.round(knobs.share * n), 0, n).astype(jnp.int32)
        pad = groups_max * GROUP
        parents = tournament(k_par, n, pad)  # (pad,)
        g = (fitness[parents] - context.low) / (context.high - context.low)
        w = weights_for(pg.weights, k_w, g, pg.partition, pad)  # (pad, M)
        theta = population[parents]  # (pad, D)

        def group(i, theta):
            rows = jax.lax.dynamic_slice_in_dim(theta, i * GROUP, GROUP)
            wi = jax.lax.dynamic_slice_in_dim(w, i * GROUP, GROUP)
            moved = climb(jax.random.fold_in(k_pg, i), state, rows, wi, context.norm, knobs)
            return jax.lax.dynamic_update_slice_in_dim(theta, moved, i * GROUP, 0)

        theta = jax.lax.fori_loop(0, (count + GROUP - 1) // GROUP, group, theta)[:n]
        if bounds is not None:
            theta = jnp.clip(theta, bounds[0], bounds[1])
        made = jnp.arange(n) < count
        return jnp.where(made[:, None], theta, offspring), state, {}

    def learn(key, state: PGState, transitions: replay.Transitions, keep, knobs: PGKnobs, context):
        buffer = replay.insert(state.buffer, transitions, keep)
        critic, m = td3.train(key, state.critic, buffer, context.norm, context.low, context.high, knobs.td3)
        m["buffer_size"] = buffer.size
        return PGState(buffer, critic), m

    return Learning(init=init, vary=vary, learn=learn)


def _knobs(config, num_params: int) -> PGKnobs:
    leaf = lambda name: fields.leaf(config, name)  # noqa: E731 (typed by the field's declaration)
    base = registry.get(config.pg_base)
    td3 = critic_lib.TD3Knobs(updates=leaf("pg_critic_updates"), critic_lr=leaf("pg_critic_lr"),
                              actor_lr=leaf("pg_actor_lr"), gamma=leaf("pg_gamma"), tau=leaf("pg_tau"),
                              policy_noise=leaf("pg_policy_noise"), noise_clip=leaf("pg_noise_clip"),
                              policy_delay=leaf("pg_policy_delay"))
    return PGKnobs(base=base.knobs(config, num_params), share=leaf("pg_share"), steps=leaf("pg_steps"),
                   lr=leaf("pg_lr"), td3=td3)


def _check(config) -> None:
    base = registry.get(config.pg_base)
    if base.make is not None:
        raise ConfigError(f"config.pg_base: got {base.name!r}; allowed: an operator without state of its own "
                          f"({', '.join(n for n in registry.names() if registry.get(n).make is None)})")
    if base.default_box is not None and config.param_clip is None:
        raise ConfigError(f"config.param_clip: got None with pg_base {base.name!r}; allowed: a number > 0 (the "
                          f"box {base.name!r} needs)")


def _structure(config, problem) -> PGStatic:
    if problem.policy is None or problem.evaluate_transitions is None:
        why = "no env" if problem.policy is None else "discrete actions (a deterministic policy gradient needs continuous ones)"
        raise ConfigError(f"config.variation: got 'pg' for {problem.name!r}, which has {why}; allowed: "
                          "'de', 'sbx', 'gaussian' there")
    env = problem.env
    td3 = critic_lib.TD3Static(observation_size=int(env.observation_size), action_size=int(env.action_size),
                               num_objectives=problem.num_objectives, hidden_sizes=tuple(config.pg_critic_hidden),
                               batch_size=int(config.pg_batch))
    return PGStatic(base=registry.get(config.pg_base), td3=td3, capacity=int(config.pg_buffer),
                    weights=config.pg_weights, partition=tuple(tuple(p) for p in problem.partition))


VARIATION = Variation(
    name="pg",
    apply=stateful("pg"),
    knobs=_knobs,
    check=_check,
    fields=("pg_base", "pg_share", "pg_steps", "pg_lr", "pg_weights", "pg_buffer", "pg_batch", "pg_critic_hidden",
            "pg_critic_updates", "pg_critic_lr", "pg_actor_lr", "pg_gamma", "pg_tau", "pg_policy_noise",
            "pg_noise_clip", "pg_policy_delay"),
    structure=_structure,
    make=make_learning,
)
