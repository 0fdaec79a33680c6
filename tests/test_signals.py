"""Ctrl-C and SIGTERM at every phase of a real ``python -m mppn_jax run`` (mppn_jax/runner/signals.py):
importing, compiling the initial population, compiling the generation step, the first chunk,
a second signal, writing the results. Each ends with exit 130 / 143, a line naming the signal
and no traceback or crash; an interrupted start leaves no ``--out`` folder behind.

Before mppn_jax/runner/signals.py a signal during the generation step's compile was answered only when
the compile finished (seconds later), left an empty ``--out`` behind, and could crash the
interpreter on its way out (rc 139 in the report that found it).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEP_DONE = r"compiling the generation step \(.*\)… [0-9.]+ s\n"


def _run_until(tmp_path, pattern, signals, delay=0.3, generations=300, wait=None, cache=None):
    """Start the demo (N 8), send ``signals`` once stderr matches ``pattern`` (or after ``wait``
    seconds), return ``(rc, stderr after the first signal, seconds from it to the exit, out)``.

    ``cache``: the compile cache folder (default: a fresh one, so every phase really compiles)."""
    out = str(tmp_path / "out")
    cmd = [sys.executable, "-m", "mppn_jax", "run", "--out", out, "--population-size", "8",
           "--generations", str(generations), "--compile-cache", str(cache or tmp_path / "cache")]
    env = {**os.environ, "MPPN_JAX_CPU_DEVICES": "1"}
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    seen = b""
    if wait is not None:
        time.sleep(wait)
    else:
        while not re.search(pattern.encode(), seen):
            ch = p.stderr.read(1)
            assert ch, f"the run ended before {pattern!r}: {seen.decode()[-400:]}"
            seen += ch
        time.sleep(delay)
    t0 = time.perf_counter()
    for i, s in enumerate(signals):
        if i:
            time.sleep(0.2)
        p.send_signal(s)
    rest = p.stderr.read()
    rc = p.wait(timeout=120)
    return rc, seen.decode(errors="replace"), rest.decode(errors="replace"), time.perf_counter() - t0, out


def _clean(rc, after, sig):
    assert rc == 128 + sig, (rc, after)  # not -11 / 139: no crash
    assert "Traceback" not in after and "Segmentation" not in after, after
    assert signal.Signals(sig).name in after, after


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_importing_exits_at_once(tmp_path, sig):
    rc, before, after, took, out = _run_until(tmp_path, None, [sig], wait=0.3)
    assert "compiling" not in before + after.split(signal.Signals(sig).name)[0]  # the phase it meant
    _clean(rc, after, sig)
    assert took < 3 and not os.path.exists(out)


@pytest.mark.parametrize("phase,sig", [("initial population", signal.SIGINT), ("generation step", signal.SIGTERM),
                                       ("generation step", signal.SIGINT)])
def test_a_signal_during_a_compile_exits_at_once_and_leaves_nothing(tmp_path, phase, sig):
    rc, before, after, took, out = _run_until(tmp_path, f"compiling the {phase}", [sig], delay=0.5)
    assert "… " not in before.split(f"compiling the {phase}")[-1], "the compile had finished before the signal"
    # The compile is not waited for: its closing "… N s" never prints (today's code printed it
    # and exited only then).
    assert not re.search(r"… [0-9.]+ s", after), after
    _clean(rc, after, sig)
    assert took < 3, f"waited {took:.1f} s for the compile"  # today's code waited for it
    assert not os.path.exists(out)  # an interrupted start leaves no folder behind
    name = signal.Signals(sig).name
    tail = after[after.index(name):]
    assert len([line for line in tail.splitlines() if line.strip()]) == 1, after  # one line from the signal on


@pytest.fixture(scope="module")
def loop_cache(tmp_path_factory):
    """One compile cache for the two tests that signal inside the loop: the second loads what the
    first compiled (their signals come after the compiles, so a warm cache changes nothing)."""
    return tmp_path_factory.mktemp("loop-cache")


def test_a_signal_in_the_loop_stops_at_a_chunk_and_writes_a_resumable_run(tmp_path, loop_cache):
    rc, _, after, took, out = _run_until(tmp_path, STEP_DONE, [signal.SIGINT], delay=0.5, cache=loop_cache)
    _clean(rc, after, signal.SIGINT)
    assert "resume with: python -m mppn_jax run --resume" in after
    final = json.load(open(os.path.join(out, "results.json")))["final"]
    assert final["interrupted"] and final["signal"] == "SIGINT" and 0 < final["generations"] < 300
    assert os.path.exists(os.path.join(out, "checkpoint.npz"))


def test_a_second_signal_aborts_at_once_with_one_line(tmp_path, loop_cache):
    rc, _, after, took, out = _run_until(tmp_path, STEP_DONE, [signal.SIGINT, signal.SIGINT], delay=0.3,
                                         cache=loop_cache)
    _clean(rc, after, signal.SIGINT)
    assert "aborting at once" in after and took < 5, (took, after)


def test_a_signal_while_the_results_are_written_keeps_them_complete(tmp_path):
    rc, _, after, took, out = _run_until(tmp_path, r"20/20 \[", [signal.SIGTERM], delay=0.0, generations=20)
    _clean(rc, after, signal.SIGTERM)
    doc = json.load(open(os.path.join(out, "results.json")))
    assert doc["final"]["generations"] == 20 and not doc["final"]["interrupted"]
