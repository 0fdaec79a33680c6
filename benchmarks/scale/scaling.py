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

``--part ray`` and ``--part projection``: ``benchmarks/scale/scaling_ray.py`` and
``benchmarks/scale/scaling_projection.py`` say what they measure.

    python benchmarks/scale/scaling.py --part processes --out benchmarks/results/scaling_processes.json
    python benchmarks/scale/scaling.py --part ray --out benchmarks/results/scaling_ray.json
    python benchmarks/scale/scaling.py --part projection --out benchmarks/results/scaling_projection.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from benchmarks.scale.scaling_tools import ROOT, _children, _free_port, all_gathers, collective_share  # noqa: E402,F401

PARTS = ("processes", "ray", "projection", "all")
# The runs of --part processes: the config of each env (N, T, backend).
PROCESS_ENVS = {
    "mp_cargorobot": {"population_size": 64},
    "mp_halfcheetah": {"population_size": 64, "horizon": 1000, "env_options": {"backend": "mujoco"}},
}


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
    doc = {"benchmark": "scaling", "part": args.part, "command": "python benchmarks/scale/scaling.py " + " ".join(
        sys.argv[1:] if argv is None else argv)}
    for part in parts:
        if part == "projection":
            args.population_size = args.population_size if args.part == "projection" and args.population_size else 4096
            args.horizon = args.horizon if args.part == "projection" and args.horizon else 1000
            if args.stand_in_horizon is None:
                args.stand_in_horizon = args.horizon if _default_backend() != "cpu" else 20
        try:
            sys.path.insert(0, ROOT)
            from benchmarks.scale.scaling_projection import projection_part
            from benchmarks.scale.scaling_ray import ray_part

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
