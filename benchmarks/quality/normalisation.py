"""Measure the MP-MuJoCo normalisation tables (``low`` / ``high`` per objective). Prints JSON.

The procedure (issue 13, docs/method.md §1), the same for every env:

- ``low``: the worst value of each objective over the zero-action policy and 64 random
  policies of each policy class (the 2×64 MLP and the linear policy, the initialiser's draws,
  raw observations), one episode each from reset key 0, T = 1000, the ``mujoco`` backend and
  the ``--solver-preset`` (default ``fast``: the committed table, ``benchmarks/results/
  normalisation_low.json`` and the grid whose highs it takes were measured on it).
- ``high``: the best value of each objective that any run at or below the paper budget
  reached (N = 64, G <= 300, T = 1000: the ``--presets``, by default ``paper`` and ``sweep``;
  every algorithm, setting and seed in the ``--cells`` folders; the final populations'
  objectives).
- both rounded outward on a grid of one tenth of the leading digit of ``high − low``
  (e.g. 0.01 for a span of 0.8), and ``high`` set to the objective's known ideal where it has
  one: 0 for a cost (``low < high <= 0``, its ideal being no cost), and the value in ``IDEAL``
  for a bounded reward (MP-Humanoid's ``healthy``: 5, upright on every step), so that the
  scale does not move with how long the best run so far stayed up.

    python benchmarks/quality/normalisation.py --low-from benchmarks/results/normalisation_low.json \
        --cells benchmarks/results/grid_paper benchmarks/results/sweep benchmarks/results/sweep_uncalibrated \
        --out benchmarks/results/normalisation.json     # the installed table (docs/envs.md)

Without ``--cells`` only ``low`` is measured (and the installed ``high`` is kept).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

MUJOCO_ENVS = ("mp_halfcheetah", "mp_hopper", "mp_walker", "mp_swimmer", "mp_pusher", "mp_humanoid")


def measure_low(env_name: str, horizon: int, members: int, solver_preset: str = "fast") -> dict:
    import jax
    import jax.numpy as jnp

    from mppn_jax import Config
    from mppn_jax import build_problem

    values = {}
    for policy in ("mlp", "linear"):
        problem = build_problem(Config(env=env_name, env_options={"backend": "mujoco", "solver_preset": solver_preset},
                                       horizon=horizon,
                                       policy=policy, obs_norm=False, variation="de", F=0.5, CR=0.9))
        params = problem.init(jax.random.PRNGKey(0), members)
        values[f"random_{policy}"] = np.asarray(jax.jit(problem.evaluate)(jax.random.PRNGKey(0), params), float)
        if policy == "linear":
            # A linear policy with zero weights outputs tanh(0) = 0: the zero action.
            zero = jnp.zeros((1, problem.num_params), jnp.float32)
            values["zero_action"] = np.asarray(jax.jit(problem.evaluate)(jax.random.PRNGKey(0), zero), float)
    allv = np.concatenate(list(values.values()))
    allv = allv[np.all(np.isfinite(allv), axis=1)]
    return {"low_measured": allv.min(0), "names": list(problem.objective_names),
            "zero_action": values["zero_action"][0], "random_median": np.median(allv, axis=0),
            "installed_low": np.asarray(problem.low, float), "installed_high": np.asarray(problem.high, float)}


def best_reached(env_name: str, cell_dirs, presets=("paper",)) -> np.ndarray | None:
    best = None
    for d in cell_dirs:
        d = os.path.join(d, "cells") if os.path.isdir(os.path.join(d, "cells")) else d
        for f in sorted(os.listdir(d)):
            if not f.endswith(".json"):
                continue
            c = json.load(open(os.path.join(d, f)))
            if c["env"] != env_name or c.get("preset") not in presets:
                continue
            fit = np.asarray(c["fitness"], float)
            fit = fit[np.all(np.isfinite(fit), axis=1)]
            m = fit.max(0)
            best = m if best is None else np.maximum(best, m)
    return best


# Bounded rewards whose best possible episode mean is known: (env, objective) -> ideal.
IDEAL = {("mp_humanoid", "healthy"): 5.0}


def round_outward(low: float, high: float) -> tuple:
    span = max(high - low, 1e-12)
    step = 10.0 ** math.floor(math.log10(span)) / 10.0
    # The tolerance absorbs float32 noise (1.2 stored as 1.2000000477 must stay 1.2).
    lo = math.floor(low / step + 1e-6) * step
    hi = math.ceil(high / step - 1e-6) * step
    if low < high <= 0:
        hi = 0.0
    return float(f"{lo:.6g}"), float(f"{hi:.6g}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=list(MUJOCO_ENVS))
    ap.add_argument("--cells", nargs="*", default=[], help="experiments.py output folders with paper-budget cells")
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--members", type=int, default=64)
    ap.add_argument("--presets", nargs="+", default=["paper", "sweep"],
                    help="budget presets whose cells count for high (the procedure: paper and sweep)")
    ap.add_argument("--low-from", metavar="JSON", help="reuse the low measurements of an earlier run's JSON")
    ap.add_argument("--solver-preset", default="fast", choices=("faithful", "fast", "xml"),
                    help="the envs' solver settings for the lows (default: fast, those of the committed table)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    from mppn_jax.runner.runfiles import versions

    earlier = json.load(open(args.low_from))["tables"] if args.low_from else {}
    tables = {}
    for env_name in args.envs:
        if env_name in earlier:
            rows = earlier[env_name]
            m = {"names": [r["objective"] for r in rows],
                 **{k: np.array([r[k] for r in rows]) for k in ("low_measured", "zero_action", "random_median")},
                 "installed_low": np.array([r["installed"][0] for r in rows]),
                 "installed_high": np.array([r["installed"][1] for r in rows])}
        else:
            m = measure_low(env_name, args.horizon, args.members, args.solver_preset)
        best = best_reached(env_name, args.cells, tuple(args.presets)) if args.cells else None
        rows = []
        for i, name in enumerate(m["names"]):
            high_src = float(best[i]) if best is not None else float(m["installed_high"][i])
            high_src = IDEAL.get((env_name, name), high_src)
            low, high = round_outward(float(m["low_measured"][i]), high_src)
            rows.append({"objective": name, "low": low, "high": high,
                         "low_measured": float(m["low_measured"][i]), "zero_action": float(m["zero_action"][i]),
                         "random_median": float(m["random_median"][i]),
                         "best_reached": None if best is None else float(best[i]),
                         "installed": [float(m["installed_low"][i]), float(m["installed_high"][i])]})
        tables[env_name] = rows
        print(json.dumps({env_name: [(r["objective"], r["low"], r["high"]) for r in rows]}), flush=True)
    doc = {"benchmark": "normalisation", "horizon": args.horizon, "members": args.members, "presets": args.presets,
           "cells": list(args.cells), "tables": tables, "versions": versions()}
    print(json.dumps(doc, indent=2))
    if args.out:
        from mppn_jax.runner.checkpoint import atomic_write_json

        atomic_write_json(args.out, doc)


if __name__ == "__main__":
    main()
