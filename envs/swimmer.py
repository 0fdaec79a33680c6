"""MP-Swimmer on MJX (docs/method.md §9; paper App. C eq. 26–29).

The whole definition (observation, reset, the per-step objective terms, the normalisation
table, solver settings and how each was chosen) is docs/envs.md, "MP-Swimmer (`envs/swimmer.py`)".
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy, root_speeds


class Swimmer(MujocoEnv):
    name = "mp_swimmer"
    xml = "swimmer.xml"
    frame_skip = 4
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/engine/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (docs/envs.md).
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
