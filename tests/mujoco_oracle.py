"""MuJoCo C stepping of an MP-MuJoCo env's model: the independent oracle for MJX tests."""

from __future__ import annotations

import mujoco
import numpy as np

from envs.mujoco_base import physics_from_mujoco


def c_rollout(env, qpos0, qvel0, actions):
    """Step the env's MjModel (its solver settings) in MuJoCo C from the given state with the given actions.

    Returns:
        ``(qpos (T, nq), qvel (T, nv), terms {name: (T,)})`` after each control step.
    """
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos0, np.float64)
    data.qvel[:] = np.asarray(qvel0, np.float64)
    mujoco.mj_forward(model, data)
    info = {k: np.asarray(v) for k, v in env.initial_info(physics_from_mujoco(data)).items()}
    qs, vs, terms = [], [], {o.name: [] for o in env.objectives}
    for a in actions:
        ctrl = np.asarray(env.ctrl_from_action(np.asarray(a, np.float32)), np.float64)
        before = physics_from_mujoco(data)
        data.ctrl[:] = ctrl
        for _ in range(env.frame_skip):
            mujoco.mj_step(model, data)
        # cfrc_ext and friends are only filled on demand in MuJoCo C.
        mujoco.mj_rnePostConstraint(model, data)
        after = physics_from_mujoco(data)
        t = env.terms(before, after, ctrl, info)
        for o in env.objectives:
            terms[o.name].append(float(t[o.name]))
        qs.append(data.qpos.copy())
        vs.append(data.qvel.copy())
    return np.array(qs), np.array(vs), {k: np.array(v) for k, v in terms.items()}
