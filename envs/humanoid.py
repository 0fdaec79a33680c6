"""MP-Humanoid on MJX (docs/method.md §9; paper App. C eq. 34–37).

Model: brax's ``humanoid.xml`` (the Gym v4 model without RK4: Euler, timestep 0.003,
``frame_skip = 5``, so ``dt = 0.015`` s per control step; 17 motors, ctrl range ±0.4, gears
25–300; only the feet collide, see the model caveat below). Observation as v4:
``concat(qpos[2:], qvel, cinert.flat, cvel.flat, qfrc_actuator, cfrc_ext.flat)``
(22 + 23 + 140 + 84 + 23 + 84 = 376; the world body's rows included, as v4). MJX's ``step``
does not fill ``cfrc_ext`` (MuJoCo C neither: v4 calls ``mj_rnePostConstraint`` after
``mj_step``), so this env calls ``mjx.rne_postconstraint`` after each control step (and after
the reset's ``forward``); it also fills ``cacc`` / ``cfrc_int``, unused.
v4 reset noise: ``qpos0 + U(±1e-2)`` on all of ``qpos`` (the quaternion too; MuJoCo normalises
it), ``qvel = U(±1e-2)``. Actions in ``[-1, 1]``, mapped linearly onto the ctrl range ±0.4.
No early termination (docs/method.md §9): a fallen humanoid stays down until the horizon.

Objectives (per-step, episode mean over the horizon; all maximised):

=======  ==================  ==============================================================
party    name                per-step term
=======  ==================  ==============================================================
eff      ``forward_speed``   ``|v_x|`` of the centre of mass: ``|Δ subtree_com[torso]_x| / dt``
                             (the CoM of every body but the world = v4's mass-weighted
                             ``xipos``; v4's forward velocity, with the paper's absolute
                             value, docs/method.md §9) (eq. 36)
eff      ``healthy``         v4's healthy reward: ``5.0`` if ``1.0 < z_torso < 2.0`` else ``0``,
                             ``z_torso = qpos[2]`` after the step (v4's ``healthy_reward`` and
                             ``healthy_z_range``; the paper's "environment-defined health
                             indicator", eq. 37)
safety   ``energy``          ``−α ‖a‖²`` in actuator units with ``α = 0.1`` (v4's
                             ``ctrl_cost_weight``; 17 motors at ±0.4, so ``−0.272 ≤ term ≤ 0``)
                             (eq. 34)
safety   ``contact_force``   ``−‖cfrc_ext‖``: the plain (Frobenius) norm of the external
                             contact wrenches on all bodies (torque and force rows, as v4's
                             ``contact_cost`` reads them, but neither clipped to ±1 nor squared:
                             v4's clip saturates at any real contact) (eq. 35)
=======  ==================  ==============================================================

Model caveat: brax's XML differs from Gym v4's (Gymnasium ``assets/humanoid.xml``: every geom
``contype = conaffinity = 1``, ``condim = 1``, margin 1 mm, RK4, two hip–knee fixed tendons)
in its contacts: only the two feet collide (with the floor, ``condim = 3``), and there are no
tendons. So ``contact_force`` measures the foot–floor forces only, and a fallen humanoid's
body sinks through the floor, resting on its feet (healthy term 0 from then on, as in v4).

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 8``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). Measured there on the same episodes, ``"fast"`` leaves the tolerance on 13
of 20 by step 20 (the chaos floor is 1e-5 in qpos). The ``"fast"`` preset, the settings of every
run before solver presets existed (the committed grid included), and how it was chosen:

Fast preset: ``{"iterations": 2, "ls_iterations": 4}`` (XML: ``iterations = 8``,
``ls_iterations = 50``), Newton, pyramidal cone, Euler with implicit joint damping (kept: brax's
MJX humanoid disables it, ``mjDSBL_EULERDAMP``, and uses ``iterations = 1``; measured below).
Measured (one-off script, key 0, 20 uniform-random control steps as in
``tests/test_mujoco_envs.py``; the humanoid lands on its feet at about step 17): MJX (float32)
vs MuJoCo C (float64, same tuned settings) max error qpos 2.7e-5, qvel 7.0e-4,
``forward_speed`` 1.5e-5, ``contact_force`` 0.38 N of 844 N (4.6e-4 relative; tolerances
1e-3 / 1e-2 / 1e-2 · max(1, |term|)). Tuned vs XML-default settings, both in MuJoCo C from the
same state with the same actions over those 20 steps: max ``|Δqpos|`` 2.5e-3 (brax's
``iterations = 1`` + ``mjDSBL_EULERDAMP``: 0.12; ``iterations = 1``: 0.13; ``iterations = 2`` +
``mjDSBL_EULERDAMP``: 3.0e-2). Over 200 random steps every setting diverges from the default
(falls differently: ``|Δqpos|`` ≈ 1–1.5, ``iterations = 3``: 0.87). Cost (16 envs ``vmap``-ed,
2 shared CPU cores, compiled with ``xla_cpu_use_fusion_emitters=False``): 363 µs per env step
(brax's settings: 319; ``iterations = 1``: 333; default fusion emitters: 427). Compile time
(single env, default flags, 2 shared cores): ``jit(reset)`` 21 s, ``jit(step)`` 24 s.

The installed ``low`` / ``high`` follow ``NORMALISATION`` in ``envs/mujoco_base.py``
(values and sources: docs/envs.md). The earlier table, kept for its measurements:
``low`` / ``high`` (episode means over T = 1000 steps) were measured once with a one-off script
(not kept in the repo): the zero action, 64 random MLP policies (``env_problem(env,
horizon=1000, hidden_sizes=(64, 64))``, ``problem.init(key, 64)``, key 0), the constant
actions ``0``, ``±1``, ``±0.5`` and alternating ``±1`` on all joints, and bang-bang square waves
(all joints ``±1``, in and out of phase, periods 4–64 steps) plus i.i.d. uniform actions, each
over 4 reset keys. Every one of them falls, within 10–80 steps; values then rounded outward:

==================  ======  =====  ===========================================================
objective           low     high   how
==================  ======  =====  ===========================================================
forward_speed       0.0     1.5    low: standing still; high: best measured 1.08 (square wave,
                                    period 8, out of phase; a fall forwards), rounded up
healthy             0.0     5.0    analytic (fallen from the first step / upright throughout);
                                    best measured 0.40 (falls after ~80 steps)
energy              -0.272  0.0    analytic (``|a| = 1`` on all 17 motors every step / zero)
contact_force       -500.0  0.0    low: worst measured -477 (square wave); zero action -308,
                                    MLPs -460 … -378 (the body's weight, 413 N, rests on the
                                    feet whether standing or fallen); high: airborne
==================  ======  =====  ===========================================================
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy


class Humanoid(MujocoEnv):
    name = "mp_humanoid"
    xml = "humanoid.xml"
    frame_skip = 5
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 2, "ls_iterations": 4}}
    reset_noise = (1e-2, 1e-2)
    alpha = 0.1
    healthy_reward = 5.0
    healthy_z_range = (1.0, 2.0)
    default_horizon = 1000
    physics_fields = ("qpos", "qvel", "cinert", "cvel", "qfrc_actuator", "cfrc_ext", "subtree_com")
    rne_postconstraint = True  # cfrc_ext (observation and contact_force)
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.1, high=3.8),
        ObjectiveSpec("healthy", party=0, low=0.0, high=5.0),
        ObjectiveSpec("energy", party=1, low=-0.27, high=0.0),
        ObjectiveSpec("contact_force", party=1, low=-550.0, high=0.0),
    )

    def setup(self):
        self.torso = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")

    def observe(self, p):
        return jnp.concatenate(
            [p.qpos[2:], p.qvel, p.cinert.ravel(), p.cvel.ravel(), p.qfrc_actuator, p.cfrc_ext.ravel()]
        )

    def terms(self, before, after, ctrl, info):
        dx = after.subtree_com[self.torso, 0] - before.subtree_com[self.torso, 0]
        z = after.qpos[2]
        lo, hi = self.healthy_z_range
        return {
            "forward_speed": jnp.abs(dx) / self.dt,
            "healthy": jnp.where((z > lo) & (z < hi), self.healthy_reward, 0.0),
            "energy": energy(ctrl, self.alpha),
            "contact_force": -jnp.sqrt((after.cfrc_ext * after.cfrc_ext).sum()),
        }


def make(**options) -> Humanoid:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return Humanoid(**options)
