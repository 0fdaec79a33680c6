"""The MP-MuJoCo envs as Gymnasium envs on MuJoCo C, one ``MjData`` each (docs/gym.md).

The engine's ``backend="mujoco"`` (``envs.mujoco_native``) keeps the float64 MuJoCo state in
JAX arrays and steps it in a batch; MuJoCo documents the batch as bit-identical to a loop over
one ``MjData`` per simulation. So this adapter does what one row of that batch does, on one
``MjData``: reset to the model's defaults, write the float32 reset draw into ``qpos``/``qvel``
(quaternions normalised), ``mj_forward``; each step writes the float32 ctrl and runs
``mj_step`` ``frame_skip`` times. The env's own jitted functions map the action to ctrl and
compute the observation and the per-step terms from the float32 ``Physics`` fields, as the
engine's step does (compiled by ``envs.gym.loop_jit``). ``tests/test_gym.py`` checks the states
bitwise against the engine's backend and the rewards' sums against the engine's objectives.

Cost per step: two small jitted calls (action to ctrl; observation and terms) and the physics,
no Python per substep.
"""

from __future__ import annotations

from typing import Optional

import jax.numpy as jnp
import mujoco
import numpy as np

from envs.gym_env import MultiPartyEnv, gym_error, built_env, loop_jit
from envs.physics import Physics
from envs.mujoco_native import _has_quaternions



class MujocoMultiPartyEnv(MultiPartyEnv):
    """An MP-MuJoCo env stepped in MuJoCo C (see the module docstring); ``render()`` returns
    an ``(height, width, 3)`` uint8 frame from the model's ``track`` camera with
    ``render_mode="rgb_array"``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, name: str, horizon: Optional[int] = None, render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480, **options):
        # The native stepper is built but never called here: its Python callback form needs no
        # compiled FFI handler.
        options = {"backend": "mujoco", "native_call": "callback", **options}
        env = built_env(name, options)[0]
        for field, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise gym_error(f"make {field}", value, "an integer >= 1 (pixels)")
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / env.dt))}
        self._init_spaces(env, horizon, render_mode)
        # The model the engine's backend steps (with the cfrc_ext sensor where the env reads it).
        self.model = env.native.model
        self.data = mujoco.MjData(self.model)
        self._quats = _has_quaternions(self.model)
        self._fields = tuple(env.physics_fields)
        self._width, self._height, self._renderer = int(width), int(height), None
        self._fns = _functions(env)

    def _physics(self) -> Physics:
        d = self.data
        return Physics(*(np.asarray(getattr(d, f), np.float32) if f in self._fields else None
                         for f in Physics._fields))

    def _start(self, key):
        sample, after_reset, _, _ = self._fns
        qpos, qvel = (np.asarray(x) for x in sample(key))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)  # the model's defaults: qpos0, zero warm start, time 0
        d.qpos[:], d.qvel[:] = qpos, qvel
        if self._quats:  # as the engine's reset (and mjx.forward) do to the noisy quaternions
            mujoco.mj_normalizeQuat(m, d.qpos)
        mujoco.mj_forward(m, d)
        self._before = self._physics()
        obs, self._info = after_reset(self._before)
        return np.array(obs, np.float32)

    def _advance(self, action):
        _, _, to_ctrl, after_step = self._fns
        action = np.asarray(action, np.float32).reshape(self.mp_env.action_size)
        self.data.ctrl[:] = np.asarray(to_ctrl(action))
        try:
            mujoco.mj_step(self.model, self.data, nstep=self.mp_env.frame_skip)
        except mujoco.FatalError as e:  # the engine gives such a member NaN fields (never selected)
            nan = np.full(self.observation_space.shape, np.nan, np.float32)
            return nan, np.full((self.reward_dim,), np.nan, np.float32), True, {"physics_error": str(e)}
        after = self._physics()
        obs, reward = after_step(self._before, after, action, self._info)
        self._before = after
        return np.array(obs, np.float32), np.array(reward, np.float32), False, {}

    def render(self):
        """The current frame (``render_mode="rgb_array"``), or ``None`` without a render mode."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self._height, self._width)
            except Exception as e:  # no GL context: the one-line hint, then MuJoCo's reason
                reason = (str(e).strip().splitlines() or [""])[0]
                from envs.gl import install_hint  # the one list of GL packages (render uses it too)

                raise RuntimeError(f"envs.gym: rendering needs an OpenGL backend: {install_hint()} "
                                   f"({type(e).__name__}: {reason})") from None
        camera = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        self._renderer.update_scene(self.data, camera=camera if camera >= 0 else -1)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


def _functions(env):
    """Jitted pieces of the engine's reset and step (``MujocoEnv.reset``/``step``), cached on
    the env: ``sample(key) -> (qpos, qvel)``, ``after_reset(physics) -> (obs, info)``,
    ``to_ctrl(action) -> ctrl``, ``after_step(before, after, action, info) -> (obs, reward)``."""
    cached = getattr(env, "_gym_functions", None)
    if cached is not None:
        return cached

    def sample(key):
        qpos, qvel = env.sample_initial(key)
        return qpos.astype(jnp.float32), qvel.astype(jnp.float32)

    def after_reset(p):
        return env.observe(p).astype(jnp.float32), env.initial_info(p)

    def to_ctrl(action):
        return env.ctrl_from_action(action).astype(jnp.float32)

    def after_step(before, after, action, info):
        # ctrl again from the action, as in MujocoEnv.step: XLA then fuses the terms with it as
        # the rollout does (a separate ctrl input changed ‖ctrl‖²'s last bit).
        t = env.terms(before, after, env.ctrl_from_action(action), info)
        reward = jnp.stack([jnp.asarray(t[o.name], jnp.float32) for o in env.objectives])
        return env.observe(after).astype(jnp.float32), reward

    env._gym_functions = tuple(loop_jit(f) for f in (sample, after_reset, to_ctrl, after_step))
    return env._gym_functions
