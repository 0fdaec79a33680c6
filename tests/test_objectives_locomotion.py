"""Sign and meaning of every objective term of MP-Hopper, MP-Walker and MP-Swimmer.

Hand-made states: ``env.reset(key)``, then ``qpos``/``qvel`` edited (MuJoCo C's ``mj_forward``
refreshes the kinematics), then one ``env.step``. Every case of an env runs in one compiled probe
(``tests/mjx_probe.py``) on ``backend="mujoco"``: the terms are the same function of the physics
on both backends, and tests/test_mujoco_envs.py holds MJX's to MuJoCo C's, so no MJX compile is
spent here. Expected values are computed independently:
speeds from the change of ``qpos`` (the root slide joints) over ``dt``, the energy by hand from
the actuator ctrl ranges, the head height from MuJoCo C kinematics of the torso capsule.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import envs
from tests.mjx_probe import run_cases


def hand_energy(env, action, alpha):
    lo, hi = env.mj_model.actuator_ctrlrange[:, 0], env.mj_model.actuator_ctrlrange[:, 1]
    a = np.clip(np.asarray(action, np.float64), -1, 1)
    ctrl = np.clip(lo + 0.5 * (a + 1) * (hi - lo), lo, hi)
    return -alpha * float(np.sum(ctrl**2))


def speed(r, dt, j):
    return abs(r["q1"][j] - r["q0"][j]) / dt


def wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def energy_cases(nu):
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, nu).astype(np.float32)
    return {
        "act_zero": ({}, {}, np.zeros(nu)),
        "act_small": ({}, {}, 0.25 * a),
        "act_mid": ({}, {}, a),
        "act_full": ({}, {}, np.where(a >= 0, 1.0, -1.0)),
        "act_beyond": ({}, {}, 3.0 * np.where(a >= 0, 1.0, -1.0)),  # clipped to the ctrl range
    }


def check_energy(env, res, alpha):
    assert env.alpha == alpha
    vals = []
    for n in ("act_zero", "act_small", "act_mid", "act_full", "act_beyond"):
        want = hand_energy(env, res[n]["action"], alpha)
        np.testing.assert_allclose(res[n]["terms"]["energy"], want, rtol=1e-5, atol=1e-12, err_msg=n)
        vals.append(res[n]["terms"]["energy"])
    assert vals[0] == 0.0
    assert vals[0] > vals[1] > vals[2] > vals[3]  # larger actions cost more
    np.testing.assert_allclose(vals[3], -alpha * env.action_size, rtol=1e-6)  # |ctrl| = 1 everywhere
    assert vals[4] == vals[3]


def check_metrics(env, res):
    for r in res.values():
        for o in env.objectives:
            assert r["metrics"][o.name] == r["terms"][o.name]


# ---- MP-Hopper ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hopper():
    env = envs.make("mp_hopper", backend="mujoco")
    z = np.zeros(env.action_size)
    cases = {
        "still": ({}, {}, z),
        "fwd": ({}, {0: 1.0}, z),
        "bwd": ({}, {0: -1.0}, z),
        "up": ({1: 0.1}, {1: 1.0}, z),  # lifted off the floor, moving up
        "down": ({1: 0.1}, {1: -1.0}, z),
        "tilt_fwd": ({2: 0.3}, {}, z),
        "tilt_bwd": ({2: -0.3}, {}, z),
        "tilt_wrapped": ({2: 2 * np.pi - 0.2}, {}, z),
        **energy_cases(env.action_size),
    }
    return env, run_cases(env, cases)


def test_hopper_layout(hopper):
    env, res = hopper
    assert env.objective_names == ("forward_speed", "vertical_speed", "pitch", "energy")
    assert env.partition == ((0, 1), (2, 3)) and env.frame_skip == 4
    np.testing.assert_allclose(env.dt, 0.008)
    check_metrics(env, res)


def test_hopper_forward_speed(hopper):
    env, res = hopper
    for n in ("fwd", "bwd"):
        t = res[n]["terms"]["forward_speed"]
        np.testing.assert_allclose(t, speed(res[n], env.dt, 0), rtol=1e-4, atol=1e-4, err_msg=n)
        np.testing.assert_allclose(t, 1.0, atol=0.05, err_msg=n)  # |v_x| ≈ 1 either way
    assert np.sign(res["fwd"]["q1"][0] - res["fwd"]["q0"][0]) == -np.sign(res["bwd"]["q1"][0] - res["bwd"]["q0"][0])
    assert res["still"]["terms"]["forward_speed"] < 0.05


def test_hopper_vertical_speed(hopper):
    env, res = hopper
    for n in ("up", "down"):
        t = res[n]["terms"]["vertical_speed"]
        np.testing.assert_allclose(t, -speed(res[n], env.dt, 1), rtol=1e-4, atol=1e-4, err_msg=n)
        np.testing.assert_allclose(t, -1.0, atol=0.1, err_msg=n)  # −|v_z| ≈ −1 either way (gravity)
    assert res["still"]["terms"]["vertical_speed"] > -0.05
    assert res["still"]["terms"]["vertical_speed"] <= 0


def test_hopper_pitch(hopper):
    env, res = hopper
    for n, angle in (("tilt_fwd", 0.3), ("tilt_bwd", 0.3), ("tilt_wrapped", 0.2)):
        t = res[n]["terms"]["pitch"]
        np.testing.assert_allclose(t, -abs(wrap(res[n]["q1"][2])), atol=1e-6, err_msg=n)
        np.testing.assert_allclose(t, -angle, atol=0.02, err_msg=n)
    assert res["still"]["terms"]["pitch"] > -0.02


def test_hopper_energy(hopper):
    env, res = hopper
    check_energy(env, res, 1e-3)


# ---- MP-Walker ------------------------------------------------------------------------------

HEAD = 0.25  # top of the torso capsule above the torso origin (half-length 0.2 + radius 0.05)


def c_head_z(env, qpos):
    """Head height from MuJoCo C kinematics: the top point of ``torso_geom``."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "torso_geom")
    return float((d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ np.array([0.0, 0.0, HEAD]))[2])


