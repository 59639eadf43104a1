"""Pictures of runs: the MP4 of ``pneuseal simulate --video``, and the environments' render modes.

Offscreen rendering runs headless on EGL (Mesa; ``scripts/setup.sh --viewer`` installs it) and
MP4s are written and read back with the ffmpeg of imageio-ffmpeg (the video extra). Frames are
checked by what they show: the link and the cuff are the only orange things in the bundled
scenes (rgba 0.9 0.5 0.2 and 0.9 0.7 0.3; the floor is blue-grey, the overlay text white on
black), so "shows the model" is "has orange pixels" and "the arm moved" is "the orange pixels
moved".
"""

import math
import warnings

import numpy as np
import pytest

from pneuseal_mj import cli, gl_backend
from pneuseal_mj.video import FrameSampler

try:
    import imageio_ffmpeg
except ImportError as exc:  # never a skip: the video extra is part of the test install
    raise ImportError("the video tests need the video extra: bash scripts/setup.sh") from exc


def exit_code(argv):
    """``cli.main``'s status, also for argparse's own errors (SystemExit)."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


def orange(frame):
    """Mask of the link's and cuff's pixels: red well above blue (the floor is the other way
    round, grey and white have them equal; 60 of 255 leaves room for shading and H.264's
    chroma rounding, which moves a channel by a few units)."""
    r, b = frame[..., 0].astype(int), frame[..., 2].astype(int)
    return (r > 100) & (r - b > 60)


def read_mp4(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return meta, frames


# --- backend choice (no rendering) ------------------------------------------------------------
@pytest.mark.parametrize(
    "environ, libs, expected",
    [
        ({}, {"libEGL.so.1", "libOSMesa.so.8"}, "egl"),
        ({}, {"libOSMesa.so.8"}, "osmesa"),
        ({}, set(), None),
        ({"DISPLAY": ":0"}, {"libEGL.so.1"}, None),  # a display: GLFW, MuJoCo's default
        ({"MUJOCO_GL": "osmesa"}, {"libEGL.so.1"}, "osmesa"),  # the user's choice wins
    ],
)
def test_headless_backend_choice(environ, libs, expected):
    env = dict(environ)
    assert gl_backend.choose(env, available=lambda name: name in libs) == expected
    assert env.get("MUJOCO_GL") == (
        environ.get("MUJOCO_GL") or (expected if "DISPLAY" not in environ else None)
    )


def test_this_process_renders_with_egl():
    """The test machine has no display; EGL must have been chosen at import, or the rendering
    tests below would fail with GLFW's 'DISPLAY missing' instead of testing anything."""
    import os

    assert os.environ.get("DISPLAY") or os.environ.get("MUJOCO_GL") == "egl", (
        "no display and MUJOCO_GL is not egl: install libegl1 libegl-mesa0 "
        "(bash scripts/setup.sh --viewer)"
    )


# --- frame times (pure arithmetic) ------------------------------------------------------------
class _Clock:
    """A stand-in plant for the sampler: time and a qpos that records the sample."""

    def __init__(self, L):
        self.L, self.k = L, 0
        self.data = type("D", (), {})()

    @property
    def time(self):
        return (self.k + 1) * self.L


@pytest.mark.parametrize(
    "fps, L, n", [(30, 1e-3, 1000), (25, 1e-3, 2000), (30, 2e-3, 777), (1000, 1e-3, 50)]
)
def test_frame_i_is_the_first_sample_at_or_after_i_over_fps(fps, L, n):
    s, plant = FrameSampler(fps, L, n), _Clock(L)
    for k in range(n):
        plant.k = k
        plant.data.qpos = np.array([float(k)])
        s(k, plant)
    t = np.array(s.times)
    i = np.arange(len(t))
    assert len(t) == math.floor(n * L * fps + 1e-9) + 1
    # the defining property, checked from the times alone (independent of the sampler's sample list)
    assert (t >= i / fps - 1e-12).all()
    assert ((t - L < i / fps - 1e-12) | (t == L)).all()  # frame 0: the first sample, t = L
    assert [q[0] for q in s.qpos] == [round(x / L) - 1 for x in t]


def test_frame_rate_above_the_sample_rate_is_refused():
    from pneuseal_mj.errors import ParameterError

    with pytest.raises(ParameterError, match="frame rate"):
        FrameSampler(2000, 1e-3, 100)


