"""Anytime curves and matched-budget values of evolution and gradient MORL (issue 42;
docs/results.md §12): ``mppn`` (DE), ``mppn`` + ``pg``, ``nsga2`` and ``ls_ppo`` on the same env,
backend and budget (the paper's 19.3 M env steps), each cell resumable.

Each cell runs through the package's own seam (``prepare(config)``: what ``evolve`` runs) in
chunks, recording its in-run curve (front MPHV and the population's best forward speed against
env steps and wall seconds) and a checkpoint after every chunk. At each matched budget (48 k,
200 k, 1 M, 3.2 M, 19.3 M env steps) the population the run had at the last generation within
the budget is **re-scored by one evaluator** for every method: re-evaluated on 5 fresh episodes
(``peers/score.py``'s key), then its unique valid MP front, MPHV (weights 0.5, as the peers
table), the front's best forward speed and the default rule's consensus (``maximin``, at most
τ = N / 2 members, reference the ideal of the re-evaluated set) with each party's share. A method
whose initial population alone costs more than a budget has no value there (a blank).

    python benchmarks/quality/anytime.py run --envs mp_halfcheetah mp_hopper --methods mppn mppn_pg nsga2 ls_ppo \\
        --seeds 0 1 2 --out benchmarks/results/anytime --runs runs/anytime
    python benchmarks/quality/anytime.py table --out benchmarks/results/anytime   # table.md, table.json, curves.png (anytime_table.py)

Cells: ``OUT/cells/<env>__<method>__s<seed>.json`` (written once, at the end) and
``RUNS/<cell>/`` (checkpoint, curve and scores so far, and each budget's population; git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

BUDGETS = (48_000, 200_000, 1_000_000, 3_200_000, 19_328_000)  # the last: N 64, G 300, T 1000 (+ 2 N T)
BASE = {"population_size": 64, "horizon": 1000}
# Each method on top of the env family's recommendation. ls_ppo: 16 learners, each 8 rounds of
# 4 x 128 steps a generation (4 096 PPO steps beside its 1 000-step evaluation).
METHODS = {
    "mppn": {"algorithm": "mppn"},
    "mppn_pg": {"algorithm": "mppn", "variation": "pg"},
    "nsga2": {"algorithm": "nsga2"},
    "ls_ppo": {"algorithm": "ls_ppo", "population_size": 16, "ppo_iterations": 8, "ppo_envs": 4, "ppo_horizon": 128,
               "ppo_epochs": 4, "ppo_minibatches": 4},
}
EVERY = 10  # generations per chunk between budgets (a point of the curve, a checkpoint)


def cell_config(env: str, method: str, seed: int):
    """The cell's config, its generations the most that fit the paper's budget (``BUDGETS[-1]``)."""
    from mppn_jax import Config, prepare
    from mppn_jax.runner.result import env_steps

    c = Config(**{"env": env, "seed": seed, "progress": False, "checkpoint_every": 0, "generations": 1,
                  "env_options": {"backend": "mujoco"}, **BASE, **METHODS[method]})
    run = prepare(c)
    start, after_one = (env_steps(run.config, run.static, run.problem.horizon, g)["env_steps"] for g in (0, 1))
    return run.config.replace(generations=(BUDGETS[-1] - start) // (after_one - start))


def rescore(run, population, norm, seed: int) -> dict:
    """The population re-evaluated on fresh episodes and scored (module docstring)."""
    from benchmarks.peers import score

    arrays = {"params": np.asarray(population)}
    if norm is not None:
        arrays["obs_mean"], arrays["obs_std"] = np.asarray(norm.mean), np.asarray(norm.std)
    fit = score.evaluate_front({"config": run.config.to_dict()}, arrays, score.evaluation_key(seed))
    p = run.problem
    return score_set(fit, p.partition, p.low, p.high, list(p.objective_names).index("forward_speed"))


def score_set(fit, partition, low, high, speed: int) -> dict:
    """Scores of a re-evaluated set's objectives ``(n, M)`` (raw units; non-finite rows invalid):
    the unique valid MP front's MPHV (weights 0.5, ``peers/score.py``), its best forward speed,
    and the ``maximin`` consensus of at most ``n / 2`` members (reference: the set's ideal)
    with each party's share."""
    import jax
    import jax.numpy as jnp

    from benchmarks.peers import score
    from mppn_jax.core import consensus

    fit = np.asarray(fit, np.float64)
    partition = tuple(tuple(int(i) for i in q) for q in partition)
    s = score.score(fit, partition, low, high, None, 0.5)
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    valid = np.all(np.isfinite(fit), axis=1)
    g = np.where(valid[:, None], (fit - low) / (high - low), 0.0).astype(np.float32)
    front = np.zeros(len(fit), bool)
    front[s["front_indices"]] = True
    ref = g[valid].max(axis=0) if valid.any() else np.zeros(g.shape[1], np.float32)
    slacks = consensus.slack(jnp.asarray(g), jnp.asarray(ref), partition)
    cap = max(1, round(len(fit) / 2))
    mask = np.asarray(jax.jit(consensus.bargain, static_argnums=(0, 4))(
        "maximin", jnp.asarray(g), jnp.asarray(front), slacks, partition, jnp.int32(cap)))
    share = np.asarray(consensus.shares(jnp.asarray(g), jnp.asarray(mask), jnp.asarray(front), partition))
    return {"mphv": s["mphv"], "hv": s["hv"], "front_size": s["front_size"],
            "best_speed": float(np.max(fit[front, speed])) if front.any() else None,
            "consensus_size": int(mask.sum()), "consensus_share": share.tolist(), "consensus_share_min": float(share.min())}


def run_cell(env: str, method: str, seed: int, out: str, runs: str) -> dict:
    """One cell to the end (resuming from its last chunk), each budget's population re-scored."""
    import jax

    from benchmarks.quality.cell_loop import Cell, finished, write_summary
    from mppn_jax.runner.runfiles import versions

    name = f"{env}__{method}__s{seed}"
    doc = finished(out, name)
    if doc is not None:
        return doc
    config = cell_config(env, method, seed)
    cell = Cell(config, os.path.join(runs, name))
    curve, last = cell.curve, config.generations
    if not cell.resumed:  # the initial population is the curve's first point
        curve.update({"generation": [0], "env_steps": [cell.env_steps(0)], "mphv": [None], "best_speed": [None],
                      "wall_s": [curve["init_s"]], "budgets": {}})
    # The generation each budget is scored at: the last within it (None: even the start is over it).
    at = {b: max((g for g in range(last + 1) if cell.env_steps(g) <= b), default=None) for b in BUDGETS}
    stops = sorted({g for g in at.values() if g is not None} | set(range(EVERY, last, EVERY)) | {last})
    while True:
        for b, g in at.items():  # the budgets this generation scores (resumed runs skip the scored ones)
            if g == cell.done and str(b) not in curve["budgets"]:
                state = cell.state
                norm = None if state.norm is None else jax.device_get(state.norm)
                scores = rescore(cell.run, jax.device_get(state.population), norm, seed)
                curve["budgets"][str(b)] = {"generation": g, "env_steps": cell.env_steps(g), **scores,
                                            "wall_s": cell.wall()}
                print(f"{name}: budget {b}: generation {g}, mphv {scores['mphv']:.4f}, best speed "
                      f"{scores['best_speed']}, shares {np.round(scores['consensus_share'], 3).tolist()}", flush=True)
                cell.save_curve()
        if cell.done >= last:
            break
        cell.advance(min(g for g in stops if g > cell.done) - cell.done)
        print(f"{name}: generation {cell.done}/{last}, {curve['env_steps'][-1]} steps, mphv {curve['mphv'][-1]:.4f}, "
              f"best speed {curve['best_speed'][-1]:.3f}, {curve['run_s'] / max(cell.done, 1):.2f} s/gen", flush=True)
    doc = {"cell": name, "env": env, "method": method, "seed": seed, "config": config.to_dict(),
           "curve": curve, "budgets": curve["budgets"], "versions": versions()}
    return write_summary(out, name, doc)


PEER_BUDGETS = {"capql": (48_000, 200_000), "pgmorl": (48_000, 200_000, 1_000_000)}


def run_peer(env: str, peer: str, seed: int, out: str, runs: str, budgets) -> dict:
    """A morl-baselines peer (the ``[peers]`` extra) trained once to its last budget, its policy
    set at each budget it passes re-evaluated and scored like every other cell's populations;
    the cell's JSON has the engine cells' fields (``curve``: the re-scored points)."""
    from benchmarks.peers import morl, policy_set, score
    from benchmarks.peers.run import HORIZON, problem_of
    from mppn_jax.runner import checkpoint as ckpt
    from mppn_jax.runner.runfiles import versions

    name = f"{env}__{peer}__s{seed}"
    path = os.path.join(out, "cells", name + ".json")
    if os.path.exists(path):
        with open(path) as fh:
            return json.load(fh)
    env_id, options, partition, low, high, names, _ = problem_of(env)
    speed = list(names).index("forward_speed")
    points = []
    folder = os.path.join(runs, name)
    os.makedirs(folder, exist_ok=True)

    def snapshot(steps, meta, params, weights, train_s):
        policy_set.save(os.path.join(folder, f"set_{steps}.npz"), meta, params, weights)
        fit = policy_set.evaluate(meta, params, score.evaluation_key(seed), score.EPISODES)
        points.append({"env_steps": int(steps), "wall_s": float(train_s), **score_set(fit, partition, low, high, speed)})
        ckpt.atomic_write_json(os.path.join(folder, "points.json"), points)
        print(f"{name}: {steps} steps, mphv {points[-1]['mphv']:.4f}, best speed {points[-1]['best_speed']}, "
              f"{train_s:.0f} s", flush=True)

    trained = morl.train_staged(peer, env_id, options, HORIZON, budgets, seed, partition, snapshot)
    return peer_cell(out, env, peer, seed, points, trained, {"peer": peer, "budgets": list(budgets)}, versions())


def peer_cell(out: str, env: str, peer: str, seed: int, points, trained: dict, config: dict, versions: dict) -> dict:
    """A peer's cell from its re-scored ``points`` (one per snapshot): the curve, and at each
    budget the run trained to its last point within it; written to ``OUT/cells``."""
    from mppn_jax.runner import checkpoint as ckpt

    at = {}
    for b in BUDGETS:
        within = [p for p in points if p["env_steps"] <= b]
        if within and trained["env_steps"] >= b:  # a budget the run trained to
            at[str(b)] = {**within[-1], "generation": None}
    curve = {"generation": [None] + [None] * len(points), "env_steps": [0] + [p["env_steps"] for p in points],
             "mphv": [None] + [p["mphv"] for p in points], "best_speed": [None] + [p["best_speed"] for p in points],
             "wall_s": [0.0] + [p["wall_s"] for p in points], "rescored": True, "budgets": at}
    name = f"{env}__{peer}__s{seed}"
    doc = {"cell": name, "env": env, "method": peer, "seed": seed, "config": config, "curve": curve, "budgets": at,
           "trained": trained, "versions": versions}
    ckpt.atomic_write_json(os.path.join(out, "cells", name + ".json"), doc)
    return doc


def import_peer(record_path: str, out: str) -> dict:
    """A §9 peer cell (``benchmarks/peers/run.py``: one policy set trained to 48 k steps and
    re-evaluated with ``score.evaluation_key(seed)``, ``score.EPISODES``: what ``run_peer`` does
    at each budget) as this grid's cell, scored like every other: its one budget is 48 k."""
    with open(record_path) as fh:
        rec = json.load(fh)
    speed = list(rec["objective_names"]).index("forward_speed")
    point = {"env_steps": int(rec["env_steps"]), "wall_s": float(rec["train_s"]),
             **score_set(rec["fitness"], rec["partition"], rec["low"], rec["high"], speed)}
    trained = {"env_steps": rec["env_steps"], "train_s": rec["train_s"]}
    config = {"peer": rec["algorithm"], "budgets": [point["env_steps"]], "from": record_path}
    return peer_cell(out, rec["env"], rec["algorithm"], rec["seed"], [point], trained, config, rec["versions"])


def main(argv=None) -> int:
    global BUDGETS  # --smoke shrinks them
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--envs", nargs="+", default=["mp_halfcheetah", "mp_hopper"])
    r.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    r.add_argument("--out", default="benchmarks/results/anytime")
    r.add_argument("--runs", default="runs/anytime")
    r.add_argument("--smoke", action="store_true", help="tiny shapes and budgets (N 8, T 50; a check of the script)")
    q = sub.add_parser("peer", help="a morl-baselines peer with its budget snapshots (the [peers] extra)")
    q.add_argument("--peer", required=True, choices=sorted(PEER_BUDGETS))
    q.add_argument("--envs", nargs="+", default=["mp_halfcheetah"])
    q.add_argument("--seeds", nargs="+", type=int, default=[0])
    q.add_argument("--budgets", nargs="+", type=int, default=None, help="default: CAPQL 48 k, 200 k; PGMORL up to 1 M")
    q.add_argument("--out", default="benchmarks/results/anytime")
    q.add_argument("--runs", default="runs/anytime")
    i = sub.add_parser("import-peers", help="the peers table's 48 k cells (docs/results.md §9) as this grid's")
    i.add_argument("records", nargs="+", help="benchmarks/results/peers/cells/<env>__<peer>__s<seed>.json files")
    i.add_argument("--out", default="benchmarks/results/anytime")
    t = sub.add_parser("table")
    t.add_argument("--out", default="benchmarks/results/anytime")
    args = p.parse_args(argv)
    if args.cmd == "table":
        from benchmarks.quality.anytime_table import table

        return table(args, BUDGETS, list(METHODS) + list(PEER_BUDGETS))
    import mppn_jax  # noqa: F401  (JAX's CPU devices before any array)

    if args.cmd == "import-peers":
        for path in args.records:
            doc = import_peer(path, args.out)
            print(json.dumps({"cell": doc["cell"], **{b: v["mphv"] for b, v in doc["budgets"].items()}}), flush=True)
        return 0

    if args.cmd == "peer":
        os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
        for env in args.envs:
            for seed in args.seeds:
                doc = run_peer(env, args.peer, seed, args.out, args.runs, args.budgets or PEER_BUDGETS[args.peer])
                print(json.dumps({"cell": doc["cell"], **{b: v["mphv"] for b, v in doc["budgets"].items()}}), flush=True)
        return 0
    if args.smoke:
        BUDGETS = (1_000, 3_000, 10_000)
        BASE.update(population_size=8, horizon=50)
        METHODS["ls_ppo"].update(population_size=4, ppo_iterations=1, ppo_horizon=25, ppo_envs=2, ppo_minibatches=2)

    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    for env in args.envs:
        for seed in args.seeds:
            for method in args.methods:
                doc = run_cell(env, method, seed, args.out, args.runs)
                print(json.dumps({"cell": doc["cell"], **{b: doc["budgets"].get(str(b), {}).get("mphv") for b in BUDGETS}}),
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
