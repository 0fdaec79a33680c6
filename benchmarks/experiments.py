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

    python benchmarks/experiments.py run --preset smoke --out results/smoke
    python benchmarks/experiments.py run --preset short --envs mp_halfcheetah mp_swimmer \\
        --algorithms mppn mpnds --seeds 0 1 2 --backend mujoco --out results/short
    python benchmarks/experiments.py report --out results/short
    python benchmarks/experiments.py run --ray HEAD:6379 --cpus-per-cell 2 ...   # on a Ray cluster

``run --ray [ADDRESS]`` runs the same per-cell function as Ray tasks (``benchmarks/ray_grid.py``;
the ``cluster`` extra): identical cells, a failed cell retried once and then reported while the
others go on (exit status 1), docs/scale.md.

Envs: any registered name; ``mp_ftn5`` / ``mp_ftn6`` / ``mp_ftn7`` are MP-FTN at that depth.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import signal
import sys
import time
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mppn_jax import Config, evolve  # noqa: E402
from mppn_jax.runner.checkpoint import atomic_savez, atomic_write_json  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402

# Budget presets: population N, generations G, horizon T (None = the env's own, e.g. FTN depth).
PRESETS = {
    "smoke": {"population_size": 8, "generations": 3, "horizon": 20},
    "short": {"population_size": 32, "generations": 30, "horizon": 200},
    # The variation sweep's budget: 51 population evaluations of N = 64 at T = 1000 (3.26 M env
    # steps), the budget of the side-by-side comparison in issue 13.
    "sweep": {"population_size": 64, "generations": 50, "horizon": 1000},
    # The paper does not state its budget; this is our largest preset (FTN table: N=64, G=300).
    "paper": {"population_size": 64, "generations": 300, "horizon": 1000},
}
# Policy / variation settings (Config fields); "recommended" = each env family's defaults.
SETTINGS = {
    "recommended": {},
    "paper": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9},
    # The variation sweep (docs/results.md, "Choosing the defaults").
    "mlp_sbx_raw": {"policy": "mlp", "obs_norm": False, "variation": "sbx"},
    "mlp_de_f03_cr01_raw": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.3, "CR": 0.1},
    "mlp_de": {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.5, "CR": 0.9},
    "mlp_de_f03_cr01": {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.3, "CR": 0.1},
    "mlp_sbx": {"policy": "mlp", "obs_norm": True, "variation": "sbx"},
    "mlp_gauss002": {"policy": "mlp", "obs_norm": True, "variation": "gaussian", "sigma": 0.02},
    "linear_de_f03_cr01": {"policy": "linear", "obs_norm": True, "variation": "de", "F": 0.3, "CR": 0.1},
    "linear_gauss002": {"policy": "linear", "obs_norm": True, "variation": "gaussian", "sigma": 0.02},
    "linear_gauss005": {"policy": "linear", "obs_norm": True, "variation": "gaussian", "sigma": 0.05},
    "linear_sbx": {"policy": "linear", "obs_norm": True, "variation": "sbx"},
    # mppn as SPEC revision 2 ran it (docs/method.md §3-§4): ranked by the level sum, ε relaxed by
    # the ratchet. What every mppn cell before revision 3 ran (their files carry these names).
    "level_sum": {"fill": "level_sum", "relaxation": "ratchet"},
    "paper_level_sum": {"policy": "mlp", "obs_norm": False, "variation": "de", "F": 0.5, "CR": 0.9,
                        "fill": "level_sum", "relaxation": "ratchet"},
}
DEFAULT_ENVS = ("mp_cargorobot", "mp_ftn5", "mp_ftn6", "mp_ftn7", "mp_halfcheetah", "mp_swimmer")


def env_config(name: str, backend: str):
    """``(env, env_options)`` for a grid env name."""
    if name.startswith("mp_ftn") and name[6:].isdigit():
        return "mp_ftn", {"depth": int(name[6:])}
    import envs

    if name in envs.MUJOCO_ENVS:
        # The committed grid (benchmarks/results/grid_paper) ran on what is now the "fast"
        # preset: pinned, so a re-run cell reproduces the committed one (docs/results.md).
        return name, {"backend": backend, "solver_preset": "fast"}
    return name, {}


