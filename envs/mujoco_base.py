"""Base of the MP-MuJoCo envs on MJX (docs/method.md §9; paper §5.2, App. C).

One definition per task: the Gym-style XML model that ships with brax (read from the installed
package, not copied), the MuJoCo v4 observation, the v4 reset noise, and the per-objective terms.
Observations and objective terms read only a ``Physics`` view of the state (qpos, qvel, body
positions, ...), so the same code serves MJX and MuJoCo C (``envs.mujoco_native``) alike.

Actions: the policy's ``[-1, 1]`` output is mapped linearly onto each actuator's control range
(and clipped to it), so ``−α‖a‖²`` is in actuator units. One env step = ``frame_skip`` physics
steps (v4), run as a ``lax.scan`` (compiles once, not ``frame_skip`` times).

Solver settings (docs/envs.md, docs/fidelity.md §3): ``solver_preset`` picks the env's
``mjOption`` overrides, ``"faithful"`` (default: measured so that MJX tracks MuJoCo C with the
same model, ``benchmarks/fidelity.py``), ``"fast"`` (throughput-tuned, fewer solver iterations;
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

import contextlib
import functools
import importlib.util
import io
import math
import numbers
import operator
import os
import re
import sys
from typing import Any, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


def _import_mjx():
    """``mujoco.mjx``, without the two lines its import prints when the optional NVIDIA Warp
    backend is not installed ("Failed to import warp: ..."): mppn-jax never uses Warp, and
    the lines otherwise open every run's output. Anything else it prints is passed on."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines():
        if not re.match(r"Failed to import (mujoco_)?warp\b", line):
            print(line)
    return mjx


mjx = _import_mjx()

from envs.base import Env, State, bad_option, option_error
from envs.physics import Physics
from envs.mjx_unroll import unroll_small_ops

BACKENDS = ("auto", "mjx", "mujoco")


def resolve_backend(backend: str) -> str:
    """``"auto"``: MuJoCo C on a CPU (8-10x MJX's throughput there), MJX on an accelerator;
    ``"mjx"`` and ``"mujoco"`` as given. Asks JAX for its default backend, which initialises it:
    called when an env is built, after ``mppn_jax`` has chosen the CPU device count."""
    if backend != "auto":
        return backend
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"

# The MP-MuJoCo envs' defaults for the Config fields left at None, chosen from the variation
# sweep (docs/results.md, "Choosing the defaults"): on MP-HalfCheetah at 3.26 M env steps,
# observation normalisation raised the front's MPHV under both mppn and nsga2, and DE at the
# paper's F = 0.5, CR = 0.9 gave mppn its highest MPHV (SBX + PM suits nsga2 but starved mppn).
LOCOMOTION_DEFAULTS = {"policy": "mlp", "obs_norm": True, "variation": "de", "F": 0.5, "CR": 0.9}

# How every MP-MuJoCo ``low`` / ``high`` is measured (benchmarks/normalisation.py):
# ``low`` = the worst episode mean (T = 1000, reset key 0) over the zero action and 64 random
# policies of each class (2x64 MLP and linear, raw observations); ``high`` = the best value any
# run at or below the paper budget (N = 64, G <= 300, T = 1000: the grid and the variation
# sweep) reached; both rounded outward on a grid of 1/10 of the leading digit of high - low, and
# an objective with a known ideal takes it as its high (a cost: 0; MP-Humanoid's healthy: 5).
# The committed measurement is benchmarks/results/normalisation.json (a test holds the envs to
# it), made by
#   python benchmarks/normalisation.py --low-from benchmarks/results/normalisation_low.json \
#       --cells benchmarks/results/grid_paper benchmarks/results/sweep benchmarks/results/sweep_uncalibrated \
#       --out benchmarks/results/normalisation.json
# (without --low-from it measures the lows again). Values and sources: docs/envs.md.
NORMALISATION = "benchmarks/normalisation.py"
# Named solver settings (``MujocoEnv.solver_presets``; "xml" applies no override).
SOLVER_PRESETS = ("faithful", "fast", "xml")
SOLVER_FIELDS = ("iterations", "ls_iterations", "timestep", "solver", "cone", "integrator", "tolerance", "ls_tolerance")
# The enum fields of SOLVER_FIELDS: (MuJoCo enum, name prefix, MJX's enum of the values it
# supports; every env builds its MJX model, whatever its backend, so only those are allowed).
_SOLVER_ENUMS = {"solver": (mujoco.mjtSolver, "mjSOL_", "SolverType"), "cone": (mujoco.mjtCone, "mjCONE_", "ConeType"),
                 "integrator": (mujoco.mjtIntegrator, "mjINT_", "IntegratorType")}