@pytest.fixture(scope="module")
def walker():
    env = envs.make("mp_walker", backend="mujoco")
    z = np.zeros(env.action_size)
    cases = {
        "still": ({}, {}, z),
        "fwd": ({}, {0: 1.5}, z),
        "bwd": ({}, {0: -1.5}, z),
        "raised": ({1: 0.1}, {}, z),
        "raised_more": ({1: 0.3}, {}, z),
        "lowered": ({1: -0.05}, {}, z),
        "tilt_fwd": ({2: 0.5}, {}, z),
        "tilt_bwd": ({2: -0.5}, {}, z),
        **energy_cases(env.action_size),
    }
    return env, run_cases(env, cases)


def test_walker_layout(walker):
    env, res = walker
    assert env.objective_names == ("forward_speed", "energy", "head_height_deviation", "pitch")
    assert env.partition == ((0, 1), (2, 3)) and env.frame_skip == 4
    np.testing.assert_allclose(env.head_offset, HEAD)
    check_metrics(env, res)


def test_walker_forward_speed(walker):
    env, res = walker
    for n in ("fwd", "bwd"):
        t = res[n]["terms"]["forward_speed"]
        np.testing.assert_allclose(t, speed(res[n], env.dt, 0), rtol=1e-4, atol=1e-4, err_msg=n)
        np.testing.assert_allclose(t, 1.5, atol=0.05, err_msg=n)
    assert res["still"]["terms"]["forward_speed"] < 0.05