def cell_config(env_name, algorithm, seed, preset, backend, epsilon_init, setting="recommended") -> Config:
    env, options = env_config(env_name, backend)
    budget = dict(PRESETS[preset])
    if env in ("mp_ftn", "mp_cargorobot"):
        budget["horizon"] = None  # their episodes have a natural length
    # A setting may override the budget too (e.g. more episodes per member, fewer generations).
    fields = {**budget, **SETTINGS[setting]}
    # count_flops: the report's FLOPs table (Table 6) reads each cell's flops_per_run (not
    # counted for a policy-gradient hybrid, whose PPO loops XLA's analysis would count once).
    from mppn_jax import algorithms

    counted = not algorithms.get(algorithm).policy_gradient
    return Config(env=env, env_options=options, algorithm=algorithm, seed=seed, progress=False, count_flops=counted,
                  epsilon_init=tuple(epsilon_init) if epsilon_init else 0.5, **fields)


def cell_name(env_name: str, algorithm: str, seed: int, setting: str = "recommended") -> str:
    tag = "" if setting == "recommended" else f"__{setting}"
    return f"{env_name}__{algorithm}{tag}__s{seed}"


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
    from benchmarks import ray_grid

    failed = ray_grid.run(jobs, args.out, compute_cell, write_cell, address=args.ray or None,
                          cpus_per_cell=args.cpus_per_cell, is_done=lambda job: os.path.exists(cell_path(args.out, job) + ".json"),
                          summary=summary)
    return len(failed)


# ---- report -------------------------------------------------------------------------------
def load_cells(out):
    d = os.path.join(out, "cells")
    cells = [json.load(open(os.path.join(d, f))) for f in sorted(os.listdir(d)) if f.endswith(".json")]
    if not cells:
        raise SystemExit(f"report: no cells in {d}; run `experiments.py run --out {out}` first")
    for c in cells:
        setting = c.get("setting", "recommended")
        c["method"] = c["algorithm"] if setting == "recommended" else f"{c['algorithm']} ({setting})"
    return cells


_TABLES: dict = {}


def current_table(env_name: str):
    """``(low, high)`` of an env as the installed code has them (a grid env name)."""
    if env_name not in _TABLES:
        import envs

        env, options = env_config(env_name, "mujoco")
        options.pop("backend", None)
        e = envs.make(env, **options)
        _TABLES[env_name] = (np.asarray(e.low, float), np.asarray(e.high, float))
    return _TABLES[env_name]


# The paper's Table 2 (MPHV), per depth: its values sit on the γ = 0.99 ceilings for Envelope and
# PD-MORL, while its MPPN-MORL row exceeds them at d = 5 and 6 (SPEC §7).
PAPER_TABLE2_METHODS = ("MPPN-MORL", "PD-MORL", "Envelope")
PAPER_TABLE2 = {5: (240.990, 219.150, 219.150), 6: (241.422, 213.200, 188.770), 7: (247.534, 250.960, 196.840)}


def gamma_one_factor(cell) -> float:
    """What a raw MP-FTN MPHV at the cell's γ becomes at γ = 1, for the same policies. A policy's
    return is its leaf's fruit times γ^(d−1) (envs/ftn.py, one reward per episode) and the
    reference is 0, so every objective of the front scales by 1/γ^(d−1), no dominance relation
    changes, and each party's HV scales by that to the power of its objective count (3 for every
    MP-FTN party), as MPHV does. A run at γ = 1 is a different draw: its table scales with γ too,
    so it negotiates on the same g up to float32 rounding, which selection ties amplify."""
    gamma = float(cell["config"]["env_options"].get("gamma", 0.99))
    depth = int(cell["config"]["env_options"]["depth"])
    sizes = {len(p) for p in cell["partition"]}
    assert len(sizes) == 1, sizes
    return (1.0 / gamma ** (depth - 1)) ** sizes.pop()


