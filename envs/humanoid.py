"""MP-Humanoid on MJX (docs/method.md §9; paper App. C eq. 34–37).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-Humanoid (`envs/humanoid.py`)".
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
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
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