# --- bad --video options: one line, exit 2, before simulating ---------------------------------
@pytest.mark.parametrize(
    "extra, match",
    [
        (["--video", "/nonexistent-dir/run.mp4"], "does not exist"),
        (["--video", "run.avi"], ".mp4"),
        (["--video", "{tmp}/run.mp4", "--camera", "top"], "camera 'top'"),
        (["--video", "{tmp}/run.mp4", "--video-size", "101x80"], "even"),
        (["--video", "{tmp}/run.mp4", "--video-fps", "5000"], "frame rate"),
    ],
)
def test_bad_video_options_exit_2_with_one_line_before_the_run(tmp_path, capsys, extra, match):
    argv = ["simulate", "--duration", "0.05", "--quiet", "--out", str(tmp_path / "r.npz")]
    argv += [a.replace("{tmp}", str(tmp_path)) for a in extra]
    assert exit_code(argv) == 2
    out, err = capsys.readouterr()
    assert match in err and err.count("\n") == 1
    assert out == "" and not (tmp_path / "r.npz").exists()  # nothing simulated


# --- the MP4 -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_video_of_a_run_decodes_with_its_frames_and_shows_the_arm_moving(tmp_path, capsys):
    mp4, npz = tmp_path / "run.mp4", tmp_path / "run.npz"
    # record_every 7: the video does not depend on the samples the result keeps
    code = cli.main(
        [
            "simulate",
            "--duration",
            "0.6",
            "--quiet",
            "--record-every",
            "7",
            "--out",
            str(npz),
            "--video",
            str(mp4),
            "--video-size",
            "160x120",
            "--video-fps",
            "20",
        ]
    )
    assert code == 0
    expected = math.floor(0.6 * 20 + 1e-9) + 1
    assert f"saved video {mp4} ({expected} frames)" in capsys.readouterr().out
    meta, frames = read_mp4(mp4)
    assert meta["codec"] == "h264" and meta["size"] == (160, 120) and meta["fps"] == 20
    assert len(frames) == expected
    masks = [orange(f) for f in frames]
    # the link and cuff cover roughly 150 px of 160 x 120 at the scene's camera; 20 is well
    # below that and far above zero, which is what a frame without the model has
    assert all(m.sum() >= 20 for m in masks), [int(m.sum()) for m in masks]
    assert not orange(np.zeros_like(frames[0])).any()  # negative control of the mask
    # the arm moves on every frame interval but the first ones (cosine reference, at rest at t = 0)
    r = np.load(npz)
    theta = np.interp(
        [(k + 1) * 1e-3 for k in FrameSampler(20, 1e-3, 600).samples], r["t"], r["theta"]
    )
    moved = np.abs(np.diff(theta)) > 0.01  # rad: over 1 px of cuff motion at this camera
    assert moved.sum() >= len(frames) // 2
    for j in np.flatnonzero(moved):
        assert (masks[j] ^ masks[j + 1]).sum() > 0, (
            f"frames {j} and {j + 1} show the arm in one place"
        )


@pytest.mark.slow
def test_a_run_that_stops_early_still_writes_its_video(tmp_path, capsys):
    mp4, npz = tmp_path / "run.mp4", tmp_path / "run.npz"
    # the paper's ESO gains diverge on this plant (docs/REPRODUCTION.md)
    code = cli.main(
        [
            "simulate",
            "--controller",
            "eso",
            "--duration",
            "3",
            "--quiet",
            "--out",
            str(npz),
            "--video",
            str(mp4),
            "--video-size",
            "64x48",
            "--video-fps",
            "10",
        ]
    )
    assert code == 1
    r = np.load(npz)
    n_done = len(r["t"])
    assert n_done < 3000
    meta, frames = read_mp4(mp4)
    expected = sum(k < n_done for k in FrameSampler(10, 1e-3, 3000).samples)
    assert 1 <= len(frames) == expected
    assert "simulation stopped" in capsys.readouterr().err


# --- Gymnasium render modes ------------------------------------------------------------------
def test_render_fps_is_one_frame_per_action():
    from pneuseal_mj import envs

    env = envs.PneumaticSEAEnv(control_period_s=2e-3, duration_s=0.01)
    assert env.metadata["render_fps"] == 500
    assert envs.PneumaticSEAEnv.metadata["render_fps"] == 1000  # the class default: L = 1 ms
    assert set(env.metadata["render_modes"]) == {"rgb_array", "human"}


@pytest.mark.slow
def test_rgb_array_frames_on_every_registered_id():
    import gymnasium as gym

    from pneuseal_mj import envs

    for env_id in envs.registered_ids():
        env = gym.make(env_id, render_mode="rgb_array", render_size=(96, 72), duration_s=0.4)
        policy = envs.ControllerPolicy(env)
        obs, info = env.reset(seed=0)
        first = env.render()
        assert first.shape == (72, 96, 3) and first.dtype == np.uint8, env_id
        assert orange(first).sum() >= 10, env_id
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(policy(obs, info))
            done = term or trunc
        last = env.render()
        assert info["status"] == "completed", env_id
        assert np.abs(info["theta_rad"]).max() > 0.05  # the arm moved ...
        assert (orange(first) ^ orange(last)).sum() > 0, env_id  # ... and the picture with it
        env.close()


