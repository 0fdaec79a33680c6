"""Scaling figures beyond one process (issue 17 item 3), printing JSON.

``--part`` picks what runs:

- ``processes``: generation time, 1 process × 2 devices against 2 processes × 1 device
  (``jax.distributed``; branch i17-dist);
- ``ray``: the experiment grid's throughput in cells per hour, the serial runner against
  ``experiments.py run --ray`` on a local Ray over the same CPUs;
- ``projection``: what 4 / 16 / 64 GPUs give for N = 4,096 on MJX (branch i17-dist);
- ``all``: each of them.

The ``ray`` part runs one small fixed grid (default: MP-Hopper on MuJoCo C, ``mppn``, seeds 0-3,
N = 64, G = 30, T = 1000: a tenth of a paper cell, whose time, like a paper cell's, is mostly
the run rather than the compile) three ways, each in its own process pinned to the same ``--cpus`` cores
(JAX fixes its device count when it starts): the serial runner (one cell at a time on every
core), and Ray with each ``--cpus-per-cell`` (default 1 and 2: two cells at once on one core
each, and one at a time like the serial runner, which shows Ray's own cost). A grid's wall
time is the whole command's, Ray's start-up included; ``identical`` checks that every Ray cell's
scored fields and front equal the serial runner's::

    python benchmarks/scaling.py --part ray --out benchmarks/results/scaling_ray.json
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

EXPERIMENTS = os.path.join(ROOT, "benchmarks", "experiments.py")
# Fields of a cell that may differ between runners: timings, the machine's record, and XLA's
# FLOP count of the step as compiled for the run's devices (and, in the config, MuJoCo C's
# thread count, which a Ray task sets to its CPUs).
UNSCORED = {"compile_s", "run_s", "wall_s", "versions", "flops_per_run"}


def _scored(cell: dict) -> dict:
    cell = {k: v for k, v in cell.items() if k not in UNSCORED}
    config = dict(cell["config"])
    config["env_options"] = {k: v for k, v in config["env_options"].items() if k != "nthread"}
    return {**cell, "config": config}


def part_processes(args) -> dict:
    raise NotImplementedError("see branch i17-dist")


def part_projection(args) -> dict:
    raise NotImplementedError("see branch i17-dist")


def _run_grid(argv: list, cores: list, timeout: float) -> float:
    """Run ``experiments.py`` with ``argv`` pinned to ``cores``: its wall time (s). Its output
    goes to stderr, so that stdout holds only this script's JSON."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPPN_JAX_CPU_DEVICES")}
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + [p for p in [env.get("PYTHONPATH")] if p])
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, EXPERIMENTS] + argv, env=env, cwd=ROOT, stdout=sys.stderr,
                            preexec_fn=lambda: os.sched_setaffinity(0, cores), start_new_session=True)
    try:
        rc = proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:  # timed out (or interrupted): its whole session, Ray's daemons included
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if rc != 0:
        raise RuntimeError(f"experiments.py {' '.join(argv)}: exit status {rc}")
    return time.perf_counter() - t0


def _cells(out: str) -> dict:
    d = os.path.join(out, "cells")
    return {f[:-5]: json.load(open(os.path.join(d, f))) for f in sorted(os.listdir(d)) if f.endswith(".json")}


def _same(a: str, b: str) -> bool:
    """Whether two grid folders' cells agree on everything scored, and their fronts' npz bit for bit."""
    import numpy as np

    ca, cb = _cells(a), _cells(b)
    if set(ca) != set(cb):
        return False
    for name in ca:
        if _scored(ca[name]) != _scored(cb[name]):
            return False
        na, nb = (np.load(os.path.join(d, "cells", name + ".npz")) for d in (a, b))
        if sorted(na.files) != sorted(nb.files) or not all(np.array_equal(na[k], nb[k]) for k in na.files):
            return False
    return True


