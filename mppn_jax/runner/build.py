"""From a config to the problem it names: the env (with its options), its recommended settings
and the policy around it.

Building an env may load a MuJoCo model or register a native handler, so envs are kept in an
``EnvCache``; the caller owns it (``CompileCache.envs`` is the one ``prepare`` and ``evolve``
use) and can drop it. Problems are kept with their compiles by ``CompileCache``, keyed by
``problem_key``.
"""

from __future__ import annotations

import collections
import dataclasses
import json
from typing import Any, Optional

from mppn_jax.runner.config import FIELDS, KIND, Config, ConfigError
from mppn_jax.core.problems import TEST_PROBLEMS, Problem
from mppn_jax.rl.rollout import env_problem

# The config fields that make the problem: runs that differ only in others (seed,
# generations, numeric knobs) share one problem, and with it its engine and compiles.
PROBLEM_FIELDS = tuple(name for name in FIELDS if KIND[name] == "problem")  # as each field is declared
# Envs an EnvCache keeps (least recently used dropped first); a handful covers any sweep.
ENV_CACHE_SIZE = 16


class EnvCache:
    """Envs built from configs, per name and options, the least recently used dropped first.

    Args:
        maxsize: envs kept.
    """

    def __init__(self, maxsize: int = ENV_CACHE_SIZE):
        self.maxsize = int(maxsize)
        self._envs: "collections.OrderedDict[str, Any]" = collections.OrderedDict()

    def __len__(self) -> int:
        return len(self._envs)

    def get(self, key: str):
        if key in self._envs:
            self._envs.move_to_end(key)
            return self._envs[key]
        return None

    def put(self, key: str, env) -> None:
        self._envs[key] = env
        self._envs.move_to_end(key)
        while len(self._envs) > self.maxsize:
            self._envs.popitem(last=False)

    def clear(self) -> None:
        self._envs.clear()


def make_env(config: Config, envs: Optional[EnvCache] = None):
    """The env ``config.env`` names, or ``None`` for a test problem; from ``envs`` when it
    holds one for the same name and options (and kept there), else built.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    import envs as envs_pkg

    if config.env in TEST_PROBLEMS:
        return None
    if config.env not in envs_pkg.registered_names():
        raise ConfigError(
            f"config.env: got {config.env!r}; allowed: "
            f"{' | '.join(sorted(envs_pkg.registered_names()) + sorted(TEST_PROBLEMS))}"
        )
    key = _env_key(config)
    env = None if envs is None else envs.get(key)
    if env is None:
        try:
            env = envs_pkg.make(config.env, **config.env_options)
        except ConfigError:  # the env's own: names the option and its allowed values
            raise
        except TypeError as e:
            raise ConfigError(f"config.env_options: {e}") from None
        except ValueError as e:
            raise ConfigError(f"config.env_options: {e}") from None
        if envs is not None:
            envs.put(key, env)
    return env


def _env_key(config: Config) -> str:
    return json.dumps([config.env, config.env_options], sort_keys=True, default=str)


def resolve_defaults(config: Config, envs: Optional[EnvCache] = None) -> Config:
    """``config`` with its env-family fields (``policy``, ``obs_norm``, ``variation``, ``F``,
    ``CR``, ``sigma``) filled from the env's ``recommended`` settings where they are ``None``,
    and an MP-MuJoCo env's ``backend`` (absent or ``"auto"``) replaced by the one it runs on and
    its ``solver_preset`` made explicit: results and checkpoints then name the physics, and a
    resume on another machine, or after the default preset changes, keeps it. Idempotent."""
    env = make_env(config, envs)
    if env is None:
        return config if config.is_resolved else config.with_defaults(None)
    resolved = dict(config.env_options)
    backend = getattr(env, "backend", None)
    if backend is not None and resolved.get("backend", "auto") == "auto":
        resolved["backend"] = backend
    preset = getattr(env, "solver_preset", None)
    if preset is not None and "solver_preset" not in resolved:
        resolved["solver_preset"] = preset
    if resolved != config.env_options:
        config = config.replace(env_options=resolved)
        if envs is not None:
            envs.put(_env_key(config), env)  # the same env under its resolved options: built once
    return config if config.is_resolved else config.with_defaults(getattr(env, "recommended", None))


def problem_key(config: Config) -> str:
    """The cache key of the problem a resolved config (``resolve_defaults``) names: the JSON of
    its structural fields."""
    d = config.to_dict()
    return json.dumps({k: d[k] for k in PROBLEM_FIELDS}, sort_keys=True)


def build_problem(config: Config, envs: Optional[EnvCache] = None) -> Problem:
    """The problem a config names: a registered env (with its policy) or a test problem.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    return build_resolved(resolve_defaults(config, envs), envs)


def build_resolved(config: Config, envs: Optional[EnvCache] = None) -> Problem:
    """``build_problem`` of a config ``resolve_defaults`` has already resolved."""
    env = make_env(config, envs)
    if env is None:
        try:
            return TEST_PROBLEMS[config.env](**config.env_options)
        except TypeError as e:
            raise ConfigError(f"config.env_options: {e}") from None
    low = getattr(env, "min_horizon", 1)
    if config.horizon is not None and config.horizon < low:
        why = getattr(env, "min_horizon_reason", "")
        raise ConfigError(
            f"config.horizon: got {config.horizon}; allowed: None (the env's default, {env.default_horizon}) "
            f"or an integer >= {low} for {env.name}{' ' + why if why else ''}"
        )
    problem = env_problem(
        env,
        horizon=config.horizon,
        episodes_per_member=config.episodes_per_member,
        hidden_sizes=config.hidden_sizes,
        activation=config.activation,
        init_scale=config.init_scale,
        policy=config.policy,
    )
    # What a run from a config also records: the env family's recommended settings and the
    # MP-MuJoCo solver settings (results.json's problem.solver).
    solver = getattr(env, "solver_settings", None)
    return dataclasses.replace(problem, recommended=dict(getattr(env, "recommended", {})),
                               solver=None if solver is None else dict(solver))
