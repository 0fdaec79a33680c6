"""``benchmarks/quality/experiments.py``: the grid resumes (finished cells are skipped) and the report's
tables aggregate the cell files (checked against numpy / scipy on the files' own numbers)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest
from scipy.stats import wilcoxon



@pytest.fixture(scope="module")
def experiments(load_benchmark):
    return load_benchmark("experiments")


@pytest.fixture(scope="module")
def grid(experiments, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("grid"))
    argv = ["run", "--preset", "smoke", "--envs", "mp_cargorobot", "--algorithms", "mppn", "mpnds",
            "--seeds", "0", "1", "2", "--out", out]
    experiments.main(argv)
    return out, argv


def test_every_cell_is_written_once_and_skipped_on_resume(experiments, grid, capsys):
    out, argv = grid
    files = sorted(os.listdir(os.path.join(out, "cells")))
    cells = [f for f in files if f.endswith(".json")]
    assert cells == sorted(f"mp_cargorobot__{a}__s{s}.json" for a in ("mppn", "mpnds") for s in (0, 1, 2))
    assert sorted(f for f in files if f.endswith(".npz")) == [c[:-5] + ".npz" for c in cells]  # the front's policies
    before = {c: os.path.getmtime(os.path.join(out, "cells", c)) for c in cells}
    capsys.readouterr()
    experiments.main(argv)
    assert capsys.readouterr().out.count("skip ") == 6
    assert before == {c: os.path.getmtime(os.path.join(out, "cells", c)) for c in cells}
    cell = json.load(open(os.path.join(out, "cells", cells[0])))
    assert cell["config"]["population_size"] == experiments.PRESETS["smoke"]["population_size"]
    assert len(cell["history"]["mphv"]) == experiments.PRESETS["smoke"]["generations"]


def test_report_tables_aggregate_the_cells(experiments, grid):
    out, _ = grid
    experiments.main(["report", "--out", out])
    cells = [json.load(open(os.path.join(out, "cells", c))) for c in sorted(os.listdir(os.path.join(out, "cells")))
             if c.endswith(".json")]
    by = {(c["algorithm"], c["seed"]): c for c in cells}
    md = open(os.path.join(out, "report", "report.md")).read()
    for alg in ("mppn", "mpnds"):
        v = np.array([by[(alg, s)]["mphv"] for s in (0, 1, 2)])
        assert f"{v.mean():.3g} ± {v.std():.3g}" in md
    a = np.array([by[("mppn", s)]["mphv"] for s in (0, 1, 2)])
    b = np.array([by[("mpnds", s)]["mphv"] for s in (0, 1, 2)])
    if not np.all(a == b):
        assert f"| {wilcoxon(a, b).pvalue:.3g} |" in md
    rows = list(csv.DictReader(open(os.path.join(out, "report", "cells.csv"))))
    assert len(rows) == 6 and {r["algorithm"] for r in rows} == {"mppn", "mpnds"}
    for name in ("curves_mp_cargorobot.png", "fronts_mp_cargorobot.png"):
        assert os.path.getsize(os.path.join(out, "report", name)) > 10_000


def test_into_docs_fills_the_marked_blocks_and_moves_the_figures(experiments, grid, tmp_path):
    import shutil

    out = str(tmp_path / "grid")
    shutil.copytree(grid[0], out)
    os.makedirs(tmp_path / "docs")
    doc = tmp_path / "docs" / "results.md"
    head, mid, tail = "# Results\n\nprose kept\n", "\nbetween the blocks\n", "\nthe end\n"
    doc.write_text(f"{head}<!-- grid tables -->\nold tables\n<!-- /grid tables -->{mid}"
                   f"<!-- grid figures -->\nold figure\n<!-- /grid figures -->{tail}")
    experiments.main(["report", "--out", out, "--into-docs", str(doc)])
    text = doc.read_text()
    assert text.startswith(head + "<!-- grid tables -->\n### Per env and method") and text.endswith(tail)
    assert mid in text and "old tables" not in text and "old figure" not in text
    tables = text.split("<!-- grid tables -->")[1].split("<!-- /grid tables -->")[0]
    report = open(os.path.join(out, "report", "report.md")).read()
    for sec in report.split("\n### ")[1:]:  # exactly the chosen sections, each whole
        title = sec.split("\n")[0]
        assert (("### " + sec.split("\n## ")[0].rstrip()) in tables) == title.startswith(experiments.DOC_SECTIONS), title
    assert "### MPSP of the front" not in tables and "### Wilcoxon" in tables
    names = ["curves_mp_cargorobot.png", "fronts_mp_cargorobot.png"]
    for n in names:
        assert f"![{n}](results/{n})" in text
        assert os.path.getsize(tmp_path / "docs" / "results" / n) > 10_000
        assert not os.path.exists(os.path.join(out, "report", n))
        link = f"![{n}]({os.path.relpath(tmp_path / 'docs' / 'results', os.path.join(out, 'report'))}/{n})"
        assert link in report  # the report's link resolves from its own folder


def test_into_docs_names_a_missing_marker(experiments, grid, tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text("<!-- grid tables -->\n<!-- /grid tables -->\n")  # no figure markers
    out = str(tmp_path / "grid")
    import shutil

    shutil.copytree(grid[0], out)
    with pytest.raises(ValueError, match="grid figures"):
        experiments.main(["report", "--out", out, "--into-docs", str(doc)])
    assert doc.read_text() == "<!-- grid tables -->\n<!-- /grid tables -->\n"


def test_a_finished_cell_of_another_fill_key_is_refused_not_skipped(experiments, grid, tmp_path, capsys):
    """A grid resumed over cells written before SPEC revision 3 (no ``fill``: they ranked by the
    level sum) must not skip them as done under the new default's name."""
    import shutil

    out, argv = grid
    copy = str(tmp_path / "grid")
    shutil.copytree(out, copy)
    cells = os.path.join(copy, "cells")
    for alg in ("mppn", "mpnds"):  # mpnds reads no fill key: its cell stays valid
        path = os.path.join(cells, f"mp_cargorobot__{alg}__s1.json")
        cell = json.load(open(path))
        assert cell["config"].pop("fill") == "rank"  # as a cell before SPEC revision 3: no fill, no relaxation
        assert cell["config"].pop("relaxation") == "expire"
        json.dump(cell, open(path, "w"))
    before = {c: os.path.getmtime(os.path.join(cells, c)) for c in os.listdir(cells)}
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        experiments.main(argv[:-1] + [copy])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "\n" not in err
    assert err.startswith("error: 1 finished cell(s) ran another fill than this grid's "
                          "(e.g. mp_cargorobot__mppn__s1: fill level_sum, here rank)"), err
    assert before == {c: os.path.getmtime(os.path.join(cells, c)) for c in os.listdir(cells)}


