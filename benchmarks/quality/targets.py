"""Issue 28's targets checked on the paper-budget grid's cells (docs/results.md, "Targets"):

- MPHV: ``mppn`` ≥ ``nsga2`` (mean over seeds) on at least 3 of the 5 rows, and ``mppn`` >
  ``mpnds`` on all 5, with the Wilcoxon signed-rank test for every pair ``mppn`` vs another method;
- no decay: every new ``mppn`` cell's front ends at ≥ 0.97 × its best MPHV over the run
  (``history.mphv``);
- a consensus worth its name: non-empty on every new ``mppn`` cell, and each party's HV of the
  consensus ≥ 0.7 × that party's HV of the front; the final ε;
- speed: the front's best forward speed on MP-HalfCheetah ≥ 3.4 m/s on 2 of 3 seeds with
  ``mppn`` and the settings the README recommends.

    python benchmarks/quality/targets.py                                       # benchmarks/results/grid_paper
    python benchmarks/quality/targets.py --out results/paper --speed-setting mlp_sbx_raw

Scores are the report's: every cell re-scored from its stored objectives under the installed
normalisation tables (``experiments.py`` ``rescore``). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import experiments  # noqa: E402

ROWS = ("mp_cargorobot", "mp_ftn7", "mp_halfcheetah", "mp_hopper", "mp_swimmer")
NO_DECAY, CONSENSUS_SHARE, SPEED, SPEED_SEEDS = 0.97, 0.7, 3.4, 2


def party_hvs(cell, rows) -> np.ndarray:
    """``(K,)`` each party's HV (normalised units) of the cell's front rows ``rows``."""
    import jax.numpy as jnp

    from mppn_jax.core import metrics

    low, high = experiments.current_table(cell["env"])
    partition = tuple(tuple(p) for p in cell["partition"])
    obj = np.asarray(cell["front_objectives"], float).reshape(-1, len(low))[list(rows)]
    if len(obj) == 0:
        return np.zeros(len(partition))
    g = jnp.asarray((obj - low) / (high - low), jnp.float32)
    weights = jnp.ones((len(partition),), jnp.float32)
    return np.asarray(metrics.front_metrics(g, None, partition, weights)["hv"], float)


def cell_targets(cell) -> dict:
    h = np.asarray(cell["history"]["mphv"], float)
    n_front = np.asarray(cell["front_objectives"], float).reshape(-1, len(cell["low"])).shape[0]
    front_hv = party_hvs(cell, range(n_front))
    cons_hv = party_hvs(cell, cell.get("consensus_indices", []))
    share = np.where(front_hv > 0, cons_hv / np.where(front_hv > 0, front_hv, 1.0), 1.0)
    return {"env": cell["env"], "method": cell["method"], "seed": cell["seed"],
            "final_over_best": float(h[-1] / h.max()), "best_generation": int(h.argmax()) + 1,
            "no_decay": bool(h[-1] >= NO_DECAY * h.max()),
            "consensus_size": int(cell["consensus_size"]),
            "consensus_share_per_party": share.tolist(),
            "consensus_worth": bool(cell["consensus_size"] > 0 and np.all(share >= CONSENSUS_SHARE)),
            "final_epsilon": list(cell["epsilon"])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results", "grid_paper"),
                    help="the grid folder (its cells/)")
    ap.add_argument("--method", default="mppn", help="the method under test (a report method name)")
    ap.add_argument("--speed-setting", default="mlp_sbx_raw",
                    help="the experiments.py setting of the README's speed recommendation")
    args = ap.parse_args(argv)
    cells = experiments.load_cells(args.out)
    for c in cells:
        experiments.rescore(c)
    mean = lambda env, m: (np.mean(v) if (v := [c["mphv"] for c in cells if c["env"] == env and c["method"] == m]) else None)  # noqa: E731
    rows = []
    for env in ROWS:
        rows.append({"env": env, "mppn": mean(env, args.method), "nsga2": mean(env, "nsga2"), "mpnds": mean(env, "mpnds")})
    ge_nsga2 = [r["env"] for r in rows if None not in (r["mppn"], r["nsga2"]) and r["mppn"] >= r["nsga2"]]
    gt_mpnds = [r["env"] for r in rows if None not in (r["mppn"], r["mpnds"]) and r["mppn"] > r["mpnds"]]
    methods = sorted({c["method"] for c in cells})
    wilcoxon = [dict(zip(["env", "pair", "metric", "seeds", "wins", "p"], r))
                for r in experiments.wilcoxon_rows(cells, list(ROWS), methods, base_method=args.method) if r[2] == "mphv"]
    speed_method = f"{args.method} ({args.speed_setting})"
    speeds = {c["seed"]: c["front_max"][c["objective_names"].index("forward_speed")]
              for c in cells if c["env"] == "mp_halfcheetah" and c["method"] == speed_method}
    per_cell = [cell_targets(c) for c in cells if c["method"] in (args.method, speed_method)]
    doc = {
        "mphv": {"rows": rows, "mppn_ge_nsga2": ge_nsga2, "met_ge_nsga2": len(ge_nsga2) >= 3,
                 "mppn_gt_mpnds": gt_mpnds, "met_gt_mpnds": len(gt_mpnds) == len(ROWS), "wilcoxon": wilcoxon},
        "no_decay": {"met": all(c["no_decay"] for c in per_cell),
                     "failed": [(c["env"], c["method"], c["seed"], round(c["final_over_best"], 3))
                                for c in per_cell if not c["no_decay"]]},
        "consensus": {"met": all(c["consensus_worth"] for c in per_cell),
                      "empty": [(c["env"], c["method"], c["seed"]) for c in per_cell if c["consensus_size"] == 0],
                      "below_share": [(c["env"], c["method"], c["seed"], [round(x, 2) for x in c["consensus_share_per_party"]])
                                      for c in per_cell if c["consensus_size"] > 0 and not c["consensus_worth"]]},
        "speed": {"method": speed_method, "best_forward_speed": speeds,
                  "met": sum(v >= SPEED for v in speeds.values()) >= SPEED_SEEDS},
        "cells": per_cell,
    }
    print(json.dumps(doc, indent=1, default=float))
    return doc


if __name__ == "__main__":
    main()
