"""Property-based fuzzing (hypothesis): every input ends in a named error or in a finite run.

The property, for generated unit parameters, controller settings, reference specs, command
lines and mutated bundled MJCF files: either a ``PneusealError`` (on the CLI: exit 2 and one
line on stderr), or a result whose arrays are all finite and whose status says how it ended
(``completed`` or the message of the named stop). A traceback, a NaN in a result or a hang fails.
Runs are 0.01-0.05 s long so a few hundred examples stay fast; the profile is in conftest.py.
"""

import math
import os
import random
import re
import warnings
import xml.etree.ElementTree as ET

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from pneuseal_mj import cli, runner
from pneuseal_mj.errors import PneusealError, SimulationError
from pneuseal_mj.model import PneumaticModel, bundled_models, model_path
from pneuseal_mj.params import DISTURBANCE_FIELDS, FRICTION_FIELDS, GAS_FIELDS, UnitParams
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

SCALE = int(os.environ.get("PNEUSEAL_FUZZ_SCALE", "1"))  # examples per test = SCALE x its base
SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e300, -1e300, 1e-300, 5e-324]


def numbers(scale=1.0):
    """Valid-looking values around ``scale`` mixed with the values that break code."""
    near = st.floats(0.01, 100.0).map(lambda f: f * scale)
    return st.one_of(near, near.map(lambda v: -v), st.sampled_from(SPECIAL),
                     st.floats(allow_nan=True, allow_infinity=True))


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


def outcome(fn):
    """Run ``fn``; a named error is fine, a result must be finite. Returns 'error', 'stopped' or 'ran'."""
    try:
        r = fn()
    except SimulationError as exc:
        assert exc.result is not None and exc.result.status == str(exc)
        assert_finite_result(exc.result)
        event(f"stopped: {type(exc).__name__}")
        return "stopped"
    except PneusealError as exc:
        assert str(exc) and "\n" not in str(exc)
        event(f"error: {type(exc).__name__}")
        return "error"
    assert r.status == "completed"
    assert_finite_result(r)
    event("ran")
    return "ran"


SHORT = Settings(duration_s=0.02)


# --- unit parameters, written into the bundled model's <custom> section -------------------------

DEFAULTS = UnitParams()
FIELDS = GAS_FIELDS + FRICTION_FIELDS + DISTURBANCE_FIELDS


@st.composite
def unit_values(draw):
    values = {f: float(getattr(DEFAULTS, f)) for f in FIELDS}
    for f in draw(st.lists(st.sampled_from(FIELDS), max_size=4, unique=True)):
        values[f] = draw(numbers(abs(values[f]) or 1.0))
    if draw(st.booleans()):   # chambers small enough that the reference crushes them
        crush = draw(st.floats(1e-9, 3e-5))
        values["volume_front_m3"] = values["volume_back_m3"] = crush
    return values


def model_text(values):
    text = model_path().read_text()
    for group, names in (("gas", GAS_FIELDS), ("friction", FRICTION_FIELDS), ("disturbance", DISTURBANCE_FIELDS)):
        data = " ".join(repr(values[n]) for n in names)
        text, count = re.subn(rf'(<numeric name="pneuseal:sea:{group}"\s+data=")[^"]*"', rf'\g<1>{data}"', text)
        assert count == 1, group
    return text


