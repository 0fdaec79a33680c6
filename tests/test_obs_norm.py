"""Observation normalisation (docs/method.md §5) and the linear policy.

Oracles: numpy's mean and variance; the observations of an eager Python rollout of each
member; golden hashes of runs made before normalisation existed (commit 75f24fc), which
``obs_norm=False`` must reproduce bit for bit."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import envs
from mppn_jax import Config, ConfigError, evolve, zdt1, prepare
from mppn_jax.core import obs_norm
from mppn_jax import CompileCache
from mppn_jax.rl.policy import make_policy

# Revision 2's settings (before observation normalisation and the rank fill key): what the digests below ran.
PAPER = dict(policy="mlp", obs_norm=False, variation="de", F=0.5, CR=0.9, fill="level_sum")


def _stats_of(rows):
    s = obs_norm.empty(rows.shape[1])
    for r in rows:
        s = obs_norm.observe(s, jnp.asarray(r), jnp.float32(1.0))
    return s


def test_welford_and_chan_merge_match_numpy():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, (60, 5)).astype(np.float32)
    chunks = [data[:7], data[7:30], data[30:31], data[31:]]
    parts = [_stats_of(c) for c in chunks]
    junk = obs_norm.ObsStats(jnp.float32(4.0), jnp.full((5,), jnp.nan), jnp.ones((5,)))  # a diverged member
    skipped = obs_norm.ObsStats(jnp.float32(9.0), jnp.full((5,), 100.0), jnp.ones((5,)))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *parts, junk, skipped)
    merged = obs_norm.merge_rows(batch, jnp.array([True, True, True, True, True, False]))
    assert float(merged.count) == 60
    np.testing.assert_allclose(merged.mean, data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(merged.m2 / merged.count, data.var(0), rtol=1e-4)
    pair = obs_norm.merge(parts[0], obs_norm.merge(parts[1], obs_norm.merge(parts[2], parts[3])))
    np.testing.assert_allclose(pair.mean, data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(pair.m2 / pair.count, data.var(0), rtol=1e-4)
    norm = obs_norm.normaliser(merged)
    np.testing.assert_allclose(norm.std, data.std(0), rtol=1e-4)
    ident = obs_norm.normaliser(obs_norm.empty(5))
    assert np.all(np.asarray(ident.mean) == 0) and np.all(np.asarray(ident.std) == 1)
    np.testing.assert_allclose(obs_norm.apply(norm, jnp.asarray(data[0])),
                               np.clip((data[0] - data.mean(0)) / data.std(0), -5, 5), rtol=1e-4, atol=1e-5)


@pytest.fixture(scope="module")
def cargo():
    config = Config(env="mp_cargorobot", population_size=4, generations=2, horizon=6, hidden_sizes=(8,),
                    archive_size=8, obs_norm=True, progress=False, seed=2)
    run = prepare(config)
    _, init, step, _, _ = run.jitted
    return config, run.problem, run.knobs, run.epsilon_init, init, step


def _eager_observations(env, policy, thetas, key, norm, horizon):
    """Observations each member's policy sees, by a plain Python loop over steps."""
    rows = []
    for theta in thetas:
        state = env.reset(key)
        for _ in range(horizon):
            rows.append(np.asarray(state.obs))
            o = np.clip((np.asarray(state.obs) - norm[0]) / norm[1], -5, 5)
            state = env.step(state, policy.apply(jnp.asarray(theta), jnp.asarray(o)))
    return np.array(rows)


