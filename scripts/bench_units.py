"""Cost per simulated second of planar pneumatic chains with 1, 2, 4 and 8 units.

For each chain (built with ``pneuseal_mj.build.planar_chain``, Table 1 units, RK4 at 0.1 ms):
  * bare ``mj_step`` on the model with no passive callback installed,
  * ``mj_step`` with the units' gas coupling, friction and disturbances (``PneumaticForces``),
  * the whole sampled-data loop (``runner.run``: sensors, one open-loop controller per unit,
    recording), same number of physics steps.
Same process, same number of steps, best of ``--repeat`` runs.

    python scripts/bench_units.py [--seconds 2] [--repeat 3]
"""

import argparse
import sys
import time

import mujoco

from pneuseal_mj import build, runner
from pneuseal_mj.callback import PneumaticForces, compiled_callback
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.simulation import Settings


def chain(n):
    link = {"length_m": 0.3, "mass_kg": 1.0, "com_m": 0.15, "inertia_kgm2": 0.01}
    return PneumaticModel(
        build.planar_chain(
            {
                "name": f"chain{n}",
                "link": [dict(link, name=f"link{i}", joint=f"j{i}") for i in range(n)],
            }
        ).compile(),
        f"chain{n}",
    )


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time per measurement [s]")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    compiled_callback()  # compile once, outside the timings
    print(
        f"{'units':>5} {'nv':>3} {'bare mj_step':>14} {'+ gas callback':>16} {'ratio':>6} "
        f"{'closed loop':>13} {'ratio':>6}   [s of CPU per simulated s]"
    )
    for n in (1, 2, 4, 8):
        pm = chain(n)
        m = pm.model
        steps = int(round(args.seconds / m.opt.timestep))

        def stepped(with_gas, pm=pm, m=m, n=n, steps=steps):
            d = pm.make_data()
            pm.set_state(d, theta=[0.1] * n)
            if with_gas:
                with PneumaticForces(pm) as forces:
                    forces.prepare(d)
                    mujoco.mj_step(m, d, steps)
                    forces.check(d)
            else:
                mujoco.mj_step(m, d, steps)

        bare = best(lambda: stepped(False), args.repeat) / args.seconds
        gas = best(lambda: stepped(True), args.repeat) / args.seconds
        loop = (
            best(
                lambda pm=pm, n=n: runner.run(
                    pm,
                    controller="open-loop",
                    controller_options={"amplitude_n": 1.0},
                    settings=Settings(duration_s=args.seconds),
                    initial_theta=[0.1] * n,
                ),
                args.repeat,
            )
            / args.seconds
        )
        print(
            f"{n:>5} {m.nv:>3} {bare:>14.4f} {gas:>16.4f} {gas / bare:>6.2f} "
            f"{loop:>13.4f} {loop / bare:>6.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
