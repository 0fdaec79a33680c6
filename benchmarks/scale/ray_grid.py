"""The experiment grid's cells as Ray tasks (``experiments.py run --ray [ADDRESS]``; the ``cluster`` extra).

Each unfinished cell becomes one Ray task asking for ``cpus_per_cell`` CPUs. The task runs the
grid's own per-cell function (``experiments.compute_cell``, the serial runner's) and returns
the cell's record and arrays; the driver writes them atomically, so the output folder need
not be shared with the workers and a failed cell leaves no file behind. The record's scored
fields and front are the serial runner's, bit for bit: a cell's numbers do not depend on the
device or thread count (docs/fidelity.md), only its timings and ``versions`` do.

Inside a task, JAX gets one CPU device per CPU of the task (``MPPN_JAX_CPU_DEVICES`` in the
task's runtime env, read when the worker imports ``mppn_jax``) and MuJoCo C as many threads
(``nthread``, recorded in the cell's config): a Ray worker sees the whole node, and would
otherwise split every core among its devices while other cells run beside it.

A cell whose task raises, or whose worker dies, is submitted once more; if that fails too, it
is reported (a line, and ``OUT/failed/<cell>.json`` naming the error) and the others go on.
Progress is one line per change: a cell started, done, retried or failed, with the counts. A
cell counts as running from its start until the driver sees it end, so for a moment after a
cell ends (longer when its worker died) the count can include it beside the cell that took its
CPUs; Ray itself never runs more tasks than the CPUs hold.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from typing import Callable, Optional, Sequence

from mppn_jax.runner.checkpoint import atomic_write_json
from mppn_jax.errors import ConfigError

INSTALL_HINT = "--ray: needs Ray, the cluster extra: pip install -e \".[cluster]\""


def import_ray():
    """``ray``, or a one-line ``ConfigError`` naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    return ray


class _Starts:
    """An actor the tasks tell when they start (Ray's own task states need its dashboard)."""

    def __init__(self):
        self.seen = []

    def started(self, name: str, attempt: int) -> None:
        self.seen.append((name, attempt))

    def drain(self) -> list:
        seen, self.seen = self.seen, []
        return seen


def _attempt(cell_fn, job, threads, starts, attempt):
    """The task: announce the start, then run the cell."""
    # Not waited on: a task blocked in ray.get lends its CPUs to the next task, which would then
    # run beside it on the same cores.
    starts.started.remote(job.name, attempt)
    return cell_fn(job, threads)


def error_line(err: BaseException) -> str:
    """``Type: message`` of a failed task's own exception (a worker crash names itself)."""
    cause = getattr(err, "cause", None)
    err = cause if isinstance(cause, BaseException) else err
    first = (str(err).strip().splitlines() or [""])[0]
    return f"{type(err).__name__}: {first}"


def _largest_node_cpus(ray) -> float:
    return max((n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)


def connect(address: Optional[str], num_cpus: Optional[int] = None) -> bool:
    """Start a local Ray (``address=None``, over ``num_cpus`` CPUs, default every core) or
    connect to the cluster at ``address``; nothing when Ray already runs in this process.

    Returns:
        Whether this call started or connected Ray (and so should shut it down).
    """
    if not address and "ray" not in sys.modules:
        # A local Ray need not listen on the network: with this (Ray's own switch for
        # single-machine use, read when ray is imported) it binds 127.0.0.1 only.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = import_ray()
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address)
    else:
        from mppn_jax.runner.devices import cores

        # address="local": a new Ray of our own, never a cluster that RAY_ADDRESS or a
        # leftover /tmp/ray/ray_current_cluster names (ray.init()'s default would join it).
        ray.init(address="local", num_cpus=num_cpus or cores(), include_dashboard=False)
    return True