def test_walker_head_height_deviation(walker):
    env, res = walker
    for n, expect in (("still", 0.0), ("raised", 0.1), ("raised_more", 0.3), ("lowered", 0.05),
                      ("tilt_fwd", HEAD * (1 - np.cos(0.5))), ("tilt_bwd", HEAD * (1 - np.cos(0.5)))):
        r = res[n]
        t = r["terms"]["head_height_deviation"]
        want = -abs(c_head_z(env, r["q1"]) - c_head_z(env, r["q_reset"]))
        np.testing.assert_allclose(t, want, atol=2e-6, err_msg=n)
        np.testing.assert_allclose(t, -expect, atol=0.01, err_msg=n)
        assert t <= 0
    assert res["raised_more"]["terms"]["head_height_deviation"] < res["raised"]["terms"]["head_height_deviation"]


def test_walker_pitch(walker):
    env, res = walker
    for n in ("tilt_fwd", "tilt_bwd"):
        t = res[n]["terms"]["pitch"]
        np.testing.assert_allclose(t, -abs(wrap(res[n]["q1"][2])), atol=1e-6, err_msg=n)
        np.testing.assert_allclose(t, -0.5, atol=0.02, err_msg=n)
    assert res["still"]["terms"]["pitch"] > -0.02


def test_walker_energy(walker):
    env, res = walker
    check_energy(env, res, 1e-3)


# ---- MP-Swimmer -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def swimmer():
    env = envs.make("mp_swimmer", backend="mujoco")
    z = np.zeros(env.action_size)
    cases = {
        "still": ({}, {}, z),
        "fwd": ({}, {0: 0.5}, z),
        "bwd": ({}, {0: -0.5}, z),
        "left": ({}, {1: 0.5}, z),
        "right": ({}, {1: -0.5}, z),
        "spin_ccw": ({}, {2: 1.5}, z),
        "spin_cw": ({}, {2: -1.5}, z),
        **energy_cases(env.action_size),
    }
    return env, run_cases(env, cases)


def test_swimmer_layout(swimmer):
    env, res = swimmer
    assert env.objective_names == ("forward_speed", "lateral_speed", "energy", "angular_speed")
    assert env.partition == ((0, 1), (2, 3)) and env.frame_skip == 4
    np.testing.assert_allclose(env.dt, 0.04)
    check_metrics(env, res)


def test_swimmer_forward_and_lateral_speed(swimmer):
    env, res = swimmer
    for n in ("fwd", "bwd"):
        t = res[n]["terms"]
        assert 0.4 < t["forward_speed"] <= 0.5  # |v_x| = 0.5 less one step of fluid drag
        np.testing.assert_allclose(t["forward_speed"], speed(res[n], env.dt, 0), rtol=1e-4, atol=1e-5, err_msg=n)
        assert t["lateral_speed"] > -0.25 * t["forward_speed"]
    for n in ("left", "right"):
        t = res[n]["terms"]
        assert t["lateral_speed"] < -0.25
        np.testing.assert_allclose(t["lateral_speed"], -speed(res[n], env.dt, 1), rtol=1e-4, atol=1e-5, err_msg=n)
        assert t["forward_speed"] < -0.25 * t["lateral_speed"]
    # at rest (qvel = 0, no gravity in the swimming plane): no motion
    assert res["still"]["terms"]["forward_speed"] < 1e-3 and res["still"]["terms"]["lateral_speed"] > -1e-3


def test_swimmer_angular_speed(swimmer):
    env, res = swimmer
    for n in ("spin_ccw", "spin_cw"):
        t = res[n]["terms"]["angular_speed"]
        np.testing.assert_allclose(t, -abs(res[n]["v1"][2]), atol=1e-6, err_msg=n)
        assert t < -0.5  # −|ω|, ω ≈ ±1.5 less the fluid drag of one step
    assert res["spin_ccw"]["v1"][2] > 0 > res["spin_cw"]["v1"][2]
    assert res["still"]["terms"]["angular_speed"] > res["spin_ccw"]["terms"]["angular_speed"]


def test_swimmer_energy(swimmer):
    env, res = swimmer
    check_energy(env, res, 1e-4)
