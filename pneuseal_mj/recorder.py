"""A run's record: its arrays from allocation to the ``SimulationResult`` on every exit path.

``simulate``'s loop writes sample k into row k - ``start`` of one-chunk buffers
(``Recorder.buf`` and friends). ``flush`` folds the finished rows into the running metrics,
copies every ``record_every``-th sample into the result's arrays, computes the pressures and
stiffnesses from the piston position and hinge angle, refuses non-finite values, and hands
the new rows to the logger. Used as a context manager around the loop, the recorder also ends
the run: on a ``SimulationError`` or Ctrl-C it keeps every sample computed before the stop in
a partial result, which the logger gets and the raised exception carries.
"""

import math
import time as _time
from dataclasses import asdict

import numpy as np

from . import gas, memory
from .errors import DivergenceError, MemoryBudgetError, SimulationError, SimulationInterrupted
from .metrics import RunningMetrics
from .observation import STATE
from .registry import controller_record
from .results import DERIVED, SERIES, SimulationResult

# What one sample's row in ``Recorder.values`` holds, one float after another: the true state
# (``observation.STATE``: theta, theta_dot, theta_ddot, x, x_dot, n_units values each, in that
# order), then per unit its ``UNIT_ROW`` (the reference and the measured angle, the command
# and the applied force). The signals of each controller that has any go into its own flat
# list (``Recorder.signal_rows``), its ``signals``' number of floats per sample.
UNIT_ROW = ("theta_ref", "theta_meas", "command", "force")


def fit_signals(values, width):
    """A controller's signal values for a row of ``width``: in name order, 0.0 for a missing
    one, extra ones dropped (a controller returning fewer or more values than it names)."""
    return (list(values) + [0.0] * width)[:width]


# A run's arrays must fit MEMORY_MARGIN times over, plus MEMORY_HEADROOM_BYTES for the
# interpreter, MuJoCo and Rerun: a stopped run copies its arrays once (SimulationResult.truncated)
# and save_npz adds the error series.
MEMORY_MARGIN = 2.0
MEMORY_HEADROOM_BYTES = 256 * 2**20


def derived_series(unit_params, x, theta, out_p1, out_p2, out_kx, out_kt):
    """Chamber pressures [Pa] and stiffnesses k_x [N/m], k_theta [N m/rad] of each unit
    (``UnitParams`` per column) at piston positions ``x`` [m] and hinge angles ``theta`` [rad]
    (n, n_units), written into the ``out_*`` arrays."""
    for i, p in enumerate(unit_params):
        g, n = p.geometry(), p.polytropic_exponent
        out_p1[:, i], out_p2[:, i] = gas.pressures(x[:, i], theta[:, i], *g, n)
        out_kx[:, i] = gas.stiffness_x(x[:, i], theta[:, i], *g, n)
        out_kt[:, i] = gas.stiffness_theta(x[:, i], theta[:, i], *g, n)


def _count(n):
    return f"{n:,}" if n < 10**15 else f"{n:.3g}"


def check_memory(n_kept, n_units, n_signals, nbody):
    """Raise ``MemoryBudgetError`` now if a run holding ``n_kept`` samples cannot fit in memory."""
    row = 8 * (1 + len(SERIES) * n_units + n_signals + 7 * nbody)  # bytes per kept sample
    held = n_kept * row
    available = memory.available_bytes()
    if available is None or MEMORY_MARGIN * held + MEMORY_HEADROOM_BYTES <= available:
        return held
    hint = "shorten the run"
    room = (available - MEMORY_HEADROOM_BYTES) / (MEMORY_MARGIN * row)
    if room >= 1:
        hint += (
            f" or keep every Nth sample with N >= {_count(math.ceil(n_kept / math.floor(room)))} "
            "(record_every, --record-every)"
        )
    raise MemoryBudgetError(
        f"the run would hold {memory.format_bytes(held)} of results "
        f"({_count(n_kept)} samples of {row} B) "
        f"and needs {MEMORY_MARGIN:g}x that plus {memory.format_bytes(MEMORY_HEADROOM_BYTES)}, "
        f"but {memory.format_bytes(available)} of memory is available: {hint}"
    )


