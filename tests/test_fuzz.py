"""Property-based fuzzing (hypothesis), valid and invalid inputs drawn from separate strategies.

- A **valid** input (every value inside its documented range: ``schema.PARAMETERS``, the
  controllers' tunable kinds, ``Settings.validate``, the trajectory grammar, the CLI's options)
  must simulate to completion, or end in a named physical stop (``ChamberCollapseError``,
  ``DivergenceError``) whose partial result is finite. A refusal (any other ``PneusealError``)
  fails the property: a check that refuses what the documentation allows is a defect.
- An **invalid** input (one value outside its range, the rest valid) must be refused before
  anything runs, with a one-line message naming the offending parameter.
- At least half of each valid property's examples simulate to completion: the property itself
  counts them and asserts it (an input space made of stops would test nothing).
- A hang fails: every example runs under ``time_limit`` (SIGALRM).
- Mutated bundled MJCF files are neither valid nor invalid by construction: for them the
  property is robustness only (a named error or a finite result, never a traceback or a NaN).

Profiles (tests/conftest.py): ``ci`` (the default: 200 examples per property, derandomized, the
same inputs every run) and ``explore`` (``pytest tests/test_fuzz.py --hypothesis-profile
explore``: a fresh random search on each run, 1000 examples per property; see docs/TESTING.md).
Runs are 0.01-0.04 s of simulated time so that a few hundred examples stay affordable.
"""

import contextlib
import math
import random
import re
import signal
import warnings
import xml.etree.ElementTree as ET
from collections import Counter

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from pneuseal_mj import cli, runner
from pneuseal_mj.controllers.tunables import Choice, Count, Real, ScheduleKind, tunables
from pneuseal_mj.errors import (
    ChamberCollapseError,
    DivergenceError,
    ModelError,
    ParameterError,
    PneusealError,
    SimulationError,
)
from pneuseal_mj.model import PneumaticModel, bundled_models, model_path
from pneuseal_mj.params import DISTURBANCE_FIELDS, FRICTION_FIELDS, GAS_FIELDS, UnitParams
from pneuseal_mj.results import load_npz
from pneuseal_mj.schema import BY_NAME, NONNEGATIVE_RANGE, POSITIVE_RANGE
from pneuseal_mj.simulation import Settings

# Per-example wall-time limit [s]: only a run that does not end (a hang) may reach it. Examples
# take 0.05-0.5 s, but a model with a new layout compiles the callback first, and on a loaded
# 2-core machine (7 agents) one exploration example passed 30 s once and not on its replay (a
# stall of the machine, not of the code); 120 s keeps that from failing a test.
EXAMPLE_LIMIT_S = 120.0
MIN_COMPLETED_SHARE = 0.5
PHYSICAL_STOPS = (ChamberCollapseError, DivergenceError)


class ExampleTimeout(AssertionError):
    """An example ran past ``EXAMPLE_LIMIT_S``: a hang, which fails the property."""


@contextlib.contextmanager
def time_limit(seconds=EXAMPLE_LIMIT_S):
    def expired(signum, frame):
        raise ExampleTimeout(f"example still running after {seconds} s (hang)")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def assert_finite_result(r):
    assert r.status, "a result says how it ended"
    assert len(r.t) == r.n_samples
    for k, v in r.series.items():
        assert np.isfinite(v).all(), f"NaN/inf in {k} (status {r.status!r})"
    for sig in r.signals:
        for k, v in sig.items():
            assert np.isfinite(v).all(), f"NaN/inf in signal {k}"
    for m in r.metrics():
        for k, v in m.items():
            assert not (isinstance(v, float) and not math.isfinite(v)), f"metric {k} = {v}"


def must_simulate(fn, what):
    """Run a valid input: 'ran' (completed, finite) or 'stopped' (a named physical stop, its
    partial result finite). A refusal or any other outcome raises AssertionError."""
    with time_limit():
        try:
            r = fn()
        except PHYSICAL_STOPS as exc:
            assert exc.result is not None and exc.result.status == str(exc)
            assert_finite_result(exc.result)
            event(f"stopped: {type(exc).__name__}")
            return "stopped"
        except PneusealError as exc:
            raise AssertionError(
                f"valid input refused ({type(exc).__name__}: {exc}): {what}"
            ) from exc
    assert r.status == "completed", r.status
    assert_finite_result(r)
    event("ran")
    return "ran"


