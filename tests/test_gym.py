"""The Gymnasium / MO-Gymnasium adapter (issue 16 item 6; docs/gym.md).

Oracles: the engine itself (``make_rollout`` through ``LoadedPolicy.evaluate``, and
``policy_file.replay`` / ``trace``, the replay command's episodes), the engine's MuJoCo C backend
(its float64 state rows), gymnasium's own ``check_env``, MO-Gymnasium's wrappers with the
weighted sums recomputed here in numpy. Horizons of 5-20 steps.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings

import gymnasium
from gymnasium.utils.env_checker import check_env
import jax
import jax.numpy as jnp
import mo_gymnasium
import mujoco
import numpy as np
import pytest

import envs
import envs.gym as eg
from mppn_jax.errors import ConfigError
from mppn_jax.core.obs_norm import Normaliser
from mppn_jax.tools.policy_file import LoadedPolicy, replay

ALL = tuple(eg.IDS)
T = 20


def _policy(env, horizon, seed=0):
    """A random 2x64 MLP as a policy file would hold it (θ ~ N(0, 0.3²), numpy: no compiles),
    with a random normaliser on the continuous envs (so obs normalisation is part of the check)."""
    meta = {"policy": "mlp", "hidden_sizes": [64, 64], "activation": "tanh", "observation_size": env.observation_size,
            "action_size": env.action_size, "num_actions": env.num_actions, "horizon": horizon,
            "episodes_per_member": 1}
    rng = np.random.default_rng(seed)
    theta = rng.normal(0.0, 0.3, LoadedPolicy(np.zeros(1), None, meta).policy.num_params).astype(np.float32)
    norm = None
    if not env.discrete:
        n = env.observation_size
        norm = Normaliser(jnp.asarray(rng.normal(0.0, 0.1, n), jnp.float32),
                          jnp.asarray(rng.uniform(0.5, 2.0, n), jnp.float32))
    return LoadedPolicy(theta, norm, meta)


@pytest.fixture(scope="module")
def engine():
    """Per env, built once: the engine's env (MP-MuJoCo on the ``mujoco`` backend, through the
    FFI), a random policy, the engine's evaluation of it (``make_rollout``, one reset draw,
    jitted) and its actions as the adapter's users would compute them (``loop_jit``)."""
    cache = {}

    def get(name):
        if name not in cache:
            env = envs.make(name, **({"backend": "mujoco", "nthread": 1} if name in envs.MUJOCO_ENVS else {}))
            horizon = env.default_horizon if name == "mp_ftn" else T
            pol = _policy(env, horizon)
            evaluate = jax.jit(lambda k: pol.evaluate(env, k, episodes=1))
            cache[name] = env, pol, evaluate, eg.loop_jit(pol.act)
        return cache[name]

    return get


def _episode(g, act, states=None, **reset):
    """Run one gym episode with ``act``; per-step rewards ``(n, M)`` float32. ``states``: a
    list to append, per step, the ctrl written and the MjData's full float64 state after it."""
    obs, _ = g.reset(**reset)
    rewards = []
    while True:
        obs, r, terminated, truncated, _ = g.step(np.asarray(act(obs)))
        rewards.append(r)
        if states is not None:
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            row = np.empty(mujoco.mj_stateSize(g.model, spec))
            mujoco.mj_getState(g.model, g.data, row, spec)
            states.append((g.data.ctrl.copy(), row))
        if terminated or truncated:
            return np.array(rewards)


def _assert_sums_to_objectives(env, rewards, objectives):
    """sum(rewards) = n × objectives (MP-FTN: = objectives), to float32 rounding. The engine adds
    each step's terms into a float32 total inside XLA, which may fuse a term's last multiply
    into that addition (one rounding fewer than adding the rounded reward), and then divides by
    n: per addition at most 2⁻²⁴ of the running total, and n ulps of f for the division."""
    n = 1 if env.aggregation == "sum" else len(rewards)
    partial = np.abs(np.cumsum(rewards, axis=0, dtype=np.float64)).max(axis=0)
    bound = 2 * len(rewards) * 2.0**-24 * partial + n * np.spacing(np.abs(objectives))
    err = np.abs(rewards.sum(axis=0, dtype=np.float64) - n * objectives.astype(np.float64))
    assert (err <= bound).all(), (err, bound)


