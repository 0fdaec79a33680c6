"""The MOPPO hybrid, ``algorithm="mppn_moppo"`` (mppn_jax/rl/moppo.py, mppn_jax/rl/ppo.py;
docs/method.md §10).

Oracles: for PPO alone, a hand-written numpy GAE recursion and a hand-computed golden case,
central finite differences of the surrogate in float64, and the engine's own evaluation rollout
(not PPO's numbers) scoring policies before and after PPO on MP-CargoRobot; for the hybrid, the
observation statistics' own count of evaluated steps (PPO's observations do not enter it) and
the budget formula against a hand count and the in-loop count; a plain ``mppn`` run, which the
hybrid must reproduce bit for bit when PPO cannot move θ; an uninterrupted run against a resumed
one; hand-made cases of the subset and party rules.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import envs
from mppn_jax import Config, ConfigError, evolve
from mppn_jax.rl import moppo, ppo
from mppn_jax.rl.policy import MLP, make_policy
from mppn_jax.rl.rollout import make_rollout


# ---- PPO alone (mppn_jax/rl/ppo.py) ------------------------------------------------------------
def numpy_gae(r, v, last, term, gamma, lam):
    """GAE by the textbook backward loop."""
    adv = np.zeros(len(r))
    acc = 0.0
    for t in reversed(range(len(r))):
        nxt = last if t == len(r) - 1 else v[t + 1]
        nonterminal = 1.0 - term[t]
        delta = r[t] + gamma * nonterminal * nxt - v[t]
        acc = delta + gamma * lam * nonterminal * acc
        adv[t] = acc
    return adv, adv + v


def test_gae_golden_case_by_hand():
    # T = 2, γ = λ = 0.5: δ1 = 2 + 0.5·3 − 1 = 2.5 = A1; δ0 = 1 + 0.5·1 − 0.5 = 1, A0 = 1 + 0.25·2.5.
    adv, ret = ppo.gae(jnp.array([1.0, 2.0]), jnp.array([0.5, 1.0]), jnp.float32(3.0), jnp.zeros(2), 0.5, 0.5)
    np.testing.assert_allclose(adv, [1.625, 2.5], rtol=1e-6)
    np.testing.assert_allclose(ret, [2.125, 3.5], rtol=1e-6)
    # The episode ends with step 0: no bootstrap from step 1, A0 = δ0 = 1 − 0.5.
    adv, _ = ppo.gae(jnp.array([1.0, 2.0]), jnp.array([0.5, 1.0]), jnp.float32(3.0), jnp.array([1.0, 0.0]), 0.5, 0.5)
    np.testing.assert_allclose(adv, [0.5, 2.5], rtol=1e-6)


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 1.0), (0.8, 0.0)])
def test_gae_matches_the_numpy_recursion(gamma, lam):
    rng = np.random.default_rng(0)
    t = 23
    r, v = rng.normal(size=t), rng.normal(size=t)
    term = np.zeros(t)
    term[[6, 15]] = 1.0  # two episode ends inside the segment
    last = 0.7
    adv, ret = jax.jit(ppo.gae)(jnp.asarray(r, jnp.float32), jnp.asarray(v, jnp.float32), jnp.float32(last),
                                jnp.asarray(term, jnp.float32), gamma, lam)
    want_adv, want_ret = numpy_gae(r, v, last, term, gamma, lam)
    np.testing.assert_allclose(adv, want_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, want_ret, rtol=1e-5, atol=1e-5)


def _hp(dtype, clip=0.2, entropy=0.01):
    c = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return ppo.PPOParams(learning_rate=c(1e-3), clip=c(clip), gamma=c(0.99), lam=c(0.95), max_grad_norm=c(0.5),
                         value_coef=c(0.5), entropy_coef=c(entropy), init_log_std=c(-0.5))


@pytest.mark.parametrize("discrete", [False, True])
def test_surrogate_gradient_matches_central_differences(discrete):
    """d(loss)/d(θ, log σ, critic) of the clipped surrogate + value loss − entropy bonus, against
    central finite differences in float64, on a batch where some ratios are clipped and some not."""
    with jax.enable_x64(True):
        obs_size, b = 3, 12
        pol = make_policy(obs_size, 2, 3 if discrete else None, (4,), "tanh", "mlp")
        head = ppo.make_head(pol, 1 if discrete else 2, discrete)
        critic = MLP((4,), 1, "tanh")
        value_fn = lambda p, x: critic.apply(p, x)[0]  # noqa: E731
        loss = ppo.make_loss(head, value_fn)
        k = jax.random.split(jax.random.PRNGKey(0), 6)
        f64 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), t)  # noqa: E731
        theta = f64(pol.init(k[0]))
        learner = ppo.Learner(theta, jnp.array([-0.3] if discrete else [-0.3, 0.2], jnp.float64),
                              f64(critic.init(k[1], jnp.zeros((obs_size,)))))
        obs = jax.random.normal(k[2], (b, obs_size), jnp.float64)
        # The data came from a nearby policy, so the ratios spread around 1 on both sides of the clip.
        old = theta + 0.3 * jax.random.normal(k[3], theta.shape, jnp.float64)
        out_old = jax.vmap(head.out, (None, 0))(old, obs)
        if discrete:
            action = jax.random.randint(k[4], (b,), 0, 3)
        else:
            action = out_old + 0.5 * jax.random.normal(k[4], out_old.shape, jnp.float64)
        logp_old = jax.vmap(head.log_prob, (0, None, 0))(out_old, learner.log_std, action)
        weight = jnp.ones((b,), jnp.float64).at[jnp.array([2, 7])].set(0.0)  # two dead steps
        batch = ppo.Batch(obs, action, logp_old, jax.random.normal(k[5], (b,), jnp.float64),
                          jnp.linspace(-1.0, 1.0, b), weight)
        hp = _hp(jnp.float64)
        _, aux = loss(learner, batch, hp)
        assert 0.0 < float(aux["clip_fraction"]) < 1.0  # both branches of the min are exercised

        flat, unravel = ravel_pytree(learner)
        f = jax.jit(lambda x: loss(unravel(x), batch, hp)[0])
        grad = jax.grad(f)(flat)
        h = 1e-6
        eye = jnp.eye(flat.shape[0], dtype=jnp.float64)
        fd = np.array([(float(f(flat + h * e)) - float(f(flat - h * e))) / (2 * h) for e in eye])
        np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-5, atol=1e-7)
        assert np.count_nonzero(np.abs(fd) > 1e-6) > flat.shape[0] // 2  # a real gradient, not zeros


def _score(f, weights, env):
    """Scalarised normalised objectives (the engine's g, weighted)."""
    g = (np.asarray(f) - env.low) / (env.high - env.low)
    return np.sum(g * weights, axis=1)


def test_ppo_improves_the_scalarised_return_on_cargorobot():
    """A few PPO rounds raise the members' scalarised objective, as the engine's own
    evaluation rollout measures it (its reset draws, the deterministic policy), against the
    untrained θ: on average by a clear margin, and each member by some. (With a randomly
    initialised critic output PPO drove the speed-weighted members' speed to 0 here.)"""
    env = envs.make("mp_cargorobot")
    pol = make_policy(env.observation_size, env.action_size, None, (8,), "tanh", "mlp")
    s = 4
    thetas = jax.vmap(pol.init)(jax.random.split(jax.random.PRNGKey(11), s))  # untrained
    static = ppo.PPOStatic(members=s, envs=8, horizon=50, iterations=6, epochs=4, minibatches=4,
                           episode_horizon=50, value_hidden=(16,))
    learner = ppo.make_ppo(env, pol, static)
    # Party 0 (speed, capacity): weights from (0, 1) to (1, 0), one per member.
    table = ppo.party_weight_table(env.partition, s)[0]  # (S, M)
    weights = jnp.asarray(table / (env.high - env.low))
    hp = _hp(jnp.float32, entropy=0.0).replace(learning_rate=jnp.float32(1e-3))
    refined, info = jax.jit(learner.refine)(jax.random.PRNGKey(5), thetas, weights, None, hp)
    assert int(info["steps"]) == static.steps_per_call
    evaluate = jax.jit(make_rollout(env, pol, 50, episodes_per_member=16))
    key = jax.random.PRNGKey(99)  # the same reset draws before and after
    before = _score(evaluate(key, thetas), table, env)
    after = _score(evaluate(key, refined), table, env)
    assert np.all(np.isfinite(after))
    # Measured: gains 0.15, 0.07, 0.05, 0.23 (mean 0.13) in normalised units.
    assert np.mean(after - before) > 0.08 and np.all(after > before + 0.02), (before, after)


def test_simplex_weights_are_spread_and_sum_to_one():
    np.testing.assert_allclose(ppo.simplex_weights(2, 4), [[0, 1], [1 / 3, 2 / 3], [2 / 3, 1 / 3], [1, 0]], atol=1e-7)
    np.testing.assert_allclose(ppo.simplex_weights(3, 3), np.eye(3)[::-1], atol=1e-7)
    np.testing.assert_allclose(ppo.simplex_weights(2, 1), [[0.5, 0.5]])
    np.testing.assert_allclose(ppo.simplex_weights(1, 3), [[1.0]] * 3)
    w = ppo.simplex_weights(3, 8)
    assert w.shape == (8, 3) and len({tuple(r) for r in w.round(6)}) == 8
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-6)
    assert np.all(w >= 0) and np.all(np.isclose(w * 3, np.round(w * 3)))  # on the h = 3 lattice
    table = ppo.party_weight_table(((0, 1), (2, 3)), 2)
    np.testing.assert_allclose(table[1], [[0, 0, 0, 1], [0, 0, 1, 0]])