def must_refuse(fn, names, what):
    """Run an invalid input: it must be refused (a ``PneusealError`` that is not a stop of a run
    already under way), in one line naming one of ``names``."""
    with time_limit():
        try:
            fn()
        except SimulationError as exc:
            raise AssertionError(f"invalid input simulated until {exc}: {what}") from exc
        except PneusealError as exc:
            msg = str(exc)
            assert msg and "\n" not in msg, msg
            assert any(n in msg for n in names), f"message does not name {names}: {msg!r} ({what})"
            event(f"refused: {type(exc).__name__}")
            return "refused"
    raise AssertionError(f"invalid input accepted: {what}")


def check_share(tally, name):
    n = sum(tally.values())
    share = tally["ran"] / n
    print(
        f"{name}: {tally['ran']}/{n} examples completed ({share:.0%}), {tally['stopped']} stopped"
    )
    assert share >= MIN_COMPLETED_SHARE, (
        f"{name}: only {share:.0%} of {n} valid examples completed ({dict(tally)})"
    )


def log_uniform(default, low=1 / 3, high=3.0):
    return st.floats(math.log(low), math.log(high)).map(lambda e: default * math.exp(e))


# --- unit parameters, written into the bundled model's <custom> section -------------------------

DEFAULTS = UnitParams()
GAS_ALL = GAS_FIELDS + ("polytropic_exponent",)
FIELDS = GAS_ALL + FRICTION_FIELDS + DISTURBANCE_FIELDS
SHORT = Settings(duration_s=0.02)
# the properties take 1-2 min together; the check that they can fail (end of file) is fast
slow = pytest.mark.slow


def valid_value(name):
    """Values inside the documented range of ``name``, within a factor 3 of the default (wider
    than any plausible unit, narrower than the overflow the gas law refuses at rest)."""
    d = float(BY_NAME[name].default)
    if name == "polytropic_exponent":
        return st.floats(1.0, 1.67)  # isothermal .. monatomic adiabatic
    if name.endswith("_phase_rad"):
        return st.floats(-2 * math.pi, 2 * math.pi)
    if name.endswith("_omega_rad_s"):
        return st.floats(-3 * d, 3 * d)
    if BY_NAME[name].range == POSITIVE_RANGE:
        return log_uniform(d)
    if BY_NAME[name].range == NONNEGATIVE_RANGE:
        return st.one_of(st.just(0.0), st.floats(0.0, 3 * d))
    return st.floats(-3 * d, 3 * d)  # disturbance amplitudes: any sign


@st.composite
def valid_unit_values(draw):
    values = {f: float(getattr(DEFAULTS, f)) for f in FIELDS}
    for f in draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=len(FIELDS), unique=True)):
        values[f] = draw(valid_value(f))
    if values["vane_inner_radius_m"] >= values["vane_outer_radius_m"]:
        values["vane_inner_radius_m"] = values["vane_outer_radius_m"] * draw(st.floats(0.1, 0.9))
    return values


def invalid_value(name):
    """Values outside the documented range of ``name``."""
    rng = BY_NAME[name].range
    bad = [math.nan, math.inf, -math.inf]
    if rng == POSITIVE_RANGE:
        return st.one_of(st.sampled_from(bad + [0.0, -0.0]), st.floats(-1e6, -1e-12))
    if rng == NONNEGATIVE_RANGE:
        return st.one_of(st.sampled_from(bad), st.floats(-1e6, -1e-12))
    return st.sampled_from(bad)


@st.composite
def invalid_unit_values(draw):
    """(values, offending field): valid values with one field out of its range."""
    values = draw(valid_unit_values())
    if draw(st.integers(0, 9)) == 0:  # the one cross-field range: r_in < r_out
        values["vane_inner_radius_m"] = values["vane_outer_radius_m"] * draw(st.floats(1.0, 3.0))
        return values, "vane_inner_radius_m"
    f = draw(st.sampled_from(FIELDS))
    values[f] = draw(invalid_value(f))
    return values, f


