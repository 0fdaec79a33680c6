"""Native MuJoCo C physics for the MP-MuJoCo envs, called from inside the jitted generation.

``backend="mujoco"`` swaps only the physics of an env (the model, observations and objective
terms stay those of ``envs.mujoco_base``): each control step is one ``jax.pure_callback`` that
steps the whole population with MuJoCo's batched simulation (``mujoco.batch.Batch``: one
``mjb_step`` of ``frame_skip`` substeps over all members, on ``nthread`` threads, with no
Python per member), while the policy, reward aggregation and selection stay in XLA.

Functional by construction: the complete physics state lives in JAX arrays (``NativeData.raw``,
MuJoCo's float64 ``mjSTATE_INTEGRATION`` vector, warm start included, stored bit-exactly as pairs
of uint32 since JAX runs in float32) and is passed in and returned on every call. The batch's
rows are overwritten from ``raw`` before each step, and MuJoCo documents its batch as
bit-identical to a loop over one ``MjData`` per member at any thread count, so results do not
depend on call order, thread count or batch size (``tests/test_native_backend.py`` checks all
three against a persistent ``MjData``).

The derived quantities an env reads (``Physics`` fields such as ``xpos`` or ``cfrc_ext``) are
the batch's bound outputs, returned as float32; an env lists them in ``physics_fields``.
``cfrc_ext`` is filled only when a sensor needs it, so envs that read it step a model with one
extra accelerometer (``load_model(..., rne_sensor=True)``); sensors do not act on the dynamics.
"""

from __future__ import annotations

import os
import threading
from typing import Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import batch as mjbatch

from envs.mujoco_base import Physics

# time, qpos, qvel, act, history, plugin, the solver warm start and every user input (ctrl,
# applied forces, mocap, eq_active, userdata): the rows of ``mujoco.batch.Batch``.
STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)
_ACC = int(mujoco.mjtStage.mjSTAGE_ACC)
_NONE = int(mujoco.mjtStage.mjSTAGE_NONE)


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


def _has_quaternions(model) -> bool:
    """Whether any joint (free or ball) keeps a quaternion in qpos."""
    return any(int(t) in (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)) for t in model.jnt_type)


class NativeStepper:
    """Batched MuJoCo C stepping behind ``jax.pure_callback``.

    Args:
        model: the env's (tuned) ``MjModel``; with ``rne_postconstraint``, one whose sensors make
            MuJoCo fill ``cfrc_ext`` (``load_model(..., rne_sensor=True)``).
        frame_skip: physics steps per control step.
        fields: the ``Physics`` fields to return after each step.
        rne_postconstraint: the env reads ``cfrc_ext``; checked against ``model``'s sensors.
        nthread: threads, the calling one included (default: all cores).
    """

    def __init__(self, model, frame_skip: int, fields: Tuple[str, ...], rne_postconstraint: bool = False,
                 nthread: Optional[int] = None):
        if rne_postconstraint and not _fills_cfrc_ext(model):
            raise ValueError("rne_postconstraint: the model needs an acceleration-stage sensor "
                             "(load it with load_model(..., rne_sensor=True))")
        self.model = model
        self.frame_skip = int(frame_skip)
        self.fields = tuple(fields)
        self.nthread = int(nthread or os.cpu_count() or 1)
        self.state_size = int(mujoco.mj_stateSize(model, STATE_SPEC))
        self.shapes = {f: _field_shape(model, f) for f in self.fields}
        self._ctrl = _slice(model, mujoco.mjtState.mjSTATE_CTRL)
        self._qpos = _slice(model, mujoco.mjtState.mjSTATE_QPOS)
        self._qvel = _slice(model, mujoco.mjtState.mjSTATE_QVEL)
        self._has_quats = _has_quaternions(model)
        # qpos and qvel are read straight out of the state rows rather than bound as outputs.
        self._in_state = {f: sl for f, sl in (("qpos", self._qpos), ("qvel", self._qvel)) if f in self.fields}
        self._bound = tuple(f for f in self.fields if f not in self._in_state)
        # One batch per call size (the population, or 1 when a test steps one member); a
        # batch's calls must not overlap, so each call holds the lock.
        self._batches: Dict[int, Tuple[mjbatch.Batch, Tuple[np.ndarray, ...]]] = {}
        self._lock = threading.Lock()

    # ---- host side -------------------------------------------------------------------------
    def _batch(self, n: int):
        if n not in self._batches:
            b = mjbatch.Batch(self.model, nsim=n, nthread=self.nthread)
            self._batches[n] = (b, tuple(b.bind(f) for f in self._bound))
        return self._batches[n]

    def _outputs(self, b, bound, batch):
        values = {f: np.asarray(o, np.float32) for f, o in zip(self._bound, bound)}
        values.update({f: b.state[:, sl].astype(np.float32) for f, sl in self._in_state.items()})
        fields = tuple(values[f].reshape(batch + self.shapes[f]) for f in self.fields)
        raw = b.state.copy().view(np.uint32).reshape(batch + (2 * self.state_size,))  # the rows are reused
        return raw, fields

    def reset_host(self, qpos, qvel):
        batch = qpos.shape[:-1]
        qpos = np.asarray(qpos, np.float64).reshape(-1, self.model.nq)
        qvel = np.asarray(qvel, np.float64).reshape(-1, self.model.nv)
        with self._lock:
            b, bound = self._batch(qpos.shape[0])
            b.reset(stage=_NONE)  # the model's defaults (qpos0, zero warm start, ...)
            state = b.state
            state[:, self._qpos] = qpos
            state[:, self._qvel] = qvel
            if self._has_quats:  # as mjx.forward does to the reset's noisy quaternions
                for row in state[:, self._qpos]:  # contiguous views of the rows: normalised in place
                    mujoco.mj_normalizeQuat(self.model, row)
            b.forward(stage=_ACC)
            return self._outputs(b, bound, batch)

    def step_host(self, raw_in, ctrl):
        batch = ctrl.shape[:-1]
        rows = np.asarray(raw_in, np.uint32).reshape(-1, 2 * self.state_size).view(np.float64)
        ctrl = np.asarray(ctrl, np.float64).reshape(rows.shape[0], self.model.nu)
        with self._lock:
            b, bound = self._batch(rows.shape[0])
            b.state[:] = rows
            b.state[:, self._ctrl] = ctrl
            b.step(nstep=self.frame_skip)
            return self._outputs(b, bound, batch)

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


def _fills_cfrc_ext(model) -> bool:
    """Whether ``mj_forward`` runs ``mj_rnePostConstraint`` for this model's sensors."""
    needs = {int(mujoco.mjtSensor.mjSENS_ACCELEROMETER), int(mujoco.mjtSensor.mjSENS_FORCE),
             int(mujoco.mjtSensor.mjSENS_TORQUE), int(mujoco.mjtSensor.mjSENS_FRAMELINACC),
             int(mujoco.mjtSensor.mjSENS_FRAMEANGACC)}
    return any(int(t) in needs for t in model.sensor_type)
