"""1 device and 2 (forced host) devices give the same results.

Runs in subprocesses because XLA's host device count is fixed when jax starts. Stated
tolerance: bitwise for the pure-JAX envs, with observation normalisation on (MP-CargoRobot's
default) and therefore its statistics merged across the devices' members; for MJX rollouts XLA partitions the batched
contact/constraint math differently per device, and float32 episode means agree to 1e-4.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

EVOLVE = r"""
import json, sys, jax
from mppn_jax import Config, evolve
r = evolve(Config(env="mp_cargorobot", population_size=8, generations=3, horizon=10,  # obs_norm on (its default)
                  hidden_sizes=(16,), archive_size=16, progress=False))
print(json.dumps({"devices": jax.local_device_count(), "fitness": r.fitness.tolist(),
                  "population": r.population.tolist(), "mphv": r.history["mphv"].tolist()}))
"""

EVALUATE = r"""
import json, jax, envs
from mppn_jax.rollout import env_problem
problem = env_problem(envs.make("mp_halfcheetah"), horizon=5, hidden_sizes=(16,))
params = problem.init(jax.random.PRNGKey(0), 8)
f = jax.jit(problem.evaluate)(jax.random.PRNGKey(1), params)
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
    for k in ("fitness", "population", "mphv"):
        np.testing.assert_array_equal(np.array(one[k]), np.array(two[k]), err_msg=k)


def test_mjx_rollout_agrees_on_one_and_two_devices():
    one, two = _run_on_one_and_two_devices(EVALUATE)
    assert one["devices"] == 1 and two["devices"] == 2
    np.testing.assert_allclose(np.array(one["fitness"]), np.array(two["fitness"]), rtol=1e-4, atol=1e-4)


NATIVE = r"""
import json, jax
from mppn_jax import Config, evolve
r = evolve(Config(env="mp_halfcheetah", env_options={"backend": "mujoco"}, population_size=4, generations=2,
                  horizon=10, hidden_sizes=(8,), archive_size=8, progress=False))
print(json.dumps({"devices": jax.local_device_count(), "fitness": r.fitness.tolist(),
                  "population": r.population.tolist(), "shardable": r.problem.info["shardable"]}))
"""


def test_mujoco_backend_splits_over_devices_with_identical_results():
    """Through the FFI, the host-stepped backend is split over the devices like MJX (each steps
    its members on its share of the threads); MuJoCo's batch is bit-identical at any batching
    and thread count, so results do not depend on the device count."""
    one, two = _run_on_one_and_two_devices(NATIVE)
    assert two["devices"] == 2 and two["shardable"] is True
    for k in ("fitness", "population"):
        np.testing.assert_array_equal(np.array(one[k]), np.array(two[k]), err_msg=k)
