"""Defaults that use the machine (issue 16 items 7 and 9).

- ``import mppn_jax`` gives JAX's CPU backend one device per core, unless the user chose a
  count (``XLA_FLAGS``, ``MPPN_JAX_CPU_DEVICES``) or JAX has started; checked in fresh
  processes against ``os.sched_getaffinity``.
- ``backend="auto"`` (the default) is MuJoCo C on a CPU, and results name the backend used.
- Long compiles announce themselves in the progress output, cached ones do not.
- Importing the envs prints neither MJX's "Failed to import warp" lines nor MuJoCo's
  ``settotalmass`` deprecation, and the model loaded without that attribute is, array for
  array, the one MuJoCo's compiler builds from the brax file with it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

import envs
from envs.mujoco_base import brax_asset, load_model
from mppn_jax import Config, ConfigError, evolve, zdt1
from mppn_jax.runner.build import resolve_defaults
from mppn_jax.runner.compile import CompileCache

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MUJOCO_ENVS = ("mp_halfcheetah", "mp_hopper", "mp_walker", "mp_swimmer", "mp_pusher", "mp_humanoid")


def _start(code, **env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MPPN_JAX_CPU_DEVICES")}
    env.update(env_changes)
    return subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(p):
    out, err = p.communicate(timeout=600)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def _python(code, **env_changes):
    return _finish(_start(code, **env_changes))


COUNT = "import mppn_jax, jax; print(jax.local_device_count())"


def test_one_cpu_device_per_core_unless_the_user_chose():
    cores = len(os.sched_getaffinity(0))
    started = {  # all at once: each is an import, mostly waiting on the disk and one core
        "default": _start(COUNT),
        "env var": _start(COUNT, MPPN_JAX_CPU_DEVICES="1"),
        "xla flag wins": _start(COUNT, MPPN_JAX_CPU_DEVICES="1", XLA_FLAGS="--xla_force_host_platform_device_count=3"),
        "jax started first": _start("import jax; jax.numpy.zeros(1); " + COUNT),
        "jax config wins": _start("import jax; jax.config.update('jax_num_cpu_devices', 3); " + COUNT),
    }
    runs = {name: _finish(p) for name, p in started.items()}
    for name, r in runs.items():
        assert r.returncode == 0, (name, r.stderr[-2000:])
    got = {name: int(r.stdout.strip().splitlines()[-1]) for name, r in runs.items()}
    assert got == {"default": cores, "env var": 1, "xla flag wins": 3, "jax started first": 1, "jax config wins": 3}


def test_bad_device_count_is_refused_in_one_line():
    r = _python("import mppn_jax", MPPN_JAX_CPU_DEVICES="two")
    assert r.returncode != 0
    assert r.stderr.strip().splitlines()[-1].endswith(
        "MPPN_JAX_CPU_DEVICES: got 'two'; allowed: an integer >= 1 (CPU devices; unset: one per core)")


def test_auto_backend_is_mujoco_c_on_cpu_and_results_name_it():
    assert envs.make("mp_hopper").backend == "mujoco"
    assert envs.make("mp_hopper", backend="auto").backend == "mujoco"
    assert envs.make("mp_hopper", backend="mjx").backend == "mjx"
    assert resolve_defaults(Config(env="mp_hopper")).env_options["backend"] == "mujoco"
    assert resolve_defaults(Config(env="mp_hopper", env_options={"backend": "mjx"})).env_options["backend"] == "mjx"
    assert resolve_defaults(Config(env="mp_cargorobot")).env_options == {}
    with pytest.raises(ConfigError, match=r"backend.*auto, mjx, mujoco"):
        envs.make("mp_hopper", backend="warp")


def test_resolved_config_names_the_physics_and_old_checkpoints_keep_theirs(tmp_path):
    """Configs record the solver preset as well as the backend; a checkpoint written before
    either default changed (no ``backend``, no ``solver_preset``) reads back as what it ran on:
    MJX with the "fast" settings, so a resume neither switches physics nor is refused."""
    from mppn_jax.runner import checkpoint as ckpt

    assert resolve_defaults(Config(env="mp_hopper")).env_options == {"backend": "mujoco", "solver_preset": "faithful"}
    fast = resolve_defaults(Config(env="mp_hopper", env_options={"solver_preset": "fast"}))
    assert fast.env_options["solver_preset"] == "fast"
    old = Config(env="mp_hopper", population_size=4, horizon=5, generations=1).to_dict()
    assert old["env_options"] == {}
    path = str(tmp_path / "checkpoint.npz")
    np.savez(path, config_json=np.array(json.dumps(old)), loop_key=np.zeros(2, np.uint32),
             **{"state/.generation": np.array(1)})
    header = ckpt.read_header(path)
    assert header["config"]["env_options"] == {"backend": "mjx", "solver_preset": "fast"}
    assert resolve_defaults(Config.from_dict(header["config"])).env_options == header["config"]["env_options"]


def test_compile_phases_are_shown_once(capsys):
    cache, problem = CompileCache(), zdt1(num_params=3)
    config = Config(env="zdt1", population_size=8, archive_size=8, generations=2, progress=True)
    evolve(config, problem=problem, cache=cache)
    first = capsys.readouterr().err
    evolve(config.replace(seed=1), problem=problem, cache=cache)
    second = capsys.readouterr().err
    assert "compiling the initial population…" in first
    assert "compiling the generation step (mppn, N = 8, zdt1" in first
    assert "compiling" not in second


def test_no_warp_or_settotalmass_lines():
    r = _python("import mppn_jax, envs; envs.make('mp_halfcheetah', backend='mjx'); print('ok')")
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout + r.stderr
    assert "ok" in r.stdout
    assert "warp" not in out and "settotalmass" not in out, out


@pytest.mark.parametrize("name", MUJOCO_ENVS)
def test_model_is_the_compilers(name):
    env_cls = type(envs.make(name, backend="mjx"))
    ours = load_model(env_cls.xml, {})
    theirs = mujoco.MjModel.from_xml_path(brax_asset(env_cls.xml))  # with settotalmass where the file has it
    for field in dir(theirs):
        a = getattr(theirs, field)
        if not field.startswith("_") and isinstance(a, np.ndarray):
            np.testing.assert_array_equal(getattr(ours, field), a, err_msg=f"{name}.{field}")
