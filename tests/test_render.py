"""Rendering policy files' episodes into videos (issue 16 item 4; docs/policies.md, "Render").

Real frames of every MP-MuJoCo env through ``mujoco.Renderer`` (EGL here; ``.ci/run`` installs
Mesa's). Oracles: MuJoCo C stepped here, closed loop with the policy's ``act`` (the states
drawn); the engine's rollout through ``replay`` (the caption values); a plain
``mujoco.Renderer`` of the state (the pictures); imageio's decoders (the files); a subprocess
with EGL's vendor library hidden (the missing-GL error). One small random policy per env
(T = 30, ``backend="mujoco"``); one ``Movie`` draws all six side by side.
"""

from __future__ import annotations

import copy
import importlib
import os
import subprocess
import sys

import jax
import mujoco
import numpy as np
import pytest

import envs
from envs.mujoco_base import physics_from_mujoco
from envs import gl
from mppn_jax import cli
from mppn_jax.tools import captions
from mppn_jax.runner.config import Config, ConfigError
from mppn_jax.tools.pick import Member, RunData
from mppn_jax.rl.policy import make_policy
from mppn_jax.tools.policy_file import replay, save_policy, trace

render_mod = importlib.import_module("mppn_jax.tools.render")  # the module (mppn_jax.render is the function)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T, STEPS, STRIDE, W, H = 30, 30, 3, 96, 72
EPISODE, SEED = 1, 3  # episode 1 of `replay --seed 3`: checks the episode key, not just the first


def _policy_file(path, env_name, seed, horizon=T):
    """A policy file of random θ and a random normaliser, written by ``save_policy``."""
    options = {"backend": "mujoco"} if env_name in envs.MUJOCO_ENVS else {}
    cfg = Config(env=env_name, horizon=horizon, env_options=options, policy="mlp", obs_norm=True).to_dict()
    env = envs.make(env_name, **options)
    pol = make_policy(env.observation_size, env.action_size, env.num_actions, tuple(cfg["hidden_sizes"]),
                      cfg["activation"], cfg["policy"])
    rng = np.random.default_rng(seed)
    member = Member(index=seed, source="front", objectives={n: 0.0 for n in env.objective_names},
                    params=rng.normal(0.0, 0.3, pol.num_params).astype(np.float32),
                    obs_mean=rng.normal(0.0, 0.1, env.observation_size).astype(np.float32),
                    obs_std=rng.uniform(0.5, 2.0, env.observation_size).astype(np.float32))
    save_policy(str(path), member, RunData("run", cfg, {"horizon": horizon}, list(env.objective_names), {}))
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("policies")
    out = {n: _policy_file(d / f"{n}.npz", n, k) for k, n in enumerate(envs.MUJOCO_ENVS)}
    out["mp_cargorobot"] = _policy_file(d / "cargo.npz", "mp_cargorobot", 9, horizon=10)
    return out


@pytest.fixture(scope="module")
def movie(files):
    with render_mod.Movie([files[n] for n in envs.MUJOCO_ENVS], episode=EPISODE, seed=SEED, steps=STEPS,
                          width=W, height=H, stride=STRIDE) as m:
        yield m, [m.frame(t) for t in m.times]


def _picture(m, frame, k):
    return frame[m.band:m.band + H, k * W:(k + 1) * W].astype(np.int32)


def _key_reset(pol, env):
    """The reset state of episode EPISODE of ``replay --seed SEED`` (make_rollout's reset key)."""
    key = jax.random.split(jax.random.PRNGKey(SEED), EPISODE + 1)[EPISODE]
    return [np.asarray(x, np.float64) for x in env.sample_initial(jax.random.split(key, 1)[0])]


