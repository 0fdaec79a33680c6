"""``backend="mujoco"``: the callback is functional, deterministic and complete.

Oracles: a persistent ``MjData`` stepped continuously in MuJoCo C (what the callback must
reproduce from the state it is handed), and the same computation batched differently.
Agreement with MJX and with the per-env C oracle is in ``tests/test_mujoco_envs.py``.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from mppn_jax import Config, evolve
from envs.mujoco_base import brax_asset
from envs.mujoco_native import _slice
from mppn_jax.runner.config import ConfigError

ENV = "mp_halfcheetah"  # contacts, a truncated solver (4 iterations): the warm start matters


@pytest.fixture(scope="module")
def env():
    return envs.make(ENV, backend="mujoco", nthread=2)


def _starts(env, n):
    q, v = jax.vmap(env.sample_initial)(jax.random.split(jax.random.PRNGKey(0), n))
    return np.asarray(q), np.asarray(v)


def _ctrl(env, n, t, seed=1):
    a = np.random.default_rng(seed).uniform(-1, 1, (t, n, env.action_size)).astype(np.float32)
    return np.asarray(env.ctrl_from_action(a))


def test_host_steps_match_a_persistent_mjdata(env):
    """Ten control steps through the JAX-held state equal continuous C stepping, bit for bit
    (so the whole state, warm start included, travels in the arrays)."""
    q, v = _starts(env, 3)
    ctrl = _ctrl(env, 3, 10)
    raw, _ = env.native.reset_host(q, v)
    for t in range(10):
        raw, (qpos, qvel) = env.native.step_host(raw, ctrl[t])
    m = env.mj_model
    for j in range(3):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q[j], v[j]
        mujoco.mj_forward(m, d)
        for t in range(10):
            d.ctrl[:] = ctrl[t, j]
            mujoco.mj_step(m, d, env.frame_skip)
        state = raw[j].view(np.float64)
        np.testing.assert_array_equal(state[1 : 1 + m.nq], d.qpos)
        np.testing.assert_array_equal(state[1 + m.nq : 1 + m.nq + m.nv], d.qvel)
        np.testing.assert_array_equal(qpos[j], d.qpos.astype(np.float32))


def test_without_the_warm_start_results_differ(env):
    """The warm start is part of the state: dropping it changes the next step (so the test
    above could fail if the callback lost it)."""
    q, v = _starts(env, 8)
    ctrl = _ctrl(env, 8, 11)
    raw, _ = env.native.reset_host(q, v)
    for t in range(10):  # until feet touch the floor (without contacts the solve is exact)
        raw, _ = env.native.step_host(raw, ctrl[t])
    cold = raw.copy().view(np.float64)
    warm_slice = _slice(env.mj_model, mujoco.mjtState.mjSTATE_WARMSTART)
    assert np.any(cold[:, warm_slice] != 0)
    cold[:, warm_slice] = 0.0
    a, _ = env.native.step_host(raw, ctrl[10])
    b, _ = env.native.step_host(cold.view(np.uint32), ctrl[10])
    assert not np.array_equal(a, b)


def test_call_order_thread_count_and_batching_do_not_matter(env):
    q, v = _starts(env, 6)
    ctrl = _ctrl(env, 6, 1)[0]
    raw, _ = env.native.reset_host(q, v)
    first, _ = env.native.step_host(raw, ctrl)
    env.native.step_host(raw[::-1].copy(), ctrl[::-1].copy())  # other work in between
    again, _ = env.native.step_host(raw, ctrl)
    np.testing.assert_array_equal(first, again)
    single = envs.make(ENV, backend="mujoco", nthread=1)
    np.testing.assert_array_equal(single.native.step_host(raw, ctrl)[0], first)
    one_by_one = np.stack([env.native.step_host(raw[j], ctrl[j])[0] for j in range(6)])
    np.testing.assert_array_equal(one_by_one, first)


def test_jit_vmap_eager_agree_with_host_batch(env):
    """Up to the float32 rounding of the action-to-ctrl map (XLA may fuse it differently)."""
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    actions = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (4, env.action_size)), jnp.float32)
    s = jax.jit(jax.vmap(env.reset))(keys)
    s1 = jax.jit(jax.vmap(env.step))(s, actions)
    raw, _ = env.native.step_host(np.asarray(s.data.raw), np.asarray(jax.vmap(env.ctrl_from_action)(actions)))
    n = 1 + env.mj_model.nq + env.mj_model.nv
    f64 = lambda r: np.asarray(r).view(np.float64)[..., :n]  # noqa: E731  time, qpos, qvel
    np.testing.assert_allclose(f64(s1.data.raw), f64(raw), rtol=1e-5, atol=1e-6)
    eager = env.step(jax.tree.map(lambda x: x[1], s), actions[1])
    np.testing.assert_allclose(f64(eager.data.raw), f64(raw[1]), rtol=1e-5, atol=1e-6)
    assert not np.array_equal(f64(s1.data.raw), f64(s.data.raw))


TINY = dict(env=ENV, env_options={"backend": "mujoco"}, population_size=4, generations=2, horizon=10,
            hidden_sizes=(8,), archive_size=8, progress=False)


def test_tiny_evolve_same_seed_same_result():
    a, b = evolve(Config(**TINY)), evolve(Config(**TINY))
    assert a.fitness.shape == (4, 4) and np.all(np.isfinite(a.fitness))
    np.testing.assert_array_equal(a.fitness, b.fitness)
    np.testing.assert_array_equal(a.history["mphv"], b.history["mphv"])
    c = evolve(Config(**{**TINY, "seed": 1}))
    assert not np.array_equal(a.fitness, c.fitness)
    # results.json records the solver settings the run stepped: the default preset's, the XML's
    # Newton iterations with the line search capped at 8 (docs/fidelity.md §3).
    solver = a.to_json()["problem"]["solver"]
    xml = mujoco.MjModel.from_xml_path(brax_asset(envs.make(ENV, solver_preset="xml").xml)).opt
    assert solver["preset"] == "faithful" and (solver["iterations"], solver["ls_iterations"]) == (xml.iterations, 8)
    assert xml.ls_iterations == 50  # the XML's own cap, which faithful lowers


@pytest.mark.parametrize("options, needle", [
    ({"backend": "warp"}, "backend: got 'warp'; allowed: auto, mjx, mujoco"),
    ({"backend": "mujoco", "nthread": 0}, "nthread: got 0"),
    ({"backend": "mujoco", "native_call": "ctypes"}, "native_call: got 'ctypes'; allowed: auto, ffi, callback"),
])
def test_bad_backend_options_are_rejected_before_compiling(options, needle):
    with pytest.raises(ConfigError, match="config.env_options") as e:
        evolve(Config(**{**TINY, "env_options": options}))
    assert needle in str(e.value)


def test_rne_sensor_model_keeps_the_physics_and_fills_cfrc_ext():
    """MuJoCo C fills ``cfrc_ext`` only for sensors that need it: the humanoid's native model
    carries one accelerometer, which must not change the dynamics and must give what an explicit
    ``mj_rnePostConstraint`` after ``mj_step`` gives (the oracle's and Gymnasium's reading)."""
    from envs.humanoid import Humanoid
    from envs.mujoco_base import load_model

    opts = Humanoid.solver_presets["fast"]  # fewest iterations: contacts resolved least, the hardest case
    plain, probed = load_model(Humanoid.xml, opts), load_model(Humanoid.xml, opts, rne_sensor=True)
    assert plain.nsensor == 0 and probed.nsensor == 1
    a, b = mujoco.MjData(plain), mujoco.MjData(probed)
    mujoco.mj_forward(plain, a)
    mujoco.mj_forward(probed, b)
    ctrl = np.random.default_rng(3).uniform(-0.4, 0.4, (15, plain.nu))
    touched = False
    for c in ctrl:
        a.ctrl[:] = b.ctrl[:] = c
        mujoco.mj_step(plain, a, 5)
        mujoco.mj_rnePostConstraint(plain, a)
        mujoco.mj_step(probed, b, 5)
        np.testing.assert_array_equal(b.qpos, a.qpos)
        np.testing.assert_array_equal(b.cfrc_ext, a.cfrc_ext)
        touched |= bool(np.any(a.cfrc_ext != 0))
    assert touched  # the feet reached the floor, so the comparison covered contact forces
    with pytest.raises(ValueError, match="rne_postconstraint"):
        from envs.mujoco_native import NativeStepper

        NativeStepper(plain, 5, ("qpos", "cfrc_ext"), rne_postconstraint=True)


def test_reset_normalises_quaternions_as_mujoco_does():
    """The humanoid's noisy reset quaternion is normalised (as ``mjx.forward`` does), with
    MuJoCo's own ``mj_normalizeQuat`` as the oracle; other coordinates pass through."""
    hum = envs.make("mp_humanoid", backend="mujoco", nthread=2)
    m = hum.native.model
    q = (m.qpos0 + np.random.default_rng(4).uniform(-0.1, 0.1, (5, m.nq))).astype(np.float32)
    raw, _ = hum.native.reset_host(q, np.zeros((5, m.nv), np.float32))
    qpos = raw.view(np.float64)[:, 1 : 1 + m.nq]
    for j in range(5):
        expected = q[j].astype(np.float64)
        mujoco.mj_normalizeQuat(m, expected)
        np.testing.assert_array_equal(qpos[j], expected)
    assert np.any(np.abs(np.linalg.norm(q[:, 3:7], axis=1) - 1) > 1e-3)  # the input was not unit


