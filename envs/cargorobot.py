"""MP-CargoRobot: a pure-JAX toy of the paper's motivating example (§1, Fig. 1, Table 3; docs/method.md §9).

The whole definition (observation, reset, dynamics, the per-step objective terms and the
normalisation table) is docs/envs.md, "MP-CargoRobot (`envs/cargorobot.py`)".
"""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp

from envs.base import Env, ObjectiveSpec, State

# ---- constants (SI-ish units: m, s, rad) ------------------------------------------------------
DT = 0.05  # s per step
HORIZON = 50  # steps (2.5 s)
F_MAX = 4.0  # max throttle force per unit (1 + m) mass: terminal speed 2 / (1 + m)
DRAG = 2.0  # linear drag (1/s): velocity time constant 0.5 s
STIFF = 40.0  # tilt spring (1/s^2)
DAMP = 4.0  # tilt damping (1/s)
KAPPA = 1.0  # tilt per unit acceleration
ROUGH = 2.0  # road roughness per unit speed
ROAD_FREQ = 2.0  # road bump spatial frequency (rad/m)
NOISE = 0.05  # reset noise half-width on theta (rad) and omega (rad/s)
X_SCALE = 5.0  # observation scale of x (m); full throttle travels about 4 m

OBJECTIVE_NAMES: Tuple[str, ...] = ("speed", "capacity", "energy", "stability")
OBJECTIVES: Tuple[ObjectiveSpec, ...] = (
    ObjectiveSpec("speed", party=0, low=0.0, high=1.65),
    ObjectiveSpec("capacity", party=0, low=0.0, high=1.0),
    ObjectiveSpec("energy", party=1, low=-2.0, high=0.0),
    ObjectiveSpec("stability", party=1, low=-0.2, high=0.0),
)


class CargoRobotEnv(Env):
    """MP-CargoRobot env; its definition is docs/envs.md, "MP-CargoRobot (`envs/cargorobot.py`)"."""

    name = "mp_cargorobot"
    objectives = OBJECTIVES
    party_names = ("efficiency", "safety")
    action_size = 2
    num_actions = None
    default_horizon = HORIZON
    aggregation = "mean"
    report_raw_units = False
    # Measured at N = 64, G = 300, 3 seeds (docs/results.md, "Choosing the defaults"): mppn's
    # front MPHV 0.641 with observation normalisation and DE against 0.622 with the paper's
    # settings, and best speeds 0.68-1.56 against 0.56-1.45.
    recommended = {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.5, "CR": 0.9}

    def _obs(self, d) -> jax.Array:
        phase = ROAD_FREQ * d["x"]
        return jnp.stack(
            [
                d["x"] / X_SCALE,
                d["v"],
                d["theta"],
                d["omega"],
                d["m"],
                d["t"].astype(jnp.float32) / HORIZON,
                jnp.sin(phase),
                jnp.cos(phase),
            ]
        ).astype(jnp.float32)

    @staticmethod
    def _metrics(reward: jax.Array):
        return {n: reward[i] for i, n in enumerate(OBJECTIVE_NAMES)}

    def reset(self, key: jax.Array) -> State:
        noise = jax.random.uniform(key, (2,), jnp.float32, -NOISE, NOISE)
        zero = jnp.zeros((), jnp.float32)
        data = {
            "x": zero,
            "v": zero,
            "theta": noise[0],
            "omega": noise[1],
            "m": zero,
            "t": jnp.zeros((), jnp.int32),
        }
        reward = jnp.zeros((len(OBJECTIVES),), jnp.float32)
        return State(
            data=data,
            obs=self._obs(data),
            reward=reward,
            done=zero,
            metrics=self._metrics(reward),
            info={},
        )

    def step(self, state: State, action: jax.Array) -> State:
        a = jnp.clip(jnp.reshape(jnp.asarray(action, jnp.float32), (2,)), -1.0, 1.0)
        d = state.data
        m = jnp.where(d["t"] == 0, 0.5 * (a[0] + 1.0), d["m"])
        u = a[1]
        acc = u * F_MAX / (1.0 + m) - DRAG * d["v"]
        v = jnp.maximum(d["v"] + DT * acc, 0.0)
        x = d["x"] + DT * v
        acc = (v - d["v"]) / DT  # realised acceleration (braking at rest does not tilt)
        lever = (1.0 + m) ** 2
        bump = ROUGH * d["v"] * jnp.sin(ROAD_FREQ * d["x"])
        theta_dd = -STIFF * d["theta"] - DAMP * d["omega"] - lever * (KAPPA * acc + bump)
        omega = d["omega"] + DT * theta_dd
        theta = d["theta"] + DT * omega
        reward = jnp.stack([v, m, -(u**2) * (1.0 + m), -jnp.abs(theta)]).astype(jnp.float32)

        # done never becomes 1 here (no early termination), but honour the contract anyway.
        active = state.done < 0.5
        new = {"x": x, "v": v, "theta": theta, "omega": omega, "m": m, "t": d["t"] + 1}
        data = jax.tree.map(lambda n, o: jnp.where(active, n, o), new, d)
        reward = jnp.where(active, reward, jnp.zeros_like(reward))
        return State(
            data=data,
            obs=self._obs(data),
            reward=reward,
            done=state.done,
            metrics=self._metrics(reward),
            info=state.info,
        )


def make() -> CargoRobotEnv:
    """The env of ``envs.make("mp_cargorobot", ...)`` (no options)."""
    return CargoRobotEnv()
