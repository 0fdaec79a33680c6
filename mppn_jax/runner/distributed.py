"""One run over several processes (hosts, or one process per GPU): ``jax.distributed``'s set-up
and the few things the host loop agrees on across processes (docs/scale.md).

Under ``jax.distributed`` every process runs the same program (SPMD): ``evolve`` builds one
global mesh over ``jax.devices()`` (every process's devices), the population's rollouts are
split over all of them, and ranking and selection see the whole population in the same
jitted step (XLA's collectives: NCCL on GPU, gloo on CPU). The evolution state is replicated,
so every process holds the same state and returns the same ``Result``; only process 0 writes
files.

:func:`initialize` must run before JAX starts a backend (before the first array): the CLI calls
it right after parsing its flags. ``mppn_jax`` itself only sets the CPU device count at import
(``mppn_jax.runner.devices``), which starts nothing. Processes sharing one CPU host each take one device
per core of their affinity mask; set ``MPPN_JAX_CPU_DEVICES`` to give each its share.

A process that dies ends the others: a peer's collective fails when its connection drops, and
the coordination service reports a process silent for ``heartbeat_timeout_s`` (jax's own
health checking), after which the process stops with jax's message.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Callable, Optional, TypeVar

import numpy as np

from mppn_jax.errors import ConfigError

# How ``--distributed`` finds the processes: "auto" tries every cluster environment jax knows
# (SLURM, Open MPI, TPU pods, Kubernetes); the others name one (mpi4py is opt-in in jax).
DETECTION = ("auto", "slurm", "ompi", "mpi4py")
T = TypeVar("T")
# Bytes of an error message the processes exchange (agree_on_error): messages are one line.
_MESSAGE_BYTES = 1024


class ProcessLost(RuntimeError):
    """A step across the processes failed: the usual cause is that another process died or lost
    its connection (its own log says why)."""


def check_coordinator(address: str) -> None:
    """Raise ``ConfigError`` unless ``address`` is ``HOST:PORT`` with a port in 1..65535."""
    host, _, port = str(address).rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"--coordinator: got {address!r}; allowed: HOST:PORT, the address of process 0 and a "
                          "free port (e.g. 10.0.0.1:12345)")


def check(coordinator: Optional[str], num_processes: Optional[int], process_id: Optional[int],
          detection: Optional[str] = None) -> bool:
    """Validate the set-up flags; return whether they ask for a distributed run.

    Either all of ``coordinator``, ``num_processes`` and ``process_id`` or ``detection`` (one of
    :data:`DETECTION`), or none of them.

    Raises:
        ConfigError: one line naming the flag and the values allowed.
    """
    explicit = {"--coordinator": coordinator, "--num-processes": num_processes, "--process-id": process_id}
    given = [k for k, v in explicit.items() if v is not None]
    if detection is not None:
        if detection not in DETECTION:
            raise ConfigError(f"--distributed: got {detection!r}; allowed: {', '.join(DETECTION)}")
        if given:
            raise ConfigError(f"--distributed {detection}: detects {', '.join(explicit)} from the cluster; "
                              f"got {', '.join(given)} as well; allowed: --distributed alone, or the three flags")
        return True
    if not given:
        return False
    missing = [k for k in explicit if k not in given]
    if missing:
        raise ConfigError(f"{', '.join(missing)}: missing; a multi-process run needs all of {', '.join(explicit)} "
                          "(or --distributed auto on a cluster)")
    check_coordinator(coordinator)
    if isinstance(num_processes, bool) or not isinstance(num_processes, int) or num_processes < 1:
        raise ConfigError(f"--num-processes: got {num_processes!r}; allowed: an integer >= 1")
    if isinstance(process_id, bool) or not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ConfigError(f"--process-id: got {process_id!r}; allowed: an integer in 0..{num_processes - 1} "
                          f"(--num-processes {num_processes})")
    return True


def initialize(coordinator: Optional[str] = None, num_processes: Optional[int] = None,
               process_id: Optional[int] = None, detection: Optional[str] = None,
               heartbeat_timeout_s: int = 100, initialization_timeout_s: int = 300) -> bool:
    """Join this process to a multi-process run (``jax.distributed.initialize``), or do nothing
    when no set-up is given.

    Args:
        coordinator: ``HOST:PORT`` of process 0 (it serves the coordination service there).
        num_processes: P, the processes of the run.
        process_id: this process's rank, 0..P-1 (process 0 writes the run's files).
        detection: instead of the three above, take them from the cluster environment: one of
            :data:`DETECTION` (``"auto"``: any environment jax knows, SLURM included).
        heartbeat_timeout_s: a process silent this long counts as dead, and the others stop.
        initialization_timeout_s: how long to wait for every process to connect.

    Returns:
        Whether a distributed run was set up.

    Raises:
        ConfigError: bad flags, JAX already started (an array was made first), or no cluster
            environment found for ``detection`` (one line).
    """
    if not check(coordinator, num_processes, process_id, detection):
        return False
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise ConfigError("distributed set-up: JAX has already started (an array exists); call "
                          "mppn_jax.runner.distributed.initialize before anything else that uses JAX")
    # gloo carries XLA:CPU's cross-process collectives (jax's default, set so it stays so);
    # GPUs use NCCL whatever this says.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    kwargs = dict(heartbeat_timeout_seconds=int(heartbeat_timeout_s),
                  initialization_timeout=int(initialization_timeout_s))
    if detection is None:
        host = coordinator.rpartition(":")[0].strip("[]")
        if host in ("localhost", "::1") or host.startswith("127."):
            # A run on one machine: the coordination service listens there only (jax's default
            # is every interface, for the other hosts of a real cluster).
            kwargs["coordinator_bind_address"] = coordinator
        jax.distributed.initialize(coordinator, num_processes, process_id, **kwargs)
        return True
    try:
        jax.distributed.initialize(cluster_detection_method=None if detection == "auto" else detection, **kwargs)
    except ImportError as e:  # mpi4py
        raise ConfigError(f"--distributed {detection}: needs the {e.name} package (pip install {e.name})") from None
    except (ValueError, TypeError, KeyError):  # nothing detected: jax lacks a value, or a job variable
        raise ConfigError(f"--distributed {detection}: no cluster environment found (no SLURM, Open MPI, ... job "
                          "variables); run it under srun / mpirun, or pass --coordinator HOST:PORT "
                          "--num-processes P --process-id I") from None
    return True


def process_count() -> int:
    """Processes in this run (1 without ``jax.distributed``)."""
    import jax

    return jax.process_count()


def is_writer() -> bool:
    """Whether this process writes the run's files (process 0; the only one in a plain run)."""
    import jax

    return jax.process_index() == 0