def model_text(values):
    text = model_path().read_text()
    for group, names in (
        ("gas", GAS_ALL),
        ("friction", FRICTION_FIELDS),
        ("disturbance", DISTURBANCE_FIELDS),
    ):
        data = " ".join(repr(values[n]) for n in names)
        text, count = re.subn(
            rf'(<numeric name="pneuseal:sea:{group}"\s+data=")[^"]*"', rf'\g<1>{data}"', text
        )
        assert count == 1, group
    return text


def valid_units_property(tmp_path, tally):
    @given(values=valid_unit_values())
    def prop(values):
        path = tmp_path / "m.xml"
        path.write_text(model_text(values))
        tally[
            must_simulate(lambda: runner.run(PneumaticModel.load(path), settings=SHORT), values)
        ] += 1

    return prop


def invalid_units_property(tmp_path, tally):
    @given(case=invalid_unit_values())
    def prop(case):
        values, field = case
        path = tmp_path / "m.xml"
        path.write_text(model_text(values))
        tally[
            must_refuse(
                lambda: runner.run(PneumaticModel.load(path), settings=SHORT),
                [field],
                f"{field} = {values[field]}",
            )
        ] += 1

    return prop


@slow
def test_valid_unit_parameters_simulate(tmp_path):
    tally = Counter()
    valid_units_property(tmp_path, tally)()
    check_share(tally, "unit parameters")


@slow
def test_invalid_unit_parameters_are_refused_by_name(tmp_path):
    invalid_units_property(tmp_path, Counter())()


# --- controller settings ------------------------------------------------------------------------


def valid_option(t):
    """Values of tunable ``t`` its kind accepts, around its default."""
    kind, d = t.kind, t.default
    if isinstance(kind, Choice) or getattr(kind, "choices", None):
        return st.sampled_from(kind.choices)
    if isinstance(kind, Count):
        return st.integers(max(kind.minimum, 1), max(kind.minimum, 1) + 3 * int(d))
    if isinstance(kind, Real):
        if d == 0:
            return st.floats(0.0, 0.2) if kind.minimum == 0 else st.floats(-1.0, 1.0)
        return log_uniform(d) if d > 0 else log_uniform(-d).map(lambda v: -v)
    if isinstance(kind, ScheduleKind):  # beta_bar_schedule: a table as text, gains near 250
        # angles >= 0: on the command line a value starting with "-" needs OPTION=VALUE
        points = st.lists(st.floats(0.0, 2.0), min_size=2, max_size=4, unique=True)
        return st.tuples(points, st.lists(log_uniform(250.0), min_size=4, max_size=4)).map(
            lambda ag: ",".join(f"{a!r}:{g!r}" for a, g in zip(sorted(ag[0]), ag[1], strict=False))
        )
    # learning_gains: a reading name (``Kind.check`` accepts five numbers too; those are tried
    # by test_tde's explicit-gain tests, and random ones are mostly unstable)
    return st.sampled_from(["normalized", "all-monic", "unit-lead"])


def invalid_option(t):
    kind = t.kind
    if isinstance(kind, Choice):
        return st.sampled_from(["bogus", "", 1.0])
    if isinstance(kind, Count):
        return st.sampled_from([kind.minimum - 1, kind.minimum - 5, 1.5, "3"])
    if isinstance(kind, Real):
        below = (
            [kind.minimum, kind.minimum - 1.0]
            if kind.strict
            else [kind.minimum - 1e-9, kind.minimum - 1.0]
        )
        return st.sampled_from(
            [math.nan, math.inf, -math.inf] + (below if math.isfinite(kind.minimum) else [])
        )
    if isinstance(kind, ScheduleKind):
        return st.sampled_from(["1:300,0:300", "0:300,1:0", "0:nan,1:300", "0:300", "bogus", ""])
    return st.sampled_from(["bogus", (1.0, 2.0), (1.0, 2.0, 3.0, 4.0, math.nan), 3.0])


@st.composite
def valid_controller(draw):
    name = draw(st.sampled_from(sorted(runner.CONTROLLERS)))
    ts = tunables(runner.CONTROLLERS[name])
    keys = draw(st.lists(st.sampled_from(sorted(ts)), unique=True)) if ts else []
    return name, {k: draw(valid_option(ts[k])) for k in keys}


