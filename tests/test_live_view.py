"""``pneuseal view``: the closed loop of ``pneuseal simulate`` shown live in MuJoCo's viewer.

Two kinds of test. The hook's logic (pacing, pause, restart, close, perturbation) runs against a
stand-in window, in-process and without a display. The real viewer runs under Xvfb (``xvfb``,
installed by ``scripts/setup.sh --viewer``, with Mesa's GLX for GLFW): a screenshot of the X
screen (the x11grab device of imageio-ffmpeg's ffmpeg) must show the model, the run's angles
must be those of ``pneuseal simulate`` sample for sample, and a perturbation set in the viewer
must arrive in ``Window.perturbation``.
"""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_video import orange

from pneuseal_mj import cli, live, runner
from pneuseal_mj.simulation import Settings

ROOT = Path(__file__).resolve().parent.parent
PNEUSEAL = str(Path(sys.executable).with_name("pneuseal"))


class FakeWindow:
    """Duck-typed ``live.Window``: counts updates, applies a chosen force, closes on request."""

    def __init__(self, pmodel=None, key_callback=None, force=None, body=2):
        self.key_callback = key_callback
        self.nbody = 3
        self.perturbation = np.zeros((self.nbody, 6))
        if force is not None:
            self.perturbation[body, :3] = force
        self.shown = []
        self.running = True
        self.on_show = None

    def is_running(self):
        return self.running

    def show(self, qpos, texts=None, min_interval_s=0.0):
        self.shown.append((qpos.copy(), texts))
        if self.on_show is not None:
            self.on_show(self)

    def close(self):
        self.running = False


def run(duration_s, window, speed=50.0):
    """A run of the default model through the hook; returns (result or None, the exception)."""
    hook = live.LiveRun(window, 1e-3, speed)
    try:
        return runner.run(settings=Settings(duration_s=duration_s), on_sample=hook), hook
    except live.ViewerClosed as exc:
        return exc.result, hook


@pytest.fixture(scope="module")
def reference():
    """``pneuseal simulate``'s run (no hook) of 0.5 s."""
    return runner.run(settings=Settings(duration_s=0.5))


def test_untouched_run_is_simulates_run_sample_for_sample(reference):
    window = FakeWindow()
    result, _ = run(0.5, window)
    assert np.array_equal(result.theta, reference.theta) and np.array_equal(
        result.force, reference.force
    )
    assert len(window.shown) >= 2  # the window was updated during the run


def test_a_drag_force_reaches_the_plant(reference):
    result, _ = run(0.5, FakeWindow(force=(5.0, 0.0, 0.0)))  # 5 N along x on the link
    # the negative control of the test above: the hook does pass the viewer's force on. The
    # controller rejects most of it (about 3e-4 rad is left); an untouched run is equal bit for
    # bit, so 1e-5 rad is far above what rounding could give and well below the effect.
    assert np.abs(result.theta - reference.theta).max() > 1e-5


def test_closing_the_window_ends_the_run_keeping_its_samples(reference):
    window = FakeWindow()
    window.on_show = lambda w: w.close() if len(w.shown) >= 3 else None
    result, _ = run(0.5, window, speed=1.0)
    n = len(result.t)
    assert 0 < n < 500 and result.status.startswith("the viewer window was closed")
    assert np.array_equal(result.theta, reference.theta[:n])


class Timed(live.LiveRun):
    """LiveRun noting the wall time of its first and last sample (the run without its set-up):
    ``first`` when the first call begins (the pacing clock starts inside it), ``last`` when the
    last call returns."""

    def __call__(self, k, plant):
        if not hasattr(self, "first"):
            self.first = time.perf_counter()
        super().__call__(k, plant)
        self.last = time.perf_counter()


def test_real_time_pacing_never_runs_ahead():
    hook = Timed(FakeWindow(), 1e-3, speed=0.5)
    result = runner.run(settings=Settings(duration_s=0.2), on_sample=hook)
    assert result.status == "completed"
    # samples 0 .. 199 end at t = 0.001 .. 0.2 s: at half speed that span takes >= 0.398 s of
    # wall time, whatever the machine (sleeping only ever adds); unpaced it takes the compute
    # time, about 0.1-0.2 s here
    assert hook.last - hook.first >= (0.2 - 1e-3) / 0.5