class Recorder:
    """The record of one run of ``n`` samples of ``plant`` under ``controllers``.

    Checks the memory budget (``MemoryBudgetError``) and allocates the result (``result``) and
    one chunk of buffers: ``buf`` (the non-derived ``SERIES``), ``limited``, ``signals`` (per
    unit), ``xpos``/``xquat`` (None unless the logger records body poses and the plant has
    MuJoCo data). ``start`` is the sample held in buffer row 0; the loop sets ``done``, the
    number of samples whose rows are complete. ``logger`` and ``progress`` as in ``simulate``.
    """

    def __init__(
        self,
        plant,
        controllers,
        references,
        unit_params,
        settings,
        n,
        logger=None,
        progress=None,
        metadata=None,
    ):
        n_units = len(plant.unit_names)
        every = settings.record_every
        n_kept = -(-n // every)
        record_poses = bool(getattr(logger, "record_body_poses", False)) and hasattr(plant, "data")
        nbody = plant.model.nbody if record_poses else 0
        check_memory(
            n_kept, n_units, sum(len(getattr(c, "signals", ())) for c in controllers), nbody
        )
        L = settings.control_period_s
        self.result = SimulationResult(
            list(plant.unit_names),
            np.arange(0, n, every) * L,
            {k: np.zeros((n_kept, n_units)) for k in SERIES},
            [{name: np.zeros(n_kept) for name in getattr(c, "signals", ())} for c in controllers],
            settings={
                **asdict(settings),
                "controllers": [controller_record(c) for c in controllers],
                "references": [r.settings() for r in references],
                **(metadata or {}),
            },
            controller_seconds=np.zeros(n_units),
            xpos=np.zeros((n_kept, nbody, 3)) if record_poses else None,
            xquat=np.zeros((n_kept, nbody, 4)) if record_poses else None,
            signal_units=[dict(getattr(c, "signal_units", {})) for c in controllers],
            running=RunningMetrics(n_units, settings.settle_time_s),
        )
        chunk = settings.chunk_samples
        self.n, self.every, self.dt, self.unit_params = n, every, L, unit_params
        self.n_units = n_units
        self.logger, self.progress = logger, progress
        self.buf = {k: np.zeros((chunk, n_units)) for k in SERIES if k not in DERIVED}
        self.limited = np.zeros((chunk, n_units), dtype=bool)
        self.signals = [{name: np.zeros(chunk) for name in s} for s in self.result.signals]
        self.xpos = np.zeros((chunk, nbody, 3)) if record_poses else None
        self.xquat = np.zeros((chunk, nbody, 4)) if record_poses else None
        # The loop's samples since the last commit, as flat lists of floats (``UNIT_ROW``):
        # extending a list costs a fraction of writing each value into its numpy buffer, and
        # floats in one list leave the garbage collector nothing to scan (a list or tuple per
        # sample kept for a chunk made it run every few samples)
        self.values = []
        self.signal_rows = [[] for _ in self.signals]
        self._row = (len(STATE) + len(UNIT_ROW)) * n_units  # floats per sample in ``values``
        self.start = 0  # simulated sample held in buffer row 0
        self.done = 0  # samples whose rows are complete (set by the loop)
        self.kept = 0  # rows of the result filled
        self.bad = None  # (series, time [s]) of the first non-finite value stored, if any
        self.wall0 = _time.perf_counter()

    def start_clock(self):
        """Wall time counts from here (the loop calls it once the plant is ready: the one-off
        callback compilation is not the run's time)."""
        self.wall0 = _time.perf_counter()

    def _take_rows(self, m):
        """Move the first m pending rows into the buffers (a row the loop began after a stop,
        which it did not count as done, is dropped). Returns whether every value moved is
        finite."""
        values, nu, b = self.values, self.n_units, self.buf
        if len(values) < m * self._row:
            raise RuntimeError(
                f"the loop reported {m} samples done but recorded {len(values) // self._row}"
            )
        finite = True
        if m > 0:
            # numpy converts one flat run of floats an order of magnitude faster than m rows
            rows = np.fromiter(values, float, m * self._row).reshape(m, self._row)
            finite = bool(np.isfinite(rows).all())
            state = rows[:, : len(STATE) * nu].reshape(m, len(STATE), nu)
            for j, name in enumerate(STATE):
                b[name][:m] = state[:, j]
            per_unit = rows[:, len(STATE) * nu :].reshape(m, nu, len(UNIT_ROW))
            for j, name in enumerate(UNIT_ROW):
                b[name][:m] = per_unit[:, :, j]
            for sig, flat in zip(self.signals, self.signal_rows, strict=True):
                if sig:
                    block = np.fromiter(flat, float, m * len(sig)).reshape(m, len(sig))
                    finite = finite and bool(np.isfinite(block).all())
                    for j, a in enumerate(sig.values()):
                        a[:m] = block[:, j]
        values.clear()  # in place: the loop holds its extend method
        for flat in self.signal_rows:
            flat.clear()
        return finite

    def commit(self, stop):
        """Store samples [start, stop); returns the range of result rows they filled."""
        m = stop - self.start
        r, b = self.result, self.buf
        finite = self._take_rows(m)
        if m <= 0:
            return self.kept, self.kept
        t = (self.start + np.arange(m)) * self.dt
        r.running.add_block(
            0, t, b["theta_ref"][:m] - b["theta"][:m], b["force"][:m], self.limited[:m]
        )
        rows = slice((-self.start) % self.every, m, self.every)
        dst = slice(self.kept, self.kept + len(range(m)[rows]))
        for k, a in b.items():
            r.series[k][dst] = a[rows]
        for mine, theirs in zip(self.signals, r.signals, strict=False):
            for name, a in mine.items():
                theirs[name][dst] = a[rows]
        if self.xpos is not None:
            r.xpos[dst], r.xquat[dst] = self.xpos[rows], self.xquat[rows]
        s = r.series
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            derived_series(
                self.unit_params,
                s["x"][dst],
                s["theta"][dst],
                s["p1"][dst],
                s["p2"][dst],
                s["k_x"][dst],
                s["k_theta"][dst],
            )
        end = dst.stop
        # Last line of defence (the loop checks the command, the angle and the applied force):
        # no non-finite value is kept. Rows from the first bad one on are dropped. Every value
        # the loop recorded was checked at once (``_take_rows``); the series are searched one
        # by one only when that or a derived series found one.
        if finite and all(np.isfinite(s[k][dst]).all() for k in DERIVED):
            arrays = []
        else:
            arrays = [(k, a) for k, a in s.items()] + [
                (k, a) for sig in r.signals for k, a in sig.items()
            ]
        for k, a in arrays if end > dst.start else ():  # a chunk may keep no row (every > chunk)
            bad = ~np.isfinite(a[dst].reshape(end - dst.start, -1)).all(axis=1)
            if bad.any():
                row = dst.start + int(np.argmax(bad))
                if row < end:
                    end, self.bad = row, (k, float(r.t[row]))
        first, self.start, self.kept = self.kept, stop, end
        return first, self.kept

    def flush(self, stop, report=True):
        """Store samples [start, stop) and give the logger the new rows; with ``report``, raise
        ``DivergenceError`` at a non-finite value and call ``progress``."""
        first, last = self.commit(stop)
        if self.logger is not None and last > first:
            self.logger.chunk(self.result, first, last)
        if report and self.bad:
            raise DivergenceError(
                f"{self.bad[0]} is not finite at t = {self.bad[1]:.4f} s (diverged)"
            )
        if report and self.progress is not None:
            self.progress(stop, self.n)

    def finish(self):
        """The completed run's result (after the last flush; the logger's ``end``)."""
        self.flush(self.done)
        self.result.wall_time_s = _time.perf_counter() - self.wall0
        if self.logger is not None:
            self.logger.end(self.result)
        return self.result

    # -- both exit paths of the loop --------------------------------------------------------
    def __enter__(self):
        if self.logger is not None:
            self.logger.begin(self.result)
        return self

    def __exit__(self, kind, exc, tb):
        if exc is None:
            return False
        if isinstance(exc, (SimulationError, KeyboardInterrupt)):
            self.flush(self.done, report=False)
            self.result.wall_time_s = _time.perf_counter() - self.wall0
            partial = self.result.truncated(self.kept)
            interrupted = isinstance(exc, KeyboardInterrupt)
            partial.status = "interrupted" if interrupted else str(exc)
            if self.logger is not None:
                self.logger.end(partial)
            if interrupted:
                raise SimulationInterrupted(partial) from None
            exc.result = partial
            return False
        # A bug or a failing logger: still hand the logger what was computed, with the reason.
        try:
            self.commit(self.done)
        except Exception:  # noqa: BLE001  the original error matters more
            pass
        partial = self.result.truncated(self.kept)
        partial.status = f"{type(exc).__name__}: {exc}"
        if self.logger is not None:
            try:
                self.logger.end(partial)
            except Exception:  # noqa: BLE001  the original error matters more
                pass
        return False
