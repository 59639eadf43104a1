"""One source for the sample period and for every controller default, kind and description.

The period: no controller defaults ``dt``; the loop-building code gives it, and the loop refuses
a controller built for another period. The tunables: the CLI's controller options (their kinds,
help and defaults) are generated from the registered classes' signatures and docstrings, so the
help cannot drift from the code; the checks below read the signatures with ``inspect`` directly,
not through the generator.
"""

import argparse
import inspect
import math

import pytest

from pneuseal_mj import cli, linearize, run_options, runner
from pneuseal_mj import controllers as ctl
from pneuseal_mj.controllers.tunables import POSITIVE, Choice, format_value, tunables
from pneuseal_mj.errors import ParameterError, PneusealError
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.plants import MuJoCoPlant
from pneuseal_mj.simulation import Settings, simulate
from pneuseal_mj.trajectories import Cosine

L = Settings().control_period_s


def _help(parser):
    """{option string: help text} of the simulate parser (the text argparse prints, unwrapped)."""
    return {
        a.option_strings[0]: a.help.replace("%%", "%") for a in parser._actions if a.option_strings
    }


def _simulate_parser():
    p = argparse.ArgumentParser()
    run_options.add_simulate_arguments(p)
    return p


# --- the period ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(runner.CONTROLLERS))
def test_a_controller_built_without_its_period_is_refused_by_name(name):
    cls = runner.CONTROLLERS[name]
    assert inspect.signature(cls).parameters["dt"].default is inspect.Parameter.empty
    with pytest.raises(TypeError, match="'dt'"):
        cls()
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        cls(0.0)
    with pytest.raises(ParameterError, match="dt must be"):
        runner.make_controller(name, -1e-3)
    assert cls(2e-3).dt == 2e-3


def test_the_loop_builder_gives_every_controller_the_settings_period():
    s = Settings(control_period_s=2e-3)
    cs, _ = runner.build_loop(PneumaticModel.load(), ["eso"], settings=s)
    assert [c.dt for c in cs] == [2e-3]
    cs, _ = runner.build_loop(PneumaticModel.load())
    assert [c.dt for c in cs] == [L]


def test_simulate_and_closed_loop_refuse_a_controller_built_for_another_period(table1):
    pm = PneumaticModel.load()
    other = ctl.TDE(2 * L)
    with pytest.raises(ParameterError, match=r"TDE has dt = 0.002 s, loop period is 0.001 s"):
        simulate(MuJoCoPlant(pm), [other], [Cosine()], [table1], Settings(duration_s=0.01))
    plant = linearize.linearize(pm)
    with pytest.raises(ParameterError, match="loop period is 0.001 s"):
        linearize.closed_loop(plant, other, L)
    assert linearize.closed_loop(plant, ctl.TDE(L), L).stable


# --- defaults, kinds and help from the signatures ------------------------------------------


def _signature_defaults():
    """{keyword: {controller name: default}} straight from inspect, without controllers.tunables."""
    out = {}
    for name, cls in runner.CONTROLLERS.items():
        for p in inspect.signature(cls).parameters.values():
            if p.name != "dt":
                out.setdefault(p.name, {})[name] = p.default
    return out


def test_the_help_states_every_controllers_true_default():
    helps = _help(_simulate_parser())
    table = run_options.controller_option_table()
    assert set(table) == set(_signature_defaults())
    for keyword, defaults in _signature_defaults().items():
        text = helps[table[keyword].flag]
        (first, d0), *rest = defaults.items()
        assert f"default {format_value(d0)}" in text, (keyword, text)
        for name, d in rest:
            # a controller is named with its default exactly when that differs from the first's
            assert (f"{name} {format_value(d)}" in text) == (d != d0), (keyword, name, text)
        assert all(name in text for name in defaults), (keyword, text)


