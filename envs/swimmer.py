"""MP-Swimmer on MJX (docs/method.md §9; paper App. C eq. 26–29).

Model: brax's ``swimmer.xml`` (Gym v4 model: timestep 0.01, viscosity 0.1, density 4000,
``frame_skip = 4``, so ``dt = 0.04`` s per control step), observation
``concat(qpos[2:], qvel)`` (8), v4 reset noise ``qpos0 + U(±0.1)``, ``qvel = U(±0.1)``,
actions in ``[-1, 1]`` (the ctrl range, gear 150). No contacts (only the two joint limits).

Objectives (per-step, episode mean over the horizon; all maximised). Velocities are of the
front body (``torso``, whose origin is ``qpos[0:2]``, the point v4 uses for its reward), by
finite difference of ``qpos[0:2]`` over the control step (not of ``xpos``, which after
``mj_step`` lags one substep; see MP-Hopper):

=======  ==================  =============================================================
party    name                per-step term
=======  ==================  =============================================================
eff      ``forward_speed``   ``|v_x|``: ``|x_after − x_before| / dt`` (eq. 28, absolute value
                             kept literally, docs/method.md §9)
eff      ``lateral_speed``   ``−|v_y|``: ``|y_after − y_before| / dt`` (eq. 29; the paper's
                             "vertical y" is the in-plane lateral axis of the swimmer)
safety   ``energy``          ``−α ‖a‖²`` in actuator units with ``α = 1e-4`` (v4's
                             ``ctrl_cost_weight``; 2 actuators with range ±1, so
                             ``−2e-4 ≤ term ≤ 0``) (eq. 26)
safety   ``angular_speed``   ``−|ω|``, ``ω = qvel[2]`` after the step: the yaw rate of the
                             ``rot`` hinge, i.e. the front body's angular velocity (eq. 27)
=======  ==================  =============================================================

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 8``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). The ``"fast"`` preset, the settings of every run before solver presets existed (the
committed grid included), and how it was chosen:

Fast preset: ``{"iterations": 2, "ls_iterations": 4}`` (XML: ``iterations = 8``,
``ls_iterations = 50``; Newton, pyramidal cone, Euler). The only constraints are the two joint
limits (±100°); with 1 iteration the trajectory departs from the XML default once a limit is
hit (MuJoCo C, 8 seeds x 200 random control steps: max ``|Δqpos|`` 0.22; 0 over 20 steps), with
2 it is bit-identical over the same 8 x 200 steps, at 4 % lower MJX CPU throughput (18.2k vs
19.0k env-steps/s, batch 64). Measured with these settings (one-off script, key 0, the 20
uniform-random control steps of ``tests/test_mujoco_envs.py``): MJX (float32) vs MuJoCo C
(float64, same tuned settings) max error qpos 7.7e-7, qvel 4.3e-6, terms 2.4e-6 (tolerances
1e-3 / 1e-2 / 1e-2); tuned vs XML-default settings, both in MuJoCo C over the same 20 steps:
max ``|Δqpos|`` 0. Compile (2 shared CPU cores): ``jit(reset)`` 9 s,
``jit(step)`` 11 s (15 s / 16 s under heavier load).

The installed ``low`` / ``high`` follow ``NORMALISATION`` in ``envs/mujoco_base.py``
(values and sources: docs/envs.md). The earlier table, kept for its measurements:
``low`` / ``high`` (episode means over T = 1000 steps, reset key 0), measured once with a
one-off script (not kept in the repo) on these solver settings, as for MP-Hopper: the zero
action, 64 random MLP policies (``env_problem(env, horizon=1000, hidden_sizes=(64, 64))``), and
31 open-loop sequences (constants, alternating constants, square waves and phase-lagged sines of
period 8–64 steps). Values rounded outward:

==================  =======  =====  =======================================================
objective           low      high   how
==================  =======  =====  =======================================================
forward_speed       0.0      1.2    low: worst 0.012 (constant -0.5; zero action 0.027, the
                                     reset velocity decaying); high: best 1.174 (sine, period
                                     32, lag π); MLPs: median 0.05, best 0.82. The per-step
                                     ``|v_x|`` counts the body's wiggle, not only net travel
lateral_speed       -2.0     0.0    low: worst -1.97 (square wave, period 32, alternating);
                                     MLPs: median -0.08, worst -1.82; high: no drift
energy              -0.0002  0.0    analytic (``|a| = 1`` on both joints / zero); MLPs:
                                     -1.1e-4 … 0
angular_speed       -2.2     0.0    low: worst -2.13 (sine, period 64, lag π/2); MLPs:
                                     median -0.11, worst -2.07; high: no rotation
==================  =======  =====  =======================================================
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy, root_speeds


class Swimmer(MujocoEnv):
    name = "mp_swimmer"
    xml = "swimmer.xml"
    frame_skip = 4
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 2, "ls_iterations": 4}}
    reset_noise = (0.1, 0.1)
    alpha = 1e-4
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.0, high=2.0),
        ObjectiveSpec("lateral_speed", party=0, low=-2.1, high=0.0),
        ObjectiveSpec("energy", party=1, low=-0.0002, high=0.0),
        ObjectiveSpec("angular_speed", party=1, low=-2.4, high=0.0),
    )

    def observe(self, p):
        return jnp.concatenate([p.qpos[2:], p.qvel])

    def terms(self, before, after, ctrl, info):
        # Root slides at the torso origin: qpos[0:2] is the torso's (x, y), exactly.
        speed = root_speeds(before, after, self.dt)  # (|v_x|, |v_y|) of the front body
        return {
            "forward_speed": speed[0],
            "lateral_speed": -speed[1],
            "energy": energy(ctrl, self.alpha),
            "angular_speed": -jnp.abs(after.qvel[2]),
        }


def make(**options) -> Swimmer:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return Swimmer(**options)
