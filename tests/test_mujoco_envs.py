"""Every MP-MuJoCo env: jit reset/step, declared sizes, no NaN, MJX vs MuJoCo C, and the two
backends against each other.

The MJX rollout (float32, tuned solver settings) is compared with MuJoCo C (float64) stepping
the *same* tuned model from the same initial state with the same actions for 20 control steps
(``tests/mujoco_oracle.py``). The ``backend="mujoco"`` rollout (MuJoCo C called from XLA) must
match that oracle to float32 rounding, and MJX within the stated MJX-vs-C tolerances.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tests.mujoco_oracle import c_rollout

AVAILABLE = [n for n in envs.MUJOCO_ENVS if __import__("importlib").util.find_spec(envs._MUJOCO[n]) is not None]
STEPS = 20
# Stated tolerances for 20 control steps (float32 MJX vs float64 C, same solver settings).
QPOS_ATOL, QVEL_ATOL, TERM_ATOL = 1e-3, 1e-2, 1e-2
# Observations (backend vs backend): the same relative-to-scale tolerance as the terms.
OBS_ATOL = 1e-2


def _run(env, key, actions):
    def run(key, actions):
        s0 = env.reset(key)

        def body(s, a):
            s = env.step(s, a)
            p = env.physics(s.data)
            return s, (p.qpos, p.qvel, s.reward, s.obs, s.metrics)

        return s0, jax.lax.scan(body, s0, actions)[1]

    s0, (qpos, qvel, reward, obs, metrics) = jax.jit(run)(key, jnp.asarray(actions))
    return env, s0, actions, np.asarray(qpos), np.asarray(qvel), np.asarray(reward), np.asarray(obs), metrics


@pytest.fixture(scope="module", params=AVAILABLE)
def rollout(request):
    env = envs.make(request.param, backend="mjx")
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(1), (STEPS, env.action_size), minval=-1, maxval=1))
    return _run(env, jax.random.PRNGKey(0), actions)


@pytest.fixture(scope="module")
def native(rollout):
    """The same episode on ``backend="mujoco"`` (same key, same actions)."""
    env = envs.make(rollout[0].name, backend="mujoco")
    return _run(env, jax.random.PRNGKey(0), rollout[2])


def test_declared_sizes(rollout):
    env, s0, _, qpos, _, reward, obs, _ = rollout
    assert s0.obs.shape == (env.observation_size,)
    assert obs.shape == (STEPS, env.observation_size)
    assert reward.shape == (STEPS, env.num_objectives) == (STEPS, 4)
    assert env.partition == ((0, 1), (2, 3))
    assert env.action_size == env.mj_model.nu
    assert np.all(env.low < env.high)


def test_no_nan_over_random_rollout(rollout):
    _, _, _, qpos, qvel, reward, obs, _ = rollout
    for x in (qpos, qvel, reward, obs):
        assert np.all(np.isfinite(x))


def test_metrics_hold_each_objective_term(rollout):
    env, _, _, _, _, reward, _, metrics = rollout
    for i, o in enumerate(env.objectives):
        np.testing.assert_array_equal(np.asarray(metrics[o.name]), reward[:, i])


def test_mjx_tracks_mujoco_c(rollout):
    env, s0, actions, qpos, qvel, reward, _, _ = rollout
    c_q, c_v, c_terms = c_rollout(env, s0.data.qpos, s0.data.qvel, actions)
    np.testing.assert_allclose(qpos, c_q, atol=QPOS_ATOL)
    np.testing.assert_allclose(qvel, c_v, atol=QVEL_ATOL)
    for i, o in enumerate(env.objectives):
        scale = max(1.0, float(np.max(np.abs(c_terms[o.name]))))
        np.testing.assert_allclose(reward[:, i], c_terms[o.name], atol=TERM_ATOL * scale, err_msg=o.name)


def test_native_backend_is_mujoco_c(rollout, native):
    """backend="mujoco" steps exactly the oracle's MuJoCo C (float64 state kept bit-exact)."""
    env, s0, actions, qpos, qvel, reward, _, _ = native
    p0 = env.physics(s0.data)
    np.testing.assert_array_equal(p0.qpos, rollout[1].data.qpos)  # same reset draw on both backends
    c_q, c_v, c_terms = c_rollout(env, p0.qpos, p0.qvel, actions)
    np.testing.assert_allclose(qpos, c_q, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(qvel, c_v, rtol=1e-5, atol=1e-5)
    for i, o in enumerate(env.objectives):
        np.testing.assert_allclose(reward[:, i], c_terms[o.name], rtol=1e-4, atol=1e-5, err_msg=o.name)


def test_backends_agree(rollout, native):
    """MJX and MuJoCo C give the same observations and terms within the MJX-vs-C tolerances."""
    env = rollout[0]
    for (a, b, atol, what) in ((rollout[6], native[6], OBS_ATOL, "obs"), (rollout[5], native[5], TERM_ATOL, "terms")):
        scale = np.maximum(1.0, np.max(np.abs(b), axis=0))  # per observation / objective
        assert a.shape == b.shape
        bad = np.abs(a - b) > atol * scale
        assert not bad.any(), f"{env.name} {what}: columns {np.unique(np.nonzero(bad)[1]).tolist()} differ"


def test_reset_noise_depends_on_key_only(native):
    """On ``backend="mujoco"``, whose reset compiles in a second: the noise and the observation
    are the same code on both backends (MJX's reset is the C oracle's start in the tests above)."""
    env = native[0]
    r = jax.jit(env.reset)
    a, b, c = r(jax.random.PRNGKey(3)), r(jax.random.PRNGKey(3)), r(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(a.obs, b.obs)
    assert not np.array_equal(a.obs, c.obs)


def test_tiny_evolve_on_mjx():
    """Two generations of ``evolve`` on MJX physics, on MP-Swimmer: the smallest model, so the
    least compilation (the ``mujoco`` backend's ``evolve`` is in ``tests/test_native_backend.py``)."""
    from mppn_jax import Config, evolve

    r = evolve(Config(env="mp_swimmer", population_size=4, generations=2, horizon=10, hidden_sizes=(8,),
                      archive_size=8, progress=False))
    assert r.fitness.shape == (4, 4) and np.all(np.isfinite(r.fitness))
    assert len(r.front_objectives) >= 1
    # Every objective lies on its side of zero: |v_x| >= 0, the three costs <= 0.
    assert np.all(r.fitness[:, 0] >= 0) and np.all(r.fitness[:, 1:] <= 0)
    assert r.history["mphv"].shape == (2,)
