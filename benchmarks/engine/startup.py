"""Start-up of ``python -m mppn_jax run`` with JAX's persistent compilation cache: the first run
in an empty cache folder against the second, which loads its programs (docs/performance.md,
"Start-up").

Per repetition, in this order and in one folder of this script's own: a run with
``--no-compile-cache`` (the reference), a run that fills an empty cache, and a run that reads it.
Each is a fresh process; its wall time and the compile phases ``results.json`` reports
(``init_s``: the initial population's compile and rollout, ``compile_s``: the generation
step's compile) are recorded, and the ratios are taken against the reference of the same
repetition (the machine is noisy).

    python benchmarks/engine/startup.py                                  # the demo, 5 generations
    python benchmarks/engine/startup.py --reps 3 --args --env mp_halfcheetah --generations 3
    python benchmarks/engine/startup.py --out benchmarks/results/startup.json

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def one_run(args, out, cache_flags, env):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "mppn_jax", "run", *args, "--no-progress", "--out", out, *cache_flags],
                       cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"run failed ({p.returncode}):\n{p.stderr[-3000:]}")
    with open(os.path.join(out, "results.json")) as fh:
        doc = json.load(fh)
    t = doc["timing"]
    return {"wall_s": round(wall, 2), "init_s": round(t["init_s"], 2), "compile_s": round(t["compile_s"], 2),
            "run_s": round(t["run_s"], 2)}, doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--args", nargs=argparse.REMAINDER, default=["--generations", "5"],
                    help="the run's flags (default: the demo at 5 generations); must come last")
    a = ap.parse_args(argv)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    reps = []
    with tempfile.TemporaryDirectory(prefix="mppn-startup-") as tmp:
        for rep in range(a.reps):
            cache = os.path.join(tmp, f"cache{rep}")
            ref, ref_doc = one_run(a.args, os.path.join(tmp, f"ref{rep}"), ["--no-compile-cache"], env)
            cold, _ = one_run(a.args, os.path.join(tmp, f"cold{rep}"), ["--compile-cache", cache], env)
            warm, warm_doc = one_run(a.args, os.path.join(tmp, f"warm{rep}"), ["--compile-cache", cache], env)
            if warm_doc["front"] != ref_doc["front"] or warm_doc["history"] != ref_doc["history"]:
                raise SystemExit("a run from the cache differs from the reference run")
            size = sum(os.path.getsize(os.path.join(cache, f)) for f in os.listdir(cache))
            reps.append({"reference": ref, "cold": cold, "warm": warm, "cache_bytes": size,
                         "warm_over_reference_wall": round(warm["wall_s"] / ref["wall_s"], 3),
                         "cold_over_reference_wall": round(cold["wall_s"] / ref["wall_s"], 3),
                         "warm_over_cold_compile": round((warm["init_s"] + warm["compile_s"])
                                                         / (cold["init_s"] + cold["compile_s"]), 3)})
            print(json.dumps(reps[-1]), file=sys.stderr)
    import jax
    import mujoco

    report = {"args": a.args, "reps": reps,
              "median_warm_over_reference_wall": statistics.median(r["warm_over_reference_wall"] for r in reps),
              "median_warm_over_cold_compile": statistics.median(r["warm_over_cold_compile"] for r in reps),
              "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__, "python": sys.version.split()[0]},
              "cpus": len(os.sched_getaffinity(0))}
    text = json.dumps(report, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
