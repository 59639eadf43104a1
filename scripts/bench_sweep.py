"""Throughput of ``pneuseal sweep``: ``sweep_sims_per_s`` for a 1000-simulation, 10 s sweep.

A full 1000 x 10 s sweep takes too long for a benchmark run, so this times a shorter one
(``--sims`` simulations of ``--duration`` s, default 64 x 2 s, default scenario with two
perturbed parameters, local backend, no figures) and extrapolates: the cost of a simulation is
linear in its duration (samples) and the sweep's fixed costs are excluded (the callback is
compiled before timing). It also times ``--serial`` plain ``runner.run`` calls of the same
scenario, half before and half after the sweep, so ``sweep_over_serial`` (sweep throughput over
serial throughput) is a ratio measured in one run.

    python scripts/bench_sweep.py [--sims 64] [--duration 2]
"""

import argparse
import tempfile
import time
from pathlib import Path

from pneuseal_mj import runner
from pneuseal_mj.callback import compiled_callback
from pneuseal_mj.simulation import Settings
from pneuseal_mj.sweep import execute as sweep

# the default scenario, two perturbed parameters (scripts/sweep_memory.py uses it too)
SPEC = """
[base]
duration = {duration}
[perturb]
samples = {samples}
seed = 1
"sea.air_mass_front_kg" = {{ relative = 0.1 }}
"sea.piston_coulomb_n" = {{ relative = 0.2 }}
"""
TARGET_SIMS, TARGET_DURATION_S = 1000, 10.0


class _Quiet:
    def write(self, text):
        pass

    def flush(self):
        pass


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=64)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--serial", type=int, default=8, help="serial runner.run calls to compare with")
    ap.add_argument("--chunk-size", type=int, default=64)
    args = ap.parse_args(argv)
    compiled_callback()

    def serial_seconds(n):
        t0 = time.perf_counter()
        for _ in range(n):
            runner.run(settings=Settings(duration_s=args.duration))
        return (time.perf_counter() - t0) / n

    # serial runs before and after the sweep: a load that changes meanwhile affects both sides
    before = serial_seconds(args.serial // 2)
    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        spec.write_text(SPEC.format(duration=args.duration, samples=args.sims))
        t0 = time.perf_counter()
        sweep.run_sweep(
            spec, Path(d) / "out", chunk_size=args.chunk_size, figures=False, log=_Quiet()
        )
        wall = time.perf_counter() - t0
    serial = (before + serial_seconds(args.serial - args.serial // 2)) / 2
    # simulations of TARGET_DURATION_S per wall second, from simulated seconds per wall second
    rate = args.sims * args.duration / wall / TARGET_DURATION_S
    print(
        f"sweep measured: {args.sims} simulations x {args.duration:g} s in {wall:.2f} s "
        f"({args.sims / wall:.2f} sims/s); serial runner.run: {serial:.3f} s per simulation"
    )
    print(
        f"sweep_sims_per_s {rate:.3f}  (extrapolated to {TARGET_DURATION_S:g} s simulations: a "
        f"{TARGET_SIMS}-simulation sweep would take ~{TARGET_SIMS / rate:.0f} s)"
    )
    print(
        f"sweep_over_serial {serial * args.sims / wall:.2f}  "
        "(sweep throughput / serial runner.run throughput)"
    )


if __name__ == "__main__":
    main()
