"""Speed of the default closed-loop simulation relative to bare MuJoCo stepping, in one run.

Also runs the Rerun logging overhead (``bench_rerun.py``: ``rerun_overhead_ratio``), the
scaling with the number of units (``bench_units.py``), the sweep throughput
(``bench_sweep.py``: ``sweep_sims_per_s``) and the Gymnasium environment's speed
(``bench_envs.py``: ``env_steps_per_s``, ``env_step_to_simulate_sample_ratio``) unless
``--core-only`` is given.

Prints us/step for bare ``mujoco.mj_step`` on the bundled model (no callback, same number of
steps, stepped in the same blocks of ten) and for the full closed-loop ``simulate`` of the
default scenario (TDE, 10 s, friction + disturbances, sensors, recording), then
``overhead_ratio X`` = closed-loop seconds / bare seconds. Best of ``--overhead-repeats`` (9)
for each, interleaved, so a busy machine affects both alike: a run takes about a second, and
with three of each the best of either side still moved by 0.05 between bench runs on this
host's changing speed. The callback is compiled before timing.

Then the batched engine (``batch.run_batch``): ``batch_ratio X`` = seconds per simulation-step
of the batched closed loop (default scenario, ``--batch-sims`` simulations, all cores,
controllers and sensors included) over seconds per step of bare single-threaded ``mj_step``,
and the same ratio for nthread = 1 .. cores (``batch_scaling``).
"""

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import mujoco

from pneuseal_mj import batch, runner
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


USER_CONTROLLER = (
    str(Path(__file__).resolve().parents[1] / "examples" / "sliding_mode.py") + ":SlidingModeTDE"
)


def batch_seconds(pm, settings, nsim, nthread, controller="tde"):
    jobs = [batch.BatchJob(controller=controller, settings=settings) for _ in range(nsim)]
    t0 = time.perf_counter()
    out = batch.run_batch(pm, jobs, nthread=nthread)
    elapsed = time.perf_counter() - t0
    assert all(o.status == "completed" for o in out), {o.status for o in out}
    return elapsed


def raw_batch_seconds(pm, nsim, nthread, nsamples, block):
    """The physics alone: Batch.step with the callback, a constant command, no controllers."""
    from mujoco import batch as mjbatch

    from pneuseal_mj.callback import PneumaticForces

    b = mjbatch.Batch(pm.model, nsim, nthread=nthread)
    forces = PneumaticForces(pm)
    b.bind("userdata")[:, forces.region] = forces.prepared_block()
    b.bind("ctrl")[:] = 1.0
    with forces:
        t0 = time.perf_counter()
        for _ in range(nsamples):
            b.step(nstep=block, stage=mujoco.mjtStage.mjSTAGE_ACC)
        return time.perf_counter() - t0