# ---- the hybrid in the engine ---------------------------------------------------------------

# One structure for most tests (one compile): N = 8, T = 10, E = 2, PPO 4 members x 2 rounds
# x 2 episodes x 5 steps per generation.
TINY = dict(env="mp_cargorobot", algorithm="mppn_moppo", population_size=8, generations=3, horizon=10,
            episodes_per_member=2, hidden_sizes=(8,), obs_norm=True, archive_size=16, progress=False,
            moppo_members=4, ppo_iterations=2, ppo_envs=2, ppo_horizon=5, ppo_epochs=2, ppo_minibatches=2,
            ppo_learning_rate=1e-2)
PPO_PER_GEN = 4 * 2 * 2 * 5


def _same(a, b):
    return a.shape == b.shape and np.array_equal(a, b)


@pytest.fixture(scope="module")
def run4(tmp_path_factory):
    out = tmp_path_factory.mktemp("moppo4")
    return evolve(Config(**{**TINY, "generations": 4}), out_dir=str(out)), out


def test_env_steps_add_up(run4):
    r, out = run4
    n, t, e, g = 8, 10, 2, 4
    f = r.final
    # DE (evaluation) steps: the initial population twice (obs_norm's calibration rollout,
    # then its evaluation), then N offspring per generation, E episodes of T steps each.
    assert f["de_env_steps"] == (g + 2) * n * e * t
    # Independently: every evaluated step's observation is in the running statistics, and
    # PPO's are not.
    assert r.obs_stats["count"] == f["de_env_steps"]
    assert f["ppo_env_steps"] == g * PPO_PER_GEN
    assert f["env_steps"] == f["de_env_steps"] + f["ppo_env_steps"]
    # The in-loop count of PPO's env steps (the rollout's own counter), per generation.
    assert r.history["ppo_env_steps"].tolist() == [PPO_PER_GEN] * g
    doc = json.loads((out / "results.json").read_text())
    assert (doc["final"]["de_env_steps"], doc["final"]["ppo_env_steps"], doc["final"]["env_steps"]) == (
        f["de_env_steps"], f["ppo_env_steps"], f["env_steps"])
    assert doc["history"]["ppo_env_steps"] == [PPO_PER_GEN] * g
    assert "ppo_env_steps" in (out / "history.csv").read_text().splitlines()[0]


