"""Scaling figures (issue 17 item 3): one population over several processes, the grid on Ray,
and a paper projection to many GPUs. Prints JSON (``--out FILE`` also writes it).

``--part processes``: on this machine, one process with two devices (``1x2``) against two
processes with one device each under ``jax.distributed`` (``2x1``, gloo over 127.0.0.1), for
MP-CargoRobot and MP-HalfCheetah on the ``mujoco`` backend. Each variant compiles (seconds
reported separately: ``init_compile_s``, ``chunk_compile_s``), runs one generation to warm up,
then times ``--reps`` chunks of ``--generations`` generations (steady state: ``step_s`` is the
median seconds per generation, on process 0). Every process gets the same MuJoCo threads per
device (``nthread`` = cores / processes per process). ``collective`` is the share of the step
spent in XLA's collective ops, from a ``jax.profiler`` trace of one more chunk: on XLA:CPU the
trace has one event per executed thunk (``all-gather.26``, ...), and the share is the time in
collective thunks per local device over the chunk's wall time. A collective's time includes
waiting for the slowest device to arrive, so it is an upper bound on the communication itself.
``all_gathers`` lists the compiled step's all-gathers (from its HLO) with their bytes. In
``2x1`` each process compiles the whole program, both at once, so its compile seconds are
those of two compiles sharing the machine.

``--part ray``: the experiment grid's throughput in cells per hour, the serial runner against
``experiments.py run --ray`` on a local Ray over the same CPUs. One small fixed grid (default:
MP-Hopper on MuJoCo C, ``mppn``, seeds 0-3, N = 64, G = 30, T = 1000: a tenth of a paper cell,
whose time, like a paper cell's, is mostly the run rather than the compile) runs three ways,
each in its own process pinned to the same ``--cpus`` cores (JAX fixes its device count when it
starts): the serial runner (one cell at a time on every core), and Ray with each
``--cpus-per-cell`` (default 1 and 2: two cells at once on one core each, and one at a time like
the serial runner, which shows Ray's own cost). A grid's wall time is the whole command's, Ray's
start-up included; ``identical`` checks that every Ray cell's scored fields and front equal the
serial runner's.

``--part projection``: what 4 / 16 / 64 GPUs would give for N = 4096 on MJX, on paper. Measured
on one device (a GPU where there is one; else this CPU as a stand-in): the rollout of N / D
members (``--stand-in-horizon`` steps, scaled linearly to ``--horizon``), and the rest of the
generation at N (the step at horizon 1: variation, ranking, selection, archive, metrics, all
replicated on every device); from the step compiled for two devices, the all-gathers' count and
bytes (they depend on N, not on D). The projected step is rollout(N / D) + rest(N) + ring
all-gathers at the assumed bandwidth and latency; ``assumptions`` states them all.

    python benchmarks/scaling.py --part processes --out benchmarks/results/scaling_processes.json
    python benchmarks/scaling.py --part ray --out benchmarks/results/scaling_ray.json
    python benchmarks/scaling.py --part projection --out benchmarks/results/scaling_projection.json
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import importlib.metadata
import json
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARTS = ("processes", "ray", "projection", "all")
COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")
DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "u16": 2, "f32": 4, "s32": 4,
               "u32": 4, "f64": 8, "s64": 8, "u64": 8}
# The runs of --part processes: the config of each env (N, T, backend).
PROCESS_ENVS = {
    "mp_cargorobot": {"population_size": 64},
    "mp_halfcheetah": {"population_size": 64, "horizon": 1000, "env_options": {"backend": "mujoco"}},
}
# A child: ``python -c CHILD SPEC`` in the repository root; the distributed set-up comes first,
# before anything starts JAX.
CHILD = r"""
import json, sys
spec = json.loads(sys.argv[1])
from mppn_jax.runner import distributed
if spec.get("processes", 1) > 1:
    distributed.initialize(spec["coordinator"], spec["processes"], spec["rank"], initialization_timeout_s=300)
