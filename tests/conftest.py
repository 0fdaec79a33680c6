"""Shared fixtures, and the compile cache every test and every child process shares.

JAX's persistent compilation cache is turned on here, before anything imports JAX, through the
environment, so the child Python processes the tests start (CLI runs, the one- and two-device
runs, the distributed runs) inherit it: a program any of them compiled once is loaded, not
compiled again, by the rest of the session (docs/performance.md, "Test-suite time"). The folder
is the suite's own, ``.pytest_cache/jax-compile`` (``MPPN_JAX_TEST_COMPILE_CACHE`` chooses
another; ``off`` turns the cache off); keys are JAX's (program, options, versions), so an entry
left by an earlier session is never stale. ``MPPN_JAX_CACHE`` (the ``mujoco`` backend's built
handlers) is left alone: its default is already shared by every process.
"""

from __future__ import annotations

import glob
import importlib.util
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMPILE_CACHE = os.environ.get("MPPN_JAX_TEST_COMPILE_CACHE") or os.path.join(ROOT, ".pytest_cache", "jax-compile")
if COMPILE_CACHE != "off":
    os.makedirs(COMPILE_CACHE, exist_ok=True)
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", COMPILE_CACHE)
    # The suite's many small programs are cached too: loading one costs less than its compile.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    # A bound turns on JAX's file lock, so processes writing and reading at once never see half an entry.
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(8 << 30))

import pytest  # noqa: E402

# ---- workers -----------------------------------------------------------------------------------
# pyproject's addopts run the suite on pytest-xdist workers, a file per worker at a time
# (docs/performance.md, "Test-suite time"). Ordering the dearest files first was measured slower
# (29:18 against 26:50): their child processes then overlapped.
if importlib.util.find_spec("xdist") is not None:  # a hook pytest refuses without the plugin

    def pytest_xdist_auto_num_workers(config):
        """``-n auto``: a worker per core, at most 4 (each holds up to ~5 GiB at its peak, and the
        suite's tests spawn processes of their own)."""
        return max(1, min(4, len(os.sched_getaffinity(0))))


@pytest.fixture(scope="session")
def load_benchmark():
    """``load_benchmark("experiments")``: the module ``benchmarks/<question>/experiments.py`` (the
    scripts are not a package; each name is in one of the question folders), loaded once per name."""
    loaded = {}

    def load(name: str):
        if name not in loaded:
            (path,) = glob.glob(os.path.join(ROOT, "benchmarks", "*", f"{name}.py"))
            spec = importlib.util.spec_from_file_location(name, path)
            loaded[name] = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(loaded[name])
        return loaded[name]

    return load


# ---- where the time goes: MPPN_JAX_TEST_COMPILE_REPORT=1 ---------------------------------------
# Per test, the seconds JAX spent tracing, lowering and compiling (XLA) and the programs it loaded
# from the persistent cache, in this process (children not counted); the 25 dearest tests and
# the totals are printed at the end. A development aid (docs/performance.md, "Test-suite time").
_COMPILE_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
                   "/jax/core/compile/backend_compile_duration": "compile_s"}
_compile_report: dict = {}
_current_test = ["(collection)"]


def pytest_configure(config):
    if not os.environ.get("MPPN_JAX_TEST_COMPILE_REPORT"):
        return
    import jax

    def on_duration(event, duration, **kwargs):
        field = _COMPILE_EVENTS.get(event)
        if field is not None:
            row = _compile_report.setdefault(_current_test[0], {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0,
                                                                "compiles": 0, "cache_hits": 0})
            row[field] += duration
            row["compiles"] += field == "compile_s"

    def on_event(event, **kwargs):
        if event == "/jax/compilation_cache/cache_hits":
            _compile_report.setdefault(_current_test[0], {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0,
                                                          "compiles": 0, "cache_hits": 0})["cache_hits"] += 1

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    jax.monitoring.register_event_listener(on_event)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current_test[0] = item.nodeid
    yield


def pytest_terminal_summary(terminalreporter):
    if not _compile_report:
        return
    rows = sorted(_compile_report.items(), key=lambda kv: -(kv[1]["trace_s"] + kv[1]["lower_s"] + kv[1]["compile_s"]))
    tr = terminalreporter
    tr.section("JAX trace / lower / compile seconds per test (this process)")
    for name, r in rows[:25]:
        tr.write_line(f"{r['trace_s']:7.1f} {r['lower_s']:7.1f} {r['compile_s']:7.1f} {r['compiles']:5d} "
                      f"{r['cache_hits']:4d}  {name}")
    tot = {k: sum(r[k] for r in _compile_report.values()) for k in ("trace_s", "lower_s", "compile_s", "compiles",
                                                                    "cache_hits")}
    tr.write_line(f"total: trace {tot['trace_s']:.0f} s, lower {tot['lower_s']:.0f} s, XLA compile "
                  f"{tot['compile_s']:.0f} s over {tot['compiles']} compiles; {tot['cache_hits']} loaded from the cache")
