"""From a config to the problem it names: the env (with its options), its recommended settings
and the policy around it.

Envs are cached per name and options (building one may load a MuJoCo model or compile a
native handler); problems are cached with their compiles by :class:`mppn_jax.runner.compile.CompileCache`,
keyed by :func:`problem_key`.
"""

from __future__ import annotations

import collections
import json
from typing import Any

from mppn_jax.runner.config import Config, ConfigError
from mppn_jax.core.problems import TEST_PROBLEMS, Problem
from mppn_jax.rl.rollout import env_problem

# The config fields that make the problem: runs that differ only in others (seed,
# generations, numeric knobs) share one problem, and with it its engine and compiles.
PROBLEM_FIELDS = ("env", "env_options", "horizon", "episodes_per_member", "hidden_sizes", "activation", "init_scale",
                  "policy")
# Envs kept (least recently used dropped first); a handful covers any sweep.
ENV_CACHE_SIZE = 16
_ENVS: "collections.OrderedDict[str, Any]" = collections.OrderedDict()


def make_env(config: Config):
    """The env ``config.env`` names (cached per name and options), or ``None`` for a test problem.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    import envs

    if config.env in TEST_PROBLEMS:
        return None
    if config.env not in envs.registered_names():
        raise ConfigError(
            f"config.env: got {config.env!r}; allowed: "
            f"{' | '.join(sorted(envs.registered_names()) + sorted(TEST_PROBLEMS))}"
        )
    key = _env_key(config)
    if key not in _ENVS:
        try:
            _ENVS[key] = envs.make(config.env, **config.env_options)
        except ConfigError:  # the env's own: names the option and its allowed values
            raise
        except TypeError as e:
            raise ConfigError(f"config.env_options: {e}") from None
        except ValueError as e:
            raise ConfigError(f"config.env_options: {e}") from None
        while len(_ENVS) > ENV_CACHE_SIZE:
            _ENVS.popitem(last=False)
    _ENVS.move_to_end(key)
    return _ENVS[key]


def _env_key(config: Config) -> str:
    return json.dumps([config.env, config.env_options], sort_keys=True, default=str)


def resolve_defaults(config: Config) -> Config:
    """``config`` with its env-family fields (``policy``, ``obs_norm``, ``variation``, ``F``,
    ``CR``, ``sigma``) filled from the env's ``recommended`` settings where they are ``None``,
    and an MP-MuJoCo env's ``backend`` (absent or ``"auto"``) replaced by the one it runs on and
    its ``solver_preset`` made explicit: results and checkpoints then name the physics, and a
    resume on another machine, or after the default preset changes, keeps it."""
    env = make_env(config)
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
        _ENVS[_env_key(config)] = env  # the same env under its resolved options: built once
    return config if config.is_resolved else config.with_defaults(getattr(env, "recommended", None))


def problem_key(config: Config) -> str:
    """The cache key of the problem ``config`` names: the JSON of its structural fields."""
    d = resolve_defaults(config).to_dict()
    return json.dumps({k: d[k] for k in PROBLEM_FIELDS}, sort_keys=True)


def build_problem(config: Config) -> Problem:
    """The problem a config names: a registered env (with its policy) or a test problem.

    Raises:
        ConfigError: unknown name or bad option, naming the field.
    """
    config = resolve_defaults(config)
    env = make_env(config)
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
    problem.info["recommended"] = dict(getattr(env, "recommended", {}))
    if getattr(env, "solver_settings", None) is not None:  # MP-MuJoCo: results.json's problem.solver
        problem.info["solver"] = dict(env.solver_settings)
    return problem
