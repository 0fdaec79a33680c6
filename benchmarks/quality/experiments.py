"""The paper's experiments as one resumable grid: algorithms × envs × seeds × budget preset.

``run`` evaluates every cell with the same DE, the same evaluation and the same budget (only
the ranking differs, docs/method.md §8) and writes ``OUT/cells/<env>__<algorithm>__s<seed>.json``
atomically; finished cells are skipped, so an interrupted grid resumes where it stopped.
``report`` reads those files and writes, into ``OUT/report/``: ``cells.csv`` (one row per cell),
``report.md`` (Table-1-style MPHV / MPSP mean ± std, Table-2-style FTN fractions of the
true-front MPHV, Table-4-style adjusted Jain index, Table-6-style FLOPs per run, Table-7-style
Wilcoxon signed-rank tests of ``mppn`` against every other algorithm, paired by seed) and PNG
figures (MPHV / MPSP over generations with ±std bands, per-party fronts of the final population
with the negotiated front highlighted, the ε trajectory).

    python benchmarks/quality/experiments.py run --preset smoke --out results/smoke
    python benchmarks/quality/experiments.py run --preset short --envs mp_halfcheetah mp_swimmer \\
        --algorithms mppn mpnds --seeds 0 1 2 --backend mujoco --out results/short
    python benchmarks/quality/experiments.py report --out results/short
    python benchmarks/quality/experiments.py run --ray HEAD:6379 --cpus-per-cell 2 ...   # on a Ray cluster

``run --ray [ADDRESS]`` runs the same per-cell function as Ray tasks (``benchmarks/scale/ray_grid.py``;
the ``cluster`` extra): identical cells, a failed cell retried once and then reported while the
others go on (exit status 1), docs/scale.md.

Envs: any registered name; ``mp_ftn5`` / ``mp_ftn6`` / ``mp_ftn7`` are MP-FTN at that depth.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from mppn_jax import Config, evolve  # noqa: E402
from mppn_jax.runner.checkpoint import atomic_savez, atomic_write_json  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402

from benchmarks.quality.experiments_cells import (  # noqa: E402,F401  (the grid's names, read here)
    DEFAULT_ENVS, PRESETS, SETTINGS, cell_config, cell_name, env_config,
)
from benchmarks.quality.experiments_report import DOC_SECTIONS, cmd_report, figures, fill_doc, into_docs  # noqa: E402,F401
from benchmarks.quality.experiments_scores import (  # noqa: E402,F401
    _ms, current_table, ftn_gamma_rows, gamma_one_factor, load_cells, rescore, wilcoxon_rows, write_csv,
)


def run_cell(config: Config, env_name: str) -> tuple[dict, dict]:
    """Run one cell: ``(record, arrays)``, the cell's JSON record and the front's policies (the
    npz's arrays)."""
    t0 = time.perf_counter()
    r = evolve(config)
    f, h, c = r.final, r.history, r.config
    if f.get("interrupted"):
        # A stopped run is not the cell: written, it would be skipped as done on resume.
        print(f"{env_name} {config.algorithm} seed {config.seed}: {f['signal']} after {int(f['generations'])} of "
              f"{config.generations} generations; the cell is not written (rerun the grid to compute it)",
              file=sys.stderr, flush=True)
        raise SystemExit(128 + int(getattr(signal, f["signal"])))
    true = f.get("true_front")
    front = np.asarray(r.front_objectives)
    extra = {} if r.front_norm is None else {"obs_mean": r.front_norm["mean"], "obs_std": r.front_norm["std"]}
    # numpy, not jax arrays: a Ray task returns them to the driver, which writes the npz.
    arrays = {k: np.asarray(v) for k, v in dict(params=r.front_params, objectives=r.front_objectives,
                                                consensus_indices=r.consensus_indices, **extra).items()}
    record = {
        "env": env_name, "algorithm": config.algorithm, "seed": config.seed,
        "config": c.to_dict(),
        "objective_names": list(r.problem.objective_names),
        "party_names": list(r.problem.party_names),
        "partition": [list(p) for p in r.problem.partition],
        "low": np.asarray(r.problem.low).tolist(), "high": np.asarray(r.problem.high).tolist(),
        "mphv": float(f["mphv"]), "mpsp": float(f["mpsp"]), "hv": np.asarray(f["hv"]).tolist(),
        "jain": float(f["jain"]), "front_size": int(f["front_size"]),
        "consensus_size": int(f["consensus_size"]), "consensus_mphv": float(f["consensus_mphv"]),
        "consensus_indices": np.asarray(r.consensus_indices).tolist(),
        "epsilon": np.asarray(f["epsilon"]).tolist(), "joint_size": f["joint_size"],
        "true_front_mphv": None if true is None else true["mphv"],
        "front_fraction": f.get("mphv_fraction_of_true"),
        "consensus_fraction": f.get("consensus_mphv_fraction_of_true"),
        "archive_fraction": f.get("archive_mphv_fraction_of_true"),
        "front_min": front.min(0).tolist() if len(front) else None,
        "front_max": front.max(0).tolist() if len(front) else None,
        # The archive keeps every MP-non-dominated solution evaluated (extremes survive its
        # crowding), so its maximum is the best value any evaluated policy reached.
        "archive_max": np.asarray(r.archive_objectives).max(0).tolist() if len(r.archive_objectives) else None,
        "env_steps": f.get("env_steps"),
        "flops_per_run": r.flops["run"],
        "compile_s": r.timing["compile_s"], "run_s": r.timing["run_s"], "wall_s": time.perf_counter() - t0,
        "history": {k: np.asarray(h[k]).tolist() for k in ("mphv", "mpsp", "epsilon", "jain", "consensus_mphv",
                                                           "consensus_size", "front_size", "joint_size") if k in h},
        "fitness": np.asarray(r.fitness).tolist(), "valid": np.asarray(r.valid).tolist(),
        "front_objectives": front.tolist(),
        "versions": versions(),
    }
    return record, arrays


class Job(NamedTuple):
    """One cell of the grid: its file name and the config it runs (built, so checked, by the driver)."""

    name: str  # OUT/cells/<name>.json
    env_name: str
    preset: str
    setting: str
    config: Config


def grid_jobs(args) -> list[Job]:
    """Every cell of the grid ``args`` names, in the serial runner's order (env, setting, algorithm, seed)."""
    for name, text in args.setting_json or []:
        SETTINGS[name] = json.loads(text)
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"--settings: unknown {unknown}; allowed: {sorted(SETTINGS)} (or define one with --setting-json)")
    return [Job(cell_name(env_name, alg, seed, setting), env_name, args.preset, setting,
                cell_config(env_name, alg, seed, args.preset, args.backend, args.epsilon_init, setting))
            for env_name in args.envs for setting in args.settings for alg in args.algorithms for seed in args.seeds]