def test_pause_blocks_the_run_until_resumed():
    window = FakeWindow()
    hook = Timed(window, 1e-3, speed=1.0)

    def pause_once(w):
        if len(w.shown) == 2:
            hook.key(live.KEY_PAUSE)
            threading.Timer(0.5, hook.key, (live.KEY_PAUSE,)).start()

    window.on_show = pause_once
    result = runner.run(settings=Settings(duration_s=0.3), on_sample=hook)
    assert result.status == "completed"
    assert hook.last - hook.first >= 0.3 - 1e-3 + 0.5
    # while paused the window is updated (every PAUSED_POLL_S) with one unchanging state: 0.5 s
    # gives about 15 updates; 5 leaves room for a loaded machine, and a run that does not block
    # shows a moving arm on every update
    same, longest = 1, 1
    for (a, _), (b, _) in zip(window.shown, window.shown[1:], strict=False):
        same = same + 1 if np.array_equal(a, b) else 1
        longest = max(longest, same)
    assert longest >= 5
    assert any(t and "paused" in t[1] for _, t in window.shown)


def test_view_command_restarts_on_backspace_and_saves_on_close(
    monkeypatch, tmp_path, capsys, reference
):
    windows = []

    class Scripted(FakeWindow):
        def __init__(self, pmodel, key_callback=None):
            super().__init__(pmodel, key_callback)
            windows.append(self)
            self.runs = 0

        def show(self, qpos, texts=None, min_interval_s=0.0):
            super().show(qpos, texts)
            if len(self.shown) == 2:
                self.key_callback(live.KEY_RESTART)  # the first run starts over ...
            elif len(self.shown) == 6:
                self.close()  # ... the second is closed

    runs = []

    class Counted(live.LiveRun):
        def __init__(self, *args):
            super().__init__(*args)
            runs.append(self)

    monkeypatch.setattr(live, "Window", Scripted)
    monkeypatch.setattr(live, "LiveRun", Counted)
    out = tmp_path / "view.npz"
    code = cli.main(["view", "--duration", "0.5", "--speed", "1", "--out", str(out)])
    assert code == 0
    r = np.load(out)
    n = len(r["t"])
    assert 0 < n < 500
    assert len(runs) == 2 and runs[0].restart and not runs[1].restart
    assert np.array_equal(r["theta"], reference.theta[:n, 0])  # the second run began at t = 0
    assert f"saved {out}" in capsys.readouterr().out
    assert len(windows) == 1 and not windows[0].running


def test_view_without_a_display_exits_2_with_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["view", "--duration", "0.1", "--out", str(tmp_path / "v.npz")]) == 2
    err = capsys.readouterr().err
    assert "display" in err and err.count("\n") == 1 and not (tmp_path / "v.npz").exists()


# --- the real viewer, under Xvfb ------------------------------------------------------------
@pytest.fixture(scope="module")
def display():
    from pneuseal_mj.rerun.viewer import VirtualDisplay

    with VirtualDisplay(size=(800, 600)) as d:
        yield str(d)


def grab(display, png):
    import imageio_ffmpeg

    subprocess.run(
        [
            imageio_ffmpeg.get_ffmpeg_exe(),
            "-loglevel",
            "error",
            "-y",
            "-f",
            "x11grab",
            "-video_size",
            "800x600",
            "-i",
            display,
            "-frames:v",
            "1",
            str(png),
        ],
        check=True,
        timeout=60,
    )
    from PIL import Image

    return np.asarray(Image.open(png).convert("RGB"))