@settings(max_examples=60 * SCALE)
@given(values=unit_values())
def test_unit_parameters(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("unit") / "m.xml"
    path.write_text(model_text(values))
    outcome(lambda: runner.run(PneumaticModel.load(path), settings=SHORT))


# --- controller settings ------------------------------------------------------------------------

@st.composite
def controller_choice(draw):
    name = draw(st.sampled_from(sorted(runner.CONTROLLERS)))
    accepted = sorted(runner.controller_parameters(name))
    keys = draw(st.lists(st.sampled_from(accepted), max_size=3, unique=True)) if accepted else []
    return name, {k: draw(numbers()) for k in keys}


@settings(max_examples=60 * SCALE)
@given(choice=controller_choice(), noise=st.booleans(), estimate=st.sampled_from(["backward", "lag-compensated"]))
def test_controller_settings(sea, choice, noise, estimate):
    name, options = choice
    s = Settings(duration_s=0.02, noise=noise, velocity_estimate=estimate)
    outcome(lambda: runner.run(sea, controller=name, controller_options=options, settings=s))


# --- reference specs ----------------------------------------------------------------------------

TOKENS = ["0", "1", "-1", "0.5", "3.14159", "nan", "inf", "-inf", "1e300", "1e-300", "1e80", "1e-80",
          "", "x", "0x10", "1_0", " 2", "1e309"]


@st.composite
def reference_spec(draw):
    kind = draw(st.sampled_from(["cosine", "constant", "minimum-snap", "minsnap", "spiral", ""]))
    parts = draw(st.lists(st.one_of(st.sampled_from(TOKENS), st.floats().map(repr)), max_size=5))
    return ":".join([kind, *parts])


@settings(max_examples=60 * SCALE)
@given(spec=reference_spec())
def test_reference_specs(sea, spec):
    from pneuseal_mj.trajectories import from_spec
    try:
        ref = from_spec(spec)
    except PneusealError:
        event("error: spec refused")
        return
    for t in (0.0, 0.013, 1.0, 1e3, 1e9):
        assert all(math.isfinite(v) for v in ref.derivatives(t)), (spec, t)
    outcome(lambda: runner.run(sea, references=ref, settings=SHORT))


# --- command lines ------------------------------------------------------------------------------

NUM = st.sampled_from(["0", "-1", "1", "0.01", "250", "nan", "inf", "1e300", "x", "", "3"])
OPTIONS = {
    "--controller": st.sampled_from(sorted(runner.CONTROLLERS) + ["pid"]),
    "--duration": st.sampled_from(["0.01", "0.03", "0.05", "0", "-1", "nan", "1e-9", "x"]),
    "--tau-c": NUM, "--beta-bar": NUM, "--force-amplitude": NUM, "--force-frequency": NUM,
    "--gamma": NUM, "--tau-l": NUM, "--lpf-cutoff": NUM, "--tau-o": NUM, "--b0": NUM,
    "--reference": reference_spec(),
    "--joint-option": st.sampled_from(["sea:beta_bar=400", "0:tau_c=0.1", "sea:beta-bar=nan", "x:y=1",
                                       "sea:gamma=2", "sea", "1:beta_bar=3", "sea:beta_bar=-5"]),
    "--seed": st.sampled_from(["0", "7", "-1", "x"]),
    "--velocity-estimate": st.sampled_from(["backward", "lag-compensated", "forward"]),
    "--record-every": st.sampled_from(["1", "3", "1000", "0", "-2", "x"]),
    "--model": st.sampled_from(["bundled", "arm2", "/no/such.xml", "/tmp", "/etc/hostname"]),
    "--out": st.sampled_from(["tmp", "/no/dir/x.npz", "/proc/x.npz"]),
    "--rrd": st.sampled_from(["tmp", "/no/dir/x.rrd"]),
    "--rerun": st.sampled_from(["connect rerun+http://127.0.0.1:1/proxy", "bogus"]),
}
FLAGS = ["--noise", "--no-friction", "--no-disturbance", "--quiet"]


@st.composite
def argv(draw):
    args = ["simulate", "--duration", "0.02"]
    for opt in draw(st.lists(st.sampled_from(sorted(OPTIONS)), max_size=5)):
        value = draw(OPTIONS[opt])
        args += [opt, *value.split(" ")] if opt == "--rerun" else [opt, value]
    return args + draw(st.lists(st.sampled_from(FLAGS), max_size=3, unique=True))


@settings(max_examples=80 * SCALE)
@given(args=argv())
def test_command_lines(tmp_path_factory, capsys, args):
    d = tmp_path_factory.mktemp("cli")
    args = [str(d / "x.npz") if a == "tmp" and p == "--out" else str(d / "x.rrd") if a == "tmp" and p == "--rrd"
            else str(model_path()) if a == "bundled" else str(model_path("arm2/arm2.xml")) if a == "arm2" else a
            for p, a in zip([None] + args[:-1], args)]
    try:
        code = cli.main(args)
    except SystemExit as exc:   # argparse
        code = exc.code
    out, err = capsys.readouterr()
    event(f"exit {code}")
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if not ln.startswith("pneuseal: warning:")]
    if code == 2:
        assert len(errors) == 1 and errors[0].startswith("pneuseal: error:"), err
        return
    assert code in (0, 1), (code, err)
    assert ("status: completed" in out) == (code == 0), out
    if code == 1:
        assert len(errors) == 1 and errors[0].startswith("pneuseal: simulation stopped:"), err
    npz = d / "x.npz"
    if npz.exists():
        z = load_npz(npz)
        for k, v in z.items():
            if isinstance(v, np.ndarray) and v.dtype.kind == "f":
                assert np.isfinite(v).all(), k


# --- mutated bundled MJCF -----------------------------------------------------------------------

BUNDLED = [p for p in bundled_models()]


def mutate(text, rng, how):
    root = ET.fromstring(text)
    elements = list(root.iter())
    with_attrs = [e for e in elements if e.attrib]
    e = rng.choice(with_attrs)
    if how == "remove":
        del e.attrib[rng.choice(sorted(e.attrib))]
    elif how == "corrupt":
        numeric = [(el, k) for el in with_attrs for k, v in el.attrib.items() if re.search(r"\d", v)]
        el, k = rng.choice(numeric)
        tokens = el.attrib[k].split()
        i = rng.randrange(len(tokens))
        tokens[i] = rng.choice(["nan", "inf", "-1", "0", "1e300", "-1e300", "1e-300", "abc", "", "1 2"])
        el.attrib[k] = " ".join(tokens)
    else:  # duplicate an element next to itself
        parent = {c: p for p in elements for c in p}
        e = rng.choice([el for el in elements if el in parent])
        parent[e].append(ET.fromstring(ET.tostring(e)))
    return ET.tostring(root, encoding="unicode")


@settings(max_examples=80 * SCALE)
@given(which=st.sampled_from(range(len(BUNDLED))), seed=st.integers(0, 2**32 - 1),
       hows=st.lists(st.sampled_from(["remove", "corrupt", "duplicate"]), min_size=1, max_size=3))
def test_mutated_bundled_models(tmp_path_factory, which, seed, hows):
    src = BUNDLED[which]
    text = src.read_text()
    rng = random.Random(seed)
    for how in hows:
        text = mutate(text, rng, how)
    path = tmp_path_factory.mktemp("mjcf") / src.name
    path.write_text(text)
    # A mutated model may be one MuJoCo itself only warns about (a singular inertia); those
    # warnings belong to this input, and any other warning is a finding.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        outcome(lambda: runner.run(PneumaticModel.load(path), settings=Settings(duration_s=0.01)))
    for w in caught:
        assert "Check model" in str(w.message), f"unexpected warning: {w.category.__name__}: {w.message}"
        event("MuJoCo model warning")
