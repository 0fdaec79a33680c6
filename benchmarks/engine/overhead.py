"""The host loop's overhead: ``evolve`` against a bare ``lax.scan`` of the generation step, and
against the per-generation loop it replaced (issue 15).

In one process, on ZDT1 (N = 16; a generation is so cheap that the loop is all there is):

1. ``scan``: a ``lax.scan`` of the engine's step over G generations, the run key split as
   ``evolve`` splits it, jitted once; steady state (compiled first, median of repeats);
2. ``evolve``: ``evolve(config)``'s ``timing["run_s"]`` once the compiles are cached (median);
3. ``per_generation``: the old host loop, emulated: the compiled step called from Python, the
   key split on the host and one ``device_get`` per generation.

The ratio ``evolve / scan`` is the overhead left (target <= 1.3). Then the MP-CargoRobot demo
size (N = 64, G = 300): ``evolve``'s run and compile seconds against the emulated old loop's.
Every figure separates compile from steady-state time; the emulated loops are checked to give
``evolve``'s population bit for bit.

Usage: ``python benchmarks/engine/overhead.py [--generations 2000] [--repeats 5] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

from mppn_jax import Config, evolve, prepare
from mppn_jax.runner.runfiles import versions

NOTE = ("Timed on a shared machine: a background experiment grid keeps its cores busy, so absolute "
        "figures are noisy; the ratios, measured side by side in one process, are what count.")


def _setup(config: Config):
    run = prepare(config)
    return run, run.knobs, run.init(), run.keys()[1]


def _time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def bare_scan(config: Config, repeats: int):
    """Seconds (median) of a jitted ``lax.scan`` over ``config.generations``, and its compile."""
    prepared, knobs, state, loop_key = _setup(config)

    def scan(state, loop_key, knobs):
        def body(carry, _):
            state, loop_key = carry
            loop_key, key = jax.random.split(loop_key)
            state, m = prepared.engine.step(state, key, knobs)
            return (state, loop_key), m

        return jax.lax.scan(body, (state, loop_key), None, length=config.generations)

    t0 = time.perf_counter()
    compiled = prepared.compile(scan, state, loop_key, knobs)
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(state, loop_key, knobs))  # warm
    run_s, out = _time(lambda: jax.block_until_ready(compiled(state, loop_key, knobs)), repeats)
    return {"run_s": run_s, "compile_s": compile_s}, np.asarray(out[0][0].population)


def per_generation_loop(config: Config, repeats: int):
    """The old host loop: the compiled step, a host key split and a ``device_get`` per generation."""
    run, knobs, state0, loop_key0 = _setup(config)
    t0 = time.perf_counter()
    step = run.compile(run.jitted.step, state0, loop_key0, knobs)
    compile_s = time.perf_counter() - t0

    def run():
        state, loop_key = state0, loop_key0
        for _ in range(config.generations):
            loop_key, key = jax.random.split(loop_key)
            state, m = step(state, key, knobs)
            jax.device_get(m)
        return jax.block_until_ready(state)

    run_s, state = _time(run, repeats)
    return {"run_s": run_s, "compile_s": compile_s}, np.asarray(state.population)


def evolve_steady(config: Config, repeats: int):
    """``evolve``'s first call (compiles) and the median ``run_s`` of the calls after it."""
    first = evolve(config)
    runs = [evolve(config) for _ in range(repeats)]
    last = runs[-1]
    return {
        "run_s": statistics.median(r.timing["run_s"] for r in runs),
        "compile_s": first.timing["compile_s"],
        "first_call_run_s": first.timing["run_s"],
        "chunks": last.timing["chunks"],
    }, last.population


def compare(config: Config, repeats: int, old_repeats: int, with_scan: bool):
    g = config.generations
    out = {"config": {k: v for k, v in config.to_dict().items() if k in ("env", "population_size", "generations")}}
    ev, pop = evolve_steady(config, repeats)
    old, pop_old = per_generation_loop(config, old_repeats)
    out["evolve"] = {**ev, "ms_per_generation": 1e3 * ev["run_s"] / g}
    out["per_generation_loop"] = {**old, "ms_per_generation": 1e3 * old["run_s"] / g}
    out["per_generation_loop_equals_evolve"] = bool(np.array_equal(pop, pop_old))
    out["speedup_over_per_generation_loop"] = old["run_s"] / ev["run_s"]
    if with_scan:
        sc, pop_scan = bare_scan(config, repeats)
        out["scan"] = {**sc, "ms_per_generation": 1e3 * sc["run_s"] / g}
        out["scan_equals_evolve"] = bool(np.array_equal(pop, pop_scan))
        out["ratio_evolve_over_scan"] = ev["run_s"] / sc["run_s"]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=2000, help="ZDT1 generations")
    ap.add_argument("--repeats", type=int, default=5, help="steady-state repeats (median)")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--skip-cargorobot", action="store_true")
    args = ap.parse_args(argv)
    doc = {"note": NOTE, "versions": versions()}
    zdt1 = Config(env="zdt1", population_size=16, generations=args.generations, progress=False, checkpoint_every=0)
    doc["zdt1"] = compare(zdt1, args.repeats, old_repeats=3, with_scan=True)
    if not args.skip_cargorobot:
        cargo = Config(env="mp_cargorobot", population_size=64, generations=300, progress=False, checkpoint_every=0)
        doc["mp_cargorobot"] = compare(cargo, repeats=1, old_repeats=1, with_scan=False)
    from mppn_jax.runner.checkpoint import emit_json

    emit_json(doc, args.out)


if __name__ == "__main__":
    main()
