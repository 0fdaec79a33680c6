"""The peers table (``python benchmarks/peers/run.py table --out OUT [--into-docs DOC]``, issue 31):
every cell in OUT re-evaluated with one key and scored one way, the engines' re-evaluations
cached beside the cells (``OUT/reeval``), the table written to ``OUT/table.md`` and
``OUT/table.json`` and, with ``--into-docs``, between a page's ``peers-table`` markers.
"""

from __future__ import annotations

import json
import os

import numpy as np

from benchmarks.quality import experiments
from benchmarks.peers import score
from benchmarks.peers.cells import ENGINES, HORIZON, cell_base, mppn_epsilon, scored
from mppn_jax.runner.checkpoint import atomic_write_bytes, atomic_write_json
from mppn_jax.runner.runfiles import versions

METHOD_NAMES = {"pgmorl": "PGMORL (efficiency objectives)", "capql": "CAPQL", "nsga2": "`nsga2`", "cnsga2": "`cnsga2`",
                "mppn": "`mppn`"}
BEGIN, END = "<!-- peers-table -->", "<!-- /peers-table -->"


def _into_docs(doc: str, text: str) -> None:
    with open(doc) as fh:
        page = fh.read()
    if BEGIN not in page or END not in page:
        raise SystemExit(f"--into-docs {doc}: no {BEGIN} … {END} markers")
    head, rest = page.split(BEGIN, 1)
    page = head + BEGIN + "\n" + text + END + rest.split(END, 1)[1]
    atomic_write_bytes(doc, lambda fh: fh.write(page.encode()))


def rescored_engine(out: str, env_name: str, method: str, seed: int, epsilon) -> dict:
    """An engine cell's front re-evaluated with the peers' key and episodes, then scored."""
    base = cell_base(out, env_name, method, seed)
    with open(base + ".json") as fh:
        cell = json.load(fh)
    with np.load(base + ".npz") as z:
        arrays = {k: z[k] for k in z.files}
    # The re-evaluation is kept beside the cells (OUT/reeval): a later `table` reuses it while
    # the cell is unchanged.
    cache = os.path.join(out, "reeval", os.path.basename(base) + ".json")
    if os.path.exists(cache) and os.path.getmtime(cache) >= os.path.getmtime(base + ".npz"):
        with open(cache) as fh:
            fitness = np.asarray(json.load(fh)["fitness"], float)
    else:
        fitness = score.evaluate_front(cell, arrays, score.evaluation_key(seed))
        os.makedirs(os.path.dirname(cache), exist_ok=True)
        atomic_write_json(cache, {"fitness": fitness.tolist(), "episodes": score.EPISODES,
                                  "key": f"fold_in(PRNGKey({seed}), 31031)"})
    rec = {k: cell[k] for k in ("env", "algorithm", "seed", "partition", "low", "high", "env_steps", "wall_s")}
    rec["fitness"] = fitness.tolist()
    rec["in_run"] = {k: cell[k] for k in ("mphv", "mpsp", "front_size", "consensus_size", "consensus_mphv")}
    return scored(rec, epsilon)


def cmd_table(args) -> int:
    from scipy import stats

    rows = {}
    names = sorted(f[:-5] for f in os.listdir(os.path.join(args.out, "cells")) if f.endswith(".json"))
    for name in names:
        env_name, method, s = name.split("__")
        seed = int(s[1:])
        eps = mppn_epsilon(args.out, env_name, seed)
        if method in ENGINES:
            rec = rescored_engine(args.out, env_name, method, seed, eps)
        else:
            with open(os.path.join(args.out, "cells", name + ".json")) as fh:
                rec = scored(json.load(fh), eps)
        rows.setdefault(env_name, {}).setdefault(method, []).append(
            {k: rec[k] for k in ("seed", "mphv", "mpsp", "jain", "front_size", "consensus_size", "consensus_mphv",
                                 "env_steps", "wall_s", "epsilon")} | ({"in_run": rec["in_run"]} if "in_run" in rec else {}))
    methods = [m for m in ("pgmorl", "capql", "nsga2", "cnsga2", "mppn") if any(m in r for r in rows.values())]
    md = [f"| env | metric | {' | '.join(METHOD_NAMES.get(m, m) for m in methods)} |",
          "|---|---|" + "---|" * len(methods)]
    metrics = (("MPHV", "mphv", 1.0, 3), ("MPSP (10⁻²)", "mpsp", 100.0, 3), ("Jain", "jain", 1.0, 3),
               ("front size", "front_size", 1.0, 3), ("consensus size", "consensus_size", 1.0, 3),
               ("consensus MPHV", "consensus_mphv", 1.0, 3), ("env steps (k)", "env_steps", 1e-3, 3),
               ("wall s / cell", "wall_s", 1.0, 3))
    tests = []
    for env_name in sorted(rows):
        for label, key, k, d in metrics:
            cols = []
            for m in methods:
                v = [r[key] * k for r in rows[env_name].get(m, []) if r[key] is not None]
                cols.append(experiments._ms(v, d) + (f" (n={len(v)})" if 0 < len(v) < 3 else ""))
            md.append(f"| {env_name} | {label} | " + " | ".join(cols) + " |")
        by_seed = {m: {r["seed"]: r["mphv"] for r in rows[env_name].get(m, [])} for m in methods}
        for m in methods:
            if m == "mppn":
                continue
            seeds = sorted(set(by_seed["mppn"]) & set(by_seed[m])) if "mppn" in by_seed else []
            if len(seeds) >= 3:
                a, b = [by_seed["mppn"][s] for s in seeds], [by_seed[m][s] for s in seeds]
                wins = sum(x > y for x, y in zip(a, b))
                p = stats.wilcoxon(a, b).pvalue if any(x != y for x, y in zip(a, b)) else 1.0
                tests.append({"env": env_name, "versus": m, "seeds": seeds, "mppn_wins": wins, "p": float(p)})
    text = "\n".join(md) + "\n"
    eps = {e: sorted({tuple(round(x, 4) for x in r["epsilon"]) for r in rows[e].get("mppn", []) if r["epsilon"]})
           for e in sorted(rows)}
    text += ("\nThe consensus is taken at the final ε of the `mppn` cell of the same env and seed: " +
             "; ".join(f"{e} {' / '.join(str(v) for v in vs)}" for e, vs in eps.items()) + ".\n")
    if tests:
        text += ("\nWilcoxon signed-rank, `mppn` MPHV against each method, paired by seed (with 3 seeds the "
                 "smallest two-sided p is 0.25):\n\n| env | versus | seeds | mppn wins | p |\n|---|---|---|---|---|\n")
        text += "".join(f"| {t['env']} | {METHOD_NAMES.get(t['versus'], t['versus'])} | {len(t['seeds'])} | "
                        f"{t['mppn_wins']} | {t['p']:.3g} |\n" for t in tests)
    atomic_write_json(os.path.join(args.out, "table.json"), {"rows": rows, "wilcoxon": tests, "versions": versions(),
                                                              "episodes": score.EPISODES, "horizon": HORIZON})
    atomic_write_bytes(os.path.join(args.out, "table.md"), lambda fh: fh.write(text.encode()))
    print(text)
    if args.into_docs:
        _into_docs(args.into_docs, text)
    return 0