def _c_oracle(env, pol, qpos0, qvel0, actions):
    """MuJoCo C from (qpos0, qvel0) under ``actions``: ``qpos (T + 1, nq)``, the policy's own
    action on each of C's observations ``(T, A)`` (open loop, so that the last-bit differences of
    two policy evaluations are not amplified by the chaos of the dynamics) and the per-step
    objective terms ``{name: (T,)}``."""
    model = env.mj_model
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos0, qvel0
    mujoco.mj_forward(model, d)
    mujoco.mj_rnePostConstraint(model, d)  # cfrc_ext, which some observations read
    act, observe, terms_of = jax.jit(pol.act), jax.jit(env.observe), jax.jit(env.terms)
    info = env.initial_info(physics_from_mujoco(d))
    qs, own, terms = [d.qpos.copy()], [], {o.name: [] for o in env.objectives}
    for a in actions:
        before = physics_from_mujoco(d)
        own.append(np.asarray(act(np.asarray(observe(before), np.float32))))
        # Eager, as tests/mujoco_oracle.py: a jitted ctrl_from_action rounds differently from the
        # rollout's by the last bit (fused differently), and 20 steps of contacts amplify that.
        ctrl = np.asarray(env.ctrl_from_action(np.asarray(a, np.float32)), np.float64)
        d.ctrl[:] = ctrl
        for _ in range(env.frame_skip):
            mujoco.mj_step(model, d)
        mujoco.mj_rnePostConstraint(model, d)
        qs.append(d.qpos.copy())
        t = terms_of(before, physics_from_mujoco(d), ctrl, info)
        for o in env.objectives:
            terms[o.name].append(float(t[o.name]))
    return np.array(qs), np.array(own), {n: np.array(v) for n, v in terms.items()}


@pytest.mark.parametrize("k,name", list(enumerate(envs.MUJOCO_ENVS)))
def test_frames_are_not_blank_and_move(movie, k, name):
    m, frames = movie
    assert len(frames) == STEPS // STRIDE + 1 and m.size == (m.band + H, 6 * W)
    pictures = [_picture(m, f, k) for f in frames]
    for p in pictures:
        assert p.std() > 10, name  # not one colour
        assert len(np.unique(p.reshape(-1, 3), axis=0)) > 50, name
    moved = [np.mean(np.abs(a - b).max(axis=2) > 8) for a, b in zip(pictures, pictures[1:])]
    assert min(moved) > 0.002 and np.mean(np.abs(pictures[0] - pictures[-1]).max(axis=2) > 8) > 0.01, (name, moved)


@pytest.mark.parametrize("k,name", list(enumerate(envs.MUJOCO_ENVS)))
def test_drawn_states_and_captions_are_mujoco_c(movie, k, name):
    m, _ = movie
    ep = m.episodes[k]
    env = ep.policy.env()
    for t in m.times:
        np.testing.assert_array_equal(m.state(k, t)[0], ep.qpos[t])
    # MuJoCo C: the reset state of the episode's key, each step under the episode's action, and
    # that action is the policy's on C's observation; the caption's values are C's terms' means.
    q0, v0 = _key_reset(ep.policy, env)
    mujoco.mj_normalizeQuat(env.mj_model, q0)  # as the native backend's reset does
    c_qpos, own, terms = _c_oracle(env, ep.policy, q0, v0, ep.actions)
    np.testing.assert_allclose(ep.qpos, c_qpos, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(ep.actions, own, atol=1e-4, rtol=1e-4)
    for n, v in ep.objectives.items():
        np.testing.assert_allclose(v, terms[n].mean(), rtol=1e-4, atol=1e-5, err_msg=n)


def test_drawn_states_are_the_replay_trace(movie):
    """The states drawn are ``trace``'s, bit for bit (here of episodes 0-3 of seed 3, where the
    movie asked for episode 1 alone: episode k is the same whatever the batch), and the caption's
    values are the engine's rollout's (``make_rollout`` through ``replay``)."""
    m, _ = movie
    ep = m.episodes[0]
    _, _, actions, qpos, qvel = (x[EPISODE] for x in trace(ep.policy, EPISODE + 3, SEED, states=True))
    np.testing.assert_array_equal(ep.qpos, qpos)
    np.testing.assert_array_equal(ep.qvel, qvel)
    np.testing.assert_array_equal(ep.actions, actions)
    f = replay(ep.policy, EPISODE + 2, SEED)[EPISODE]
    np.testing.assert_allclose([ep.objectives[n] for n in ep.policy.meta["objective_names"]], f, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("k,name", list(enumerate(envs.MUJOCO_ENVS)))
def test_pictures_are_mujoco_renderings_of_the_states(movie, k, name):
    m, frames = movie
    env = m.episodes[k].policy.env()
    model = copy.deepcopy(env.mj_model)
    model.vis.quality.shadowsize = render_mod.SHADOW_SIZE
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    camera = "track"
    if "track" not in names:  # MP-Pusher: MuJoCo's default free camera
        camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, camera)
    d = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, H, W)
    try:
        for i in (0, len(frames) - 1):
            t = m.times[i]
            d.qpos[:], d.qvel[:] = m.episodes[k].qpos[t], m.episodes[k].qvel[t]
            mujoco.mj_forward(model, d)
            renderer.update_scene(d, camera=camera)
            np.testing.assert_array_equal(_picture(m, frames[i], k), renderer.render())
    finally:
        renderer.close()