sys.path.insert(0, "benchmarks")
import scaling
print("RESULT " + json.dumps(getattr(scaling, spec["fn"])(spec)), flush=True)
"""


# ---- shared helpers -------------------------------------------------------------------------
def all_gathers(hlo: str):
    """The all-gathers of a compiled module's HLO text: ``[{"op", "shape", "bytes"}]`` (bytes of
    the gathered result, tuple elements summed)."""
    found = []
    for line in hlo.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?(\S+) = (.*?) all-gather(?:-start)?\(", line)
        if not m:
            continue
        shapes = re.findall(r"\b([a-z]+\d*)\[([\d,]*)\]", m.group(2))
        size = sum(DTYPE_BYTES.get(t, 4) * _prod(d) for t, d in shapes)
        found.append({"op": m.group(1), "shape": m.group(2).split("{")[0] if "(" not in m.group(2) else m.group(2),
                      "bytes": size})
    return found


def _prod(dims: str) -> int:
    n = 1
    for d in filter(None, dims.split(",")):
        n *= int(d)
    return n


def collective_share(trace_dir: str, wall_s: float, local_devices: int):
    """From a ``jax.profiler`` trace (perfetto JSON) of one call lasting ``wall_s``: the seconds in
    collective thunks per local device, their share of ``wall_s``, and the ops seen."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        return {"error": f"no perfetto_trace.json.gz under {trace_dir}"}
    with gzip.open(files[-1]) as fh:
        doc = json.load(fh)
    events = doc["traceEvents"] if isinstance(doc, dict) else doc
    spent, calls = collections.Counter(), collections.Counter()
    for e in events:
        kind = str(e.get("name", "")).split(".")[0]
        if e.get("ph") == "X" and kind in COLLECTIVES:
            spent[kind] += float(e.get("dur", 0)) / 1e6
            calls[kind] += 1
    per_device = sum(spent.values()) / max(1, local_devices)
    return {"collective_s_per_device": per_device, "share_of_step": per_device / wall_s if wall_s > 0 else None,
            "seconds_by_op": dict(spent), "calls_by_op": dict(calls), "wall_s": wall_s}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(specs, devices: int, timeout: float):
    """Run one child per spec at once (``devices`` CPU devices each); their RESULT dicts, in order."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPPN_JAX_CPU_DEVICES")}
    env["MPPN_JAX_CPU_DEVICES"] = str(devices)
    procs = []
    try:
        for spec in specs:
            procs.append(subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(spec)], cwd=ROOT, env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        results = []
        for p in procs:
            out, err = p.communicate(timeout=timeout)
            if p.returncode != 0:
                raise SystemExit(f"child failed (exit {p.returncode}):\n{err[-3000:]}")
            line = [x for x in out.splitlines() if x.startswith("RESULT ")][-1]
            results.append(json.loads(line[len("RESULT "):]))
        return results
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


# ---- --part processes -----------------------------------------------------------------------
def measure_generation(spec):
    """(In a child.) Compile, warm up and time the generation chunk of ``spec["config"]``; trace
    one more chunk for the collectives' share."""
    import jax
    import numpy as np

    from mppn_jax import Config, prepare
    from mppn_jax.runner import distributed
    from mppn_jax.runner.runfiles import versions

    run = prepare(Config(**spec["config"], progress=False))
    knobs = run.knobs
    key_init, loop_key = run.keys()
    t0 = time.perf_counter()
    init = run.compile_init()
    init_compile_s = time.perf_counter() - t0
    state, loop_key = run.place(init(key_init, knobs, run.epsilon_init), loop_key)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    chunk = run.compile_chunk(state, loop_key)
    chunk_compile_s = time.perf_counter() - t0
    state, loop_key, buf = chunk(state, loop_key, knobs, np.int32(1))  # warm-up; the processes meet here
    jax.device_get(buf)

    def timed(n):
        nonlocal state, loop_key
        t = time.perf_counter()
        state, loop_key, buf = chunk(state, loop_key, knobs, np.int32(n))
        jax.device_get(buf)
        return time.perf_counter() - t

    g, per_gen = int(spec["generations"]), []
    for _ in range(int(spec["reps"])):
        distributed.gather(np.int32(0))  # every process starts the chunk together
        per_gen.append(timed(g) / g)
    trace_dir = tempfile.mkdtemp(prefix="mppn-scaling-trace-")
    try:
        distributed.gather(np.int32(0))
        jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
        wall = timed(g)
        jax.profiler.stop_trace()
        collective = collective_share(trace_dir, wall, jax.local_device_count())
    finally:
        shutil.rmtree(trace_dir, ignore_errors=True)
    return {
        "process": jax.process_index(), "processes": jax.process_count(), "devices": jax.device_count(),
        "local_devices": jax.local_device_count(), "init_compile_s": init_compile_s,
        "chunk_compile_s": chunk_compile_s, "step_s": statistics.median(per_gen), "step_s_reps": per_gen,
        "collective": collective,
        "all_gathers": all_gathers(chunk.as_text()), "versions": versions(),
    }


