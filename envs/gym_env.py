"""The ``gymnasium.Env`` of a multi-party env (docs/gym.md); ``envs.gym`` registers and makes them.

The reward of a step is the env's per-step objective vector ``State.reward`` (docs/method.md §1:
every entry maximised), in the order of ``objective_names``. The pure-JAX envs and
``backend="mjx"`` run the env's own ``reset``/``step``, one jitted call each, compiled by
``loop_jit`` as the engine's rollout compiles its step; the MP-MuJoCo envs on MuJoCo C are
``envs.gym_mujoco``'s subclass. Reset keys: see ``envs.gym``.
"""

from __future__ import annotations

import functools
import json
from typing import Any, Callable, Dict, Optional

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.base import option_error

RESET_OPTIONS = ("key", "reset_key")
_SEED_LIMIT = 2**63  # PRNGKey takes a signed 64-bit seed


def gym_error(field: str, value: Any, allowed: str) -> Exception:
    return option_error(f"envs.gym.{field}: got {value!r}; allowed: {allowed}")


def loop_jit(fn: Callable) -> Callable:
    """``jax.jit(fn)``, compiled as the engine's rollout compiles one member's step: the body
    of a ``lax.scan`` over steps, ``vmap``-ed over one member (``make_rollout`` with P = E = 1).
    XLA simplifies a top-level computation further than a loop body: a bare ``jax.jit`` turns
    ``ctrl_from_action``'s ``−1 + 0.5·(a + 1)·2`` into ``a`` where the rollout keeps the two
    rounded additions, so ctrl, and with it the whole trajectory, would leave the engine's by
    an ulp at the first step. Compiled this way, ctrl is the rollout's (checked on random
    actions for every MP-MuJoCo env while this was written) and the tests' rewards follow the
    engine's to float32 rounding; a per-step term can still differ in its last bit (XLA may
    fuse a multiply-add into an FMA in one program and not in another; the engine's own values
    for one member differ so between populations of 1 and 8). Use it for a policy's ``act`` too, to replay the
    engine's actions. Arguments and results are pytrees of arrays."""

    def once(*args):
        xs = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None, None], args)  # (steps 1, members 1, ...)
        _, ys = jax.lax.scan(lambda carry, x: (carry, jax.vmap(fn)(*x)), None, xs)
        return jax.tree_util.tree_map(lambda y: y[0, 0], ys)

    return jax.jit(once)


def _with_functions(env):
    return env, loop_jit(env.reset), loop_jit(env.step)


@functools.lru_cache(maxsize=16)
def _built(name: str, options_json: str):
    """The env and its jitted functions, shared by every adapter of one name and options (so
    ``check_env``'s extra instances and a vector of envs compile once)."""
    return _with_functions(envs.make(name, **json.loads(options_json)))


def built_env(name: str, options: Dict[str, Any]):
    """``(env, reset, step)`` for ``envs.make(name, **options)`` (``loop_jit`` of its
    ``reset``/``step``), cached per name and options."""
    try:
        key = json.dumps(options, sort_keys=True)
    except TypeError:  # a value JSON cannot hold (an enum, say): build it uncached
        return _with_functions(envs.make(name, **options))
    return _built(name, key)


def episode_key(seed: int, episode: int) -> jax.Array:
    """The evaluation key of episode ``episode`` after ``reset(seed=seed)``: ``split(PRNGKey(seed),
    K)[episode]`` for any K > episode, as ``mppn_jax.tools.policy_file.replay`` draws them.

    Computed as ``fold_in``, the same key under jax's default partitionable threefry (the split
    itself, a new shape per episode, would compile once per episode)."""
    base = jax.random.PRNGKey(seed)
    if jax.config.jax_threefry_partitionable:
        return jax.random.fold_in(base, episode)
    return jax.random.split(base, episode + 1)[episode]


def _as_key(field: str, value) -> jax.Array:
    """A raw ``(2,)`` uint32 key from ``value`` (a raw key or a typed ``jax.random.key``)."""
    try:
        key = jnp.asarray(value)
        if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
            key = jax.random.key_data(key)
    except (TypeError, ValueError):
        key = None
    if key is None or key.shape != (2,) or key.dtype != jnp.uint32:
        shown = f"an array of shape {key.shape} and dtype {key.dtype}" if key is not None else type(value).__name__
        raise option_error(f"envs.gym.reset options.{field}: got {shown}; allowed: a JAX PRNG key, "
                           "jax.random.PRNGKey(s) ((2,) uint32) or jax.random.key(s)")
    return key


