"""Throughput of the jitted generation step on the MP-MuJoCo envs vs MuJoCo C references.

For every env and population size, in one process:

(a) our jitted generation step (DE + rollout of N offspring × T steps + ranking, selection,
    negotiation, archive, metrics) on each ``--backends`` entry: ``mjx`` (XLA physics, the
    population split over all local devices) and ``mujoco`` (MuJoCo C on ``--threads`` threads
    behind a callback, the population likewise split: each device steps its part on
    ``threads // devices`` of them); env steps/s = N·T / step time, compile time reported
    separately; ``rollout_share`` = rollout-only time / step time (the rest is the generation
    overhead: DE, sorting, crowding, metrics).
(b) ``reference``: what a CPU user would otherwise write: MuJoCo C (``mujoco.batch.Batch``, the
    faster of MuJoCo's two batched APIs here) stepping the same model (the env's solver settings) for the same
    population on all cores, ``frame_skip`` physics steps per call, the env's own observation
    from the batch's fields, and the same 2×64 tanh MLP (the generation's parameters) evaluated
    in numpy between control steps.
(c) ``limit``: physics alone in MuJoCo C (all cores, zero controls, one call of N × T·frame_skip
    steps), likewise with both APIs; ``limit_env_steps_per_s`` is the faster. Zero controls are
    cheaper physics than a policy's (no joint limits hit, feet still), and the physics' cost
    depends on the trajectory, so for the ``mujoco`` backend ``replay_limit_*`` is also reported:
    the controls of one of our own rollouts (the generation's population) replayed open-loop
    from its starting state in one ``Batch.rollout`` call, i.e. physics alone for exactly the
    work our step does; ``ratio_to_replay_limit`` divides by it.

Prints JSON records (``env, population_size, horizon, backend, env_steps_per_s, compile_s,
reference_env_steps_per_s, limit_env_steps_per_s, ratio_to_reference, ratio_to_limit``).

    XLA_FLAGS=--xla_force_host_platform_device_count=2 \
        python benchmarks/engine/throughput.py --envs mp_halfcheetah --population-sizes 64 256 --horizon 1000
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import mujoco.rollout
import numpy as np

import envs
from mppn_jax import Config, prepare
from mppn_jax.runner.runfiles import versions
from mppn_jax.rl.rollout import env_problem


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


class _Recorder:
    """Wraps a callback-path ``NativeStepper.step_host`` (installed before anything is traced)
    to log one evaluation's starting rows and per-step controls when ``log`` is a list."""

    def __init__(self, native):
        self.step_host, self.log = native.step_host, None
        native.step_host = self

    def __call__(self, raw, ctrl, **kwargs):
        if self.log is not None:
            self.log.append((np.array(raw) if not self.log else None, np.array(ctrl)))
        return self.step_host(raw, ctrl, **kwargs)


def replay_limit(native, log) -> float:
    """Env steps/s of MuJoCo C replaying a logged evaluation's controls open-loop from its
    starting rows, in one ``Batch.rollout`` call: physics alone for exactly that work."""
    rows = log[0][0].reshape(-1, 2 * native.state_size).view(np.float64)
    n, horizon = rows.shape[0], len(log)
    ctrl = np.stack([c.reshape(n, -1) for _, c in log], axis=1).astype(np.float64)  # (n, T, nu)
    control = np.repeat(ctrl, native.frame_skip, axis=1)
    batch = mujoco.batch.Batch(native.model, nsim=n, nthread=native.nthread)
    batch.state[:] = rows
    t0 = time.perf_counter()
    batch.rollout(horizon * native.frame_skip, control=control, record=(mujoco.mjtState.mjSTATE_TIME,))
    return n * horizon / (time.perf_counter() - t0)


