"""The compiled callback's own cost, in one run: ``callback_ratio X`` = seconds of ``mj_step`` on
the bundled model with the pneumatic callback over seconds without it (RK4: four callback calls
per step). Best of ``--repeats`` for each, interleaved, so a busy machine affects both alike.

To compare two checkouts, run each one's copy back to back; the ratio, not the us/step, is what
carries over between runs on a loaded machine.
"""

import argparse
import time

import mujoco

from pneuseal_mj.callback import PneumaticForces, compiled_callback
from pneuseal_mj.model import PneumaticModel


def bare_seconds(pm, nsteps):
    d = pm.make_data()
    t0 = time.perf_counter()
    mujoco.mj_step(pm.model, d, nsteps)
    return time.perf_counter() - t0


def callback_seconds(pm, nsteps):
    with PneumaticForces(pm) as forces:
        d = pm.make_data()
        forces.prepare(d)
        d.ctrl[:] = 10.0
        t0 = time.perf_counter()
        mujoco.mj_step(pm.model, d, nsteps)
        elapsed = time.perf_counter() - t0
        forces.check(d)
    return elapsed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    pm = PneumaticModel.load()
    compiled_callback()
    bare, cb = [], []
    for _ in range(args.repeats):
        bare.append(bare_seconds(pm, args.steps))
        cb.append(callback_seconds(pm, args.steps))
    b, c = min(bare) / args.steps * 1e6, min(cb) / args.steps * 1e6
    print(f"bare_us_per_step {b:.3f} callback_us_per_step {c:.3f}")
    print(f"callback_ratio {c / b:.4f}")


if __name__ == "__main__":
    main()
