"""MP-Pusher on MJX (docs/method.md §9; paper App. C eq. 30–33).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-Pusher (`envs/pusher.py`)".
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
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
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