def gather(values) -> np.ndarray:
    """Every process's ``values`` (same shape and dtype on each), stacked on a leading process
    axis: ``(P, ...)``. One process: ``values[None]``, without a collective."""
    values = np.asarray(values)
    if process_count() == 1:
        return values[None]
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(values))


def together(fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` on every process, where a ``ConfigError`` on any one of them is
    raised on all (the first process's line: :func:`agree_on_error`). One process: just ``fn``."""
    if process_count() == 1:
        return fn(*args, **kwargs)
    error, value = None, None
    try:
        value = fn(*args, **kwargs)
    except ConfigError as e:
        error = e
    agreed = agree_on_error(None if error is None else str(error))
    if agreed is not None:
        raise error if error is not None and str(error) == agreed else ConfigError(agreed)
    return value


def agree_on_error(message: Optional[str]) -> Optional[str]:
    """The first process's error among every process's ``message`` (``None``: no error here),
    so that a check that fails on one process (a file missing on its host) fails on all, with
    the same one line, instead of leaving the others waiting in a collective."""
    if process_count() == 1:
        return message
    raw = (message or "").encode()[:_MESSAGE_BYTES]
    buf = np.zeros((_MESSAGE_BYTES,), np.uint8)
    buf[:len(raw)] = np.frombuffer(raw, np.uint8)
    for rank, row in enumerate(gather(buf)):
        text = bytes(row).rstrip(b"\0").decode(errors="replace")
        if text:
            return text if rank == 0 or text.startswith("process ") else f"process {rank}: {text}"
    return None


@contextlib.contextmanager
def fail_together():
    """Inside, under ``jax.distributed``: a runtime error from XLA (a collective whose peer is
    gone: gloo's "Connection reset by peer") becomes a one-line :class:`ProcessLost`."""
    import jax

    try:
        yield
    except jax.errors.JaxRuntimeError as e:
        if process_count() == 1:
            raise
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ProcessLost(f"process {jax.process_index()} of {process_count()}: a step across the processes "
                          f"failed, most likely because another process died or lost its connection (see its "
                          f"log): {first}") from None


def exit_now(code: int) -> None:
    """End this process at once with ``code``, skipping jax's shutdown, which would wait at a
    barrier for the processes that are gone (until the heartbeat timeout, then abort)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