@st.composite
def invalid_controller(draw):
    """(name, options, offending key)."""
    name, options = draw(valid_controller())
    ts = tunables(runner.CONTROLLERS[name])
    if not ts or draw(st.integers(0, 9)) == 0:
        key = draw(st.sampled_from(["no_such_option", "dt", "beta-bar", "Beta_bar"]))
        return name, {**options, key: 1.0}, key
    key = draw(st.sampled_from(sorted(ts)))
    return name, {**options, key: draw(invalid_option(ts[key]))}, key


def valid_controllers_property(sea, tally):
    @given(
        choice=valid_controller(),
        noise=st.booleans(),
        estimate=st.sampled_from(["backward", "lag-compensated"]),
    )
    def prop(choice, noise, estimate):
        name, options = choice
        s = Settings(duration_s=0.02, noise=noise, velocity_estimate=estimate)
        tally[
            must_simulate(
                lambda: runner.run(sea, controller=name, controller_options=options, settings=s),
                choice,
            )
        ] += 1

    return prop


@slow
def test_valid_controller_settings_simulate(sea):
    tally = Counter()
    valid_controllers_property(sea, tally)()
    check_share(tally, "controller settings")


@slow
def test_invalid_controller_settings_are_refused_by_name(sea):
    @given(case=invalid_controller())
    def prop(case):
        name, options, key = case
        must_refuse(
            lambda: runner.run(sea, controller=name, controller_options=options, settings=SHORT),
            [key],
            f"{name} {options}",
        )

    prop()


# --- run settings (Settings) --------------------------------------------------------------------

PERIODS_S = [5e-4, 1e-3, 2e-3]  # whole numbers of the bundled model's 1e-4 s physics step


@st.composite
def valid_settings(draw):
    period = draw(st.sampled_from(PERIODS_S))
    return Settings(
        duration_s=draw(st.floats(max(0.01, period), 0.04)),
        control_period_s=period,
        friction=draw(st.sampled_from([True, False, "viscous"])),
        disturbance=draw(st.booleans()),
        noise=draw(st.booleans()),
        position_noise_rad=draw(st.floats(0.0, 3 * Settings.position_noise_rad)),
        acceleration_noise_rad_s2=draw(st.floats(0.0, 3 * Settings.acceleration_noise_rad_s2)),
        velocity_estimate=draw(st.sampled_from(["backward", "lag-compensated"])),
        sensor_startup=draw(st.sampled_from(["difference", "zero"])),
        seed=draw(st.integers(0, 2**63)),
        settle_time_s=draw(st.floats(0.0, 20.0)),
        max_abs_angle_rad=draw(st.one_of(st.just(math.inf), st.floats(5.0, 1e3))),
        max_abs_force_n=draw(st.one_of(st.just(math.inf), st.floats(1e4, 1e9))),
        chunk_samples=draw(st.integers(1, 500)),
        record_every=draw(st.integers(1, 50)),
    )


# what Settings.validate calls each field in its messages
SETTING_NAMES = {
    "control_period_s": ["control period"],
    "duration_s": ["duration"],
    "velocity_estimate": ["velocity estimate"],
    "sensor_startup": ["sensor start-up"],
}
BAD_SETTINGS = {
    "control_period_s": [math.nan, math.inf, 0.0, -1e-3, 1.5e-4, "0.001"],
    "duration_s": [math.nan, math.inf, -1.0, 0.0, 1e-4],
    "position_noise_rad": [math.nan, math.inf, -1e-4],
    "acceleration_noise_rad_s2": [math.nan, -1.0],
    "settle_time_s": [math.nan, -0.1, math.inf],
    "max_abs_angle_rad": [math.nan, 0.0, -1.0],
    "max_abs_force_n": [math.nan, 0.0, -1.0],
    "friction": [1, 0.0, "yes", None],
    "seed": [-1, 1.5, "7", None],
    "velocity_estimate": ["forward", "", None],
    "sensor_startup": ["startup", None],
    "chunk_samples": [0, -1, 1.5, True],
    "record_every": [0, -2, 2.0, False],
}