@pytest.mark.parametrize("k,name", list(enumerate(envs.MUJOCO_ENVS)))
def test_captions_are_drawn(movie, k, name):
    m, frames = movie
    bands = [f_[:m.band, k * W:(k + 1) * W].astype(np.int32) for f_ in frames]
    blank = np.broadcast_to(np.int32(bands[0][-1, -1]), bands[0].shape)
    assert m.band >= 6 * 8 and np.mean(np.abs(bands[0] - blank).max(axis=2) > 60) > 0.03  # text on the band
    neighbour = frames[0][:m.band, ((k + 1) % 6) * W:((k + 1) % 6 + 1) * W].astype(np.int32)
    assert np.any(bands[0] != neighbour)  # each tile its own caption
    # Only the step counter (line 1) changes from frame to frame.
    line = m.captions.line + captions.PAD
    assert np.any(bands[0][:line] != bands[1][:line])
    np.testing.assert_array_equal(bands[0][line:], bands[-1][line:])


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio's ffmpeg reader, exec'd at once
def test_cli_writes_an_mp4_of_two_tiles(files, tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "two.mp4"
    code = cli.main(["render", "--policy", files["mp_halfcheetah"], files["mp_walker"], "--out", str(out),
                     "--steps", "6", "--width", str(W), "--height", "64", "--fps", "10", "--no-progress"])
    assert code == 0
    frames = iio.imread(out, index=None, plugin="FFMPEG")
    assert frames.shape[0] == 7 and frames.shape[2] == 2 * W and frames.shape[1] > 64 + 40
    assert iio.immeta(out, plugin="FFMPEG")["fps"] == 10
    band = frames.shape[1] - 64
    for k in range(2):
        picture = frames[:, band:, k * W:(k + 1) * W].astype(np.int32)
        assert picture.std() > 10 and np.abs(picture[0] - picture[-1]).mean() > 0.5
        caption = frames[0, :band, k * W:(k + 1) * W].astype(np.int32)
        assert caption.std() > 10  # not a blank band
    printed = capsys.readouterr().out
    assert "mp_halfcheetah.npz: mp_halfcheetah episode 0 (seed 0): forward_speed" in printed
    assert f"wrote {out}: 7 frames of {2 * W}x{frames.shape[1]}" in printed


def test_cli_writes_a_gif(files, tmp_path):
    import imageio.v3 as iio
    from PIL import Image

    out = tmp_path / "one.gif"
    assert cli.main(["render", "--policy", files["mp_hopper"], "--out", str(out), "--steps", "8",
                     "--width", "64", "--height", "48", "--no-progress"]) == 0
    frames = iio.imread(out, index=None)
    # MP-Hopper: dt = 0.008 s, so the default stride is 5 (25 frames/s, real time): t = 0, 5.
    assert frames.shape[0] == 2 and frames.shape[2] == 64 and frames.shape[1] > 48
    with Image.open(out) as im:
        assert im.info["duration"] == 40 and im.info["loop"] == 0


@pytest.mark.parametrize("args,words", [
    (["--out", "x.avi"], ["--out", ".mp4 or .gif"]),
    (["--steps", "0"], ["--steps", "1..30"]),
    (["--steps", "31"], ["--steps", "1..30"]),
    (["--episode", "-1"], ["--episode", ">= 0"]),
    (["--width", "8"], ["--width", "16..4096"]),
    (["--fps", "0"], ["--fps", "(0, 240]"]),
    (["--camera", "nosuch"], ["--camera", "mp_halfcheetah", "free", "track (0)"]),
])
def test_bad_input_is_one_line_exit_2(files, tmp_path, capsys, args, words):
    argv = ["render", "--policy", files["mp_halfcheetah"], "--out", str(tmp_path / "v.mp4"), *args]
    if "--out" in args:
        argv = ["render", "--policy", files["mp_halfcheetah"], *args]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and all(w in err for w in words), err
    assert not os.path.exists(tmp_path / "v.mp4")


def test_only_mujoco_envs_render(files, tmp_path, capsys):
    assert cli.main(["render", "--policy", files["mp_cargorobot"], "--out", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'mp_cargorobot' has no MuJoCo model" in err and "mp_humanoid" in err
    with pytest.raises(ConfigError, match="not a readable policy file"):
        render_mod.render([str(tmp_path / "missing.npz")], str(tmp_path / "v.gif"))


def test_gl_backend_choice():
    has = {"EGL": "libEGL.so.1", "OSMesa": "libOSMesa.so.8"}.get
    none = lambda name: None  # noqa: E731
    assert gl.choose({}, has) == "egl"
    assert gl.choose({}, lambda n: "libOSMesa.so.8" if n == "OSMesa" else None) == "osmesa"
    assert gl.choose({"MUJOCO_GL": "OSMesa"}, has) == "osmesa"  # the user's choice, case as MuJoCo takes it
    assert gl.choose({"DISPLAY": ":0"}, none) == "glfw"
    with pytest.raises(gl.GLUnavailable, match="libegl1 libegl-mesa0 libgl1-mesa-dri.*libosmesa6"):
        gl.choose({}, none)
    with pytest.raises(gl.GLUnavailable, match="MUJOCO_GL=osmesa: libOSMesa is not installed.*install libosmesa6"):
        gl.choose({"MUJOCO_GL": "osmesa"}, none)
    with pytest.raises(gl.GLUnavailable, match="MUJOCO_GL=glfw: no display"):
        gl.choose({"MUJOCO_GL": "glfw"}, has)
    with pytest.raises(ConfigError, match="MUJOCO_GL: got 'vulkan'; allowed: egl, osmesa, glfw"):
        gl.choose({"MUJOCO_GL": "vulkan"}, has)


def test_no_working_egl_is_one_line_naming_the_packages(files, tmp_path):
    # libEGL (glvnd) without a vendor library: what a machine with libegl1 but no libegl-mesa0 has.
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "DISPLAY", "PYOPENGL_PLATFORM")}
    env.update(MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "none.json"))
    res = subprocess.run([sys.executable, "-m", "mppn_jax", "render", "--policy", files["mp_swimmer"],
                          "--out", str(tmp_path / "v.mp4")], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 1, res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr
    assert "MUJOCO_GL=egl: cannot create an OpenGL context" in errors[0]
    assert "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri" in errors[0]
    assert not os.path.exists(tmp_path / "v.mp4")

