"""MP-Walker on MJX (docs/method.md §9; paper App. C eq. 22–25).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-Walker (`envs/walker.py`)".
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
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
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
