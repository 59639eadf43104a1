"""Video of a run: configurations kept at the video's frame rate, drawn after the run, H.264 MP4.

``FrameSampler`` is an ``on_sample`` hook of ``simulation.simulate``: it copies ``qpos`` at
the samples the video shows and nothing else, so the run does not slow down (one array copy
per frame) and ``record_every`` does not matter. Frame i shows the state at the first sample
time t_{k+1} = (k + 1) L at or after i / fps (frame 0 therefore at t = L); a run of duration
T gives ``floor(T fps) + 1`` frames. A run that stops early (collapse, divergence, Ctrl-C) has
the frames up to its stop. ``write`` then draws each frame offscreen (``render``), adds a text
overlay (time, and per unit the hinge angle and the tracking error, the reference read from
the result), and encodes them with the ffmpeg that ``imageio-ffmpeg`` ships (the ``video``
extra), H.264 in yuv420p, which every player reads.
"""

import math
import os
from pathlib import Path

import numpy as np

from .errors import ParameterError
from .files import check_writable
from .render import FrameRenderer, RenderError, draw_text

DEFAULT_SIZE = (640, 480)  # [pixels]
DEFAULT_FPS = 30.0  # [1/s]
EXTRA_HINT = "install the video extra: pip install 'pneuseal-mj[video]' (imageio-ffmpeg)"


def ffmpeg_writer():
    """imageio-ffmpeg's ``write_frames``; RenderError naming the extra when it is missing."""
    try:
        import imageio_ffmpeg  # optional: the video extra
    except ImportError:
        raise RenderError(f"writing a video needs imageio-ffmpeg: {EXTRA_HINT}") from None
    return imageio_ffmpeg.write_frames


def check_video_path(path):
    """ParameterError now, before a run, unless ``path`` is a writable ``.mp4`` file."""
    if Path(path).suffix.lower() != ".mp4":
        raise ParameterError(f"video file {path} must end in .mp4 (H.264 MP4)")
    check_writable(path)


class FrameSampler:
    """The configurations a video of ``n_samples`` samples of period ``control_period_s`` [s]
    shows at ``fps`` frames per second; call it as ``on_sample(k, plant)``.

    ``times`` [s] and ``qpos`` (one row per frame kept so far) are what ``write`` draws.
    """

    def __init__(self, fps, control_period_s, n_samples):
        if not (
            isinstance(fps, (int, float)) and math.isfinite(fps) and 0 < fps <= 1 / control_period_s
        ):
            raise ParameterError(
                f"video frame rate must be > 0 and at most the sample rate "
                f"{1 / control_period_s:g} /s, got {fps!r}"
            )
        self.fps = float(fps)
        per_frame = 1.0 / (self.fps * control_period_s)  # samples per frame
        count = math.floor(n_samples / per_frame + 1e-9) + 1
        # frame i: after sample k_i, the first with (k_i + 1) >= i * per_frame (1e-9: i * per_frame
        # may land a rounding error above a whole number)
        self.samples = [max(0, math.ceil(i * per_frame - 1e-9) - 1) for i in range(count)]
        self.times, self.qpos = [], []
        self._next = 0

    def __call__(self, k, plant):
        samples = self.samples
        while self._next < len(samples) and samples[self._next] == k:
            self.times.append(plant.time)
            self.qpos.append(plant.data.qpos.copy())
            self._next += 1

    def __len__(self):
        return len(self.times)


def overlay_lines(result, pmodel, t, qpos):
    """Text for the frame at ``t`` [s]: the time, then per unit the hinge angle and the error."""
    lines = [f"t = {t:6.3f} s"]
    if result is None or not len(result.t):
        return lines
    ref = result.series["theta_ref"]
    for i, unit in enumerate(pmodel.units):
        theta = float(qpos[unit.hinge_qpos])
        # The reference is smooth: linear interpolation between kept samples is accurate to
        # far below the printed digits, also with record_every > 1.
        error = float(np.interp(t, result.t, ref[:, i])) - theta
        lines.append(f"{unit.name}: angle {theta:+.3f} rad, error {error:+.2e} rad")
    return lines


class Video:
    """The ``--video`` of one run: checks everything before the run (path, ffmpeg, OpenGL,
    camera), samples during it (``sampler``, the ``on_sample`` hook), writes after it."""

    def __init__(
        self, path, pmodel, settings, size=DEFAULT_SIZE, fps=DEFAULT_FPS, camera=None, overlay=True
    ):
        check_video_path(path)
        self.path, self.pmodel, self.size, self.overlay = Path(path), pmodel, tuple(size), overlay
        self._write_frames = ffmpeg_writer()
        n = int(round(settings.duration_s / settings.control_period_s))
        self.sampler = FrameSampler(fps, settings.control_period_s, n)
        self.renderer = FrameRenderer(
            pmodel, *self.size, camera=camera
        )  # fails now, not after the run

    def write(self, result=None):
        """Draw and encode the frames sampled so far; returns the number of frames written."""
        s = self.sampler
        tmp = self.path.with_name(f".{self.path.stem}.partial.mp4")
        writer = self._write_frames(
            str(tmp),
            self.size,
            fps=s.fps,
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            macro_block_size=2,
            ffmpeg_log_level="error",
        )
        try:
            writer.send(None)
            for t, q in zip(s.times, s.qpos, strict=False):
                image = self.renderer.frame(q)
                if self.overlay:
                    image = draw_text(image, overlay_lines(result, self.pmodel, t, q))
                writer.send(np.ascontiguousarray(image))
            writer.close()
            os.replace(tmp, self.path)
        except BaseException:
            writer.close()
            tmp.unlink(missing_ok=True)
            raise
        finally:
            self.renderer.close()
        return len(s)
