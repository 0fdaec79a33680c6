"""Table 5 (paper App. D.5): ``mppn`` against the MOPPO hybrid ``mppn_moppo`` at equal total env
steps, on MP-HalfCheetah and MP-Hopper (``mujoco`` backend), paired by seed. Prints JSON.

    python benchmarks/quality/moppo_table5.py --out benchmarks/results/moppo_table5
    python benchmarks/quality/moppo_table5.py --out /tmp/t5 --envs mp_hopper --seeds 0 1 \\
        --population-size 8 --generations 3 --horizon 20 \\
        --moppo-json '{"moppo_members": 2, "ppo_envs": 1, "ppo_horizon": 10, "ppo_iterations": 1,
                       "ppo_epochs": 1, "ppo_minibatches": 1}'          # a tiny check of the script

**Equal-budget rule.** ``mppn`` runs ``--generations`` G. Its env steps are all evaluations:
``B = (G + I)·N·E·T``, with I = 2 initial evaluations of the population when observation
normalisation is on (a calibration rollout, then the evaluation) and 1 without. The hybrid
spends ``N·E·T`` evaluation steps plus P PPO steps per generation (P =
``moppo_members × ppo_iterations × ppo_envs × ppo_horizon``, docs/method.md §10), so it runs
fewer generations: the largest G' with ``(G' + I)·N·E·T + G'·P ≤ B``. Its total is then at
most B and short of it by less than one of its generations; both totals are in the output
(``env_steps``, split into ``de_env_steps`` and ``ppo_env_steps``), with their ratio. Every
other setting is the same for both (the grid's: ``benchmarks/quality/experiments.py``'s env options,
with the ``solver_preset`` pinned to ``"fast"`` as in the committed grid, each env family's
defaults, ε_init = 0.5).

Reported per env and algorithm (mean, std and per seed): MPHV and MPSP of ``front`` (the
population's unique MP-non-dominated members, docs/method.md §6 — the headline for every
algorithm alike), the best forward speed on ``front`` (episode mean, m/s), front size, the
consensus' MPHV; and per env the Wilcoxon signed-rank test of ``mppn`` against ``mppn_moppo``
paired by seed (scipy, two-sided) for each of MPHV, MPSP and best speed. With 3 seeds the
smallest two-sided p the exact test can give is 0.25: three seeds can show a direction, never
significance at 0.05. Beside them: the paper's Table 5 values (MPHV 2.458 on MP-HalfCheetah,
1.499 on MP-Hopper; MPSP 0.0003 and 4.5782), in the paper's own units, which it does not
define (this project's MPHV is in normalised units, docs/envs.md).

Each run is written to ``OUT/cells/<env>__<algorithm>__s<seed>.json`` when it finishes and
skipped when that file exists, so an interrupted table resumes; the summary goes to
``OUT/table5.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from mppn_jax import Config, evolve  # noqa: E402
from mppn_jax.runner.checkpoint import atomic_write_json, emit_json  # noqa: E402

ENVS = ("mp_halfcheetah", "mp_hopper")
ALGORITHMS = ("mppn", "mppn_moppo")
PAPER_TABLE5 = {"mp_halfcheetah": {"mphv": 2.458, "mpsp": 0.0003}, "mp_hopper": {"mphv": 1.499, "mpsp": 4.5782}}


def base_config(env_name: str, seed: int, args) -> Config:
    """The settings both algorithms share (the grid's env options and defaults)."""
    from benchmarks.quality.experiments import env_config

    env, options = env_config(env_name, args.backend)
    return Config(env=env, env_options=options, algorithm="mppn", seed=seed, population_size=args.population_size,
                  generations=args.generations, horizon=args.horizon, progress=False)


def budget(config: Config) -> dict:
    """The run's env steps per evaluation of the population, initial evaluations and PPO steps
    per generation, from the resolved config (the same resolution ``evolve`` makes)."""
    from mppn_jax import prepare

    run = prepare(config)
    config, problem, static = run.config, run.problem, run.static
    per_eval = config.population_size * config.episodes_per_member * int(problem.horizon)
    ppo = 0 if static.moppo is None else static.moppo.ppo.steps_per_call
    return {"per_evaluation": per_eval, "initial_evaluations": 2 if config.obs_norm else 1, "ppo_per_generation": ppo}


def equal_budget_generations(mppn_generations: int, plain: dict, hybrid: dict) -> int:
    """The largest G' whose hybrid run takes no more env steps than ``mppn`` at G (docstring)."""
    total = (mppn_generations + plain["initial_evaluations"]) * plain["per_evaluation"]
    spare = total - hybrid["initial_evaluations"] * hybrid["per_evaluation"]
    return max(1, spare // (hybrid["per_evaluation"] + hybrid["ppo_per_generation"]))


def run_one(config: Config, env_name: str) -> dict:
    t0 = time.perf_counter()
    r = evolve(config)
    f = r.final
    names = list(r.problem.objective_names)
    fwd = names.index("forward_speed")
    front = np.asarray(r.front_objectives)
    return {
        "env": env_name, "algorithm": config.algorithm, "seed": config.seed, "generations": config.generations,
        "config": r.config.to_dict(),
        "mphv": float(f["mphv"]), "mpsp": float(f["mpsp"]), "hv": np.asarray(f["hv"]).tolist(),
        "best_forward_speed": float(front[:, fwd].max()) if len(front) else None,
        "front_size": int(f["front_size"]), "consensus_size": int(f["consensus_size"]),
        "consensus_mphv": float(f["consensus_mphv"]),
        "env_steps": f["env_steps"], "de_env_steps": f["de_env_steps"], "ppo_env_steps": f["ppo_env_steps"],
        "history": {k: np.asarray(r.history[k]).tolist() for k in ("mphv", "mpsp", "ppo_env_steps",
                                                                  "moppo_refined_survivors") if k in r.history},
        "wall_s": time.perf_counter() - t0,
    }


def _stats(values):
    v = np.asarray([x for x in values if x is not None], float)
    return {"mean": float(v.mean()) if v.size else None, "std": float(v.std()) if v.size else None,
            "per_seed": [None if x is None else float(x) for x in values]}


def wilcoxon(a, b) -> dict:
    from scipy.stats import wilcoxon as test

    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or np.all(a == b):
        return {"statistic": None, "p": None, "n": int(len(a))}
    res = test(a, b)
    return {"statistic": float(res.statistic), "p": float(res.pvalue), "n": int(len(a)),
            "mppn_moppo_higher": int(np.sum(b > a))}


def summarise(cells: list, envs_, seeds) -> dict:
    out = {"equal_budget_rule": __doc__.split("**Equal-budget rule.**")[1].split("\n\n")[0].strip(),
           "paper_table5": PAPER_TABLE5, "envs": {}}
    for env in envs_:
        by = {a: {c["seed"]: c for c in cells if c["env"] == env and c["algorithm"] == a} for a in ALGORITHMS}
        common = [s for s in seeds if all(s in by[a] for a in ALGORITHMS)]
        row = {}
        for a in ALGORITHMS:
            cs = [by[a][s] for s in common]
            row[a] = {k: _stats([c[k] for c in cs]) for k in ("mphv", "mpsp", "best_forward_speed", "front_size",
                                                               "consensus_mphv")}
            row[a].update(generations=[c["generations"] for c in cs], env_steps=[c["env_steps"] for c in cs],
                          de_env_steps=[c["de_env_steps"] for c in cs], ppo_env_steps=[c["ppo_env_steps"] for c in cs])
        row["seeds"] = common
        row["budget_ratio_moppo_to_mppn"] = [by["mppn_moppo"][s]["env_steps"] / by["mppn"][s]["env_steps"] for s in common]
        row["wilcoxon_mppn_vs_mppn_moppo"] = {
            k: wilcoxon([by["mppn"][s][k] for s in common], [by["mppn_moppo"][s][k] for s in common])
            for k in ("mphv", "mpsp", "best_forward_speed")}
        out["envs"][env] = row
    return out


NAMES = {"mp_halfcheetah": "MP-HalfCheetah", "mp_hopper": "MP-Hopper"}


def markdown(table: dict) -> str:
    """docs/results.md §6's two tables (per env and method; per seed with the Wilcoxon tests) and
    the budget ratios, from a ``table5.json`` document."""

    def ms(d, f="{:.3f}"):
        return "–" if d["mean"] is None else (f + " ± " + f).format(d["mean"], d["std"])

    lines = ["| env | method | seeds | G | env steps (DE + PPO) | MPHV | MPSP | best forward speed (m/s) | front size | "
             "consensus MPHV | paper's Table 5 (MPHV, MPSP) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for env, row in table["envs"].items():
        for a in ("mppn", "mppn_moppo"):
            r, n = row[a], len(row["seeds"])
            steps = (f"{r['env_steps'][0] / 1e6:.2f} M ({r['de_env_steps'][0] / 1e6:.2f} + "
                     f"{r['ppo_env_steps'][0] / 1e6:.2f})") if n else "–"
            paper = "" if a == "mppn" else f"{table['paper_table5'][env]['mphv']}, {table['paper_table5'][env]['mpsp']}"
            lines.append(f"| {NAMES.get(env, env)} | `{a}` | {n} | {r['generations'][0] if n else '–'} | {steps} | "
                         f"{ms(r['mphv'])} | {ms(r['mpsp'], '{:.4f}')} | {ms(r['best_forward_speed'], '{:.2f}')} | "
                         f"{ms(r['front_size'], '{:.1f}')} | {ms(r['consensus_mphv'])} | {paper} |")
    lines += ["", "| env | metric | per seed, `mppn` | per seed, `mppn_moppo` | `mppn_moppo` better on | "
              "Wilcoxon p (two-sided) |", "|---|---|---|---|---|---|"]
    for env, row in table["envs"].items():
        for k, better in (("mphv", 1), ("mpsp", -1), ("best_forward_speed", 1)):
            a, b = row["mppn"][k]["per_seed"], row["mppn_moppo"][k]["per_seed"]
            w = row["wilcoxon_mppn_vs_mppn_moppo"][k]
            wins = sum((y - x) * better > 0 for x, y in zip(a, b))
            f = "{:.4f}" if k == "mpsp" else "{:.3f}"
            p = "–" if w["p"] is None else f"{w['p']:.3g}"
            lines.append(f"| {NAMES.get(env, env)} | {k} | {', '.join(f.format(x) for x in a)} | "
                         f"{', '.join(f.format(x) for x in b)} | {wins} of {len(a)} | {p} |")
    ratios = {e: [round(x, 4) for x in r["budget_ratio_moppo_to_mppn"]] for e, r in table["envs"].items()}
    return "\n".join(lines + ["", f"budget ratio (hybrid / mppn env steps): {ratios}"]) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for the cells and table5.json")
    ap.add_argument("--envs", nargs="+", default=list(ENVS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--backend", choices=("mujoco", "mjx"), default="mujoco")
    ap.add_argument("--population-size", type=int, default=64)
    ap.add_argument("--generations", type=int, default=300, help="mppn's G; the hybrid's follows from the budget")
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--moppo-json", default="{}", help="Config fields of the hybrid (moppo_*, ppo_*), as JSON")
    ap.add_argument("--markdown", action="store_true",
                    help="print docs/results.md §6's tables from OUT/table5.json and stop (runs nothing)")
    args = ap.parse_args(argv)
    if args.markdown:
        path = os.path.join(args.out, "table5.json")
        if not os.path.exists(path):
            ap.error(f"--markdown: no {path}; run the table first")
        with open(path) as fh:
            print(markdown(json.load(fh)), end="")
        return 0
    hybrid_fields = json.loads(args.moppo_json)
    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    cells = []
    for env_name in args.envs:
        for seed in args.seeds:
            plain = base_config(env_name, seed, args)
            hybrid = plain.replace(algorithm="mppn_moppo", **hybrid_fields)
            g = equal_budget_generations(args.generations, budget(plain), budget(hybrid))
            for config in (plain, hybrid.replace(generations=int(g))):
                path = os.path.join(args.out, "cells", f"{env_name}__{config.algorithm}__s{seed}.json")
                if os.path.exists(path):
                    cells.append(json.load(open(path)))
                    continue
                cell = run_one(config, env_name)
                atomic_write_json(path, cell)
                print(json.dumps({k: cell[k] for k in ("env", "algorithm", "seed", "generations", "env_steps", "mphv",
                                                       "mpsp", "best_forward_speed", "wall_s")}), flush=True)
                cells.append(cell)
    emit_json(summarise(cells, args.envs, args.seeds), os.path.join(args.out, "table5.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
