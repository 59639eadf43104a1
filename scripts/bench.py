"""Speed of the default closed-loop simulation relative to bare MuJoCo stepping, in one run.

Also runs the Rerun logging overhead (``bench_rerun.py``: ``rerun_overhead_ratio``), the
scaling with the number of units (``bench_units.py``) and the sweep throughput
(``bench_sweep.py``: ``sweep_sims_per_s``) unless ``--core-only`` is given.

Prints us/step for bare ``mujoco.mj_step`` on the bundled model (no callback, same number of
steps, stepped in the same blocks of ten) and for the full closed-loop ``simulate`` of the
default scenario (TDE, 10 s, friction + disturbances, sensors, recording), then
``overhead_ratio X`` = closed-loop seconds / bare seconds. Best of ``--repeats`` for each,
interleaved, so a busy machine affects both alike. The callback is compiled before timing.
"""

import argparse
import time

import mujoco

from pneuseal_mj import runner
from pneuseal_mj.callback import compiled_callback
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings


def bare_seconds(pm, nsteps, block):
    m, d = pm.model, pm.make_data()
    t0 = time.perf_counter()
    for _ in range(nsteps // block):
        mujoco.mj_step(m, d, block)
    return time.perf_counter() - t0


def closed_loop_seconds(pm, settings):
    t0 = time.perf_counter()
    runner.run(pm, settings=settings)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--core-only", action="store_true", help="skip the Rerun and N-unit benchmarks")
    args = ap.parse_args(argv)
    pm = PneumaticModel.load()
    compiled_callback()
    settings = Settings(duration_s=args.duration)
    block = int(round(settings.control_period_s / pm.timestep))
    nsteps = int(round(args.duration / pm.timestep))
    bare, loop = [], []
    for _ in range(args.repeats):
        bare.append(bare_seconds(pm, nsteps, block))
        loop.append(closed_loop_seconds(pm, settings))
    b, c = min(bare), min(loop)
    print(f"steps {nsteps} (physics dt {pm.timestep:g} s, {block} steps per control sample)")
    print(f"bare_mj_step_us_per_step {b / nsteps * 1e6:.3f}")
    print(f"closed_loop_us_per_step {c / nsteps * 1e6:.3f}")
    print(f"closed_loop_real_time_factor {args.duration / c:.2f}")
    print(f"overhead_ratio {c / b:.3f}")
    if not args.core_only:
        import bench_rerun
        import bench_sweep
        import bench_units
        print()
        bench_rerun.measure_rerun_overhead()
        print()
        bench_units.main([])
        print()
        bench_sweep.main([])


if __name__ == "__main__":
    main()