def with_threads(config: Config, threads: int | None) -> Config:
    """``config`` with MuJoCo C on ``threads`` threads (MP-MuJoCo on ``backend="mujoco"``; others as they are).

    A Ray task gets a share of a node's cores, while MuJoCo C's default is every core of the
    machine; the thread count does not change results (docs/fidelity.md)."""
    if threads is None or config.env_options.get("backend") != "mujoco":
        return config
    return config.replace(env_options={**config.env_options, "nthread": int(threads)})


def compute_cell(job: Job, threads: int | None = None) -> tuple[dict, dict]:
    """The grid's per-cell function, the same for the serial runner and a Ray task:
    ``(record, arrays)`` of :func:`run_cell`, the record tagged with its preset and setting.

    Args:
        job: the cell.
        threads: the CPUs the cell may use (a Ray task's ``--cpus-per-cell``); ``None``: the
            serial runner's default, every core."""
    record, arrays = run_cell(with_threads(job.config, threads), job.env_name)
    record["preset"], record["setting"] = job.preset, job.setting
    return record, arrays


def cell_path(out: str, job: Job) -> str:
    """``OUT/cells/<name>``, without the extension."""
    return os.path.join(out, "cells", job.name)


def write_cell(out: str, job: Job, record: dict, arrays: dict) -> None:
    """Write a cell atomically: the front's npz, then its JSON (whose presence marks the cell done)."""
    base = cell_path(out, job)
    atomic_savez(base + ".npz", **arrays)
    atomic_write_json(base + ".json", record)


def summary(record: dict) -> str:
    """The one JSON line printed when a cell finishes."""
    return json.dumps({k: record[k] for k in ("env", "algorithm", "setting", "seed", "mphv", "mpsp", "front_size",
                                              "consensus_size", "front_fraction", "front_max", "wall_s")})


def run_serial(jobs: list[Job], out: str) -> None:
    """Run the unfinished cells one after another in this process."""
    for job in jobs:
        base = cell_path(out, job)
        if os.path.exists(base + ".json"):
            print(f"skip {base}.json (done)", flush=True)
            continue
        record, arrays = compute_cell(job)
        write_cell(out, job, record, arrays)
        print(summary(record), flush=True)


