"""Every MP-MuJoCo env: jit reset/step, declared sizes, no NaN, MJX vs MuJoCo C, and the two
backends against each other.

The MJX rollout (float32, the default ``"faithful"`` solver settings) of ``2 * EPISODES``
episodes per env (``vmap``-ed: one compile per env), half under uniform random actions and half
under smooth ones (per-actuator sinusoids), is compared with MuJoCo C (float64) stepping the
*same* model from each episode's initial state with the same actions for 20 control steps
(``tests/mujoco_oracle.py``). The ``backend="mujoco"`` rollout (MuJoCo C called from XLA) must
match that oracle to float32 rounding, and MJX within the stated MJX-vs-C tolerances. The reset
and action keys are used by no other test nor by ``benchmarks/engine/fidelity.py`` (which chose the
settings), so the check is on fresh episodes.

One exception, measured there (docs/fidelity.md §3): MP-HalfCheetah is chaotic at float32
precision within 20 steps (MuJoCo C moved by 1e-7 in qpos at reset leaves the tolerance as often
as MJX does; no solver setting changes MJX's gap; a contact event can part the two within 8
steps). Its float32 episodes are held to the tolerances over their first ``CHAOS_STEPS`` steps,
and in float64 the same episodes must equal C over all 20 (``test_mjx_in_float64_is_mujoco_c``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from tests.mjx_probe import FAST_COMPILE, primitive_names
from tests.mujoco_oracle import c_rollout

AVAILABLE = [n for n in envs.MUJOCO_ENVS if __import__("importlib").util.find_spec(envs._MUJOCO[n]) is not None]
STEPS = 20
EPISODES = 3  # per action kind: 3 random + 3 smooth episodes per env
KINDS = ("random",) * EPISODES + ("smooth",) * EPISODES
RESET_KEY, ACTION_KEY = 816, 817  # fresh: no other test, nor benchmarks/engine/fidelity.py, uses them
# Stated tolerances for 20 control steps (float32 MJX vs float64 C, same solver settings).
QPOS_ATOL, QVEL_ATOL, TERM_ATOL = 1e-3, 1e-2, 1e-2
# Envs chaotic at float32 precision (benchmarks/engine/fidelity.py): the control steps over which float32
# MJX is held to the tolerances (5: the largest gap on 26 episodes was 6e-6 / 7e-4 in qpos /
# qvel; by step 8 one episode had left the qvel tolerance); over all STEPS in float64, within these
# (MJX in float64 measured 4e-12 / 5e-10 from C after 20 steps).
CHAOS_STEPS = {"mp_halfcheetah": 5}
X64_QPOS_ATOL, X64_QVEL_ATOL = 1e-8, 1e-6
# Observations (backend vs backend): the same relative-to-scale tolerance as the terms.
OBS_ATOL = 1e-2


class Rollout(NamedTuple):
    env: Any
    qpos0: np.ndarray  # (E, nq) the reset state
    qvel0: np.ndarray  # (E, nv)
    obs0: np.ndarray  # (E, obs)
    actions: np.ndarray  # (E, T, nu)
    qpos: np.ndarray  # (E, T, nq) after each control step
    qvel: np.ndarray  # (E, T, nv)
    reward: np.ndarray  # (E, T, M)
    obs: np.ndarray  # (E, T, obs)
    metrics: dict  # name -> (E, T)
    primitives: set  # every primitive the rollout's jaxpr holds


def _actions(env) -> np.ndarray:
    """``(2 * EPISODES, STEPS, nu)``: uniform in the action box, then per-actuator sinusoids
    (0.5-2 Hz of simulated time, random phase, amplitude 0.5-1)."""
    kr, kf, kp, ka = jax.random.split(jax.random.PRNGKey(ACTION_KEY), 4)
    shape = (EPISODES, 1, env.action_size)
    rand = jax.random.uniform(kr, (EPISODES, STEPS, env.action_size), minval=-1, maxval=1)
    t = np.arange(STEPS)[None, :, None] * env.dt
    f, ph = jax.random.uniform(kf, shape, minval=0.5, maxval=2.0), jax.random.uniform(kp, shape, maxval=2 * np.pi)
    smooth = jax.random.uniform(ka, shape, minval=0.5, maxval=1.0) * jnp.sin(2 * np.pi * f * t + ph)
    return np.asarray(jnp.concatenate([rand, smooth]), np.float32)


def _run(env, actions) -> Rollout:
    keys = jax.random.split(jax.random.PRNGKey(RESET_KEY), len(actions))

    def run(key, actions):
        s0 = env.reset(key)

        def body(s, a):
            s = env.step(s, a)
            p = env.physics(s.data)
            return s, (p.qpos, p.qvel, s.reward, s.obs, s.metrics)

        p0 = env.physics(s0.data)
        return (p0.qpos, p0.qvel, s0.obs), jax.lax.scan(body, s0, actions)[1]

    # One compile per env and backend, with the engine's options (without the fusion emitters,
    # vmapped MJX kinematics of the pusher's chain are pathologically slow) at the cheap
    # optimisation level of tolerance checks (tests/mjx_probe.py).
    traced = jax.jit(jax.vmap(run)).trace(keys, actions)
    fn = traced.lower().compile(compiler_options=FAST_COMPILE)
    (q0, v0, o0), (qpos, qvel, reward, obs, metrics) = jax.device_get(fn(keys, actions))
    return Rollout(env, q0, v0, o0, actions, qpos, qvel, reward, obs, metrics, primitive_names(traced.jaxpr))


@pytest.fixture(scope="module", params=AVAILABLE)
def rollout(request):
    env = envs.make(request.param, backend="mjx")
    return _run(env, _actions(env))


@pytest.fixture(scope="module")
def native(rollout):
    """The same episodes on ``backend="mujoco"`` (same keys, same actions)."""
    return _run(envs.make(rollout.env.name, backend="mujoco"), rollout.actions)


def _within(name, got, want, atol, rtol=0.0):
    """``[(what, largest excess)]`` where ``got`` leaves ``atol + rtol * |want|`` of ``want``."""
    excess = np.abs(np.asarray(got, np.float64) - want) - (atol + rtol * np.abs(want))
    worst = float(np.max(np.where(np.isfinite(excess), excess, np.inf)))
    return [(name, worst)] if worst > 0 else []


def test_declared_sizes(rollout):
    r, env, e = rollout, rollout.env, len(KINDS)
    assert r.obs0.shape == (e, env.observation_size)
    assert r.obs.shape == (e, STEPS, env.observation_size)
    assert r.reward.shape == (e, STEPS, env.num_objectives) == (e, STEPS, 4)
    assert env.partition == ((0, 1), (2, 3))
    assert env.action_size == env.mj_model.nu
    assert np.all(env.low < env.high)


def test_no_nan_over_random_rollout(rollout):
    for x in (rollout.qpos, rollout.qvel, rollout.reward, rollout.obs):
        assert np.all(np.isfinite(x))


def test_metrics_hold_each_objective_term(rollout):
    for i, o in enumerate(rollout.env.objectives):
        np.testing.assert_array_equal(np.asarray(rollout.metrics[o.name]), rollout.reward[..., i])


def test_mjx_rollout_calls_no_lapack_kernel(rollout):
    """jaxlib's batched LAPACK kernels wait on XLA's intra-op pool from inside a pool thread (with
    a device per core that deadlocked the MP-Humanoid rollout at N = 256): envs/mjx_unroll.py
    rewrites MJX's factorisations, so the vmapped reset and steps hold none (MP-Humanoid, nv = 27,
    takes the column-oriented forms)."""
    assert "scan" in rollout.primitives  # the walk reached into the program
    assert not {"cholesky", "triangular_solve"} & rollout.primitives


def test_mjx_tracks_mujoco_c(rollout):
    """Every episode, random and smooth, within the tolerances of the C oracle, qpos and qvel
    counted separately."""
    r, env = rollout, rollout.env
    bad = []
    t = CHAOS_STEPS.get(env.name, STEPS)  # chaotic at float32: see test_mjx_in_float64_is_mujoco_c
    for j, kind in enumerate(KINDS):
        c_q, c_v, c_terms = c_rollout(env, r.qpos0[j], r.qvel0[j], r.actions[j][:t])
        errs = _within("qpos", r.qpos[j, :t], c_q, QPOS_ATOL) + _within("qvel", r.qvel[j, :t], c_v, QVEL_ATOL)
        for i, o in enumerate(env.objectives):
            scale = max(1.0, float(np.max(np.abs(c_terms[o.name]))))
            errs += _within(o.name, r.reward[j, :t, i], c_terms[o.name], TERM_ATOL * scale)
        bad += [f"episode {j} ({kind}) {what} beyond by {x:.2g}" for what, x in errs]
    assert not bad, f"{env.name} ({env.solver_settings}): " + "; ".join(bad)


@pytest.mark.parametrize("name", sorted(CHAOS_STEPS))
def test_mjx_in_float64_is_mujoco_c(name):
    """Where float32 is chaotic, the same solver in float64: MJX's episodes (same keys and
    actions as above, default settings) equal C's to what float64 chaos leaves after 20 steps."""
    if name not in AVAILABLE:
        pytest.skip(f"{name} is not installed")
    with jax.enable_x64(True):
        env = envs.make(name, backend="mjx")
        r = _run(env, _actions(env))
    assert r.qpos.dtype == np.float64
    bad = []
    for j in range(len(r.actions)):
        c_q, c_v, _ = c_rollout(env, r.qpos0[j], r.qvel0[j], r.actions[j])
        errs = _within("qpos", r.qpos[j], c_q, X64_QPOS_ATOL) + _within("qvel", r.qvel[j], c_v, X64_QVEL_ATOL)
        bad += [f"episode {j} {what} beyond by {x:.2g}" for what, x in errs]
    assert not bad, f"{name} in float64: " + "; ".join(bad)


