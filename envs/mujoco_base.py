"""Base of the MP-MuJoCo envs on MJX (docs/method.md §9; paper §5.2, App. C).

One definition per task: the Gym-style XML model that ships with brax (read from the installed
package, not copied), the MuJoCo v4 observation, the v4 reset noise, and the per-objective terms.
Observations and objective terms read only a ``Physics`` view of the state (qpos, qvel, body
positions, ...), so the same code serves MJX and MuJoCo C (``envs.mujoco_native``) alike.

Actions: the policy's ``[-1, 1]`` output is mapped linearly onto each actuator's control range
(and clipped to it), so ``−α‖a‖²`` is in actuator units. One env step = ``frame_skip`` physics
steps (v4), run as a ``lax.scan`` (compiles once, not ``frame_skip`` times).

Solver settings and model loading live in ``envs.mujoco_model`` (docs/envs.md, docs/fidelity.md
§3): ``solver_preset`` picks the env's
``mjOption`` overrides, ``"faithful"`` (default: measured so that MJX tracks MuJoCo C with the
same model, ``benchmarks/engine/fidelity.py``), ``"fast"`` (throughput-tuned, fewer solver iterations;
what every run before solver presets existed used) or ``"xml"`` (the XML's own ``<option>``), and
``solver_options`` overrides single fields on top. Both backends load the same model. Each field
is range-checked before the model loads (``solver_option_values``; enums by name or value, only
those MJX supports).

Backends: ``backend="auto"`` (default: ``"mujoco"`` when JAX's default backend is the CPU,
``"mjx"`` on GPU/TPU), ``"mjx"`` (XLA physics) or ``"mujoco"`` (MuJoCo C's batched simulation
on ``nthread`` threads, called from XLA through an FFI handler, ``envs.mujoco_native``). Only
the physics differs; observations and terms are the same code.
"""

from __future__ import annotations

import functools
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env, State, bad_option
from envs.mjx_unroll import unroll_small_ops
from envs.mujoco_model import (  # noqa: F401  (the model's names, as the envs have always read them here)
    BACKENDS, SOLVER_FIELDS, SOLVER_PRESETS, brax_asset, load_model, mjx, physics_from_mjx,
    physics_from_mujoco, resolve_backend, resolve_solver_options, solver_option_values, solver_settings,
)
from envs.physics import Physics

# observation normalisation raised the front's MPHV under both mppn and nsga2, and DE at the
# paper's F = 0.5, CR = 0.9 gave mppn its highest MPHV (SBX + PM suits nsga2 but starved mppn).
LOCOMOTION_DEFAULTS = {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.5, "CR": 0.9}

# How every MP-MuJoCo ``low`` / ``high`` is measured (benchmarks/quality/normalisation.py):
# ``low`` = the worst episode mean (T = 1000, reset key 0) over the zero action and 64 random
# policies of each class (2x64 MLP and linear, raw observations); ``high`` = the best value any
# run at or below the paper budget (N = 64, G <= 300, T = 1000: the grid and the variation
# sweep) reached; both rounded outward on a grid of 1/10 of the leading digit of high - low, and
# an objective with a known ideal takes it as its high (a cost: 0; MP-Humanoid's healthy: 5).
# The committed measurement is benchmarks/results/normalisation.json (a test holds the envs to
# it), made by
#   python benchmarks/quality/normalisation.py --low-from benchmarks/results/normalisation_low.json \
#       --cells benchmarks/results/grid_paper benchmarks/results/sweep benchmarks/results/sweep_uncalibrated \
#       --out benchmarks/results/normalisation.json
# (without --low-from it measures the lows again). Values and sources: docs/envs.md.
NORMALISATION = "benchmarks/quality/normalisation.py"


