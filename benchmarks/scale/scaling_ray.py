"""``--part ray``: the experiment grid's throughput in cells per hour, the serial runner against
``experiments.py run --ray`` on a local Ray over the same CPUs. One small fixed grid (default:
MP-Hopper on MuJoCo C, ``mppn``, seeds 0-3, N = 64, G = 30, T = 1000: a tenth of a paper cell,
whose time, like a paper cell's, is mostly the run rather than the compile) runs three ways,
each in its own process pinned to the same ``--cpus`` cores (JAX fixes its device count when it
starts): the serial runner (one cell at a time on every core), and Ray with each
``--cpus-per-cell`` (default 1 and 2: two cells at once on one core each, and one at a time like
the serial runner, which shows Ray's own cost). A grid's wall time is the whole command's, Ray's
start-up included; ``identical`` checks that every Ray cell's scored fields and front equal the
serial runner's.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from benchmarks.scale.scaling_tools import ROOT


EXPERIMENTS = os.path.join(ROOT, "benchmarks", "quality", "experiments.py")
# Fields of a cell that may differ between runners: timings, the machine's record, and XLA's
# FLOP count of the step as compiled for the run's devices (and, in the config, MuJoCo C's
# thread count, which a Ray task sets to its CPUs).
UNSCORED = {"compile_s", "run_s", "wall_s", "versions", "flops_per_run"}


def _scored(cell: dict) -> dict:
    cell = {k: v for k, v in cell.items() if k not in UNSCORED}
    config = dict(cell["config"])
    config["env_options"] = {k: v for k, v in config["env_options"].items() if k != "nthread"}
    return {**cell, "config": config}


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


def ray_part(args) -> dict:
    """Cells per hour of one grid: the serial runner against Ray, on the same ``args.cpus`` cores."""
    from mppn_jax.runner.runfiles import versions

    mask = sorted(os.sched_getaffinity(0))
    if not 1 <= args.cpus <= len(mask):
        raise SystemExit(f"--cpus: got {args.cpus}; allowed: 1 to {len(mask)} (the cores this process may use)")
    bad = [c for c in args.cpus_per_cell if not 1 <= c <= args.cpus]
    if bad:
        raise SystemExit(f"--cpus-per-cell: got {bad[0]}; allowed: 1 to --cpus ({args.cpus})")
    cores = mask[:args.cpus]
    # The budget as a setting (a setting's fields override the preset's): one tenth of a paper cell's.
    budget = {"population_size": args.ray_population_size, "generations": args.ray_generations, "horizon": args.ray_horizon}
    grid = ["run", "--preset", "short", "--settings", "scaling", "--setting-json", "scaling", json.dumps(budget),
            "--envs", *args.ray_envs, "--algorithms", *args.algorithms, "--seeds", *map(str, args.seeds),
            "--backend", args.backend]
    n = len(args.ray_envs) * len(args.algorithms) * len(args.seeds)
    tmp = tempfile.mkdtemp(prefix="scaling-ray-")
    try:
        runs = []
        for runner, cpus_per_cell in [("serial", None)] + [("ray", c) for c in args.cpus_per_cell]:
            out = os.path.join(tmp, runner if cpus_per_cell is None else f"ray{cpus_per_cell}")
            extra = [] if cpus_per_cell is None else ["--ray", "--cpus-per-cell", str(cpus_per_cell)]
            print(f"scaling: {runner} {' '.join(extra)} on cores {cores}", file=sys.stderr, flush=True)
            wall = _run_grid(grid + ["--out", out] + extra, cores, args.ray_timeout)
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
        "command": " ".join(["python", "benchmarks/scale/scaling.py"] + sys.argv[1:]),
        "grid": {"cells": n, "envs": args.ray_envs, "algorithms": args.algorithms, "seeds": args.seeds,
                 "budget": budget, "backend": args.backend},
        "cores": cores,
        "runs": runs,
        "identical": all(r["identical_to_serial"] for r in runs[1:]),
        "versions": {**versions(), "ray": importlib.metadata.version("ray")},
    }


# ---- --part projection ----------------------------------------------------------------------