def test_native_backend_is_mujoco_c(rollout, native):
    """backend="mujoco" steps exactly the oracle's MuJoCo C (float64 state kept bit-exact)."""
    r, env = native, native.env
    # Same reset draws on both backends, to float32 rounding: MP-Humanoid's quaternion is
    # normalised in float64 by MuJoCo C and in float32 by MJX (1 ulp apart).
    np.testing.assert_allclose(r.qpos0, rollout.qpos0, rtol=1e-6, atol=1e-9)
    bad = []
    for j, kind in enumerate(KINDS):
        c_q, c_v, c_terms = c_rollout(env, r.qpos0[j], r.qvel0[j], r.actions[j])
        errs = _within("qpos", r.qpos[j], c_q, 1e-6, 1e-6) + _within("qvel", r.qvel[j], c_v, 1e-5, 1e-5)
        for i, o in enumerate(env.objectives):
            errs += _within(o.name, r.reward[j, :, i], c_terms[o.name], 1e-5, 1e-4)
        bad += [f"episode {j} ({kind}) {what} beyond by {x:.2g}" for what, x in errs]
    assert not bad, f"{env.name}: " + "; ".join(bad)


def test_backends_agree(rollout, native):
    """MJX and MuJoCo C give the same observations and terms within the MJX-vs-C tolerances
    (over the steps float32 can follow, ``CHAOS_STEPS``)."""
    env = rollout.env
    t = CHAOS_STEPS.get(env.name, STEPS)
    for (a, b, atol, what) in ((rollout.obs[:, :t], native.obs[:, :t], OBS_ATOL, "obs"),
                               (rollout.reward[:, :t], native.reward[:, :t], TERM_ATOL, "terms")):
        assert a.shape == b.shape
        scale = np.maximum(1.0, np.max(np.abs(b), axis=(0, 1)))  # per observation / objective
        bad = np.abs(a - b) > atol * scale
        assert not bad.any(), f"{env.name} {what}: columns {np.unique(np.nonzero(bad)[2]).tolist()} differ"


def test_reset_noise_depends_on_key_only(native):
    """On ``backend="mujoco"``, whose reset compiles in a second: the noise and the observation
    are the same code on both backends (MJX's reset is the C oracle's start in the tests above)."""
    env = native.env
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