class MujocoEnv(Env):
    """An MP-MuJoCo task. Subclasses set the class attributes and define the hooks.

    Class attributes:
        xml: brax asset file name.
        frame_skip: physics steps per control step (v4).
        solver_presets: ``{"faithful": {...}, "fast": {...}}``, the ``mjOption`` overrides of
            each named preset (measured: the env module's docstring, docs/fidelity.md §3).
        reset_noise: ``(qpos_scale, qvel_scale)`` of the v4 uniform reset noise.
        alpha: energy scale α of ``−α‖a‖²``.
        physics_fields: the ``Physics`` fields ``observe``/``terms``/``initial_info`` read
            (the ``mujoco`` backend copies only these out of MuJoCo C).
        rne_postconstraint: the env reads ``cfrc_ext`` (filled after each step; MuJoCo C needs
            a sensor for it, see ``load_model``).

    Args:
        solver_options: ``mjOption`` fields set on top of the preset's (default: none).
        backend: ``"auto"`` (``"mujoco"`` on CPU, ``"mjx"`` on GPU/TPU), ``"mjx"`` or ``"mujoco"``.
        nthread: MuJoCo C threads for ``backend="mujoco"`` (default: all cores this process may
            run on, its affinity mask), shared by this process's devices a rollout is split over.
        native_call: how ``backend="mujoco"`` calls MuJoCo C each control step: ``"ffi"`` (an
            XLA FFI handler, built on first use with the system's C++ compiler; no Python in the
            loop), ``"callback"`` (``jax.pure_callback``), or ``"auto"`` (default: the FFI where
            it builds and jax runs on CPU, else the callback with a warning). Results are
            bitwise the same.
        solver_preset: ``"faithful"`` (default), ``"fast"`` or ``"xml"`` (see ``solver_presets``).
    """

    xml: str = ""
    frame_skip: int = 5
    solver_presets: Dict[str, Dict[str, Any]] = {"faithful": {}, "fast": {}}
    reset_noise = (0.1, 0.1)
    alpha: float = 1.0
    default_horizon = 1000
    aggregation = "mean"
    physics_fields = ("qpos", "qvel")
    rne_postconstraint = False
    recommended = LOCOMOTION_DEFAULTS

    def __init__(self, solver_options: Optional[Dict[str, Any]] = None, backend: str = "auto",
                 nthread: Optional[int] = None, native_call: str = "auto", solver_preset: str = "faithful"):
        from envs.mujoco_native import CALLS

        if not isinstance(backend, str) or backend not in BACKENDS:
            raise bad_option("backend", backend, ", ".join(BACKENDS))
        if not isinstance(native_call, str) or native_call not in CALLS:
            raise bad_option("native_call", native_call, ", ".join(CALLS))
        if nthread is not None and (isinstance(nthread, bool) or not isinstance(nthread, int) or nthread < 1):
            raise bad_option("nthread", nthread, "None (all cores) or an integer >= 1")
        # Before anything loads: a known preset and a dict of valid fields.
        opts = resolve_solver_options(self.solver_presets, solver_preset, solver_options)
        self.solver_preset, self.solver_options = solver_preset, opts
        self.backend = backend = resolve_backend(backend)
        self.mj_model = load_model(self.xml, opts)
        # What results record (``Problem.solver``): the preset and every resolved field.
        self.solver_settings = {"preset": solver_preset, **solver_settings(self.mj_model)}
        self.mjx_model = mjx.put_model(self.mj_model)
        # MJX's per-member factorisations without LAPACK: see envs/mjx_unroll.py.
        self._mjx_step = unroll_small_ops(functools.partial(mjx.step, self.mjx_model))
        self._mjx_forward = unroll_small_ops(functools.partial(mjx.forward, self.mjx_model))
        self.native = None
        if backend == "mujoco":
            from envs.mujoco_native import NativeStepper

            model = load_model(self.xml, opts, rne_sensor=True) if self.rne_postconstraint else self.mj_model
            self.native = NativeStepper(model, self.frame_skip, self.physics_fields, self.rne_postconstraint, nthread,
                                        native_call)
        # Split over devices: MJX, and MuJoCo C through the FFI. Not the pure_callback fallback:
        # two devices' callbacks at once can deadlock (each waits, inside Python, on an array
        # whose readiness needs the other's XLA thread), seen on MP-Pusher at N = 256.
        self.shardable = self.native is None or self.native.call == "ffi"
        self.action_size = int(self.mj_model.nu)
        rng = self.mj_model.actuator_ctrlrange.astype(np.float32)
        self.ctrl_low, self.ctrl_high = rng[:, 0], rng[:, 1]
        self.dt = float(self.mj_model.opt.timestep) * self.frame_skip
        self.init_qpos = np.asarray(self.mj_model.qpos0, np.float32)
        self.init_qvel = np.zeros((self.mj_model.nv,), np.float32)
        self.setup()

    # ---- hooks ------------------------------------------------------------------------------
    def setup(self) -> None:
        """Look up body ids etc. after the model is loaded."""

    def sample_initial(self, key):
        """v4 reset: ``qpos0 + U(±s_q)``, ``0 + U(±s_v)`` (override for other noise)."""
        kq, kv = jax.random.split(key)
        sq, sv = self.reset_noise
        qpos = self.init_qpos + jax.random.uniform(kq, self.init_qpos.shape, minval=-sq, maxval=sq)
        qvel = self.init_qvel + jax.random.uniform(kv, self.init_qvel.shape, minval=-sv, maxval=sv)
        return qpos, qvel

    def observe(self, p: Physics) -> jax.Array:
        raise NotImplementedError

    def terms(self, before: Physics, after: Physics, ctrl, info) -> Dict[str, jax.Array]:
        """Per-step objective terms by name (maximised), from physics only."""
        raise NotImplementedError

    def initial_info(self, p: Physics) -> Dict[str, jax.Array]:
        """Quantities fixed at reset (e.g. initial torso height)."""
        return {}

    # ---- interface ----------------------------------------------------------------------
    def ctrl_from_action(self, action):
        a = jnp.clip(action, -1.0, 1.0)
        return jnp.clip(self.ctrl_low + 0.5 * (a + 1.0) * (self.ctrl_high - self.ctrl_low), self.ctrl_low, self.ctrl_high)

    def split_over(self, num_shards: int):
        """With ``backend="mujoco"``, each of ``num_shards`` devices steps its part of the
        population on ``nthread // num_shards`` threads, so one core's XLA work (policy,
        observations, terms) overlaps the other's physics."""
        if self.native is None:
            return super().split_over(num_shards)
        from envs.mujoco_native import concurrent_calls

        return concurrent_calls(num_shards)

    def physics(self, data) -> Physics:
        """The ``Physics`` view of ``State.data`` on either backend."""
        return data.physics if self.native is not None else physics_from_mjx(data)

    def reset(self, key) -> State:
        qpos, qvel = self.sample_initial(key)
        if self.native is not None:
            data = self.native.reset(qpos, qvel)
        else:
            data = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=qvel)
            data = self._mjx_forward(data)
            if self.rne_postconstraint:
                data = mjx.rne_postconstraint(self.mjx_model, data)
        p = self.physics(data)
        zeros = jnp.zeros((self.num_objectives,), jnp.float32)
        metrics = {o.name: jnp.float32(0.0) for o in self.objectives}
        return State(data, self.observe(p).astype(jnp.float32), zeros, jnp.float32(0.0), metrics, self.initial_info(p))

    def physics_step(self, data, ctrl):
        """``frame_skip`` physics steps under ``ctrl`` on the env's backend."""
        if self.native is not None:
            return self.native.step(data, ctrl)
        data = data.replace(ctrl=ctrl.astype(data.ctrl.dtype))  # float64 under jax.enable_x64

        def body(d, _):
            return self._mjx_step(d), None

        data, _ = jax.lax.scan(body, data, None, length=self.frame_skip)
        if self.rne_postconstraint:
            data = mjx.rne_postconstraint(self.mjx_model, data)
        return data

    def step(self, state: State, action) -> State:
        ctrl = self.ctrl_from_action(action)
        data = self.physics_step(state.data, ctrl)
        before, after = self.physics(state.data), self.physics(data)
        t = self.terms(before, after, ctrl, state.info)
        reward = jnp.stack([jnp.asarray(t[o.name], jnp.float32) for o in self.objectives])
        metrics = {o.name: reward[i] for i, o in enumerate(self.objectives)}
        return State(data, self.observe(after).astype(jnp.float32), reward, state.done, metrics, state.info)


def energy(ctrl, alpha):
    """``−α‖a‖²`` (works on numpy and jax arrays)."""
    return -alpha * (ctrl * ctrl).sum()


def root_speeds(before: Physics, after: Physics, dt: float):
    """``|Δqpos[:2]| / dt``: speeds along the two planar root slide joints (x and z or y).

    The root slides sit at the torso origin, so this is the torso's exact velocity; ``xpos``
    differences would lag a physics step (after ``mj_step`` it describes the previous state).
    """
    return jnp.abs(after.qpos[:2] - before.qpos[:2]) / dt
