"""Quality benchmark: do the evolved MuJoCo policies learn? Prints JSON.

Reads the cells that ``benchmarks/quality/experiments.py run`` wrote (one JSON + one npz of the front's
policies per run), so the paper-budget grid's runs are scored here without running them twice:

    python benchmarks/quality/experiments.py run --preset paper --envs mp_halfcheetah mp_hopper mp_swimmer \\
        --algorithms mppn --seeds 0 1 2 --backend mujoco --out results/paper
    python benchmarks/quality/quality.py --cells results/paper --reeval 5 --out benchmarks/results/quality_paper.json

Per run: the best episode-mean forward speed on ``front``, each objective's range on ``front``,
the MPHV and the consensus' MPHV, env steps and wall time. Targets (issue 13): MP-HalfCheetah
best forward speed >= 3.4 m/s on at least 2 of 3 seeds (ARS's 3,430 over 1,000 steps),
MP-Swimmer >= 0.33 m/s (ARS's 325); MP-Hopper is reported only.

``--reeval K`` re-runs every front member on K fresh reset draws, with its own parameters and
observation normaliser, and reports how far the stored (one-episode) objectives are from the
re-evaluated ones, and whether the stored best forward speed holds up: if it does not, luck
decided survival.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

TARGETS = {"mp_halfcheetah": 3.4, "mp_swimmer": 0.33}
ENVS = ("mp_halfcheetah", "mp_hopper", "mp_swimmer")


def load(cells_dir, algorithms, settings, envs_):
    out = []
    for name in sorted(os.listdir(cells_dir)):
        if not name.endswith(".json"):
            continue
        cell = json.load(open(os.path.join(cells_dir, name)))
        if cell["env"] in envs_ and cell["algorithm"] in algorithms and cell.get("setting", "recommended") in settings:
            cell["_npz"] = os.path.join(cells_dir, name[:-5] + ".npz")
            out.append(cell)
    return out


def reevaluate(cell, k: int) -> dict:
    """Re-run the front's policies on ``k`` fresh reset draws."""
    import jax
    import jax.numpy as jnp

    import envs
    from mppn_jax import Config
    from mppn_jax import build_problem
    from mppn_jax.core.obs_norm import Normaliser

    data = np.load(cell["_npz"], allow_pickle=False)
    # The run's own physics: cells from before issue 16 name no solver preset and ran on "fast".
    cfg = {**cell["config"], "env_options": envs.recorded_options(cell["config"]["env"], cell["config"]["env_options"])}
    config = Config.from_dict(cfg)
    problem = build_problem(config)
    params = jnp.asarray(data["params"])
    runs = []
    for i in range(k):
        key = jax.random.PRNGKey(1_000_003 + i)  # never a key the run itself used
        if config.obs_norm:
            f, _ = jax.jit(problem.evaluate_normalised)(key, params, Normaliser(jnp.asarray(data["obs_mean"]),
                                                                                 jnp.asarray(data["obs_std"])))
        else:
            f = jax.jit(problem.evaluate)(key, params)
        runs.append(np.asarray(f, float))
    runs = np.stack(runs)  # (k, F, M)
    stored = np.asarray(data["objectives"], float)  # (F, M)
    mean = runs.mean(0)
    span = np.asarray(cell["high"], float) - np.asarray(cell["low"], float)
    names = cell["objective_names"]
    fwd = names.index("forward_speed") if "forward_speed" in names else 0
    best = int(np.argmax(stored[:, fwd]))
    low, high = np.asarray(cell["low"], float), np.asarray(cell["high"], float)
    weights = 1.0 - np.broadcast_to(np.asarray(cell["config"]["epsilon_init"], float), (len(cell["partition"]),))
    still = mp_nondominated(mean, cell["partition"])
    return {
        "episodes": k,
        "members": int(len(stored)),
        # MPHV of the front as stored and as re-evaluated (the mean of k fresh episodes), and the
        # share of front members that are still MP-non-dominated among the re-evaluated front.
        "mphv_stored": mphv(stored, low, high, cell["partition"], weights),
        "mphv_reevaluated": mphv(mean, low, high, cell["partition"], weights),
        "front_still_nondominated": float(still.mean()),
        # |stored - re-evaluated mean| per objective, averaged over the front, raw and as a
        # fraction of the normalisation range; and the episode-to-episode std.
        "mean_abs_error": dict(zip(names, np.abs(stored - mean).mean(0).round(5).tolist())),
        "mean_abs_error_normalised": dict(zip(names, (np.abs(stored - mean).mean(0) / span).round(5).tolist())),
        "episode_std": dict(zip(names, runs.std(0).mean(0).round(5).tolist())),
        "best_forward_speed_stored": float(stored[best, fwd]),
        "best_forward_speed_reevaluated": float(mean[best, fwd]),
        "best_forward_speed_reevaluated_min": float(runs[:, best, fwd].min()),
        "front_best_reevaluated": float(mean[:, fwd].max()),
    }