# ---- the FFI handlers (envs/native_ffi.cc) --------------------------------------------------

def _trajectory(env, n=5, t=8):
    """Reset and ``t`` control steps of ``n`` members under jit(vmap), every State leaf."""
    keys = jax.random.split(jax.random.PRNGKey(5), n)
    actions = jnp.asarray(np.random.default_rng(6).uniform(-1, 1, (t, n, env.action_size)), jnp.float32)
    s = jax.jit(jax.vmap(env.reset))(keys)
    step = jax.jit(jax.vmap(env.step))
    out = [s]
    for k in range(t):
        s = step(s, actions[k])
        out.append(s)
    return [np.asarray(x) for s in out for x in jax.tree.leaves(s)]


@pytest.mark.parametrize("name", ["mp_halfcheetah", "mp_humanoid"])  # contacts; cfrc_ext + quaternions
def test_ffi_handlers_equal_the_batch_callback_bitwise(name):
    """The C++ handlers against ``mujoco.batch.Batch`` behind ``pure_callback`` (itself checked
    against a persistent ``MjData`` above): every state leaf, reset and steps, bit for bit."""
    ffi = envs.make(name, backend="mujoco", nthread=2, native_call="ffi")
    callback = envs.make(name, backend="mujoco", nthread=2, native_call="callback")
    assert ffi.native.call == "ffi" and callback.native.call == "callback"
    a, b = _trajectory(ffi), _trajectory(callback)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_split_devices_share_the_threads(env):
    """Traced for one of two devices (the rollout's shard_map), a step asks MuJoCo for half of
    ``nthread``; traced alone, for all of it."""
    def threads(split):
        s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
        with env.split_over(split):
            jaxpr = jax.make_jaxpr(jax.vmap(env.step))(s, jnp.zeros((4, env.action_size)))
        (eqn,) = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "ffi_call"]
        return dict(eqn.params["attributes"])["nthread"]

    assert env.native.call == "ffi" and env.shardable
    assert threads(1) == 2 and threads(2) == 1


