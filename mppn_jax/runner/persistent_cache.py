"""JAX's persistent compilation cache for runs: a second run of the same shapes loads its
compiled programs from disk instead of compiling them again (docs/performance.md, "Start-up").

``python -m mppn_jax run`` turns it on by default in ``$MPPN_JAX_CACHE/xla`` (default
``~/.cache/mppn_jax/xla``, beside the ``mujoco`` backend's built handlers); ``--compile-cache
DIR`` chooses another folder and ``--no-compile-cache`` turns it off. Without the flag, a folder
already set through JAX (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is left as it is. The Python API
leaves JAX's configuration alone; call :func:`enable` to opt in.

Keys are JAX's: the lowered program, the compile options and the jax/jaxlib versions, so a
changed program or upgrade never loads a stale entry. The ``mujoco`` backend's programs are
cacheable because the FFI stepper id they carry is a key of the model's content
(``envs.mujoco_native.stepper_id``), not a per-process counter. Programs that call back into
Python (the backend's ``pure_callback`` fallback) are never written (JAX's rule).

The cache is trusted code: like JAX's own guide says, do not point it at a folder others can
write to.
"""

from __future__ import annotations

import os
from typing import Optional

import jax

# Compiles shorter than this are not written: they cost less than the file they would make.
MIN_COMPILE_TIME_S = 0.5
# The least recently used entries go once the folder holds more than this.
MAX_SIZE_BYTES = 2 << 30


def default_dir() -> str:
    """``$MPPN_JAX_CACHE/xla`` (default ``$XDG_CACHE_HOME/mppn_jax/xla`` or ``~/.cache/mppn_jax/xla``)."""
    from envs.native_build import cache_dir

    return os.path.join(cache_dir(), "xla")


def current_dir() -> Optional[str]:
    """The folder JAX's persistent cache uses now, or ``None`` when it is off."""
    return jax.config.jax_compilation_cache_dir or None


def enable(path: Optional[str] = None, min_compile_time_s: float = MIN_COMPILE_TIME_S,
           max_size_bytes: int = MAX_SIZE_BYTES) -> Optional[str]:
    """Turn on JAX's persistent compilation cache (with no ``path``: unless a folder is already set).

    Call it before the first compile of the process: JAX opens its cache once.

    Args:
        path: the folder (created if missing); default :func:`default_dir`.
        min_compile_time_s: compiles shorter than this are not written.
        max_size_bytes: the folder's bound (least recently used entries go first).

    Returns:
        The folder in use, or ``None`` when it could not be created (the run then compiles as
        usual).
    """
    if path is None and current_dir() is not None:
        return current_dir()
    path = os.path.abspath(os.path.expanduser(path or default_dir()))
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_compilation_cache_max_size", int(max_size_bytes))
    return path
