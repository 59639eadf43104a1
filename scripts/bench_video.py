"""Cost of ``--video``, in one run: what it adds to the simulation, and the drawing per frame.

Prints ``video_sampling_ratio X``: seconds of the default closed loop (TDE, ``--duration`` s)
with the video's ``FrameSampler`` hook over seconds without it, best of ``--repeats`` each,
interleaved so a busy machine affects both alike (1.0 means the video does not slow the run);
then ``video_seconds_per_frame S`` at ``--size`` (drawing, overlay and encoding, after the run)
and ``video_to_simulation_ratio X``: the video's drawing time over the run's time.

    .venv/bin/python scripts/bench_video.py [--duration 2] [--size 640x480] [--repeats 3]
"""

import argparse
import tempfile
import time
from pathlib import Path

from pneuseal_mj import runner
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.render import parse_size
from pneuseal_mj.simulation import Settings
from pneuseal_mj.video import DEFAULT_FPS, Video


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    pmodel = PneumaticModel.load(None)
    settings = Settings(duration_s=args.duration)
    runner.run(model=pmodel, settings=Settings(duration_s=0.01))  # compile the callback first
    plain, sampled, video, result = [], [], None, None
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            runner.run(model=pmodel, settings=settings)
            plain.append(time.perf_counter() - t0)
            video = Video(
                Path(tmp) / "bench.mp4", pmodel, settings, parse_size(args.size), DEFAULT_FPS
            )
            t0 = time.perf_counter()
            result = runner.run(model=pmodel, settings=settings, on_sample=video.sampler)
            sampled.append(time.perf_counter() - t0)
            if i < args.repeats - 1:  # the last one draws the video below
                video.renderer.close()
        t0 = time.perf_counter()
        frames = video.write(result)
        drawing = time.perf_counter() - t0
    print(
        f"simulation {min(plain):.3f} s, with the frame sampler {min(sampled):.3f} s "
        f"({args.duration:g} s simulated, best of {args.repeats})"
    )
    print(f"video_sampling_ratio {min(sampled) / min(plain):.3f}")
    print(f"video_seconds_per_frame {drawing / frames:.3f} ({frames} frames at {args.size})")
    print(f"video_to_simulation_ratio {drawing / min(plain):.2f}")


if __name__ == "__main__":
    main()
