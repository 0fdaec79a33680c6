"""Throughput of the jitted generation step on the MP-MuJoCo envs vs MuJoCo C references.

For every env and population size, in one process:

(a) our jitted generation step (DE + rollout of N offspring × T steps + ranking, selection,
    negotiation, archive, metrics) on each ``--backends`` entry: ``mjx`` (XLA physics, the
    population split over all local devices) and ``mujoco`` (MuJoCo C on ``--threads`` threads
    behind a callback, one XLA device); env steps/s = N·T / step time, compile time reported
    separately; ``rollout_share`` = rollout-only time / step time (the rest is the generation
    overhead: DE, sorting, crowding, metrics).
(b) ``reference``: what a CPU user would otherwise write: MuJoCo C stepping the same tuned model
    for the same population with ``mujoco.rollout`` on all cores, ``frame_skip`` physics steps
    per call, and the same 2×64 tanh MLP evaluated in numpy between control steps (its input
    is ``concat(qpos, qvel)`` cut/padded to the env's observation size).
(c) ``limit``: physics alone in MuJoCo C (``mujoco.rollout``, all cores, zero controls, one call
    of N × T·frame_skip steps).

Prints JSON records (``env, population_size, horizon, backend, env_steps_per_s, compile_s,
reference_env_steps_per_s, limit_env_steps_per_s, ratio_to_reference, ratio_to_limit``).

    XLA_FLAGS=--xla_force_host_platform_device_count=2 \
        python benchmarks/throughput.py --envs mp_halfcheetah --population-sizes 64 256 --horizon 1000
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

import envs
from mppn_jax.config import Config, resolve
from mppn_jax.evolve import compiler_options, jitted_engine, replicated_sharding, uses_devices, versions
from mppn_jax.rollout import env_problem


def numpy_mlp(params_flat, unravel, p):
    """Batched numpy weights (P, in, out) from flat parameter rows (flax Dense layout)."""
    trees = [unravel(jnp.asarray(params_flat[i])) for i in range(p)]
    layers = sorted(trees[0]["params"].keys(), key=lambda s: int(s.split("_")[-1]))
    ws = [np.stack([np.asarray(t["params"][l]["kernel"], np.float64) for t in trees]) for l in layers]
    bs = [np.stack([np.asarray(t["params"][l]["bias"], np.float64) for t in trees]) for l in layers]
    return ws, bs


def numpy_policy(ws, bs, obs):
    x = obs
    for i, (w, b) in enumerate(zip(ws, bs)):
        x = np.einsum("pi,pio->po", x, w) + b
        if i < len(ws) - 1:
            x = np.tanh(x)
    return np.tanh(x)


def measure_jax(name, p, horizon, reps, backend="mjx", threads=None):
    options = {"backend": backend} if backend == "mjx" else {"backend": backend, "nthread": threads}
    env = envs.make(name, **options)
    problem = env_problem(env, horizon=horizon)
    config = Config(env=name, env_options=options, population_size=p, horizon=horizon, generations=1, progress=False)
    static, knobs, eps = resolve(config, problem)
    _, init, step_fn, _ = jitted_engine(static, problem)
    opts = compiler_options()
    args = (jax.random.PRNGKey(0), knobs, eps)
    state = init.lower(*args).compile(compiler_options=opts)(*args)
    if uses_devices(problem) > 1:
        state = jax.device_put(state, replicated_sharding())
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    step = step_fn.lower(state, jax.random.PRNGKey(1), knobs).compile(compiler_options=opts)
    compile_s = time.perf_counter() - t0
    s, _ = step(state, jax.random.PRNGKey(2), knobs)
    jax.block_until_ready(s)
    t0 = time.perf_counter()
    for r in range(reps):
        s, m = step(s, jax.random.PRNGKey(3 + r), knobs)
    jax.block_until_ready(s)
    step_s = (time.perf_counter() - t0) / reps
    evaluate = jax.jit(problem.evaluate).lower(jax.random.PRNGKey(0), state.population).compile(compiler_options=opts)
    jax.block_until_ready(evaluate(jax.random.PRNGKey(0), state.population))
    t0 = time.perf_counter()
    for r in range(reps):
        f = evaluate(jax.random.PRNGKey(r), state.population)
    jax.block_until_ready(f)
    rollout_s = (time.perf_counter() - t0) / reps
    return env, problem, state, {"env_steps_per_s": p * horizon / step_s, "compile_s": compile_s,
                                 "step_s": step_s, "rollout_s": rollout_s, "rollout_share": rollout_s / step_s}


def measure_reference(env, problem, params, p, horizon, nthread):
    from jax.flatten_util import ravel_pytree

    from mppn_jax.policy import MLP

    model = env.mj_model
    obs_size = env.observation_size
    module = MLP((64, 64), env.action_size, "tanh")
    template = module.init(jax.random.PRNGKey(0), jnp.zeros((obs_size,)))
    _, unravel = ravel_pytree(template)
    ws, bs = numpy_mlp(np.asarray(params), unravel, p)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d0 = mujoco.MjData(model)
    mujoco.mj_forward(model, d0)
    size = mujoco.mj_stateSize(model, spec)
    s0 = np.empty(size)
    mujoco.mj_getState(model, d0, s0, spec)
    state = np.tile(s0, (p, 1))
    nq, nv = model.nq, model.nv
    lo, hi = env.ctrl_low, env.ctrl_high
    runner = mujoco.rollout.Rollout(nthread=nthread)
    t0 = time.perf_counter()
    for _ in range(horizon):
        qpos, qvel = state[:, 1 : 1 + nq], state[:, 1 + nq : 1 + nq + nv]
        obs = np.concatenate([qpos, qvel], axis=1)
        obs = obs[:, :obs_size] if obs.shape[1] >= obs_size else np.pad(obs, ((0, 0), (0, obs_size - obs.shape[1])))
        a = numpy_policy(ws, bs, obs)
        ctrl = np.clip(lo + 0.5 * (a + 1.0) * (hi - lo), lo, hi)[:, None, :]
        out, _ = runner.rollout([model] * p, datas, state, ctrl, nstep=env.frame_skip)
        state = out[:, -1, :]
    ref_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    runner.rollout([model] * p, datas, np.tile(s0, (p, 1)), np.zeros((p, 1, model.nu)), nstep=horizon * env.frame_skip)
    limit_s = time.perf_counter() - t0
    runner.close() if hasattr(runner, "close") else None
    return p * horizon / ref_s, p * horizon / limit_s


def markdown_table(paths) -> str:
    """A README table from benchmark JSON files (``--table FILE ...``)."""
    rows = ["| env | N | backend | devices | env steps/s | compile s | rollout share | MuJoCo C + numpy MLP "
            "| physics-only limit | / reference | / limit |", "|" + "---|" * 11]
    for path in paths:
        for r in json.load(open(path))["records"]:
            rows.append(
                f"| {r['env']} | {r['population_size']} | {r['backend']} | {r['devices']} | {r['env_steps_per_s']:,.0f} "
                f"| {r['compile_s']:.1f} | {100 * r['rollout_share']:.1f} % | {r['reference_env_steps_per_s']:,.0f} "
                f"| {r['limit_env_steps_per_s']:,.0f} | {r['ratio_to_reference']:.2f} | {r['ratio_to_limit']:.2f} |"
            )
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=list(envs.MUJOCO_ENVS))
    ap.add_argument("--population-sizes", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--backends", nargs="+", choices=("mjx", "mujoco"), default=["mjx", "mujoco"])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--table", nargs="+", metavar="JSON", help="only print a markdown table of these result files")
    args = ap.parse_args(argv)
    if args.table:
        print(markdown_table(args.table))
        return
    records = []
    for name in args.envs:
        for p in args.population_sizes:
            measured = [(b, measure_jax(name, p, args.horizon, args.reps, b, args.threads)) for b in args.backends]
            env, problem, state, _ = measured[0][1]
            ref, limit = measure_reference(env, problem, state.population, p, args.horizon, args.threads)
            for backend, (env, _, _, a) in measured:
                records.append({
                    "env": name, "population_size": p, "horizon": args.horizon, "backend": backend,
                    "devices": jax.local_device_count() if env.shardable else 1, **a,
                    "solver_options": env.solver_options,
                    "reference_env_steps_per_s": ref, "limit_env_steps_per_s": limit,
                    "ratio_to_reference": a["env_steps_per_s"] / ref, "ratio_to_limit": a["env_steps_per_s"] / limit,
                    "threads": args.threads,
                })
                print(json.dumps(records[-1]), flush=True)
    doc = {"benchmark": "throughput", "records": records,
           "versions": versions()}
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
