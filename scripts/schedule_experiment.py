"""Would a beta_bar scheduled on the measured angle earn its place? An experiment on a fitted model.

    python scripts/schedule_experiment.py FITTED.xml FITTED.fit.csv [--reference SPEC]

Reads a single-joint fit (``pneuseal fit ... -o FITTED.xml``: the model and its report's
operating points) and compares, for TDE and TDE with learning at the fit's tau_c (and gamma):

* the constant beta_bar the fit chose, against
* beta_bar(theta) = peak x g(theta), g the linearised input gain beta along the fit's reference
  (the way up and the way down averaged, over 13 angles, divided by its largest value), peak
  the smallest meeting the fit's margins (gain margin 1.5, slowest mode >= 2 1/s) at every
  operating point of the report, with beta_bar frozen at each point's angle.

Then both run the nonlinear check (4 s on the reference from the equilibrium, RMS after 2 s).
The scheduled controllers live in this script only (registered for the run), with beta_bar
frozen at each point's angle in the linear analysis. This is the experiment that motivated the
TDE family's ``beta_bar_schedule`` and the fit's scheduled candidates (docs/FIT.md), which use
the slope term as well; it stays as a second, separate implementation to compare with.
"""

import argparse
import csv
import math
import sys
from dataclasses import replace

import numpy as np

from pneuseal_mj import controllers as ctl
from pneuseal_mj import equilibrium, runner
from pneuseal_mj.controllers.tde_learning import DEFAULT_LEARNING_GAINS, LEARNING_GAINS
from pneuseal_mj.controllers.tunables import NONNEGATIVE, POSITIVE
from pneuseal_mj.linearize import closed_loop, linearize_at
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings

GRID = None
SHAPE = None


class ScheduledTDE(ctl.TDE):
    """TDE with beta_bar x g(measured angle) (this script's schedule).

    Args:
        dt: sample period L [s]
        beta_bar: the schedule's peak [rad/s^4/N]
        tau_c: time constant of the error poles [s]
    """

    def __init__(self, dt: POSITIVE, beta_bar: POSITIVE = 250.0, tau_c: POSITIVE = 1.0 / 15.0):
        self.peak = beta_bar
        super().__init__(dt=dt, beta_bar=beta_bar, tau_c=tau_c)

    def update(self, t, y, ref):
        self.beta_bar = self.peak * float(np.interp(y.position, GRID, SHAPE))
        return super().update(t, y, ref)


class ScheduledTDELearning(ctl.TDELearning):
    """TDE with learning, beta_bar x g(measured angle) (this script's schedule).

    Args:
        dt: sample period L [s]
        beta_bar: the schedule's peak [rad/s^4/N]
        tau_c: time constant of the error poles [s]
        gamma: learning factor
        tau_l: time constant of the learning gains' poles [s]
        learning_gains: gains k1..k5 (a reading or five numbers)
    """

    def __init__(
        self,
        dt: POSITIVE,
        beta_bar: POSITIVE = 250.0,
        tau_c: POSITIVE = 1.0 / 20.0,
        gamma: NONNEGATIVE = 0.1,
        tau_l: POSITIVE = 1.0 / 20.0,
        learning_gains: LEARNING_GAINS = DEFAULT_LEARNING_GAINS,
    ):
        self.peak = beta_bar
        super().__init__(
            dt=dt,
            beta_bar=beta_bar,
            tau_c=tau_c,
            gamma=gamma,
            tau_l=tau_l,
            learning_gains=learning_gains,
        )

    def update(self, t, y, ref):
        self.beta_bar = self.peak * float(np.interp(y.position, GRID, SHAPE))
        return super().update(t, y, ref)


def schedule(rows):
    """(angles, g): beta along the reference, way up and way down averaged, over its peak."""
    ref = [r for r in rows if r["kind"] == "reference"]
    th = np.array([float(r["theta_rad"]) for r in ref])
    be = np.array([float(r["beta"]) for r in ref])
    half = len(th) // 2
    grid = np.linspace(th.min(), th.max(), 13)

    def along(a, b):
        order = np.argsort(a)
        return np.interp(grid, a[order], b[order])

    prof = 0.5 * (along(th[: half + 1], be[: half + 1]) + along(th[half:], be[half:]))
    return grid, prof / prof.max()


def main(argv=None):
    global GRID, SHAPE
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model")
    p.add_argument("csv")
    p.add_argument(
        "--reference", default=None, help="default: the fit's (the model's pneuseal:U:fit range)"
    )
    args = p.parse_args(argv)
    rows = list(csv.DictReader(open(args.csv)))
    GRID, SHAPE = schedule(rows)
    runner.register("tde-scheduled", ScheduledTDE)
    runner.register("tde-learning-scheduled", ScheduledTDELearning)
    pm = PneumaticModel.load(args.model)
    u = pm.units[0]
    fitted = dict(u.controller_defaults)
    lo, hi = float(GRID[0]), float(GRID[-1])
    ref = args.reference or f"cosine:{(hi - lo) / 2!r}:{math.pi!r}:{lo!r}"
    dt = Settings().control_period_s
    plants = []
    for r in rows:
        th = float(r["theta_rad"])
        eq = equilibrium.solve(pm, [th])
        q, c = eq.qpos.copy(), eq.ctrl.copy()
        q[u.slide_qpos] = float(r["x_m"])
        c[u.actuator] = float(r["motor_force_n"])
        plants.append((th, linearize_at(pm, q, ctrl=c)))

    def margins(make, peak, scheduled):
        rate = math.inf
        for th, plant in plants:
            c = make(peak * (float(np.interp(th, GRID, SHAPE)) if scheduled else 1.0))
            B = plant.B * 1.5
            if closed_loop(replace(plant, B=B), c, dt).spectral_radius >= 1:
                return None
            rate = min(rate, -math.log(closed_loop(plant, c, dt).spectral_radius) / dt)
        return rate if rate >= 2.0 else None

    print(f"schedule g(theta) over {lo:.3g}..{hi:.3g} rad: {np.round(SHAPE, 3).tolist()}")
    print("| controller | beta_bar | slowest mode [1/s] | RMS error [rad] |")
    print("|---|---|---|---|")
    st = Settings(duration_s=4.0, settle_time_s=2.0)
    for base, extra in (("tde", {}), ("tde-learning", {"gamma": fitted.get("gamma", 0.1)})):
        opts = {"tau_c": fitted["tau_c"], **extra}
        cls = ctl.TDE if base == "tde" else ctl.TDELearning

        def make(bb, cls=cls, opts=opts):
            return cls(dt, beta_bar=bb, **opts)

        const = next((b for b in np.geomspace(100, 1e5, 241) if margins(make, b, False)), None)
        peak = next((b for b in np.geomspace(100, 1e5, 241) if margins(make, b, True)), None)
        for name, bb, label in (
            (base, const, f"{const:.4g}"),
            (base + "-scheduled", peak, f"{peak:.4g} x g"),
        ):
            try:
                res = runner.run(
                    pm,
                    controller=name,
                    controller_options={"beta_bar": bb, **opts},
                    references=[ref],
                    settings=st,
                    initial="equilibrium",
                )
                rms = f"{res.metrics()[0]['rms_error_rad']:.3g}"
            except Exception as exc:  # noqa: BLE001  a stopped run is a result here
                rms = f"stopped: {exc}"
            print(
                f"| {name} | {label} | "
                f"{margins(make, bb, name.endswith('scheduled')):.3g} | {rms} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
