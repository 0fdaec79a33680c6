"""Ctrl-C, SIGTERM and kill -9 (issue 14): real signals sent to a real ``python -m mppn_jax run``.

- One SIGINT / SIGTERM: the loop stops at the next generation boundary, writes the checkpoint
  and the results of the generations done (``interrupted: true``), prints how to resume and exits
  128 + signal; resuming gives what an uninterrupted run gives, bitwise.
- A second signal ends the process at once.
- kill -9 at a random moment, then resume from the last checkpoint: bitwise equal to the
  uninterrupted run, on MP-CargoRobot and on MP-HalfCheetah with the ``mujoco`` backend.
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mppn_jax.runner.config import Config

# Child processes end to end: runs in CI; `-m "not slow"` skips it locally (docs/performance.md).
pytestmark = pytest.mark.slow

evolve_mod = importlib.import_module("mppn_jax.evolve")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ZDT1 = ["--env", "zdt1", "--population-size", "16", "--generations", "1000000", "--checkpoint-every", "25"]


def _start(args, out):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return subprocess.Popen([sys.executable, "-m", "mppn_jax", "run", *args, "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path, proc, timeout=600.0):
    t0 = time.monotonic()
    while not os.path.exists(path):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, f"{path} never appeared"
        time.sleep(0.05)


def _uninterrupted(results, generations):
    config = Config.from_dict({**results["config"], "generations": generations, "progress": False})
    return evolve_mod.evolve(config)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_one_signal_stops_at_a_generation_boundary_and_saves(tmp_path, signum):
    out = tmp_path / "run"
    proc = _start(ZDT1 + ["--no-progress"], out)
    _wait_for(out / "checkpoint.npz", proc)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line and "warp" not in line]
    assert f"resume with: python -m mppn_jax run --resume {out}/checkpoint.npz" in lines[-1]
    results = json.loads((out / "results.json").read_text())
    done = results["final"]["generations"]
    assert results["final"]["interrupted"] is True and results["final"]["signal"] == signal.Signals(signum).name
    assert 25 <= done < 1_000_000 and len(results["history"]["mphv"]) == done
    if signum != signal.SIGINT:
        return  # one handler serves both signals: the resume below is checked once
    # the checkpoint holds the generations done, not the last periodic one
    code = subprocess.run([sys.executable, "-m", "mppn_jax", "run", "--resume", str(out / "checkpoint.npz"),
                           "--generations", str(done + 3), "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["final"]["interrupted"] is False and resumed["timing"]["generations_run"] == 3
    full = _uninterrupted(results, done + 3)
    np.testing.assert_array_equal(np.array(resumed["history"]["mphv"]), full.history["mphv"])
    np.testing.assert_array_equal(np.array(resumed["front"]["objectives"]), full.front_objectives)


def test_a_second_signal_aborts_at_once(tmp_path):
    out = tmp_path / "run"
    proc = _start(ZDT1 + ["--no-progress"], out)
    _wait_for(out / "checkpoint.npz", proc)
    proc.send_signal(signal.SIGINT)
    # wait until the first one is handled (its one line), then send the second while the
    # results are being written (the front's compile and the plots take seconds)
    line = ""
    while "stopping at the next chunk boundary" not in line:
        line = proc.stderr.readline()
        assert line or proc.poll() is None, "exited before the first signal was reported"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    # Ended at once with one line (mppn_jax/runner/signals.py), not by a clean exit after the results.
    assert proc.returncode == 128 + signal.SIGINT
    assert "SIGINT: aborting at once; the last checkpoint stands" in err and "Traceback" not in err


@pytest.mark.parametrize("env_args,generations", [
    (["--env", "mp_cargorobot", "--population-size", "8", "--horizon", "20"], 200_000),
    # test_distributed's and test_sharding's MP-HalfCheetah shape (N = 16, T = 50), two devices:
    # the suite compiles that program once and the three files load it from its cache
    (["--env", "mp_halfcheetah", "--backend", "mujoco", "--population-size", "16", "--horizon", "50"], 200_000),
], ids=["cargorobot", "halfcheetah-mujoco"])
def test_kill_9_then_resume_is_bitwise_the_uninterrupted_run(tmp_path, env_args, generations):
    out = tmp_path / "run"
    proc = _start(env_args + ["--generations", str(generations), "--checkpoint-every", "1", "--no-progress"], out)
    _wait_for(out / "checkpoint.npz", proc)
    delay = float(np.random.default_rng().uniform(0.0, 1.0))
    time.sleep(delay)
    proc.kill()  # SIGKILL: no handler runs, whatever was being written is cut off
    proc.communicate(timeout=60)
    from mppn_jax.runner.checkpoint import read_header

    header = read_header(str(out / "checkpoint.npz"))  # atomic writes: always a whole checkpoint
    done = header["generation"]
    assert 1 <= done < generations, (delay, done)
    target = done + 2
    res = subprocess.run([sys.executable, "-m", "mppn_jax", "run", "--resume", str(out / "checkpoint.npz"),
                          "--generations", str(target), "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    resumed = json.loads((out / "results.json").read_text())
    full = _uninterrupted(resumed, target)
    msg = f"killed after {delay:.2f} s at generation {done}"
    for k in ("mphv", "population_hv", "epsilon"):
        np.testing.assert_array_equal(np.array(resumed["history"][k]), full.history[k], err_msg=f"{k}; {msg}")
    np.testing.assert_array_equal(np.array(resumed["front"]["objectives"]), full.front_objectives, err_msg=msg)
    with np.load(out / "front.npz") as f:
        np.testing.assert_array_equal(f["params"], full.front_params, err_msg=msg)
