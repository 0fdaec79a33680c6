"""The project's ``nsga2`` against pymoo's NSGA-II over the same rollout, at equal env steps.

Both optimise the same problem, the project's own rollout (``build_problem(config).evaluate``,
jitted, with the project's policy): pymoo's ``NSGA2`` with its defaults (binary tournament,
``SBX(eta=15, prob=0.9)``, ``PM(eta=20)``, duplicate elimination) in the box ``|θ| <= 1``,
started from the project's own initial population (the policy initialiser's draws), and the
project's ``algorithm="nsga2"`` (the same ranking: non-dominated sorting + crowding over all
objectives) with the variation and policy settings named by ``--settings``. Both see
``generations + 1`` population evaluations of N members (pymoo's first generation is the
initial population), i.e. the same env steps. pymoo cannot carry observation statistics, so
its rollout uses raw observations; the project's runs use the settings named by ``--settings``
(``recommended``: the env family's defaults; any name of ``experiments.SETTINGS``).

Reported on the final population: the best episode-mean forward speed, and the hypervolume of
all M normalised objectives (the env's low/high table, reference 0, moocore).

    python benchmarks/peers/pymoo_nsga2.py --env mp_halfcheetah --seeds 0 1 2 --generations 50 \\
        --out benchmarks/results/pymoo_nsga2_halfcheetah.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from benchmarks.quality.experiments import SETTINGS  # noqa: E402


def normalised_hv(f, low, high):
    import moocore

    g = (np.asarray(f, float) - low) / (high - low)
    g = g[np.all(np.isfinite(g), axis=1)]
    return float(moocore.hypervolume(-np.maximum(g, 0.0), ref=np.zeros(g.shape[1]))) if len(g) else 0.0


def run_pymoo(config, seed: int, generations: int, box: float):
    import jax
    import jax.numpy as jnp
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.optimize import minimize

    from mppn_jax import build_problem

    problem = build_problem(config.replace(obs_norm=False))
    evaluate = jax.jit(problem.evaluate)
    n = config.population_size
    keys = iter(jax.random.split(jax.random.PRNGKey(10_000 + seed), generations + 2))
    evaluations = []

    class Rollout(Problem):
        def __init__(self):
            super().__init__(n_var=problem.num_params, n_obj=problem.num_objectives, xl=-box, xu=box)

        def _evaluate(self, x, out, *args, **kwargs):
            f = np.asarray(evaluate(next(keys), jnp.asarray(x, jnp.float32)), float)
            evaluations.append(len(x))
            out["F"] = np.where(np.isfinite(f), -f, 1e9)  # pymoo minimises; a NaN member loses

    init = np.clip(np.asarray(problem.init(jax.random.PRNGKey(seed), n)), -box, box)
    t0 = time.perf_counter()
    res = minimize(Rollout(), NSGA2(pop_size=n, sampling=init), ("n_gen", generations + 1), seed=seed, verbose=False)
    f = -np.asarray(res.pop.get("F"), float)
    return problem, f, sum(evaluations), time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="mp_halfcheetah")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--population-size", type=int, default=64)
    ap.add_argument("--generations", type=int, default=50)
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--settings", nargs="+", default=["recommended"], choices=sorted(SETTINGS),
                    help="the project's settings to compare (pymoo runs once per seed)")
    ap.add_argument("--box", type=float, default=1.0, help="pymoo's bounds |θ| <= box")
    ap.add_argument("--out")
    args = ap.parse_args(argv)

    from mppn_jax import Config, evolve
    from mppn_jax.runner.runfiles import versions

    runs = []
    for seed in args.seeds:
        row = {"seed": seed}
        for setting in args.settings:
            # "fast": the solver settings the committed comparison (and the grid) ran on.
            config = Config(env=args.env, env_options={"backend": "mujoco", "solver_preset": "fast"},
                            algorithm="nsga2", seed=seed,
                            population_size=args.population_size, generations=args.generations,
                            horizon=args.horizon, progress=False, **SETTINGS[setting])
            t0 = time.perf_counter()
            r = evolve(config)
            names = list(r.problem.objective_names)
            fwd = names.index("forward_speed")
            low, high = np.asarray(r.problem.low, float), np.asarray(r.problem.high, float)
            row[setting] = {"config": r.config.to_dict(), "best_forward_speed": float(np.nanmax(r.fitness[:, fwd])),
                            "hv": normalised_hv(r.fitness, low, high), "env_steps": r.final["env_steps"],
                            "wall_s": time.perf_counter() - t0}
        problem, f_pymoo, evals, pymoo_s = run_pymoo(r.config, seed, args.generations, args.box)
        row["pymoo"] = {"best_forward_speed": float(np.nanmax(f_pymoo[:, fwd])), "hv": normalised_hv(f_pymoo, low, high),
                        "env_steps": evals * args.horizon, "wall_s": pymoo_s, "policy": problem.policy_kind,
                        "obs_norm": False, "box": args.box}
        runs.append(row)
        print(json.dumps({who: {k: row[who][k] for k in ("best_forward_speed", "hv")} for who in args.settings + ["pymoo"]}),
              flush=True)
    summary = {who: {k: float(np.mean([r[who][k] for r in runs])) for k in ("best_forward_speed", "hv")}
               for who in args.settings + ["pymoo"]}
    summary["wins_over_pymoo"] = {s: {k: int(sum(r[s][k] >= r["pymoo"][k] for r in runs)) for k in ("best_forward_speed", "hv")}
                                  for s in args.settings}
    doc = {"benchmark": "pymoo_nsga2", "env": args.env, "population_size": args.population_size,
           "generations": args.generations, "horizon": args.horizon, "settings": args.settings,
           "summary": summary, "runs": runs, "versions": versions()}
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