def _enum_values(field: str) -> Dict[str, int]:
    """``{name: value}`` allowed for the enum field ``field``, e.g. ``{"CG": 1, "NEWTON": 2}``."""
    enum, prefix, mjx_name = _SOLVER_ENUMS[field]
    values = {n[len(prefix):]: int(v) for n, v in enum.__members__.items() if n.startswith(prefix)}
    try:
        from mujoco.mjx._src import types as mjx_types

        supported = {int(v) for v in getattr(mjx_types, mjx_name)}
        values = {n: v for n, v in values.items() if v in supported}
    except (ImportError, AttributeError):  # an MJX without that private enum: MuJoCo's values
        pass
    return values


def _solver_value(key: str, value: Any):
    """``value`` of the ``solver_options`` field ``key`` as ``mjOption`` takes it, or a
    ``ConfigError`` naming the field and its allowed values."""
    field = f"solver_options.{key}"
    is_int = not isinstance(value, bool) and isinstance(value, numbers.Integral)
    is_real = not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(float(value))
    if key in ("iterations", "ls_iterations"):
        if not is_int or value < 1:
            raise bad_option(field, value, "an integer >= 1")
        return int(value)
    if key == "timestep":
        if not is_real or value <= 0:
            raise bad_option(field, value, "a number > 0 (seconds)")
        return float(value)
    if key in ("tolerance", "ls_tolerance"):
        if not is_real or value < 0:
            raise bad_option(field, value, "a number >= 0")
        return float(value)
    if key == "disableflags":
        top = 2 ** int(mujoco.mjtDisableBit.mjNDISABLE)
        if isinstance(value, mujoco.mjtDisableBit):
            value = int(value)
        elif not is_int:
            raise bad_option(field, value, f"an integer in [0, {top}) (a mask of mjtDisableBit)")
        if not 0 <= value < top:
            raise bad_option(field, value, f"an integer in [0, {top}) (a mask of mjtDisableBit)")
        return int(value)
    values = _enum_values(key)
    enum, prefix, _ = _SOLVER_ENUMS[key]
    if isinstance(value, enum):
        number = int(value)
    elif isinstance(value, str):
        number = values.get(value.upper().removeprefix(prefix.upper()))
    else:
        number = operator.index(value) if is_int else None
    if number not in values.values():
        allowed = ", ".join(f"{n} ({v})" for n, v in values.items())
        raise bad_option(field, value, f"{allowed} (a name or its {enum.__name__} value; MJX supports no other)")
    return number


def solver_option_values(solver_options: Any) -> Dict[str, Any]:
    """Check ``solver_options`` (field names of ``mjOption``, see SOLVER_FIELDS, and
    ``disableflags``) and return the values ``mjOption`` takes (enum names become numbers).

    Raises:
        ConfigError: not a dict, an unknown key, or a value out of its field's range.
    """
    keys = SOLVER_FIELDS + ("disableflags",)
    if not isinstance(solver_options, dict):
        raise bad_option("solver_options", solver_options,
                         f"None (the env's defaults) or a dict of mjOption fields ({', '.join(keys)})")
    unknown = [k for k in solver_options if k not in keys]
    if unknown:
        raise option_error(
            f"config.env_options.solver_options: unknown key{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(map(repr, unknown))}; allowed: {', '.join(keys)}"
        )
    return {k: _solver_value(k, v) for k, v in solver_options.items()}


