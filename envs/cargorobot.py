"""MP-CargoRobot: a pure-JAX toy of the paper's motivating example (§1, Fig. 1, Table 3; docs/method.md §9).

A robot drives along a 1-D bumpy track carrying a payload it chooses. The efficiency party
wants it fast and loaded; the safety party wants it frugal and the payload steady.

Actions (continuous, ``action_size = 2``, the env clips to ``[-1, 1]``):
    ``a[0]`` chooses the payload ``m = (a[0] + 1) / 2`` in ``[0, 1]``. It is latched on the
    first step (``t = 0``) and ignored afterwards.
    ``a[1]`` is the throttle ``u`` in ``[-1, 1]`` (negative = braking; the robot cannot reverse).

State ``data``: position ``x``, velocity ``v >= 0``, payload tilt ``theta``, tilt rate ``omega``,
payload ``m``, step counter ``t`` (int32). Reset: ``x = v = m = t = 0`` and
``theta, omega ~ U(-NOISE, NOISE)`` drawn from the key (the only randomness).

Dynamics, one step of ``DT`` seconds, semi-implicit Euler (``m`` is the latched payload)::

    acc_cmd  = u * F_MAX / (1 + m) - DRAG * v                     # heavier -> slower
    v'       = max(v + DT * acc_cmd, 0)                            # brakes, never reverses
    x'       = x + DT * v'
    acc      = (v' - v) / DT                                       # realised acceleration
    lever    = (1 + m)**2                                          # heavier, taller stack
    bump     = ROUGH * v * sin(ROAD_FREQ * x)                      # road roughness ~ speed
    theta_dd = -STIFF * theta - DAMP * omega - lever * (KAPPA * acc + bump)
    omega'   = omega + DT * theta_dd
    theta'   = theta + DT * omega'

The tilt dynamics are a damped spring (natural frequency ``sqrt(STIFF) = 6.3 rad/s``, damping
ratio 0.32) driven by the inertial force of acceleration and by road bumps whose amplitude
grows with speed; ``ROAD_FREQ * v <= 4 rad/s`` stays below resonance, so sway grows
monotonically with speed. Both drives are scaled by ``(1 + m)**2``: a heavier load is also
stacked higher.

Per-step objectives (``reward``, all maximised; the episode objective is their mean over the
horizon, ``aggregation = "mean"``, ``default_horizon = 50`` steps = 2.5 s; no early
termination, ``done`` stays 0 and the engine stops at its horizon):

    ======  ==========  ============================  =====
    party   name        per-step term                 range
    ======  ==========  ============================  =====
    0 eff   speed       ``v'``                        [0, 2)
    0 eff   capacity    ``m``                         [0, 1]
    1 saf   energy      ``-u**2 * (1 + m)``           [-2, 0]
    1 saf   stability   ``-|theta'|``                 <= 0
    ======  ==========  ============================  =====

Trade-offs: more payload -> lower speed (same throttle), more energy, more sway; more throttle
-> more speed, more energy, more sway (acceleration transient and bumps); zero throttle is
(nearly) perfectly safe (energy 0, only the decaying reset wobble) and useless for speed.
Capacity is free for the safety party at zero throttle, so the safe corner of the front is a
segment in ``m``.

``low`` / ``high`` (episode means over 50 steps) were measured once with a one-off script (not
kept in the repo): constant actions on an 11 x 21 grid of ``(a[0], a[1])``, 256 uniform-random
action sequences, and throttle square / on-off waves of 0.3-2 Hz with ``m = 1`` (the tilt
resonance is about 1 Hz), each averaged over 16 reset keys; values then rounded outward:

    ==========  ======  =====  =========================================================
    objective   low     high   how
    ==========  ======  =====  =========================================================
    speed       0.0     1.65   low: zero throttle; high: u = 1, m = 0 gives 1.642
                                (analytic bound 2.0 is the terminal speed, never reached)
    capacity    0.0     1.0    analytic (m in [0, 1])
    energy      -2.0    0.0    analytic (|u| = 1 with m = 1 every step / zero throttle)
    stability   -0.2    0.0    low: worst measured policy, a 1 Hz full-throttle square wave
                               with m = 1 (-0.175); constant u = 1, m = 1 gives -0.134,
                               random policies >= -0.057. high: zero throttle gives -0.003
                               (decaying reset wobble only; 0 without reset noise).
    ==========  ======  =====  =========================================================

Measured per-objective means for constant actions (16 keys):

    =====  =====  =====  ========  ==========  =========
    m      u      speed  capacity  energy      stability
    =====  =====  =====  ========  ==========  =========
    0      0.5    0.821  0         -0.25       -0.034
    0      1      1.642  0         -1.0        -0.077
    0.5    1      1.095  0.5       -1.5        -0.114
    1      0.5    0.411  1         -0.5        -0.076
    1      1      0.821  1         -2.0        -0.134
    any    <= 0   0      m         -u^2(1+m)   -0.003
    =====  =====  =====  ========  ==========  =========

Observation (size 8, float32): ``(x / X_SCALE, v, theta, omega, m, t / HORIZON,
sin(ROAD_FREQ * x), cos(ROAD_FREQ * x))``; the road phase lets a policy anticipate bumps and
``t / HORIZON = 0`` marks the step that latches the payload.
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
    """MP-CargoRobot env; see the module docstring."""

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