def test_plain_runs_report_zero_ppo_steps():
    r = evolve(Config(**{**TINY, "algorithm": "mppn", "generations": 2}))
    assert r.final["ppo_env_steps"] == 0 and r.final["env_steps"] == r.final["de_env_steps"] == 4 * 8 * 2 * 10
    assert "ppo_env_steps" not in r.history and "moppo_party" not in r.history


def test_refinement_runs_and_is_recorded(run4):
    r, _ = run4
    h = r.history
    assert np.all(np.isfinite(r.fitness))
    assert set(np.unique(h["moppo_party"]).tolist()) <= {0, 1}
    assert np.all((h["moppo_refined_consensus"] >= 0) & (h["moppo_refined_consensus"] <= 4))
    assert np.all((h["moppo_refined_survivors"] >= 0) & (h["moppo_refined_survivors"] <= 4))
    assert np.all(np.isfinite(h["ppo_reward_first"])) and np.all(np.isfinite(h["ppo_reward_last"]))


def test_deterministic_and_resumable(run4, tmp_path):
    full, _ = run4
    again = evolve(Config(**{**TINY, "generations": 4}))
    assert _same(again.population, full.population) and _same(again.fitness, full.fitness)
    evolve(Config(**{**TINY, "generations": 2, "checkpoint_every": 2}), out_dir=str(tmp_path))
    ckpt = tmp_path / "checkpoint.npz"
    with np.load(ckpt) as z:  # the hybrid's state is in the checkpoint
        assert "state/.moppo.hv_gain" in z.files and "state/.moppo.party" in z.files
    resumed = evolve(Config(**{**TINY, "generations": 4}), resume=str(ckpt))
    assert _same(resumed.population, full.population)
    assert _same(resumed.fitness, full.fitness)
    assert _same(resumed.archive_objectives, full.archive_objectives)
    for k in full.history:
        assert _same(np.asarray(resumed.history[k]), np.asarray(full.history[k])), k
    assert resumed.final["ppo_env_steps"] == full.final["ppo_env_steps"]
    other = evolve(Config(**{**TINY, "generations": 4, "seed": 1}))
    assert not _same(other.fitness, full.fitness)


