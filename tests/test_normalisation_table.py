"""``benchmarks/quality/normalisation.py`` (docs/envs.md, "Normalisation"): the rounding rule on
hand-computed cases, ``high`` from the cells (best finite value, presets filtered, known
ideals), and the installed MP-MuJoCo tables equal to the committed measurement."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def norm(load_benchmark):
    return load_benchmark("normalisation")


@pytest.mark.parametrize("low, high, expected", [
    (0.001902, 3.374, (0.0, 3.4)),      # span 3.37: a grid of 0.1
    (-1.241, -0.004269, (-1.3, 0.0)),   # a cost: high is 0
    (0.01424, 0.9346, (0.01, 0.94)),    # span 0.92: a grid of 0.01
    (0.01424, 0.93, (0.01, 0.93)),      # a value on the grid stays
    (-541.3, 0.0, (-550.0, 0.0)),       # span 541: a grid of 10
    (-0.002859, 0.0, (-0.0029, 0.0)),   # span 0.0029: a grid of 0.0001
    (0.0, 1.2000000477, (0.0, 1.2)),    # float32 noise does not round up a step
])
def test_round_outward_by_hand(norm, low, high, expected):
    assert norm.round_outward(low, high) == pytest.approx(expected, abs=1e-12)


def _cell(path, env, preset, fitness):
    with open(path, "w") as fh:
        json.dump({"env": env, "preset": preset, "fitness": fitness}, fh)


def test_highs_from_the_cells(norm, tmp_path):
    lows = json.load(open(os.path.join(ROOT, "benchmarks", "results", "normalisation_low.json")))
    lows["tables"] = {k: lows["tables"][k] for k in ("mp_swimmer", "mp_humanoid")}
    low_file = tmp_path / "low.json"
    low_file.write_text(json.dumps(lows))
    cells = tmp_path / "grid" / "cells"
    cells.mkdir(parents=True)
    nan = float("nan")
    _cell(cells / "a.json", "mp_swimmer", "paper", [[0.5, -1.0, -1e-4, -1.0], [nan, 0.0, 0.0, 0.0]])
    _cell(cells / "b.json", "mp_swimmer", "sweep", [[0.8312, -0.5, -1e-4, -0.5]])
    _cell(cells / "c.json", "mp_swimmer", "smoke", [[9.0, 0.0, 0.0, 0.0]])  # not a budget that counts
    _cell(cells / "d.json", "mp_humanoid", "paper", [[2.31, 0.68, -0.1, -300.0]])
    out = tmp_path / "table.json"
    norm.main(["--envs", "mp_swimmer", "mp_humanoid", "--low-from", str(low_file), "--cells", str(tmp_path / "grid"),
               "--presets", "paper", "sweep", "--out", str(out)])
    tables = {e: {r["objective"]: r for r in rows} for e, rows in json.load(open(out))["tables"].items()}
    sw = tables["mp_swimmer"]["forward_speed"]
    assert sw["best_reached"] == pytest.approx(0.8312)  # the sweep's, the smoke cell and the NaN row ignored
    assert (sw["low"], sw["high"]) == pytest.approx((0.01, 0.84))  # span 0.82, grid 0.01, outward
    assert tables["mp_swimmer"]["lateral_speed"]["high"] == 0.0
    assert tables["mp_humanoid"]["healthy"]["high"] == 5.0  # the known ideal, not the 0.68 reached
    assert tables["mp_humanoid"]["forward_speed"]["high"] == pytest.approx(2.4)


def test_installed_tables_are_the_committed_measurement():
    """Every MP-MuJoCo env's ObjectiveSpec low / high is the committed table
    (benchmarks/results/normalisation.json, the procedure's output)."""
    import envs
    from mppn_jax import Config
    from mppn_jax import build_problem

    tables = json.load(open(os.path.join(ROOT, "benchmarks", "results", "normalisation.json")))["tables"]
    assert sorted(tables) == sorted(envs.MUJOCO_ENVS)
    for env_name, rows in tables.items():
        problem = build_problem(Config(env=env_name, env_options={"backend": "mujoco"}, horizon=5))
        assert list(problem.objective_names) == [r["objective"] for r in rows]
        np.testing.assert_allclose(np.asarray(problem.low), [r["low"] for r in rows], rtol=1e-6, err_msg=env_name)
        np.testing.assert_allclose(np.asarray(problem.high), [r["high"] for r in rows], rtol=1e-6, err_msg=env_name)
