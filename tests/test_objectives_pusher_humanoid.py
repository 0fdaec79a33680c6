"""MP-Pusher and MP-Humanoid objective terms: sign and meaning on hand-made states.

The terms are one function of a ``Physics`` view (shared by MJX and MuJoCo C; that the two
agree is tests/test_mujoco_envs.py). Here the states are built and stepped in MuJoCo C, so no
MJX compilation is needed, and each term is checked against a value computed by hand.
"""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

import envs
from envs.mujoco_base import physics_from_mujoco


def c_step(env, qpos, qvel, action):
    """One control step in MuJoCo C from ``(qpos, qvel)``; returns ``(before, after, ctrl, data)``."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    mujoco.mj_rnePostConstraint(m, d)
    before = physics_from_mujoco(d)
    ctrl = np.asarray(env.ctrl_from_action(np.asarray(action, np.float32)), np.float64)
    d.ctrl[:] = ctrl
    for _ in range(env.frame_skip):
        mujoco.mj_step(m, d)
    mujoco.mj_rnePostConstraint(m, d)
    return before, physics_from_mujoco(d), ctrl, d


def terms_of(env, qpos, qvel, action):
    before, after, ctrl, d = c_step(env, qpos, qvel, action)
    t = env.terms(before, after, ctrl, {})
    return {k: float(v) for k, v in t.items()}, before, after, d


# ---- MP-Pusher -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pusher():
    return envs.make("mp_pusher", backend="mjx")


def test_pusher_layout(pusher):
    assert pusher.observation_size == 23
    assert pusher.action_size == 7
    assert pusher.dt == pytest.approx(0.05)
    assert pusher.objective_names == ("fingertip_object_distance", "object_goal_distance", "energy", "fingertip_speed")


def test_pusher_reset_is_v4(pusher):
    qpos, qvel = jax.jit(jax.vmap(pusher.sample_initial))(jax.random.split(jax.random.PRNGKey(0), 512))
    qpos, qvel = np.asarray(qpos), np.asarray(qvel)
    np.testing.assert_array_equal(qpos[:, :7], 0.0)  # arm at qpos0
    np.testing.assert_array_equal(qpos[:, 9:], 0.0)  # goal at (0, 0)
    obj = qpos[:, 7:9]
    assert np.all(np.linalg.norm(obj, axis=1) > 0.17)
    assert np.all((obj[:, 0] >= -0.3) & (obj[:, 0] <= 0.0) & (obj[:, 1] >= -0.2) & (obj[:, 1] <= 0.2))
    assert len(np.unique(obj[:, 0])) == 512  # redrawn per key, not a fixed set
    np.testing.assert_array_equal(qvel[:, 7:], 0.0)
    assert np.all(np.abs(qvel[:, :7]) <= 5e-3) and np.abs(qvel[:, :7]).max() > 4e-3


def test_pusher_object_goal_distance_by_hand(pusher):
    qpos = np.zeros(11)
    qpos[7:9] = (-0.2, 0.1)  # obj_slidey, obj_slidex
    qpos[9:11] = (0.05, -0.1)  # goal_slidey, goal_slidex
    t, _, after, _ = terms_of(pusher, qpos, np.zeros(11), np.zeros(7))
    obj = np.array([0.45 + 0.1, -0.05 - 0.2, -0.275])  # XML body pos + slide offsets (at rest)
    goal = np.array([0.45 - 0.1, -0.05 + 0.05, -0.323])
    np.testing.assert_allclose(after.xpos[pusher.object], obj, atol=1e-9)
    assert t["object_goal_distance"] == pytest.approx(-np.linalg.norm(obj - goal), abs=1e-6)
    # object on the goal (same slides): only the 4.8 cm height offset of the XML remains
    qpos[9:11] = qpos[7:9]
    t, _, _, _ = terms_of(pusher, qpos, np.zeros(11), np.zeros(7))
    assert t["object_goal_distance"] == pytest.approx(-0.048, abs=1e-6)


def test_pusher_fingertip_object_distance(pusher):
    qpos = np.zeros(11)
    t, _, after, _ = terms_of(pusher, qpos, np.zeros(11), np.zeros(7))
    tips = after.xpos[pusher.tips]
    np.testing.assert_allclose(tips, [0.821, -0.6, 0.0], atol=1e-9)  # arm at rest, no gravity
    assert t["fingertip_object_distance"] == pytest.approx(-np.linalg.norm(tips - [0.45, -0.05, -0.275]), abs=1e-6)
    # object moved towards the fingertip: the term rises (less negative)
    qpos[7:9] = (-0.3, 0.2)
    t2, _, _, _ = terms_of(pusher, qpos, np.zeros(11), np.zeros(7))
    assert t2["fingertip_object_distance"] > t["fingertip_object_distance"]
    assert t2["fingertip_object_distance"] == pytest.approx(-np.linalg.norm(tips - [0.65, -0.35, -0.275]), abs=1e-6)


def test_pusher_energy_exact(pusher):
    a = np.array([1.0, -1.0, 0.5, 0.0, -0.25, 0.75, -0.5])
    ctrl = -2.0 + 0.5 * (a + 1.0) * 4.0  # [-1, 1] -> [-2, 2]
    np.testing.assert_allclose(ctrl, 2.0 * a)
    t, _, _, _ = terms_of(pusher, np.zeros(11), np.zeros(11), a)
    assert t["energy"] == pytest.approx(-0.1 * np.sum(ctrl**2), rel=1e-6)
    t0, _, _, _ = terms_of(pusher, np.zeros(11), np.zeros(11), np.zeros(7))
    t_half, _, _, _ = terms_of(pusher, np.zeros(11), np.zeros(11), 0.5 * a)
    assert t0["energy"] == 0.0 > t_half["energy"] > t["energy"]
    assert t_half["energy"] == pytest.approx(0.25 * t["energy"], rel=1e-6)
    tmax, _, _, _ = terms_of(pusher, np.zeros(11), np.zeros(11), np.ones(7))
    assert tmax["energy"] == pytest.approx(-0.1 * 7 * 4.0)  # the analytic low


def test_pusher_fingertip_speed(pusher):
    rest, _, _, _ = terms_of(pusher, np.zeros(11), np.zeros(11), np.zeros(7))
    assert rest["fingertip_speed"] == 0.0  # no gravity, no control: the arm stays still
    qvel = np.zeros(11)
    qvel[0] = 1.0  # shoulder pan at 1 rad/s about z; fingertip 0.821 m from the axis at x=0
    t, before, after, _ = terms_of(pusher, np.zeros(11), qvel, np.zeros(7))
    assert t["fingertip_speed"] < rest["fingertip_speed"]
    disp = np.linalg.norm(after.xpos[pusher.tips] - before.xpos[pusher.tips])
    assert t["fingertip_speed"] == pytest.approx(-disp / pusher.dt, rel=1e-6)  # float32 terms
    # ≈ ω r = 0.821 m/s, times 0.8: MuJoCo's kinematics after mj_step are those at the start of
    # its last substep, so the first step after a reset spans 4 of its 5 substeps (later steps
    # span a full dt); joint damping slows the arm by a few per cent more
    assert t["fingertip_speed"] == pytest.approx(-0.8 * 0.821, rel=0.05)


# ---- MP-Humanoid -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def humanoid():
    return envs.make("mp_humanoid", backend="mjx")


def com(model, data):
    """Mass-weighted mean of the body CoMs ``xipos`` (v4's ``mass_center``)."""
    mass = model.body_mass[:, None]
    return (mass * data.xipos).sum(0) / mass.sum()


def test_humanoid_layout(humanoid):
    assert humanoid.observation_size == 376
    assert humanoid.action_size == 17
    assert humanoid.dt == pytest.approx(0.015)
    assert humanoid.objective_names == ("forward_speed", "healthy", "energy", "contact_force")


def test_humanoid_forward_speed_is_com_velocity(humanoid):
    m = humanoid.mj_model
    qpos = m.qpos0.copy()
    qpos[2] = 3.0  # airborne: no contact disturbs the horizontal motion
    rest, _, _, _ = terms_of(humanoid, qpos, np.zeros(m.nv), np.zeros(17))
    assert rest["forward_speed"] < 1e-3
    for vx in (1.0, -1.0):  # |v_x|: moving backwards counts the same (paper, docs/method.md §9)
        qvel = np.zeros(m.nv)
        qvel[0] = vx
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        mujoco.mj_forward(m, d)
        speeds, coms = [], [com(m, d)]
        for _ in range(2):
            before = physics_from_mujoco(d)
            for _ in range(humanoid.frame_skip):
                mujoco.mj_step(m, d)
            mujoco.mj_rnePostConstraint(m, d)
            speeds.append(float(humanoid.terms(before, physics_from_mujoco(d), np.zeros(17), {})["forward_speed"]))
            coms.append(com(m, d))
        for k in range(2):  # the term is the CoM displacement over the step / dt
            assert speeds[k] == pytest.approx(abs(coms[k + 1][0] - coms[k][0]) / humanoid.dt, rel=1e-6)
        # MuJoCo's kinematics after mj_step are those at the start of its last substep, so the
        # first step after a reset spans 4 of 5 substeps; every later one spans a full dt
        assert speeds[0] == pytest.approx(0.8 * abs(vx), rel=0.05)
        assert speeds[1] == pytest.approx(abs(vx), rel=0.05)


def test_humanoid_healthy(humanoid):
    m = humanoid.mj_model
    qpos = m.qpos0.copy()
    t, _, _, _ = terms_of(humanoid, qpos, np.zeros(m.nv), np.zeros(17))
    assert t["healthy"] == 5.0  # reset height 1.4 m
    for z in (0.8, 0.3, 2.5):
        qpos[2] = z
        t, _, _, _ = terms_of(humanoid, qpos, np.zeros(m.nv), np.zeros(17))
        assert t["healthy"] == 0.0, z


def test_humanoid_energy_exact(humanoid):
    a = np.linspace(-1.0, 1.0, 17)
    ctrl = 0.4 * a  # [-1, 1] -> [-0.4, 0.4]
    t, _, _, _ = terms_of(humanoid, humanoid.mj_model.qpos0, np.zeros(23), a)
    assert t["energy"] == pytest.approx(-0.1 * np.sum(ctrl**2), rel=1e-6)
    t0, _, _, _ = terms_of(humanoid, humanoid.mj_model.qpos0, np.zeros(23), np.zeros(17))
    t1, _, _, _ = terms_of(humanoid, humanoid.mj_model.qpos0, np.zeros(23), np.ones(17))
    assert t0["energy"] == 0.0 > t["energy"] > t1["energy"] == pytest.approx(-0.1 * 17 * 0.16)


def test_humanoid_contact_force(humanoid):
    m = humanoid.mj_model
    qpos = m.qpos0.copy()
    qpos[2] = 3.0
    t, _, after, d = terms_of(humanoid, qpos, np.zeros(23), np.zeros(17))
    assert d.ncon == 0 and t["contact_force"] == 0.0  # airborne
    # standing on the floor (feet 1.218 m below the torso, radius 0.075): weight on the feet
    qpos[2] = 1.218 + 0.075 - 0.005
    t, _, after, d = terms_of(humanoid, qpos, np.zeros(23), np.zeros(17))
    assert d.ncon == 2 and t["contact_force"] < 0.0
    assert t["contact_force"] == pytest.approx(-np.linalg.norm(after.cfrc_ext), rel=1e-6)
    # the vertical force rows carry at least the order of the weight (≈ 413 N)
    assert np.abs(after.cfrc_ext[:, 5]).sum() > 100.0