def ftn_gamma_rows(cells, ftn_envs, methods, pick) -> list:
    rows = []
    for e in ftn_envs:
        first = next(c for c in cells if c["env"] == e)
        factor, depth = gamma_one_factor(first), int(first["config"]["env_options"]["depth"])
        paper = [f"{v:.2f}" for v in PAPER_TABLE2.get(depth, (float("nan"),) * len(PAPER_TABLE2_METHODS))]
        true = first["true_front_mphv"]
        for gamma, k in (("0.99", 1.0), ("1", factor)):
            cols = []
            for a in methods:
                v = np.asarray(pick(e, a, "mphv"), float) * k
                cols.append("–" if v.size == 0 else f"{v.mean():.2f} ± {v.std():.2f}")
            rows.append([e, gamma, f"{true * k:.2f}"] + cols + paper)
    return rows


def rescore(cell) -> None:
    """Score the cell's final population again under the env's current normalisation table.

    The scored set is recomputed from the stored objectives (unique valid MP-non-dominated
    members, docs/method.md §6); the consensus keeps the members the run negotiated. When the table has
    not changed since the run, this reproduces the run's own numbers."""
    import jax.numpy as jnp

    from mppn_jax.core import metrics, sorting

    low, high = current_table(cell["env"])
    cell["table_changed"] = not (np.allclose(low, cell.get("low", low)) and np.allclose(high, cell.get("high", high)))
    if not cell["table_changed"]:
        return
    partition = tuple(tuple(p) for p in cell["partition"])
    weights = jnp.asarray(1.0 - np.broadcast_to(np.asarray(cell["config"]["epsilon_init"], float), (len(partition),)),
                          jnp.float32)
    fit = np.asarray(cell["fitness"], float)
    valid = np.asarray(cell["valid"], bool) & np.all(np.isfinite(fit), axis=1)
    g = jnp.asarray(np.where(valid[:, None], (fit - low) / (high - low), 0.0), jnp.float32)
    nd = sorting.mp_nondominated(g, partition, jnp.asarray(valid))
    front = nd & ~sorting.duplicates(g, nd, cell["config"]["duplicate_tol"])
    m = metrics.front_metrics(g, front, partition, weights)
    front_obj = np.asarray(cell["front_objectives"], float).reshape(-1, fit.shape[1])
    cg = jnp.asarray((front_obj[cell.get("consensus_indices", [])] - low) / (high - low), jnp.float32).reshape(-1, fit.shape[1])
    cm = metrics.front_metrics(cg, None, partition, weights)
    cell.update(mphv=float(m["mphv"]), mpsp=float(m["mpsp"]), hv=np.asarray(m["hv"]).tolist(),
                jain=float(metrics.adjusted_jain(m["hv"], cell["config"]["jain_alpha"])),
                front_size=int(jnp.sum(front)), consensus_mphv=float(cm["mphv"]) if len(cg) else 0.0)


def _ms(values, digits=3):
    v = np.asarray([x for x in values if x is not None], float)
    if v.size == 0:
        return "–"
    return f"{v.mean():.{digits}g} ± {v.std():.{digits}g}" if v.size > 1 else f"{v[0]:.{digits}g}"