def test_the_helps_that_were_wrong_now_say_the_truth():
    helps = _help(_simulate_parser())
    assert "default 1/15; tde-learning 1/20" in helps["--tau-c"]
    assert "default 250; tde-lpf 150" in helps["--beta-bar"]
    assert "default unit-lead" in helps["--learning-gains"]  # was "normalized (default)"
    assert "default 0.1; tde-lpf 0" in helps["--gamma"]


def test_a_changed_signature_default_changes_the_help(monkeypatch):
    class SlowTDE(ctl.TDE):
        def __init__(self, dt: POSITIVE, beta_bar: POSITIVE = 400.0, tau_c: POSITIVE = 1.0 / 7.0):
            super().__init__(dt, beta_bar, tau_c)

    monkeypatch.setitem(runner.CONTROLLERS, "slow-tde", SlowTDE)
    helps = _help(_simulate_parser())
    assert "slow-tde 400" in helps["--beta-bar"] and "slow-tde 1/7" in helps["--tau-c"]
    assert "slow-tde" in [a for a in _simulate_parser()._actions if a.dest == "controller"][0].help


def test_every_tunable_has_a_kind_and_a_description():
    for name, cls in runner.CONTROLLERS.items():
        for t in tunables(cls).values():
            assert t.kind is not None and t.description, (name, t.name)
            assert t.kind.check(t.name, t.default) == t.default, (name, t.name)


def test_register_refuses_a_tunable_without_a_kind():
    from pneuseal_mj.registry import ControllerSpecError

    class Untyped(ctl.TDE):  # neither an annotation nor a default says what beta_bar is
        def __init__(self, dt: POSITIVE, beta_bar=None):
            super().__init__(dt, beta_bar)

    with pytest.raises(
        ControllerSpecError, match=r"give beta_bar a default and/or a plain annotation"
    ):
        runner.register("untyped", Untyped)
    assert "untyped" not in runner.CONTROLLERS


def test_a_plain_default_or_annotation_is_a_kind():
    """A user writes ``kp: float = 300.0`` or ``kp=300.0``: both become a checked, parsed kind."""
    from pneuseal_mj.controllers.tunables import FINITE, Flag, Integer, Text

    class Plain:
        def __init__(
            self, dt, kp: float = 300.0, kd=20.0, n: int = 3, clamp: bool = True, name: str = "pd"
        ):
            pass

        def reset(self):
            pass

        def update(self, t, y, ref):
            return 0.0

    kinds = {n: t.kind for n, t in tunables(Plain).items()}
    assert kinds == {"kp": FINITE, "kd": FINITE, "n": Integer(), "clamp": Flag(), "name": Text()}
    assert kinds["n"].parse("4") == 4 and kinds["clamp"].parse("no") is False
    with pytest.raises(ValueError, match="'x' is not an integer"):
        kinds["n"].parse("x")
    with pytest.raises(ValueError, match="must be true or false"):
        kinds["clamp"].check("clamp", 1)


def test_one_keyword_with_two_kinds_cannot_become_one_option(monkeypatch):
    class Odd(ctl.OpenLoop):
        def __init__(self, dt: POSITIVE, amplitude_n: Choice(("small", "big")) = "small"):
            super().__init__(dt, 1.0 if amplitude_n == "small" else 10.0)

    monkeypatch.setitem(runner.CONTROLLERS, "odd", Odd)
    with pytest.raises(TypeError, match="'amplitude_n': odd and open-loop give it different kinds"):
        _simulate_parser()


TEXTS = [
    "0",
    "-1",
    "1",
    "0.5",
    "250",
    "nan",
    "inf",
    "-inf",
    "1e300",
    "x",
    "",
    "3",
    "foh",
    "euler",
    "normalized",
    "1,2,3,4,5",
    "1,2,3,4",
    "1,2,nan,4,5",
]