def measure_batch(pm, nsim=256, duration=1.0, repeats=3, overhead_repeats=5):
    """Print batch_ratio (all cores) and the scaling with nthread, each against bare mj_step,
    and batch_loop_overhead, the batched loop's wall time over the raw physics'.

    Each batch run is bracketed by two bare runs (their mean is its reference), so a load that
    changes during the benchmark affects both sides of each ratio alike; the median ratio over
    the repeats is printed. At all cores the loop runs alternate with raw runs (raw, loop, raw,
    loop, ..., raw), ``overhead_repeats`` loop runs, and each loop run is divided by the mean of
    the two raw runs next to it: the overhead then compares runs seconds apart, not through the
    single-threaded bare reference, whose own noise would enter twice. Five, not three: on this
    host the three of one bench run spread by up to 0.13 (0.986 to 1.122) at its usual speed, so
    one slow neighbour of either kind set the median of three.
    """
    settings = Settings(duration_s=duration)
    block = int(round(settings.control_period_s / pm.timestep))
    nsteps = int(round(duration / pm.timestep))
    cores = os.cpu_count()
    threads = list(range(1, cores + 1))
    loop, raw = {n: [] for n in threads}, {n: [] for n in threads}

    def ratio(seconds_of_batch):
        before = bare_seconds(pm, nsteps, block)
        t = seconds_of_batch()
        after = bare_seconds(pm, nsteps, block)
        return (t / (nsim * nsteps)) / ((before + after) / 2 / nsteps), t / (nsim * nsteps)

    def run_loop(n):
        loop[n].append(ratio(lambda: batch_seconds(pm, settings, nsim, n)))

    def run_raw(n):
        raw[n].append(ratio(lambda: raw_batch_seconds(pm, nsim, n, nsteps // block, block)))

    user = []
    for _ in range(repeats):
        for n in threads[:-1]:
            run_loop(n)
            run_raw(n)
        user.append(ratio(lambda: batch_seconds(pm, settings, nsim, cores, USER_CONTROLLER)))
    run_raw(cores)
    for _ in range(overhead_repeats):
        run_loop(cores)
        run_raw(cores)
    med = lambda pairs: sorted(pairs)[len(pairs) // 2]  # noqa: E731
    print(
        f"batch: {nsim} simulations x {nsteps} steps, {cores} cores, median of {repeats} "
        f"({overhead_repeats} at all cores)"
    )
    for n in threads:
        r, per = med(loop[n])
        print(
            f"batch_scaling nthread {n} us_per_sim_step {per * 1e6:.3f} ratio {r:.3f} "
            f"raw_step_ratio {med(raw[n])[0]:.3f}"
        )
    print(
        f"batch_raw_step_ratio {med(raw[cores])[0]:.3f}  "
        "(Batch.step alone with the callback, all cores)"
    )
    print(f"batch_ratio {med(loop[cores])[0]:.3f}")
    # the loop's own cost over the raw physics: each loop run over the mean of the raw runs
    # on either side of it (seconds per simulation-step), median over the repeats
    rw = [per for _, per in raw[cores]]
    over = sorted(per / ((rw[r] + rw[r + 1]) / 2) for r, (_, per) in enumerate(loop[cores]))
    print(
        f"batch_loop_overhead {over[len(over) // 2]:.3f}  (batched loop over raw physics, "
        f"all cores; each of {len(over)}: {' '.join(f'{o:.3f}' for o in over)})"
    )
    print(
        f"batch_ratio_user_controller {med(user)[0]:.3f}  (examples/sliding_mode.py, plain Python: "
        "one instance per simulation)"
    )


def measure_startup(runs=5):
    """Print startup_ratio: the median wall time of ``pneuseal simulate --duration 0.01 --quiet``
    over that of ``python -c "import mujoco, numpy"``, ``runs`` of each, interleaved, after one
    warm-up of each (which also fills the compiled callback's cache if it is empty). Also the
    same ratio of CPU time (user + system of the child), which a loaded machine distorts less."""
    import resource

    pneuseal = Path(sys.executable).with_name("pneuseal")
    commands = {
        "simulate": [str(pneuseal), "simulate", "--duration", "0.01", "--quiet"],
        "import": [sys.executable, "-c", "import mujoco, numpy"],
    }
    walls, cpus = {name: [] for name in commands}, {name: [] for name in commands}

    def cpu():
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    for i in range(runs + 1):
        for name, cmd in commands.items():
            t0, c0 = time.perf_counter(), cpu()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            if i:
                walls[name].append(time.perf_counter() - t0)
                cpus[name].append(cpu() - c0)
    med = {
        name: (statistics.median(walls[name]), statistics.median(cpus[name])) for name in commands
    }
    print(
        f"startup_simulate_s {med['simulate'][0]:.3f} (cpu {med['simulate'][1]:.3f}) "
        f"startup_import_mujoco_numpy_s {med['import'][0]:.3f} (cpu {med['import'][1]:.3f}), "
        f"median of {runs}"
    )
    print(f"startup_cpu_ratio {med['simulate'][1] / med['import'][1]:.3f}")
    print(f"startup_ratio {med['simulate'][0] / med['import'][0]:.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3, help="runs per batch figure (median)")
    ap.add_argument(
        "--overhead-repeats",
        type=int,
        default=9,
        help="interleaved bare and closed-loop runs behind overhead_ratio (best of each)",
    )
    ap.add_argument(
        "--core-only", action="store_true", help="skip the Rerun, N-unit and environment benchmarks"
    )
    ap.add_argument(
        "--batch-overhead-repeats",
        type=int,
        default=5,
        help="loop runs at all cores, each between two raw runs, behind batch_loop_overhead "
        "and batch_ratio (median)",
    )
    ap.add_argument("--batch-sims", type=int, default=256)
    ap.add_argument(
        "--batch-duration", type=float, default=1.0, help="simulated seconds per batch run"
    )
    ap.add_argument("--no-batch", action="store_true", help="skip the batched-engine benchmark")
    ap.add_argument(
        "--startup-only", action="store_true", help="only the start-up time (startup_ratio)"
    )
    args = ap.parse_args(argv)
    measure_startup()
    if args.startup_only:
        return
    pm = PneumaticModel.load()
    compiled_callback()
    settings = Settings(duration_s=args.duration)
    block = int(round(settings.control_period_s / pm.timestep))
    nsteps = int(round(args.duration / pm.timestep))
    bare, loop = [], []
    for _ in range(args.overhead_repeats):
        bare.append(bare_seconds(pm, nsteps, block))
        loop.append(closed_loop_seconds(pm, settings))
    b, c = min(bare), min(loop)
    print(f"steps {nsteps} (physics dt {pm.timestep:g} s, {block} steps per control sample)")
    print(f"bare_mj_step_us_per_step {b / nsteps * 1e6:.3f}")
    print(f"closed_loop_us_per_step {c / nsteps * 1e6:.3f}")
    print(f"closed_loop_real_time_factor {args.duration / c:.2f}")
    print(f"overhead_ratio {c / b:.3f}")
    if not args.no_batch:
        print()
        measure_batch(
            pm, args.batch_sims, args.batch_duration, args.repeats, args.batch_overhead_repeats
        )
    if not args.core_only:
        import bench_envs
        import bench_rerun
        import bench_sweep
        import bench_units

        print()
        bench_rerun.measure_rerun_overhead()
        print()
        bench_units.main([])
        print()
        bench_sweep.main([])
        print()
        bench_envs.main([])


if __name__ == "__main__":
    main()
