"""mppn-jax: safe multi-objective RL as multi-party Pareto negotiation (MPPN-MORL), in JAX.

Paper: "MPPN-MORL: multi-party Pareto negotiation for safe multi-objective RL"; the method as
this project implements it, with every decision the paper leaves open, is docs/method.md.
Entry point: ``evolve(Config(...))``.
"""

import sys as _sys

if _sys.argv[:1] == ["-m"]:  # ``python -m mppn_jax``, while the package loads (not the Python API)
    from mppn_jax import signals as _signals

    _signals.exit_during_import()

from mppn_jax import devices as _devices

_devices.configure()  # before anything starts JAX: one CPU device per core (mppn_jax/devices.py)

from mppn_jax.config import Config, ConfigError  # noqa: E402
from mppn_jax.build import build_problem
from mppn_jax.evolve import evolve
from mppn_jax.result import Result
from mppn_jax.pick import pick
from mppn_jax.policy_file import load_policy
from mppn_jax.problems import Problem, dtlz2, function_problem, zdt1
from mppn_jax.render import Movie, render  # mppn_jax.render is the function (the module: importlib)

__all__ = [
    "Config",
    "ConfigError",
    "Movie",
    "Problem",
    "Result",
    "build_problem",
    "dtlz2",
    "evolve",
    "function_problem",
    "load_policy",
    "pick",
    "render",
    "zdt1",
]
__version__ = "0.1.0"
