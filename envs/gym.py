"""Gymnasium / MO-Gymnasium adapter: ``envs.gym.make(name, **options)`` (docs/gym.md).

Each registered multi-party env becomes a ``gymnasium.Env`` with a vector reward, as
MO-Gymnasium defines it (``reward_space``, ``reward_dim``): the reward of a step is the env's
per-step objective vector ``State.reward`` (docs/method.md §1: every entry maximised), in the
order of ``objective_names``. The engine's objective is the episode mean of those terms over
the steps before termination (docs/method.md §9; ``mppn_jax/rl/rollout.py``), or their sum on
MP-FTN (``aggregation="sum"``), so over an episode of n steps ``sum(rewards) = n × objectives``
(MP-FTN: ``= objectives``). ``tests/test_gym.py`` checks this against the engine.

Importing this module registers the ids of ``IDS`` (``mppn/MPHalfCheetah-v0``, ...), so
``gymnasium.make`` and ``mo_gymnasium.make`` build them too.

Physics: the MP-MuJoCo envs step MuJoCo C directly (``envs.gym_mujoco``, ``backend="mujoco"``,
the default): the engine's float64 states bit for bit; ``backend="mjx"`` and the pure-JAX envs
run the env's own ``reset``/``step``, one jitted call each. Every jitted piece is compiled by
``loop_jit``, as the engine's rollout compiles its step.

Reset keys: the n-th episode after ``reset(seed=s)`` (n = 0 for that one) has the evaluation key
``split(PRNGKey(s), K)[n]`` (any K > n), episode n of ``python -m mppn_jax replay --seed s``;
``reset(options={"key": k})`` takes an evaluation key ``k`` (the key of ``problem.evaluate``,
one reset draw); ``options={"reset_key": r}`` the key ``env.reset`` itself gets. An evaluation
key ``k`` resets with ``split(k, 1)[0]``, as ``make_rollout`` does for one episode per member.
"""

from __future__ import annotations

import gymnasium

import envs
from envs.gym_env import MultiPartyEnv, gym_error, episode_key, loop_jit

# Registered ids, one per env (``gymnasium.make(id, **options)`` passes its options on).
IDS = {
    "mp_halfcheetah": "mppn/MPHalfCheetah-v0",
    "mp_hopper": "mppn/MPHopper-v0",
    "mp_walker": "mppn/MPWalker-v0",
    "mp_swimmer": "mppn/MPSwimmer-v0",
    "mp_pusher": "mppn/MPPusher-v0",
    "mp_humanoid": "mppn/MPHumanoid-v0",
    "mp_cargorobot": "mppn/MPCargoRobot-v0",
    "mp_ftn": "mppn/MPFTN-v0",
}
def make(name: str, **options) -> MultiPartyEnv:
    """The ``gymnasium.Env`` of the multi-party env ``name`` (a key of ``IDS``).

    Args:
        name: a registered env name, e.g. ``"mp_halfcheetah"``.
        **options: the env's options (``envs.make``; MP-MuJoCo ``backend`` defaults to
            ``"mujoco"``), and ``horizon`` (truncation, default the env's T), ``render_mode``
            (``"rgb_array"`` on the MP-MuJoCo envs with ``backend="mujoco"``), ``width``,
            ``height`` (their frames, default 480 × 480).

    Raises:
        ConfigError: unknown name, option or value (one line naming it and the allowed values).
    """
    if name in envs.MUJOCO_ENVS and options.get("backend", "mujoco") == "mujoco":
        from envs.gym_mujoco import MujocoMultiPartyEnv

        return MujocoMultiPartyEnv(name, **options)
    for key in ("width", "height"):
        if key in options:
            raise gym_error(f"make {key}", options[key], "no value: only the MP-MuJoCo envs on backend='mujoco' render")
    return MultiPartyEnv(name, **options)


def _register() -> None:
    for name, gym_id in IDS.items():
        if gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point="envs.gym:make", kwargs={"name": name})


_register()

__all__ = ["IDS", "MultiPartyEnv", "episode_key", "loop_jit", "make"]