def check_finished_fill(jobs: list[Job], out: str) -> None:
    """Refuse to resume a grid whose finished ``mppn`` cells ranked by another fill key or relaxed
    ε by another rule than the jobs would (a cell written before SPEC revision 3 has neither field
    and ran ``level_sum`` and ``ratchet``): skipping them as done would report revision 2's method
    under the new one's name.

    Raises:
        SystemExit: 2, after one line on stderr naming the first such cell and the way out.
    """
    from mppn_jax import algorithms
    from mppn_jax.algorithms.mppn import LEGACY_FILL
    from mppn_jax.runner.config import LEGACY_RELAXATION

    legacy = {"fill": LEGACY_FILL, "relaxation": LEGACY_RELAXATION}
    stale = []
    for job in jobs:
        path = cell_path(out, job) + ".json"
        if algorithms.reads_fill(job.config.algorithm) and os.path.exists(path):
            with open(path) as fh:
                ran = json.load(fh).get("config", {})
            differ = [(f, ran.get(f, old), getattr(job.config, f)) for f, old in legacy.items()
                      if ran.get(f, old) != getattr(job.config, f)]
            if differ:
                stale.append((job.name,) + differ[0])
    if stale:
        name, field, ran, want = stale[0]
        print(f"error: {len(stale)} finished cell(s) ran another {field} than this grid's (e.g. {name}: "
              f"{field} {ran}, here {want}); "
              "cells from before SPEC revision 3 ran fill level_sum and relaxation ratchet: move them, run into "
              "another --out, or pass --settings level_sum for revision 2's method", file=sys.stderr)
        raise SystemExit(2)


def cmd_run(args) -> int:
    """Run (or resume) the grid; the number of cells that failed (only Ray reports failures: the
    serial runner stops at the first)."""
    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    jobs = grid_jobs(args)
    check_finished_fill(jobs, args.out)
    if args.ray is None:
        run_serial(jobs, args.out)
        return 0
    from benchmarks.scale import ray_grid

    failed = ray_grid.run(jobs, args.out, compute_cell, write_cell, address=args.ray or None,
                          cpus_per_cell=args.cpus_per_cell, is_done=lambda job: os.path.exists(cell_path(args.out, job) + ".json"),
                          summary=summary)
    return len(failed)


def main(argv=None):
    from mppn_jax import algorithms

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run (or resume) the grid")
    run.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    run.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    # The default grid: every ranking (the MOPPO hybrid runs at its own budget: benchmarks/quality/moppo_table5.py).
    run.add_argument("--algorithms", nargs="+", choices=algorithms.names(), default=list(algorithms.rankings()))
    run.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    run.add_argument("--backend", choices=("mjx", "mujoco"), default="mujoco", help="MP-MuJoCo physics")
    run.add_argument("--epsilon-init", type=float, nargs="+", help="initial negotiation vector, one per party")
    run.add_argument("--settings", nargs="+", default=["recommended"],
                     help=f"policy / variation settings: {', '.join(SETTINGS)} or one named by --setting-json")
    run.add_argument("--setting-json", nargs=2, action="append", metavar=("NAME", "JSON"),
                     help='define a setting, e.g. de_cr01 \'{"variation": "de", "CR": 0.1}\'')
    run.add_argument("--out", required=True)
    run.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                     help="run the cells as Ray tasks (the cluster extra): on a local Ray over this machine's cores, "
                          "or on the cluster at ADDRESS (e.g. HEAD:6379, or auto); docs/scale.md")
    run.add_argument("--cpus-per-cell", type=_positive_int, metavar="N",
                     help="with --ray: CPUs (JAX devices and MuJoCo C threads) per cell (default: this machine's "
                          "cores, what a serial cell uses)")
    rep = sub.add_parser("report", help="tables and figures from the finished cells")
    rep.add_argument("--out", required=True)
    rep.add_argument("--into-docs", metavar="DOC",
                     help="also refresh DOC's grid tables and figures (e.g. docs/results.md; the figures move to "
                          "results/ beside it)")
    args = ap.parse_args(argv)
    if args.command == "report":
        if args.into_docs and not os.path.exists(args.into_docs):
            ap.error(f"--into-docs: no such file {args.into_docs!r}")
        cmd_report(args)
        if args.into_docs:
            into_docs(args.out, args.into_docs)
        return None
    if args.cpus_per_cell is not None and args.ray is None:
        ap.error("--cpus-per-cell: needs --ray (the serial runner uses every core)")
    from mppn_jax.errors import ConfigError

    try:
        failed = cmd_run(args)
    except ConfigError as e:  # e.g. --ray without Ray installed: one line, exit status 2
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    if failed:
        sys.exit(1)


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"got {text!r}; allowed: an integer >= 1")
    return n


if __name__ == "__main__":
    main()
