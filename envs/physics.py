"""``Physics``: the derived quantities of a MuJoCo state that observations and objective terms
read, whichever backend (MJX, MuJoCo C through ``envs.mujoco_native``) produced them."""

from __future__ import annotations

from typing import Any, NamedTuple


class Physics(NamedTuple):
    """What observations and objective terms may read (jax or numpy arrays)."""

    qpos: Any
    qvel: Any
    xpos: Any  # (nbody, 3)
    cinert: Any  # (nbody, 10)
    cvel: Any  # (nbody, 6)
    qfrc_actuator: Any
    cfrc_ext: Any  # (nbody, 6)
    subtree_com: Any  # (nbody, 3)
