"""Picking members of a run, policy files and replay (issue 16; docs/policies.md).

One tiny MP-CargoRobot run (N = 8, G = 3, T = 10, obs_norm on: the env family's default) serves
every test. Oracles: pymoo's ASF, numpy recomputations from front.npz, hand-made fronts, the
engine's own problem (``build_problem(config).evaluate_normalised``) with the engine's key.
"""

from __future__ import annotations

import csv
import importlib
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import mppn_jax
from mppn_jax import build_problem, cli
from mppn_jax.core import obs_norm
from mppn_jax.runner.config import Config, ConfigError
from mppn_jax.rl.policy import make_policy
from mppn_jax.tools.policy_file import evaluation_key, find_generation, load_policy, replay, trace

pick_mod = importlib.import_module("mppn_jax.tools.pick")  # the module (mppn_jax.pick is also the function)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("run"))
    cfg = Config(env="mp_cargorobot", population_size=8, generations=3, horizon=10, progress=False, seed=1)
    result = mppn_jax.evolve(cfg, out_dir=out)
    with open(os.path.join(out, "results.json")) as fh:
        doc = json.load(fh)
    return out, result, doc, dict(np.load(os.path.join(out, "front.npz")))


@pytest.fixture(scope="module")
def picked(run, tmp_path_factory):
    """``pick --weights 1 1 --count 3 --from front`` through the CLI, in-process."""
    out = str(tmp_path_factory.mktemp("picked"))
    return out, cli.main(["pick", "--run", run[0], "--weights", "1", "1", "--count", "3", "--out", out])


def _g(doc, f):
    p = doc["problem"]
    return (f - np.asarray(p["low"])) / (np.asarray(p["high"]) - np.asarray(p["low"]))


@pytest.mark.parametrize("weights", [(0.7, 0.3), (1.0, 1.0), (0.0, 1.0), (0.2, 0.9)])
def test_asf_pick_is_pymoo_asf_argmin(run, weights):
    from pymoo.decomposition.asf import ASF

    out, _, doc, z = run
    f = z["objectives"].astype(np.float64)
    w = np.zeros(f.shape[1])
    for k, objs in enumerate(doc["problem"]["partition"]):
        w[objs] = weights[k]
    values = ASF().do(1.0 - _g(doc, f), weights=w, utopian_point=np.zeros(f.shape[1]))
    got = [m.index for m in mppn_jax.pick(out, weights=weights, count=len(f))]
    assert got == list(np.argsort(values, kind="stable"))
    assert mppn_jax.pick(out, weights=weights)[0].index == int(np.argmin(values))


def test_minimum_filter_matches_numpy(run):
    out, _, doc, z = run
    f = z["archive_objectives"]
    names = doc["problem"]["objective_names"]
    bounds = {"energy": float(np.median(f[:, 2])), "capacity": float(np.quantile(f[:, 1], 0.25))}
    keep = np.flatnonzero((f[:, 2] >= bounds["energy"]) & (f[:, 1] >= bounds["capacity"]))
    got = mppn_jax.pick(out, source="archive", minimum=bounds, count=10_000)
    assert 0 < len(got) < len(f)
    assert sorted(m.index for m in got) == list(keep)
    for m in got:
        np.testing.assert_array_equal([m.objectives[n] for n in names], f[m.index])
        np.testing.assert_array_equal(m.params, z["archive_params"][m.index])
        np.testing.assert_array_equal(m.obs_mean, z["archive_obs_mean"][m.index])


def test_best_per_objective_is_argmax(run):
    out, _, doc, z = run
    for source, f in (("front", z["objectives"]), ("archive", z["archive_objectives"])):
        for j, name in enumerate(doc["problem"]["objective_names"]):
            assert mppn_jax.pick(out, source=source, best=name)[0].index == int(np.argmax(f[:, j])), (source, name)


def test_knee_on_hand_made_fronts():
    # 2 objectives: the extremes (1, 0), (0, 1); the line x + y = 1; (0.8, 0.75) bulges furthest.
    g2 = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.6], [0.8, 0.75], [0.3, 0.85], [0.9, 0.3]])
    np.testing.assert_allclose(pick_mod.knee_distance(g2), (g2.sum(1) - 1) / np.sqrt(2), atol=1e-12)
    # 3 objectives, a tilted plane: extremes (2, 0, 0), (0, 1, 0), (0, 0, 1): x/2 + y + z = 1.
    g3 = np.array([[2.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 0.5, 0.4], [0.2, 0.7, 0.3], [1.2, 0.1, 0.5]])
    plane = np.array([0.5, 1.0, 1.0])
    np.testing.assert_allclose(pick_mod.knee_distance(g3), (g3 @ plane - 1) / np.linalg.norm(plane), atol=1e-12)
    # In raw units through order(): low/high rescale each objective (maximised; the second is a cost).
    low, high = np.array([0.0, -4.0]), np.array([2.0, 0.0])
    f = low + g2 * (high - low)
    rows = pick_mod.order(f, low, high, [[0], [1]], ["a", "b"], np.zeros(len(f), bool), knee=True)
    assert rows[0] == 3 and list(rows) == list(np.argsort(-(g2.sum(1)), kind="stable"))


