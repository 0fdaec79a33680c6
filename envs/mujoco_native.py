"""Native MuJoCo C physics for the MP-MuJoCo envs, called from inside the jitted generation.

``backend="mujoco"`` swaps only the physics of an env (the model, observations and objective
terms stay those of ``envs.mujoco_base``): each control step is one ``jax.pure_callback`` that
steps the whole population in MuJoCo C (``frame_skip`` calls of ``mj_step`` per member) on a pool
of threads, while the policy, reward aggregation and selection stay in XLA.

Functional by construction: the complete physics state lives in JAX arrays (``NativeData.raw``,
MuJoCo's float64 state vector ``mjSTATE_FULLPHYSICS | mjSTATE_WARMSTART`` stored bit-exactly as
pairs of uint32, since JAX runs in float32) and is passed in and returned on every call. The
threads' ``MjData`` are scratch: every field the step reads is set from ``raw`` and ``ctrl`` before
stepping, so results do not depend on call order, thread count or which thread ran a member.
``mj_step`` releases the GIL, so the threads step members in parallel.

The derived quantities an env reads (``Physics`` fields such as ``xpos`` or ``cfrc_ext``) are
copied out of ``MjData`` after the step, as float32; an env lists them in ``physics_fields``.
"""

from __future__ import annotations

import itertools
import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.mujoco_base import Physics

# FULLPHYSICS (time, qpos, qvel, act, history, plugin) + the solver warm start + ctrl, so one
# mj_setState call sets everything a step reads and the state stays complete between calls.
STATE_SPEC = (
    int(mujoco.mjtState.mjSTATE_FULLPHYSICS) | int(mujoco.mjtState.mjSTATE_WARMSTART) | int(mujoco.mjtState.mjSTATE_CTRL)
)
# Fields read straight out of the state vector (vectorised) rather than copied per member.
_IN_STATE = {"qpos": mujoco.mjtState.mjSTATE_QPOS, "qvel": mujoco.mjtState.mjSTATE_QVEL}


def _slice(model, bit) -> slice:
    """Where the component ``bit`` sits in a ``STATE_SPEC`` vector (components follow bit order)."""
    bit = int(bit)
    start = int(mujoco.mj_stateSize(model, STATE_SPEC & (bit - 1)))
    return slice(start, start + int(mujoco.mj_stateSize(model, bit)))


class NativeData(NamedTuple):
    """``State.data`` of an env on the ``mujoco`` backend."""

    raw: jax.Array  # (2 * state_size,) uint32: the float64 MuJoCo state, bit-exact
    physics: Physics  # float32 fields listed in ``physics_fields``; the others are None


def _field_shape(model, name: str) -> Tuple[int, ...]:
    shapes = {
        "qpos": (model.nq,), "qvel": (model.nv,), "qfrc_actuator": (model.nv,),
        "xpos": (model.nbody, 3), "subtree_com": (model.nbody, 3),
        "cinert": (model.nbody, 10), "cvel": (model.nbody, 6), "cfrc_ext": (model.nbody, 6),
    }
    return shapes[name]


