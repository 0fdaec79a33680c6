"""MP-FTN benchmark: ``mppn`` vs ``mpnds`` on depths 5, 6, 7 over several seeds.

Reports, per run, the MPHV of ``front`` (the population's MP-non-dominated set, docs/method.md §6 rev. 2),
of the consensus and of the archive as fractions of the true-front MPHV (raw units, weights
1 − ε_init, the convention of the paper's Table 2), MPSP, the final ε, compile and run seconds;
then mean ± std per (algorithm, depth). Prints JSON. (The paper-budget grid of
``benchmarks/quality/experiments.py`` covers every algorithm; this is the quick two-algorithm check.)

    python benchmarks/quality/ftn.py --population-size 64 --generations 300 --seeds 0 1 2 3 4
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mppn_jax import Config, evolve
from mppn_jax.runner.runfiles import versions


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--depths", type=int, nargs="+", default=[5, 6, 7])
    ap.add_argument("--algorithms", nargs="+", default=["mppn", "mpnds"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--population-size", type=int, default=64)
    ap.add_argument("--generations", type=int, default=300)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)

    runs = []
    for depth in args.depths:
        for alg in args.algorithms:
            for seed in args.seeds:
                config = Config(
                    env="mp_ftn", env_options={"depth": depth}, algorithm=alg, seed=seed,
                    population_size=args.population_size, generations=args.generations, progress=False,
                )
                t0 = time.perf_counter()
                r = evolve(config)
                wall = time.perf_counter() - t0
                f = r.final
                runs.append({
                    "depth": depth, "algorithm": alg, "seed": seed,
                    "mphv": float(f["mphv"]), "true_front_mphv": f["true_front"]["mphv"],
                    "front_fraction": f["mphv_fraction_of_true"],
                    "consensus_fraction": f["consensus_mphv_fraction_of_true"],
                    "consensus_size": int(f["consensus_size"]),
                    "archive_fraction": f["archive_mphv_fraction_of_true"],
                    "mpsp": float(f["mpsp"]), "front_size": int(f["front_size"]),
                    "distinct_leaves_in_population": int(len(np.unique(np.round(r.fitness, 5), axis=0))),
                    "epsilon": np.asarray(f["epsilon"]).tolist(),
                    "compile_s": r.timing["compile_s"], "run_s": r.timing["run_s"], "wall_s": wall,
                })
    summary = []
    for depth in args.depths:
        for alg in args.algorithms:
            sel = [x for x in runs if x["depth"] == depth and x["algorithm"] == alg]
            row = {"depth": depth, "algorithm": alg, "seeds": len(sel), "true_front_mphv": sel[0]["true_front_mphv"]}
            for k in ("mphv", "front_fraction", "consensus_fraction", "archive_fraction", "mpsp", "front_size",
                      "consensus_size", "run_s"):
                v = np.array([x[k] for x in sel], float)
                row[k] = {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min())}
            summary.append(row)
    doc = {
        "benchmark": "ftn",
        "population_size": args.population_size,
        "generations": args.generations,
        "versions": versions(),
        "summary": summary,
        "runs": runs,
    }
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
