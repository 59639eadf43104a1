"""Drawing a model's configurations: MuJoCo's offscreen renderer on a display copy of the model.

The display model is the ``scene.xml`` beside the model file (floor, light and camera around
``<include file="MODEL.xml"/>``) when it has the same joints and bodies, else the model file
itself; either way compiled without the pneumatic numerics. A configuration is drawn from
``qpos`` alone: ``mj_fwdPosition`` places the bodies, and since it stops before the velocity
stage MuJoCo never calls the passive-force callback for a drawing (the callback's bookkeeping
would count a call on an unregistered pneumatic model as a stray).

Without a display the OpenGL backend is EGL or OSMesa (``gl_backend``, chosen when the package
is imported); the Debian packages ``libegl1 libegl-mesa0 libgl1-mesa-dri`` provide EGL.
Software rendering (Mesa's llvmpipe) spends most of a frame on the shadow map and reflections:
the renderer draws shadows from a map of at most ``SHADOW_MAP`` pixels a side (MuJoCo's default
4096 costs about twice the time of the whole frame at 1024, and looks the same at video sizes)
and no reflections.
"""

import copy
import os
from pathlib import Path

import mujoco
import numpy as np

from .errors import PneusealError
from .mjcf import PREFIX
from .model import SCENE

INSTALL_HINT = (
    "without a display MuJoCo renders with EGL (Debian packages libegl1 libegl-mesa0 "
    "libgl1-mesa-dri; as root: bash scripts/setup.sh --viewer) and needs MUJOCO_GL=egl set "
    "before mujoco is imported"
)
FREE_CAMERA = "free"
SHADOW_MAP = 1024  # [pixels a side]


class RenderError(PneusealError):
    """Offscreen rendering is unavailable, or a camera or image size is not one the model has."""


def _same_layout(a, b):
    names = lambda m: [m.joint(i).name for i in range(m.njnt)]  # noqa: E731
    return a.nq == b.nq and a.nbody == b.nbody and names(a) == names(b)


def _compile_without_units(path):
    spec = mujoco.MjSpec.from_file(str(path))
    for numeric in list(spec.numerics):
        if numeric.name.startswith(PREFIX):
            spec.delete(numeric)
    return spec.compile()


def display_model(pmodel):
    """An ``MjModel`` to draw ``pmodel``'s configurations with (same qpos layout and bodies).

    The scene beside the model file if it matches, else the model file, both without the
    pneumatic numerics; a model built in memory is drawn from a copy of itself. Shadows come
    from a map of at most ``SHADOW_MAP`` pixels a side.
    """
    m = _display_model(pmodel)
    m.vis.quality.shadowsize = min(m.vis.quality.shadowsize, SHADOW_MAP)
    return m


def _display_model(pmodel):
    source = Path(pmodel.source)
    if not source.is_file():
        return copy.copy(pmodel.model)
    scene = source.with_name(SCENE)
    if scene.is_file() and scene != source:
        try:
            m = _compile_without_units(scene)
        except ValueError:
            m = None  # a scene.xml that is not this model's: draw the model itself
        if m is not None and _same_layout(m, pmodel.model):
            return m
    m = _compile_without_units(source)
    if not _same_layout(m, pmodel.model):  # the file changed since it was loaded
        return copy.copy(pmodel.model)
    return m


def camera_id(m, camera=None):
    """The camera id to draw with: ``camera`` by name, "free" (-1: MuJoCo's free camera around
    the model), or None for the model's first camera (free if it has none)."""
    if camera is None:
        return 0 if m.ncam else -1
    if camera == FREE_CAMERA:
        return -1
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        names = [m.camera(i).name for i in range(m.ncam)]
        raise RenderError(
            f"camera {camera!r} not in the model; cameras: {', '.join([*names, FREE_CAMERA])}"
        )
    return cid


def parse_size(text):
    """``"WxH"`` -> (width, height) [pixels], both even (H.264's 4:2:0 chroma) and >= 16."""
    w, sep, h = str(text).lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit()):
        raise ValueError(f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}")
    w, h = int(w), int(h)
    if w < 16 or h < 16 or w % 2 or h % 2 or w > 8192 or h > 8192:
        raise ValueError(
            f"width and height must be even numbers of pixels from 16 to 8192, got {text!r}"
        )
    return w, h


class FrameRenderer:
    """Offscreen images of ``pmodel``'s configurations, ``width`` x ``height`` pixels.

    ``frame(qpos)`` -> (height, width, 3) uint8. ``camera`` as in ``camera_id``. Raises
    ``RenderError`` at construction when no OpenGL context can be made. Close it (or use it as
    a context manager) to free the GL context.
    """

    def __init__(self, pmodel, width, height, camera=None):
        m = display_model(pmodel)
        g = m.vis.global_
        g.offwidth, g.offheight = max(g.offwidth, width), max(g.offheight, height)
        self.model, self.camera = m, camera_id(m, camera)
        self.width, self.height = width, height
        try:
            self.renderer = mujoco.Renderer(m, height, width)
        except Exception as exc:  # noqa: BLE001  GLFW, EGL and OSMesa each fail their own way
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise RenderError(
                f"cannot render offscreen (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: "
                f"{reason}); {INSTALL_HINT}"
            ) from None
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.data = mujoco.MjData(m)

    def frame(self, qpos):
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_fwdPosition(self.model, d)
        self.renderer.update_scene(d, camera=self.camera)
        return self.renderer.render()

    def close(self):
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def draw_text(image, lines):
    """``image`` (H, W, 3 uint8) with ``lines`` of text in a dark box at its top-left corner."""
    from PIL import Image, ImageDraw, ImageFont  # pillow comes with matplotlib

    h = image.shape[0]
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture, "RGBA")
    font = ImageFont.load_default(size=max(10, h // 32))
    text = "\n".join(lines)
    left, top, right, bottom = draw.multiline_textbbox((8, 6), text, font=font)
    draw.rectangle((left - 5, top - 4, right + 5, bottom + 5), fill=(0, 0, 0, 150))
    draw.multiline_text((8, 6), text, font=font, fill=(255, 255, 255, 255))
    return np.asarray(picture)
