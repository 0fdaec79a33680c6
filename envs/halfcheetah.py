"""MP-HalfCheetah on MJX (docs/method.md §9; paper App. C eq. 14–17).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-HalfCheetah (`envs/halfcheetah.py`)".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy, root_speeds


class HalfCheetah(MujocoEnv):
    name = "mp_halfcheetah"
    xml = "half_cheetah.xml"
    frame_skip = 5
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 3, "ls_iterations": 4}}
    alpha = 0.1
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.0, high=3.4),
        ObjectiveSpec("vertical_speed", party=0, low=-1.3, high=0.0),
        ObjectiveSpec("energy", party=1, low=-0.59, high=0.0),
        ObjectiveSpec("height_deviation", party=1, low=-0.6, high=0.0),
    )

    def setup(self):
        self.torso = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")

    def sample_initial(self, key):
        kq, kv = jax.random.split(key)
        qpos = self.init_qpos + jax.random.uniform(kq, self.init_qpos.shape, minval=-0.1, maxval=0.1)
        qvel = 0.1 * jax.random.normal(kv, self.init_qvel.shape)
        return qpos, qvel

    def observe(self, p):
        return jnp.concatenate([p.qpos[1:], p.qvel])

    def initial_info(self, p):
        return {"z_init": p.qpos[1]}

    def terms(self, before, after, ctrl, info):
        speed = root_speeds(before, after, self.dt)  # (|v_x|, |v_z|) of the torso
        return {
            "forward_speed": speed[0],
            "vertical_speed": -speed[1],
            "energy": energy(ctrl, self.alpha),
            "height_deviation": -jnp.abs(after.qpos[1] - info["z_init"]),
        }


def make(**options) -> HalfCheetah:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return HalfCheetah(**options)
