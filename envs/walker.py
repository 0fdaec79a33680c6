"""MP-Walker on MJX (docs/method.md §9; paper App. C eq. 22–25).

Model: brax's ``walker2d.xml`` (Gym v4 model: timestep 0.002, ``frame_skip = 4``, so
``dt = 0.008`` s per control step; brax moved ``rootx``/``rootz`` to the torso origin, so
``qpos[1]`` is the torso height *offset* from 1.25 m), observation
``concat(qpos[1:], clip(qvel, -10, 10))`` (17), v4 reset noise ``qpos0 + U(±5e-3)``,
``qvel = U(±5e-3)``, actions in ``[-1, 1]`` (the ctrl range, gear 100). No early termination.

Objectives (per-step, episode mean over the horizon; all maximised). Positions come from the
root joints (``qpos[0]`` = torso x, ``1.25 + qpos[1]`` = torso z, ``qpos[2]`` = pitch), as v4
does, not from ``xpos``, which after ``mj_step`` lags one substep (see MP-Hopper):

=======  =========================  ======================================================
party    name                       per-step term
=======  =========================  ======================================================
eff      ``forward_speed``          ``|v_x|`` of the torso: ``|x_after − x_before| / dt``
                                    (eq. 24, absolute value kept literally, docs/method.md §9)
eff      ``energy``                 ``−α ‖a‖²`` in actuator units with ``α = 1e-3`` (v4's
                                    ``ctrl_cost_weight``; 6 actuators with range ±1, so
                                    ``−6e-3 ≤ term ≤ 0``) (eq. 25)
safety   ``head_height_deviation``  ``−|z_head − z_head,init|`` (eq. 22 read as a deviation
                                    from the episode's initial head height, docs/method.md §9).
                                    The model has no head site; the "head" is the top of
                                    the torso capsule, ``h = 0.25`` m (half-length 0.2 +
                                    radius 0.05, read from ``torso_geom``) above the torso
                                    origin along the torso's axis:
                                    ``z_head = z_torso + h cos θ`` with ``θ = qpos[2]`` and
                                    ``z_torso = 1.25 + qpos[1]`` (exact for this planar
                                    chain: the root joints sit at the torso origin and the
                                    torso rotates only about y)
safety   ``pitch``                  ``−|θ|``, ``θ = qpos[2]`` (the ``rooty`` hinge: torso
                                    inclination, eq. 23), wrapped to ``(−π, π]``
=======  =========================  ======================================================

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 4``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). Measured there on the same episodes, ``"fast"`` leaves the tolerance on 2
of 20 by step 20 (a truncated line search; the chaos floor is 2e-6). The ``"fast"`` preset, the
settings of every run before solver presets existed (the committed grid included), and how it was chosen:

Fast preset: ``{"iterations": 4, "ls_iterations": 4}`` (XML: ``iterations = 4``,
``ls_iterations = 50``; Newton, pyramidal cone, Euler). Fewer iterations change the walker's
dynamics (tuned vs XML default in MuJoCo C, 20 random control steps, 8 seeds: max ``|Δqpos|``
1.05 with 1 iteration, 7e-2 with 3) and with 1 iteration MJX no longer tracks MuJoCo C
(qpos 1.2e-3, qvel 0.10 on the test: fails its tolerances). MJX CPU throughput (batch 64,
2 shared cores): 7.1k env-steps/s with 1 iteration, 5.1k with 3, 4.1k with these settings,
2.9k with ``ls_iterations = 8``. ``ls_iterations = 8`` is bit-exact against the XML default
over 8 seeds x 200 steps; with 4 line-search steps 2 of 8 seeds part from it within 100 steps
(0.07 and 0.9 in qpos, an unconverged line search amplified by the falling walker's chaos) —
the price of the 40 % throughput. Measured with these settings (one-off script, key 0, the 20
uniform-random control steps of ``tests/test_mujoco_envs.py``): MJX (float32) vs MuJoCo C
(float64, same tuned settings) max error qpos 5.2e-6, qvel 1.4e-4, terms 6.0e-6 (tolerances
1e-3 / 1e-2 / 1e-2); tuned vs XML-default settings, both in MuJoCo C over the same 20 steps:
max ``|Δqpos|`` 8e-15 (8 seeds x 20 steps: at most 6e-6). Compile (2 shared CPU cores): ``jit(reset)``
12 s, ``jit(step)`` 14 s (21 s / 21 s under heavier load).

The installed ``low`` / ``high`` follow ``NORMALISATION`` in ``envs/mujoco_base.py``
(values and sources: docs/envs.md). The earlier table, kept for its measurements:
``low`` / ``high`` (episode means over T = 1000 steps, reset key 0), measured once with a
one-off script (not kept in the repo) on these solver settings, as for MP-Hopper: the zero
action, 64 random MLP policies (``env_problem(env, horizon=1000, hidden_sizes=(64, 64))``), and
31 open-loop sequences (constants, alternating constants, square waves and phase-lagged sines of
period 8–64 steps). Values rounded outward:

=========================  ======  =====  ================================================
objective                  low     high   how
=========================  ======  =====  ================================================
forward_speed              0.0     3.8    low: zero action 0.049 (falls and lies still);
                                           high: best 3.79 (square wave, period 32, in
                                           phase); MLPs: median 1.17, best 2.54
energy                     -0.006  0.0    analytic (``|a| = 1`` on all 6 joints / zero);
                                           MLPs: -2.6e-3 … -8.6e-4
head_height_deviation      -1.5    0.0    low: worst -1.46 (an MLP; zero action -1.30:
                                           the fallen walker's head lies near the floor);
                                           best measured -0.69; high: no deviation
pitch                      -2.5    0.0    low: worst -2.42 (an MLP; zero action -2.03);
                                           best measured -0.55; high: upright
=========================  ======  =====  ================================================
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco

from envs.base import ObjectiveSpec
from envs.hopper import wrap_angle
from envs.mujoco_base import MujocoEnv, energy, root_speeds


class Walker(MujocoEnv):
    name = "mp_walker"
    xml = "walker2d.xml"
    frame_skip = 4
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 4, "ls_iterations": 4}}
    reset_noise = (5e-3, 5e-3)
    alpha = 1e-3
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.0, high=3.1),
        ObjectiveSpec("energy", party=0, low=-0.0055, high=0.0),
        ObjectiveSpec("head_height_deviation", party=1, low=-1.5, high=0.0),
        ObjectiveSpec("pitch", party=1, low=-2.5, high=0.0),
    )

    def setup(self):
        m = self.mj_model
        self.torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self.torso_z0 = float(m.body_pos[self.torso, 2])
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "torso_geom")
        # Top of the capsule (centre + half-length + radius along the torso's z axis).
        self.head_offset = float(m.geom_pos[g, 2] + m.geom_size[g, 1] + m.geom_size[g, 0])

    def head_z(self, p):
        # Root slides/hinge at the torso origin: torso z = 1.25 + qpos[1], pitch = qpos[2].
        return self.torso_z0 + p.qpos[1] + self.head_offset * jnp.cos(p.qpos[2])

    def observe(self, p):
        return jnp.concatenate([p.qpos[1:], jnp.clip(p.qvel, -10.0, 10.0)])

    def initial_info(self, p):
        return {"head_z_init": self.head_z(p)}

    def terms(self, before, after, ctrl, info):
        return {
            "forward_speed": root_speeds(before, after, self.dt)[0],
            "energy": energy(ctrl, self.alpha),
            "head_height_deviation": -jnp.abs(self.head_z(after) - info["head_z_init"]),
            "pitch": -jnp.abs(wrap_angle(after.qpos[2])),
        }


def make(**options) -> Walker:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return Walker(**options)