class MultiPartyEnv(gymnasium.Env):
    """A multi-party env as a Gymnasium env with a vector reward (MO-Gymnasium's convention).

    This class runs the env's own jitted ``reset``/``step`` (pure-JAX envs, ``backend="mjx"``);
    ``envs.gym_mujoco.MujocoMultiPartyEnv`` steps MuJoCo C. Build either with ``make``.

    Attributes:
        mp_env: the ``envs.Env``.
        reward_space, reward_dim: the vector reward, one entry per objective (maximised).
        objective_names, party_names, partition: the reward's entries and their parties.
        low, high: the engine's normalisation of episode means (``(f − low)/(high − low)``).
        horizon: steps after which an episode is truncated (the engine's T).
    """

    metadata = {"render_modes": [], "render_fps": 20}

    def __init__(self, name: str, horizon: Optional[int] = None, render_mode: Optional[str] = None, **options):
        env, self._reset_fn, self._step_fn = built_env(name, options)
        self._init_spaces(env, horizon, render_mode)

    def _init_spaces(self, env, horizon, render_mode) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            allowed = ", ".join(["None"] + list(self.metadata["render_modes"]))
            raise gym_error("make render_mode", render_mode, f"{allowed} (for {env.name})")
        horizon = env.default_horizon if horizon is None else horizon
        low = max(1, int(getattr(env, "min_horizon", 1)))
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < low:
            why = f": {env.min_horizon_reason}" if getattr(env, "min_horizon_reason", "") else ""
            raise gym_error("make horizon", horizon, f"None ({env.default_horizon}) or an integer >= {low}{why}")
        self.mp_env, self.horizon, self.render_mode = env, int(horizon), render_mode
        self.objective_names, self.party_names = env.objective_names, tuple(env.party_names)
        self.partition, self.low, self.high = env.partition, env.low.copy(), env.high.copy()
        self.reward_dim = env.num_objectives
        self.reward_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.reward_dim,), np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
        if env.discrete:
            self.action_space = gymnasium.spaces.Discrete(env.num_actions)
        else:
            self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
        self._seed, self._episode, self._t, self._done = None, 0, 0, True

    # ---- keys ----------------------------------------------------------------------------
    def _reset_key(self, seed, options) -> jax.Array:
        """The key ``env.reset`` gets (module docstring); advances the seed's episode count."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= seed < _SEED_LIMIT):
            raise gym_error("reset seed", seed, "None or an integer in [0, 2**63)")
        options = {} if options is None else options
        unknown = [k for k in options if k not in RESET_OPTIONS]
        if unknown or len(options) > 1:
            raise option_error(f"envs.gym.reset options: got keys {sorted(map(str, options))}; allowed: None or a "
                               "dict with one of: key (an evaluation key), reset_key (env.reset's key)")
        super().reset(seed=None if seed is None else int(seed))
        if seed is not None:
            self._seed, self._episode = int(seed), 0
        elif self._seed is None:  # never seeded: a seed from gymnasium's own entropy-seeded generator
            self._seed, self._episode = int(self.np_random.integers(_SEED_LIMIT)), 0
        if "reset_key" in options:
            return _as_key("reset_key", options["reset_key"])
        if "key" in options:
            key = _as_key("key", options["key"])
        else:
            key, self._episode = episode_key(self._seed, self._episode), self._episode + 1
        return jax.random.split(key, 1)[0]

    # ---- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Start an episode: ``seed`` restarts the key sequence, ``options`` may give the key
        (``{"key": k}`` or ``{"reset_key": r}``, see the module docstring)."""
        key = self._reset_key(seed, options)
        obs = self._start(key)
        self._t, self._done = 0, False
        return obs, {"reset_key": np.array(key)}

    def step(self, action):
        """One env step: ``(obs, reward (M,) float32, terminated, truncated, info)``."""
        if self._done:
            raise gymnasium.error.ResetNeeded("envs.gym: step() after the episode ended; call reset() first")
        obs, reward, terminated, info = self._advance(action)
        self._t += 1
        truncated = bool(self._t >= self.horizon and not terminated)
        self._done = terminated or truncated
        return obs, reward, terminated, truncated, info

    # ---- the pure-JAX path ---------------------------------------------------------------------
    def _action(self, action):
        # numpy, not jnp: an eager jnp.asarray costs more than the jitted step it feeds.
        if self.mp_env.discrete:
            return np.asarray(action).reshape(()).astype(np.int32)
        return np.asarray(action, np.float32).reshape(self.mp_env.action_size)

    def _start(self, key):
        self._state = self._reset_fn(key)
        return np.array(self._state.obs, np.float32)

    def _advance(self, action):
        self._state = self._step_fn(self._state, self._action(action))
        s = self._state
        return np.array(s.obs, np.float32), np.array(s.reward, np.float32), bool(s.done > 0.5), {}


__all__ = ["MultiPartyEnv", "built_env", "episode_key", "loop_jit"]