class NativeStepper:
    """Batched, thread-parallel MuJoCo C stepping behind ``jax.pure_callback``.

    Args:
        model: the env's (tuned) ``MjModel``.
        frame_skip: physics steps per control step.
        fields: the ``Physics`` fields to return after each step.
        rne_postconstraint: also fill ``cfrc_ext`` and friends (computed lazily in MuJoCo C).
        nthread: worker threads (default: all cores).
    """

    def __init__(self, model, frame_skip: int, fields: Tuple[str, ...], rne_postconstraint: bool = False,
                 nthread: Optional[int] = None):
        self.model = model
        self.frame_skip = int(frame_skip)
        self.fields = tuple(fields)
        self.rne_postconstraint = bool(rne_postconstraint)
        self.nthread = int(nthread or os.cpu_count() or 1)
        self.state_size = int(mujoco.mj_stateSize(model, STATE_SPEC))
        self.shapes = {f: _field_shape(model, f) for f in self.fields}
        self._ctrl = _slice(model, mujoco.mjtState.mjSTATE_CTRL)
        self._in_state = {f: _slice(model, b) for f, b in _IN_STATE.items() if f in self.fields}
        self._copied = tuple(f for f in self.fields if f not in self._in_state)
        # Scratch MjData, checked out per chunk of members. Not thread-local: XLA runs callbacks on
        # its own threads, whose Python thread states (and thread-locals) are torn down after
        # each call, and freeing an MjData there crashes.
        self._scratch: "queue.SimpleQueue" = queue.SimpleQueue()
        self._pool: Optional[ThreadPoolExecutor] = None
        self._lock = threading.Lock()

    # ---- host side -------------------------------------------------------------------------
    def _checkout(self):
        try:
            return self._scratch.get_nowait()
        except queue.Empty:
            return mujoco.MjData(self.model)

    def _map(self, work, n: int) -> None:
        """Run ``work(lo, hi)`` over chunks of ``range(n)`` on ``nthread`` threads, the calling
        thread included; chunks are pulled from a shared counter, several per thread, so members
        whose contacts make them slower do not leave a thread idle."""
        if self.nthread == 1 or n < 2:
            work(0, n)
            return
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.nthread - 1, thread_name_prefix="mppn-mujoco")
        bounds = np.linspace(0, n, min(n, 4 * self.nthread) + 1).astype(int)
        chunks = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
        counter = itertools.count()  # next() is atomic under the GIL

        def runner():
            for i in iter(counter.__next__, None):
                if i >= len(chunks):
                    return
                work(*chunks[i])

        futures = [self._pool.submit(runner) for _ in range(self.nthread - 1)]
        runner()
        for f in futures:
            f.result()

    def _outputs(self, n: int):
        raw = np.empty((n, self.state_size), np.float64)
        out = [np.empty((n,) + self.shapes[f], np.float32) for f in self._copied]
        return raw, out

    def _finish(self, d, j, raw, out) -> None:
        if self.rne_postconstraint:
            mujoco.mj_rnePostConstraint(self.model, d)
        mujoco.mj_getState(self.model, d, raw[j], STATE_SPEC)
        for arr, name in zip(out, self._copied):
            arr[j] = getattr(d, name)

    def reset_host(self, qpos, qvel):
        batch = qpos.shape[:-1]
        qpos = np.asarray(qpos, np.float64).reshape(-1, self.model.nq)
        qvel = np.asarray(qvel, np.float64).reshape(-1, self.model.nv)
        n = qpos.shape[0]
        raw, out = self._outputs(n)
        m = self.model

        def work(lo, hi):
            d = self._checkout()
            for j in range(lo, hi):
                mujoco.mj_resetData(m, d)
                d.qpos[:] = qpos[j]
                d.qvel[:] = qvel[j]
                mujoco.mj_normalizeQuat(m, d.qpos)  # as mjx.forward does to the reset's noisy quaternions
                mujoco.mj_forward(m, d)
                self._finish(d, j, raw, out)
            self._scratch.put(d)

        self._map(work, n)
        return self._pack(raw, out, batch)

    def step_host(self, raw_in, ctrl):
        batch = ctrl.shape[:-1]
        state = np.array(raw_in, np.uint32).reshape(-1, 2 * self.state_size).view(np.float64)
        n = state.shape[0]
        state[:, self._ctrl] = np.asarray(ctrl, np.float64).reshape(n, self.model.nu)
        raw, out = self._outputs(n)
        m, fs = self.model, self.frame_skip

        set_state, step, get_state, spec = mujoco.mj_setState, mujoco.mj_step, mujoco.mj_getState, STATE_SPEC
        simple = not (self.rne_postconstraint or self._copied)

        def work(lo, hi):
            d = self._checkout()
            if simple:  # the hot path: everything the env reads is in the state vector
                for j in range(lo, hi):
                    set_state(m, d, state[j], spec)
                    step(m, d, fs)
                    get_state(m, d, raw[j], spec)
            else:
                for j in range(lo, hi):
                    set_state(m, d, state[j], spec)
                    step(m, d, fs)
                    self._finish(d, j, raw, out)
            self._scratch.put(d)

        self._map(work, n)
        return self._pack(raw, out, batch)

    def _pack(self, raw, out, batch):
        values = dict(zip(self._copied, out))
        values.update({f: raw[:, sl].astype(np.float32) for f, sl in self._in_state.items()})
        fields = tuple(values[f].reshape(batch + self.shapes[f]) for f in self.fields)
        return raw.view(np.uint32).reshape(batch + (2 * self.state_size,)), fields

    # ---- JAX side --------------------------------------------------------------------------
    def _result_shapes(self):
        return (
            jax.ShapeDtypeStruct((2 * self.state_size,), jnp.uint32),
            tuple(jax.ShapeDtypeStruct(self.shapes[f], jnp.float32) for f in self.fields),
        )

    def _wrap(self, raw, fields) -> NativeData:
        values = dict(zip(self.fields, fields))
        return NativeData(raw, Physics(*(values.get(f) for f in Physics._fields)))

    def reset(self, qpos, qvel) -> NativeData:
        raw, fields = jax.pure_callback(
            self.reset_host, self._result_shapes(), qpos.astype(jnp.float32), qvel.astype(jnp.float32),
            vmap_method="broadcast_all",
        )
        return self._wrap(raw, fields)

    def step(self, data: NativeData, ctrl) -> NativeData:
        raw, fields = jax.pure_callback(
            self.step_host, self._result_shapes(), data.raw, ctrl.astype(jnp.float32),
            vmap_method="broadcast_all",
        )
        return self._wrap(raw, fields)