@pytest.mark.slow
def test_gymnasium_render_checker_passes_on_rgb_array():
    import gymnasium as gym
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    from pneuseal_mj import envs

    for env_id in envs.registered_ids():
        env = gym.make(env_id, render_mode="rgb_array", render_size=(64, 48), duration_s=0.01)
        env.reset(seed=0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env_render_passive_checker(env.unwrapped)
        assert not [str(w.message) for w in caught], env_id
        env.close()


def test_human_mode_without_a_display_is_a_named_error(monkeypatch):
    from pneuseal_mj import envs
    from pneuseal_mj.render import RenderError

    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RenderError, match="display"):
        envs.PneumaticSEAEnv(render_mode="human", duration_s=0.01)


@pytest.mark.slow
def test_vector_env_renders_one_frame_per_environment():
    import gymnasium as gym

    v = gym.make_vec(
        "pneuseal/PneumaticSEA-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        render_mode="rgb_array",
        render_size=(64, 48),
        duration_s=0.05,
    )
    v.reset(seed=0)
    frames = v.render()
    assert len(frames) == 2 and all(f.shape == (48, 64, 3) for f in frames)
    v.close()


@pytest.mark.slow
def test_record_video_wrapper_writes_a_file(tmp_path):
    import gymnasium as gym

    from pneuseal_mj import envs

    env = gym.make(
        "pneuseal/PneumaticSEA-v0", render_mode="rgb_array", render_size=(64, 48), duration_s=0.01
    )
    env = gym.wrappers.RecordVideo(env, str(tmp_path), fps=25, disable_logger=True)
    policy = envs.ControllerPolicy(env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy(obs, info))
        done = term or trunc
    env.close()
    files = list(tmp_path.glob("*.mp4"))
    assert len(files) == 1
    _, frames = read_mp4(files[0])
    assert len(frames) == 11  # the reset's frame and one per step


def test_bad_render_arguments_are_parameter_errors():
    from pneuseal_mj import envs
    from pneuseal_mj.errors import ParameterError

    with pytest.raises(ParameterError, match="render_mode"):
        envs.PneumaticSEAEnv(render_mode="depth")
    with pytest.raises(ParameterError, match="render_size"):
        envs.PneumaticSEAEnv(render_mode="rgb_array", render_size=(0, 10))
    env = envs.PneumaticSEAEnv(render_mode="rgb_array")
    with pytest.raises(ParameterError, match="reset"):
        env.render()


@pytest.mark.slow
def test_reproduce_video_dir_writes_one_mp4_per_run(tmp_path):
    from pneuseal_mj.studies import run_study, study_runs

    videos = tmp_path / "videos"
    videos.mkdir()
    paths = run_study(
        "fig4", str(tmp_path / "out"), workers=1, duration_s=0.1, log=None, video_dir=str(videos)
    )
    mp4 = sorted((videos / "fig4").glob("*.mp4"))
    assert len(mp4) == len(study_runs("fig4")) and all(str(p) in paths for p in mp4)
    for p in mp4:
        meta, frames = read_mp4(p)
        assert meta["size"] == (640, 480) and len(frames) == math.floor(0.1 * 30 + 1e-9) + 1
        assert orange(frames[-1]).sum() >= 20


def test_sweep_video_dir_films_each_run_the_recording_shows(tmp_path, capsys):
    """``pneuseal sweep --rrd R --video DIR``: one MP4 per run the recording shows in full, each
    the row rerun alone (its frames those of a 0.3 s run at 30 fps); without --rrd one line."""
    import json

    spec = tmp_path / "s.toml"
    spec.write_text(
        "[base]\nduration = 0.3\nsettle_time = 0.1\n[grid]\nbeta_bar = [250.0, 400.0]\n"
    )
    videos = tmp_path / "videos"
    videos.mkdir()
    assert (
        exit_code(["sweep", str(spec), "--out", str(tmp_path / "none"), "--video", str(videos)])
        == 2
    )
    assert "give --rrd too" in capsys.readouterr().err and not (tmp_path / "none").exists()
    out = tmp_path / "out"
    assert (
        exit_code(
            [
                "sweep",
                str(spec),
                "--out",
                str(out),
                "--no-figures",
                "--rrd",
                str(tmp_path / "s.rrd"),
                "--video",
                str(videos),
            ]
        )
        == 0
    ), capsys.readouterr().err
    chosen = [c["run"] for c in json.loads((out / "sweep.json").read_text())["rrd"]["runs"]]
    mp4 = sorted(videos.glob("*.mp4"))
    assert [p.name for p in mp4] == [f"run_{r:06d}.mp4" for r in sorted(chosen)] and len(mp4) == 2
    for p in mp4:
        meta, frames = read_mp4(p)
        assert meta["size"] == (640, 480) and len(frames) == math.floor(0.3 * 30 + 1e-9) + 1
        assert orange(frames[-1]).sum() >= 20
