"""End-to-end engine checks: determinism, jit == eager, no recompilation, loop == scan,
resume, NaN injection, known fronts (ZDT1, DTLZ2, MP-FTN), config validation, CLI."""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from mppn_jax import Config, ConfigError, dtlz2, evolve, function_problem, zdt1, prepare
from mppn_jax.runner.knobs import resolve
from mppn_jax.runner.engine import make_engine

FTN5 = dict(env="mp_ftn", env_options={"depth": 5}, population_size=8, generations=4, progress=False,
            hidden_sizes=(16,), archive_size=32)


@pytest.fixture(scope="module")
def ftn_run():
    return evolve(Config(**FTN5, seed=3))


def _tree_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


# ---- determinism -------------------------------------------------------------------------


def test_same_seed_same_result_and_other_seed_differs(ftn_run):
    again = evolve(Config(**FTN5, seed=3))
    assert np.array_equal(again.population, ftn_run.population)
    assert np.array_equal(again.fitness, ftn_run.fitness)
    for k in ftn_run.history:
        assert np.array_equal(again.history[k], ftn_run.history[k]), k
    other = evolve(Config(**FTN5, seed=4))
    assert not np.array_equal(other.population, ftn_run.population)


def test_ftn_front_rows_are_true_leaves(ftn_run):
    # Every reported objective vector must be one of the 2^d discounted fruits (env oracle).
    leaves = envs.make("mp_ftn", depth=5).pareto_front()
    for row in np.concatenate([ftn_run.front_objectives, ftn_run.archive_objectives]):
        assert np.min(np.max(np.abs(leaves - row), axis=1)) < 1e-4


def test_archive_is_mp_nondominated_and_unique(ftn_run):
    f = ftn_run.archive_objectives
    assert len(f) > 0
    parts = [list(p) for p in ftn_run.problem.partition]
    for i in range(len(f)):
        for j in range(len(f)):
            if i == j:
                continue
            # brute force, independent of sorting.py
            dom = all(np.all(f[j, p] >= f[i, p]) and np.any(f[j, p] > f[i, p]) for p in parts)
            assert not dom, (i, j)
    assert len(np.unique(np.round(f, 5), axis=0)) == len(f)


# ---- compilation / transformation equivalences ------------------------------------------


@pytest.fixture(scope="module")
def small_engine():
    problem = zdt1(num_params=5)
    config = Config(env="zdt1", population_size=8, generations=3, progress=False, archive_size=16)
    static, knobs, eps = resolve(config, problem)
    engine = make_engine(static, problem)
    state = jax.jit(engine.init)(jax.random.PRNGKey(0), knobs, eps)
    return engine, knobs, eps, state


