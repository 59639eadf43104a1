"""Running tracking and effort metrics, summed sample by sample so no series need be kept.

One implementation for both loops: ``simulation.simulate`` folds in a chunk of samples of one
simulation at a time (``add_block``), ``batch.run_batch`` one sample of many simulations
(``add_sample``). For a single sample the two are the same arithmetic (the sum of one row is
the row), so a batched simulation's metrics equal those of its single run up to the order of
the additions.
"""

import numpy as np


class RunningMetrics:
    """Per simulation and unit: the sum of squares and the peak of the tracking error [rad] and
    of the applied force [N] over every simulated sample at or after its settle time [s],
    whatever ``Settings.record_every`` keeps; and, over the whole run, the samples simulated
    and those on which the model's actuator limits clamped the command (``limited``, counted
    where the loop reports it)."""

    def __init__(self, n_units, settle_time_s, nsim=1):
        self.settle_time_s = np.broadcast_to(
            np.asarray(settle_time_s, dtype=np.float64), (nsim,)
        ).copy()
        self.simulated = np.zeros(nsim, dtype=np.int64)
        self.after_settle = np.zeros(nsim, dtype=np.int64)
        self.sum_e2, self.max_e, self.sum_f2, self.max_f = (
            np.zeros((nsim, n_units)) for _ in range(4)
        )
        self.limited = np.zeros((nsim, n_units), dtype=np.int64)

    def add_block(self, sim, t, error, force, limited):
        """Samples at times ``t`` (m,) [s] of simulation ``sim``: ``error``, ``force`` (m, n_units),
        ``limited`` (m, n_units) bool."""
        self.simulated[sim] += len(t)
        self.limited[sim] += limited.sum(axis=0)
        keep = t >= self.settle_time_s[sim]
        if keep.any():
            e, f = error[keep], force[keep]
            self.after_settle[sim] += int(keep.sum())
            self.sum_e2[sim] += np.sum(e * e, axis=0)
            self.sum_f2[sim] += np.sum(f * f, axis=0)
            self.max_e[sim] = np.maximum(self.max_e[sim], np.max(np.abs(e), axis=0))
            self.max_f[sim] = np.maximum(self.max_f[sim], np.max(np.abs(f), axis=0))

    def add_sample(self, ids, tk, error, force, limited=None, every=False):
        """The sample at time ``tk`` [s] of simulations ``ids`` (k,): ``error``, ``force``
        (k, n_units), both overwritten, and ``limited`` (k, n_units) bool or None (no limits).
        ``every``: ``ids`` are all the simulations, in order (whole arrays, no index copies)."""
        rows = slice(None) if every else ids
        self.simulated[rows] += 1
        if limited is not None:
            self.limited[rows] += limited
        mask = tk >= self.settle_time_s[rows]
        if every and mask.all():
            keep, e, f = rows, error, force
        else:
            keep = ids[mask]
            if not keep.size:
                return
            e, f = error[mask], force[mask]
        self.after_settle[keep] += 1
        self.sum_e2[keep] += e * e
        self.sum_f2[keep] += f * f
        np.maximum(self.max_e[keep], np.abs(e), out=e)
        self.max_e[keep] = e
        np.maximum(self.max_f[keep], np.abs(f), out=f)
        self.max_f[keep] = f

    def copy(self):
        other = RunningMetrics(self.sum_e2.shape[1], self.settle_time_s, len(self.simulated))
        other.__dict__.update({k: v.copy() for k, v in vars(self).items()})
        return other

    def unit(self, i, sim=0):
        """Unit ``i`` of simulation ``sim``: samples after the settle time and the RMS and peak
        of error and force (None when no sample is at or after the settle time)."""
        n = int(self.after_settle[sim])
        value = lambda v: float(v) if n else None  # noqa: E731
        return {
            "samples_after_settle": n,
            "rms_error_rad": value(np.sqrt(self.sum_e2[sim, i] / max(n, 1))),
            "max_abs_error_rad": value(self.max_e[sim, i]),
            "rms_force_n": value(np.sqrt(self.sum_f2[sim, i] / max(n, 1))),
            "max_abs_force_n": value(self.max_f[sim, i]),
        }


def row(unit, settle_time_s, stats, controller_us, limited):
    """One unit's ``SimulationResult.metrics()`` entry. The key order is that of the studies'
    and sweeps' CSV columns."""
    stats = dict(stats)
    return {
        "unit": unit,
        "samples_after_settle": stats.pop("samples_after_settle"),
        "settle_time_s": settle_time_s,
        **stats,
        "controller_us_per_sample": controller_us,
        "force_limited_samples": limited,
    }
