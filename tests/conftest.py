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


@pytest.fixture(scope="session")
def load_benchmark():
    """``load_benchmark("experiments")``: the module ``benchmarks/experiments.py`` (the scripts
    are not a package), loaded once per name."""
    loaded = {}

    def load(name: str):
        if name not in loaded:
            spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "benchmarks", f"{name}.py"))
            loaded[name] = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(loaded[name])
        return loaded[name]

    return load