def measure_jax(name, p, horizon, reps, backend="mjx", threads=None, solver_preset=None):
    options = {"backend": backend} if backend == "mjx" else {"backend": backend, "nthread": threads}
    if solver_preset is not None:  # else the env's default ("faithful")
        options["solver_preset"] = solver_preset
    env = envs.make(name, **options)
    problem = env_problem(env, horizon=horizon)
    config = Config(env=name, env_options=options, population_size=p, horizon=horizon, generations=1, progress=False)
    run = prepare(config, problem=problem)
    knobs = run.knobs
    state, _ = run.place(run.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    step = run.compile(run.jitted.step, state, jax.random.PRNGKey(1), knobs)
    compile_s = time.perf_counter() - t0
    s, _ = step(state, jax.random.PRNGKey(2), knobs)
    jax.block_until_ready(s)
    t0 = time.perf_counter()
    for r in range(reps):
        s, m = step(s, jax.random.PRNGKey(3 + r), knobs)
    jax.block_until_ready(s)
    step_s = (time.perf_counter() - t0) / reps
    evaluate = run.compile(problem.evaluate, jax.random.PRNGKey(0), state.population)
    jax.block_until_ready(evaluate(jax.random.PRNGKey(0), state.population))
    t0 = time.perf_counter()
    for r in range(reps):
        f = evaluate(jax.random.PRNGKey(r), state.population)
    jax.block_until_ready(f)
    rollout_s = (time.perf_counter() - t0) / reps
    out = {"devices": run.devices, "env_steps_per_s": p * horizon / step_s, "compile_s": compile_s,
           "step_s": step_s, "rollout_s": rollout_s, "rollout_share": rollout_s / step_s}
    if env.native is not None:
        # Logged through the callback path (bitwise the same trajectories as the FFI's) on one
        # device, since a split rollout's devices would interleave their calls.
        # The callback path is not shardable, so this problem's evaluation runs unsplit.
        logged = envs.make(name, **{**options, "native_call": "callback"})
        recorder = _Recorder(logged.native)
        whole = jax.jit(env_problem(logged, horizon=horizon).evaluate)
        recorder.log = []
        # From the host: a replicated input would run this one-device rollout on both devices.
        jax.block_until_ready(whole(jax.random.PRNGKey(0), np.asarray(state.population)))
        log, recorder.log = recorder.log, None
        out["replay_limit_env_steps_per_s"] = replay_limit(logged.native, log)
    return env, problem, state, out


def measure_reference(env, problem, params, p, horizon, nthread):
    """The reference a CPU user would write, and the physics-only limits.

    Reference: ``mujoco.batch.Batch`` on ``nthread`` threads stepping the env's model
    ``frame_skip`` substeps per call, the env's own observation computed from the batch's bound
    fields (one jitted ``vmap(env.observe)`` call per control step), and the same MLP policy
    (the generation's parameters) evaluated in numpy. Limits: zero controls, one call of
    T·frame_skip substeps, with ``mujoco.rollout`` and with ``Batch``.

    Returns ``{"reference_batch", "limit_rollout", "limit_batch"}`` in env steps/s.
    """
    from jax.flatten_util import ravel_pytree

    from envs.mujoco_base import Physics, load_model
    from mppn_jax.rl.policy import MLP

    # cfrc_ext is only filled for a sensor that needs it (see envs.mujoco_native).
    model = load_model(env.xml, env.solver_options, rne_sensor=env.rne_postconstraint)
    obs_size = env.observation_size  # a jax.eval_shape: once, not per control step
    module = MLP((64, 64), env.action_size, "tanh")
    template = module.init(jax.random.PRNGKey(0), jnp.zeros((obs_size,)))
    _, unravel = ravel_pytree(template)
    ws, bs = numpy_mlp(np.asarray(params), unravel, p)
    fs = env.frame_skip
    d0 = mujoco.MjData(model)
    mujoco.mj_forward(model, d0)
    out = {}

    batch = mujoco.batch.Batch(model, nsim=p, nthread=nthread)
    views = {f: batch.bind(f) for f in env.physics_fields}
    observe = jax.jit(jax.vmap(env.observe))
    lo, hi = env.ctrl_low, env.ctrl_high
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    s0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d0, s0, spec)
    batch.state[:] = s0
    batch.forward()  # the bound derived fields of the initial state
    ctrl = batch.bind("ctrl")

    def physics():
        return Physics(**{f: (np.asarray(views[f], np.float32) if f in views else None) for f in Physics._fields})

    def actions():
        a = numpy_policy(ws, bs, np.asarray(observe(physics()), np.float64))
        return np.clip(lo + 0.5 * (a + 1.0) * (hi - lo), lo, hi)

    jax.block_until_ready(observe(physics()))  # compile outside the timing
    t0 = time.perf_counter()
    for _ in range(horizon):
        ctrl[:] = actions()
        batch.step(nstep=fs)
    out["reference_batch"] = p * horizon / (time.perf_counter() - t0)
    batch.state[:] = s0
    t0 = time.perf_counter()
    batch.step(nstep=horizon * fs)
    out["limit_batch"] = p * horizon / (time.perf_counter() - t0)

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, d0, s0, spec)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    with mujoco.rollout.Rollout(nthread=nthread) as runner:
        t0 = time.perf_counter()
        runner.rollout([model] * p, datas, np.tile(s0, (p, 1)), np.zeros((p, 1, model.nu)), nstep=horizon * fs)
        out["limit_rollout"] = p * horizon / (time.perf_counter() - t0)
    return out


