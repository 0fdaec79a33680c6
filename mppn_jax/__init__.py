"""mppn-jax: safe multi-objective RL as multi-party Pareto negotiation (MPPN-MORL), in JAX.

Paper: "MPPN-MORL: multi-party Pareto negotiation for safe multi-objective RL"; the method as
this project implements it, with every decision the paper leaves open, is docs/method.md.
Entry points: ``evolve(Config(...))``, and ``prepare(Config(...))`` for the run's pieces.

Importing the package does one thing besides defining names, because it must happen before
JAX starts: it gives JAX one CPU device per core (``runner/devices.py``; ``MPPN_JAX_CPU_DEVICES=N``
chooses the count, ``1`` keeps JAX's default). Import ``mppn_jax`` before making any JAX array,
or the count stays as it was.
"""

import sys as _sys

# Where each public name lives (the Python API imports them all at once; ``python -m mppn_jax``
# imports each when first used, so that ``--version`` and a bad value's error stay fast).
_API = {
    "CompileCache": "mppn_jax.runner.prepare", "Run": "mppn_jax.runner.prepare", "prepare": "mppn_jax.runner.prepare",
    "Config": "mppn_jax.runner.config", "ConfigError": "mppn_jax.runner.config",
    "build_problem": "mppn_jax.runner.build", "__version__": "mppn_jax._version", "evolve": "mppn_jax.evolve",
    "Result": "mppn_jax.runner.result", "pick": "mppn_jax.tools.pick", "load_policy": "mppn_jax.tools.policy_file",
    "Problem": "mppn_jax.core.problems", "dtlz2": "mppn_jax.core.problems",
    "function_problem": "mppn_jax.core.problems", "zdt1": "mppn_jax.core.problems",
    "Movie": "mppn_jax.tools.render", "render": "mppn_jax.tools.render",  # mppn_jax.render is the function
}

if _sys.argv[:1] == ["-m"]:  # ``python -m mppn_jax``, while the package loads (not the Python API)
    from mppn_jax.runner import signals as _signals, supervisor as _supervisor

    # A process of a multi-process run: its run is a supervised child (runner/supervisor.py),
    # started before this process imports JAX.
    _supervisor.maybe_supervise(_sys.argv[1:])
    _signals.exit_during_import()

from mppn_jax.runner import devices as _devices

_devices.configure()  # before anything starts JAX: one CPU device per core (mppn_jax/runner/devices.py)


def _load(name: str):
    import importlib

    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value  # also over a submodule of the same name (mppn_jax.evolve)
    return value


if _sys.argv[:1] == ["-m"]:
    def __getattr__(name: str):
        if name not in _API:
            raise AttributeError(f"module 'mppn_jax' has no attribute {name!r}")
        return _load(name)
else:
    for _name in _API:
        _load(_name)
    del _name

__all__ = sorted(n for n in _API if n != "__version__")
