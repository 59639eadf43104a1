"""Rendering a recording in the real Rerun viewer without a display, to a PNG.

The viewer (the ``rerun`` executable of rerun-sdk) runs under a virtual X server (``Xvfb``)
on Mesa's software Vulkan driver (Debian packages ``xvfb`` and ``mesa-vulkan-drivers``;
``scripts/setup.sh --viewer`` installs them), loads the .rrd, applies its default blueprint
and saves a screenshot with ``--screenshot-to`` (at twice the window size), then quits. The
GL backend cannot render the viewer on Mesa's software rasteriser; Vulkan can. A
1600 x 1000 window takes about 10-20 s on two cores.

    with VirtualDisplay() as display:
        screenshot("out/default.rrd", "shot.png", display)
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from ..errors import PneusealError

WINDOW = (1600, 1000)  # logical pixels; the PNG has twice as many per side
TIMEOUT_S = 300.0  # software rendering of one screenshot: ~10-20 s
LAVAPIPE_DIR = "/usr/share/vulkan/icd.d"
INSTALL_HINT = (
    "install the Debian packages xvfb and mesa-vulkan-drivers "
    "(as root: bash scripts/setup.sh --viewer)"
)


class ViewerError(PneusealError):
    """The viewer or the virtual display could not be started, or saved no screenshot."""


def viewer_executable():
    """The ``rerun`` executable next to this interpreter (rerun-sdk's), else the one on PATH."""
    own = Path(sys.executable).with_name("rerun")
    found = str(own) if own.is_file() else shutil.which("rerun")
    if not found:
        raise ViewerError("no rerun executable found (it comes with rerun-sdk)")
    return found


def lavapipe():
    """Path of the Vulkan driver manifest of Mesa's software renderer."""
    found = sorted(Path(LAVAPIPE_DIR).glob("lvp_icd*.json"))
    if not found:
        raise ViewerError(f"Mesa's software Vulkan driver (lavapipe) not found: {INSTALL_HINT}")
    return str(found[0])


class VirtualDisplay:
    """An Xvfb server on a free display number for the lifetime of the ``with`` block;
    ``str(display)`` is its DISPLAY value (e.g. ":3")."""

    def __init__(self, size=WINDOW, depth=24):
        self.size, self.depth = size, depth
        self.proc = None
        self.display = None

    def __enter__(self):
        xvfb = shutil.which("Xvfb")
        if xvfb is None:
            raise ViewerError(f"Xvfb not found: {INSTALL_HINT}")
        lavapipe()
        read, write = os.pipe()
        w, h = self.size
        # -displayfd: Xvfb picks a free display number and writes it to the pipe once ready.
        self.proc = subprocess.Popen(
            [
                xvfb,
                "-displayfd",
                str(write),
                "-screen",
                "0",
                f"{w}x{h}x{self.depth}",
                "-nolisten",
                "tcp",
            ],
            pass_fds=(write,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        os.close(write)
        with os.fdopen(read) as pipe:
            number = pipe.readline().strip()
        if not number.isdigit():
            err = (
                self.proc.stderr.read().decode(errors="replace").strip().splitlines()
                if self.proc.poll() is not None
                else []
            )
            self.__exit__(None, None, None)
            raise ViewerError(f"Xvfb did not start: {err[-1] if err else 'no display number'}")
        self.display = f":{number}"
        return self

    def __exit__(self, *exc):
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self.proc.stderr.close()
            self.proc = None

    def __str__(self):
        return self.display


def screenshot(rrd, png, display, window=WINDOW, timeout_s=TIMEOUT_S):
    """Open ``rrd`` in the viewer on ``display`` and save what it shows to ``png``
    (2 * window pixels). Raises ViewerError if the viewer fails or writes no image."""
    png = Path(png)
    if png.exists():
        png.unlink()
    # Only lavapipe: the viewer would otherwise also probe the hardware drivers' manifests.
    env = {
        **os.environ,
        "DISPLAY": str(display),
        "WGPU_BACKEND": "vulkan",
        "VK_ICD_FILENAMES": lavapipe(),
    }
    env.pop("WAYLAND_DISPLAY", None)
    cmd = [
        viewer_executable(),
        str(rrd),
        "--screenshot-to",
        str(png),
        "--window-size",
        f"{window[0]}x{window[1]}",
    ]
    try:
        done = subprocess.run(
            cmd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise ViewerError(
            f"the viewer did not save a screenshot of {rrd} within {timeout_s:g} s"
        ) from None
    if done.returncode != 0 or not png.is_file():
        lines = [
            ln
            for ln in done.stdout.decode(errors="replace").splitlines()
            if "ERROR" in ln or "panic" in ln
        ]
        raise ViewerError(
            f"the viewer exited with status {done.returncode} without a screenshot of {rrd}"
            + (f": {lines[-1].strip()}" if lines else "")
        )
    return png