@pytest.mark.slow
def test_view_under_xvfb_shows_the_model_and_runs_simulates_loop(display, tmp_path):
    out, ref = tmp_path / "view.npz", tmp_path / "simulate.npz"
    env = {**os.environ, "DISPLAY": display}
    env.pop("MUJOCO_GL", None)
    proc = subprocess.Popen(
        [PNEUSEAL, "view", "--duration", "1", "--speed", "0.2", "--out", str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    shot, seen = None, 0
    try:
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            frame = grab(display, tmp_path / "shot.png")
            seen = int(orange(frame).sum())
            if seen >= 50:  # link and cuff fill thousands of the 800 x 600 pixels (15k measured)
                shot = frame
                break
            time.sleep(1.0)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert shot is not None, f"no screenshot showed the model (last had {seen} orange pixels)"
    subprocess.run(
        [PNEUSEAL, "simulate", "--duration", "1", "--quiet", "--out", str(ref)], check=True
    )
    a, b = np.load(out), np.load(ref)
    assert np.array_equal(a["theta"], b["theta"])  # the viewer changes no physics


# In a process of its own: GLFW keeps its X connection until the process exits, and an X
# server going away under a live connection ends the process (Xlib's I/O error handler).
DRAG = """
import mujoco, numpy as np
from pneuseal_mj import live
from pneuseal_mj.model import PneumaticModel
window = live.Window(PneumaticModel.load(None))
m, d, h = window.model, window.data, window.handle
window.show(np.zeros(m.nq))
link = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "link")
before = window.perturbation.copy()
p = h.perturb
p.select, p.localpos[:] = link, 0.0
scene = mujoco.MjvScene(m, 100)
mujoco.mjv_updateScene(m, d, mujoco.MjvOption(), None, h.cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
mujoco.mjv_initPerturb(m, d, scene, p)
p.active = int(mujoco.mjtPertBit.mjPERT_TRANSLATE)
p.refselpos[:] = p.refselpos + [0.1, 0.0, 0.0]   # what a mouse drag of 10 cm along x sets
window.show(np.zeros(m.nq))
import json
print(json.dumps({"link": link, "before": before.tolist(), "after": window.perturbation.tolist()}))
window.close()
"""


@pytest.mark.slow
def test_real_viewer_writes_a_drag_into_the_perturbation(display):
    env = {**os.environ, "DISPLAY": display}
    env.pop("MUJOCO_GL", None)
    done = subprocess.run(
        [sys.executable, "-c", DRAG], env=env, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    link, before, after = out["link"], np.array(out["before"]), np.array(out["after"])
    assert not before.any()  # nothing dragged: no force
    assert after[link, 0] > 0  # dragged along +x: pulled along +x
    assert not np.delete(after, link, axis=0).any()  # on that body only


HUMAN = """
import json, subprocess, sys
import imageio_ffmpeg, numpy as np
from PIL import Image
import gymnasium as gym
from pneuseal_mj import envs
env = gym.make("pneuseal/PneumaticSEA-v0", render_mode="human", duration_s=0.2)
policy = envs.ControllerPolicy(env)
obs, info = env.reset(seed=0)
done = False
while not done:   # "human": every step shows itself (at most 60 window updates per second)
    obs, _, term, trunc, info = env.step(policy(obs, info))
    done = term or trunc
assert env.render() is None
png = sys.argv[1]
subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-f", \
"x11grab", "-video_size",
                "800x600", "-i", sys.argv[2], "-frames:v", "1", png], check=True, timeout=60)
frame = np.asarray(Image.open(png).convert("RGB"))
r, b = frame[..., 0].astype(int), frame[..., 2].astype(int)
print(json.dumps({"status": info["status"], "orange": int(((r > 100) & (r - b > 60)).sum())}))
env.close()
"""


@pytest.mark.slow
def test_human_render_mode_shows_the_episode_in_the_viewer(display, tmp_path):
    env = {**os.environ, "DISPLAY": display}
    env.pop("MUJOCO_GL", None)
    done = subprocess.run(
        [sys.executable, "-c", HUMAN, str(tmp_path / "human.png"), display],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["status"] == "completed"
    assert out["orange"] >= 50, out  # the same bound as the view's screenshot