def test_ids_are_registered_with_the_engines_spaces(engine):
    for name, gym_id in eg.IDS.items():
        env = engine(name)[0]
        for g in (gymnasium.make(gym_id, horizon=6), mo_gymnasium.make(gym_id, horizon=6)):
            u = g.unwrapped
            assert isinstance(u, eg.MultiPartyEnv) and u.spec.id == gym_id
            assert u.reward_dim == env.num_objectives and u.reward_space.shape == (env.num_objectives,)
            assert u.observation_space.shape == (env.observation_size,)
            assert u.objective_names == env.objective_names and u.partition == env.partition
            if env.discrete:
                assert u.action_space == gymnasium.spaces.Discrete(env.num_actions)
            else:
                assert u.action_space.shape == (env.action_size,)
                assert (u.action_space.low == -1).all() and (u.action_space.high == 1).all()
            g.close()
    assert type(eg.make("mp_hopper")).__name__ == "MujocoMultiPartyEnv"


# check_env's warnings that an MO env raises by design: a vector reward (MO-Gymnasium's
# convention; mo_gymnasium.make turns the passive checker off for it) and observation boxes
# without finite bounds (as gymnasium's own MuJoCo envs).
_EXPECTED = ("The reward returned by `step()` must be a float", "A Box observation space minimum value is -infinity",
             "A Box observation space maximum value is infinity")


@pytest.mark.parametrize("name", ALL)
def test_gymnasium_check_env_passes(name):
    env = gymnasium.make(eg.IDS[name], horizon=6).unwrapped  # MP-FTN: depth 6
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in _EXPECTED)]
    assert unexpected == []
    assert any(_EXPECTED[0] in str(w.message) for w in caught)  # it did see the vector reward


@pytest.mark.parametrize("name", ALL)
def test_rewards_sum_to_horizon_times_engine_objectives(name, engine):
    """A random policy in the gym env with the engine's evaluation key k: its rewards sum to
    T × the objectives of the engine's evaluation with k. On the MP-MuJoCo envs the adapter's
    MjData also holds, after every step, the float64 state row that the engine's backend
    computes from the same reset draw and ctrl (``NativeStepper.reset_host``/``step_host``:
    ``mujoco.batch``, bitwise the FFI's, tests/test_native_backend.py), bit for bit."""
    env, pol, evaluate, act = engine(name)
    key = jax.random.PRNGKey(11)
    g = eg.make(name, horizon=pol.meta["horizon"])
    states = [] if name in envs.MUJOCO_ENVS else None
    rewards = _episode(g, act, states, options={"key": key})
    assert rewards.shape == (pol.meta["horizon"], env.num_objectives)
    _assert_sums_to_objectives(env, rewards, np.asarray(evaluate(key)))
    if states is not None:
        # The reset draw as the rollout computes it (the objectives above agree, so it is the engine's).
        qpos, qvel = eg.loop_jit(env.sample_initial)(jax.random.split(key, 1)[0])
        raw, _ = env.native.reset_host(np.asarray(qpos, np.float32), np.asarray(qvel, np.float32))
        for ctrl, row in states:
            raw, _ = env.native.step_host(raw, ctrl.astype(np.float32))
            np.testing.assert_array_equal(row, np.asarray(raw).view(np.float64))


def _one_episode(env, pol, key):
    """Per-step rewards ``(1, T, M)`` and alive flags of one episode (``key``'s reset draw), the
    env's jitted reset and steps under ``vmap`` over a batch of one."""

    def episode(k):
        def body(state, _):
            alive = 1.0 - state.done
            state = env.step(state, pol.act(state.obs))
            return state, (state.reward, alive)

        return jax.lax.scan(body, env.reset(jax.random.split(k, 1)[0]), None, length=pol.meta["horizon"])[1]

    rewards, alive = jax.jit(jax.vmap(episode))(key[None])
    return np.asarray(rewards), np.asarray(alive)


