"""A run's results (``SimulationResult``) and their files: npz with one array per quantity, and
the run's settings as JSON inside.

Contract (scripts depend on it): ``t`` [s] and, per quantity in ``SERIES``, a float
array (``theta`` [rad], ``theta_ref`` [rad], ``x`` [m], ``force`` [N], ``p1``/``p2`` [Pa], ...).
With one pneumatic unit each array is 1-D (n,); with several it is (n, n_units) with columns in
the order of ``unit_names``. Row k is the state at t_k = k L and the command computed at t_k.
Controller internals are saved as ``<unit>.<signal>`` (1-D). ``settings_json`` holds the
settings, ``status`` "completed" or the message that stopped the run.
"""

import json
from dataclasses import dataclass, field

import numpy as np

from . import metrics
from .errors import ParameterError
from .metrics import RunningMetrics

# Per-unit series, each (n_samples, n_units). "force" is the force the motor applied to the
# piston [N] (after the model's ctrlrange/forcerange and gear); "command" is what the
# controller asked for [N]. The two differ only where the model limits its motor.
SERIES = (
    "theta",
    "theta_dot",
    "theta_ddot",
    "theta_ref",
    "theta_meas",
    "x",
    "x_dot",
    "force",
    "command",
    "p1",
    "p2",
    "k_x",
    "k_theta",
)
DERIVED = ("p1", "p2", "k_x", "k_theta")  # computed from x and theta (recorder.derived_series)


@dataclass
class SimulationResult:
    """Sampled results. ``t`` is (n,); every name in ``SERIES`` is (n, n_units).

    ``signals[i]`` maps the names of unit i's controller internals to (n,) arrays.
    ``status`` is "completed", "interrupted" (Ctrl-C) or the message of the error that stopped
    the run early; then the arrays hold only the samples before the stop. With
    ``settings["record_every"]`` N > 1 the arrays hold every Nth sample; ``running`` holds the
    metrics over every simulated sample.
    """

    unit_names: list
    t: np.ndarray
    series: dict
    signals: list
    settings: dict = field(default_factory=dict)
    status: str = "completed"
    controller_seconds: np.ndarray = None  # total update() time per unit [s]
    wall_time_s: float = 0.0
    xpos: np.ndarray = None  # (n, nbody, 3) body positions, when recorded
    xquat: np.ndarray = None  # (n, nbody, 4) body quaternions (w x y z)
    signal_units: list = None  # per unit: signal name -> unit
    running: RunningMetrics = None  # metrics over every simulated sample (one simulation)

    def __getattr__(self, name):
        series = self.__dict__.get("series")
        if series is not None and name in series:
            return series[name]
        raise AttributeError(name)

    @property
    def n_samples(self):
        """Samples held in the arrays."""
        return len(self.t)

    @property
    def n_simulated(self):
        """Samples simulated (``n_samples`` times about ``record_every``)."""
        return int(self.running.simulated[0]) if self.running is not None else self.n_samples

    @property
    def error(self):
        return self.series["theta_ref"] - self.series["theta"]

    def truncated(self, n):
        """A copy holding only the first n samples."""
        cut = lambda a: None if a is None else a[:n].copy()  # noqa: E731
        return SimulationResult(
            self.unit_names,
            self.t[:n].copy(),
            {k: v[:n].copy() for k, v in self.series.items()},
            [{k: v[:n].copy() for k, v in s.items()} for s in self.signals],
            dict(self.settings),
            self.status,
            self.controller_seconds,
            self.wall_time_s,
            cut(self.xpos),
            cut(self.xquat),
            self.signal_units,
            None if self.running is None else self.running.copy(),
        )

    def metrics(self, settle_time_s=None):
        """Per-unit tracking and effort metrics over the samples at or after the settle time.

        At the run's own settle time they cover every simulated sample (``running``); at another
        settle time they are computed from the arrays, i.e. from the kept samples only.
        A run shorter than the settle time has no such samples: its error and force metrics are
        None (not NaN), and ``samples_after_settle`` is 0. ``force_limited_samples`` counts the
        samples (whole run) on which the model's actuator limits clamped the command.
        """
        settle = self.settings.get("settle_time_s", 2.0) if settle_time_s is None else settle_time_s
        run = self.running
        keep = self.t >= settle
        rms = lambda a: float(np.sqrt(np.mean(a**2))) if a.size else None  # noqa: E731
        peak = lambda a: float(np.max(np.abs(a))) if a.size else None  # noqa: E731
        out = []
        for i, name in enumerate(self.unit_names):
            if run is not None and settle == run.settle_time_s[0]:
                stats = run.unit(i)
            else:
                e, f = self.error[keep, i], self.series["force"][keep, i]
                stats = {
                    "samples_after_settle": int(keep.sum()),
                    "rms_error_rad": rms(e),
                    "max_abs_error_rad": peak(e),
                    "rms_force_n": rms(f),
                    "max_abs_force_n": peak(f),
                }
            us = (
                float(self.controller_seconds[i]) / self.n_simulated * 1e6
                if self.controller_seconds is not None and self.n_simulated
                else None
            )
            out.append(
                metrics.row(
                    name, settle, stats, us, None if run is None else int(run.limited[0, i])
                )
            )
        return out


def jsonable(obj):
    """``obj`` with numpy scalars/arrays and other values turned into JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def save_npz(result, path):
    arrays = {"t": result.t}
    single = len(result.unit_names) == 1
    for name, arr in result.series.items():
        arrays[name] = arr[:, 0] if single else arr
    arrays["error"] = arrays["theta_ref"] - arrays["theta"]
    for unit, sig in zip(result.unit_names, result.signals, strict=False):
        for name, arr in sig.items():
            arrays[f"{unit}.{name}"] = arr
            if single:
                arrays.setdefault(name, arr)
    arrays["unit_names"] = np.array(result.unit_names)
    arrays["settings_json"] = np.array(json.dumps(jsonable(result.settings)))
    arrays["status"] = np.array(result.status)
    arrays["metrics_json"] = np.array(json.dumps(jsonable(result.metrics())))
    try:
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    except OSError as exc:
        raise ParameterError(f"cannot write {path}: {exc.strerror}") from None
    return path


def load_npz(path):
    """Read an npz written by ``save_npz`` into a dict (settings decoded)."""
    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    out["settings"] = json.loads(str(out.pop("settings_json")))
    out["metrics"] = json.loads(str(out.pop("metrics_json")))
    out["status"] = str(out["status"])
    return out
