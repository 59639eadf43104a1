"""Rendering a recording in the real Rerun viewer without a display, to a PNG.

The viewer (the ``rerun`` executable of rerun-sdk) runs headless (``--headless``: its UI is
driven by an offscreen harness, no window and no X server) on Mesa's software Vulkan driver
(Debian package ``mesa-vulkan-drivers``; ``scripts/setup.sh --viewer`` installs it). One viewer
process serves every screenshot of a ``with`` block: ``Viewer.screenshot`` opens a .rrd (its
default blueprint applies), waits until what the viewer draws has settled, and saves it, one PNG
pixel per logical pixel of the window. The viewer draws only when asked, so a screenshot costs
about a second of CPU; the windowed viewer under Xvfb (``--screenshot-to``) drew at twice the
resolution for as long as it counted down, 13-14 s of CPU for a 1600 x 1000 window.

    with Viewer() as viewer:
        viewer.screenshot("out/default.rrd", "shot.png")

``VirtualDisplay`` is an X server for what needs one (MuJoCo's own viewer, ``pneuseal view``).
"""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rerun.experimental import ViewerClient

from ..errors import PneusealError

WINDOW = (1600, 1000)  # logical pixels, one PNG pixel each
TIMEOUT_S = 120.0  # for the viewer to come up, and for one screenshot to settle
# After it starts, the viewer shows "Listening for gRPC connections" over the top right of the
# viewport (measured: gone 2.4-2.8 s after the start); a screenshot waits until twice that. (Only
# wall time: the viewer does not draw meanwhile.) A notice left in a screenshot could only
# make a view fail its check, never pass one.
NOTICE_S = 6.0
SETTLE_S = 0.25  # two captures this far apart must be identical for the view to count as drawn
LAVAPIPE_DIR = "/usr/share/vulkan/icd.d"


def install_hint(package):
    """What to install for a missing system ``package`` (the headless viewer needs only
    mesa-vulkan-drivers; ``VirtualDisplay`` needs xvfb)."""
    return f"install the Debian package {package} (as root: bash scripts/setup.sh --viewer)"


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
        raise ViewerError(
            "Mesa's software Vulkan driver (lavapipe) not found: "
            + install_hint("mesa-vulkan-drivers")
        )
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
            raise ViewerError(f"Xvfb not found: {install_hint('xvfb')}")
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


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Viewer:
    """A headless Rerun viewer for the lifetime of the ``with`` block (module docstring);
    ``screenshot(rrd, png)`` renders a recording to a PNG of ``window`` pixels."""

    def __init__(self, window=WINDOW, timeout_s=TIMEOUT_S):
        self.window, self.timeout_s = tuple(window), float(timeout_s)
        self.proc = self.client = None

    def __enter__(self):
        # Only lavapipe: the viewer would otherwise also probe the hardware drivers' manifests.
        # RUST_LOG=error: its start-up warnings (software rasteriser, container) stay out of
        # the notifications; its errors still reach the log this reports from.
        env = {
            **os.environ,
            "WGPU_BACKEND": "vulkan",
            "VK_ICD_FILENAMES": lavapipe(),
            "RUST_LOG": "error",
        }
        for name in ("DISPLAY", "WAYLAND_DISPLAY"):
            env.pop(name, None)
        port = _free_port()
        w, h = self.window
        self._log = tempfile.TemporaryFile()
        # its own session: the launcher and the viewer it starts end together (__exit__)
        self.proc = subprocess.Popen(
            [
                viewer_executable(),
                "--headless",
                "--port",
                str(port),
                "--window-size",
                f"{w}x{h}",
                "--hide-welcome-screen",
            ],
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.started = time.monotonic()
        try:
            while True:
                if self.proc.poll() is not None:
                    raise ViewerError(
                        f"the viewer exited with status {self.proc.returncode} at start-up"
                        + self._last_error()
                    )
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                    break
                except OSError:
                    if time.monotonic() - self.started > self.timeout_s:
                        raise ViewerError(
                            f"the viewer did not listen on port {port} within "
                            f"{self.timeout_s:g} s" + self._last_error()
                        ) from None
                    time.sleep(0.05)
            self.client = ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        if self.proc is not None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=10)
            except ProcessLookupError:
                pass
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
            self.proc = self.client = None
            self._log.close()

    def _last_error(self):
        self._log.seek(0)
        lines = [
            ln
            for ln in self._log.read().decode(errors="replace").splitlines()
            if "ERROR" in ln or "panic" in ln
        ]
        return f": {lines[-1].strip()}" if lines else ""

    def screenshot(self, rrd, png):
        """Open ``rrd`` (replacing what was open) and save what the viewer shows to ``png``
        once two captures ``SETTLE_S`` apart are identical. Raises ViewerError if the file is
        missing, the viewer fails or the picture does not settle within ``timeout_s``."""
        rrd, png = Path(rrd).resolve(), Path(png)
        if not rrd.is_file():
            raise ViewerError(f"no recording at {rrd}")
        if png.exists():
            png.unlink()
        c = self.client
        try:
            if c.get_state().recordings:
                c.close("all")
            c.open(str(rrd))
            wait = self.started + NOTICE_S - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            t0, last = time.monotonic(), None
            while True:
                shot = c.take_screenshot()
                if shot == last:
                    break
                if time.monotonic() - t0 > self.timeout_s:
                    raise ViewerError(
                        f"the viewer's picture of {rrd} did not settle within {self.timeout_s:g} s"
                    )
                last = shot
                time.sleep(SETTLE_S)
        except ViewerError:
            raise
        except Exception as exc:  # noqa: BLE001  the viewer's client raises its own kinds
            raise ViewerError(
                f"the viewer failed on {rrd}: {type(exc).__name__}: {exc}" + self._last_error()
            ) from None
        png.write_bytes(shot)
        return png
