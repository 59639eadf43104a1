"""Rerun logging overhead: wall time of the default 10 s run with an .rrd recording over without.

Both variants run in this process, interleaved (so drifting machine load hits both alike),
after one warm-up of each (numba compilation, first imports). The ratio of the best times is
printed as ``rerun_overhead_ratio X``; the best time is the least disturbed by other processes,
which is what an overhead ratio should compare. ``measure_rerun_overhead()`` returns it.

    python scripts/bench_rerun.py [--repeats N]
"""

import argparse
import os
import statistics
import tempfile
import time

from pneuseal_mj import runner
from pneuseal_mj.rerun.log import RerunLogger
from pneuseal_mj.simulation import Settings


def _timed_run(rrd=None):
    t0 = time.perf_counter()
    logger = RerunLogger(rrd=rrd) if rrd else None
    runner.run(settings=Settings(), logger=logger)  # the CLI default: 10 s, TDE, bundled model
    return time.perf_counter() - t0


def measure_rerun_overhead(repeats=7, verbose=True):
    """Best-of-``repeats`` wall time with ``--rrd`` over without, as ``rerun_overhead_ratio``."""
    with tempfile.TemporaryDirectory() as tmp:
        rrd = os.path.join(tmp, "bench.rrd")
        _timed_run(), _timed_run(rrd)  # warm-up
        plain, logged = [], []
        for _ in range(repeats):
            plain.append(_timed_run())
            logged.append(_timed_run(rrd))
        size = os.path.getsize(rrd)
    ratio = min(logged) / min(plain)
    if verbose:
        print(
            f"run without rerun: best {min(plain):.3f} s, median {statistics.median(plain):.3f} s"
        )
        print(
            f"run with --rrd:    best {min(logged):.3f} s, "
            f"median {statistics.median(logged):.3f} s "
            f"(recording {size / 1e6:.1f} MB)"
        )
        print(f"median ratio {statistics.median(logged) / statistics.median(plain):.3f}")
        print(f"rerun_overhead_ratio {ratio:.3f}")
    return ratio


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    measure_rerun_overhead(ap.parse_args().repeats)
