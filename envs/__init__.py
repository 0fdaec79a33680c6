"""Multi-party environments and their registry: ``envs.make(name, **options)``."""

from __future__ import annotations

import inspect
from typing import Callable, Dict, Optional, Tuple

from envs.base import Env, ObjectiveSpec, State, option_error

_REGISTRY: Dict[str, Callable[..., Env]] = {}

# Options of the MP-MuJoCo envs' physics (``MujocoEnv.__init__``; tests/test_env_options.py
# checks they match): a pure-JAX env given one says it takes none rather than "unknown key".
PHYSICS_OPTIONS: Tuple[str, ...] = ("solver_options", "backend", "nthread", "native_call", "solver_preset")


def register(name: str, factory: Callable[..., Env]) -> None:
    """Register an env factory under ``name``. Its options are its keyword parameters; a
    factory that takes ``**options`` takes those of the class its return annotation names."""
    _REGISTRY[name] = factory


def registered_names() -> tuple:
    """All registered env names, sorted."""
    return tuple(sorted(_REGISTRY))


class _Lazy:
    """The ``make`` of ``module``, imported on first use (so ``import envs`` imports no mujoco)."""

    def __init__(self, module: str):
        self.module = module

    def resolve(self) -> Callable[..., Env]:
        return __import__(self.module, fromlist=["make"]).make

    def __call__(self, **options) -> Env:
        return self.resolve()(**options)


def _keywords(fn) -> Optional[Tuple[str, ...]]:
    """The keyword parameters of ``fn`` (a function or a class); ``None`` if it takes any."""
    params = inspect.signature(fn).parameters.values()
    names = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if any(p.kind is p.VAR_KEYWORD for p in params):
        try:
            target = inspect.signature(fn, eval_str=True).return_annotation
        except Exception:  # an annotation that does not evaluate: nothing to resolve it with
            return None
        more = _keywords(target) if inspect.isclass(target) and target is not inspect.Signature.empty else None
        if more is None:
            return None
        names += [n for n in more if n not in names]
    return tuple(names)


def options_of(name: str) -> Optional[Tuple[str, ...]]:
    """The option names env ``name`` takes (from its factory's signature), or ``None`` when its
    factory takes any. Imports an MP-MuJoCo env's module."""
    if name not in _REGISTRY:
        _unknown_name(name)
    factory = _REGISTRY[name]
    return _keywords(factory.resolve() if isinstance(factory, _Lazy) else factory)


def check_options(name: str, given) -> None:
    """Raise a ``ConfigError`` (also a ``TypeError``) naming the first option of ``given`` that
    env ``name`` does not take, and listing those it does. Values are the env's to check."""
    allowed = options_of(name)
    if allowed is None:
        return
    unknown = [k for k in given if k not in allowed]
    if not unknown:
        return
    keys = ", ".join(allowed) if allowed else f"none ({name} takes no options)"
    physics = [k for k in unknown if k in PHYSICS_OPTIONS]
    if physics and name not in MUJOCO_ENVS:
        raise option_error(
            f"config.env_options.{physics[0]}: {name} is a pure-JAX env and takes no {physics[0]}; "
            f"allowed keys: {keys}",
            unknown_key=True,
        )
    plural = "s" if len(unknown) > 1 else ""
    raise option_error(
        f"config.env_options: unknown key{plural} {', '.join(map(repr, unknown))} for {name}; allowed: {keys}",
        unknown_key=True,
    )


def recorded_options(name: str, options, solver=None) -> dict:
    """The options that rebuild a recorded run's env: ``options`` with an MP-MuJoCo env's
    ``backend`` and ``solver_preset`` made explicit, so that changing a default does not change a
    replayed or resumed run's physics. Runs recorded since solver presets exist record both (``resolve_defaults``);
    an older record lacks them and ran on the defaults of its time.

    Args:
        name: the env's name.
        options: the run's ``config.env_options``.
        solver: the run's solver record (``results.json``'s ``problem.solver``), or ``None`` for
            a run recorded before presets existed, whose physics was the env's ``"fast"``
            settings, or the XML's with the fields of ``solver_options`` where given.
    """
    options = dict(options or {})
    if name not in MUJOCO_ENVS:
        return options
    if "backend" not in options:  # recorded before backend="auto": MJX was the default
        options["backend"] = "mjx"
    if "solver_preset" not in options:
        if isinstance(solver, dict) and "preset" in solver:
            options["solver_preset"] = solver["preset"]
        else:
            options["solver_preset"] = "fast" if options.get("solver_options") is None else "xml"
    return options


def _unknown_name(name: str) -> None:
    raise option_error(f"config.env: got {name!r}; allowed: {', '.join(registered_names())}")


def make(name: str, **options) -> Env:
    """Build the env ``name`` with its options, checked before anything is built.

    Raises:
        ConfigError (``mppn_jax.runner.config``, a ``ValueError``): unknown name, or a bad option value;
            one line naming the field and its allowed values.
        ConfigError that is also a ``TypeError``: an option the env does not take (the message
            lists those it does).
    """
    if name not in _REGISTRY:
        _unknown_name(name)
    check_options(name, options)
    return _REGISTRY[name](**options)


# Every built-in env: its name and the module whose ``make(**options)`` builds it. Registered
# lazily, all alike: ``import envs`` imports none of them (nor mujoco, nor mjx).
_BUILTIN = {
    "mp_ftn": "envs.ftn",
    "mp_cargorobot": "envs.cargorobot",
}
_MUJOCO = {
    "mp_halfcheetah": "envs.halfcheetah",
    "mp_hopper": "envs.hopper",
    "mp_walker": "envs.walker",
    "mp_swimmer": "envs.swimmer",
    "mp_pusher": "envs.pusher",
    "mp_humanoid": "envs.humanoid",
}
MUJOCO_ENVS = tuple(_MUJOCO)
for _name, _module in {**_BUILTIN, **_MUJOCO}.items():
    register(_name, _Lazy(_module))

__all__ = ["Env", "ObjectiveSpec", "State", "check_options", "make", "options_of", "recorded_options", "register",
           "registered_names"]
