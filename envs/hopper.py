"""MP-Hopper on MJX (docs/method.md §9; paper App. C eq. 18–21).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-Hopper (`envs/hopper.py`)".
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
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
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
