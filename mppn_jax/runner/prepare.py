"""``prepare(config) -> Run``: a run resolved once and ready to compile, the seam between the
configuration and the loop.

``evolve`` is ``prepare`` plus the chunked host loop (``mppn_jax.evolve``); benchmarks and
tests that need the pieces (the initial state, a chunk of generations, the front) take them
from a ``Run`` instead of wiring the problem, the knobs, the engine and the compile cache
together themselves. Every check that ``evolve`` makes before compiling happens here: a bad
config, checkpoint or output folder is a one-line ``ConfigError`` and nothing compiles.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional, Tuple

import jax
import numpy as np

from mppn_jax.core.problems import Problem
from mppn_jax.runner import checkpoint as ckpt
from mppn_jax.runner.compile import (DEFAULT_CACHE, CompileCache, Jitted, compiler_options, replicated_sharding,
                                     uses_devices)
from mppn_jax.runner.config import Config, ConfigError
from mppn_jax.runner.knobs import Knobs, StaticConfig, resolve
from mppn_jax.runner.runfiles import check_out_dir, check_resume


__all__ = ["CompileCache", "Run", "compiler_options", "prepare"]  # what benchmarks and tests build on


@dataclasses.dataclass(frozen=True)
class Run:
    """Everything a run's loop needs, resolved once (``prepare``).

    Attributes:
        config: the config with every default filled in (what ``results.json`` records).
        problem: what is optimised.
        static: the hashable structure the jitted step closes over.
        knobs: the numeric knobs, leaves of every call (``replace`` them to sweep one).
        epsilon_init: ``(K,)`` the initial ε.
        jitted: the engine and its jitted ``init``, ``step``, ``front`` and ``chunk``.
        cache: the ``CompileCache`` holding the problem and the compiles.
    """

    config: Config
    problem: Problem
    static: StaticConfig
    knobs: Knobs
    epsilon_init: Any
    jitted: Jitted
    cache: CompileCache

    @property
    def engine(self):
        """The pure ``init`` / ``step`` / ``front`` functions (``engine.make_engine``)."""
        return self.jitted.engine

    @property
    def devices(self) -> int:
        """Devices the generation step spans (its rollouts are split over them)."""
        return uses_devices(self.problem)

    def keys(self) -> Tuple[jax.Array, jax.Array]:
        """``(key_init, loop_key)``: the split of ``PRNGKey(config.seed)`` every run starts from."""
        key_init, loop_key = jax.random.split(jax.random.PRNGKey(self.config.seed))
        return key_init, loop_key

    def place(self, state, loop_key):
        """``(state, loop_key)`` kept whole on every device when the step spans several (every
        chunk call then sees the same input shardings: one compile), unchanged on one."""
        if self.devices > 1:
            state = jax.device_put(state, replicated_sharding())
            loop_key = jax.device_put(loop_key, replicated_sharding())
        return state, loop_key

    def state_template(self):
        """The state's shapes and dtypes (``jax.eval_shape``; nothing compiles): what a
        checkpoint is read into."""
        return jax.eval_shape(self.engine.init, self.keys()[0], self.knobs, self.epsilon_init)

    def compile_init(self, phase: Optional[Callable] = None):
        """The compiled ``init(key, knobs, epsilon_init) -> state`` (compiled once per cache).
        ``phase``: a context-manager factory entered around a compile that runs."""
        key_init = self.keys()[0]
        return self.cache.compiled("init", self.jitted.init, self.static, self.problem, key_init, self.knobs,
                                   self.epsilon_init, phase=phase)

    def init(self, key: Optional[jax.Array] = None):
        """The initial state from ``key`` (default: the run's ``key_init``)."""
        key = self.keys()[0] if key is None else key
        return self.compile_init()(key, self.knobs, self.epsilon_init)

    def compile_chunk(self, state, loop_key, phase: Optional[Callable] = None):
        """The compiled ``chunk(state, loop_key, knobs, n) -> (state, loop_key, metrics)``: ``n``
        generations (traced, at most ``compile.CHUNK``) on device; the state is donated."""
        return self.cache.compiled("chunk", self.jitted.chunk, self.static, self.problem, state, loop_key,
                                   self.knobs, np.int32(1), phase=phase)

    def chunk(self, state, loop_key, n: int):
        """``n`` generations from ``state`` with the run's knobs; returns ``(state, loop_key,
        metrics)``, the metrics a ``(CHUNK, ...)`` buffer per metric whose first ``n`` rows are
        the generations run. ``state`` is donated (do not use it afterwards)."""
        return self.compile_chunk(state, loop_key)(state, loop_key, self.knobs, np.int32(n))

    def compile_front(self, state):
        """The compiled ``front(state, knobs)``: the scored sets (``engine.front``)."""
        return self.cache.compiled("front", self.jitted.front, self.static, self.problem, state, self.knobs)

    def front(self, state):
        """The scored sets of ``state`` (front, consensus, their metrics; ``engine.front``)."""
        return self.compile_front(state)(state, self.knobs)

    def compile(self, fn: Callable, *args):
        """``fn`` (jitted or not) compiled for ``args`` with the XLA options of the run's own
        compiles (``compile.compiler_options``), outside the cache: for a benchmark's variant
        of the step (a bare ``lax.scan``, the standalone step)."""
        jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
        return jitted.lower(*args).compile(compiler_options=compiler_options())

    def step_flops(self, state, loop_key) -> Tuple[Optional[float], float]:
        """FLOPs of one generation and the seconds spent counting them (``CompileCache.step_flops``)."""
        return self.cache.step_flops(self.static, self.problem, state, loop_key, self.knobs)


def prepare(
    config: Optional[Config],
    problem: Optional[Problem] = None,
    resume: Optional[str] = None,
    out_dir: Optional[str] = None,
    overwrite: bool = False,
    cache: Optional[CompileCache] = None,
    writer: bool = True,
) -> Run:
    """Resolve a run once and check everything around it, before anything compiles.

    Args:
        config: the run config; ``None`` with ``resume``: the checkpoint's own.
        problem: an explicit problem (e.g. ``function_problem(fn, ...)``); default: the one
            ``config.env`` names, built once per structural config in ``cache``.
        resume: a checkpoint to continue from: it must match the config (only the fields of
            ``runfiles.RESUMABLE_CHANGES`` may differ).
        out_dir: the folder the run will write; a folder holding another run is refused
            unless ``overwrite`` (or it is the one being resumed).
        overwrite: allow replacing the run in ``out_dir``.
        cache: where the problem and compiles are kept (default: the one ``evolve`` shares).
        writer: whether this process writes ``out_dir`` (under ``jax.distributed``, process 0).

    Returns:
        A ``Run``.

    Raises:
        ConfigError: a bad value, checkpoint or output folder (one line).
    """
    cache = DEFAULT_CACHE if cache is None else cache
    header = ckpt.read_header(resume) if resume is not None else None
    if config is None:
        if header is None:
            raise ConfigError("config: got None; allowed: a Config, or None together with resume=CHECKPOINT")
        config = Config.from_dict(header["config"])
    if problem is None:
        config = cache.resolve(config)  # every default, once
        problem = cache.problem(config, resolved=True)
    else:
        config = config.with_defaults(problem.recommended)
    static, knobs, epsilon_init = resolve(config, problem)
    if header is not None:
        check_resume(config, header, resume)
    if out_dir and writer:  # the other processes write nothing there
        check_out_dir(out_dir, resume, overwrite)
    elif config.tensorboard and not out_dir:
        raise ConfigError("config.tensorboard: got True without out_dir; allowed: False, or True with out_dir set")
    return Run(config, problem, static, knobs, epsilon_init, cache.jitted(static, problem), cache)