def processes_part(args):
    """1 process x 2 devices against 2 processes x 1 device, per env."""
    cores = len(os.sched_getaffinity(0))
    out = {"cores": cores, "generations_per_timed_chunk": args.generations, "reps": args.reps, "envs": {}}
    for env in args.envs:
        base = {"env": env, **PROCESS_ENVS.get(env, {})}
        if args.population_size:
            base["population_size"] = args.population_size
        if args.horizon:
            base["horizon"] = args.horizon
        row = {"config": base}
        for name, processes, devices in (("1x2", 1, 2), ("2x1", 2, 1)):
            config = dict(base)
            if base.get("env_options", {}).get("backend") == "mujoco":  # the same threads per device
                config["env_options"] = {**base["env_options"], "nthread": max(1, cores // processes)}
            port = _free_port()
            specs = [{"fn": "measure_generation", "config": config, "generations": args.generations,
                      "reps": args.reps, "processes": processes, "rank": r, "coordinator": f"127.0.0.1:{port}"}
                     for r in range(processes)]
            results = _children(specs, devices, args.timeout)
            first = results[0]
            row[name] = {k: v for k, v in first.items() if k != "versions"}
            row[name]["nthread"] = config.get("env_options", {}).get("nthread")
            row[name]["step_s_by_process"] = [r["step_s"] for r in results]
            out["versions"] = first["versions"]
            print(json.dumps({"env": env, "variant": name, "step_s": first["step_s"],
                              "compile_s": first["init_compile_s"] + first["chunk_compile_s"]}),
                  file=sys.stderr, flush=True)
        row["ratio_2x1_to_1x2_step"] = row["2x1"]["step_s"] / row["1x2"]["step_s"]
        out["envs"][env] = row
    return out


# ---- --part ray -----------------------------------------------------------------------------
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
        "command": " ".join(["python", "benchmarks/scaling.py"] + sys.argv[1:]),
        "grid": {"cells": n, "envs": args.ray_envs, "algorithms": args.algorithms, "seeds": args.seeds,
                 "budget": budget, "backend": args.backend},
        "cores": cores,
        "runs": runs,
        "identical": all(r["identical_to_serial"] for r in runs[1:]),
        "versions": {**versions(), "ray": importlib.metadata.version("ray")},
    }


# ---- --part projection ----------------------------------------------------------------------
def measure_rollouts(spec):
    """(In a one-device child.) Seconds of one rollout of ``n`` members at the stand-in horizon,
    for each ``n`` in ``spec["members"]``, and of one generation at N with horizon 1."""
    import jax
    import numpy as np

    import envs
    from mppn_jax import Config, prepare
    from mppn_jax.runner.prepare import compiler_options
    from mppn_jax.rl.rollout import env_problem
    from mppn_jax.runner.runfiles import versions

    def best(fn, reps):
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            times.append(time.perf_counter() - t)
        return min(times)

    problem = env_problem(envs.make(spec["env"], backend="mjx"), horizon=spec["stand_in_horizon"])
    rollouts = {}
    for n in spec["members"]:
        params = problem.init(jax.random.PRNGKey(0), n)
        key = jax.random.PRNGKey(1)
        t0 = time.perf_counter()
        f = jax.jit(problem.evaluate).lower(key, params).compile(compiler_options=compiler_options())
        compile_s = time.perf_counter() - t0
        f(key, params).block_until_ready()
        rollouts[str(n)] = {"seconds": best(lambda: f(key, params), spec["reps"]), "compile_s": compile_s}
    prepared = prepare(Config(env=spec["env"], env_options={"backend": "mjx"},
                              population_size=spec["population_size"], horizon=1, progress=False))
    knobs = prepared.knobs
    state, lk = prepared.init(), prepared.keys()[1]
    t0 = time.perf_counter()
    chunk = prepared.compile_chunk(state, lk)
    compile_s = time.perf_counter() - t0
    state, lk, _ = chunk(state, lk, knobs, np.int32(1))
    gens = 3

    def run():
        nonlocal state, lk
        state, lk, buf = chunk(state, lk, knobs, np.int32(gens))
        return buf

    rest = best(run, spec["reps"]) / gens
    return {"rollout": rollouts, "rest_s": rest, "rest_compile_s": compile_s, "backend": jax.default_backend(),
            "device": str(jax.devices()[0]), "versions": versions()}


def measure_gathers(spec):
    """(In a two-device child.) The all-gathers of the generation step at N split over two devices."""
    import jax

    from mppn_jax import Config, prepare

    run = prepare(Config(env=spec["env"], env_options={"backend": "mjx"},
                         population_size=spec["population_size"], horizon=1, progress=False))
    state, lk = run.place(run.init(), run.keys()[1])
    chunk = run.compile_chunk(state, lk)
    return {"devices": jax.device_count(), "all_gathers": all_gathers(chunk.as_text())}


def project(measured, gathers, args):
    """The projected generation time and speed-up per GPU count (``assumptions`` in the doc)."""
    n, scale = args.population_size, args.horizon / args.stand_in_horizon
    single = measured["rollout"][str(n)]["seconds"] * scale + measured["rest_s"]
    total_bytes = sum(g["bytes"] for g in gathers["all_gathers"])
    rows = {}
    for d in args.gpus:
        inside = d <= args.gpus_per_node
        bw = args.nvlink_gbps if inside else args.network_gbps
        lat = args.nvlink_latency_us if inside else args.network_latency_us
        # A ring all-gather: D - 1 steps, each moving 1 / D of the result, per all-gather op.
        gather_s = sum((d - 1) * (lat * 1e-6 + g["bytes"] / d / (bw * 1e9)) for g in gathers["all_gathers"])
        rollout_s = measured["rollout"][str(n // d)]["seconds"] * scale
        step = rollout_s + measured["rest_s"] + gather_s
        rows[str(d)] = {"members_per_gpu": n // d, "rollout_s": rollout_s, "rest_s": measured["rest_s"],
                        "all_gather_s": gather_s, "step_s": step, "speedup_vs_1": single / step,
                        "efficiency": single / step / d, "interconnect": "NVLink" if inside else "network"}
    return {"single_device_step_s": single, "all_gather_bytes_per_generation": total_bytes, "gpus": rows}


def projection_part(args):
    members = sorted({args.population_size} | {args.population_size // d for d in args.gpus})
    bad = [d for d in args.gpus if args.population_size % d]
    if bad:
        raise SystemExit(f"--gpus: {bad} do not divide --population-size {args.population_size}")
    base = {"env": args.env, "population_size": args.population_size, "stand_in_horizon": args.stand_in_horizon,
            "reps": args.reps}
    measured = _children([{**base, "fn": "measure_rollouts", "members": members}], 1, args.timeout)[0]
    gathers = _children([{**base, "fn": "measure_gathers"}], 2, args.timeout)[0]
    doc = {"env": args.env, "backend": "mjx", "population_size": args.population_size, "horizon": args.horizon,
           "measured_on": measured["device"], "measured": {k: v for k, v in measured.items() if k != "versions"},
           "all_gathers": gathers["all_gathers"], "projection": project(measured, gathers, args),
           "versions": measured["versions"]}
    doc["assumptions"] = [
        f"per-device rollout time measured on {measured['device']} ({measured['backend']}) at horizon "
        f"{args.stand_in_horizon}, scaled linearly to {args.horizon}"
        + ("; a CPU stands in for a GPU: a GPU's rollout time is not linear in members (rerun this part on a GPU)"
           if measured["backend"] == "cpu" else ""),
        "the rest of the generation (variation, ranking, selection, archive, metrics at N) is replicated: every "
        "device does all of it, in the time measured for the whole step at horizon 1",
        "members divide evenly over the GPUs and every GPU's rollout takes the same time (no straggler)",
        f"all-gathers as rings: (D - 1) steps of latency + bytes / D / bandwidth each; {args.gpus_per_node} GPUs per "
        f"node on NVLink ({args.nvlink_gbps} GB/s, {args.nvlink_latency_us} us), beyond that the network "
        f"({args.network_gbps} GB/s, {args.network_latency_us} us); all-gather sizes from the step compiled for "
        "2 devices (they depend on N, not on D)",
        "one host round trip per chunk of generations (about 0.5 s of them), not counted",
    ]
    return doc


# ---- entry point ------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--part", choices=PARTS, required=True)
    ap.add_argument("--envs", nargs="+", default=list(PROCESS_ENVS), help="processes: envs to time")
    ap.add_argument("--population-size", type=int, help="processes: N (default: per env); projection: N (4096)")
    ap.add_argument("--horizon", type=int, help="processes: T (default: per env); projection: T (1000)")
    ap.add_argument("--generations", type=int, default=10, help="processes: generations per timed chunk")
    ap.add_argument("--reps", type=int, default=3, help="timed repetitions (median for processes, min for projection)")
    ap.add_argument("--env", default="mp_halfcheetah", help="projection: env (on MJX)")
    ap.add_argument("--gpus", type=int, nargs="+", default=[4, 16, 64], help="projection: GPU counts")
    ap.add_argument("--stand-in-horizon", type=int, help="projection: horizon measured (default 1000 on GPU, 20 on CPU)")
    ap.add_argument("--gpus-per-node", type=int, default=8)
    ap.add_argument("--nvlink-gbps", type=float, default=300.0, help="assumed all-gather bandwidth in a node, GB/s")
    ap.add_argument("--nvlink-latency-us", type=float, default=5.0)
    ap.add_argument("--network-gbps", type=float, default=25.0, help="assumed bandwidth between nodes, GB/s (200 Gb/s)")
    ap.add_argument("--network-latency-us", type=float, default=10.0)
    ap.add_argument("--timeout", type=float, default=1800, help="seconds any child may run")
    ap.add_argument("--out", help="also write the JSON here")
    ray = ap.add_argument_group("--part ray")
    ray.add_argument("--cpus", type=int, default=2, help="cores every runner is pinned to")
    ray.add_argument("--cpus-per-cell", type=int, nargs="+", default=[1, 2], help="Ray runs, one per value")
    ray.add_argument("--ray-envs", nargs="+", default=["mp_hopper"], help="the grid's envs")
    ray.add_argument("--algorithms", nargs="+", default=["mppn"], help="the grid's algorithms")
    ray.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3], help="the grid's seeds")
    ray.add_argument("--ray-population-size", type=int, default=64, help="the grid's N")
    ray.add_argument("--ray-generations", type=int, default=30, help="the grid's G")
    ray.add_argument("--ray-horizon", type=int, default=1000, help="the grid's T")
    ray.add_argument("--backend", choices=("mjx", "mujoco"), default="mujoco", help="the grid's backend")
    ray.add_argument("--ray-timeout", type=float, default=3600.0, help="seconds per grid run")
    args = ap.parse_args(argv)
    parts = ["processes", "ray", "projection"] if args.part == "all" else [args.part]
    doc = {"benchmark": "scaling", "part": args.part, "command": "python benchmarks/scaling.py " + " ".join(
        sys.argv[1:] if argv is None else argv)}
    for part in parts:
        if part == "projection":
            args.population_size = args.population_size if args.part == "projection" and args.population_size else 4096
            args.horizon = args.horizon if args.part == "projection" and args.horizon else 1000
            if args.stand_in_horizon is None:
                args.stand_in_horizon = args.horizon if _default_backend() != "cpu" else 20
        try:
            doc[part] = {"processes": processes_part, "ray": ray_part, "projection": projection_part}[part](args)
        except NotImplementedError as e:
            if args.part != "all":
                raise
            doc[part] = {"skipped": str(e)}
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


def _default_backend() -> str:
    """The backend a child would get (asked in a child: this process starts no JAX)."""
    out = subprocess.run([sys.executable, "-c", "import jax; print(jax.default_backend())"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    return out.stdout.strip().splitlines()[-1] if out.returncode == 0 else "cpu"


if __name__ == "__main__":
    main()
