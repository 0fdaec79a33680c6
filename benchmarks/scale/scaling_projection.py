"""``--part projection``: what 4 / 16 / 64 GPUs would give for N = 4096 on MJX, on paper. Measured
on one device (a GPU where there is one; else this CPU as a stand-in): the rollout of N / D
members (``--stand-in-horizon`` steps, scaled linearly to ``--horizon``), and the rest of the
generation at N (the step at horizon 1: variation, ranking, selection, archive, metrics, all
replicated on every device); from the step compiled for two devices, the all-gathers' count and
bytes (they depend on N, not on D). The projected step is rollout(N / D) + rest(N) + ring
all-gathers at the assumed bandwidth and latency; ``assumptions`` states them all.
"""

from __future__ import annotations

import time

from benchmarks.scale.scaling_tools import _children, all_gathers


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
    measured = _children([{**base, "module": "scaling_projection", "fn": "measure_rollouts", "members": members}], 1, args.timeout)[0]
    gathers = _children([{**base, "module": "scaling_projection", "fn": "measure_gathers"}], 2, args.timeout)[0]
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