def test_consensus_first_ordering():
    f = np.array([[0.1, 0.0], [0.9, 0.0], [0.5, 0.0], [0.7, 0.0], [0.3, 0.0]])
    consensus = np.array([False, False, True, False, True])
    args = (f, [0.0, -1.0], [1.0, 0.0], [[0], [1]], ["a", "b"], consensus)
    assert list(pick_mod.order(*args, best="a")) == [1, 3, 2, 4, 0]
    assert list(pick_mod.order(*args, best="a", consensus_first=True)) == [2, 4, 1, 3, 0]
    assert list(pick_mod.order(*args, consensus_first=True)) == [2, 4, 0, 1, 3]


def test_consensus_source_and_flags(run):
    out, result, _, z = run
    cons = z["consensus_indices"]
    front = mppn_jax.pick(out, consensus_first=True, count=100)
    assert [m.index for m in front[:len(cons)]] == sorted(cons)
    assert [m.consensus for m in front] == [True] * len(cons) + [False] * (len(front) - len(cons))
    from_cons = mppn_jax.pick(out, source="consensus", count=100)
    assert [m.front_index for m in from_cons] == list(cons) and [m.index for m in from_cons] == list(range(len(cons)))
    # A Result and its folder give the same picks.
    assert [m.index for m in mppn_jax.pick(result, weights=(0.3, 0.7), count=5)] == \
           [m.index for m in mppn_jax.pick(out, weights=(0.3, 0.7), count=5)]


def test_index_selects_that_row(run, tmp_path):
    out, _, _, z = run
    cons = z["consensus_indices"]
    for source, params in (("front", z["params"]), ("archive", z["archive_params"]), ("consensus", z["params"][cons])):
        for i in (0, len(params) - 1):
            (m,) = mppn_jax.pick(out, source=source, index=i)
            assert m.index == i and m.source == source
            np.testing.assert_array_equal(m.params, params[i])
    # The CLI: the policy file holds row I's θ and normaliser.
    i = len(z["params"]) - 1
    assert cli.main(["pick", "--run", out, "--index", str(i), "--out", str(tmp_path / "p")]) == 0
    pol = load_policy(str(tmp_path / "p" / "policy_0.npz"))
    assert pol.meta["index"] == i and pol.meta["source"] == "front"
    np.testing.assert_array_equal(np.asarray(pol.params), z["params"][i])
    np.testing.assert_array_equal(np.asarray(pol.norm.mean), z["obs_mean"][i])


def test_cli_pick_writes_picked_json_and_policy_files(run, picked, capsys):
    out, _, doc, z = run
    folder, code = picked
    assert code == 0
    with open(os.path.join(folder, "picked.json")) as fh:
        rows = json.load(fh)["picked"]
    assert len(rows) == 3
    names = doc["problem"]["objective_names"]
    for k, row in enumerate(rows):
        np.testing.assert_array_equal(np.float32([row["objectives"][n] for n in names]), z["objectives"][row["index"]])
        pol = load_policy(os.path.join(folder, row["policy_file"]))
        assert row["policy_file"] == f"policy_{k}.npz"
        np.testing.assert_array_equal(np.asarray(pol.params), z["params"][row["index"]])
        np.testing.assert_array_equal(np.asarray(pol.norm.std), z["obs_std"][row["index"]])
        assert pol.meta["env"] == "mp_cargorobot" and pol.meta["horizon"] == 10 and pol.meta["index"] == row["index"]
    folder2 = folder + "_table"
    assert cli.main(["pick", "--run", out, "--best", "speed", "--out", folder2]) == 0
    text = capsys.readouterr().out
    best = int(np.argmax(z["objectives"][:, 0]))
    assert all(n in text for n in names)
    assert f"{z['objectives'][best, 0]:.6g}" in text and os.path.exists(os.path.join(folder2, "policy_0.npz"))