@st.composite
def invalid_settings(draw):
    s = draw(valid_settings())
    field = draw(st.sampled_from(sorted(BAD_SETTINGS)))
    setattr(s, field, draw(st.sampled_from(BAD_SETTINGS[field])))
    return s, field


def valid_settings_property(sea, tally):
    @given(s=valid_settings(), controller=st.sampled_from(sorted(runner.CONTROLLERS)))
    def prop(s, controller):
        tally[must_simulate(lambda: runner.run(sea, controller=controller, settings=s), s)] += 1

    return prop


@slow
def test_valid_run_settings_simulate(sea):
    tally = Counter()
    valid_settings_property(sea, tally)()
    check_share(tally, "run settings")


@slow
def test_invalid_run_settings_are_refused_by_name(sea):
    @given(case=invalid_settings())
    def prop(case):
        s, field = case
        must_refuse(
            lambda: runner.run(sea, settings=s),
            SETTING_NAMES.get(field, [field]),
            f"{field} = {getattr(s, field)!r}",
        )

    prop()


# --- reference specs ----------------------------------------------------------------------------

SPEC_ARGS = {  # kind: [(argument, valid values)] in the order of the spec
    "cosine": [
        ("amplitude", st.floats(-1.0, 1.0)),
        ("omega", st.floats(0.0, 10.0)),
        ("offset", st.floats(-1.0, 1.0)),
    ],
    "constant": [("value", st.floats(-1.0, 1.0))],
    "minimum-snap": [
        ("start", st.floats(-1.0, 1.0)),
        ("end", st.floats(-1.0, 1.0)),
        ("duration", st.floats(0.2, 5.0)),
        ("t0", st.floats(0.0, 1.0)),
    ],
}
SPEC_ARGS["minsnap"] = SPEC_ARGS["minimum-snap"]


@st.composite
def valid_spec(draw):
    kind = draw(st.sampled_from(sorted(SPEC_ARGS)))
    n = draw(st.integers(0, len(SPEC_ARGS[kind])))
    return ":".join([kind] + [repr(draw(s)) for _, s in SPEC_ARGS[kind][:n]])


@st.composite
def invalid_spec(draw):
    """(spec, names a message may use for the offending part)."""
    kind = draw(st.sampled_from(sorted(SPEC_ARGS)))
    args = [repr(draw(s)) for _, s in SPEC_ARGS[kind]]
    how = draw(st.sampled_from(["kind", "count", "token", "overflow"]))
    if how == "kind":
        bad = draw(st.sampled_from(["", "cos", "Cosine", "spiral", "constant "]))
        return ":".join([bad] + args), [repr(bad)]
    if how == "count":
        return ":".join([kind] + args + ["0"]), [kind]
    if how == "overflow":  # each value finite, a derivative not: a w^4 > 1.8e308
        if kind == "cosine":
            return "cosine:1e300:1000", ["cosine"]
        if kind == "constant":
            return "constant:1e309", ["value"]
        return f"{kind}:0:1e306", ["minimum-snap"]  # 1471 (9!/5!) h / T^4 > 1.8e308
    i = draw(st.integers(0, len(args) - 1))
    name = SPEC_ARGS[kind][i][0]
    token = draw(
        st.sampled_from(
            ["nan", "inf", "-inf", "x", "", "1e309", "0,5", "--1"]
            + (["0", "-1"] if name == "duration" else [])
        )
    )
    args[i] = token
    return ":".join([kind] + args), [name]


@slow
def test_valid_reference_specs_simulate(sea):
    from pneuseal_mj.trajectories import from_spec

    tally = Counter()

    @given(spec=valid_spec())
    def prop(spec):
        ref = from_spec(spec)  # a refusal here is an error: the spec is valid
        for t in (0.0, 0.013, 1.0, 1e3, 1e9):
            assert all(math.isfinite(v) for v in ref.derivatives(t)), (spec, t)
        tally[must_simulate(lambda: runner.run(sea, references=ref, settings=SHORT), spec)] += 1

    prop()
    check_share(tally, "reference specs")


@slow
def test_invalid_reference_specs_are_refused_by_name():
    from pneuseal_mj.trajectories import from_spec

    @given(case=invalid_spec())
    def prop(case):
        spec, names = case
        must_refuse(lambda: from_spec(spec), names, spec)

    prop()


