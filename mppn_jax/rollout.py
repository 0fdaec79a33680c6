"""Policy rollouts as a problem: ``(key, params (P, D)) -> episode objectives (P, M)``.

SPEC §9 / paper App. C: each objective is the episode mean of its per-step value over a fixed
horizon T (``aggregation="mean"``; with termination, the mean over the steps before it), or the
episode sum for envs that say so (MP-FTN's discounted leaf reward). Every member sees the same
``episodes_per_member`` reset draws (common random numbers: the keys come from the
generation's key, not the member's), and the population × episodes axis is one flat ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.policy import Policy, make_policy
from mppn_jax.problems import Problem


def population_sharding(num_members: int):
    """A ``NamedSharding`` splitting a leading member axis over all local devices, or ``None``
    when there is one device or the members do not divide evenly."""
    devices = jax.local_devices()
    if len(devices) < 2 or num_members % len(devices):
        return None
    mesh = jax.sharding.Mesh(np.array(devices), ("members",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("members"))


def make_rollout(env, policy: Policy, horizon: int, episodes_per_member: int = 1, shard: bool = True):
    """Build ``evaluate(key, params (P, D)) -> (P, M)`` for ``env`` and ``policy``.

    Args:
        env: an ``envs.Env``.
        policy: a flat-parameter ``Policy``.
        horizon: T, control steps per episode (static).
        episodes_per_member: E reset draws averaged per member (static).
        shard: split members over all local devices when there are several.
    """
    num_obj = env.num_objectives
    mean = env.aggregation == "mean"

    def episode(theta, key):
        state = env.reset(key)
        # Unflatten θ once per episode: inside the step the slicing costs as much as the MLP.
        params = policy.prepare(theta)

        def body(carry, _):
            state, total, count = carry
            alive = 1.0 - state.done
            action = policy.apply_prepared(params, state.obs)
            state = env.step(state, action)
            total = total + alive * state.reward
            count = count + alive
            return (state, total, count), None

        init = (state, jnp.zeros((num_obj,), jnp.float32), jnp.float32(0.0))
        (_, total, count), _ = jax.lax.scan(body, init, None, length=horizon)
        return total / jnp.maximum(count, 1.0) if mean else total

    def evaluate(key, params):
        p = params.shape[0]
        keys = jax.random.split(key, episodes_per_member)  # shared by every member
        flat_theta = jnp.repeat(params, episodes_per_member, axis=0)  # (P*E, D)
        flat_keys = jnp.tile(keys, (p, 1)) if keys.ndim == 2 else jnp.tile(keys, p)
        sharding = population_sharding(p * episodes_per_member) if shard and getattr(env, "shardable", True) else None
        if sharding is None:
            f = jax.vmap(episode)(flat_theta, flat_keys)  # (P*E, M)
        else:
            # Split the members over all local devices (on CPU: one per core with
            # --xla_force_host_platform_device_count); each member's rollout is independent.
            # shard_map, not a sharding constraint on one global vmap: a batched while_loop
            # (MJX's solver) would otherwise all-reduce its loop predicate over the devices in
            # every solver iteration, which synchronises them several times per physics step.
            # check_vma=False: MJX's lax.cond branches mix per-device and replicated values.
            spec = sharding.spec
            sharded = jax.shard_map(jax.vmap(episode), mesh=sharding.mesh, in_specs=(spec, spec),
                                    out_specs=spec, check_vma=False)
            with env.split_over(sharding.mesh.size):  # shard_map traces its body here
                f = sharded(flat_theta, flat_keys)  # (P*E, M)
        return jnp.mean(f.reshape(p, episodes_per_member, num_obj), axis=1)

    return evaluate


def env_problem(
    env,
    horizon: int | None = None,
    episodes_per_member: int = 1,
    hidden_sizes=(64, 64),
    activation: str = "tanh",
    init_scale: float = 1.0,
) -> Problem:
    """An env + MLP policy as a ``Problem``.

    Args:
        env: an ``envs.Env``.
        horizon: T (default ``env.default_horizon``).
        episodes_per_member: E.
        hidden_sizes, activation: MLP architecture.
        init_scale: multiplier on the Glorot-normal initial parameters.
    """
    horizon = int(horizon or env.default_horizon)
    policy = make_policy(env.observation_size, env.action_size, env.num_actions, hidden_sizes, activation)
    evaluate = make_rollout(env, policy, horizon, episodes_per_member)

    def init(key, n):
        return init_scale * jax.vmap(policy.init)(jax.random.split(key, n))

    def uncounted_flops(p: int) -> float:
        from mppn_jax.metrics import compiled_flops

        def one_step(theta, state):
            return env.step(state, policy.apply(theta, state.obs))

        theta = jnp.zeros((p * episodes_per_member, policy.num_params), jnp.float32)
        states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), p * episodes_per_member))
        body = compiled_flops(jax.jit(jax.vmap(one_step)).lower(theta, states).compile()) or 0.0
        return (horizon - 1) * body

    front = env.pareto_front()
    return Problem(
        name=env.name,
        num_params=policy.num_params,
        evaluate=evaluate,
        init=init,
        objective_names=env.objective_names,
        partition=env.partition,
        low=env.low,
        high=env.high,
        party_names=tuple(env.party_names),
        report_raw_units=env.report_raw_units,
        true_front=None if front is None else jax.device_get(front),
        info={"horizon": horizon, "episodes_per_member": episodes_per_member,
              "shardable": bool(getattr(env, "shardable", True))},
        uncounted_flops=uncounted_flops,
    )