def part_ray(args) -> dict:
    """Cells per hour of one grid: the serial runner against Ray, on the same ``args.cpus`` cores."""
    from mppn_jax.runfiles import versions

    mask = sorted(os.sched_getaffinity(0))
    if not 1 <= args.cpus <= len(mask):
        raise SystemExit(f"--cpus: got {args.cpus}; allowed: 1 to {len(mask)} (the cores this process may use)")
    bad = [c for c in args.cpus_per_cell if not 1 <= c <= args.cpus]
    if bad:
        raise SystemExit(f"--cpus-per-cell: got {bad[0]}; allowed: 1 to --cpus ({args.cpus})")
    cores = mask[:args.cpus]
    # The budget as a setting (a setting's fields override the preset's): one tenth of a paper cell's.
    budget = {"population_size": args.population_size, "generations": args.generations, "horizon": args.horizon}
    grid = ["run", "--preset", "short", "--settings", "scaling", "--setting-json", "scaling", json.dumps(budget),
            "--envs", *args.envs, "--algorithms", *args.algorithms, "--seeds", *map(str, args.seeds),
            "--backend", args.backend]
    n = len(args.envs) * len(args.algorithms) * len(args.seeds)
    tmp = tempfile.mkdtemp(prefix="scaling-ray-")
    try:
        runs = []
        for runner, cpus_per_cell in [("serial", None)] + [("ray", c) for c in args.cpus_per_cell]:
            out = os.path.join(tmp, runner if cpus_per_cell is None else f"ray{cpus_per_cell}")
            extra = [] if cpus_per_cell is None else ["--ray", "--cpus-per-cell", str(cpus_per_cell)]
            print(f"scaling: {runner} {' '.join(extra)} on cores {cores}", file=sys.stderr, flush=True)
            wall = _run_grid(grid + ["--out", out] + extra, cores, args.timeout)
            runs.append({"runner": runner, "cpus_per_cell": cpus_per_cell, "wall_s": wall,
                         "cells_per_hour": 3600.0 * n / wall,
                         "cell_wall_s": [c["wall_s"] for c in _cells(out).values()],
                         "identical_to_serial": None if cpus_per_cell is None else
                         _same(os.path.join(tmp, "serial"), out)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    serial = runs[0]["cells_per_hour"]
    for r in runs:
        r["speedup_over_serial"] = r["cells_per_hour"] / serial
    return {
        "part": "ray",
        "command": " ".join(["python", "benchmarks/scaling.py"] + sys.argv[1:]),
        "grid": {"cells": n, "envs": args.envs, "algorithms": args.algorithms, "seeds": args.seeds,
                 "budget": budget, "backend": args.backend},
        "cores": cores,
        "runs": runs,
        "identical": all(r["identical_to_serial"] for r in runs[1:]),
        "versions": {**versions(), "ray": importlib.metadata.version("ray")},
    }


PARTS = {"processes": part_processes, "ray": part_ray, "projection": part_projection}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=sorted(PARTS) + ["all"], default="all")
    ap.add_argument("--out", help="also write the JSON here")
    ray = ap.add_argument_group("--part ray")
    ray.add_argument("--cpus", type=int, default=2, help="cores every runner is pinned to")
    ray.add_argument("--cpus-per-cell", type=int, nargs="+", default=[1, 2], help="Ray runs, one per value")
    ray.add_argument("--envs", nargs="+", default=["mp_hopper"])
    ray.add_argument("--algorithms", nargs="+", default=["mppn"])
    ray.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ray.add_argument("--population-size", type=int, default=64)
    ray.add_argument("--generations", type=int, default=30)
    ray.add_argument("--horizon", type=int, default=1000)
    ray.add_argument("--backend", choices=("mjx", "mujoco"), default="mujoco")
    ray.add_argument("--timeout", type=float, default=3600.0, help="seconds per grid run")
    args = ap.parse_args(argv)
    parts = sorted(PARTS) if args.part == "all" else [args.part]
    doc = {p: PARTS[p](args) for p in parts}
    from mppn_jax.checkpoint import emit_json

    emit_json(doc[args.part] if args.part != "all" else doc, args.out)


if __name__ == "__main__":
    main()
