"""What a run compiles, and the cache that keeps it: the jitted engine, the chunk of
generations the host loop calls, and XLA's options for every compile.

One compile of :func:`make_chunk`'s function serves every chunk length up to :data:`CHUNK`
(the length is a traced argument), so runs that differ only in ``generations``, checkpoint
cadence or a resume point reuse it, as do runs that differ only in seed or numeric knobs
(knobs are leaves). :class:`CompileCache` holds, per problem, the jitted functions and their
compiles, keyed by value (not ``id``): a problem built from a config by the JSON of its
structural fields, a user's ``Problem`` by the object itself (held in the key, so a recycled
``id`` cannot alias another problem). It is bounded: the least recently used problem, with all
it compiled, goes first.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import time
from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from mppn_jax.core import flops as flops_lib
from mppn_jax.runner.build import EnvCache, build_resolved, problem_key, resolve_defaults
from mppn_jax.runner.config import Config
from mppn_jax.runner.engine import Engine, make_engine
from mppn_jax.core.problems import Problem

# Most generations one call of the chunk runs: the metrics buffer's length. Fixed (not taken
# from the config), so the compile does not depend on ``generations``; the buffer is a few
# small arrays per generation, so its size costs nothing.
CHUNK = 256


def compiler_options():
    """XLA options for our compiles. On CPU:

    * the fusion emitters are off: with them, vmapped MJX kinematics of long chains
      (MP-Pusher) ran ~2000x slower (jax-ml/jax#33761, google-deepmind/mujoco#2957), and
      compiles take about twice as long;
    * XLA's YNNPACK fusions are off: they wrap the many tiny per-member products of a vmapped
      MJX step in library calls, and the MP-HalfCheetah rollout at N = 256 ran 1.31x faster
      without them (the ``mujoco`` backend's MLP is not slower);
    * Eigen's matrix products run on the calling thread, not on XLA's intra-op thread pool:
      the rollout already keeps every core busy (one device per core), and handing each of
      the many small per-member products of a vmapped MJX step to the pool cost more than the
      product (MJX rollouts at N = 256: MP-HalfCheetah 1.32x faster, MP-Hopper 1.59x).
    """
    if jax.default_backend() != "cpu":
        return None
    return {
        "xla_cpu_use_fusion_emitters": False,
        "xla_cpu_experimental_ynn_fusion_type": "",
        "xla_cpu_multi_thread_eigen": False,
    }


def replicated_sharding():
    """A ``NamedSharding`` that keeps an array whole on every device, those of every process
    (``jax.devices()``: one process's local devices unless ``jax.distributed`` joined several)."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("members",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def uses_devices(problem: Problem) -> int:
    """Devices a problem's generation step spans: all of them, over every process, for env problems, whose
    rollouts are split over the devices (``Problem.shardable``, set by ``rollout.env_problem``),
    except where the evaluation cannot be split (the ``mujoco`` backend's ``pure_callback``
    fallback: a replicated state would make the other devices wait at a collective for the
    whole rollout, and XLA aborts waits longer than 40 s). Function problems keep one device:
    the engine does not split a user's function, so more devices would only repeat its work,
    and ordered effects (``jax.debug.callback(..., ordered=True)``) cannot run on several
    (under ``jax.distributed`` each process then runs the whole step on its first device)."""
    return jax.device_count() if problem.shardable else 1


def make_chunk(step: Callable, length: int = CHUNK, sharding=None) -> Callable:
    """``chunk(state, loop_key, knobs, n) -> (state, loop_key, metrics)``: ``n <= length``
    generations on device, each exactly what a host loop would do (split the loop key, step).

    ``metrics`` is a ``(length, ...)`` buffer per metric whose first ``n`` rows are the
    generations run (the rest are zeros). ``n`` is traced: one compile serves every length.
    With ``sharding`` (several devices: replicated), each generation's state and metrics are
    held to it, as the standalone step's inputs and outputs are.
    """

    def hold(tree):
        return tree if sharding is None else jax.lax.with_sharding_constraint(tree, sharding)

    def chunk(state, loop_key, knobs, n):
        _, shapes = jax.eval_shape(step, state, loop_key, knobs)
        buf = jax.tree_util.tree_map(lambda s: jnp.zeros((length,) + s.shape, s.dtype), shapes)

        def body(i, carry):
            state, loop_key, buf = carry
            loop_key, key = jax.random.split(loop_key)
            # Without the constraints the partitioner may split the loop body's metrics over
            # the devices (the standalone step keeps them whole): XLA then fuses the pieces
            # differently and LLVM's FMA contraction rounds some sums 1 ulp apart.
            state, m = hold(step(hold(state), hold(key), knobs))
            buf = jax.tree_util.tree_map(lambda b, x: jax.lax.dynamic_update_index_in_dim(b, x, i, 0), buf, m)
            return state, loop_key, buf

        return jax.lax.fori_loop(0, jnp.minimum(n, length), body, (state, loop_key, buf))

    return chunk


class Jitted(NamedTuple):
    """A problem's engine and its jitted functions (with several devices their outputs
    are replicated; the rollouts inside are sharded)."""

    engine: Engine
    init: Any
    step: Any
    front: Any
    chunk: Any


@dataclasses.dataclass
class _Entry:
    """What the cache holds for one problem."""

    problem: Problem
    jitted: Dict[Any, Jitted] = dataclasses.field(default_factory=dict)
    compiled: Dict[Any, Any] = dataclasses.field(default_factory=dict)
    flops: Dict[Any, Optional[float]] = dataclasses.field(default_factory=dict)


class CompileCache:
    """Problems, their jitted engines and compiles, for runs to share (module docstring).

    Args:
        maxsize: problems kept; the least recently used one is dropped with its compiles.

    Attributes:
        compiles: XLA compiles this cache has run (a tripwire for tests).
    """

    def __init__(self, maxsize: int = 8):
        self.maxsize = int(maxsize)
        self.compiles = 0
        self.envs = EnvCache()  # the envs its problems were built from
        self._entries: "collections.OrderedDict[Any, _Entry]" = collections.OrderedDict()
        self._config_keys: Dict[Problem, str] = {}  # a problem built here -> its config key

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        """Drop every problem, env and compile this cache holds."""
        self._entries.clear()
        self._config_keys.clear()
        self.envs.clear()

    def resolve(self, config: Config) -> Config:
        """``build.resolve_defaults`` with this cache's envs."""
        return resolve_defaults(config, self.envs)

    def problem(self, config: Config, resolved: bool = False) -> Problem:
        """The problem ``config`` names, built once per structural config (``build.PROBLEM_FIELDS``).
        ``resolved``: ``config`` is already ``resolve``'d (``prepare`` resolves once)."""
        config = config if resolved else self.resolve(config)
        key = problem_key(config)
        if key not in self._entries:
            problem = build_resolved(config, self.envs)
            self._insert(key, _Entry(problem))
            self._config_keys[problem] = key
        return self._get(key).problem

    def jitted(self, static, problem: Problem) -> Jitted:
        """``(engine, init, step, front, chunk)`` for ``problem`` and the static structure."""
        entry = self._entry(problem)
        if static not in entry.jitted:
            engine = make_engine(static, problem)
            # The state stays replicated so every call sees the same input shardings (one
            # compile); the rollout inside the step is sharded over the devices.
            out = replicated_sharding() if uses_devices(problem) > 1 else None
            entry.jitted[static] = Jitted(
                engine=engine,
                init=jax.jit(engine.init, out_shardings=out),
                step=jax.jit(engine.step, out_shardings=out),
                front=jax.jit(engine.front),
                # The state is donated: each chunk updates it in place.
                chunk=jax.jit(make_chunk(engine.step, sharding=out), donate_argnums=(0,), out_shardings=out),
            )
        return entry.jitted[static]

    def compiled(self, tag: str, fn, static, problem: Problem, *args, phase=None):
        """``fn`` (one of :meth:`jitted`'s) compiled for the shapes of ``args``, once.

        ``phase``: a context-manager factory entered around the compile when one runs (the
        progress output's "compiling ..." line), not when the compile is cached.
        """
        entry = self._entry(problem)
        shapes = tuple((x.shape, str(x.dtype)) for x in jax.tree_util.tree_leaves(args))
        key = (tag, static, shapes)
        if key not in entry.compiled:
            with (phase() if phase is not None else contextlib.nullcontext()):
                entry.compiled[key] = self._compile(fn, *args)
        return entry.compiled[key]

    def step_flops(self, static, problem: Problem, state, key, knobs) -> Tuple[Optional[float], float]:
        """FLOPs of one generation (:func:`flops.step_flops`; the step compiled on its own, as a
        loop's cost analysis counts its body once) and the seconds this call spent on them
        (0 once cached)."""
        entry = self._entry(problem)
        if static not in entry.flops:
            t0 = time.perf_counter()
            step = self._compile(self.jitted(static, problem).step, state, key, knobs)
            entry.flops[static] = flops_lib.step_flops(step, problem, static.population_size)
            return entry.flops[static], time.perf_counter() - t0
        return entry.flops[static], 0.0

    def _compile(self, fn, *args):
        """The one place this cache compiles (with :func:`compiler_options`)."""
        self.compiles += 1
        return fn.lower(*args).compile(compiler_options=compiler_options())

    def _entry(self, problem: Problem) -> _Entry:
        key = self._config_keys.get(problem, problem)
        if key not in self._entries:
            self._insert(key, _Entry(problem))
        return self._get(key)

    def _get(self, key) -> _Entry:
        self._entries.move_to_end(key)
        return self._entries[key]

    def _insert(self, key, entry: _Entry) -> None:
        self._entries[key] = entry
        while len(self._entries) > self.maxsize:
            _, dropped = self._entries.popitem(last=False)
            self._config_keys.pop(dropped.problem, None)


# The cache ``evolve`` uses unless given one.
DEFAULT_CACHE = CompileCache()
