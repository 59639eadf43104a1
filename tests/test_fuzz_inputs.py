"""Generated command-line inputs: sweep files, ``fit`` arguments and ``reproduce`` options.

Every generated input either is accepted (and stops where the expensive work would begin:
the sweep's plan is complete, the fit reaches its sizing, the study would start), or it is
refused the project's way: ``cli.main`` returns 2 with ONE line on stderr, and nothing is
written (the working directory holds the same files afterwards). Any traceback fails.

Hypothesis profiles (tests/conftest.py): ``ci`` (derandomized, the same inputs every run) and
``explore`` (a fresh search); ``PNEUSEAL_FUZZ_SCALE=N`` runs N times the examples.
"""

import json
import math
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from pneuseal_mj import cli, fit, studies
from pneuseal_mj.errors import PneusealError
from pneuseal_mj.model import model_path
from pneuseal_mj.sweep import spec as sweep_plan

SCALE = int(os.environ.get("PNEUSEAL_FUZZ_SCALE", "1"))
MAX = sweep_plan.MAX_RUNS


class Reached(Exception):
    """Raised where a valid input's expensive work would begin."""


def call(argv, capsys):
    """(exit status, stderr) of ``pneuseal ARGV`` in this process."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        code = exc.code
    return code, capsys.readouterr().err


def files_under(d):
    return sorted(str(p.relative_to(d)) for p in Path(d).rglob("*"))


def assert_refused(code, err, d, before):
    if currently_in_test_context():  # counted in --hypothesis-show-statistics
        event("refused")
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("pneuseal: error: "), err
    assert files_under(d) == before, "a refused input wrote something"


# --- sweep files --------------------------------------------------------------------------

SETTINGS = sorted(sweep_plan.simulate_options())
PARAMETERS = [
    "sea.air_mass_front_kg",
    "sea.area_front_m2",
    "sea.piston_coulomb_n",
    "sea.temperature_k",
    "sea.piston_mass_kg",
    "sea.mgh_nm",
    "sea.bogus_field",
    "elbow.area_front_m2",
]
SECTIONS = ["base", "grid", "perturb", "options"]
PERTURB_KEYS = ["samples", "seed", "relative", "distribution"]

texts = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
keys = st.one_of(
    st.sampled_from(SETTINGS + PARAMETERS + PERTURB_KEYS + ["tde", "eso", "tde-lpf"]), texts
)
floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 0.5, 1.0, 250.0, 1e300, 3.6e-4]),
)
ints = st.one_of(
    st.integers(-3, 5), st.integers(-(2**63), 2**63 - 1), st.sampled_from([10**6, 10**9])
)
scalars = st.one_of(
    st.booleans(),
    ints,
    floats,
    texts,
    st.sampled_from(
        [
            "tde",
            "eso",
            "uniform",
            "normal",
            "cosine:0.5:3.14",
            "constant:0.2",
            "lag-compensated",
            "sea:beta_bar=300",
            "nope.xml",
        ]
    ),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=3)),
    max_leaves=8,
)


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return (
        "{"
        + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(x)}" for k, x in v.items())
        + "}"
    )


def toml_document(doc):
    return (
        "\n".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(v)}" for k, v in doc.items())
        + "\n"
    )


@st.composite
def near_valid_spec(draw):
    """A spec built from the real sections and keys, with values of any type: mostly reaches
    deep into the checks (one bad value among good ones)."""
    doc = {}
    if draw(st.booleans()):
        doc["base"] = draw(
            st.dictionaries(st.sampled_from(SETTINGS + PARAMETERS), values, max_size=4)
        )
    if draw(st.booleans()):
        axis_values = st.one_of(
            st.lists(scalars, min_size=0, max_size=4),
            scalars,
            st.lists(st.sampled_from([0.05, 0.0667, 250.0]), min_size=1, max_size=3),
        )
        doc["grid"] = draw(
            st.dictionaries(st.sampled_from(SETTINGS + PARAMETERS), axis_values, max_size=3)
        )
    if draw(st.booleans()):
        perturbation = st.one_of(
            values,
            st.fixed_dictionaries(
                {"relative": floats},
                optional={
                    "distribution": st.sampled_from(["uniform", "normal", "lognormal"]),
                    "bogus": scalars,
                },
            ),
        )
        section = draw(st.dictionaries(st.sampled_from(PARAMETERS), perturbation, max_size=3))
        section.update(
            draw(
                st.fixed_dictionaries(
                    {},
                    optional={
                        "samples": st.one_of(ints, scalars),
                        "seed": st.one_of(ints, scalars),
                    },
                )
            )
        )
        doc["perturb"] = section
    if draw(st.booleans()):
        doc["options"] = draw(
            st.dictionaries(
                st.sampled_from(["tde", "eso", "tde-lpf", "nope"]),
                st.one_of(st.dictionaries(st.sampled_from(SETTINGS), values, max_size=2), scalars),
                max_size=2,
            )
        )
    if draw(st.integers(0, 9)) == 0:
        doc[draw(keys)] = draw(values)
    return toml_document(doc)


@st.composite
def huge_spec(draw):
    """Products and lists beyond any sweep's size: refused before the grid or the draws are
    built (a valid 2000-point grid plans every point: seconds, so not generated here)."""
    if draw(st.booleans()):  # long lists whose product is too large
        n_axes, length = draw(st.integers(2, 3)), draw(st.integers(1001, 1500))
        samples = 1
    else:  # a short grid with far too many samples
        n_axes, length = 1, 2
        samples = draw(st.sampled_from([MAX // 2 + 1, 10**7, 10**12, 2**63 - 1]))
    grid = {
        a: [0.05 + 1e-5 * i for i in range(length)] for a in ["beta_bar", "tau_c", "gamma"][:n_axes]
    }
    return toml_document(
        {"grid": grid, "perturb": {"samples": samples, "sea.air_mass_front_kg": {"relative": 0.1}}}
    )


@st.composite
def raw_spec(draw):
    """Text that is not (or barely) TOML: duplicate keys, unicode, nested tables, garbage."""
    base = draw(near_valid_spec())
    kind = draw(st.sampled_from(["duplicate", "garbage", "nested", "bytes"]))
    if kind == "duplicate":
        return base + "[base]\nduration = 1.0\n[base]\nduration = 2.0\n"
    if kind == "nested":
        return "[base]\n[base.inner]\nx = 1\n[grid.beta_bar]\ny = [1]\n[[perturb]]\nsamples = 2\n"
    if kind == "bytes":
        return draw(st.binary(max_size=40)).decode("latin-1")
    return (
        draw(st.text(max_size=60).filter(lambda t: "\x00" not in t))
        if draw(st.booleans())
        else base[::-1]
    )


def check_sweep_text(text, capsys, raw=None):
    with tempfile.TemporaryDirectory() as d:
        spec = Path(d) / "spec.toml"
        if raw is not None:
            spec.write_bytes(raw)
        else:
            spec.write_text(text, encoding="utf-8", errors="surrogatepass")
        before = files_under(d)
        try:
            p = sweep_plan.plan(spec)
        except PneusealError:
            # the same input through the command line: one line, exit 2, nothing written
            code, err = call(["sweep", spec, "--out", Path(d) / "out", "--no-figures"], capsys)
            assert_refused(code, err, d, before)
            return "refused"
        assert 1 <= p.n_runs <= sweep_plan.MAX_RUNS
        event("valid plan")
        return "valid"


@settings(max_examples=120 * SCALE)
@given(text=near_valid_spec())
def test_generated_sweep_files(text, capsys):
    check_sweep_text(text, capsys)


@settings(max_examples=6 * SCALE)
@given(text=huge_spec())
def test_huge_sweep_files_are_refused_before_anything_is_built(text, capsys):
    assert check_sweep_text(text, capsys) == "refused"


@settings(max_examples=40 * SCALE)
@given(text=raw_spec())
def test_sweep_files_that_are_not_toml(text, capsys):
    check_sweep_text(text, capsys)


def test_a_sweep_file_that_is_not_utf8(capsys):
    assert check_sweep_text(None, capsys, raw=b"[base]\nduration = \xff\xfe\n") == "refused"


def test_the_run_limit_is_a_one_line_error(tmp_path, capsys):
    spec = tmp_path / "big.toml"
    spec.write_text(
        toml_document(
            {
                "grid": {"beta_bar": [250.0, 300.0]},
                "perturb": {
                    "samples": sweep_plan.MAX_RUNS,
                    "sea.air_mass_front_kg": {"relative": 0.1},
                },
            }
        )
    )
    code, err = call(["sweep", spec, "--out", tmp_path / "out"], capsys)
    assert (
        code == 2 and f"{2 * sweep_plan.MAX_RUNS} runs" in err and not (tmp_path / "out").exists()
    )


# --- fit ----------------------------------------------------------------------------------

ARM = """<mujoco model="arm"><compiler angle="radian"/><worldbody><body name="upper" pos="0 0 1">
<joint name="shoulder" type="hinge" axis="0 1 0" damping="5"/>
<inertial pos="0 0 -0.15" mass="2.0" diaginertia="0.02 0.02 0.004"/>
<body name="fore" pos="0 0 -0.3">\
<joint name="elbow" type="hinge" axis="0 1 0" range="0 1.2" damping="0.1"/>
<inertial pos="0 0 -0.15" mass="1.5" diaginertia="0.012 0.012 0.002"/></body></body>
<body name="slider" pos="1 0 1"><joint name="rail" type="slide" axis="1 0 0"/>
<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/></body></worldbody></mujoco>"""

numbers_as_text = st.one_of(
    floats.map(repr), st.sampled_from(["nan", "inf", "-1", "0", "abc", "", "1e999"]), texts
)


@st.composite
def fit_argv(draw):
    if draw(st.booleans()):  # a valid fit with one option drawn at random: reaches deeper checks
        argv = ["fit", "arm", "--joint", "elbow", "--name", "u", "-o", "out.xml"]
        option = draw(
            st.sampled_from(
                [
                    "--range",
                    "--reference",
                    "--check-duration",
                    "--volume-floor",
                    "--torque-margin",
                    "--gain-margin",
                    "--min-decay-rate",
                ]
            )
        )
        if option == "--range":
            return argv + [
                option,
                draw(st.sampled_from(["0.1", "0", "1.2"])),
                draw(numbers_as_text),
            ]
        if option == "--reference":
            return argv + [
                option,
                draw(
                    st.one_of(
                        st.sampled_from(
                            [
                                "cosine:0.3:3.14:0.5",
                                "constant:0.2",
                                "cosine:1:3.14159",
                                "cosine:nan:1",
                            ]
                        ),
                        texts,
                    )
                ),
            ]
        return argv + [option, draw(numbers_as_text)]
    model = draw(st.sampled_from(["arm", "bundled", "missing", "dir", "text", "unicode"]))
    argv = ["fit", model]
    if draw(st.integers(0, 9)):
        argv += [
            "--joint",
            draw(
                st.one_of(
                    st.sampled_from(["elbow", "shoulder", "rail", "link_hinge", "nope"]), texts
                )
            ),
        ]
    if draw(st.integers(0, 9)):
        argv += ["--name", draw(st.one_of(st.sampled_from(["u", "sea", "elbow"]), texts))]
    if draw(st.booleans()):
        argv += ["--range", draw(numbers_as_text), draw(numbers_as_text)]
    if draw(st.booleans()):
        argv += [
            "--reference",
            draw(
                st.one_of(
                    st.sampled_from(
                        [
                            "cosine:0.3:3.14:0.5",
                            "constant:0.2",
                            "cosine:1:3.14159",
                            "minimum-snap:0:1:2",
                            "nope:1",
                        ]
                    ),
                    texts,
                )
            ),
        ]
    if draw(st.integers(0, 9)):
        argv += ["-o", draw(st.sampled_from(["out.xml", "nodir/out.xml", ".", "ü/ö.xml", "out"]))]
    if draw(st.booleans()):
        argv += ["--report", draw(st.sampled_from(["rep", "nodir/rep", "."]))]
    for option in (
        "--check-duration",
        "--volume-floor",
        "--torque-margin",
        "--gain-margin",
        "--min-decay-rate",
    ):
        if draw(st.integers(0, 4)) == 0:
            argv += [option, draw(numbers_as_text)]
    return argv


def _reached(*args, **kw):
    raise Reached


@settings(max_examples=80 * SCALE)
@given(argv=fit_argv())
def test_generated_fit_arguments(argv, capsys, monkeypatch):
    monkeypatch.setattr(
        fit, "_sample_times", _reached
    )  # the sizing: where a valid fit gets expensive
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "arm.xml").write_text(ARM)
        (d / "text.xml").write_text("not xml at all ü")
        (d / "dir.xml").mkdir()
        paths = {
            "arm": d / "arm.xml",
            "bundled": model_path(),
            "missing": d / "missing.xml",
            "dir": d / "dir.xml",
            "text": d / "text.xml",
            "unicode": d / "ünï.xml",
        }
        argv = [argv[0], paths[argv[1]], *argv[2:]]
        argv = [
            str(d / a) if prev in ("-o", "--report") else a
            for prev, a in zip([None, *argv], argv, strict=False)
        ]
        before = files_under(d)
        try:
            code, err = call(argv, capsys)
        except Reached:
            event("accepted (reached the expensive part)")
            return
        assert_refused(code, err, d, before)


# --- reproduce ----------------------------------------------------------------------------

STUDY_NAMES = sorted([*studies.STUDIES, *studies.NAMED_ONLY, "all"])


@st.composite
def reproduce_argv(draw):
    argv = ["reproduce", draw(st.one_of(st.sampled_from(STUDY_NAMES), texts))]
    if draw(st.integers(0, 9)):
        argv += [
            "--outdir",
            draw(st.sampled_from(["new", "new/deeper", "afile", "afile/below", "ü", "."])),
        ]
    if draw(st.booleans()):
        argv += ["--workers", draw(st.one_of(st.integers(-5, 64).map(str), numbers_as_text))]
    if draw(st.booleans()):
        argv += ["--rrd", draw(st.sampled_from(["rrd", "afile", "afile/below", "new"]))]
    return argv


@settings(max_examples=80 * SCALE)
@given(argv=reproduce_argv())
def test_generated_reproduce_options(argv, capsys, monkeypatch):
    monkeypatch.setattr(studies, "run_study", _reached)  # a valid study would start here
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "afile").write_text("x")
        argv = [
            str(d / a) if prev in ("--outdir", "--rrd") else a
            for prev, a in zip([None, *argv], argv, strict=False)
        ]
        before = files_under(d)
        try:
            code, err = call(argv, capsys)
        except Reached:
            event("accepted (reached the expensive part)")
            return
        assert_refused(code, err, d, before)


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce", "fig4", "--outdir", "new", "--rrd", "afile"],
        ["reproduce", "fig4", "--outdir", "new", "--rrd", "afile/below"],
    ],
)
def test_a_bad_rrd_dir_creates_no_outdir(argv, tmp_path, capsys, monkeypatch):
    """Found by the generated options: the output directory was made before --rrd was checked."""
    monkeypatch.setattr(studies, "run_study", _reached)
    (tmp_path / "afile").write_text("x")
    argv = [
        str(tmp_path / a) if prev in ("--outdir", "--rrd") else a
        for prev, a in zip([None, *argv], argv, strict=False)
    ]
    code, err = call(argv, capsys)
    assert_refused(code, err, tmp_path, ["afile"])


@pytest.mark.parametrize(
    "text", ['"\\r" = false\n', '[base]\n"dur\\nation" = 1.0\n', '[grid]\n"a\\u2028b" = [1]\n']
)
def test_a_key_with_a_line_break_is_still_one_line(text, tmp_path, capsys):
    """Found by the generated sweep files: a key holding a newline split the error in two."""
    (tmp_path / "s.toml").write_text(text)
    code, err = call(["sweep", tmp_path / "s.toml", "--out", tmp_path / "out"], capsys)
    assert_refused(code, err, tmp_path, ["s.toml"])
    assert "\\" in err  # the control character is shown escaped


@pytest.mark.parametrize("duration", ["1e12", "1e5"])
def test_a_huge_fit_check_duration_is_refused_at_once(duration, tmp_path, capsys):
    """Found by the generated fit arguments: 1e12 s was a MemoryError traceback (the check's
    time grid), 1e5 s a minutes-long loop before anything was checked."""
    (tmp_path / "arm.xml").write_text(ARM)
    code, err = call(
        [
            "fit",
            tmp_path / "arm.xml",
            "--joint",
            "elbow",
            "--name",
            "u",
            "-o",
            tmp_path / "o.xml",
            "--check-duration",
            duration,
        ],
        capsys,
    )
    assert_refused(code, err, tmp_path, ["arm.xml"])
    assert "at most 600 s" in err