# --- command lines ------------------------------------------------------------------------------


def option_text(v):
    return repr(v) if isinstance(v, float) else str(v)


@st.composite
def valid_argv(draw):
    """(argv, which controller): a ``simulate`` command every option of which is valid."""
    name, options = draw(valid_controller())
    table = cli.controller_option_table()
    args = ["simulate", "--controller", name, "--duration", repr(draw(st.floats(0.01, 0.03)))]
    for k, v in options.items():
        args += [table[k].flag, option_text(v)]
    if draw(st.booleans()):
        args += ["--reference", draw(valid_spec())]
    if draw(st.booleans()):
        args += ["--noise", "--seed", str(draw(st.integers(0, 2**31)))]
    if draw(st.booleans()):
        args += ["--velocity-estimate", draw(st.sampled_from(["backward", "lag-compensated"]))]
    if draw(st.booleans()):
        args += ["--record-every", str(draw(st.integers(1, 40)))]
    args += ["--model", draw(st.sampled_from(["bundled", "bundled", "arm2"]))]
    args += ["--out", "tmp"] + draw(
        st.lists(st.sampled_from(["--no-friction", "--no-disturbance", "--quiet"]), unique=True)
    )
    return args


@st.composite
def invalid_argv(draw):
    """(argv, names the error line may use): a valid command with one option made invalid."""
    args = draw(valid_argv())
    name = args[2]
    table = cli.controller_option_table()
    own = [
        table[k].flag for k in tunables(runner.CONTROLLERS[name]) if isinstance(table[k].kind, Real)
    ]
    bad = {
        "--duration": ["0", "-1", "nan", "inf", "x", ""],
        "--seed": ["-1", "x", "1.5"],
        "--record-every": ["0", "-2", "x", "1.5"],
        "--velocity-estimate": ["forward"],
        "--controller": ["pid", ""],
        "--model": ["/no/such.xml"],
        "--out": ["/no/dir/x.npz"],
        "--reference": ["spiral:1", "cosine:nan", "constant:x"],
    }
    bad.update({flag: ["nan", "inf", "-inf", "x", "-1"] for flag in own})
    flag = draw(st.sampled_from(sorted(bad)))
    value = draw(st.sampled_from(bad[flag]))
    names = {
        "--model": ["/no/such.xml"],
        "--out": ["/no/dir"],
        "--reference": [value, repr(value.split(":")[0])],
    }.get(flag, [flag])
    if flag in args:
        args[args.index(flag) + 1] = value
    else:
        args[1:1] = [flag, value]
    return args, names


def run_cli(args, d, capsys):
    args = [
        str(d / "x.npz")
        if a == "tmp"
        else str(model_path())
        if a == "bundled"
        else str(model_path("arm2/arm2.xml"))
        if a == "arm2"
        else a
        for a in args
    ]
    with time_limit():
        try:
            code = cli.main(args)
        except SystemExit as exc:  # argparse
            code = exc.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if not ln.startswith("pneuseal: warning:")]
    return code, out, errors


@slow
def test_valid_command_lines_simulate(tmp_path, capsys):
    tally = Counter()

    @given(args=valid_argv())
    def prop(args):
        code, out, errors = run_cli(args, tmp_path, capsys)
        assert code in (0, 1), (args, code, errors)  # 2 (a refusal) fails: the command is valid
        if code == 1:
            assert len(errors) == 1 and errors[0].startswith("pneuseal: simulation stopped:"), (
                errors
            )
        else:
            assert "status: completed" in out, out
        z = load_npz(tmp_path / "x.npz")  # saved on a stop too: results computed so far are kept
        for k, v in z.items():
            if isinstance(v, np.ndarray) and v.dtype.kind == "f":
                assert np.isfinite(v).all(), k
        (tmp_path / "x.npz").unlink()
        tally["ran" if code == 0 else "stopped"] += 1
        event(f"exit {code}")

    prop()
    check_share(tally, "command lines")


@slow
def test_invalid_command_lines_exit_2_naming_the_option(tmp_path, capsys):
    @given(case=invalid_argv())
    def prop(case):
        args, names = case
        code, out, errors = run_cli(args, tmp_path, capsys)
        assert code == 2, (args, code, errors)
        assert len(errors) == 1 and errors[0].startswith("pneuseal: error:"), errors
        assert any(n in errors[0] for n in names), (names, errors[0])

    prop()


