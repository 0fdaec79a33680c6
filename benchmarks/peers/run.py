"""The paper's Table 1 with real MORL peers at equal env steps, scored by one evaluator (issue 31).

Three stages, each resumable per cell (a finished cell's JSON is skipped), all writing into OUT:

    # mppn, nsga2 and cnsga2 at the peers' budget (benchmarks/quality/experiments.py, preset "peers": N = 16,
    # G = 1, T = 1000, obs_norm: 48 000 env steps), OUT/cells/<env>__<algorithm>__s<seed>.json + .npz
    python benchmarks/peers/run.py engines --envs mp_halfcheetah mp_hopper --seeds 0 1 2 --out OUT
    # a morl-baselines peer (the [peers] extra) for the same env steps, its final policies as a
    # peer policy set (OUT/cells/<env>__<peer>__s<seed>.npz) and its re-evaluation (.json)
    python benchmarks/peers/run.py train --peer capql --envs mp_halfcheetah mp_hopper --seeds 0 1 2 --out OUT
    # every method's final set re-evaluated with the same key, 5 episodes of T = 1000, scored the
    # same way, the consensus at the mppn cell's final ε; OUT/table.json, OUT/table.md
    python benchmarks/peers/run.py table --out OUT [--into-docs docs/results.md]

A peer's JSON record has the fields of an ``experiments.py`` cell that apply to it (env,
algorithm, seed, config, objective names, partition, table, scores, fitness, valid, front
objectives, env steps, wall time, versions); ``score.py`` says how a set is evaluated and scored.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import mppn_jax  # noqa: E402,F401  (JAX's CPU devices before any array)
from benchmarks.quality import experiments  # noqa: E402
from benchmarks.peers import policy_set, score  # noqa: E402
from mppn_jax.runner.checkpoint import atomic_write_json  # noqa: E402
from mppn_jax.runner.runfiles import versions  # noqa: E402

from benchmarks.peers.cells import (  # noqa: E402,F401 (the cells' shared names, read here and by anytime.py)
    DEFAULT_ENVS, ENGINES, GENERATIONS, HORIZON, POPULATION, STEPS, cell_base, mppn_epsilon, problem_of, scored)


def cmd_engines(args) -> int:
    argv = ["run", "--preset", "peers", "--envs", *args.envs, "--algorithms", *args.algorithms,
            "--seeds", *map(str, args.seeds), "--backend", "mujoco", "--out", args.out]
    return experiments.main(argv)


def peer_record(env_name, peer, seed, trained, fitness, weights_cfg) -> dict:
    env, options, partition, low, high, names, parties = problem_of(env_name)
    return {
        "env": env_name, "algorithm": peer, "seed": seed, "setting": "recommended", "preset": "peers",
        "config": {"peer": peer, "env": env, "env_options": options, "horizon": HORIZON, "seed": seed,
                   "train_env_steps": trained["env_steps"], **weights_cfg,
                   **{k: v for k, v in trained["meta"].items() if k in ("trained_objectives", "pgmorl")}},
        "objective_names": names, "party_names": parties, "partition": [list(p) for p in partition],
        "low": low.tolist(), "high": high.tolist(),
        "fitness": np.asarray(fitness, float).tolist(), "valid": np.all(np.isfinite(fitness), axis=1).tolist(),
        "env_steps": trained["env_steps"], "train_s": trained["train_s"], "versions": versions(),
    }


def cmd_train(args) -> int:
    from benchmarks.peers import morl

    os.makedirs(os.path.join(args.out, "cells"), exist_ok=True)
    for env_name in args.envs:
        env, options, partition, *_ = problem_of(env_name)
        for seed in args.seeds:
            base = cell_base(args.out, env_name, args.peer, seed)
            if os.path.exists(base + ".json"):
                print(f"skip {base}.json (done)", flush=True)
                continue
            t0 = time.perf_counter()
            trained = morl.train(args.peer, env, options, HORIZON, args.steps, seed, partition,
                                 num_weights=args.num_weights)
            policy_set.save(base + ".npz", trained["meta"], trained["params"], trained["weights"])
            fitness = policy_set.evaluate(trained["meta"], trained["params"], score.evaluation_key(seed), score.EPISODES)
            record = peer_record(env_name, args.peer, seed, trained, fitness,
                                 {"num_weights": args.num_weights} if args.peer == "capql" else {})
            record = scored(record, mppn_epsilon(args.out, env_name, seed))
            record["wall_s"] = time.perf_counter() - t0
            atomic_write_json(base + ".json", record)
            print(json.dumps({k: record[k] for k in ("env", "algorithm", "seed", "mphv", "mpsp", "front_size",
                                                     "consensus_size", "env_steps", "wall_s")}), flush=True)
    return 0


def torch_actor(meta, row):
    """The peer row as a PyTorch module (float32 ``nn.Linear`` layers, the library's own ops)."""
    import torch

    parts = policy_set.unpack(meta, row)
    sizes, act = meta["layers"], {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[meta["activation"]]
    mods = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        lin = torch.nn.Linear(a, b)
        with torch.no_grad():
            lin.weight.copy_(torch.as_tensor(parts[f"w{i}"].T))
            lin.bias.copy_(torch.as_tensor(parts[f"b{i}"]))
        mods += [lin] + ([act()] if i < len(sizes) - 2 else [])
    net = torch.nn.Sequential(*mods)
    norm = meta.get("obs_norm")

    def act_fn(obs):
        x = torch.as_tensor(obs, dtype=torch.float32)
        if norm:
            x = torch.clamp((x - torch.as_tensor(parts["obs_mean"])) / torch.sqrt(torch.as_tensor(parts["obs_var"])
                            + norm["epsilon"]), -norm["clip"], norm["clip"])
        with torch.no_grad():
            y = net(x)
        return (torch.tanh(y) if meta["output"] == "tanh" else torch.clamp(y, -1, 1)).numpy()

    return act_fn


def cmd_agree(args) -> int:
    """One peer policy evaluated twice: by ``policy_set.evaluate`` (the engine's rollout, the
    table's numbers) and by PyTorch stepping ``envs.gym`` on the same reset draws."""
    import jax

    import envs.gym

    base = os.path.join(args.out, "cells", args.cell)
    meta, params, _ = policy_set.load(base + ".npz")
    seed = meta["seed"]
    key = score.evaluation_key(seed)
    row = params[args.policy]
    engine = policy_set.evaluate(meta, row[None], key, score.EPISODES)[0]
    act = torch_actor(meta, row)
    env = envs.gym.make(meta["env"], horizon=meta["horizon"], **meta["env_options"])
    per_episode = []
    for reset_key in jax.random.split(key, score.EPISODES):
        obs, _ = env.reset(options={"reset_key": reset_key})
        total, n = 0.0, 0
        while True:
            obs, reward, terminated, truncated, _ = env.step(act(obs).astype(np.float32))
            total, n = total + np.asarray(reward, np.float64), n + 1
            if terminated or truncated:
                break
        per_episode.append(total / n)
    gym = np.mean(per_episode, axis=0)
    doc = {"cell": args.cell, "policy": args.policy, "episodes": score.EPISODES, "horizon": meta["horizon"],
           "objective_names": list(env.objective_names),
           "engine": engine.tolist(), "torch_gym": gym.tolist(), "abs_diff": np.abs(gym - engine).tolist(),
           "rel_diff": (np.abs(gym - engine) / np.maximum(np.abs(engine), 1e-9)).tolist(), "versions": versions()}
    print(json.dumps(doc))
    if args.json:
        atomic_write_json(args.json, doc)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("engines", help="mppn, nsga2 and cnsga2 at the peers' budget")
    e.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    e.add_argument("--algorithms", nargs="+", default=list(ENGINES))
    e.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    e.add_argument("--out", required=True)
    t = sub.add_parser("train", help="a morl-baselines peer (the [peers] extra)")
    t.add_argument("--peer", required=True, choices=("capql", "pgmorl"))
    t.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    t.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    t.add_argument("--steps", type=int, default=STEPS, help=f"training env steps (default {STEPS}, the engines')")
    t.add_argument("--num-weights", type=int, default=POPULATION,
                   help="CAPQL: weights of the simplex grid its final set is read at")
    t.add_argument("--out", required=True)
    r = sub.add_parser("table", help="re-evaluate and score every cell in OUT")
    r.add_argument("--out", required=True)
    r.add_argument("--into-docs", metavar="DOC")
    g = sub.add_parser("agree", help="one peer policy: the engine's evaluation against PyTorch through envs.gym")
    g.add_argument("--out", required=True)
    g.add_argument("--cell", required=True, help="e.g. mp_halfcheetah__capql__s0")
    g.add_argument("--policy", type=int, default=0)
    g.add_argument("--json", metavar="PATH", help="also write the result here")
    args = p.parse_args(argv)
    if args.cmd == "table":
        from benchmarks.peers.table import cmd_table

        return cmd_table(args)
    return {"engines": cmd_engines, "train": cmd_train, "agree": cmd_agree}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
