"""Videos of policy files' episodes, side by side: ``render(policies, out)`` and
``python -m mppn_jax render`` (docs/policies.md, "Render").

Each policy file (``pick --out``) is rolled out for one episode of ``replay``'s sequence
(episode k of seed s: reset key ``split(PRNGKey(s), n)[k]``) by ``policy_file.trace``, the
same rollout ``replay`` runs, which also returns the physics state before the first and after
every control step. Each frame sets ``MjData.qpos``/``qvel`` to one of those states,
``mj_forward``s and draws it with ``mujoco.Renderer`` offscreen (``envs.gl`` picks the GL
backend), so the video shows the replayed trajectory, not a re-simulation. A tile is a caption
band (the policy, the episode, the step and the episode's objectives by name, aggregated as the
engine does: docs/method.md §9; ``mppn_jax.tools.captions``) above the frame; tiles go left to
right. Only the MP-MuJoCo envs have a model to draw.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tempfile
import warnings
from typing import Dict, Iterator, List, Optional, Sequence, Union

import numpy as np

from envs import gl
from mppn_jax.tools.captions import BACKGROUND, Captions
from mppn_jax.errors import ConfigError
from mppn_jax.tools.policy_file import LoadedPolicy, load_policy, trace

FORMATS = (".mp4", ".gif")
MAX_FPS = 30.0  # default stride: the fewest steps per frame that keep real time at <= 30 frames/s
SHADOW_SIZE = 1024  # MuJoCo's 4096² shadow map dominates software (llvmpipe) rendering; invisible at video size


@dataclasses.dataclass
class Episode:
    """One tile's episode: ``qpos (T + 1, nq)``/``qvel`` (reset state, then after each step),
    ``actions (T, A)``, ``steps`` counted before termination (≤ T), ``objectives`` by name
    (the engine's ``aggregation``, ``"mean"`` or ``"sum"``, over those steps), ``label``,
    ``episode``/``seed`` (its replay key)."""

    label: str
    policy: LoadedPolicy
    episode: int
    seed: int
    qpos: np.ndarray
    qvel: np.ndarray
    actions: np.ndarray
    steps: int
    objectives: Dict[str, float]
    aggregation: str = "mean"


@dataclasses.dataclass
class Video:
    """What ``render`` wrote: ``frames`` of ``height`` × ``width`` at ``fps``, one every
    ``stride`` control steps of ``steps``, and the ``episodes`` drawn."""

    path: str
    frames: int
    height: int
    width: int
    fps: float
    stride: int
    steps: int
    episodes: List[Episode]


def _integer(flag: str, value, low: int, high: Optional[int] = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (
            high is not None and value > high):
        raise ConfigError(f"{flag}: got {value!r}; allowed: an integer {low}..{high}" if high is not None
                          else f"{flag}: got {value!r}; allowed: an integer >= {low}")
    return int(value)


def _load(policies) -> List[tuple]:
    import envs

    if isinstance(policies, (str, os.PathLike, LoadedPolicy)):
        policies = [policies]
    if not policies:
        raise ConfigError("--policy: got none; allowed: one or more policy files written by `pick`")
    out = []
    for p in policies:
        pol = p if isinstance(p, LoadedPolicy) else load_policy(os.fspath(p))
        label = os.path.basename(os.fspath(p)) if not isinstance(p, LoadedPolicy) else "policy"
        if pol.meta["env"] not in envs.MUJOCO_ENVS:
            raise ConfigError(f"--policy {label}: env {pol.meta['env']!r} has no MuJoCo model to render; allowed: "
                              f"policies of {', '.join(envs.MUJOCO_ENVS)}")
        out.append((label, pol))
    names = [label for label, _ in out]
    if len(set(names)) < len(names):  # e.g. policy_0.npz of two pick folders: name the folder too
        out = [(os.path.join(os.path.basename(os.path.dirname(os.path.abspath(os.fspath(p)))), label)
                if not isinstance(p, LoadedPolicy) else label, pol) for p, (label, pol) in zip(policies, out)]
    return out


def _camera(model, camera, env_name: str):
    """``camera`` (None: the model's ``track`` camera, else ``free``) as ``update_scene`` takes it."""
    import mujoco

    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or str(i) for i in range(model.ncam)]
    if camera is None:
        camera = "track" if "track" in names else "free"
    if camera == "free":
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        return cam
    index = int(camera) if isinstance(camera, (int, np.integer)) or str(camera).isdigit() else None
    if index is not None and 0 <= index < model.ncam:
        return index
    if index is None and camera in names:
        return names.index(camera)
    raise ConfigError(f"--camera: got {camera!r} for {env_name}; allowed: free, "
                      + ", ".join(f"{n} ({i})" for i, n in enumerate(names)))


class Movie:
    """Tiles of the policies' episodes, one frame per ``frame(t)``; close it (or use ``with``).

    Args:
        policies: policy file paths or ``LoadedPolicy`` objects (MP-MuJoCo envs only).
        episode, seed: which episode of ``replay --seed`` to draw (key ``split(PRNGKey(seed), n)[episode]``).
        steps: control steps to show (default: the shortest horizon); ``steps // stride + 1`` frames.
        width, height: pixels of each tile's picture (its caption band comes on top).
        stride: control steps per frame (default: real time at ≤ 30 frames/s, for the first env).
        camera: ``"free"``, a camera name or index of every model (default: ``track`` where the
            model has it, else free).

    Raises:
        ConfigError: a bad argument or file (one line), before anything compiles.
        gl.Unavailable: no OpenGL backend (the message names the package to install).
    """

    def __init__(self, policies, episode: int = 0, seed: int = 0, steps: Optional[int] = None, width: int = 320,
                 height: int = 240, stride: Optional[int] = None, camera: Union[str, int, None] = None):
        loaded = _load(policies)
        self.episode = _integer("--episode", episode, 0)
        self.seed = _integer("--seed", seed, 0)
        self.width, self.height = _integer("--width", width, 16, 4096), _integer("--height", height, 16, 4096)
        horizon = min(pol.meta["horizon"] for _, pol in loaded)
        self.steps = horizon if steps is None else _integer("--steps", steps, 1, horizon)
        self.backend = gl.choose()
        gl.use_backend(self.backend)  # before the envs import mujoco
        import mujoco

        built = [pol.env() for _, pol in loaded]
        dt = built[0].dt
        self.stride = max(1, math.ceil(1.0 / (dt * MAX_FPS))) if stride is None else _integer("--stride", stride, 1)
        self.real_time_fps = 1.0 / (dt * self.stride)
        self._tiles, self.episodes = [], []
        try:
            for (label, pol), env in zip(loaded, built):
                model = copy.deepcopy(env.mj_model)  # the env's own model keeps its settings
                model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
                model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
                model.vis.quality.shadowsize = min(model.vis.quality.shadowsize, SHADOW_SIZE)
                cam = _camera(model, camera, pol.meta["env"])
                self._tiles.append([model, mujoco.MjData(model), cam, None])
            for tile in self._tiles:  # GL before the rollouts compile: a missing library fails fast
                tile[3] = gl.open_renderer(tile[0], self.height, self.width, self.backend)
            for (label, pol), env in zip(loaded, built):
                self.episodes.append(self._episode(label, pol, env))
        except BaseException:
            self.close()
            raise
        self.captions = Captions(self.episodes, self.width, self.steps)
        self.band = self.captions.height

    def _episode(self, label: str, pol: LoadedPolicy, env) -> Episode:
        rewards, alive, actions, qpos, qvel = trace(pol, 1, self.seed, env, start=self.episode, states=True)
        rewards, alive = rewards[0], alive[0]  # (T, M), (T,)
        # The rollout's aggregation (mppn_jax/rl/rollout.py): float32, step by step, over the live steps.
        total = np.add.accumulate(np.where(alive[:, None] > 0, rewards, 0.0).astype(np.float32), axis=0)[-1]
        count = np.float32(alive.sum(dtype=np.float32))
        f = total / max(count, np.float32(1.0)) if env.aggregation == "mean" else total
        names = pol.meta["objective_names"]
        return Episode(label, pol, self.episode, self.seed, qpos[0], qvel[0], actions[0], int(count),
                       {n: float(v) for n, v in zip(names, f)}, env.aggregation)

    @property
    def times(self) -> range:
        """The control step of each frame: 0, stride, 2·stride, …, ≤ steps."""
        return range(0, self.steps + 1, self.stride)

    @property
    def size(self) -> tuple:
        """``(height, width)`` of a frame (padded to even sizes)."""
        w = len(self._tiles) * self.width
        return self.band + self.height + (self.height % 2), w + (w % 2)

    def state(self, k: int, t: int) -> tuple:
        """``(qpos, qvel)`` tile ``k`` draws at control step ``t`` (held at the last live state)."""
        s = min(t, self.episodes[k].steps)
        return self.episodes[k].qpos[s], self.episodes[k].qvel[s]

    def picture(self, k: int, t: int) -> np.ndarray:
        """Tile ``k``'s picture at control step ``t``: ``(height, width, 3)`` uint8."""
        import mujoco

        model, data, cam, renderer = self._tiles[k]
        data.qpos[:], data.qvel[:] = self.state(k, t)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=cam)
        return renderer.render()

    def frame(self, t: int) -> np.ndarray:
        """The frame at control step ``t``: ``size + (3,)`` uint8, tiles left to right."""
        h, w = self.size
        out = np.full((h, w, 3), BACKGROUND, np.uint8)
        for k in range(len(self._tiles)):
            x = k * self.width
            out[:self.band, x:x + self.width] = self.captions.band(k, t)
            out[self.band:self.band + self.height, x:x + self.width] = self.picture(k, t)
        return out

    def frames(self) -> Iterator[np.ndarray]:
        """Every frame, in order (``times``)."""
        for t in self.times:
            yield self.frame(t)

    def close(self) -> None:
        """Free the GL contexts (explicitly: at interpreter exit their ``__del__`` finds EGL gone)."""
        for tile in self._tiles:
            if tile[3] is not None:
                tile[3].close()
                tile[3] = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _writer_check(out: str, fps) -> str:
    ext = os.path.splitext(os.fspath(out))[1].lower()
    if ext not in FORMATS:
        raise ConfigError(f"--out: got {os.fspath(out)!r}; allowed: a file name ending in {' or '.join(FORMATS)}")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 240):
        raise ConfigError(f"--fps: got {fps!r}; allowed: a number in (0, 240]")
    try:
        import imageio  # noqa: F401
        if ext == ".mp4":
            import imageio_ffmpeg  # noqa: F401
    except ImportError as e:
        raise gl.Unavailable(f"render --out {ext}: the Python package {e.name} is missing; "
                             "install it with: pip install 'mppn-jax[render]'") from None
    return ext