def markdown_table(paths) -> str:
    """A README table from benchmark JSON files (``--table FILE ...``); files written before the
    replay limit existed show "–" in its columns, and those written before the solver presets
    (all on the settings now named ``fast``) show ``fast``; a line under it names each file's
    machine."""
    rows = ["| env | N | backend | solver | devices | env steps/s | compile s | rollout share | MuJoCo C + numpy MLP "
            "| physics-only limit | replay limit | / reference | / limit | / replay limit |", "|" + "---|" * 14]
    machines = []
    for path in paths:
        doc = json.load(open(path))
        v = doc.get("versions", {})
        machine = (f"{v.get('cpu', 'CPU model not recorded')}, {v.get('cpus')} cores, jax {v.get('jax')}, "
                   f"mujoco {v.get('mujoco')}")
        if machine not in machines:
            machines.append(machine)
        for r in doc["records"]:
            replay = r.get("replay_limit_env_steps_per_s")
            replay_cells = ("–", "–") if replay is None or r.get("ratio_to_replay_limit") is None else (f"{replay:,.0f}", f"{r['ratio_to_replay_limit']:.2f}")
            rows.append(
                f"| {r['env']} | {r['population_size']} | {r['backend']} | {r.get('solver_preset', 'fast')} | {r['devices']} "
                f"| {r['env_steps_per_s']:,.0f} "
                f"| {r['compile_s']:.1f} | {100 * r['rollout_share']:.1f} % | {r['reference_env_steps_per_s']:,.0f} "
                f"| {r['limit_env_steps_per_s']:,.0f} | {replay_cells[0]} "
                f"| {r['ratio_to_reference']:.2f} | {r['ratio_to_limit']:.2f} | {replay_cells[1]} |"
            )
    return "\n".join(rows + [""] + [f"Measured on: {m}." for m in machines])


def measure_all(name, p, preset, args):
    """Records of every backend for one env, population size and solver preset, with the
    reference and limits measured on that preset's model."""
    records = []
    measured = [(b, measure_jax(name, p, args.horizon, args.reps, b, args.threads, preset))
                for b in args.backends]
    env, problem, state, _ = measured[0][1]
    refs = measure_reference(env, problem, state.population, p, args.horizon, args.threads)
    ref = refs["reference_batch"]
    limit = max(refs["limit_rollout"], refs["limit_batch"])
    for backend, (env, prob, _, a) in measured:
        records.append({
            "env": name, "population_size": p, "horizon": args.horizon, "backend": backend,
            **a,
            "solver_preset": env.solver_preset, "solver_options": env.solver_options,
            "reference_env_steps_per_s": ref, "limit_env_steps_per_s": limit,
            **{f"{k}_env_steps_per_s": v for k, v in refs.items()},
            "ratio_to_reference": a["env_steps_per_s"] / ref, "ratio_to_limit": a["env_steps_per_s"] / limit,
            "ratio_to_replay_limit": (a["env_steps_per_s"] / a["replay_limit_env_steps_per_s"]
                                      if "replay_limit_env_steps_per_s" in a else None),
            "threads": args.threads,
        })
        print(json.dumps(records[-1]), flush=True)
    return records


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=list(envs.MUJOCO_ENVS))
    ap.add_argument("--population-sizes", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--backends", nargs="+", choices=("mjx", "mujoco"), default=["mjx", "mujoco"])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--solver-presets", "--solver-preset", nargs="+", choices=("faithful", "fast", "xml"), default=[None],
                    help="the MuJoCo envs' solver settings, each measured in turn in this process (default: the "
                         "env's, faithful; tables before issue 16: fast)")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--table", nargs="+", metavar="JSON", help="only print a markdown table of these result files")
    args = ap.parse_args(argv)
    if args.table:
        print(markdown_table(args.table))
        return
    records = []
    for name in args.envs:
        for p in args.population_sizes:
            for preset in args.solver_presets:
                records += measure_all(name, p, preset, args)
    doc = {"benchmark": "throughput", "records": records,
           "versions": versions()}
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
