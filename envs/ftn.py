"""MP-FTN: Fruit Tree Navigation (Yang et al. 2019) as a pure-JAX multi-party env (docs/method.md §9).

The whole definition (observation, reset, dynamics, the per-step objective terms and the
normalisation table) is docs/envs.md, "MP-FTN (`envs/ftn.py`)".
"""

from __future__ import annotations

import json
import math
import numbers
import os
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env, ObjectiveSpec, State, bad_option

OBJECTIVE_NAMES: Tuple[str, ...] = ("protein", "carbs", "fats", "vitamins", "minerals", "water")
DEPTHS: Tuple[int, ...] = (5, 6, 7)
_DATA_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "fruit_tree.json")


def load_fruits(depth: int) -> np.ndarray:
    """The ``(2**depth, 6)`` undiscounted fruit table of the tree of ``depth`` (float64)."""
    _check_depth(depth)
    with open(_DATA_PATH, "r", encoding="utf-8") as f:
        table = json.load(f)["fruits"][str(depth)]
    fruits = np.asarray(table, dtype=np.float64)
    if fruits.shape != (2**depth, len(OBJECTIVE_NAMES)):
        raise ValueError(f"mp_ftn: fruit table for depth {depth} has shape {fruits.shape}")
    return fruits


def _check_depth(depth) -> None:
    if isinstance(depth, bool) or not isinstance(depth, numbers.Integral) or int(depth) not in DEPTHS:
        raise bad_option("depth", depth, f"{', '.join(map(str, DEPTHS))} (mp_ftn's tree depths)")


def _check_gamma(gamma) -> None:
    ok = (
        not isinstance(gamma, bool)
        and isinstance(gamma, numbers.Real)
        and math.isfinite(float(gamma))
        and 0.0 < float(gamma) <= 1.0
    )
    if not ok:
        raise bad_option("gamma", gamma, "a number in (0, 1] (mp_ftn's discount)")


class FruitTreeEnv(Env):
    """MP-FTN env; its definition is docs/envs.md, "MP-FTN (`envs/ftn.py`)".

    Args:
        depth: tree depth, 5, 6 or 7.
        gamma: discount in (0, 1]; the leaf fruit is scaled by ``gamma**(depth - 1)``.
    """

    name = "mp_ftn"
    party_names = ("macronutrients", "micronutrients")
    action_size = 1
    num_actions = 2
    aggregation = "sum"
    report_raw_units = True
    # The paper's settings (measured at d = 7, N = 64, G = 300, 3 seeds: mppn's front MPHV 227
    # with them, 211 with observation normalisation, whose running statistics of a one-hot
    # position help nothing; docs/results.md, "Choosing the defaults").
    recommended = {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9}

    def __init__(self, depth: int = 6, gamma: float = 0.99):
        _check_depth(depth)
        _check_gamma(gamma)
        self.depth = int(depth)
        self.gamma = float(gamma)
        self.default_horizon = self.depth
        # A leaf (the only reward) is ``depth`` actions away: a shorter horizon scores 0.
        self.min_horizon = self.depth
        self.min_horizon_reason = f"depth {self.depth} (a leaf is {self.depth} steps away)"
        self._scale = self.gamma ** (self.depth - 1)
        self._front = self._scale * load_fruits(self.depth)  # float64, objective units
        self._fruits = jnp.asarray(self._front, dtype=jnp.float32)
        highs = self._front.max(axis=0)
        self.objectives = tuple(
            ObjectiveSpec(name=n, party=0 if i < 3 else 1, low=0.0, high=float(highs[i]))
            for i, n in enumerate(OBJECTIVE_NAMES)
        )

    # ---- helpers -------------------------------------------------------------------------
    def _obs(self, row: jax.Array, path: jax.Array) -> jax.Array:
        return jnp.concatenate([jax.nn.one_hot(row, self.depth + 1, dtype=jnp.float32), path])

    def _metrics(self, reward: jax.Array):
        return {n: reward[i] for i, n in enumerate(OBJECTIVE_NAMES)}

    # ---- API -----------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> State:
        del key  # deterministic
        row = jnp.zeros((), jnp.int32)
        data = {
            "row": row,
            "col": jnp.zeros((), jnp.int32),
            "t": jnp.zeros((), jnp.int32),
            "path": jnp.zeros((self.depth,), jnp.float32),
        }
        reward = jnp.zeros((len(OBJECTIVE_NAMES),), jnp.float32)
        return State(
            data=data,
            obs=self._obs(row, data["path"]),
            reward=reward,
            done=jnp.zeros((), jnp.float32),
            metrics=self._metrics(reward),
            info={},
        )

    def step(self, state: State, action: jax.Array) -> State:
        a = jnp.clip(jnp.reshape(jnp.asarray(action), (-1,))[0].astype(jnp.int32), 0, 1)
        d = state.data
        active = state.done < 0.5
        row = jnp.minimum(d["row"], self.depth - 1)  # always a valid index; only used when active
        new_row = d["row"] + 1
        new_col = 2 * d["col"] + a
        new_path = d["path"].at[row].set(2.0 * a.astype(jnp.float32) - 1.0)
        at_leaf = new_row >= self.depth
        fruit = jnp.take(self._fruits, new_col, axis=0, mode="clip")
        reward = jnp.where(active & at_leaf, fruit, jnp.zeros_like(fruit))
        data = {
            "row": jnp.where(active, new_row, d["row"]),
            "col": jnp.where(active, new_col, d["col"]),
            "t": jnp.where(active, d["t"] + 1, d["t"]),
            "path": jnp.where(active, new_path, d["path"]),
        }
        done = jnp.where(active, at_leaf.astype(jnp.float32), jnp.ones((), jnp.float32))
        return State(
            data=data,
            obs=self._obs(data["row"], data["path"]),
            reward=reward,
            done=done,
            metrics=self._metrics(reward),
            info=state.info,
        )

    def pareto_front(self) -> np.ndarray:
        """All ``2**d`` leaves, ``gamma**(d-1) * fruit`` (float64), each one Pareto-optimal."""
        return self._front.copy()


def make(*, depth: int = 6, gamma: float = 0.99) -> FruitTreeEnv:
    """The env of ``envs.make("mp_ftn", ...)``."""
    return FruitTreeEnv(depth=depth, gamma=gamma)