def mp_nondominated(f, partition) -> np.ndarray:
    """Rows of ``f`` that no other row Pareto-dominates in every party (maximised)."""
    keep = np.ones(len(f), bool)
    for i in range(len(f)):
        for j in range(len(f)):
            if i != j and all(np.all(f[j, p] >= f[i, p]) and np.any(f[j, p] > f[i, p]) for p in partition):
                keep[i] = False
                break
    return keep


def mphv(f, low, high, partition, weights) -> float:
    import moocore

    g = np.maximum((f - low) / (high - low), 0.0)
    return float(sum(w * moocore.hypervolume(-g[:, p], ref=np.zeros(len(p))) for w, p in zip(weights, partition)))


def summarise(cell, reeval_k: int) -> dict:
    names = cell["objective_names"]
    fwd = names.index("forward_speed")
    front = np.asarray(cell["front_objectives"], float).reshape(-1, len(names))
    row = {
        "env": cell["env"], "algorithm": cell["algorithm"], "setting": cell.get("setting", "recommended"),
        "seed": cell["seed"], "preset": cell.get("preset"),
        "policy": cell["config"].get("policy"), "obs_norm": cell["config"].get("obs_norm"),
        "variation": cell["config"].get("variation"),
        "best_forward_speed": float(front[:, fwd].max()) if len(front) else None,
        "archive_best_forward_speed": cell["archive_max"][fwd] if cell.get("archive_max") else None,
        "front_range": {n: [float(front[:, i].min()), float(front[:, i].max())] for i, n in enumerate(names)},
        "mphv": cell["mphv"], "consensus_mphv": cell.get("consensus_mphv"),
        "front_size": cell["front_size"], "consensus_size": cell.get("consensus_size"),
        "env_steps": cell.get("env_steps"), "wall_s": cell["wall_s"],
    }
    if reeval_k and os.path.exists(cell["_npz"]):
        row["reevaluation"] = reevaluate(cell, reeval_k)
    return row


def targets(rows):
    verdict = {}
    for env, threshold in TARGETS.items():
        speeds = [r["best_forward_speed"] for r in rows if r["env"] == env]
        if speeds:
            verdict[env] = {"threshold": threshold, "best_forward_speeds": speeds,
                            "seeds_meeting": int(sum(s >= threshold for s in speeds)), "seeds": len(speeds)}
    return verdict


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", required=True, help="an experiments.py output folder, or its cells/ folder")
    ap.add_argument("--algorithms", nargs="+", default=["mppn"])
    ap.add_argument("--settings", nargs="+", default=["recommended"])
    ap.add_argument("--envs", nargs="+", default=list(ENVS))
    ap.add_argument("--reeval", type=int, default=0, metavar="K", help="re-evaluate each front on K fresh resets")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    cells_dir = os.path.join(args.cells, "cells") if os.path.isdir(os.path.join(args.cells, "cells")) else args.cells
    from mppn_jax.runner.runfiles import versions

    rows = [summarise(c, args.reeval) for c in load(cells_dir, args.algorithms, args.settings, args.envs)]
    doc = {"benchmark": "quality", "cells": os.path.abspath(cells_dir), "targets": targets(rows), "runs": rows,
           "versions": versions()}
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
