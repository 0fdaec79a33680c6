"""One JAX CPU device per core, chosen when ``mppn_jax`` is imported (docs/performance.md).

XLA:CPU gives a process one device unless told otherwise, and the generation step splits the
population's rollouts over the local devices (``mppn_jax.rl.rollout``): on one device the MJX
backend used about a third of a 2-core machine (8.2k against 28.8k env steps/s on
MP-HalfCheetah). JAX fixes the count when its CPU backend starts, so it is set here,
at import, before any array exists; results do not depend on it (bitwise on the pure-JAX envs
and MuJoCo C, 1e-4 on MJX: docs/fidelity.md).

The user's choice wins, in this order: ``XLA_FLAGS=--xla_force_host_platform_device_count=N``,
``jax.config.update("jax_num_cpu_devices", N)`` made before importing ``mppn_jax``, then
``MPPN_JAX_CPU_DEVICES=N`` (``1`` restores JAX's default). When JAX already runs (an array was
made before the import) the count stays as it is.
"""

from __future__ import annotations

import os
from typing import Optional

ENV_VAR = "MPPN_JAX_CPU_DEVICES"
XLA_FLAG = "xla_force_host_platform_device_count"


def cores() -> int:
    """CPU cores this process may run on (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def requested() -> Optional[int]:
    """The count ``MPPN_JAX_CPU_DEVICES`` asks for, or ``None`` when it is unset.

    Raises:
        ConfigError: the variable is set to something other than an integer >= 1.
    """
    raw = os.environ.get(ENV_VAR)
    if raw is None or raw.strip() == "":
        return None
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        from mppn_jax.errors import ConfigError

        raise ConfigError(f"{ENV_VAR}: got {raw!r}; allowed: an integer >= 1 (CPU devices; unset: one per core)")
    return n


def configure() -> Optional[int]:
    """Give JAX's CPU backend one device per core (or ``MPPN_JAX_CPU_DEVICES``) unless the user
    chose a count or JAX has already started.

    Returns:
        The count set, or ``None`` when it was left alone.
    """
    import jax

    n = requested()
    if XLA_FLAG in os.environ.get("XLA_FLAGS", "") or jax.config.jax_num_cpu_devices != -1:
        return None
    n = cores() if n is None else n
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # JAX's backends are up: the count can no longer change
        return None
    return n
