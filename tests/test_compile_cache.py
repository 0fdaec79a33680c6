"""JAX's persistent compilation cache across processes (docs/performance.md, "Start-up").

Oracles: JAX's own cache-hit events (``/jax/compilation_cache/cache_hits``) and the results of
the process that compiled. The ``mujoco`` backend's programs carry the FFI stepper id as an
attribute; an id drawn per process made every program unique to its process, so a second
process could never load one. The id is now a key of the model's content
(``envs.mujoco_native.stepper_id``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

COMPILE_MUJOCO = r"""
import json, jax
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("/cache_hits") else None)
import envs
from mppn_jax.rl.rollout import env_problem
problem = env_problem(envs.make("mp_halfcheetah", backend="mujoco"), horizon=5, hidden_sizes=(8,))
params = problem.init(jax.random.PRNGKey(0), 4)
key = jax.random.PRNGKey(1)
before = len(hits)
fn = jax.jit(problem.evaluate).lower(key, params).compile()
print(json.dumps({"hits": len(hits) - before, "call": problem.env.native.call,
                  "fitness": jax.device_get(fn(key, params)).tolist()}))
"""


def _python(code, cache):
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_mujoco_backend_program_from_the_cache(tmp_path):
    first = _python(COMPILE_MUJOCO, tmp_path)
    assert first["call"] == "ffi"  # the FFI path, whose programs name the stepper
    assert first["hits"] == 0 and os.listdir(tmp_path)
    second = _python(COMPILE_MUJOCO, tmp_path)
    assert second["hits"] == 1, "the second process compiled the MuJoCo-backend program again"
    np.testing.assert_array_equal(np.array(second["fitness"]), np.array(first["fitness"]))


def test_equal_models_share_one_stepper_id_and_other_content_gets_another():
    import mujoco

    from envs.mujoco_base import brax_asset
    from envs.mujoco_native import NativeStepper, stepper_id

    path = brax_asset("half_cheetah.xml")
    a, b = mujoco.MjModel.from_xml_path(path), mujoco.MjModel.from_xml_path(path)
    assert stepper_id(a, 5, ("qpos",)) == stepper_id(b, 5, ("qpos",))
    assert stepper_id(a, 5, ("qpos",)) != stepper_id(a, 4, ("qpos",))
    assert stepper_id(a, 5, ("qpos",)) != stepper_id(a, 5, ("qpos", "xpos"))
    b.opt.timestep *= 2
    assert stepper_id(a, 5, ("qpos",)) != stepper_id(b, 5, ("qpos",))
    # Two steppers of one content share the handlers' registration: dropping one leaves the
    # other working (the registration is counted).
    import gc

    import jax
    import jax.numpy as jnp

    first, second = NativeStepper(a, 5, ("qpos",), nthread=1), NativeStepper(a, 5, ("qpos",), nthread=1)
    assert first.call == second.call == "ffi" and first._ffi_id == second._ffi_id
    del first
    gc.collect()
    qpos = jnp.asarray(np.tile(a.qpos0, (2, 1)), jnp.float32)
    data = jax.jit(jax.vmap(second.reset))(qpos, jnp.zeros((2, a.nv), jnp.float32))
    np.testing.assert_array_equal(np.asarray(data.physics.qpos), np.tile(a.qpos0, (2, 1)).astype(np.float32))


RUN = ["-m", "mppn_jax", "run", "--env", "zdt1", "--population-size", "8", "--generations", "3", "--no-progress"]


def _cli(args, out, **env_changes):
    env = {**{k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}, **env_changes}
    p = subprocess.run([sys.executable, *RUN, *args, "--out", str(out)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    with open(os.path.join(out, "results.json")) as fh:
        return json.load(fh)


def test_the_cli_caches_its_compiles_by_default_and_not_when_told(tmp_path):
    # Two runs end to end: by default the documented folder fills; --no-compile-cache writes none.
    home = tmp_path / "home"
    _cli([], tmp_path / "a", MPPN_JAX_CACHE=str(home))
    assert len(os.listdir(home / "xla")) > 0  # the documented default: $MPPN_JAX_CACHE/xla
    _cli(["--no-compile-cache"], tmp_path / "d", MPPN_JAX_CACHE=str(tmp_path / "other"))
    assert not os.path.exists(tmp_path / "other" / "xla")


def test_compile_cache_dir_reaches_jax_before_the_run(tmp_path, monkeypatch):
    """``--compile-cache DIR`` is the folder handed to the cache before the run starts (in this
    process, the run stubbed: the folder itself is the one tested above)."""
    import importlib

    from mppn_jax import cli
    from mppn_jax.runner import persistent_cache
    from mppn_jax.runner.config import ConfigError

    seen = []
    monkeypatch.setattr(persistent_cache, "enable", lambda path=None, **kw: seen.append(("enable", path)))

    def fake_evolve(config, **kw):
        seen.append(("evolve", config.env))
        raise ConfigError("stop here")

    monkeypatch.setattr(importlib.import_module("mppn_jax.evolve"), "evolve", fake_evolve)
    chosen = str(tmp_path / "chosen")
    assert cli.main(["run", *RUN[3:], "--compile-cache", chosen, "--out", str(tmp_path / "c")]) == 2
    assert seen == [("enable", chosen), ("evolve", "zdt1")]
    seen.clear()
    assert cli.main(["run", *RUN[3:], "--out", str(tmp_path / "c")]) == 2
    assert seen == [("enable", None), ("evolve", "zdt1")]  # None: the default folder, unless one is set