@pytest.mark.parametrize("name", ["mp_cargorobot", "mp_halfcheetah"])
def test_seeded_episodes_are_the_replay_commands_episodes(name, engine):
    """reset(seed=s) and the resets after it run episodes 0, 1, 2 of ``replay --seed s``: their
    reset keys are ``split(split(PRNGKey(s), K)[k], 1)[0]``, their rewards sum to the engine's
    evaluation with ``split(PRNGKey(s), K)[k]``, and episode 0's per-step rewards are those of
    the env's own jitted steps over one episode (a batch of one, as the adapter acts: ``trace``
    batches at least two episodes, whose policy matmul rounds differently) to 4 float32 ulps.
    Not always bitwise: XLA may fuse a term's last multiply-add into an FMA in one program and
    not in another (seen once in 80 rewards here). ``replay`` over K > 1 episodes batches them,
    which moves the engine's own values by ulps too."""
    env, pol, evaluate, act = engine(name)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    want_trace, alive = _one_episode(env, pol, keys[0])
    g = eg.make(name, horizon=pol.meta["horizon"])
    got = []
    for k in range(3):
        _, info = g.reset(seed=4) if k == 0 else g.reset()
        np.testing.assert_array_equal(info["reset_key"], jax.random.split(keys[k], 1)[0])
        got.append(_episode(g, act, options={"reset_key": info["reset_key"]}))
        _assert_sums_to_objectives(env, got[k], np.asarray(evaluate(keys[k])))
    np.testing.assert_array_max_ulp(got[0], want_trace[0], maxulp=4)
    assert alive.all() and not np.array_equal(got[0], got[1])
    if name == "mp_cargorobot":
        np.testing.assert_allclose(np.mean(got, axis=1), replay(pol, 3, seed=4, env=env), rtol=1e-5, atol=1e-6)


def test_loop_jit_computes_ctrl_as_the_rollout_does():
    """ctrl from the actions as a rollout-shaped program computes it (a vmap over members of a
    scan over 300 steps): ``loop_jit`` gives the same bits on every MP-MuJoCo env; a bare jit
    does not on the envs with a ±1 ctrl range (XLA folds −1 + 0.5·(a + 1)·2 into a there)."""
    actions = np.random.default_rng(5).uniform(-1.2, 1.2, (2, 300, 17)).astype(np.float32)
    bare_differs = []
    for name in envs.MUJOCO_ENVS:
        env = eg.make(name).mp_env
        a = actions[..., : env.action_size]
        rollout = jax.jit(jax.vmap(lambda xs: jax.lax.scan(lambda c, x: (c, env.ctrl_from_action(x)), 0, xs)[1]))
        want = np.asarray(rollout(a))
        to_ctrl = eg.loop_jit(env.ctrl_from_action)
        got = np.stack([[np.asarray(to_ctrl(x)) for x in row] for row in a[:, :40]])
        np.testing.assert_array_equal(got, want[:, :40])
        bare_differs.append(not np.array_equal(np.asarray(jax.jit(env.ctrl_from_action)(a)), want))
    assert any(bare_differs)  # so the comparison above can tell the two apart


