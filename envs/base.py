"""Environment interface shared by every multi-party env (mujoco_playground / brax style).

An env is a pure-JAX object: ``reset(key) -> State`` and ``step(state, action) -> State``.
``State.reward`` is the per-step objective vector ``(num_objectives,)`` already converted to
"reward to maximise" (docs/method.md §1: costs enter as negatives, once, here at the env boundary);
``State.metrics`` holds the same per-objective terms by name. How per-step rewards become an
episode objective is declared by ``Env.aggregation`` (``"mean"``: episode mean over the steps
before ``done``, docs/method.md §9; ``"sum"``: episode sum, used by MP-FTN whose reward is already the
discounted leaf value).
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any, Dict, Optional, Tuple

import jax
import numpy as np
from flax import struct

from envs.errors import ConfigError, UnknownEnvOption


def option_error(message: str, unknown_key: bool = False) -> Exception:
    """The error of a bad env option: a ``ConfigError`` (``envs.errors``) whose one-line
    ``message`` names the field and its allowed values. ``unknown_key``: one that is also a
    ``TypeError``, what Python raises for an unexpected keyword argument."""
    return UnknownEnvOption(message) if unknown_key else ConfigError(message)


def bad_option(option: str, value: Any, allowed: str) -> Exception:
    """``config.env_options.<option>: got <value>; allowed: <allowed>`` as a ``ConfigError``."""
    return option_error(f"config.env_options.{option}: got {value!r}; allowed: {allowed}")


@struct.dataclass
class State:
    """Env state pytree.

    Attributes:
        data: physics / env-internal state (any pytree).
        obs: observation, shape ``(observation_size,)``.
        reward: per-step objective vector, shape ``(num_objectives,)``; every entry is maximised.
        done: scalar float, 1.0 once the episode has ended (later steps add nothing).
        metrics: per-objective terms by name (same values as ``reward``) and extra diagnostics.
        info: anything else (e.g. step counter).
    """

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: Dict[str, jax.Array] = struct.field(default_factory=dict)
    info: Dict[str, Any] = struct.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class ObjectiveSpec:
    """Per-objective metadata (docs/method.md §1).

    Attributes:
        name: objective name, also the key of its term in ``State.metrics``.
        party: index of the party that owns this objective (0 = efficiency, 1 = safety, ...).
        low: value a useless policy gets; the HV reference in raw units.
        high: a good value; ``(f - low) / (high - low)`` is the normalised objective.
    """

    name: str
    party: int
    low: float
    high: float


class Env:
    """Base class of a multi-party environment.

    Subclasses set the class/instance attributes below and implement ``reset`` and ``step``.

    Attributes:
        name: registry name.
        objectives: tuple of ``ObjectiveSpec``, one per objective.
        party_names: names of the parties, indexed by ``ObjectiveSpec.party``.
        action_size: number of action dimensions (continuous) or 1 (discrete).
        num_actions: for discrete envs the number of choices, else ``None``.
        default_horizon: horizon used when the config does not set one.
        min_horizon: the shortest horizon that makes a run meaningful (``build_problem``
            refuses a shorter ``config.horizon``); ``min_horizon_reason`` says why, e.g.
            ``"depth 5 (a leaf is 5 steps away)"``.
        aggregation: ``"mean"`` or ``"sum"`` (see module docstring).
        report_raw_units: whether HV-type metrics are reported in raw objective units.
        recommended: the env family's defaults for the ``Config`` fields that are ``None``
            (``policy``, ``obs_norm``, ``variation``, ``F``, ``CR``, ``sigma``), chosen from
            measurements (README, "Defaults per env family"); what is not named here takes the
            paper's settings.
    """

    name: str = "env"
    objectives: Tuple[ObjectiveSpec, ...] = ()
    party_names: Tuple[str, ...] = ("efficiency", "safety")
    action_size: int = 1
    num_actions: Optional[int] = None
    default_horizon: int = 100
    min_horizon: int = 1
    min_horizon_reason: str = ""
    aggregation: str = "mean"
    report_raw_units: bool = False
    recommended: Dict[str, Any] = {}

    def reset(self, key: jax.Array) -> State:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        raise NotImplementedError

    def split_over(self, num_shards: int):
        """A context in which ``reset``/``step`` are traced for one of ``num_shards`` parts of
        the population that run at the same time (one per device); envs whose physics runs on
        the host use it to share their threads. Default: nothing changes."""
        return contextlib.nullcontext()

    # ---- derived metadata -------------------------------------------------------------
    @property
    def num_objectives(self) -> int:
        return len(self.objectives)

    @property
    def discrete(self) -> bool:
        return self.num_actions is not None

    @property
    def partition(self) -> Tuple[Tuple[int, ...], ...]:
        """Objective indices per party, e.g. ``((0, 1), (2, 3))``."""
        num_parties = max(o.party for o in self.objectives) + 1
        return tuple(
            tuple(i for i, o in enumerate(self.objectives) if o.party == k) for k in range(num_parties)
        )

    @property
    def low(self) -> np.ndarray:
        return np.array([o.low for o in self.objectives], dtype=np.float32)

    @property
    def high(self) -> np.ndarray:
        return np.array([o.high for o in self.objectives], dtype=np.float32)

    @property
    def objective_names(self) -> Tuple[str, ...]:
        return tuple(o.name for o in self.objectives)

    @property
    def observation_size(self) -> int:
        """Observation size via ``jax.eval_shape`` (no computation)."""
        shape = jax.eval_shape(self.reset, jax.random.key(0)).obs.shape
        return int(shape[-1])

    def pareto_front(self) -> Optional[np.ndarray]:
        """The true Pareto front in raw objective units, when known; else ``None``."""
        return None