def test_an_interrupted_cell_is_not_written(experiments, grid, tmp_path, monkeypatch, capsys):
    """A cell whose run a signal stopped must not be written: the resumed grid would skip it as
    done (found when a SIGTERM'd paper grid left a 182-of-300-generation cell behind)."""
    _, argv = grid
    real = experiments.evolve

    def stopped(config, **kw):
        r = real(config, **kw)
        r.final.update(interrupted=True, signal="SIGTERM")
        return r

    monkeypatch.setattr(experiments, "evolve", stopped)
    out = str(tmp_path / "grid")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        experiments.main(argv[:-1] + [out])
    assert e.value.code == 143
    assert "mp_cargorobot mppn seed 0: SIGTERM after" in capsys.readouterr().err
    assert not os.path.exists(os.path.join(out, "cells")) or not os.listdir(os.path.join(out, "cells"))


@pytest.mark.parametrize("depth,at_099,at_1", [(5, 219.155, 247.25), (6, 213.197, 247.89), (7, 264.299, 316.71)])
def test_mp_ftn_at_gamma_one_is_the_gamma_099_mphv_rescaled(experiments, depth, at_099, at_1):
    # SPEC §7's two sets of true-front ceilings, each computed on its own from the fruit table.
    cell = {"config": {"env_options": {"depth": depth}}, "partition": [[0, 1, 2], [3, 4, 5]]}
    assert at_099 * experiments.gamma_one_factor(cell) == pytest.approx(at_1, abs=0.01)
    cell["config"]["env_options"]["gamma"] = 1.0
    assert experiments.gamma_one_factor(cell) == 1.0


def test_report_has_the_mp_ftn_gamma_table_with_the_paper_beside(experiments):
    cells = [{"env": "mp_ftn5", "method": m, "seed": 0, "mphv": v, "true_front_mphv": 219.15,
              "config": {"env_options": {"depth": 5}}, "partition": [[0, 1, 2], [3, 4, 5]]}
             for m, v in (("mppn", 219.15), ("nsga2", 200.0))]
    pick = lambda env, alg, k: [c.get(k) for c in cells if c["env"] == env and c["method"] == alg]  # noqa: E731
    rows = experiments.ftn_gamma_rows(cells, ["mp_ftn5"], ["mppn", "nsga2"], pick)
    assert rows[0][:5] == ["mp_ftn5", "0.99", "219.15", "219.15 ± 0.00", "200.00 ± 0.00"]
    assert rows[1][:3] == ["mp_ftn5", "1", "247.24"] and rows[1][3] == "247.24 ± 0.00"  # 219.15 / 0.99^12
    assert rows[0][5:] == rows[1][5:] == ["240.99", "219.15", "219.15"]  # the paper's MPPN-MORL, PD-MORL, Envelope


def test_targets_score_each_cell_against_moocore(experiments, grid, load_benchmark):
    """benchmarks/quality/targets.py on the smoke grid: each party's HV share of the consensus, against
    moocore's HV of the stored front objectives; the decay ratio from the stored history."""
    import moocore

    out, _ = grid
    doc = load_benchmark("targets").main(["--out", out])
    assert len(doc["cells"]) == 3 and {c["method"] for c in doc["cells"]} == {"mppn"}
    for t in doc["cells"]:
        cell = json.load(open(os.path.join(out, "cells", f"mp_cargorobot__mppn__s{t['seed']}.json")))
        low, high = np.asarray(cell["low"], float), np.asarray(cell["high"], float)
        g = (np.asarray(cell["front_objectives"], float).reshape(-1, len(low)) - low) / (high - low)
        for k, party in enumerate(cell["partition"]):
            def hv(rows):
                pts = g[np.ix_(list(rows), party)]
                pts = pts[np.all(pts > 0, axis=1)]
                return moocore.hypervolume(-pts, ref=np.zeros(len(party))) if len(pts) else 0.0
            front, cons = hv(range(len(g))), hv(cell["consensus_indices"])
            assert t["consensus_share_per_party"][k] == pytest.approx(cons / front if front > 0 else 1.0, rel=1e-4, abs=1e-6)
        h = np.asarray(cell["history"]["mphv"])
        assert t["no_decay"] == bool(h[-1] >= 0.97 * h.max())
    assert doc["mphv"]["rows"][0]["env"] == "mp_cargorobot" and doc["mphv"]["rows"][0]["nsga2"] is None