def test_linear_reward_and_episode_statistics():
    """MO-Gymnasium's LinearReward gives w · r of the vector reward (recomputed here from a
    second, unwrapped env with the same seed and actions); MORecordEpisodeStatistics sums it."""
    gym_id, w = eg.IDS["mp_swimmer"], np.array([0.4, 0.3, 0.2, 0.1])
    plain = mo_gymnasium.make(gym_id, horizon=6)
    scalar = mo_gymnasium.wrappers.LinearReward(mo_gymnasium.make(gym_id, horizon=6), weight=w)
    stats = mo_gymnasium.wrappers.MORecordEpisodeStatistics(mo_gymnasium.make(gym_id, horizon=6))
    for e in (plain, scalar, stats):
        e.reset(seed=9)
    actions = np.random.default_rng(0).uniform(-1, 1, (6, plain.action_space.shape[0])).astype(np.float32)
    vectors = []
    for t, a in enumerate(actions):
        _, r, _, _, _ = plain.step(a)
        _, s, _, trunc, info = scalar.step(a)
        _, r_stats, _, trunc_stats, info_stats = stats.step(a)
        vectors.append(r)
        assert np.isscalar(s) or np.ndim(s) == 0
        assert float(s) == pytest.approx(sum(float(w[i]) * float(r[i]) for i in range(4)), rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(info["vector_reward"], r)
        np.testing.assert_array_equal(r_stats, r)
        assert trunc == trunc_stats == (t == 5)
    np.testing.assert_allclose(info_stats["episode"]["r"], np.sum(vectors, axis=0, dtype=np.float64), rtol=1e-6)
    assert info_stats["episode"]["l"] == 6


@pytest.mark.parametrize("call, words", [
    (lambda: eg.make("mp_nope"), "config.env"),
    (lambda: eg.make("mp_cargorobot", horizon=0), "envs.gym.make horizon"),
    (lambda: eg.make("mp_ftn", depth=5, horizon=3), "depth 5"),
    (lambda: eg.make("mp_hopper", render_mode="human"), "envs.gym.make render_mode"),
    (lambda: eg.make("mp_cargorobot", render_mode="rgb_array"), "envs.gym.make render_mode"),
    (lambda: eg.make("mp_cargorobot", width=64), "envs.gym.make width"),
    (lambda: eg.make("mp_hopper", height=0), "envs.gym.make height"),
    (lambda: eg.make("mp_hopper", backend="warp"), "config.env_options.backend"),
    (lambda: eg.make("mp_cargorobot").reset(options={"keys": 1}), "envs.gym.reset options"),
    (lambda: eg.make("mp_cargorobot").reset(options={"key": np.zeros(3, np.uint32)}), "envs.gym.reset options.key"),
    (lambda: eg.make("mp_cargorobot").reset(seed=-1), "envs.gym.reset seed"),
])
def test_bad_input_is_one_line_config_error(call, words):
    with pytest.raises(ConfigError) as e:
        call()
    assert words in str(e.value) and "allowed" in str(e.value) and "\n" not in str(e.value)


def test_step_before_reset_and_after_the_end_is_refused():
    g = eg.make("mp_cargorobot", horizon=2)
    with pytest.raises(gymnasium.error.ResetNeeded):
        g.step(np.zeros(2, np.float32))
    g.reset(seed=0)
    g.step(np.zeros(2, np.float32))
    assert g.step(np.zeros(2, np.float32))[3] is True
    with pytest.raises(gymnasium.error.ResetNeeded):
        g.step(np.zeros(2, np.float32))


_RENDER = """
import gymnasium, numpy as np
from gymnasium.utils.env_checker import check_env
# "module:id": gymnasium imports envs.gym, which registers the ids
env = gymnasium.make("envs.gym:mppn/MPHalfCheetah-v0", render_mode="rgb_array", width=96, height=64, horizon=40)
check_env(env.unwrapped)  # its render checks too
env.reset(seed=0)
frames = [env.render()]
for _ in range(30):
    env.step(np.ones(6, np.float32))
frames.append(env.render())
env.close()
np.save({path!r}, np.stack(frames))
"""


def test_rgb_array_frames_show_the_model_moving(tmp_path):
    """Offscreen frames (EGL, a fresh process: MUJOCO_GL is read when mujoco is imported)."""
    path = str(tmp_path / "frames.npy")
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": os.getcwd()}
    done = subprocess.run([sys.executable, "-c", _RENDER.format(path=path)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    frames = np.load(path)
    assert frames.shape == (2, 64, 96, 3) and frames.dtype == np.uint8
    assert all(f.std() > 5 for f in frames)  # not blank
    assert np.abs(frames[0].astype(int) - frames[1].astype(int)).mean() > 1  # the cheetah moved


def test_example_script_runs():
    """docs/examples/mo_gymnasium_search.py, run as its docstring documents it, shows what it says."""
    import runpy

    main = runpy.run_path(os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "mo_gymnasium_search.py"))["main"]
    # The command its docstring documents, as documented; then what the docstring says it shows.
    doc = main.__globals__["__doc__"]
    argv = re.search(r"python docs/examples/mo_gymnasium_search.py (.*)", doc).group(1).split()
    results = main(argv)
    assert [r["party_weights"] for r in results] == [(1.0, 0.0), (0.5, 0.5), (0.0, 1.0)]
    env = envs.make("mp_halfcheetah")
    assert argv[:2] == ["--env", "mppn/MPHalfCheetah-v0"]
    for r in results:
        assert list(r["objectives"]) == list(env.objective_names)
        assert np.isfinite(list(r["objectives"].values())).all() and np.isfinite(r["scalar_return"])
    run, still = results[0]["objectives"], results[2]["objectives"]
    assert run != still  # different weights, different policies
    # Each party's favoured objectives are higher under its own weights (as the docstring says:
    # a running policy for efficiency, a still one for safety).
    assert run["forward_speed"] > 1.0 > still["forward_speed"]
    assert still["energy"] > run["energy"]
