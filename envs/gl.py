"""The OpenGL backend of offscreen rendering (``mujoco.Renderer``; docs/policies.md, "Render").

MuJoCo's Python bindings pick their GL context class once, when ``mujoco`` is first imported,
from ``MUJOCO_GL`` (``egl``, ``osmesa`` or ``glfw``; unset: ``glfw``, which needs a display).
``use_backend`` honours a user's ``MUJOCO_GL``; otherwise it takes EGL, then OSMesa, whichever
library the system has, and GLFW only when there is a display. It sets ``MUJOCO_GL`` for a later
import and, when ``mujoco`` is already imported (an env was built first), points the Renderer's
context class at the chosen backend's, so the order of imports does not matter.

Without a usable backend the error is one line naming the Debian/Ubuntu packages to install.
"""

from __future__ import annotations

import ctypes.util
import os
import platform
import sys
from typing import Callable, Mapping, Optional

from envs.errors import ConfigError

BACKENDS = ("egl", "osmesa", "glfw")
# Debian/Ubuntu packages each backend needs (EGL: glvnd's libEGL, Mesa's EGL vendor and its
# drivers, llvmpipe included, which renders on the CPU; OSMesa: Mesa's off-screen library).
PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6",
            "glfw": "libgl1 libglx-mesa0 and a display (DISPLAY)"}
_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}


class Unavailable(RuntimeError):
    """Rendering cannot run here: a system library or Python package is missing (the one-line
    message says which, and how to install it)."""


class GLUnavailable(Unavailable):
    """No OpenGL backend can render offscreen here."""


def install_hint(backend: Optional[str] = None) -> str:
    """``apt-get install ...`` for ``backend`` (None: EGL, or OSMesa as the alternative)."""
    if backend == "glfw":
        return (f"MUJOCO_GL=glfw needs {PACKAGES['glfw']}; headless, unset MUJOCO_GL or set MUJOCO_GL=egl "
                f"(Debian/Ubuntu: apt-get install {PACKAGES['egl']})")
    if backend == "osmesa":
        return f"install OSMesa (Debian/Ubuntu: apt-get install {PACKAGES['osmesa']}) or use EGL (MUJOCO_GL=egl)"
    return (f"install EGL (Debian/Ubuntu: apt-get install {PACKAGES['egl']}) or OSMesa "
            f"(apt-get install {PACKAGES['osmesa']}, with MUJOCO_GL=osmesa)")


def choose(environ: Mapping[str, str] = os.environ,
           find_library: Callable[[str], Optional[str]] = ctypes.util.find_library) -> str:
    """The backend to render with: ``MUJOCO_GL`` when set, else the first of EGL, OSMesa whose
    library is installed, else GLFW when there is a display.

    Raises:
        ConfigError: ``MUJOCO_GL`` is set to something else than a backend.
        GLUnavailable: the backend's library is missing, or no backend is installed.
    """
    user = environ.get("MUJOCO_GL", "").strip().lower()
    display = bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))
    if user:
        if user == "glx":  # MuJoCo's alias of its GLFW context on Linux
            user = "glfw"
        if user not in BACKENDS:
            raise ConfigError(f"MUJOCO_GL: got {user!r}; allowed: {', '.join(BACKENDS)} (or unset: chosen here)")
        if user in _LIBRARIES and not find_library(_LIBRARIES[user]):
            raise GLUnavailable(f"MUJOCO_GL={user}: lib{_LIBRARIES[user]} is not installed; {install_hint(user)}")
        if user == "glfw" and not display:
            raise GLUnavailable(f"MUJOCO_GL=glfw: no display (DISPLAY is unset); {install_hint('glfw')}")
        return user
    for backend in ("egl", "osmesa"):
        if find_library(_LIBRARIES[backend]):
            return backend
    if display:
        return "glfw"
    raise GLUnavailable(f"no OpenGL library for offscreen rendering (neither libEGL nor libOSMesa); {install_hint()}")


def use_backend(backend: str) -> None:
    """Make ``mujoco.Renderer`` use ``backend``, whether or not ``mujoco`` is imported yet."""
    if platform.system() != "Linux":  # MuJoCo's own choice (CGL on macOS, WGL on Windows)
        return
    os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    if gl_context is None:
        return  # the first ``import mujoco`` reads MUJOCO_GL
    # Imported earlier (with whatever MUJOCO_GL said then): the Renderer looks its context class
    # up on this module each time it is built, so setting it here takes effect.
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    gl_context.GLContext = GLContext


def open_renderer(model, height: int, width: int, backend: str):
    """A ``mujoco.Renderer`` on ``backend`` (call ``use_backend`` first); close it when done.

    Raises:
        GLUnavailable: the context could not be made (e.g. libEGL without Mesa's EGL vendor).
    """
    import mujoco

    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # ImportError, RuntimeError, mujoco.FatalError, OpenGL errors: all one cause
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise GLUnavailable(f"MUJOCO_GL={backend}: cannot create an OpenGL context ({reason}); "
                            f"{install_hint(backend)}") from None