def render(policies: Union[str, LoadedPolicy, Sequence], out: str, fps: Optional[float] = None,
           progress: bool = False, **movie) -> Video:
    """Write a video (``.mp4``: H.264; ``.gif``) of one episode of each policy, side by side.

    Args:
        policies: policy file paths or ``LoadedPolicy`` objects.
        out: the video file, written atomically.
        fps: frames per second (default: real time, ``1 / (dt · stride)`` of the first env).
        progress: a progress bar over the frames.
        **movie: ``episode``, ``seed``, ``steps``, ``width``, ``height``, ``stride``, ``camera`` (see ``Movie``).

    Raises:
        ConfigError, gl.Unavailable: as ``Movie``; also a bad ``out`` or ``fps``, or imageio missing.
    """
    ext = _writer_check(out, fps)
    import imageio.v2 as imageio
    import imageio.v3 as iio

    with Movie(policies, **movie) as m:
        rate = m.real_time_fps if fps is None else float(fps)
        frames = m.frames()
        if progress:
            from tqdm import tqdm

            frames = tqdm(frames, total=len(m.times), desc="rendering", unit="frame")
        directory = os.path.dirname(os.path.abspath(out))
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=ext, dir=directory)
        os.close(fd)
        try:
            with warnings.catch_warnings():  # JAX warns of any fork; ffmpeg's (imageio-ffmpeg) is exec'd at once
                warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
                if ext == ".mp4":
                    with imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=rate, codec="libx264", quality=8,
                                            pixelformat="yuv420p", macro_block_size=1) as writer:
                        for f in frames:
                            writer.append_data(f)
                else:  # GIF stores delays in 1/100 s
                    iio.imwrite(tmp, list(frames), extension=".gif", duration=1000.0 / rate, loop=0)
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)  # like any file the user creates (mkstemp: 0600)
            os.replace(tmp, out)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        h, w = m.size
        return Video(os.fspath(out), len(m.times), h, w, rate, m.stride, m.steps, m.episodes)
