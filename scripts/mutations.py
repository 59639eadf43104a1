"""Targeted mutation testing: does the suite catch a wrong sign, term, index or order?

Each mutation is (name, file, exact original snippet, replacement, tests). One at a time, the
script writes the replacement into the file, runs the tests chosen for that mutation (fast
ones, so that the whole list stays affordable), and restores the file, whatever happens. A
mutation is "killed" when those tests fail, "survived" when they pass. A snippet that is not
found exactly once stops the script before anything is changed: a mutation that silently
applies to nothing would count as a survivor of nothing.

    nice -n 10 .venv/bin/python scripts/mutations.py            # all
    .venv/bin/python scripts/mutations.py --list                # names only
    .venv/bin/python scripts/mutations.py gas-volume-sign ...    # some, by name

Exit status 0 when every mutation is killed, 1 when one survived (or its tests errored).
Not part of CI (one pytest run per mutation: 77 s on the idle 2-core machine, 23 min once on
a loaded one); ``tests/test_mutation_list.py`` checks in CI that every snippet is found. The
list and the last result are in docs/TESTING.md.
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTEST = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"]

CALLBACK = ["tests/test_callback.py"]
GAS = ["tests/test_gas.py", "tests/test_reference_plant.py", *CALLBACK]
SENSORS = ["tests/test_sampling.py"]
# Test lists are pytest arguments: files, node ids, and options such as -m "not slow" where a
# file's slow tests (Ray clusters, studies) add minutes without checking the mutated line.

# (name, file, original, replacement, tests)
MUTATIONS = [
    # --- the gas law ---------------------------------------------------------------------
    (
        "gas-volume-sign",
        "pneuseal_mj/gas.py",
        "    V1 = V10 - A1 * x + C * theta\n    V2 = V20 + A2 * x - C * theta\n    if n == 1.0:",
        "    V1 = V10 + A1 * x + C * theta\n    V2 = V20 + A2 * x - C * theta\n    if n == 1.0:",
        GAS,
    ),
    (
        "gas-hinge-volume-sign",
        "pneuseal_mj/gas.py",
        "    V1 = V10 - A1 * x + C * theta\n    V2 = V20 + A2 * x - C * theta\n    if n == 1.0:",
        "    V1 = V10 - A1 * x + C * theta\n    V2 = V20 + A2 * x + C * theta\n    if n == 1.0:",
        GAS,
    ),
    (
        "gas-ambient-term-sign",
        "pneuseal_mj/gas.py",
        "return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2",
        "return -P1 * A1 + P2 * A2 - P_atm * (A1 - A2), C * (P1 - P2), V1, V2",
        GAS,
    ),
    (
        "gas-torque-printed-sum",
        "pneuseal_mj/gas.py",  # eq. (11) as printed
        "return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2",
        "return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 + P2), V1, V2",
        GAS,
    ),
    (
        "gas-back-area",
        "pneuseal_mj/gas.py",
        "return -P1 * A1 + P2 * A2 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2",
        "return -P1 * A1 + P2 * A1 + P_atm * (A1 - A2), C * (P1 - P2), V1, V2",
        GAS,
    ),
    (
        "gas-polytropic-exponent",
        "pneuseal_mj/gas.py",
        "    P1 = m1RT * (V10 / V1) ** (n - 1.0) / V1\n",
        "    P1 = m1RT * (V1 / V10) ** (n - 1.0) / V1\n",
        GAS,
    ),
    (
        "gas-swept-volume",
        "pneuseal_mj/gas.py",
        "return 1.5 * vane_thickness_m * (vane_outer_radius_m**2 - vane_inner_radius_m**2)",
        "return 3.0 * vane_thickness_m * (vane_outer_radius_m**2 - vane_inner_radius_m**2)",
        GAS,
    ),
    (
        "gas-stiffness-x-area",
        "pneuseal_mj/gas.py",
        "        n * gas_product(m1RT, V10, V1, n) * A1**2 / V1**2\n",
        "        n * gas_product(m1RT, V10, V1, n) * A1 / V1**2\n",
        ["tests/test_gas.py", "tests/test_linearize.py"],
    ),
    # --- friction and disturbances ---------------------------------------------------------
    (
        "friction-coulomb-sign",
        "pneuseal_mj/friction.py",
        "return -(viscous * velocity + coulomb * np.sign(velocity))",
        "return -(viscous * velocity - coulomb * np.sign(velocity))",
        CALLBACK + ["tests/test_gas.py"],
    ),
    (
        "friction-viscous-sign",
        "pneuseal_mj/friction.py",
        "return -(viscous * velocity + coulomb * np.sign(velocity))",
        "return -(-viscous * velocity + coulomb * np.sign(velocity))",
        CALLBACK + ["tests/test_gas.py"],
    ),
    (
        "disturbance-phase-sign",
        "pneuseal_mj/disturbance.py",
        "return amplitude * np.sin(omega * t + phase)",
        "return amplitude * np.sin(omega * t - phase)",
        CALLBACK,
    ),
    (
        "disturbance-cosine",
        "pneuseal_mj/disturbance.py",
        "return amplitude * np.sin(omega * t + phase)",
        "return amplitude * np.cos(omega * t + phase)",
        CALLBACK,
    ),
    # --- sensors ---------------------------------------------------------------------------
    (
        "sensor-lag-compensation-sign",
        "pneuseal_mj/sensors.py",
        "velocity = (position - self._pos) * inv + self._lead * acceleration",
        "velocity = (position - self._pos) * inv - self._lead * acceleration",
        SENSORS,
    ),
    (
        "sensor-jerk-difference",
        "pneuseal_mj/sensors.py",
        "jerk = (acceleration - self._acc) * inv",
        "jerk = (self._acc - acceleration) * inv",
        SENSORS,
    ),
    (
        "sensor-snap-difference",
        "pneuseal_mj/sensors.py",
        "snap = (jerk - self._jerk) * inv",
        "snap = jerk * inv",
        SENSORS,
    ),
    (
        "sensor-startup-swapped",
        "pneuseal_mj/sensors.py",
        'self._keep_startup = 0.0 if startup == "zero" else 1.0',
        'self._keep_startup = 1.0 if startup == "zero" else 0.0',
        SENSORS,
    ),
    # --- TDE and its learning --------------------------------------------------------------
    (
        "tde-snap-sign",
        "controllers/tde.py",
        "        return self._v - y.snap\n",
        "        return self._v + y.snap\n",
        ["tests/test_tde.py"],
    ),
    (
        "tde-no-memory",
        "controllers/tde.py",
        "command = self.previous_command + self.increment(y, ref) / self._gain",
        "command = self.increment(y, ref) / self._gain",
        ["tests/test_tde.py"],
    ),
    (
        "tde-velocity-feedback-sign",
        "controllers/tde.py",
        "c3 * (ref[1] - y.velocity)",
        "c3 * (ref[1] + y.velocity)",
        ["tests/test_tde.py"],
    ),
    (
        "learning-update-sign",
        "controllers/tde_learning.py",
        "self.eps_hat += self.gamma * self._xi",
        "self.eps_hat -= self.gamma * self._xi",
        ["tests/test_controllers.py", "tests/test_linearize.py"],
    ),
    (
        "learning-unit-lead-gains",
        "controllers/tde_learning.py",
        "return (1.0, *g[:4])  # unit-lead",
        "return (1.0, *g[1:5])  # unit-lead",
        ["tests/test_controllers.py", "tests/test_linearize.py"],
    ),
    (
        "learning-position-term-sign",
        "controllers/tde_learning.py",
        "+ k5 * (ref[0] - y.position)\n",
        "+ k5 * (ref[0] + y.position)\n",
        ["tests/test_controllers.py", "tests/test_linearize.py"],
    ),
    # --- the ESO ---------------------------------------------------------------------------
    (
        "eso-observer-gain-sign",
        "controllers/eso.py",
        "        F[:, 0] -= g\n",
        "        F[:, 0] += g\n",
        ["tests/test_eso.py"],
    ),
    (
        "eso-input-row",
        "controllers/eso.py",
        "        b[3] = self.b0\n",
        "        b[4] = self.b0\n",
        ["tests/test_eso.py"],
    ),
    (
        "eso-lumped-term-sign",
        "controllers/eso.py",
        "            ref[4]\n            - z5\n",
        "            ref[4]\n            + z5\n",
        ["tests/test_eso.py", "tests/test_linearize.py"],
    ),
    (
        "linsys-first-order-hold",
        "controllers/linsys.py",
        "    return Phi, Gu, G0 - Gr, Gr\n",
        "    return Phi, Gu, G0, Gr\n",
        ["tests/test_eso.py"],
    ),
    # --- sweep row order and the Rerun recording ---------------------------------------------
    (
        "sweep-row-order-as-text",
        "pneuseal_mj/sweep/execute.py",
        "rows.sort(key=lambda r: int(r[0]))",
        "rows.sort(key=lambda r: r[0])",
        ["tests/test_sweep_rows.py", "tests/test_sweep.py", "-m", "not slow"],
    ),
    (
        "rerun-p1-path-gets-p2",
        "pneuseal_mj/rerun/log.py",
        '    ("p1", "pneumatics/p1_front_pa",',
        '    ("p2", "pneumatics/p1_front_pa",',
        ["tests/test_rerun.py", "-m", "not slow"],
    ),
    (
        "rerun-error-sign",
        "pneuseal_mj/rerun/log.py",
        'scalars(scalars=result.series["theta_ref"][sl, i] - result.series["theta"][sl, i]),',
        'scalars(scalars=result.series["theta"][sl, i] - result.series["theta_ref"][sl, i]),',
        ["tests/test_rerun.py", "-m", "not slow"],
    ),
    (
        "rerun-piston-colour-sign",
        "pneuseal_mj/rerun/scene.py",
        "s = np.clip((np.asarray(p1_pa) - np.asarray(p2_pa)) / ambient_pa",
        "s = np.clip((np.asarray(p2_pa) - np.asarray(p1_pa)) / ambient_pa",
        ["tests/test_rerun.py", "-m", "not slow"],
    ),
    # --- the sampled-data loop (sampling.py, shared by the single run, the batch and the
    # environments) and the batch's per-simulation writes (batch.py)
    (
        "loop-hold-one-step-short",
        "pneuseal_mj/sampling.py",
        "plant.hold(command, 0 if plant.errors else self.nsub)",
        "plant.hold(command, 0 if plant.errors else self.nsub - 1)",
        SENSORS + ["tests/test_tde.py"],
    ),
    (
        "loop-reference-one-sample-late",
        "pneuseal_mj/sampling.py",
        "                values[g] = v = r.derivatives(tk)\n",
        "                values[g] = v = r.derivatives(tk + self.L)\n",
        SENSORS + ["tests/test_tde.py", "tests/test_own_controllers.py"],
    ),
    (
        "batch-force-row-of-the-first-simulation",
        "pneuseal_mj/batch.py",
        'sr["force"][k] = force[j]',
        'sr["force"][k] = force[0]',
        ["tests/test_batch.py"],
    ),
    (
        "batch-reference-of-the-first-simulation",
        "pneuseal_mj/batch.py",
        'sr["theta_ref"][k] = ref0[a]',
        'sr["theta_ref"][k] = ref0[0]',
        ["tests/test_batch.py"],
    ),
    (
        "batch-position-noise-stream",
        "pneuseal_mj/sampling.py",
        "self.pos[:m, i] = pr.normal(0.0, sp, (m, n_units))",
        "self.pos[:m, i] = ar.normal(0.0, sp, (m, n_units))",
        ["tests/test_batch.py"],
    ),
    (
        "batch-instance-controller-sees-another-simulation",
        "pneuseal_mj/sampling.py",
        "y = Measurement(*(float(a[i]) for a in self.measurements[u]))",
        "y = Measurement(*(float(a[0]) for a in self.measurements[u]))",
        ["tests/test_own_controllers.py"],
    ),
    # --- the single plant's native calls into MuJoCo (native_step.py) -----------------------
    (
        "native-hold-one-step-more",
        "pneuseal_mj/native_step.py",
        "steps(b, m, d, b.sub(n, ir.Constant(i64, 1)))",
        "steps(b, m, d, n)",
        ["tests/test_plant_hold.py"],
    ),
    (
        "native-observe-first-pick-only",
        "pneuseal_mj/native_step.py",
        "source = b.inttoptr(b.load(b.gep(picks, [j])), f64.as_pointer())",
        "source = b.inttoptr(b.load(b.gep(picks, [zero64])), f64.as_pointer())",
        ["tests/test_plant_hold.py"],
    ),
    (
        "native-no-error-handler",  # MuJoCo's default handler then ends the test process
        "pneuseal_mj/native_step.py",
        "old = b.call(set_tls, [b.bitcast(log, p8)])",
        "old = b.call(set_tls, [ir.Constant(p8, None)])",
        ["tests/test_plant_hold.py"],
    ),
]


def check_snippets(mutations):
    """SystemExit naming every mutation whose original snippet is not found exactly once."""
    bad = []
    for name, path, original, _, tests in mutations:
        text = (ROOT / path).read_text()
        n = text.count(original)
        if n != 1:
            bad.append(
                f"{name}: the snippet occurs {n} times in {path} (expected once): {original!r}"
            )
        for t in tests:
            if ".py" in t and not (ROOT / t.split("::")[0]).exists():
                bad.append(f"{name}: no test file {t}")
    if bad:
        raise SystemExit("mutations.py: stale mutations (re-target them):\n  " + "\n  ".join(bad))


def run_one(name, path, original, replacement, tests, timeout_s):
    f = ROOT / path
    saved = f.read_bytes()
    t0 = time.monotonic()
    try:
        f.write_text(saved.decode().replace(original, replacement, 1))
        try:
            proc = subprocess.run(
                PYTEST + tests, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
            )
            code, out = proc.returncode, proc.stdout
        except subprocess.TimeoutExpired:
            code, out = "timeout", ""
    finally:
        f.write_bytes(saved)
    # pytest: 0 all passed, 1 a test failed; anything else (collection error, timeout) is not a kill
    verdict = {0: "SURVIVED", 1: "killed"}.get(code, f"error ({code})")
    failed = [ln.split(" ")[1] for ln in out.splitlines() if ln.startswith(("FAILED ", "ERROR "))]
    return verdict, time.monotonic() - t0, failed[:1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="run only these mutations")
    p.add_argument("--list", action="store_true", help="list the mutations and exit")
    p.add_argument("--timeout", type=float, default=900.0, help="per mutation [s] (default 900)")
    args = p.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.names or m[0] in args.names]
    unknown = set(args.names) - {m[0] for m in MUTATIONS}
    if unknown:
        raise SystemExit(f"mutations.py: unknown mutation(s) {sorted(unknown)}")
    check_snippets(chosen)
    if args.list:
        for name, path, *_, tests in chosen:
            print(f"{name:45s} {path:30s} {' '.join(tests)}")
        return 0
    survivors = []
    for name, path, original, replacement, tests in chosen:
        verdict, wall, failed = run_one(name, path, original, replacement, tests, args.timeout)
        print(f"{verdict:10s} {name:45s} {wall:6.1f} s  {' '.join(failed)}", flush=True)
        if verdict != "killed":
            survivors.append(name)
    print(
        f"{len(chosen) - len(survivors)}/{len(chosen)} killed"
        + (f"; not killed: {', '.join(survivors)}" if survivors else "")
    )
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
