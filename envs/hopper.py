"""MP-Hopper on MJX (docs/method.md §9; paper App. C eq. 18–21).

Model: brax's ``hopper.xml`` (Gym v4 model: timestep 0.002, ``frame_skip = 4``, so
``dt = 0.008`` s per control step; brax moved ``rootx``/``rootz`` to the torso origin, so
``qpos[1]`` is the torso height *offset* from 1.25 m, not Gym's absolute height), observation
``concat(qpos[1:], clip(qvel, -10, 10))`` (11), v4 reset noise ``qpos0 + U(±5e-3)``,
``qvel = U(±5e-3)``, actions in ``[-1, 1]`` (the ctrl range, gear 200). No early termination
(docs/method.md §9): a policy that falls stays down until the horizon (see Collisions below).

Objectives (per-step, episode mean over the horizon; all maximised). The torso's ``x`` and
``z`` are read from the root slides ``qpos[0]``, ``qpos[1]`` (they sit at the torso origin, so
this is the torso's position exactly, as v4 does), not from ``xpos``: after ``mj_step`` the
position-stage fields (``xpos``) still hold the kinematics of the state before the last
substep, so a difference of ``xpos`` across one control step would cover ``frame_skip − 1``
substeps on the first step after a reset and lag by one substep afterwards.

=======  ==================  =============================================================
party    name                per-step term
=======  ==================  =============================================================
eff      ``forward_speed``   ``|v_x|`` of the torso: ``|x_after − x_before| / dt`` (eq. 20;
                             the paper's absolute value is kept literally, docs/method.md §9)
eff      ``vertical_speed``  ``−|v_z|`` of the torso, ``|z_after − z_before| / dt`` (eq. 21;
                             the paper's "y" is the vertical axis of the planar task)
safety   ``pitch``           ``−|θ|`` with ``θ = qpos[2]`` (the ``rooty`` hinge: torso pitch,
                             the project's reading (docs/method.md §9) of the paper's "z-axis angle", eq. 18), wrapped to
                             ``(−π, π]`` so it is the torso's orientation, not a winding count
safety   ``energy``          ``−α ‖a‖²`` in actuator units with ``α = 1e-3`` (v4's
                             ``ctrl_cost_weight``; ctrl range ±1, so ``−3e-3 ≤ term ≤ 0``;
                             the scale does not matter downstream, objectives are normalised
                             with the table below) (eq. 19)
=======  ==================  =============================================================

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 4``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). The ``"fast"`` preset, the settings of every run before solver presets existed (the
committed grid included), and how it was chosen:

Fast preset: ``{"iterations": 3, "ls_iterations": 4}`` (XML: ``iterations = 4``,
``ls_iterations = 50``; Newton, pyramidal cone, Euler). ``iterations = 1`` (MP-HalfCheetah's
choice) moved the trajectory visibly (tuned vs XML default in MuJoCo C, 20 random control
steps: max ``|Δqpos|`` 7e-2 on the test key, up to 8e-2 over 8 seeds, 0.35 over 100 steps),
while 1, 2 and 3 iterations ran at the same MJX CPU throughput within noise (about 12–13k
env-steps/s, batch 64, 2 shared cores). Measured with these settings (one-off script, key 0,
the 20 uniform-random control steps of ``tests/test_mujoco_envs.py``): MJX (float32) vs MuJoCo C
(float64, same tuned settings) max error qpos 4.2e-8, qvel 2.2e-6, terms 7.9e-7 (tolerances
1e-3 / 1e-2 / 1e-2); tuned vs XML-default settings, both in MuJoCo C over the same 20 steps:
max ``|Δqpos|`` 0 (bit-identical; 8 seeds x 200 steps: at most 2.8e-4, against a chaos floor —
the effect of a 1e-7 change of the initial qpos — of 2e-5). Compile (2 shared CPU cores): ``jit(reset)``
12 s, ``jit(step)`` 12 s (18 s / 21 s under heavier load).

Collisions: brax's ``hopper.xml`` lets only the foot touch the floor (Gym's v4 model lets every
geom collide; brax relies on the healthy-termination). With no early termination a fallen
hopper's torso and thigh pass through the floor and it keeps swinging about its foot; this is
why the zero action still scores ``forward_speed ≈ 0.35`` and ``pitch ≈ −2.0`` over 1000 steps.

The installed ``low`` / ``high`` follow ``NORMALISATION`` in ``envs/mujoco_base.py``
(values and sources: docs/envs.md). The earlier table, kept for its measurements:
``low`` / ``high`` (episode means over T = 1000 steps, reset key 0) were measured once with a
one-off script (not kept in the repo) on these solver settings: the zero action, 64 random MLP
policies (``env_problem(env, horizon=1000, hidden_sizes=(64, 64))``, ``problem.init(key, 64)``,
Glorot-normal), and 31 open-loop action sequences: constants ``−1, −0.5, 0, 0.5, 1`` on all
joints and ``±(1, −1, 1)``, bang-bang square waves (periods 8, 16, 32, 64 steps, all joints in
phase or alternating) and sines (same periods, phase lag 0, π/2, π, 3π/2 between joints).
Values then rounded outward:

==================  ======  =====  =========================================================
objective           low     high   how
==================  ======  =====  =========================================================
forward_speed       0.0     2.6    low: worst measured 0.04 (an MLP; zero action 0.35, see
                                    Collisions); high: best 2.598 (square wave, period 64, in
                                    phase); MLPs: median 0.72, best 2.16
vertical_speed      -3.4    0.0    low: worst -3.39 (the same square wave); MLPs: median
                                    -0.66, worst -2.71; high: no vertical motion
pitch               -2.8    0.0    low: worst -2.79 (sine, period 8, lag π; bound −π); zero
                                    action -2.04, MLPs: median -1.47, best -0.28; high: upright
energy              -0.003  0.0    analytic (``|a| = 1`` on all 3 joints every step / zero);
                                    MLPs: -1.8e-3 … -4.5e-4
==================  ======  =====  =========================================================
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy, root_speeds


def wrap_angle(theta):
    """Angle wrapped to ``(−π, π]`` (numpy or jax)."""
    return jnp.arctan2(jnp.sin(theta), jnp.cos(theta))


class Hopper(MujocoEnv):
    name = "mp_hopper"
    xml = "hopper.xml"
    frame_skip = 4
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 3, "ls_iterations": 4}}
    reset_noise = (5e-3, 5e-3)
    alpha = 1e-3
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.0, high=3.3),
        ObjectiveSpec("vertical_speed", party=0, low=-3.2, high=0.0),
        ObjectiveSpec("pitch", party=1, low=-2.8, high=0.0),
        ObjectiveSpec("energy", party=1, low=-0.0029, high=0.0),
    )

    def observe(self, p):
        return jnp.concatenate([p.qpos[1:], jnp.clip(p.qvel, -10.0, 10.0)])

    def terms(self, before, after, ctrl, info):
        # Root slides at the torso origin: qpos[0] = x, qpos[1] = z − 1.25 of the torso, exactly.
        speed = root_speeds(before, after, self.dt)  # (|v_x|, |v_z|) of the torso
        return {
            "forward_speed": speed[0],
            "vertical_speed": -speed[1],
            "pitch": -jnp.abs(wrap_angle(after.qpos[2])),
            "energy": energy(ctrl, self.alpha),
        }


def make(**options) -> Hopper:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return Hopper(**options)
