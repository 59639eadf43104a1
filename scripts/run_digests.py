"""One sha256 per run, for showing two checkouts compute the same numbers (bit for bit).

Every registered controller (and a few options) through ``runner.run``, ``batch.run_batch``
(stacked controllers) and ``linearize.closed_loop``. The hash covers every array and the
settings saved in the npz; only the timing fields (wall time, controller us per sample) are
left out, and the checkout's own path. Run it in each checkout and diff the output:

    .venv/bin/python scripts/run_digests.py > a.txt     # in one checkout
    .venv/bin/python scripts/run_digests.py > b.txt     # in the other
    diff a.txt b.txt && echo identical
"""

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import pneuseal_mj
from pneuseal_mj import linearize, runner
from pneuseal_mj.batch import BatchJob, run_batch
from pneuseal_mj.errors import SimulationError
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.results import save_npz
from pneuseal_mj.simulation import Settings

CASES = [
    ("tde", {}),
    ("tde", {"beta_bar": 300.0}),
    ("tde-learning", {}),
    ("tde-learning", {"learning_gains": "normalized", "gamma": 0.05}),
    ("tde-lpf", {}),
    ("tde-lpf", {"gamma": 0.02}),
    ("eso", {"tau_o": 0.0025}),
    ("eso", {"tau_o": 0.0025, "discretization": "euler"}),
    ("open-loop", {}),
]
TIMING = {"wall_time_s", "controller_us_per_sample"}
# the bundled model's path names the checkout; two checkouts must hash alike
CHECKOUT = str(Path(pneuseal_mj.__file__).resolve().parents[1])


def digest(path):
    z = np.load(path, allow_pickle=True)
    h = hashlib.sha256()
    for k in sorted(z.files):
        if k in TIMING:
            continue
        a = z[k]
        h.update(k.encode())
        if k == "metrics_json":
            kept = [{m: v for m, v in d.items() if m not in TIMING} for d in json.loads(str(a))]
            h.update(json.dumps(kept, sort_keys=True).encode())
        elif a.dtype == object or a.dtype.kind in "US":
            h.update(str(a).replace(CHECKOUT, "<checkout>").encode())
        else:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def main():
    s = Settings(duration_s=3.0, noise=True, seed=3)
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, opts) in enumerate(CASES):
            try:
                r = runner.run(controller=name, controller_options=opts, settings=s)
            except SimulationError as exc:
                r = exc.result
            save_npz(r, Path(tmp) / f"{i}.npz")
            print("run", i, name, opts, r.status[:40], digest(Path(tmp) / f"{i}.npz"))
        jobs = [BatchJob(controller=n, controller_options=o, settings=s) for n, o in CASES]
        for i, out in enumerate(run_batch(PneumaticModel.load(), jobs, keep_series=True)):
            save_npz(out.result, Path(tmp) / f"batch{i}.npz")
            print("batch", i, out.status[:40], digest(Path(tmp) / f"batch{i}.npz"))
    plant = linearize.linearize(theta=0.3)
    for name, opts in CASES[:-1]:
        c = runner.make_controller(name, s.control_period_s, opts)
        print(
            "rho",
            name,
            opts,
            repr(linearize.closed_loop(plant, c, s.control_period_s).spectral_radius),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