def test_without_a_compiler_auto_falls_back_to_the_callback(monkeypatch):
    from envs import native_build

    def fail():
        raise native_build.NativeBuildError("no C++ compiler found")

    monkeypatch.setattr(native_build, "load", fail)
    with pytest.warns(RuntimeWarning, match="pure_callback"):
        env = envs.make(ENV, backend="mujoco", nthread=2)
    # Two devices' callbacks at once can deadlock, so the fallback keeps one device.
    assert env.native.call == "callback" and not env.shardable
    with pytest.raises(native_build.NativeBuildError, match="no C\\+\\+ compiler"):
        envs.make(ENV, backend="mujoco", native_call="ffi")


def test_off_cpu_auto_takes_the_callback_and_ffi_is_refused(monkeypatch):
    """The handlers exist for XLA:CPU only: with a GPU default backend, "auto" must not emit a
    custom call that no GPU handler serves, and "ffi" is refused at construction."""
    from envs import mujoco_native

    monkeypatch.setattr(mujoco_native.jax, "default_backend", lambda: "gpu")
    with pytest.warns(RuntimeWarning, match="backend='mjx' is the choice on GPU"):
        env = envs.make(ENV, backend="mujoco", nthread=2)
    assert env.native.call == "callback" and not env.shardable
    with pytest.raises(ValueError, match="native_call: 'ffi' needs jax's CPU backend.*allowed here: auto, callback"):
        envs.make(ENV, backend="mujoco", native_call="ffi")


