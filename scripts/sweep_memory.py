"""Peak memory of ``pneuseal sweep``: is it bounded in the number of simulations?

Each sweep runs in a fresh process (so peak RSS, VmHWM, is that sweep's own). It records
the resident size after every finished chunk, and prints per sweep: runs, chunks, peak RSS,
RSS after the first and the last chunk, and the growth per chunk from a least-squares line
through the per-chunk RSS after the first chunk (the first chunk pays one-off costs: imports,
the compiled callback, the thread pool). Then it measures the steps whose memory grows with
the sweep: planning (draws for every sample) and, on a synthetic runs.csv of ``--rows`` rows,
sorting and drawing the figures, without simulating them.

    python scripts/sweep_memory.py --sizes 32 64 128 --duration 10 --chunk-size 16
    python scripts/sweep_memory.py --sizes 10000 --duration 1 --settle-time 0.5 --chunk-size 64 \
        --backend ray --rows 0     # through a local Ray instance: also the workers' RSS

Every sweep's runs.csv is checked before it is deleted: one row per run, in run order, each
completed with its metrics (``rows_ok``).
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


def _workers_kb():
    """The summed RSS of this process's Ray worker processes (titled ray::...) [kB]."""
    import psutil

    total = 0
    for proc in psutil.Process().children(recursive=True):
        try:
            if proc.cmdline()[:1] and proc.cmdline()[0].startswith("ray::"):
                total += proc.memory_info().rss // 1024
        except psutil.Error:
            pass
    return total


class _Recorder:
    """A log for run_sweep that notes the RSS at every progress line (and the Ray workers')."""

    def __init__(self, workers=False):
        self.rss_kb, self.workers_kb, self.workers = [], [], workers

    def write(self, text):
        if text.startswith("sweep: chunk"):
            self.rss_kb.append(_status_kb("VmRSS"))
            if self.workers:
                self.workers_kb.append(_workers_kb())
            # the progress line with the RSS, so that a long sweep shows its numbers as it goes
            extra = f", workers {self.workers_kb[-1] / 1024:.1f} MB" if self.workers else ""
            sys.stderr.write(f"{text.strip()} | RSS {self.rss_kb[-1] / 1024:.1f} MB{extra}\n")
            sys.stderr.flush()

    def flush(self):
        pass


def _rows_ok(csv_path, n):
    """runs.csv holds runs 0..n-1 in order, each completed with finite metrics."""
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    metrics = [c for c in rows[0] if c.endswith("_rad") or c.endswith("_n")] if rows else []
    return (
        len(rows) == n
        and [int(r["run"]) for r in rows] == list(range(n))
        and all(
            r["status"] == "completed" and all(r[c] and float(r[c]) >= 0 for c in metrics)
            for r in rows
        )
    )


def child_sweep(samples, duration, chunk_size, backend="local", settle_time=None):
    from pneuseal_mj.sweep.execute import run_sweep

    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        text = SPEC.format(duration=duration, samples=samples)
        if (
            settle_time is not None
        ):  # runs shorter than the default 2 s settle time need it for metrics
            text = text.replace("[base]\n", f"[base]\nsettle_time = {settle_time}\n")
        spec.write_text(text)
        rec = _Recorder(workers=backend == "ray")
        t0 = time.perf_counter()
        run_sweep(
            spec, Path(d) / "out", backend=backend, chunk_size=chunk_size, figures=True, log=rec
        )
        wall = time.perf_counter() - t0
        ok = _rows_ok(Path(d) / "out" / "runs.csv", samples)
    print(
        json.dumps(
            {
                "runs": samples,
                "rss_kb": rec.rss_kb,
                "workers_kb": rec.workers_kb,
                "peak_kb": _status_kb("VmHWM"),
                "wall_s": wall,
                "rows_ok": ok,
            }
        )
    )


def child_end_steps(rows):
    """Plan a sweep of ``rows`` samples and sort + plot a synthetic runs.csv of that size."""
    from pneuseal_mj.sweep import execute as sweep
    from pneuseal_mj.sweep import spec as sweep_plan
    from pneuseal_mj.sweep.figures import write_figures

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
                w.writerow(
                    [
                        r.run,
                        "completed",
                        *(repr(v) for v in r.drawn.values()),
                        *(repr(rng.uniform(1e-4, 1e-3)) for _ in range(4)),
                    ]
                )
        del order
        sweep._sort_rows(Path(d) / "runs.csv")
        write_figures(d, p)
    print(json.dumps({"rows": rows, "peak_kb": _status_kb("VmHWM"), "before_kb": before}))


def _slope(values):
    """Least-squares growth per step of ``values`` (nan for fewer than two)."""
    if len(values) < 2:
        return float("nan")
    k = range(len(values))
    mk, mr = sum(k) / len(values), sum(values) / len(values)
    return sum((a - mk) * (b - mr) for a, b in zip(k, values, strict=False)) / sum(
        (a - mk) ** 2 for a in k
    )


def _child(args):
    # the child's stderr (its progress lines) passes through
    out = subprocess.run(
        [sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--chunk-size", type=int, default=16)
    ap.add_argument(
        "--settle-time", type=float, default=None, help="[s]; below --duration for metrics"
    )
    ap.add_argument("--backend", choices=("local", "ray"), default="local")
    ap.add_argument(
        "--rows", type=int, default=10_000, help="end steps on this many rows (0: skip)"
    )
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kind, *rest = args.child
        if kind == "sweep":
            child_sweep(
                int(rest[0]),
                float(rest[1]),
                int(rest[2]),
                rest[3],
                None if rest[4] == "-" else float(rest[4]),
            )
        else:
            child_end_steps(int(rest[0]))
        return
    print(
        f"sweeps of {args.duration:g} s simulations, chunk size {args.chunk_size}, "
        f"backend {args.backend}"
    )
    print(
        "runs chunks rows_ok peak_rss_mb rss_first_chunk_mb rss_last_chunk_mb "
        "growth_per_chunk_kb wall_s"
        + (
            " workers_rss_first_mb workers_rss_last_mb workers_max_mb workers_growth_per_chunk_kb"
            if args.backend == "ray"
            else ""
        )
    )
    settle = "-" if args.settle_time is None else str(args.settle_time)
    for n in args.sizes:
        r = _child(
            [
                "--child",
                "sweep",
                str(n),
                str(args.duration),
                str(args.chunk_size),
                args.backend,
                settle,
            ]
        )
        rss = r["rss_kb"]
        line = (
            f"{n} {len(rss)} {r['rows_ok']} {r['peak_kb'] / 1024:.1f} {rss[0] / 1024:.1f} "
            f"{rss[-1] / 1024:.1f} {_slope(rss[1:]):.1f} {r['wall_s']:.1f}"
        )
        w = r["workers_kb"]
        if w:
            line += f" {w[0] / 1024:.1f} {w[-1] / 1024:.1f} {max(w) / 1024:.1f} {_slope(w[1:]):.1f}"
        print(line, flush=True)
    if not args.rows:
        return
    e = _child(["--child", "end", str(args.rows)])
    print(
        f"end_steps_rows {e['rows']} peak_rss_mb {e['peak_kb'] / 1024:.1f} "
        f"(plan, shuffled runs.csv, sort, figures; {e['before_kb'] / 1024:.1f} MB before)"
    )


if __name__ == "__main__":
    main()
