"""Peak memory of ``pneuseal sweep``: is it bounded in the number of simulations?

Each sweep runs in a fresh process (so peak RSS, VmHWM, is that sweep's own). It records
the resident size after every finished chunk, and prints per sweep: runs, chunks, peak RSS,
RSS after the first and the last chunk, and the growth per chunk from a least-squares line
through the per-chunk RSS after the first chunk (the first chunk pays one-off costs: imports,
the compiled callback, the thread pool). Then it measures the steps whose memory grows with
the sweep: planning (draws for every sample) and, on a synthetic runs.csv of ``--rows`` rows,
sorting and drawing the figures, without simulating them.

    python scripts/sweep_memory.py --sizes 32 64 128 --duration 10 --chunk-size 16
"""

import argparse
import csv
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_sweep import SPEC


def _status_kb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


class _Recorder:
    """A log for run_sweep that notes the RSS at every progress line."""

    def __init__(self):
        self.rss_kb = []

    def write(self, text):
        if text.startswith("sweep: chunk"):
            self.rss_kb.append(_status_kb("VmRSS"))

    def flush(self):
        pass


def child_sweep(samples, duration, chunk_size):
    from pneuseal_mj.sweep import run_sweep
    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        spec.write_text(SPEC.format(duration=duration, samples=samples))
        rec = _Recorder()
        t0 = time.perf_counter()
        run_sweep(spec, Path(d) / "out", chunk_size=chunk_size, figures=True, log=rec)
        wall = time.perf_counter() - t0
    print(json.dumps({"runs": samples, "rss_kb": rec.rss_kb, "peak_kb": _status_kb("VmHWM"), "wall_s": wall}))


def child_end_steps(rows):
    """Plan a sweep of ``rows`` samples and sort + plot a synthetic runs.csv of that size."""
    from pneuseal_mj import sweep, sweep_plan
    from pneuseal_mj.sweep_figures import write_figures
    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        spec.write_text(SPEC.format(duration=10.0, samples=rows))
        before = _status_kb("VmHWM")
        p = sweep_plan.plan(spec)
        rng = random.Random(0)
        order = list(sweep_plan.runs(p))
        rng.shuffle(order)  # as a Ray sweep writes them: out of order
        with open(Path(d) / "runs.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(p.columns())
            for r in order:
                w.writerow([r.run, "completed", *(repr(v) for v in r.drawn.values()),
                            *(repr(rng.uniform(1e-4, 1e-3)) for _ in range(4))])
        del order
        sweep._sort_rows(Path(d) / "runs.csv")
        write_figures(d, p)
    print(json.dumps({"rows": rows, "peak_kb": _status_kb("VmHWM"), "before_kb": before}))


def _child(args):
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--chunk-size", type=int, default=16)
    ap.add_argument("--rows", type=int, default=10_000)
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kind, *rest = args.child
        if kind == "sweep":
            child_sweep(int(rest[0]), float(rest[1]), int(rest[2]))
        else:
            child_end_steps(int(rest[0]))
        return
    print(f"sweeps of {args.duration:g} s simulations, chunk size {args.chunk_size}")
    print("runs chunks peak_rss_mb rss_first_chunk_mb rss_last_chunk_mb growth_per_chunk_kb wall_s")
    for n in args.sizes:
        r = _child(["--child", "sweep", str(n), str(args.duration), str(args.chunk_size)])
        rss = r["rss_kb"]
        tail = rss[1:]
        if len(tail) >= 2:
            k = range(len(tail))
            mk, mr = sum(k) / len(tail), sum(tail) / len(tail)
            slope = sum((a - mk) * (b - mr) for a, b in zip(k, tail)) / sum((a - mk) ** 2 for a in k)
        else:
            slope = float("nan")
        print(f"{n} {len(rss)} {r['peak_kb'] / 1024:.1f} {rss[0] / 1024:.1f} {rss[-1] / 1024:.1f} "
              f"{slope:.1f} {r['wall_s']:.1f}")
    e = _child(["--child", "end", str(args.rows)])
    print(f"end_steps_rows {e['rows']} peak_rss_mb {e['peak_kb'] / 1024:.1f} "
          f"(plan, shuffled runs.csv, sort, figures; {e['before_kb'] / 1024:.1f} MB before)")


if __name__ == "__main__":
    main()
