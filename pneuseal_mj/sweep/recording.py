"""``pneuseal sweep ... --rrd FILE``: one Rerun recording of a finished sweep.

The recording (``rerun.compare.write_comparison``) holds

- the swept metrics as a table-like view: the whole of runs.csv as a text table (with a
  ``chosen`` column) and one bar chart per numeric column, one bar per run, against the run
  index, or against the grid axis when the sweep has a single numeric axis and no perturbation;
- the time series of a few chosen runs, overlaid: the best, worst and median run by RMS
  tracking error, then failed runs, then runs at the ranks that halve the largest gaps between
  the ranks shown (quartiles, then octiles, ...), ``n_runs`` in all.

The sweep keeps no series, so the chosen runs are simulated again after it, through the same
backend, with their series kept. Each simulation of a batch is independent of the others, so a
rerun is the same simulation as its row: its status and metrics are checked against runs.csv
before anything is recorded (in practice they are equal to the last bit;
tests/test_sweep_recording.py).
"""

import math
import time
from pathlib import Path

import numpy as np

from ..errors import PneusealError, SweepSpecError
from ..files import check_writable
from . import spec as sweep_plan

DEFAULT_RUNS = 5
# How far a rerun may be from its row: the batch contract (a batched run equals the single run
# to 1e-10 rad; forces to a relative 1e-9, the summation-order bound of tests/test_sweep.py).
ERROR_TOLERANCE_RAD = 1e-10
FORCE_RELATIVE_TOLERANCE = 1e-9


def check_options(rrd, rrd_runs, out):
    """Bad ``--rrd`` / ``--rrd-runs`` as ``SweepSpecError``, before any simulation.

    A recording inside ``--out`` may name a directory the sweep is about to create; it is
    checked again by ``check_writable`` once that exists.
    """
    if rrd is None:
        if rrd_runs is not None:
            raise SweepSpecError("--rrd-runs needs --rrd FILE")
        return
    if rrd_runs is not None and rrd_runs < 1:
        raise SweepSpecError(f"--rrd-runs {rrd_runs}: must be >= 1")
    path = Path(rrd)
    if path.parent.resolve() == Path(out).resolve() and not path.parent.exists():
        return
    try:
        check_writable(path)
    except PneusealError as exc:
        raise SweepSpecError(f"--rrd {rrd}: {exc}") from None