def test_load_policy_act_is_the_engines_policy(run, picked):
    out, result, _, z = run
    pol = load_policy(os.path.join(picked[0], "policy_0.npz"))
    i = pol.meta["index"]
    env = envs.make(result.config.env, **result.config.env_options)
    engine_pol = make_policy(env.observation_size, env.action_size, env.num_actions, result.config.hidden_sizes,
                             result.config.activation, result.config.policy)
    theta = jnp.asarray(z["params"][i])
    norm = obs_norm.Normaliser(jnp.asarray(z["obs_mean"][i]), jnp.asarray(z["obs_std"][i]))
    obs = jax.random.normal(jax.random.PRNGKey(3), (16, env.observation_size)) * 3.0
    def engine_act(o):  # the rollout's step: normalise, then the network on the prepared θ
        return engine_pol.apply_prepared(engine_pol.prepare(theta), obs_norm.apply(norm, o))

    eager = np.stack([np.asarray(pol.act(o)) for o in obs])
    np.testing.assert_array_equal(eager, np.stack([np.asarray(engine_act(o)) for o in obs]))
    jitted = jax.jit(pol.act)
    np.testing.assert_array_equal(np.stack([np.asarray(jitted(o)) for o in obs]), eager)
    # Batched (as inside the rollout's vmap): the same as the engine's function batched the same way.
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(pol.act))(obs)), np.asarray(jax.jit(jax.vmap(engine_act))(obs)))
    # act inside an env loop (the trace) gives the engine rollout's episode objectives.
    rewards, alive, _ = trace(pol, 3, seed=5, env=env)
    per_episode = (rewards * alive[..., None]).sum(1) / np.maximum(alive.sum(1), 1)[:, None]
    np.testing.assert_allclose(per_episode, replay(pol, 3, seed=5, env=env), rtol=1e-5, atol=1e-6)


def test_replay_reproduces_stored_objectives(run, picked, tmp_path):
    out, result, doc, z = run
    config = result.config
    problem = build_problem(config)
    evaluate = jax.jit(problem.evaluate_normalised)
    stored = z["objectives"]
    # Every front member was evaluated with one generation's engine key; that key gives its objectives exactly.
    keys = [evaluation_key(config.seed, g, config.obs_norm) for g in range(config.generations + 1)]
    for i in range(len(stored)):
        norm = obs_norm.Normaliser(jnp.asarray(z["obs_mean"][i:i + 1]), jnp.asarray(z["obs_std"][i:i + 1]))
        hits = [g for g, k in enumerate(keys)
                if np.array_equal(np.asarray(evaluate(k, jnp.asarray(z["params"][i:i + 1]), norm)[0][0]), stored[i])]
        assert hits, f"front member {i}: no generation's key reproduces its objectives"
    # The policy file's own evaluation does too, and a wrong key does not.
    pol = load_policy(os.path.join(picked[0], "policy_0.npz"))
    gen = find_generation(pol)
    assert gen is not None and 0 <= gen <= config.generations
    env = pol.env()
    np.testing.assert_array_equal(np.asarray(pol.evaluate(env, keys[gen])), stored[pol.meta["index"]])
    other = keys[(gen + 1) % len(keys)]
    assert not np.array_equal(np.asarray(pol.evaluate(env, other)), stored[pol.meta["index"]])
    # The CLI: --reproduce says so, --trace writes K x T rows.
    csv_path = str(tmp_path / "trace.csv")
    code = cli.main(["replay", "--policy", os.path.join(picked[0], "policy_0.npz"), "--episodes", "2",
                     "--reproduce", "--trace", csv_path])
    assert code == 0
    with open(csv_path) as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["episode", "step", "alive"] and len(rows) == 1 + 2 * 10


@pytest.mark.parametrize("kwargs, words", [
    ({"source": "pareto"}, ("source", "front | consensus | archive")),
    ({"count": 0}, ("count", ">= 1")),
    ({"weights": (1.0,)}, ("weights", "one per party")),
    ({"weights": (-1.0, 1.0)}, ("weights", ">= 0")),
    ({"minimum": {"speeed": 0.1}}, ("minimum", "speed | capacity | energy | stability")),
    ({"best": "fast"}, ("best", "speed | capacity | energy | stability")),
    ({"knee": True, "best": "speed"}, ("knee", "at most one")),
    ({"knee": "yes"}, ("knee", "true | false")),
    ({"index": -1}, ("index", "integer >= 0")),
    ({"index": 10_000}, ("index", "0 … ", "front's rows")),
    ({"index": 0, "best": "speed"}, ("index", "best", "alone")),
    ({"index": 0, "count": 2}, ("index", "count", "alone")),
])
def test_bad_input_is_one_line_config_error(run, kwargs, words):
    with pytest.raises(ConfigError) as e:
        mppn_jax.pick(run[0], **kwargs)
    assert "\n" not in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


def test_bad_input_before_reading_the_run(tmp_path, capsys):
    with pytest.raises(ConfigError, match="^source"):
        mppn_jax.pick(str(tmp_path / "missing"), source="nope")
    with pytest.raises(ConfigError, match="^run"):
        mppn_jax.pick(str(tmp_path / "missing"))
    assert cli.main(["pick", "--run", str(tmp_path), "--min", "energy", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --min") and "\n" not in err and not os.path.exists(tmp_path / "o")
    assert cli.main(["replay", "--policy", str(tmp_path / "none.npz")]) == 2
    assert capsys.readouterr().err.startswith("error: --policy")
