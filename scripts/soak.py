"""Soak: long runs through the CLI with --out and --rrd, measured and read back.

    python scripts/soak.py [--duration 3600] [--outdir out/soak] [--every 1 10] [--check-only]

For each --every N, runs ``pneuseal simulate --duration D --out ... --rrd ... --record-every N``
in a child process (one after the other) and prints its wall time, peak RSS (the child's
``ru_maxrss``, from ``os.wait4``), the file sizes, and a read-back check: the recording's hinge
angle has one row per kept sample, its times and values match the npz (to float32), and its
status is the npz's. Ratios between the runs are measured in this one process. ``--check-only``
reads back files an earlier run left in --outdir.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

from pneuseal_mj.results import load_npz

ENTITY = "/units/sea/state/hinge_angle_rad"


def run(duration, every, outdir):
    npz, rrd = outdir / f"soak_every{every}.npz", outdir / f"soak_every{every}.rrd"
    cmd = [
        sys.executable,
        "-m",
        "pneuseal_mj",
        "simulate",
        "--duration",
        str(duration),
        "--quiet",
        "--out",
        str(npz),
        "--rrd",
        str(rrd),
        "--record-every",
        str(every),
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    out, err = proc.stdout.read().decode(), proc.stderr.read().decode()
    if proc.returncode != 0:
        sys.exit(f"soak run failed ({proc.returncode}): {err.strip()}")
    return {
        "every": every,
        "wall_s": wall,
        "peak_rss_mib": usage.ru_maxrss / 1024,
        "summary": out.strip(),
        **check(npz, rrd),
    }


def check(npz, rrd):
    """Read the recording back (only the hinge angle and the status) and compare with the npz."""
    z = load_npz(npz)
    t0 = time.perf_counter()
    chunks = (
        rr.chunk.RrdReader(str(rrd)).stream().filter(content=[ENTITY, "/run/status"]).to_chunks()
    )
    batches = [c.to_record_batch() for c in chunks if c.entity_path == ENTITY and not c.is_static]
    status = [
        c.to_record_batch().column("TextDocument:text").to_pylist()[0]
        for c in chunks
        if c.entity_path == "/run/status"
    ]
    table = pa.Table.from_batches(batches).sort_by("sim")
    t_ns = table.column("sim").cast(pa.int64()).to_numpy()
    theta = np.array([v[0] for v in table.column("Scalars:scalars").to_pylist()])
    read_s = time.perf_counter() - t0
    expected_ns = np.rint(z["t"] * 1e9).astype(np.int64)
    ok = (
        len(t_ns) == len(z["t"])
        and np.array_equal(t_ns, expected_ns)
        and np.allclose(theta, z["theta"], rtol=np.finfo(np.float32).eps, atol=1e-7)
        and bool(status)
        and str(status[0][0] if isinstance(status[0], list) else status[0]).startswith(z["status"])
    )
    return {
        "npz_mib": npz.stat().st_size / 2**20,
        "rrd_mib": rrd.stat().st_size / 2**20,
        "rows": len(z["t"]),
        "recording_rows": len(t_ns),
        "readback_s": read_s,
        "readback_ok": bool(ok),
        "status": z["status"],
        "metrics": z["metrics"][0],
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3600.0)
    p.add_argument("--outdir", default="out/soak")
    p.add_argument("--every", type=int, nargs="+", default=[1, 10])
    p.add_argument("--check-only", action="store_true")
    args = p.parse_args(argv)
    outdir = Path(args.outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for every in args.every:
        if args.check_only:
            r = {
                "every": every,
                **check(outdir / f"soak_every{every}.npz", outdir / f"soak_every{every}.rrd"),
            }
        else:
            r = run(args.duration, every, outdir)
        rows.append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "summary"}, default=float))
    if len(rows) > 1 and not args.check_only:
        a, b = rows[0], rows[-1]
        print(
            f"every {b['every']} over every {a['every']}: wall {b['wall_s'] / a['wall_s']:.2f}, "
            f"peak RSS {b['peak_rss_mib'] / a['peak_rss_mib']:.2f}, "
            f"rrd size {b['rrd_mib'] / a['rrd_mib']:.3f}, "
            f"npz size {b['npz_mib'] / a['npz_mib']:.3f}"
        )
    return 0 if all(r["readback_ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
