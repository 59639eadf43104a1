"""Choosing MuJoCo's OpenGL backend for offscreen rendering on a machine without a display.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and defaults to GLFW, which
needs a display. So this runs before anything in the package imports mujoco (first line of
``pneuseal_mj/__init__.py``): with no ``DISPLAY``/``WAYLAND_DISPLAY`` and no ``MUJOCO_GL`` set
by the user, it sets ``MUJOCO_GL=egl`` when an EGL library is installed (Mesa's: Debian
``libegl1 libegl-mesa0 libgl1-mesa-dri``), else ``osmesa`` when OSMesa is (``libosmesa6``).
A user's own ``MUJOCO_GL`` always wins; with a display GLFW's default stays.
"""

import ctypes
import os

# backend name -> shared libraries that provide it (any one)
HEADLESS = (
    ("egl", ("libEGL.so.1", "libEGL.so")),
    ("osmesa", ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")),
)


def loadable(name):
    """Whether the dynamic loader finds library ``name`` (a dlopen: under 1 ms; ``ctypes.util.
    find_library`` would run ldconfig, about 20 ms, on every import)."""
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def choose(environ=os.environ, available=loadable):
    """Set ``environ["MUJOCO_GL"]`` for a display-less process; returns the backend in effect
    (None: MuJoCo's default, GLFW)."""
    if environ.get("MUJOCO_GL") or environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return environ.get("MUJOCO_GL") or None
    for backend, libraries in HEADLESS:
        if any(available(name) for name in libraries):
            environ["MUJOCO_GL"] = backend
            return backend
    return None
