"""MP-HalfCheetah objective terms on hand-made states, against MuJoCo C / hand arithmetic."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs


@pytest.fixture(scope="module")
def cheetah():
    from mujoco import mjx

    env = envs.make("mp_halfcheetah", backend="mjx")
    forward = jax.jit(lambda d: mjx.forward(env.mjx_model, d))
    return env, (jax.jit(env.reset), forward), jax.jit(env.step)


def _state_with(env, fns, qpos=None, qvel=None):
    reset, forward = fns
    s = reset(jax.random.PRNGKey(0))
    data = s.data.replace(
        qpos=jnp.asarray(env.init_qpos if qpos is None else qpos, jnp.float32),
        qvel=jnp.asarray(np.zeros(env.mj_model.nv) if qvel is None else qvel, jnp.float32),
    )
    data = forward(data)
    from envs.mujoco_base import physics_from_mjx

    return s.replace(data=data, info=env.initial_info(physics_from_mjx(data)))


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


@pytest.mark.parametrize("vx", [3.0, -3.0])
def test_forward_speed_is_abs_torso_velocity(cheetah, vx):
    env, reset, step = cheetah
    qvel = np.zeros(env.mj_model.nv)
    qvel[0] = vx
    s = step(_state_with(env, reset, qvel=qvel), jnp.zeros(env.action_size))
    before, after = _c_torso_after(env, env.init_qpos, qvel, np.zeros(env.action_size))
    expected = abs(after[0] - before[0]) / env.dt
    assert float(s.metrics["forward_speed"]) > 1.0  # moving either way counts (|v_x|, docs/method.md §9)
    np.testing.assert_allclose(float(s.metrics["forward_speed"]), expected, rtol=1e-3)
    np.testing.assert_allclose(float(s.metrics["vertical_speed"]), -abs(after[2] - before[2]) / env.dt, atol=1e-3)


def test_energy_is_minus_alpha_sum_ctrl_squared(cheetah):
    env, reset, step = cheetah
    s0 = _state_with(env, reset)
    small = step(s0, jnp.full((env.action_size,), 0.2))
    large = step(s0, jnp.full((env.action_size,), 0.9))
    # ctrl range is [-1, 1], so ctrl == action; α = 0.1.
    np.testing.assert_allclose(float(small.metrics["energy"]), -0.1 * 6 * 0.2**2, rtol=1e-5)
    np.testing.assert_allclose(float(large.metrics["energy"]), -0.1 * 6 * 0.9**2, rtol=1e-5)
    assert float(step(s0, jnp.zeros(env.action_size)).metrics["energy"]) == 0.0


def test_height_deviation_tracks_the_initial_torso_height(cheetah):
    env, reset, step = cheetah
    s0 = _state_with(env, reset)
    qpos = np.array(env.init_qpos)
    qpos[1] += 0.3  # rootz: torso raised 0.3 above the episode's initial height
    raised = s0.replace(data=_state_with(env, reset, qpos=qpos).data)
    s = step(raised, jnp.zeros(env.action_size))
    z0 = _c_torso_after(env, env.init_qpos, np.zeros(env.mj_model.nv), np.zeros(env.action_size))[0][2]
    z_after = _c_torso_after(env, qpos, np.zeros(env.mj_model.nv), np.zeros(env.action_size))[1][2]
    expected = -abs(z_after - z0)
    assert expected < -0.2
    np.testing.assert_allclose(float(s.metrics["height_deviation"]), expected, atol=1e-3)
