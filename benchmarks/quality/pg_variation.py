"""The policy-gradient variation against DE at equal env steps (issue 40; docs/results.md §10):
resumable cells of ``mppn`` + ``pg`` and ``mppn`` + ``de``, each a JSON file.

Each cell runs in chunks of ``--every`` generations (``benchmarks/quality/cell_loop.py``: the package's
own seam, a checkpoint and a point of the anytime curve after every chunk, so a cell stopped at
any point resumes to the same bits).

    python benchmarks/quality/pg_variation.py run --envs mp_halfcheetah mp_hopper mp_swimmer mp_walker \\
        --methods de pg --seeds 0 1 2 --out benchmarks/results/pg
    python benchmarks/quality/pg_variation.py table --out benchmarks/results/pg --into-docs docs/results.md
    python benchmarks/quality/pg_variation.py speed --env mp_halfcheetah --generations 4

``speed`` times one generation of each method in the same process (compile apart), as a ratio.
Cells: ``OUT/cells/<env>__<method>__s<seed>.json`` (the summary, written once, at the end) and
``RUNS/<env>__<method>__s<seed>/`` (the checkpoint and the curve so far; git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

PRESETS = {
    "smoke": {"population_size": 8, "generations": 4, "horizon": 20},
    "sweep": {"population_size": 64, "generations": 50, "horizon": 1000},
    "paper": {"population_size": 64, "generations": 300, "horizon": 1000},
}
# What each method sets on top of the env family's recommendation (``mppn``, the paper's ranking).
METHODS = {
    "de": {},
    "pg": {"variation": "pg"},
    "pg_simplex": {"variation": "pg", "pg_weights": "simplex"},
    "pg_position": {"variation": "pg", "pg_weights": "position"},
}


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def cell_config(env: str, method: str, seed: int, preset: str, extra: dict):
    from mppn_jax import Config

    fields = {"env": env, "algorithm": "mppn", "seed": seed, "progress": False, "checkpoint_every": 0,
              "env_options": {"backend": "mujoco"}, **PRESETS[preset], **METHODS[method], **extra}
    if method == "de":  # the other method's knobs do not apply
        fields = {k: v for k, v in fields.items() if not k.startswith("pg_")}
    return Config(**fields)


def run_cell(env: str, method: str, seed: int, preset: str, out: str, runs: str, every: int, extra: dict) -> dict:
    """One cell to the end (resuming from its last chunk), its summary written to ``OUT/cells``."""
    import jax

    from benchmarks.quality.cell_loop import Cell, finished, write_summary
    from mppn_jax.runner.result import build_result
    from mppn_jax.runner.runfiles import versions

    name = f"{env}__{method}__s{seed}"
    doc = finished(out, name)
    if doc is not None:
        return doc
    config = cell_config(env, method, seed, preset, extra)
    cell = Cell(config, os.path.join(runs, name))
    run, curve, speed = cell.run, cell.curve, cell.speed
    while cell.done < config.generations:
        cell.advance(min(every, config.generations - cell.done))
        print(f"{name}: generation {cell.done}/{config.generations}, mphv {curve['mphv'][-1]:.4f}, best speed "
              f"{curve['best_speed'][-1]:.3f}, {curve['run_s'] / max(cell.done, 1):.2f} s/gen", flush=True)
    state, done = cell.state, cell.done
    hist = cell.hist()
    front = jax.device_get((run.compile_front(state)(state, run.knobs), state))
    timing = {"init_s": curve["init_s"], "compile_s": curve["compile_s"], "run_s": curve["run_s"],
              "generations_run": done, "chunks": len(curve["generation"]), "gens_per_s": done / curve["run_s"]}
    result = build_result(run.config, run.problem, run.static, run.knobs, front[0], front[1], hist, timing, None)
    f = result.final
    hv, chv = np.asarray(f["hv"], float), np.asarray(f["consensus_hv"], float)
    doc = {
        "cell": name, "env": env, "method": method, "seed": seed, "preset": preset, "config": run.config.to_dict(),
        "mphv": float(f["mphv"]), "consensus_mphv": float(f["consensus_mphv"]), "front_size": int(f["front_size"]),
        "consensus_size": int(f["consensus_size"]), "hv": hv.tolist(), "consensus_hv": chv.tolist(),
        "consensus_share": f["consensus_share"],
        "front_best_speed": float(np.max(result.front_objectives[:, speed])) if len(result.front_objectives) else None,
        "env_steps": int(f["env_steps"]), "timing": timing, "s_per_generation": curve["run_s"] / max(done, 1),
        "curve": {k: curve[k] for k in ("generation", "env_steps", "mphv", "best_speed", "wall_s")},
        "pg_history": {k: np.asarray(hist[k]).tolist() for k in ("critic_loss", "critic_target", "buffer_size")
                       if k in hist},
        "versions": versions(),
    }
    return write_summary(out, name, doc)


def rescore(args) -> None:
    """Every finished cell's consensus again, under today's default rule, from its last
    checkpoint (the front is the same: a consensus rule picks from the finished front); adds
    ``consensus_default`` and the front's objectives to the cell's file."""
    import jax

    from mppn_jax import Config, prepare
    from mppn_jax.runner import checkpoint as ckpt
    from mppn_jax.runner.result import build_result

    folder = os.path.join(args.out, "cells")
    for f in sorted(os.listdir(folder)):
        path = os.path.join(folder, f)
        with open(path) as fh:
            doc = json.load(fh)
        state_path = os.path.join(args.runs, doc["cell"], "checkpoint.npz")
        if "consensus_default" in doc or not os.path.exists(state_path):
            continue
        config = Config.from_dict({k: v for k, v in doc["config"].items() if k not in ("consensus_rule", "consensus_size")})
        run = prepare(config)
        state, _, hist, _ = ckpt.load_checkpoint(state_path, run.state_template())
        front = jax.device_get((run.compile_front(state)(state, run.knobs), state))
        timing = {"compile_s": 0.0, "run_s": 1.0, "gens_per_s": None}
        result = build_result(run.config, run.problem, run.static, run.knobs, front[0], front[1], hist, timing, None)
        r = result.final
        doc["consensus_default"] = {"rule": r["consensus_rule"], "size": int(r["consensus_size"]),
                                    "share": r["consensus_share"], "min": r["consensus_share_min"],
                                    "nash": r["consensus_nash"], "mphv": float(r["consensus_mphv"])}
        doc["front_objectives"] = np.asarray(result.front_objectives).tolist()
        assert abs(float(r["mphv"]) - doc["mphv"]) < 1e-6, (doc["cell"], r["mphv"], doc["mphv"])  # the same front
        ckpt.atomic_write_json(path, doc)
        print(doc["cell"], doc["consensus_default"], flush=True)


def speed(args) -> dict:
    """Seconds per generation of each method, in one process, compile apart; pg / de as a ratio."""
    import jax

    from mppn_jax import prepare
    from mppn_jax.runner.runfiles import versions

    out = {"env": args.env, "preset": args.preset, "generations": args.generations, "methods": {}}
    for method in args.methods:
        run = prepare(cell_config(args.env, method, 0, args.preset, dict(args.set or {})))
        key_init, loop_key = run.keys()
        state = jax.block_until_ready(run.compile_init()(key_init, run.knobs, run.epsilon_init))
        state, loop_key = run.place(state, loop_key)
        t0 = time.perf_counter()
        chunk = run.compile_chunk(state, loop_key)
        compile_s = time.perf_counter() - t0
        state, loop_key, _ = chunk(state, loop_key, run.knobs, np.int32(1))  # warm
        jax.block_until_ready(state)
        t0 = time.perf_counter()
        state, loop_key, buf = chunk(state, loop_key, run.knobs, np.int32(args.generations))
        jax.block_until_ready(buf)
        out["methods"][method] = {"compile_s": compile_s, "s_per_generation": (time.perf_counter() - t0) / args.generations}
    if "de" in out["methods"]:
        de = out["methods"]["de"]["s_per_generation"]
        out["ratio_to_de"] = {m: v["s_per_generation"] / de for m, v in out["methods"].items()}
    out["versions"] = versions()
    print(json.dumps(out, indent=1))
    return out


def table(args) -> dict:
    """Every cell's summary, per env and method: mean ± std over seeds, and the Wilcoxon test of
    pg against de paired by seed (``OUT/table.json``, ``OUT/table.md``, ``OUT/curves.png``)."""
    from scipy.stats import wilcoxon

    cells = []
    folder = os.path.join(args.out, "cells")
    for f in sorted(os.listdir(folder)):
        with open(os.path.join(folder, f)) as fh:
            cells.append(json.load(fh))
    rows = {}
    for c in cells:
        rows.setdefault((c["env"], c["method"]), []).append(c)
    doc = {"rows": []}
    lines = ["| env | method | seeds | front MPHV | best forward speed, m/s | consensus share (eff. / safety) | s / gen |",
             "|---|---|---|---|---|---|---|"]
    for (env, method), cs in sorted(rows.items()):
        cs = sorted(cs, key=lambda c: c["seed"])
        mphv = np.array([c["mphv"] for c in cs])
        best = np.array([c["front_best_speed"] for c in cs])
        share = np.array([[s if s is not None else np.nan for s in _share(c)] for c in cs])
        spg = np.array([c["s_per_generation"] for c in cs])
        row = {"env": env, "method": method, "seeds": [c["seed"] for c in cs], "mphv": mphv.tolist(),
               "best_speed": best.tolist(), "share": share.tolist(), "s_per_generation": spg.tolist()}
        base = rows.get((env, "de"))
        if method != "de" and base:
            paired = {c["seed"]: c for c in base}
            common = [c for c in cs if c["seed"] in paired]
            if len(common) >= 2:
                d = [c["mphv"] - paired[c["seed"]]["mphv"] for c in common]
                row["wilcoxon_mphv_p"] = float(wilcoxon(d).pvalue) if any(d) else 1.0
        doc["rows"].append(row)
        lines.append(f"| {env} | {method} | {len(cs)} | {mphv.mean():.3f} ± {mphv.std():.3f} | "
                     f"{best.mean():.2f} ± {best.std():.2f} ({', '.join(f'{b:.2f}' for b in best)}) | "
                     f"{np.nanmean(share[:, 0]):.2f} / {np.nanmean(share[:, 1:]):.2f} | {spg.mean():.2f} |")
    from mppn_jax.runner.checkpoint import atomic_write_json

    atomic_write_json(os.path.join(args.out, "table.json"), doc)
    with open(os.path.join(args.out, "table.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    _curves(cells, os.path.join(args.out, "curves.png"))
    print("\n".join(lines))
    return doc


def _share(cell) -> list:
    """The cell's consensus shares under today's default rule where ``rescore`` added them, else
    as the run reported them."""
    return cell["consensus_default"]["share"] if "consensus_default" in cell else cell["consensus_share"]


def _curves(cells, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({c["env"] for c in cells})
    fig, axes = plt.subplots(2, len(envs), figsize=(4 * len(envs), 6), squeeze=False)
    for j, env in enumerate(envs):
        for c in (c for c in cells if c["env"] == env):
            style = {"color": {"de": "C0", "pg": "C1", "pg_simplex": "C2", "pg_position": "C3"}.get(c["method"], "C4"),
                     "alpha": 0.8, "lw": 1}
            for i, key in enumerate(("mphv", "best_speed")):
                axes[i, j].plot(c["curve"]["env_steps"], c["curve"][key], label=c["method"] if c["seed"] == 0 else None,
                                **style)
        axes[0, j].set_title(env)
        for i, label in enumerate(("front MPHV", "best forward speed (m/s)")):
            axes[i, j].set_xscale("log")
            axes[i, j].set_ylabel(label)
            axes[1, j].set_xlabel("env steps")
        axes[0, j].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) every cell")
    r.add_argument("--envs", nargs="+", default=["mp_halfcheetah", "mp_hopper", "mp_swimmer", "mp_walker"])
    r.add_argument("--methods", nargs="+", default=["de", "pg"], choices=sorted(METHODS))
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    r.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    r.add_argument("--every", type=int, default=10, help="generations per chunk (a point of the curve, a checkpoint)")
    r.add_argument("--set", nargs="*", type=lambda t: (t.split("=", 1)[0], _value(t.split("=", 1)[1])),
                   help="extra Config fields, KEY=VALUE")
    r.add_argument("--out", default="benchmarks/results/pg")
    r.add_argument("--runs", default="runs/pg", help="the cells' checkpoints (git-ignored)")
    s = sub.add_parser("speed", help="seconds per generation of each method, in one process")
    s.add_argument("--env", default="mp_halfcheetah")
    s.add_argument("--methods", nargs="+", default=["de", "pg"], choices=sorted(METHODS))
    s.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    s.add_argument("--generations", type=int, default=4)
    s.add_argument("--set", nargs="*", type=lambda t: (t.split("=", 1)[0], _value(t.split("=", 1)[1])))
    t = sub.add_parser("table", help="the table and curves of the finished cells")
    t.add_argument("--out", default="benchmarks/results/pg")
    c = sub.add_parser("rescore", help="each finished cell's consensus under today's default rule (from its checkpoint)")
    c.add_argument("--out", default="benchmarks/results/pg")
    c.add_argument("--runs", default="runs/pg")
    args = ap.parse_args(argv)
    if args.command == "speed":
        speed(args)
        return 0
    if args.command == "table":
        table(args)
        return 0
    if args.command == "rescore":
        rescore(args)
        return 0
    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    for env in args.envs:
        for seed in args.seeds:
            for method in args.methods:
                doc = run_cell(env, method, seed, args.preset, args.out, args.runs, args.every, dict(args.set or {}))
                print(json.dumps({k: doc[k] for k in ("cell", "mphv", "front_best_speed", "consensus_share",
                                                      "s_per_generation")}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
