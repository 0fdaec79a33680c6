"""The files around a run: which fields a resume may change, the versions a run's files
record, and the checks on a checkpoint and an output folder made before anything compiles
(signals: ``mppn_jax/runner/signals.py``).
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import tempfile
from typing import Any, Dict, Optional

import jax

from mppn_jax.runner.config import Config, ConfigError

# Fields that may differ between a checkpointed run and the run that resumes it.
RESUMABLE_CHANGES = ("generations", "progress", "checkpoint_every", "count_flops", "tensorboard")
# Versions a checkpoint must share with the run that resumes it (bitwise resume needs them).
RESUME_VERSIONS = ("mppn_jax", "jax", "jaxlib", "mujoco")
# Files whose presence marks a folder as holding a run.
RUN_FILES = ("results.json", "checkpoint.npz", "front.npz")


def versions() -> Dict[str, str]:
    """The library versions and machine a run's files record (a resume must match
    ``RESUME_VERSIONS``). Reads mujoco's version from its package metadata: importing it
    costs time, and a pure-JAX run need not have it installed."""
    from mppn_jax._version import __version__

    try:
        mujoco_version = importlib.metadata.version("mujoco")
    except importlib.metadata.PackageNotFoundError:
        mujoco_version = ""
    return {
        "mppn_jax": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else "",
        "mujoco": mujoco_version,
        "backend": jax.default_backend(),
        "devices": str(jax.devices()),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpus": os.cpu_count(),
    }


def _cpu_model() -> str:
    """The CPU's model name (benchmark figures differ by machine, not just by core count)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _defaults() -> Dict[str, Any]:
    """Every ``Config`` field's default, as ``to_dict`` writes it."""
    return Config().to_dict()


def check_resume(config: Config, header: Dict[str, Any], path: str) -> None:
    """Refuse a resume the checkpoint cannot serve, before anything compiles.

    Args:
        config: the resolved config of the resuming run.
        header: :func:`checkpoint.read_header` of the checkpoint.
        path: the checkpoint's path (for the message).

    Raises:
        ConfigError: fields other than ``RESUMABLE_CHANGES`` differ, the library versions
            differ, or ``config.generations`` is not above the checkpoint's generation.
    """
    # A field the checkpoint's config does not name is newer than the run that wrote it: that
    # run had its default (a run recorded before the MOPPO fields existed).
    saved = {**_defaults(), **header["config"]}
    now = config.to_dict()
    diff = sorted(k for k in now if k not in RESUMABLE_CHANGES and saved.get(k) != now[k])
    mine = versions()
    diff += sorted(f"versions.{k}" for k in RESUME_VERSIONS
                   if k in header["versions"] and header["versions"][k] != mine.get(k))
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} there, {now.get(k)!r} here" for k in diff[:3] if not k.startswith("versions."))
        raise ConfigError(
            f"resume: the checkpoint was written by a different config (fields {diff} differ"
            f"{'; ' + shown if shown else ''}); only {list(RESUMABLE_CHANGES)} may change"
        )
    done = header["generation"]
    if config.generations <= done:
        raise ConfigError(
            f"config.generations: got {config.generations}; allowed: more than {done}, the generation of "
            f"{path} (pass --generations N to extend the run)"
        )


def check_out_dir(out_dir: str, resume: Optional[str] = None, overwrite: bool = False) -> None:
    """Make sure results can be written to ``out_dir`` and would destroy nothing, before
    anything compiles. Creates the folder.

    Raises:
        ConfigError: ``out_dir`` is a file or under one, cannot be written, or already holds a
            run that is neither the one being resumed nor allowed to be replaced.
    """
    what = f"out_dir: {out_dir}"
    path = os.path.abspath(out_dir)
    if os.path.exists(path) and not os.path.isdir(path):
        raise ConfigError(f"{what}: is a file; allowed: a folder (new, empty, or the run being resumed)")
    parent = path
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ConfigError(f"{what}: {parent} is a file, not a folder; allowed: a path of folders")
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise ConfigError(f"{what}: cannot write there ({e.strerror or e}); allowed: a writable folder") from None
    held = [f for f in RUN_FILES if os.path.exists(os.path.join(path, f))]
    if not held or overwrite:
        return
    if resume is not None and os.path.samefile(os.path.dirname(os.path.abspath(resume)), path):
        return
    raise ConfigError(
        f"{what}: already holds a run ({', '.join(held)}); pass --resume {os.path.join(out_dir, 'checkpoint.npz')} "
        "to continue it, --overwrite (overwrite=True) to replace it, or another --out"
    )


