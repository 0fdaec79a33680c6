"""MP-Pusher on MJX (docs/method.md §9; paper App. C eq. 30–33).

Model: brax's ``pusher.xml`` (Gym v4 model with the object's cylinder replaced by a capsule for
brax; no gravity, Euler, timestep 0.01, ``frame_skip = 5``, so ``dt = 0.05`` s per control
step). A 7-DoF arm (``qpos[:7]``), the object on two slide joints (``qpos[7:9]`` =
``obj_slidey``, ``obj_slidex``: offsets from the body's XML position) and the goal on two slide
joints (``qpos[9:11]``). Observation as v4: ``concat(qpos[:7], qvel[:7], xpos[tips_arm],
xpos[object], xpos[goal])`` (23; world positions of the body frames, as v4's
``get_body_com``). Actions in ``[-1, 1]``, mapped linearly onto the ctrl range ``±2``.

v4 reset: ``qpos = qpos0`` on the arm (no noise), goal slides at ``(0, 0)``, object slides
``(U(−0.3, 0), U(−0.2, 0.2))`` (in v4's order ``qpos[-4:-2]``) redrawn until its norm is
``> 0.17`` (a ``lax.while_loop``: v4's rejection sampling exactly); ``qvel = U(±0.005)`` on the
arm and 0 on the object and goal dofs. No early termination (docs/method.md §9).

Objectives (per-step, episode mean over the horizon; all maximised):

=======  ============================  ====================================================
party    name                          per-step term
=======  ============================  ====================================================
eff      ``fingertip_object_distance``  ``−‖x_tips − x_object‖`` (eq. 32; v4's
                                        ``reward_near``; ``tips_arm`` body frame)
eff      ``object_goal_distance``       ``−‖x_object − x_goal‖`` (eq. 33; v4's
                                        ``reward_dist``)
safety   ``energy``                     ``−α ‖a‖²`` in actuator units with ``α = 0.1`` (v4's
                                        ``ctrl_cost_weight``; ctrl range ±2 on 7 joints, so
                                        ``−2.8 ≤ term ≤ 0``) (eq. 30)
safety   ``fingertip_speed``            ``−‖v_tips‖``, the finite difference
                                        ``‖x_tips,after − x_tips,before‖ / dt`` of the
                                        ``tips_arm`` body position over the control step
                                        (eq. 31; the mean speed over the step, not ``cvel``)
=======  ============================  ====================================================

Distances read the state after the step (v4 reads them before it: one step's lag, irrelevant
for episode means). The object body sits 4.8 cm above the goal body in the XML (as in v4), so
``object_goal_distance ≤ −0.048`` even with the object on the goal.

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 20``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). The ``"fast"`` preset, the settings of every run before solver presets existed (the
committed grid included), and how it was chosen:

Fast preset: ``{"iterations": 2, "ls_iterations": 4}`` (XML: ``iterations = 20``,
``ls_iterations = 50``), Newton, pyramidal cone, Euler. Measured (one-off script, key 0, 20
uniform-random control steps as in ``tests/test_mujoco_envs.py``): MJX (float32) vs MuJoCo C
(float64, same tuned settings) max error qpos 6.5e-7, qvel 1.9e-5, terms 1.8e-6 (tolerances
1e-3 / 1e-2 / 1e-2). Tuned vs XML-default settings, both in MuJoCo C from the same state with
the same actions: max ``|Δqpos|`` 0 over those 20 steps and 0.11 over 200 (``iterations = 1``,
the other envs' choice: 1.7e-2 over 20 steps, 0.88 over 200 — one Newton iteration resolves
the arm's joint limits poorly; ``iterations = 3``: 0 over 200). Cost (16 envs ``vmap``-ed, 2
shared CPU cores): about 340 µs per env step with ``iterations = 2``, 265 µs with 1.

CPU performance caveat: with jax 0.10 / XLA's default CPU fusion emitters, this model's
kinematics (a 12-body chain) compiles to pathologically slow code under ``vmap`` (6 s per
``vmap``-ed step of 4 envs instead of 3 ms; a single env is fine). Compiling with
``compiler_options={"xla_cpu_use_fusion_emitters": False}`` on the ``jax.jit`` (or
``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``) removes it (and halves compile time).
Compile time (single env, default flags, 2 shared cores): ``jit(reset)`` 24 s, ``jit(step)``
22 s.

The installed ``low`` / ``high`` follow ``NORMALISATION`` in ``envs/mujoco_base.py``
(values and sources: docs/envs.md). The earlier table, kept for its measurements:
``low`` / ``high`` (episode means over T = 1000 steps) were measured once with a one-off script
(not kept in the repo): the zero action, 64 random MLP policies (``env_problem(env,
horizon=1000, hidden_sizes=(64, 64))``, ``problem.init(key, 64)``, key 0), 21 constant actions
(``0``, ``±1`` and ``±0.5`` on all joints, alternating ``±1``, and ``±1`` on one joint at a time)
and bang-bang square waves (all joints ``±1``, in and out of phase, periods 4–64 steps) plus
i.i.d. uniform actions, each over 4 reset keys; values then rounded outward:

============================  ======  =====  ================================================
objective                     low     high   how
============================  ======  =====  ================================================
fingertip_object_distance     -1.5    0.0    low: worst measured -1.41 (MLP; arm swung away
                                              from the object); zero action -0.58; high: the
                                              ``−‖·‖`` bound
object_goal_distance          -1.0    0.0    low: worst measured -0.64 (MLP: object pushed
                                              away; unbounded in principle, hence the margin);
                                              zero action -0.27 (untouched object); high: the
                                              ``−‖·‖`` bound (best possible -0.048, see above)
energy                        -2.8    0.0    analytic (``|a| = 1`` on all 7 joints every
                                              step / zero)
fingertip_speed               -2.0    0.0    low: worst measured -1.45 (square wave, period
                                              16 steps), margin for resonant policies; high:
                                              at rest (zero action -1e-4)
============================  ======  =====  ================================================
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy


class Pusher(MujocoEnv):
    name = "mp_pusher"
    xml = "pusher.xml"
    frame_skip = 5
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 2, "ls_iterations": 4}}
    physics_fields = ("qpos", "qvel", "xpos")
    reset_noise = (0.0, 5e-3)
    alpha = 0.1
    default_horizon = 1000
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("fingertip_object_distance", party=0, low=-1.5, high=0.0),
        ObjectiveSpec("object_goal_distance", party=0, low=-0.5, high=0.0),
        ObjectiveSpec("energy", party=1, low=-2.3, high=0.0),
        ObjectiveSpec("fingertip_speed", party=1, low=-1.6, high=0.0),
    )

    def setup(self):
        body = lambda n: mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        self.tips, self.object, self.goal = body("tips_arm"), body("object"), body("goal")

    def sample_object(self, key):
        """v4: ``(U(−0.3, 0), U(−0.2, 0.2))`` redrawn until its norm is > 0.17."""

        def draw(k):
            return jax.random.uniform(k, (2,), minval=jnp.array([-0.3, -0.2]), maxval=jnp.array([0.0, 0.2]))

        def cond(carry):
            return jnp.linalg.norm(carry[1]) <= 0.17

        def body(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, draw(sub)

        return jax.lax.while_loop(cond, body, body((key, jnp.zeros((2,)))))[1]

    def sample_initial(self, key):
        ko, kv = jax.random.split(key)
        qpos = jnp.asarray(self.init_qpos).at[-4:-2].set(self.sample_object(ko)).at[-2:].set(0.0)
        qvel = jax.random.uniform(kv, self.init_qvel.shape, minval=-5e-3, maxval=5e-3).at[-4:].set(0.0)
        return qpos, qvel

    def observe(self, p):
        return jnp.concatenate([p.qpos[:7], p.qvel[:7], p.xpos[self.tips], p.xpos[self.object], p.xpos[self.goal]])

    def terms(self, before, after, ctrl, info):
        tips = after.xpos[self.tips]
        return {
            "fingertip_object_distance": -jnp.linalg.norm(tips - after.xpos[self.object]),
            "object_goal_distance": -jnp.linalg.norm(after.xpos[self.object] - after.xpos[self.goal]),
            "energy": energy(ctrl, self.alpha),
            "fingertip_speed": -jnp.linalg.norm(tips - before.xpos[self.tips]) / self.dt,
        }


def make(**options) -> Pusher:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return Pusher(**options)
