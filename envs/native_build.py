"""Build and load the XLA FFI handlers of the ``mujoco`` backend (``envs/native_ffi.cc``).

The handlers are compiled on first use with the system's C++ compiler (``$CXX``, else ``c++``
or ``g++``) against the installed jaxlib's FFI headers and the installed mujoco's headers and
library, and cached per (source, jaxlib, mujoco, compiler) under ``$MPPN_JAX_CACHE`` (default
``$XDG_CACHE_HOME/mppn_jax`` or ``~/.cache/mppn_jax``; where that cannot be written, a
per-user folder in the system's temporary directory). The library is written to a temporary
name and renamed, so concurrent processes never load a half-written file. Where no compiler or
build works, ``load()`` raises ``NativeBuildError`` and the backend falls back to
``jax.pure_callback`` (``native_call="auto"``).
"""

from __future__ import annotations

import ctypes
import glob
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from typing import Optional

import jax
import jaxlib
import mujoco

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "native_ffi.cc")
TARGETS = {"step": "mppn_native_step", "reset": "mppn_native_reset"}


class NativeBuildError(RuntimeError):
    """The FFI handlers could not be built or loaded."""


_LOCK = threading.Lock()
_LIB: Optional[ctypes.CDLL] = None
_ERROR: Optional[str] = None


def _compiler() -> Optional[str]:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _mujoco_library() -> str:
    root = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(root, "libmujoco.so*")) + glob.glob(os.path.join(root, "libmujoco*.dylib")))
    if not found:
        raise NativeBuildError(f"no libmujoco shared library next to {mujoco.__file__}")
    return found[0]


def cache_dir() -> str:
    base = os.environ.get("MPPN_JAX_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "mppn_jax")
    return base


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


def _build(cxx: str) -> str:
    library = _mujoco_library()
    source = open(SOURCE, "rb").read()
    tag = hashlib.sha256(b"\0".join([source, jaxlib.__version__.encode(), mujoco.__version__.encode(),
                                     cxx.encode(), library.encode()])).hexdigest()[:16]
    name = f"native_ffi-{tag}.so"
    out_dir = cache_dir()
    # A read-only cache may still hold a built library; otherwise an unwritable one costs a
    # build in the temporary directory, not the fast path.
    if not os.path.exists(os.path.join(out_dir, name)) and not _writable(out_dir):
        fallback = os.path.join(tempfile.gettempdir(), f"mppn_jax-{getattr(os, 'getuid', lambda: 'user')()}")
        if not _writable(fallback):
            raise NativeBuildError(f"no writable cache directory for the FFI handlers ({out_dir} or {fallback}); "
                                   f"set MPPN_JAX_CACHE")
        out_dir = fallback
    target = os.path.join(out_dir, name)
    if os.path.exists(target):
        return target
    fd, tmp = tempfile.mkstemp(prefix=".native_ffi-", suffix=".so", dir=out_dir)
    os.close(fd)
    libdir = os.path.dirname(library)
    cmd = [cxx, "-O2", "-std=c++17", "-shared", "-fPIC", SOURCE, "-o", tmp,
           "-I", jax.ffi.include_dir(), "-I", os.path.join(os.path.dirname(mujoco.__file__), "include"),
           f"-L{libdir}", f"-l:{os.path.basename(library)}", f"-Wl,-rpath,{libdir}"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if done.returncode != 0:
            raise NativeBuildError(f"{' '.join(cmd)} failed:\n{done.stderr[-4000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return target


def load() -> ctypes.CDLL:
    """The built library, with its FFI targets registered with XLA (once per process).

    Raises:
        NativeBuildError: no C++ compiler, a failed build, or a library that does not load.
    """
    global _LIB, _ERROR
    with _LOCK:
        if _LIB is not None:
            return _LIB
        if _ERROR is not None:
            raise NativeBuildError(_ERROR)
        try:
            cxx = _compiler()
            if cxx is None:
                raise NativeBuildError("no C++ compiler found (set CXX, or install g++)")
            lib = ctypes.CDLL(_build(cxx))
            lib.mppn_native_register.restype = ctypes.c_int
            lib.mppn_native_register.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                                                 ctypes.POINTER(ctypes.c_int), ctypes.c_char_p, ctypes.c_int]
            lib.mppn_native_unregister.restype = None
            lib.mppn_native_unregister.argtypes = [ctypes.c_int64]
            jax.ffi.register_ffi_target(TARGETS["step"], jax.ffi.pycapsule(lib.MppnNativeStep), platform="cpu")
            jax.ffi.register_ffi_target(TARGETS["reset"], jax.ffi.pycapsule(lib.MppnNativeReset), platform="cpu")
        except (NativeBuildError, OSError, AttributeError) as e:
            _ERROR = str(e)
            raise NativeBuildError(_ERROR) from e
        _LIB = lib
        return lib