def score(row, unit_names):
    """The run's RMS tracking error over all its units (root mean square of the units' RMS
    errors: they share the samples), or None for a run without metrics."""
    cells = [row.get(f"{u}.rms_error_rad", "") for u in unit_names]
    values = [float(c) for c in cells if c]
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def choose(rows, n, unit_names):
    """[(run, [reasons])] of at most ``n`` runs: best, worst and median (the lower one for an
    even count) by ``score``, then failed runs in run order, then completed runs at the ranks
    farthest from those shown ("rank p %": p % of the way from the best to the worst), then
    completed runs without metrics ("no metrics"). A run picked twice gets both reasons and
    is recorded once."""
    ranked = sorted(
        (s, int(r["run"]))
        for r in rows
        if r["status"] == "completed"
        for s in [score(r, unit_names)]
        if s is not None
    )
    ranked = [run for _, run in ranked]
    candidates = []
    if ranked:
        candidates += [
            (ranked[0], "best"),
            (ranked[-1], "worst"),
            (ranked[(len(ranked) - 1) // 2], "median"),
        ]
    candidates += [(int(r["run"]), "failed") for r in rows if r["status"] != "completed"]
    picks = {}
    for run, why in candidates:
        if run in picks:
            picks[run].append(why)
        elif len(picks) < n:
            picks[run] = [why]
    # fill: each time the rank farthest from every rank already shown (the lower one on a tie),
    # so after best, median and worst come the quartiles, then the octiles, ...
    ranks = np.arange(len(ranked))
    gap = np.full(len(ranked), np.inf)
    for j in (j for j, run in enumerate(ranked) if run in picks):
        gap = np.minimum(gap, np.abs(ranks - j))
    while len(picks) < n and gap.size and gap.max() > 0:
        j = int(np.argmax(gap))
        picks[ranked[j]] = [f"rank {100 * j / (len(ranked) - 1):.0f} %"]
        gap = np.minimum(gap, np.abs(ranks - j))
    # completed runs without metrics (shorter than the settle time) last, in run order
    for r in rows:
        if len(picks) < n and r["status"] == "completed" and int(r["run"]) not in picks:
            picks[int(r["run"])] = ["no metrics"]
    return list(picks.items())


def label(run, reasons):
    return f"run {run} ({', '.join(reasons)})"


def table(rows, chosen):
    """runs.csv as metrics-table rows: numbers as floats, empty cells as None; ``run`` as text
    (the bars are already against the run index) and a ``chosen`` column. The metrics come
    first (the first columns and bar-chart tabs on show), the grid values and draws after them,
    and the status, the longest text, last."""
    why = {run: ", ".join(reasons) for run, reasons in chosen}
    columns = list(rows[0]) if rows else []
    metrics = [c for c in columns if c.endswith(sweep_plan.METRICS)]
    inputs = [c for c in columns if c not in metrics and c not in ("run", "status")]
    return [
        {
            "run": r["run"],
            "chosen": why.get(int(r["run"]), ""),
            **{c: _number(r[c]) for c in metrics + inputs},
            "status": r["status"],
        }
        for r in rows
    ]


def _number(text):
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def bar_axis(p):
    """The grid axis the bars are drawn against, when each run is one value of it; else None."""
    if len(p.axes) != 1 or p.samples != 1:
        return None
    key, values = p.axes[0]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    return key if numeric else None


def rerun(p, chosen_runs, execute):
    """Simulate ``chosen_runs`` (``sweep.spec.Run``) again with their series: {run: BatchOutcome}.

    ``execute(chunk_list, keep_series)`` is the sweep's backend, yielding (chunk, outcomes);
    the runs are grouped into one chunk per model, as the sweep's chunks are.
    """
    by_model = {}
    for r in chosen_runs:
        by_model.setdefault(r.point["model"], []).append(r)
    return {
        r.run: o
        for chunk, outcomes in execute(list(by_model.values()), True)
        for r, o in zip(chunk, outcomes, strict=False)
    }


def check_reproduced(p, r, outcome, row):
    """Raise ``PneusealError`` unless the rerun ``outcome`` of run ``r`` is its runs.csv ``row``."""
    if outcome.status != row["status"]:
        raise PneusealError(
            f"run {r.run} rerun for the recording ended '{outcome.status}', "
            f"its runs.csv row says '{row['status']}'; no recording written"
        )
    again = dict(zip(p.columns(), sweep_plan.row(p, r, outcome), strict=False))
    for col in p.columns():
        if not col.endswith(sweep_plan.METRICS) or again[col] == row[col]:
            continue
        a, b = (float(x) if x else math.nan for x in (again[col], row[col]))
        ok = (
            abs(a - b) <= ERROR_TOLERANCE_RAD
            if col.endswith("_rad")
            else abs(a - b) <= FORCE_RELATIVE_TOLERANCE * abs(b)
        )
        if not ok:
            raise PneusealError(
                f"run {r.run} rerun for the recording gives {col} = {again[col]}, "
                f"its runs.csv row {row[col] or 'nothing'}; no recording written"
            )


def write(p, csv_path, path, n_runs, execute, title=None, log=None):
    """Choose, rerun, check and record; returns [(run, reasons)] of the recorded runs."""
    from ..rerun.compare import write_comparison

    rows = sweep_plan.read_rows(csv_path)
    chosen = choose(rows, n_runs, p.unit_names)
    by_run = {int(r["run"]): r for r in rows}
    runs = [sweep_plan.run_of(p, run) for run, _ in chosen]
    if log is not None:
        print(
            f"sweep: rerunning {len(runs)} chosen runs with their series for {path}",
            file=log,
            flush=True,
        )
    t0 = time.perf_counter()
    outcomes = rerun(p, runs, execute)
    for r in runs:
        check_reproduced(p, r, outcomes[r.run], by_run[r.run])
    t1 = time.perf_counter()
    write_comparison(
        path,
        [(label(run, why), outcomes[run].result) for run, why in chosen],
        metrics=table(rows, chosen),
        metrics_axis=bar_axis(p),
        title=title or f"sweep {p.spec_path}: {len(rows)} runs, {len(chosen)} recorded",
    )
    if log is not None:
        print(
            f"sweep: {len(runs)} runs rerun and checked against runs.csv in {t1 - t0:.1f} s, "
            f"recording written in {time.perf_counter() - t1:.1f} s",
            file=log,
            flush=True,
        )
    return chosen