def resolve_solver_options(presets: Dict[str, Dict[str, Any]], solver_preset: Any,
                           solver_options: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """The ``mjOption`` overrides an env applies: the fields of preset ``solver_preset`` (from
    ``presets``; ``"xml"`` has none), then those of ``solver_options`` on top.

    Raises:
        ConfigError: an unknown preset, or a bad ``solver_options`` (``solver_option_values``).
    """
    if not isinstance(solver_preset, str) or solver_preset not in SOLVER_PRESETS:
        raise bad_option("solver_preset", solver_preset,
                         "faithful (default: MJX tracks MuJoCo C), fast (throughput-tuned), xml (the XML's <option>)")
    extra = {} if solver_options is None else solver_option_values(solver_options)
    base = {} if solver_preset == "xml" else solver_option_values(presets[solver_preset])
    return {**base, **extra}


def solver_settings(model: "mujoco.MjModel") -> Dict[str, Any]:
    """The solver fields of ``model.opt`` (SOLVER_FIELDS and ``disableflags``; enums by name)."""
    out = {}
    for key in SOLVER_FIELDS + ("disableflags",):
        value = getattr(model.opt, key)
        if key in _SOLVER_ENUMS:
            enum, prefix, _ = _SOLVER_ENUMS[key]
            out[key] = enum(int(value)).name.removeprefix(prefix)
        else:
            out[key] = float(value) if isinstance(value, float) else int(value)
    return out


def brax_asset(name: str) -> str:
    """Path of a Gym-style XML model shipped inside the installed ``brax`` package."""
    spec = importlib.util.find_spec("brax")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("brax is not installed; it provides the MuJoCo XML models (pip install brax)")
    path = os.path.join(spec.submodule_search_locations[0], "envs", "assets", name)
    if not os.path.exists(path):
        raise FileNotFoundError(f"brax asset {name!r} not found at {path}")
    return path


def _field(d, name):
    # mjx moved some fields to ``d._impl`` (deprecated on ``Data``); read whichever exists.
    impl = getattr(d, "_impl", None)
    if impl is not None and hasattr(impl, name):
        return getattr(impl, name)
    return getattr(d, name)


def physics_from_mjx(d) -> Physics:
    f = lambda n: _field(d, n)  # noqa: E731
    return Physics(f("qpos"), f("qvel"), f("xpos"), f("cinert"), f("cvel"), f("qfrc_actuator"), f("cfrc_ext"), f("subtree_com"))


def physics_from_mujoco(d: "mujoco.MjData") -> Physics:
    return Physics(
        d.qpos.copy(), d.qvel.copy(), d.xpos.copy(), d.cinert.copy(), d.cvel.copy(),
        d.qfrc_actuator.copy(), d.cfrc_ext.copy(), d.subtree_com.copy(),
    )


_SETTOTALMASS = re.compile(r'\s+settotalmass="([^"]+)"')


def _model_source(xml: str) -> Tuple[str, Optional[float]]:
    """The brax XML's text without ``<compiler settotalmass>`` (MuJoCo 3.17 warns about it at
    every load) and the total mass it asked for (``None`` without one). The brax models load
    no files of their own, so the text parses as the file did."""
    with open(brax_asset(xml)) as f:
        text = f.read()
    found = _SETTOTALMASS.search(text)
    if found is None:
        return text, None
    return _SETTOTALMASS.sub("", text, count=1), float(found.group(1))


def load_model(xml: str, solver_options: Dict[str, Any], rne_sensor: bool = False) -> "mujoco.MjModel":
    """Load a brax XML model and apply solver overrides (field names of ``mjOption``).

    ``rne_sensor`` adds one accelerometer (on a new site of the first body) so that MuJoCo C
    fills ``cfrc_ext`` in every ``mj_forward``, as it does only when a sensor needs it; sensors
    do not act on the dynamics, so the physics is bit-for-bit that of the plain model.

    Raises:
        ConfigError: a bad ``solver_options`` (``solver_option_values``), before loading.
    """
    solver_options = solver_option_values(solver_options)
    text, total_mass = _model_source(xml)
    if rne_sensor:
        spec = mujoco.MjSpec.from_string(text)
        spec.worldbody.first_body().add_site(name="mppn_rne_probe")
        spec.add_sensor(type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, objtype=mujoco.mjtObj.mjOBJ_SITE,
                        objname="mppn_rne_probe", name="mppn_rne_probe")
        model = spec.compile()
    else:
        model = mujoco.MjModel.from_xml_string(text)
    if total_mass is not None:
        # What the compiler's deprecated ``settotalmass`` did, as its warning advises: every
        # array of the model comes out bit-identical (tests/test_env_options.py).
        mujoco.mj_setTotalmass(model, total_mass)
        mujoco.mj_setConst(model, mujoco.MjData(model))
    for key, value in solver_options.items():
        if key == "disableflags":
            model.opt.disableflags = int(model.opt.disableflags) | int(value)
        else:
            setattr(model.opt, key, value)
    return model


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
