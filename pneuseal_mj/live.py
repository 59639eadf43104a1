"""The closed loop live in MuJoCo's viewer window (``pneuseal view``), and a window to show states.

``Window`` is MuJoCo's passive viewer (``mujoco.viewer.launch_passive``) on a display copy of
the model (``render.display_model``: the scene beside the model file, without the pneumatic
numerics, so nothing the viewer computes reaches the gas callback). It never steps: ``show``
copies a configuration into it and syncs. On every sync the viewer writes the force of the
user's mouse perturbation (Ctrl + right/left drag on a body) into the display data's
``xfrc_applied``.

``LiveRun`` is an ``on_sample`` hook of ``simulation.simulate``, so the run is the one loop of
``pneuseal simulate`` (same plant, controllers, sensors, results) with four additions between
samples: it sleeps to keep simulated time at ``speed`` times wall time (never ahead of it;
behind when the machine is too slow, which the shown real-time factor tells); at most
``SYNC_HZ`` times per wall-clock second it shows the plant's state and copies the perturbation
force into the plant's ``xfrc_applied`` (held until the next update; zero unless the user
drags, so an untouched run is sample for sample that of ``pneuseal simulate``); it blocks
while paused (space); and it ends the run by raising ``ViewerClosed`` (window closed) or
``RestartRequested`` (backspace), both ``SimulationError``s, so the run's samples so far come
with them. The real-time factor is shown in the window's top-right corner.
"""

import os
import threading
import time
import warnings
from pathlib import Path

import mujoco
import numpy as np

from .errors import SimulationError
from .render import RenderError, display_model

SYNC_HZ = 60.0  # window updates per second of wall time, at most [1/s]
RTF_WINDOW_S = 0.5  # [s] of wall time the shown real-time factor is measured over
KEY_PAUSE = 32  # GLFW key codes: space
KEY_RESTART = 259  # backspace
PAUSED_POLL_S = 1 / 30  # [s] how often a paused run looks at the window
CLOSE_TIMEOUT_S = 10.0  # [s] for the viewer's threads to end once the window is closed


class ViewerClosed(SimulationError):
    """The viewer window was closed; ``result`` holds the run up to then."""


class RestartRequested(SimulationError):
    """The user asked for the run to start over (backspace)."""


def require_display():
    """RenderError unless GLFW can start (a display to open a window on).

    The viewer's own thread would end the whole process on a failed GLFW start (MuJoCo's error
    handler exits), so this is tried first, where it is an error.
    """
    import glfw  # a dependency of mujoco; only when a window is wanted

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # GLFW's own warning says what the error says
        started = glfw.init()
    if not started:
        raise RenderError(
            "cannot open MuJoCo's viewer window: GLFW found no display "
            f"(DISPLAY={os.environ.get('DISPLAY', '')!r})"
        )


class Window:
    """MuJoCo's viewer showing ``pmodel``'s configurations; ``key_callback(keycode)`` gets the
    keys pressed in it (from the viewer's thread). Raises ``RenderError`` without a display."""

    def __init__(self, pmodel, key_callback=None):
        import mujoco.viewer  # GLFW: only when a window is wanted

        require_display()
        if not Path(pmodel.source).is_file():
            # the display copy of a model built in memory keeps its pneumatic numerics, and the
            # viewer's own mj_forward on it would reach the gas callback
            raise RenderError(
                f"MuJoCo's viewer shows models loaded from a file, not {pmodel.source}"
            )
        self.model = display_model(pmodel)
        self.data = mujoco.MjData(self.model)
        before = set(threading.enumerate())
        try:
            self.handle = mujoco.viewer.launch_passive(
                self.model, self.data, key_callback=key_callback
            )
        except Exception as exc:  # noqa: BLE001  GLFW's errors have no common type
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise RenderError(
                f"cannot open MuJoCo's viewer window (it needs a display): {reason}"
            ) from None
        self._last = -np.inf
        # the viewer's threads (launch_passive does not return them): close() waits for them,
        # since GLFW torn down at exit under a still-running render loop crashes the process
        self._threads = [t for t in threading.enumerate() if t not in before]

    def is_running(self):
        return self.handle.is_running()

    def show(self, qpos, texts=None, min_interval_s=0.0):
        """Show configuration ``qpos`` (and ``texts``: (left, right) strings for the top-right
        corner) unless the last update was less than ``min_interval_s`` of wall time ago."""
        now = time.perf_counter()
        if now - self._last < min_interval_s or not self.handle.is_running():
            return
        self._last = now
        with self.handle.lock():
            self.data.qpos[:] = qpos
            mujoco.mj_fwdPosition(self.model, self.data)
        if texts is not None:
            self.handle.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPRIGHT, *texts))
        self.handle.sync()

    @property
    def perturbation(self):
        """The viewer's perturbation forces and torques per body, (nbody, 6) [N, N m]."""
        return self.data.xfrc_applied

    def close(self):
        self.handle.close()
        for t in self._threads:
            t.join(timeout=CLOSE_TIMEOUT_S)
        self._threads = []


class LiveRun:
    """The ``on_sample`` hook showing a run in ``window`` in real time (``speed`` times it)."""

    def __init__(self, window, control_period_s, speed=1.0):
        self.window, self.L, self.speed = window, control_period_s, speed
        self.paused = False
        self.restart = False
        self.rtf = float("nan")  # real-time factor over the last sync interval
        self._t0 = None
        self._mark = None  # (simulated, wall) time where the real-time factor is measured from
        self._synced = None  # wall time the last window update ended

    def key(self, keycode):
        """Window key handler (viewer thread): space pauses and resumes, backspace restarts."""
        if keycode == KEY_PAUSE:
            self.paused = not self.paused
        elif keycode == KEY_RESTART:
            self.restart = True

    def _texts(self, t):
        state = "paused" if self.paused else f"{self.rtf:.2f}"
        return (
            "time [s]\nreal-time factor\nspace: pause, backspace: restart",
            f"{t:.3f}\n{state}\n",
        )

    def _check(self, t):
        if not self.window.is_running():
            raise ViewerClosed(f"the viewer window was closed at t = {t:.3f} s")
        if self.restart:
            raise RestartRequested(f"restart requested at t = {t:.3f} s")

    def __call__(self, k, plant):
        t = (k + 1) * self.L
        now = time.perf_counter()
        if self._t0 is None:
            self._t0, self._mark, self._synced = now - t / self.speed, (t, now), -np.inf
        ahead = self._t0 + t / self.speed - now
        if ahead > 0:
            time.sleep(ahead)
            now = time.perf_counter()
        if now - self._synced < 1.0 / SYNC_HZ:
            return
        self._check(t)
        t_mark, wall_mark = self._mark
        if now - wall_mark >= RTF_WINDOW_S:
            self.rtf = (t - t_mark) / (now - wall_mark)
            self._mark = (t, now)
        self.window.show(plant.data.qpos, self._texts(t))
        if self.paused:
            paused_at = time.perf_counter()
            while self.paused:
                self._check(t)
                self.window.show(plant.data.qpos, self._texts(t))
                time.sleep(PAUSED_POLL_S)
            resumed = time.perf_counter()
            self._t0 += resumed - paused_at
            self._mark = (t, resumed)
        # the user's drag acts on the plant from this sample until the next update
        plant.data.xfrc_applied[:] = self.window.perturbation
        self._synced = time.perf_counter()