def test_running_statistics_are_those_of_every_members_observations(cargo):
    config, problem, knobs, eps, init, step = cargo
    env = envs.make("mp_cargorobot")
    policy = make_policy(env.observation_size, env.action_size, None, (8,), "tanh", "mlp")
    key = jax.random.PRNGKey(7)
    state = init(key, knobs, eps)
    _, key_eval = jax.random.split(key)
    key_stats, key_eval = jax.random.split(key_eval)
    first = lambda k: jax.random.split(k, 1)[0]  # noqa: E731  (the episode key every member shares)
    pop = np.asarray(state.population)
    # The calibration rollout (identity normaliser), then the evaluation under its statistics.
    calib = _eager_observations(env, policy, pop, first(key_stats), (0.0, 1.0), 6)
    norm0 = (calib.mean(0), np.where(calib.std(0) >= 1e-6, calib.std(0), 1.0))
    seen = np.concatenate([calib, _eager_observations(env, policy, pop, first(key_eval), norm0, 6)])
    np.testing.assert_allclose(np.asarray(state.norm.mean), np.broadcast_to(norm0[0], state.norm.mean.shape),
                               rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.norm.std), np.broadcast_to(norm0[1], state.norm.std.shape),
                               rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(float(state.obs_stats.count), len(seen))
    np.testing.assert_allclose(state.obs_stats.mean, seen.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(state.obs_stats.m2 / state.obs_stats.count, seen.var(0), rtol=1e-3, atol=1e-7)
    # Generation 1: every offspring is evaluated under the statistics so far, which then
    # absorb the offspring's observations.
    before = obs_norm.normaliser(state.obs_stats)
    new, _ = step(state, jax.random.PRNGKey(8), knobs)
    assert float(new.obs_stats.count) == len(seen) + len(seen) // 2
    rows = np.concatenate([np.asarray(new.norm.mean), np.asarray(new.norm.std)], axis=1)
    initial = np.concatenate([np.asarray(state.norm.mean[0]), np.asarray(state.norm.std[0])])
    after = np.concatenate([np.asarray(before.mean), np.asarray(before.std)])
    for row in rows:  # a survivor is an initial member or a generation-1 offspring
        assert np.array_equal(row, initial) or np.array_equal(row, after)
    assert any(np.array_equal(row, after) for row in rows)


def test_a_saved_policy_with_its_normaliser_reproduces_its_objectives(tmp_path):
    # MP-FTN is deterministic, so re-running a front member must give its stored objectives.
    config = Config(env="mp_ftn", env_options={"depth": 5}, population_size=8, generations=4, hidden_sizes=(8,),
                    archive_size=16, obs_norm=True, progress=False, seed=4)
    r = evolve(config, out_dir=str(tmp_path))
    npz = np.load(tmp_path / "front.npz", allow_pickle=False)
    assert npz["obs_mean"].shape == (len(r.front_objectives), r.problem.observation_size)
    norm = obs_norm.Normaliser(jnp.asarray(npz["obs_mean"]), jnp.asarray(npz["obs_std"]))
    # jitted: eagerly, every operation of the rollout compiled on its own (30 s)
    f, _ = jax.jit(r.problem.evaluate_normalised)(jax.random.PRNGKey(123), jnp.asarray(npz["params"]), norm)
    np.testing.assert_allclose(np.asarray(f), npz["objectives"], rtol=1e-6)
    # A calibration rollout, the initial evaluation, then G generations of N members, d = 5 steps.
    assert r.obs_stats["count"] == (4 + 2) * 8 * 5
    assert r.final["env_steps"] == (4 + 2) * 8 * 5


def test_resume_with_obs_norm_is_identical(tmp_path):
    base = dict(env="mp_cargorobot", population_size=4, generations=4, horizon=6, hidden_sizes=(8,),
                archive_size=8, obs_norm=True, progress=False, seed=3, checkpoint_every=2)
    full = evolve(Config(**base))
    evolve(Config(**{**base, "generations": 2}), out_dir=str(tmp_path))
    resumed = evolve(Config(**base), resume=str(tmp_path / "checkpoint.npz"))
    np.testing.assert_array_equal(resumed.population, full.population)
    np.testing.assert_array_equal(resumed.obs_stats["mean"], full.obs_stats["mean"])
    np.testing.assert_array_equal(resumed.front_norm["std"], full.front_norm["std"])


# Population and fitness of three runs at commit 75f24fc, before observation normalisation,
# the linear policy and the variation field existed (one XLA device). The same configs with
# the paper settings and obs_norm=False must give the same bits (MP-HalfCheetah with the solver
# settings it then had, now the "fast" preset).
GOLDEN = {
    "cargo_mppn": (dict(env="mp_cargorobot", population_size=8, generations=4, hidden_sizes=(8,), archive_size=16,
                        seed=5),
                   '595e0c163fec5090eb154ada5ff6ce4245653c64156b9de6318326a7b567c83f'),
    "cargo_nsga2": (dict(env="mp_cargorobot", algorithm="nsga2", population_size=8, generations=4, hidden_sizes=(8,),
                         archive_size=16, seed=5),
                    'f0ecff55f4b62d5d69fcd1cef57269d62a1f9561856dfc9f4d7ac53588410dfb'),
    "hc_mujoco_mppn": (dict(env="mp_halfcheetah", env_options={"backend": "mujoco", "solver_preset": "fast"},
                            population_size=8, generations=2, horizon=10, hidden_sizes=(8,), archive_size=16, seed=2),
                       'e139aa6c08b00b4379278060c909e8ee659e7b374d4bb3b63101babe8f034942'),
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_obs_norm_off_reproduces_the_earlier_results_bitwise(name):
    fields, digest = GOLDEN[name]
    r = evolve(Config(**fields, **PAPER, progress=False))
    assert hashlib.sha256(np.ascontiguousarray(r.population, np.float32).tobytes()).hexdigest() == digest


def test_linear_policy_is_one_affine_layer():
    env = envs.make("mp_cargorobot")
    pol = make_policy(env.observation_size, env.action_size, None, (64, 64), "tanh", "linear")
    assert pol.num_params == (env.observation_size + 1) * env.action_size  # hidden_sizes ignored
    theta = pol.init(jax.random.PRNGKey(0))
    params = pol.prepare(theta)
    leaves = jax.tree_util.tree_leaves(params)
    kernel = next(x for x in leaves if x.ndim == 2)
    bias = next(x for x in leaves if x.ndim == 1)
    o = np.linspace(-1, 1, env.observation_size).astype(np.float32)
    np.testing.assert_allclose(pol.apply(theta, jnp.asarray(o)), np.tanh(o @ np.asarray(kernel) + np.asarray(bias)),
                               rtol=1e-5)
    assert ravel_pytree(params)[0].shape == theta.shape


def test_policy_and_obs_norm_fields_are_validated_before_compiling(monkeypatch):
    for field, value in (("policy", "cnn"), ("obs_norm", "yes")):
        with pytest.raises(ConfigError, match=rf"config\.{field}: got .*allowed"):
            Config(**{field: value})
    monkeypatch.setattr(CompileCache, "jitted", lambda *a, **k: (_ for _ in ()).throw(AssertionError("compiled")))
    with pytest.raises(ConfigError, match="config.obs_norm: got True; allowed: false for 'zdt1'"):
        evolve(Config(env="zdt1", obs_norm=True, progress=False), problem=zdt1())
