"""MP-HalfCheetah objective terms on hand-made states, against MuJoCo C / hand arithmetic.

Every case runs in one compiled probe (``tests/mjx_probe.py``) on ``backend="mujoco"``: reset,
edit ``qpos`` / ``qvel``, refresh the kinematics, one ``env.step``. The terms are the same
function of the physics on both backends (that MJX's equal MuJoCo C's is tests/test_mujoco_envs.py).
The torso's motion over that step is measured independently in MuJoCo C from the same edited
state, by a plain ``MjData`` loop.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import envs
from tests.mjx_probe import run_cases


@pytest.fixture(scope="module")
def cheetah():
    env = envs.make("mp_halfcheetah", backend="mujoco")
    z = np.zeros(env.action_size)
    cases = {
        "fwd": ({}, {0: 3.0}, z),  # rootx slide joint at ±3 m/s
        "bwd": ({}, {0: -3.0}, z),
        "still": ({}, {}, z),
        "raised": ({1: 0.3}, {}, z),  # rootz: torso 0.3 above the episode's initial height
        "act_small": ({}, {}, np.full(env.action_size, 0.2)),
        "act_large": ({}, {}, np.full(env.action_size, 0.9)),
    }
    return env, run_cases(env, cases)


def _c_torso_after(env, qpos, qvel, ctrl):
    """Torso world position (x, y, z) before and after one control step, in MuJoCo C."""
    d = mujoco.MjData(env.mj_model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(env.mj_model, d)
    before = d.xpos[env.torso].copy()
    d.ctrl[:] = ctrl
    for _ in range(env.frame_skip):
        mujoco.mj_step(env.mj_model, d)
    mujoco.mj_kinematics(env.mj_model, d)  # xpos of the *final* state (mj_step leaves it stale)
    return before, d.xpos[env.torso].copy()


@pytest.mark.parametrize("case", ["fwd", "bwd"])
def test_forward_speed_is_abs_torso_velocity(cheetah, case):
    env, res = cheetah
    r = res[case]
    qvel = np.zeros(env.mj_model.nv)
    qvel[0] = 3.0 if case == "fwd" else -3.0
    before, after = _c_torso_after(env, r["q0"], qvel, np.zeros(env.action_size))
    expected = abs(after[0] - before[0]) / env.dt
    assert r["terms"]["forward_speed"] > 1.0  # moving either way counts (|v_x|, docs/method.md §9)
    np.testing.assert_allclose(r["terms"]["forward_speed"], expected, rtol=1e-3)
    np.testing.assert_allclose(r["terms"]["vertical_speed"], -abs(after[2] - before[2]) / env.dt, atol=1e-3)
    assert r["metrics"]["forward_speed"] == r["terms"]["forward_speed"]


def test_energy_is_minus_alpha_sum_ctrl_squared(cheetah):
    env, res = cheetah
    # ctrl range is [-1, 1], so ctrl == action; α = 0.1.
    np.testing.assert_allclose(res["act_small"]["terms"]["energy"], -0.1 * 6 * 0.2**2, rtol=1e-5)
    np.testing.assert_allclose(res["act_large"]["terms"]["energy"], -0.1 * 6 * 0.9**2, rtol=1e-5)
    assert res["still"]["terms"]["energy"] == 0.0


def test_height_deviation_tracks_the_initial_torso_height(cheetah):
    env, res = cheetah
    r, z = res["raised"], np.zeros(env.mj_model.nv)
    ctrl = np.zeros(env.action_size)
    # The episode's initial height is the reset's (the raised state keeps the reset's info).
    z0 = _c_torso_after(env, r["q_reset"], z, ctrl)[0][2]
    z_after = _c_torso_after(env, r["q0"], z, ctrl)[1][2]
    expected = -abs(z_after - z0)
    assert expected < -0.2
    np.testing.assert_allclose(r["terms"]["height_deviation"], expected, atol=1e-3)