def test_jit_equals_eager(small_engine):
    engine, knobs, _, state = small_engine
    key = jax.random.PRNGKey(11)
    s_jit, m_jit = jax.jit(engine.step)(state, key, knobs)
    with jax.disable_jit():
        s_eager, m_eager = engine.step(state, key, knobs)
    np.testing.assert_allclose(s_jit.population, s_eager.population, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(s_jit.fitness, s_eager.fitness, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s_jit.negotiation.epsilon, s_eager.negotiation.epsilon)
    np.testing.assert_allclose(m_jit["mphv"], m_eager["mphv"], rtol=1e-5)


def test_second_generation_and_new_knobs_do_not_recompile(small_engine):
    engine, knobs, _, state = small_engine
    step = jax.jit(engine.step)
    s1, _ = step(state, jax.random.PRNGKey(1), knobs)
    s2, _ = step(s1, jax.random.PRNGKey(2), knobs)
    step(s2, jax.random.PRNGKey(3), knobs.replace(params=knobs.params.replace(
        variation=knobs.params.variation.replace(F=jnp.float32(0.8)), delta_epsilon=jnp.float32(0.7))))
    assert step._cache_size() == 1


def test_host_loop_equals_lax_scan(small_engine):
    engine, knobs, _, state = small_engine
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    step = jax.jit(engine.step)
    s = state
    loop_mphv = []
    for k in keys:
        s, m = step(s, k, knobs)
        loop_mphv.append(m["mphv"])

    def body(carry, k):
        return engine.step(carry, k, knobs)

    s_scan, m_scan = jax.jit(lambda st, ks: jax.lax.scan(body, st, ks))(state, keys)
    np.testing.assert_allclose(s_scan.population, s.population, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(m_scan["mphv"], np.array(loop_mphv), rtol=1e-6)


# ---- resume ------------------------------------------------------------------------------


def test_resume_gives_identical_result(tmp_path):
    base = dict(FTN5, generations=6, seed=7, checkpoint_every=3)
    full = evolve(Config(**base))
    evolve(Config(**{**base, "generations": 3}), out_dir=str(tmp_path))
    ckpt = tmp_path / "checkpoint.npz"
    assert ckpt.exists()
    resumed = evolve(Config(**base), resume=str(ckpt))
    assert np.array_equal(resumed.population, full.population)
    assert np.array_equal(resumed.fitness, full.fitness)
    assert np.array_equal(resumed.archive_objectives, full.archive_objectives)
    for k in full.history:
        assert np.array_equal(resumed.history[k], full.history[k]), k
    with pytest.raises(ConfigError, match="seed"):
        evolve(Config(**{**base, "seed": 8}), resume=str(ckpt))


# ---- robustness --------------------------------------------------------------------------


def _nan_problem(bad_value):
    def fn(x):
        f = jnp.stack([x[0], 1.0 - jnp.sqrt(x[0]) + jnp.sum(x[1:])])
        return jnp.where(x[1] > 0.6, bad_value, f)  # a large region of θ space is "diverged"

    return function_problem(fn, 4, ((0,), (1,)), low=(0.0, -4.0), high=(1.0, 1.0))


@pytest.mark.parametrize("bad_value", [jnp.nan, jnp.inf, -jnp.inf])
def test_nan_and_inf_objectives_are_never_selected(bad_value):
    problem = _nan_problem(bad_value)
    r = evolve(Config(env="custom", population_size=8, generations=6, progress=False, archive_size=16), problem=problem)
    assert r.history["num_invalid"].sum() > 0  # the injection really happened
    assert np.all(np.isfinite(r.fitness)) and np.all(r.valid)
    assert np.all(np.isfinite(r.front_objectives)) and np.all(np.isfinite(r.archive_objectives))
    assert np.all(np.isfinite(r.history["mphv"]))


# ---- known fronts ------------------------------------------------------------------------


def test_mpnds_one_party_approaches_zdt1_front():
    problem = zdt1(num_params=5)
    r = evolve(Config(env="zdt1", algorithm="mpnds", population_size=32, generations=120, progress=False,
                      archive_size=64), problem=problem)
    # distance to the analytic front f2 = 1 - sqrt(f1) (minimisation form)
    f1, f2 = -r.front_objectives[:, 0], -r.front_objectives[:, 1]
    assert np.mean(np.abs(f2 - (1 - np.sqrt(np.clip(f1, 0, 1))))) < 0.05
    # exact HV of the analytic front with reference (1.1, 1.1): 1.1*0.1 + ∫0^1 (0.1 + sqrt x) dx
    true_hv = 0.11 + 0.1 + 2.0 / 3.0
    hv = float(r.final["hv"][0]) * 1.1 * 1.1  # normalised → raw
    assert hv > 0.95 * true_hv
    assert float(r.final["front_size"]) >= 20  # spread, not a collapse


def test_mpnds_one_party_approaches_dtlz2_sphere():
    problem = dtlz2(num_objectives=3, k=5)
    r = evolve(Config(env="dtlz2", algorithm="mpnds", population_size=32, generations=200, progress=False,
                      archive_size=64), problem=problem)
    radius = np.linalg.norm(r.front_objectives, axis=1)
    # Median: a few dominance-resistant edge points (NSGA-II's known 3-D weakness) lag behind.
    assert np.median(np.abs(radius - 1.0)) < 0.05
    assert len(r.front_objectives) >= 20


# ---- config validation -------------------------------------------------------------------

BAD_FIELDS = [
    ("algorithm", "nsga9"), ("population_size", 3), ("population_size", 8.5), ("generations", 0),
    ("horizon", 0), ("episodes_per_member", 0), ("seed", -1), ("hidden_sizes", ()), ("activation", "sin"),
    ("init_scale", 0.0), ("F", 0.0), ("F", 2.5), ("CR", 1.5), ("param_clip", -1.0),
    ("epsilon_init", 1.5), ("epsilon_init", -0.1), ("delta_epsilon", 1.0), ("delta_epsilon", 0.0),
    ("epsilon_min", -0.1), ("epsilon_max", -1.0), ("tau", -1.0), ("reference", "nadir"),
    ("reference", ("ideal", "nadir")), ("metric_weights", (-1.0, 1.0)), ("jain_alpha", 0.0),
    ("duplicate_tol", -1.0), ("archive_size", 0), ("checkpoint_every", -1), ("progress", "yes"),
    ("F", float("nan")),
]


@pytest.mark.parametrize("field,value", BAD_FIELDS)
def test_invalid_field_rejected_with_its_name(field, value):
    with pytest.raises(ConfigError, match=rf"config\.{field}: got .*allowed"):
        Config(**{field: value})


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"env": "mp_nope"}, "env"),
        ({"env": "mp_ftn", "env_options": {"depth": 9}}, "depth"),
        ({"env": "mp_ftn", "env_options": {"colour": 1}}, "env_options"),
        ({"env": "mp_ftn", "epsilon_init": (0.5, 0.5, 0.5)}, "epsilon_init"),
        ({"env": "mp_ftn", "epsilon_min": 0.6}, "epsilon_min"),
        ({"env": "mp_ftn", "epsilon_max": 0.4}, "epsilon_max"),
        ({"env": "mp_ftn", "reference": ((1.0, 2.0), "ideal")}, "reference"),
        ({"env": "mp_ftn", "metric_weights": (1.0,)}, "metric_weights"),
    ],
)
def test_problem_dependent_errors_before_compilation(monkeypatch, changes, field):
    from mppn_jax import CompileCache

    def no_compile(*a, **k):
        raise AssertionError("compiled before validating")

    monkeypatch.setattr(CompileCache, "jitted", no_compile)
    with pytest.raises(ConfigError, match=field):
        evolve(Config(progress=False, **changes))