@pytest.mark.parametrize("call", ["ffi", "callback"])
def test_a_member_mujoco_raises_in_keeps_its_rows_and_gets_nan(call):
    """A model whose arena holds a free fall but not a contact: the member on the floor fails
    (MuJoCo raises "mj_stackAlloc: out of memory"), the one in the air runs on. The run must not
    crash: the failed member keeps its rows and returns NaN fields, the other is untouched
    (oracle: the same member stepped alone by a persistent ``MjData``)."""
    from envs.mujoco_base import brax_asset
    from envs.mujoco_native import NativeStepper

    spec = mujoco.MjSpec.from_file(brax_asset("half_cheetah.xml"))
    spec.memory = 16000
    model = spec.compile()
    stepper = NativeStepper(model, 5, ("qpos", "xpos"), nthread=1, call=call)
    assert stepper.call == call
    qpos = np.tile(model.qpos0, (2, 1)).astype(np.float32)
    qpos[0, 1] = 10.0  # member 0 high in the air, member 1 at rest on the floor
    data = jax.jit(jax.vmap(stepper.reset))(jnp.asarray(qpos), jnp.zeros((2, model.nv), jnp.float32))
    step = jax.jit(jax.vmap(stepper.step))
    ctrl = jnp.full((2, model.nu), 0.5, jnp.float32)
    failed_at = None
    for t in range(5):
        new = step(data, ctrl)
        if failed_at is None and np.isnan(np.asarray(new.physics.qpos[1])).any():
            failed_at = t
            np.testing.assert_array_equal(np.asarray(new.raw[1]), np.asarray(data.raw[1]))
            assert np.isnan(np.asarray(new.physics.xpos[1])).all()
        data = new
    assert failed_at is not None
    d = mujoco.MjData(model)
    d.qpos[:] = qpos[0]
    mujoco.mj_forward(model, d)
    for _ in range(5):
        d.ctrl[:] = 0.5
        mujoco.mj_step(model, d, 5)
    np.testing.assert_array_equal(np.asarray(data.physics.qpos[0]), d.qpos.astype(np.float32))


def test_an_unwritable_cache_builds_in_the_temporary_directory(tmp_path, monkeypatch):
    """A cache folder that cannot be made (here: below a plain file, which fails even as root)
    must not cost the fast path: the handlers build, load and register from a per-user folder in
    the temporary directory."""
    import ctypes

    from envs import native_build

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("MPPN_JAX_CACHE", str(blocker / "cache"))
    monkeypatch.setattr(native_build.tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    path = native_build._build(native_build._compiler())
    assert os.path.dirname(os.path.dirname(path)) == str(tmp_path / "tmp") and os.path.exists(path)
    assert hasattr(ctypes.CDLL(path), "MppnNativeStep")
    # Built once: the second call finds it.
    mtime = os.path.getmtime(path)
    assert native_build._build(native_build._compiler()) == path and os.path.getmtime(path) == mtime