def _table(title, rows, header):
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_csv(cells, path):
    cols = ["env", "algorithm", "setting", "seed", "preset", "mphv", "mpsp", "jain", "front_size", "consensus_size",
            "consensus_mphv", "front_fraction", "consensus_fraction", "archive_fraction", "env_steps",
            "flops_per_run", "compile_s", "run_s"]
    with open(path + ".tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols + ["hv", "epsilon", "front_max"])
        for c in cells:
            w.writerow([c.get(k) for k in cols] + [json.dumps(c["hv"]), json.dumps(c["epsilon"]),
                                                   json.dumps(c.get("front_max"))])
    os.replace(path + ".tmp", path)


def wilcoxon_rows(cells, envs_, methods, base_method="mppn"):
    from scipy.stats import wilcoxon

    rows = []
    for env in envs_:
        base = {c["seed"]: c for c in cells if c["env"] == env and c["method"] == base_method}
        for alg in methods:
            if alg == base_method:
                continue
            other = {c["seed"]: c for c in cells if c["env"] == env and c["method"] == alg}
            seeds = sorted(set(base) & set(other))
            if not seeds:
                continue
            for metric in ("mphv", "mpsp"):
                a = np.array([base[s][metric] for s in seeds])
                b = np.array([other[s][metric] for s in seeds])
                if len(seeds) < 2 or np.all(a == b):
                    p = "–"
                else:
                    p = f"{wilcoxon(a, b).pvalue:.3g}"
                wins = int(np.sum(a > b)) if metric == "mphv" else int(np.sum(a < b))
                rows.append([env, f"{base_method} vs {alg}", metric, len(seeds), wins, p])
    return rows


def figures(cells, envs_, methods, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for env in envs_:
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.6))
        for alg in methods:
            sel = [c for c in cells if c["env"] == env and c["method"] == alg]
            if not sel:
                continue
            for ax, metric in zip(axes[:2], ("mphv", "consensus_mphv")):
                if metric not in sel[0]["history"]:
                    continue
                h = np.array([c["history"][metric] for c in sel], float)  # (seeds, G)
                g = np.arange(1, h.shape[1] + 1)
                steps = sel[0].get("env_steps")
                # Env steps after generation g: the initial evaluation(s) (two with obs_norm: a
                # calibration rollout first), then N·E·T per generation.
                init_evals = 2 if sel[0]["config"].get("obs_norm") else 1
                x = (g + init_evals) * steps / (h.shape[1] + init_evals) if steps else g
                ax.plot(x, h.mean(0), label=alg)
                ax.fill_between(x, h.mean(0) - h.std(0), h.mean(0) + h.std(0), alpha=0.2)
                ax.set_title(f"{env}: {'MPHV of front' if metric == 'mphv' else 'MPHV of consensus'}")
                ax.set_xlabel("env steps" if steps else "generation")
            eps = np.array(sel[0]["history"].get("epsilon", []), float)
            if alg == "mppn" and eps.size:
                for k in range(eps.shape[1]):
                    axes[2].plot(np.arange(1, len(eps) + 1), eps[:, k], label=f"ε {sel[0]['party_names'][k]}")
        axes[2].set_title(f"{env}: ε (mppn, seed {min(c['seed'] for c in cells if c['env'] == env)})")
        axes[2].set_xlabel("generation")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(os.path.join(out, f"curves_{env}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

        first = [c for c in cells if c["env"] == env]
        parts = first[0]["partition"]
        shown = [a for a in methods if any(c["env"] == env and c["method"] == a for c in cells)]
        fig, axes = plt.subplots(len(shown), len(parts), figsize=(4.2 * len(parts), 3.4 * len(shown)), squeeze=False)
        for i, alg in enumerate(shown):
            sel = sorted((c for c in cells if c["env"] == env and c["method"] == alg), key=lambda c: c["seed"])
            c = sel[0]
            fit, valid = np.array(c["fitness"], float), np.array(c["valid"], bool)
            front = np.array(c["front_objectives"], float).reshape(-1, fit.shape[1])
            cons = front[c.get("consensus_indices", [])]
            for k, p in enumerate(parts):
                ax = axes[i, k]
                x, y = p[0], p[1] if len(p) > 1 else p[0]
                ax.scatter(fit[valid, x], fit[valid, y], s=10, c="0.75", label="population")
                ax.scatter(front[:, x], front[:, y], s=22, c="C0", label="front")
                ax.scatter(cons[:, x], cons[:, y], s=46, facecolors="none", edgecolors="C3", linewidths=1.3,
                           label="consensus")
                ax.set_xlabel(c["objective_names"][x])
                ax.set_ylabel(c["objective_names"][y])
                ax.set_title(f"{alg} (seed {c['seed']}): {c['party_names'][k]}", fontsize=9)
        axes[0, 0].legend(fontsize=7)
        fig.tight_layout()
        paths.append(os.path.join(out, f"fronts_{env}.png"))
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def cmd_report(args) -> None:
    cells = load_cells(args.out)
    for c in cells:
        rescore(c)
    out = os.path.join(args.out, "report")
    os.makedirs(out, exist_ok=True)
    write_csv(cells, os.path.join(out, "cells.csv"))
    envs_ = list(dict.fromkeys(c["env"] for c in cells))
    methods = sorted(dict.fromkeys(c["method"] for c in cells), key=lambda m: (m != "mppn", m))
    pick = lambda env, alg, k: [c.get(k) for c in cells if c["env"] == env and c["method"] == alg]  # noqa: E731
    seeds = sorted({c["seed"] for c in cells})
    presets = sorted({str(c.get("preset")) for c in cells})
    changed = sorted({c["env"] for c in cells if c.get("table_changed")})
    md = [f"# Experiment report: `{args.out}`", "",
          f"Presets {presets}; seeds {seeds}; {len(cells)} cells. Headline MPHV / MPSP score `front`, the unique "
          "valid MP-non-dominated members of the final population (docs/method.md §6–§7), weights 1 − ε_init; "
          "the consensus (front members every party accepts at the final ε) is reported beside it. "
          + (f"Re-scored under the current normalisation tables: {changed}." if changed else ""), ""]

    def best_speed(e, a):
        return [m[names.index("forward_speed")] for m, names in zip(pick(e, a, "front_max"), pick(e, a, "objective_names"))
                if m and "forward_speed" in names]

    long_rows = []
    for e in envs_:
        for a in methods:
            if not pick(e, a, "mphv"):
                continue
            long_rows.append([e, a, len(pick(e, a, "mphv")), _ms(pick(e, a, "mphv")), _ms(pick(e, a, "consensus_mphv")),
                              _ms(best_speed(e, a)), f"{_ms(pick(e, a, 'front_size'))} / {_ms(pick(e, a, 'consensus_size'))}",
                              _ms(pick(e, a, "env_steps"))])
    md.append(_table("Per env and method: MPHV of the front and of the consensus, the front's best forward speed "
                     "(MuJoCo), front / consensus size, env steps", long_rows,
                     ["env", "method", "seeds", "MPHV", "consensus MPHV", "best forward speed", "sizes", "env steps"]))

    def both(e, a):
        return f"{_ms(pick(e, a, 'mphv'))} (consensus {_ms(pick(e, a, 'consensus_mphv'))})"

    md.append(_table("MPHV of the front, consensus MPHV beside it (Table 1 style, mean ± std over seeds)",
                     [[e] + [both(e, a) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("MPSP of the front (lower = more even spacing)",
                     [[e] + [_ms(pick(e, a, "mpsp")) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("Front size / consensus size",
                     [[e] + [f"{_ms(pick(e, a, 'front_size'))} / {_ms(pick(e, a, 'consensus_size'))}" for a in methods]
                      for e in envs_], ["env"] + methods))
    ftn = [e for e in envs_ if any(c["true_front_mphv"] for c in cells if c["env"] == e)]
    if ftn:
        rows = []
        for e in ftn:
            true = next(c["true_front_mphv"] for c in cells if c["env"] == e)
            rows.append([e, f"{true:.2f}"] + [
                f"{_ms(pick(e, a, 'front_fraction'))} (consensus {_ms(pick(e, a, 'consensus_fraction'))}, "
                f"archive {_ms(pick(e, a, 'archive_fraction'))})" for a in methods])
        md.append(_table("MP-FTN: MPHV as a fraction of the true front's (Table 2 style)", rows,
                         ["env", "true-front MPHV"] + methods))
        ftn_methods = [a for a in methods if any(pick(e, a, "mphv") for e in ftn)]
        md.append(_table("MP-FTN in raw units at γ = 0.99 and γ = 1, the paper's Table 2 beside (SPEC §7)",
                         ftn_gamma_rows(cells, ftn, ftn_methods, pick),
                         ["env", "γ", "true front"] + ftn_methods + [f"paper: {m}" for m in PAPER_TABLE2_METHODS]))
    md.append(_table("Adjusted Jain index over the parties' HVs of the front (Table 4 style)",
                     [[e] + [_ms(pick(e, a, "jain")) for a in methods] for e in envs_], ["env"] + methods))
    md.append(_table("FLOPs per run (Table 6 style; XLA cost analysis × generations)",
                     [[e] + [_ms(pick(e, a, "flops_per_run")) for a in methods] for e in envs_], ["env"] + methods))
    if "mppn" in methods and len(methods) > 1:
        md.append(_table("Wilcoxon signed-rank tests, mppn vs each method, paired by seed (Table 7 style; "
                         "wins = seeds where mppn is better: higher MPHV, lower MPSP)",
                         wilcoxon_rows(cells, envs_, methods), ["env", "pair", "metric", "seeds", "mppn wins", "p"]))
    md.append(_table("Wall time per cell (s, compile + run)",
                     [[e] + [_ms(pick(e, a, "wall_s")) for a in methods] for e in envs_], ["env"] + methods))
    paths = figures(cells, envs_, methods, out)
    md += ["## Figures", ""] + [f"![{os.path.basename(p)}]({os.path.basename(p)})" for p in paths]
    text = "\n".join(md) + "\n"
    with open(os.path.join(out, "report.md.tmp"), "w") as fh:
        fh.write(text)
    os.replace(os.path.join(out, "report.md.tmp"), os.path.join(out, "report.md"))
    print(text)


DOC_SECTIONS = ("Per env and method", "MPHV of the front, consensus", "MP-FTN: MPHV as a fraction", "MP-FTN in raw units",
                "Adjusted Jain", "Wilcoxon")


def fill_doc(report: str, doc: str, figures_: list[str]) -> str:
    """``doc`` with the report's headline sections (``DOC_SECTIONS``, in the report's order) between
    its ``<!-- grid tables -->`` / ``<!-- /grid tables -->`` markers and one image link per figure
    name (under ``results/``) between ``<!-- grid figures -->`` / ``<!-- /grid figures -->``.
    Raises ValueError naming a marker the doc lacks."""
    secs = re.split(r"(?m)^(?=### |## )", report)
    blocks = {"grid tables": "".join(s for s in secs if s.startswith("### ") and s[4:].startswith(DOC_SECTIONS))
              .rstrip() + "\n"}
    if figures_:
        blocks["grid figures"] = "".join(f"![{n}](results/{n})\n" for n in figures_)
    for name in blocks:  # every marker is checked before the doc changes
        for marker in (f"<!-- {name} -->", f"<!-- /{name} -->"):
            if marker not in doc:
                raise ValueError(f"--into-docs: the doc has no '{marker}' marker")
    for name, body in blocks.items():
        doc = re.sub(rf"(?s)(<!-- {name} -->\n).*?(<!-- /{name} -->)", lambda m: m[1] + body + m[2], doc)
    return doc


def into_docs(out: str, doc_path: str) -> None:
    """Refresh ``doc_path`` from ``OUT/report``: the tables (``fill_doc``), the figures moved to
    ``results/`` beside the doc (they live once, there) and the report's links pointed at them."""
    report_dir = os.path.join(out, "report")
    with open(os.path.join(report_dir, "report.md")) as fh:
        report = fh.read()
    with open(doc_path) as fh:
        doc = fh.read()
    pngs = sorted(f for f in os.listdir(report_dir) if f.endswith(".png"))
    doc = fill_doc(report, doc, pngs)
    fig_dir = os.path.join(os.path.dirname(os.path.abspath(doc_path)), "results")
    os.makedirs(fig_dir, exist_ok=True)
    for n in pngs:
        os.replace(os.path.join(report_dir, n), os.path.join(fig_dir, n))
    rel = os.path.relpath(fig_dir, report_dir)
    report = re.sub(r"!\[([^\]]+\.png)\]\(([^)/]+\.png)\)", lambda m: f"![{m[1]}]({rel}/{m[2]})", report)
    from mppn_jax.runner.checkpoint import atomic_write_bytes

    for path, text in ((doc_path, doc), (os.path.join(report_dir, "report.md"), report)):
        atomic_write_bytes(path, lambda fh: fh.write(text.encode()))
    print(f"{doc_path}: tables and {len(pngs)} figures refreshed", file=sys.stderr)


def main(argv=None):
    from mppn_jax import algorithms

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run (or resume) the grid")
    run.add_argument("--preset", choices=sorted(PRESETS), default="smoke")
    run.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    # The default grid: every ranking (the MOPPO hybrid runs at its own budget: benchmarks/moppo_table5.py).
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