# --- mutated bundled MJCF: robustness only ------------------------------------------------------

BUNDLED = [p for p in bundled_models()]


def mutate(text, rng, how):
    root = ET.fromstring(text)
    elements = list(root.iter())
    with_attrs = [e for e in elements if e.attrib]
    e = rng.choice(with_attrs)
    if how == "remove":
        del e.attrib[rng.choice(sorted(e.attrib))]
    elif how == "corrupt":
        numeric = [
            (el, k) for el in with_attrs for k, v in el.attrib.items() if re.search(r"\d", v)
        ]
        el, k = rng.choice(numeric)
        tokens = el.attrib[k].split()
        i = rng.randrange(len(tokens))
        tokens[i] = rng.choice(
            ["nan", "inf", "-1", "0", "1e300", "-1e300", "1e-300", "abc", "", "1 2"]
        )
        el.attrib[k] = " ".join(tokens)
    else:  # duplicate an element next to itself
        parent = {c: p for p in elements for c in p}
        e = rng.choice([el for el in elements if el in parent])
        parent[e].append(ET.fromstring(ET.tostring(e)))
    return ET.tostring(root, encoding="unicode")


@slow
def test_mutated_bundled_models_end_in_a_named_error_or_a_finite_run(tmp_path):
    @given(
        which=st.sampled_from(range(len(BUNDLED))),
        seed=st.integers(0, 2**32 - 1),
        hows=st.lists(st.sampled_from(["remove", "corrupt", "duplicate"]), min_size=1, max_size=3),
    )
    def prop(which, seed, hows):
        src = BUNDLED[which]
        text = src.read_text()
        rng = random.Random(seed)
        for how in hows:
            text = mutate(text, rng, how)
        path = tmp_path / src.name
        path.write_text(text)
        # A mutated model may be one MuJoCo itself only warns about (a singular inertia); those
        # warnings belong to this input, and any other warning is a finding.
        with warnings.catch_warnings(record=True) as caught, time_limit():
            warnings.simplefilter("always")
            try:
                r = runner.run(PneumaticModel.load(path), settings=Settings(duration_s=0.01))
            except SimulationError as exc:
                assert exc.result is not None and exc.result.status == str(exc)
                assert_finite_result(exc.result)
                event(f"stopped: {type(exc).__name__}")
            except PneusealError as exc:
                assert str(exc) and "\n" not in str(exc)
                event(f"error: {type(exc).__name__}")
            else:
                assert r.status == "completed"
                assert_finite_result(r)
                event("ran")
        for w in caught:
            assert "Check model" in str(w.message), (
                f"unexpected warning: {w.category.__name__}: {w.message}"
            )

    prop()


# --- the properties fail when a check refuses what is valid -------------------------------------


def refuse_all_but_defaults_units(self, where="unit"):
    if self != UnitParams(slide_joint=self.slide_joint, hinge_joint=self.hinge_joint):
        raise ModelError(f"{where}: refused")
    return self


def refuse_all_but_defaults_settings(self):
    if self != Settings(duration_s=self.duration_s):
        raise ParameterError("refused")
    return self


@pytest.mark.parametrize("which", ["units", "controllers", "settings"])
def test_a_validate_refusing_valid_values_fails_the_properties(monkeypatch, tmp_path, sea, which):
    """``UnitParams.validate`` / ``Settings.validate`` patched to refuse every value but the
    defaults: the valid-input properties must fail (on main before these properties, all passed)."""
    monkeypatch.setattr(UnitParams, "validate", refuse_all_but_defaults_units)
    monkeypatch.setattr(Settings, "validate", refuse_all_but_defaults_settings)
    prop = {
        "units": lambda: valid_units_property(tmp_path, Counter()),
        "controllers": lambda: valid_controllers_property(sea, Counter()),
        "settings": lambda: valid_settings_property(sea, Counter()),
    }[which]()
    with pytest.raises(AssertionError, match="valid input refused"):
        settings(report_multiple_bugs=False, max_examples=50)(prop)()
