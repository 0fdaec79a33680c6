"""The plain command against explicit settings, side by side (issue 16 item 7).

Each variant runs in its own process (JAX fixes the CPU device count when it starts), the
variants alternating, ``--reps`` times each; every process runs ``evolve`` on the env for
``--generations`` generations after its compile and reports env steps/s of the loop
(N·T·G / run time; compile time separately):

- ``plain``: no ``XLA_FLAGS``, no backend: what ``python -m mppn_jax run --env ENV`` does
  (``backend="auto"``, one CPU device per core);
- ``explicit``: ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` and
  ``backend="mujoco"``, the settings the README used to ask for;
- ``old_default`` (``--old-default``): one device and ``backend="mjx"``, the defaults before.

Prints JSON (``ratio_plain_to_explicit``: median over reps; the target is >= 0.95)::

    python benchmarks/quality/defaults.py --env mp_halfcheetah --population-size 256 --horizon 1000 --reps 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

CHILD = r"""
import json, sys, time
import jax
from mppn_jax import Config, evolve
from mppn_jax.runner.runfiles import versions
env, n, t, g, backend = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
opts = {} if backend == "default" else {"backend": backend}
r = evolve(Config(env=env, env_options=opts, population_size=n, horizon=t, generations=g, progress=False, seed=0))
print(json.dumps({"devices": jax.local_device_count(), "backend": r.config.env_options.get("backend"),
                  "compile_s": r.timing["compile_s"] + r.timing["init_s"], "run_s": r.timing["run_s"],
                  "env_steps_per_s": n * t * g / r.timing["run_s"], "versions": versions()}))
"""

VARIANTS = {
    "plain": ({}, "default"),
    "explicit": ({"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}, "mujoco"),
    "old_default": ({"MPPN_JAX_CPU_DEVICES": "1"}, "mjx"),
}


def run_variant(name, args):
    extra, backend = VARIANTS[name]
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPPN_JAX_CPU_DEVICES")}
    env.update(extra)
    cmd = [sys.executable, "-c", CHILD, args.env, str(args.population_size), str(args.horizon),
           str(args.generations if name != "old_default" else max(1, args.generations // 3)), backend]
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{name} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="mp_halfcheetah")
    ap.add_argument("--population-size", type=int, default=256)
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--generations", type=int, default=6)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--old-default", action="store_true", help="also run the pre-issue-16 defaults (1 device, mjx)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    names = ["plain", "explicit"] + (["old_default"] if args.old_default else [])
    runs = {n: [] for n in names}
    for _ in range(args.reps):
        for n in names:  # alternating: drift in the machine's speed hits every variant alike
            runs[n].append(run_variant(n, args))
            # each run as it ends (stderr), so a run cut short still leaves its numbers
            print(json.dumps({"variant": n, **{k: v for k, v in runs[n][-1].items() if k != "versions"}}),
                  file=sys.stderr, flush=True)
    med = {n: statistics.median(r["env_steps_per_s"] for r in rs) for n, rs in runs.items()}
    doc = {
        "benchmark": "defaults", "env": args.env, "population_size": args.population_size, "horizon": args.horizon,
        "generations": args.generations, "reps": args.reps, "cores": len(os.sched_getaffinity(0)),
        "median_env_steps_per_s": med, "ratio_plain_to_explicit": med["plain"] / med["explicit"],
        "runs": {n: [{k: v for k, v in r.items() if k != "versions"} for r in rs] for n, rs in runs.items()},
        "versions": runs["plain"][0]["versions"],
    }
    if "old_default" in med:
        doc["ratio_plain_to_old_default"] = med["plain"] / med["old_default"]
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