def run(jobs: Sequence, out: str, cell_fn: Callable, write_fn: Callable, *, is_done: Callable,
        summary: Callable = lambda record: "", address: Optional[str] = None, cpus_per_cell: Optional[int] = None,
        retries: int = 1, log: Callable[[str], None] = lambda line: print(line, flush=True)) -> list:
    """Run the unfinished ``jobs`` as Ray tasks and write each finished cell.

    Args:
        jobs: the cells (objects with a ``name``), in the order they are submitted.
        out: the grid's output folder; failures go to ``out/failed/<name>.json``.
        cell_fn: ``cell_fn(job, threads) -> (record, arrays)``, run inside the task (pickled by
            value, so the workers need ``mppn_jax`` installed but not this repository's scripts).
        write_fn: ``write_fn(out, job, record, arrays)``, the driver's atomic write.
        is_done: ``is_done(job)``, true for a finished cell (skipped).
        summary: the line logged for a finished cell's record.
        address: a Ray cluster's address; ``None``: a local Ray over this machine's cores
            (a Ray already started in this process is used as it is).
        cpus_per_cell: CPUs per task (JAX devices and MuJoCo C threads); ``None``: this
            machine's cores.
        retries: attempts after the first for a failed cell.
        log: where progress lines go.

    Returns:
        ``[(name, error line)]`` of the cells that failed every attempt.

    Raises:
        ConfigError: Ray is not installed, or no node has ``cpus_per_cell`` CPUs.
    """
    started_here = connect(address)
    import ray
    import ray.cloudpickle as cloudpickle

    from mppn_jax.runner.devices import cores

    cpus = int(cpus_per_cell or cores())
    # Pickled by value: a cluster's workers need not have the driver's scripts on their path.
    for fn in (cell_fn, _attempt):  # (_Starts lives beside _attempt)
        if fn.__module__ != "__main__" and fn.__module__ in sys.modules:
            cloudpickle.register_pickle_by_value(sys.modules[fn.__module__])
    starts = None
    pending: dict = {}  # ObjectRef -> (job, attempt)
    try:
        largest = _largest_node_cpus(ray)
        if cpus > largest:
            raise ConfigError(f"--cpus-per-cell: got {cpus}; allowed: 1 to {int(largest)} (the CPUs of the largest "
                              "Ray node: a larger task would never be scheduled)")
        todo = []
        for job in jobs:
            if is_done(job):
                log(f"skip {os.path.join(out, 'cells', job.name)}.json (done)")
            else:
                todo.append(job)
        if not todo:
            return []
        starts = ray.remote(num_cpus=0)(_Starts).remote()
        task = ray.remote(_attempt).options(
            num_cpus=cpus, max_retries=0,  # retried here, so that every attempt is seen and counted
            runtime_env={"env_vars": {"MPPN_JAX_CPU_DEVICES": str(cpus)}})
        running, ended, failed, done = set(), set(), [], 0  # running, ended: {(name, attempt)}

        def status(what: str) -> None:
            queued = len(pending) - len(running)
            log(f"ray: {what} | {done} done, {len(running)} running, {queued} queued, {len(failed)} failed "
                f"of {len(todo)}")

        def submit(job, attempt: int) -> None:
            pending[task.remote(cell_fn, job, cpus, starts, attempt)] = (job, attempt)

        for job in todo:
            submit(job, 1)
        log(f"ray: {len(todo)} cells, {cpus} CPUs each, on {ray.cluster_resources().get('CPU', 0):g} CPUs "
            f"({len(jobs) - len(todo)} done before)")
        t0 = {}
        while pending:
            ray.wait(list(pending), num_returns=1, timeout=1.0)  # until a cell ends, or a second
            new = ray.get(starts.drain.remote())
            # Every cell ended by now (one ray.wait returns one even when two ended at once),
            # asked after the starts and handled before them, so that a start is rarely counted
            # beside the cell whose CPUs it took. Rarely, not never: Ray hands a worker's CPUs on
            # before the driver sees its result, and a dead worker's failure arrives later still.
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
            for ref in ready:
                job, attempt = pending.pop(ref)
                key = (job.name, attempt)
                running.discard(key)
                ended.add(key)
                try:
                    record, arrays = ray.get(ref)
                except ray.exceptions.RayError as e:  # the task raised, or its worker died
                    line = error_line(e)
                    if attempt <= retries:
                        submit(job, attempt + 1)
                        status(f"retrying {job.name} after {line}")
                    else:
                        failed.append((job.name, line))
                        atomic_write_json(os.path.join(out, "failed", job.name + ".json"),
                                          {"cell": job.name, "attempts": attempt, "error": line,
                                           "detail": "".join(traceback.format_exception_only(type(e), e))})
                        status(f"FAILED {job.name}: {line}")
                    continue
                write_fn(out, job, record, arrays)
                stale = os.path.join(out, "failed", job.name + ".json")  # from an earlier run
                if os.path.exists(stale):
                    os.unlink(stale)
                done += 1
                status(f"done {job.name}" + (f" in {time.monotonic() - t0[key]:.1f} s" if key in t0 else ""))
                if summary(record):
                    log(summary(record))
            for key in new:  # after the ends: a start can arrive with or after its own end (not waited on)
                if key not in ended:
                    running.add(key)
                    t0[key] = time.monotonic()
                    status(f"started {key[0]}" + (f" (attempt {key[1]})" if key[1] > 1 else ""))
        if failed:
            log(f"ray: {len(failed)} of {len(todo)} cells failed: " + ", ".join(name for name, _ in failed)
                + f" (see {os.path.join(out, 'failed')})")
        return failed
    finally:
        for ref in pending:  # interrupted: leave no task of this grid running on a shared cluster
            ray.cancel(ref, force=True)
        if starts is not None:
            ray.kill(starts)
        if started_here:
            ray.shutdown()
