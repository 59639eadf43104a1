"""The compiled callback's cost: us/step of mj_step with it over bare mj_step (no callback), interleaved,
best of 7 each, on the bundled model (RK4: four callback calls per step). Prints callback_ratio."""
import time, mujoco
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.callback import PneumaticForces, compiled_callback
pm = PneumaticModel.load(); m = pm.model
compiled_callback()
N = 20000
def bare():
    d = pm.make_data(); t = time.perf_counter(); mujoco.mj_step(m, d, N); return time.perf_counter() - t
def cb():
    with PneumaticForces(pm) as f:
        d = pm.make_data(); f.prepare(d); d.ctrl[:] = 10.0
        t = time.perf_counter(); mujoco.mj_step(m, d, N); e = time.perf_counter() - t
        f.check(d); return e
b, c = [], []
for _ in range(7):
    b.append(bare()); c.append(cb())
print(f"callback_ratio {min(c)/min(b):.4f} bare_us {min(b)/N*1e6:.3f} cb_us {min(c)/N*1e6:.3f}")