def test_without_a_step_size_the_hybrid_is_mppn():
    """A learning rate below float32's smallest subnormal is 0 in the knobs: PPO then returns
    every θ unchanged, and the hybrid must be ``mppn`` bit for bit (the same DE draws, the same
    evaluation, the same ranking), while PPO still runs and counts its steps."""
    base = {**TINY, "generations": 3}
    hybrid = evolve(Config(**{**base, "ppo_learning_rate": 1e-46}))
    plain = evolve(Config(**{**base, "algorithm": "mppn"}))
    assert _same(hybrid.population, plain.population)
    assert _same(hybrid.fitness, plain.fitness)
    np.testing.assert_array_equal(hybrid.history["epsilon"], plain.history["epsilon"])
    assert hybrid.final["ppo_env_steps"] == 3 * PPO_PER_GEN
    # And with a step size it is not: the refinement changes what survives.
    moved = evolve(Config(**base))
    assert not _same(moved.fitness, plain.fitness)


def test_subset_rule_takes_consensus_parents_first_then_rank_order():
    consensus = jnp.array([False, True, False, True, False, False, False, False])
    assert moppo.choose_members(consensus, 4, "consensus").tolist() == [1, 3, 0, 2]
    assert moppo.choose_members(consensus, 2, "consensus").tolist() == [1, 3]
    assert moppo.choose_members(consensus, 3, "best").tolist() == [0, 1, 2]
    assert moppo.choose_members(jnp.zeros(8, bool), 3, "consensus").tolist() == [0, 1, 2]


def test_party_rule_least_improved_with_round_robin_ties():
    s = lambda gain, last: moppo.MoppoState(jnp.asarray(gain, jnp.float32), jnp.int32(last))  # noqa: E731
    pick = lambda state, gen=0, rule="least_improved": int(moppo.choose_party(state, jnp.int32(gen), 2, rule))  # noqa: E731
    assert pick(s([0.1, 0.0], 0)) == 1
    assert pick(s([-0.2, 0.3], 0)) == 0  # a loss is the least improvement
    assert pick(s([0.0, 0.0], -1)) == 0  # the first generation: no history, party 0
    assert pick(s([0.0, 0.0], 0)) == 1 and pick(s([0.0, 0.0], 1)) == 0  # ties alternate
    assert [pick(s([0.5, 0.0], 1), g, "round_robin") for g in range(4)] == [0, 1, 0, 1]
    three = moppo.MoppoState(jnp.array([0.0, 0.3, 0.0]), jnp.int32(0))
    assert int(moppo.choose_party(three, jnp.int32(0), 3, "least_improved")) == 2  # the next tied one after 0


# MJX passes too (the same test with backend="mjx", 116 s on 2 cores, nearly all of it
# compiling MJX twice): too slow for CI, so only MuJoCo C's host-stepped path runs here.
@pytest.mark.parametrize("backend", ["mujoco"])
def test_runs_on_mujoco_physics(backend):
    """An MP-MuJoCo backend, through the evaluation's rollout path (4 PPO rows: split over the
    devices where there are two)."""
    cfg = Config(env="mp_swimmer", env_options={"backend": backend}, algorithm="mppn_moppo", population_size=4,
                 generations=1, horizon=10, hidden_sizes=(8,), archive_size=8, progress=False, moppo_members=2,
                 ppo_iterations=2, ppo_envs=2, ppo_horizon=5, ppo_epochs=1, ppo_minibatches=2)
    r = evolve(cfg)
    assert np.all(np.isfinite(r.fitness))
    assert r.final["ppo_env_steps"] == 2 * 2 * 2 * 5 == int(r.history["ppo_env_steps"][0])
    assert np.isfinite(r.history["ppo_reward_first"][0]) and np.isfinite(r.history["ppo_reward_last"][0])


