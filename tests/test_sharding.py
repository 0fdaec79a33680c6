"""1 device and 2 (forced host) devices give the same results.

Runs in subprocesses because XLA's host device count is fixed when jax starts. Stated
tolerance: bitwise for the pure-JAX envs and the ``mujoco`` backend, at the demo's size
(MP-CargoRobot, N = 64, observation normalisation on; 40 generations) and on MP-HalfCheetah
``mujoco`` (N = 16, G = 5, T = 50): every float sum and broadcast division the selection
reads goes through ``mppn_jax.core.numerics``, which rounds alike in every compile; for MJX rollouts (MP-Hopper, N = 8, T = 5) XLA partitions the batched
contact/constraint math differently per device, and float32 episode means agree to 1e-4.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

# Child processes end to end: runs in CI; `-m "not slow"` skips it locally (docs/performance.md).
pytestmark = pytest.mark.slow

EVOLVE = r"""
import json, sys, jax
from mppn_jax import Config, evolve
from mppn_jax.cli import DEMO
# The README's demo (mp_cargorobot, N = 64, obs_norm on) for 40 of its 300 generations: every
# generation's metrics are compared, the full length ran 4 minutes of the suite's time.
r = evolve(Config(**{**DEMO, "generations": 40}, progress=False))
print(json.dumps({"devices": jax.local_device_count(), "fitness": r.fitness.tolist(),
                  "population": r.population.tolist(), "mphv": r.history["mphv"].tolist(),
                  "population_hv": r.history["population_hv"].tolist(), "epsilon": r.history["epsilon"].tolist(),
                  "front": r.front_objectives.tolist(), "consensus": r.consensus_indices.tolist()}))
"""

EVALUATE = r"""
import json, jax, envs
from mppn_jax.rl.rollout import env_problem
# MP-Hopper: floor contacts from the first step, and the smallest such MJX program to trace
# (MP-HalfCheetah's took 56 s of CPU per process here, MP-Hopper's 41 s)
problem = env_problem(envs.make("mp_hopper", backend="mjx"), horizon=5, hidden_sizes=(16,))
params = problem.init(jax.random.PRNGKey(0), 8)
key = jax.random.PRNGKey(1)
# a tolerance check: the cheap optimisation level (tests/mjx_probe.py)
from tests.mjx_probe import FAST_COMPILE
f = jax.jit(problem.evaluate).lower(key, params).compile(compiler_options=FAST_COMPILE)(key, params)
print(json.dumps({"devices": jax.local_device_count(), "fitness": f.tolist()}))
"""


def _run_on_one_and_two_devices(script):
    """The script's last JSON line with 1 and with 2 devices; both processes run at once (most
    of their time is single-threaded compilation)."""
    flags = os.environ.get("XLA_FLAGS", "")
    procs = []
    for devices in (1, 2):
        env_vars = {**os.environ, "XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={devices}".strip()}
        procs.append(subprocess.Popen([sys.executable, "-c", script], env=env_vars, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    results = []
    for p in procs:
        out, err = p.communicate(timeout=1200)
        assert p.returncode == 0, err[-3000:]
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results


def test_evolve_is_bitwise_identical_on_one_and_two_devices():
    one, two = _run_on_one_and_two_devices(EVOLVE)
    assert one["devices"] == 1 and two["devices"] == 2
    for k in ("fitness", "population", "mphv", "population_hv", "epsilon", "front", "consensus"):
        np.testing.assert_array_equal(np.array(one[k]), np.array(two[k]), err_msg=k)


def test_mjx_rollout_agrees_on_one_and_two_devices():
    one, two = _run_on_one_and_two_devices(EVALUATE)
    assert one["devices"] == 1 and two["devices"] == 2
    np.testing.assert_allclose(np.array(one["fitness"]), np.array(two["fitness"]), rtol=1e-4, atol=1e-4)


NATIVE = r"""
import json, jax
from mppn_jax import Config, evolve
# test_distributed's MP-HalfCheetah shape (N = 16, T = 50): its one-process, two-device run is
# this two-device program, so whichever file runs second loads it from the suite's cache
r = evolve(Config(env="mp_halfcheetah", env_options={"backend": "mujoco"}, population_size=16, generations=5,
                  horizon=50, progress=False))
print(json.dumps({"devices": jax.local_device_count(), "fitness": r.fitness.tolist(),
                  "population": r.population.tolist(), "shardable": r.problem.shardable,
                  "population_hv": r.history["population_hv"].tolist(), "epsilon": r.history["epsilon"].tolist()}))
"""


def test_mujoco_backend_splits_over_devices_with_identical_results():
    """Through the FFI, the host-stepped backend is split over the devices like MJX (each steps
    its members on its share of the threads); MuJoCo's batch is bit-identical at any batching
    and thread count, so results do not depend on the device count."""
    one, two = _run_on_one_and_two_devices(NATIVE)
    assert two["devices"] == 2 and two["shardable"] is True
    for k in ("fitness", "population", "population_hv", "epsilon"):
        np.testing.assert_array_equal(np.array(one[k]), np.array(two[k]), err_msg=k)