def test_config_json_round_trip_and_unknown_field():
    c = Config(env="mp_ftn", env_options={"depth": 6}, epsilon_init=(0.8, 0.2), reference=("ideal", (0.0, 0.0, 0.0)))
    assert Config.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ConfigError, match="unknown field"):
        Config.from_dict({"populaton_size": 8})


# ---- CLI ---------------------------------------------------------------------------------


def test_cli_writes_the_documented_outputs(tmp_path, capsys):
    from mppn_jax.cli import main

    out = tmp_path / "run"
    rc = main(["run", "--env", "mp_ftn", "--env-option", "depth=5", "--population-size", "8", "--generations", "3",
               "--seed", "1", "--out", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["env_options"] == {"depth": 5} and doc["config"]["population_size"] == 8
    for k in ("mphv", "mpsp", "hv", "epsilon", "joint_size"):
        assert k in doc["final"], k
    assert len(doc["final"]["hv"]) == 2 and len(doc["final"]["epsilon"]) == 2
    assert len(doc["history"]["mphv"]) == 3 and np.array(doc["history"]["epsilon"]).shape == (3, 2)
    front = np.load(out / "front.npz", allow_pickle=False)
    assert front["objectives"].shape == (len(doc["front"]["objectives"]), 6)
    assert front["params"].shape[0] == front["objectives"].shape[0]
    np.testing.assert_allclose(front["objectives"], np.array(doc["front"]["objectives"]).reshape(-1, 6))
    for name in ("checkpoint.npz", "fronts.png", "history.png", "report.html"):
        assert (out / name).stat().st_size > 0
    assert not [p for p in os.listdir(out) if p.startswith(".tmp")]  # atomic writes leave nothing
    assert "MPHV" in capsys.readouterr().out


def test_cli_bad_value_exits_2_with_field(tmp_path, capsys):
    from mppn_jax.cli import main

    rc = main(["run", "--env", "mp_ftn", "--population-size", "2", "--out", str(tmp_path), "--no-progress"])
    assert rc == 2
    assert "config.population_size" in capsys.readouterr().err


def test_cli_help_lists_every_option(capsys):
    from mppn_jax.cli import main

    with pytest.raises(SystemExit) as e:
        main(["run", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--env", "--env-option", "--algorithm", "--population-size", "--generations", "--horizon",
                "--seed", "--config", "--out", "--resume"):
        assert opt in text


# ---- MP-FTN: true front and a small mppn run -------------------------------------------


@pytest.mark.parametrize("depth", [5, 6, 7])
def test_true_front_mphv_matches_moocore(depth):
    import moocore

    from mppn_jax.runner.result import true_front_metrics
    from mppn_jax.rl.rollout import env_problem

    env = envs.make("mp_ftn", depth=depth)
    problem = env_problem(env, hidden_sizes=(4,))
    got = true_front_metrics(problem, np.array([0.5, 0.5]))
    front = env.pareto_front()
    # Raw units with reference 0 (low = 0): moocore minimises, so negate.
    hvs = [moocore.hypervolume(-front[:, p], ref=np.zeros(3)) for p in ([0, 1, 2], [3, 4, 5])]
    np.testing.assert_allclose(got["hv"], hvs, rtol=1e-5)
    np.testing.assert_allclose(got["mphv"], 0.5 * sum(hvs), rtol=1e-5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_small_mppn_run_on_ftn5_reaches_stated_fraction(seed):
    # N = 16 < 2^5 leaves: the population cannot hold the whole front, the archive can.
    # Measured (N=16, G=60, seeds 0-2): archive 1.000; front 0.69-0.72 of the true MPHV.
    r = evolve(Config(env="mp_ftn", env_options={"depth": 5}, population_size=16, generations=60, seed=seed,
                      hidden_sizes=(32, 32), progress=False))
    assert r.final["archive_mphv_fraction_of_true"] >= 0.95
    assert r.final["mphv_fraction_of_true"] >= 0.60


def test_cli_config_file_with_flag_override(tmp_path):
    from mppn_jax.cli import main

    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"env": "mp_ftn", "env_options": {"depth": 5}, "population_size": 8,
                               "generations": 5, "F": 0.7, "progress": False}))
    out = tmp_path / "run"
    assert main(["run", "--config", str(cfg), "--generations", "2", "--out", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["F"] == 0.7 and doc["config"]["generations"] == 2
    assert len(doc["history"]["mphv"]) == 2


def test_step_flops_grow_linearly_with_horizon():
    # XLA counts a scan body once; the engine adds the T - 1 missing env steps. If it did not,
    # the FLOPs would not depend on T at all. T = 4 and 8 count the step as evolve does
    # (Run.step_flops) on the state's shapes only, one compile each; T = 16 is a run.

    base = Config(env="mp_cargorobot", population_size=4, generations=2, hidden_sizes=(8,), archive_size=8,
                  progress=False, count_flops=True)
    flops = {}
    for horizon in (4, 8):
        config = base.replace(horizon=horizon)
        run = prepare(config)
        flops[horizon], _ = run.step_flops(run.state_template(), jax.random.PRNGKey(1))
    r = evolve(base.replace(horizon=16))
    flops[16] = r.flops["per_generation"]
    d1, d2 = flops[8] - flops[4], flops[16] - flops[8]
    assert d1 > 0
    np.testing.assert_allclose(d2, 2 * d1, rtol=0.02)
    assert r.flops["run"] == pytest.approx(flops[16] * 2)