BAD = [
    ("moppo_members", 0), ("moppo_members", 9), ("moppo_members", 2.5), ("moppo_subset", "all"),
    ("moppo_party", "random"), ("ppo_iterations", 0), ("ppo_envs", -1), ("ppo_horizon", 0), ("ppo_epochs", 1.5),
    ("ppo_minibatches", 0), ("ppo_learning_rate", 0.0), ("ppo_learning_rate", float("nan")), ("ppo_clip", 1.0),
    ("ppo_gamma", 1.0), ("ppo_gamma", 0.0), ("ppo_lambda", 1.5), ("ppo_max_grad_norm", 0.0), ("ppo_value_coef", -1.0),
    ("ppo_entropy_coef", -0.1), ("ppo_init_log_std", float("inf")), ("count_flops", True),
]


@pytest.mark.parametrize("field,value", BAD)
def test_bad_values_give_the_one_line_error(field, value):
    with pytest.raises(ConfigError, match=rf"config\.{field}: got .*; allowed: ") as e:
        Config(**{**TINY, field: value})
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("changes,field", [
    ({"ppo_horizon": 11}, "ppo_horizon"),  # longer than the run's horizon (10)
    ({"ppo_minibatches": 3}, "ppo_minibatches"),  # 3 does not divide 2 x 5
    ({"variation": "sbx"}, "variation"),
    ({"env": "zdt1", "obs_norm": False}, "algorithm"),  # no env for PPO to step
])
def test_problem_dependent_errors_before_compiling(monkeypatch, changes, field):
    from mppn_jax import CompileCache

    def no_compile(*a, **k):
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(CompileCache, "jitted", no_compile)
    with pytest.raises(ConfigError, match=rf"config\.{field}: got .*; allowed: ") as e:
        evolve(Config(**{**TINY, **changes}))
    assert "\n" not in str(e.value)


def test_a_checkpoint_from_before_the_moppo_fields_still_resumes(tmp_path):
    """A checkpoint whose config has no ``moppo_*`` / ``ppo_*`` fields (written before they
    existed) resumes: a missing field had its default."""
    # Such a run had every MOPPO field at its default.
    base = {k: v for k, v in TINY.items() if not k.startswith(("moppo_", "ppo_"))}
    base.update(algorithm="mppn", generations=3)
    full = evolve(Config(**base))
    evolve(Config(**{**base, "generations": 2}), out_dir=str(tmp_path))
    path = tmp_path / "checkpoint.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    cfg = json.loads(str(arrays["config_json"]))
    arrays["config_json"] = np.array(json.dumps({k: v for k, v in cfg.items() if not k.startswith(("moppo_", "ppo_"))}))
    np.savez(path, **arrays)
    resumed = evolve(Config(**base), resume=str(path))
    assert _same(resumed.population, full.population) and _same(resumed.fitness, full.fitness)


def test_results_md_table5_is_the_committed_cells(load_benchmark):
    """docs/results.md §6 shows the committed table5.json (benchmarks/quality/moppo_table5.py --markdown),
    and table5.json's means are the committed cells' (recomputed here with numpy)."""
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    mod = load_benchmark("moppo_table5")
    folder = os.path.join(root, "benchmarks", "results", "moppo_table5")
    table = json.load(open(os.path.join(folder, "table5.json")))
    doc = open(os.path.join(root, "docs", "results.md")).read()
    rows = [line for line in mod.markdown(table).splitlines() if line.startswith("| MP-")]
    assert len(rows) == 10 and all(r in doc for r in rows), [r for r in rows if r not in doc]
    for env, row in table["envs"].items():
        for alg in ("mppn", "mppn_moppo"):
            cells = [json.load(open(os.path.join(folder, "cells", f"{env}__{alg}__s{s}.json"))) for s in row["seeds"]]
            np.testing.assert_allclose(row[alg]["mphv"]["mean"], np.mean([c["mphv"] for c in cells]), rtol=1e-12)