@pytest.mark.parametrize("keyword", sorted(_signature_defaults()))
def test_the_cli_accepts_a_value_exactly_when_the_constructor_does(keyword):
    """The option's type and the constructor's check are one function: one verdict on every text."""
    option = run_options.controller_option_table()[keyword]
    parser = _simulate_parser()
    name = next(iter(option.defaults))
    for text in TEXTS:
        try:
            value = vars(parser.parse_args([option.flag, text]))[option.dest]
        except SystemExit:
            value = None
        ctor_value = option.kind.parse(text) if value is not None else _raw(text)
        try:
            runner.make_controller(name, L, {keyword: ctor_value})
            built = True
        except ParameterError:
            built = False
        assert (value is not None) == built, (keyword, text)


def _raw(text):
    """The most literal value a text gives a constructor: a number if it is one, else the text."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def test_joint_options_parse_each_value_as_its_option_does():
    names = ["sea"]
    args = argparse.Namespace(
        joint_option=[
            "sea:eso-discretization=zoh",
            "sea:learning_gains=normalized",
            "sea:euler-substeps=3",
            "sea:beta-bar=400",
        ]
    )
    assert run_options.joint_options(args, {}, names) == [
        {
            "discretization": "zoh",
            "learning_gains": "normalized",
            "euler_substeps": 3,
            "beta_bar": 400.0,
        }
    ]
    for item, reason in [
        ("sea:beta_bar=-5", "'-5' must be a finite number > 0"),
        ("sea:gamma=-0.1", "'-0.1' must be a finite number >= 0"),
        ("sea:eso-discretization=rk4", "'rk4' must be one of foh, zoh, euler"),
        ("sea:wobble=x", "'x' is not a number"),
    ]:
        with pytest.raises(PneusealError, match=reason):
            run_options.joint_options(argparse.Namespace(joint_option=[item]), {}, names)


def test_defaults_read_from_the_signature_elsewhere():
    from pneuseal_mj import fit

    tde = inspect.signature(ctl.TDE).parameters
    assert fit.FitOptions().tau_c_candidates_s[0] == tde["tau_c"].default
    assert fit.FitOptions().control_period_s == Settings().control_period_s
    eso = inspect.signature(ctl.ESO).parameters
    assert f"tau_o = {format_value(eso['tau_o'].default)} s" in cli.ESO_HINT


@pytest.mark.parametrize(
    "value, text",
    [
        (1.0 / 15.0, "1/15"),
        (1.0 / 20.0, "1/20"),
        (1 / 30, "1/30"),
        (0.1, "0.1"),
        (0.0, "0"),
        (250.0, "250"),
        (1500.0, "1500"),
        (0.0025, "1/400"),
        (0.3, "0.3"),
        ("foh", "foh"),
        (10, "10"),
    ],
)
def test_format_value(value, text):
    assert format_value(value) == text
    if isinstance(value, float):
        num, _, den = text.partition("/")
        assert (float(num) / float(den) if den else float(num)) == value


def test_settings_saved_with_results_are_the_tunables():
    assert ctl.TDE(L, beta_bar=300.0).settings() == {"beta_bar": 300.0, "tau_c": 1 / 15}
    # a constant beta_bar saves no beta_bar_schedule: its settings (and results) as before
    assert set(ctl.TDELowPass(L).settings()) == set(tunables(ctl.TDELowPass)) - {
        "beta_bar_schedule"
    } | {"learning_gains_reading"}
    table = ((0.0, 140.0), (1.0, 160.0))
    assert ctl.TDELowPass(L, beta_bar_schedule=table).settings()["beta_bar_schedule"] == table
    assert ctl.ESO(L).settings()["dt"] == L  # the ESO has always saved its period; kept
    assert math.isclose(ctl.TDELowPass(L).equivalent_beta_bar, 250.0)


def test_the_cli_reference_lists_every_generated_controller_option():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "CLI.md").read_text()
    block = text[text.index("pneuseal simulate [options]") : text.index("pneuseal reproduce")]
    missing = [
        o.flag for o in run_options.controller_option_table().values() if o.flag not in block
    ]
    assert not missing, f"docs/CLI.md's command-line block lacks {missing}"
