"""The options of one run: parsing shared by ``pneuseal simulate`` and sweep files.

``add_simulate_arguments`` adds the simulate options to a parser; ``run_arguments`` turns the
parsed options into ``runner.run`` keyword arguments; ``simulate_option_table`` describes each
option (its flag and form) without parsing anything, for code that writes or checks option
values (a sweep file's settings). ``cli`` and ``sweep`` both build on this module, which
imports neither.
"""

import argparse
from typing import NamedTuple

from . import runner
from .controllers.tunables import NONNEGATIVE, POSITIVE, Count, Real, format_value, tunables
from .errors import PneusealError
from .sensors import SENSOR_STARTUPS, VELOCITY_ESTIMATES
from .simulation import Settings

# Controller keywords whose option is not the keyword with - for _ (the names the CLI had
# before its controller options were generated); every other keyword is its own option.
OPTION_NAMES = {
    "amplitude_n": "force-amplitude",
    "frequency_hz": "force-frequency",
    "lpf_cutoff_rad_s": "lpf-cutoff",
    "discretization": "eso-discretization",
}


def _argument_type(parse):
    """An argparse ``type`` from a kind's ``parse``: its ValueError becomes argparse's one line."""

    def convert(text):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


positive = _argument_type(POSITIVE.parse)
_nonnegative = _argument_type(NONNEGATIVE.parse)
_finite = _argument_type(Real().parse)
_positive_int = _argument_type(Count(1).parse)
_nonnegative_int = _argument_type(Count(0).parse)
at_least_two = _argument_type(Count(2).parse)


class ControllerOption(NamedTuple):
    """One ``simulate`` option for a controller keyword, from the registered controllers."""

    keyword: str  # the constructor argument
    dest: str  # the argparse dest (and sweep key): the option without -- and with _
    kind: object  # controllers.tunables kind: check, parse, choices, metavar
    description: str  # from the first registered class whose docstring documents it
    defaults: dict  # controller name -> default, from each one's signature

    @property
    def flag(self):
        return "--" + self.dest.replace("_", "-")

    def help(self):
        """The description, the controllers taking it and their defaults (first, then differing)."""
        (first, d0), *rest = self.defaults.items()
        others = "".join(f"; {name} {format_value(d)}" for name, d in rest if d != d0)
        text = (
            f"{self.description} ({', '.join(self.defaults)}; default {format_value(d0)}{others})"
        )
        return text.replace("%", "%%")


def controller_option_table():
    """{keyword: ControllerOption} over ``runner.CONTROLLERS``, in registration order.

    Raises TypeError if two controllers give one keyword different kinds: one option has one type.
    """
    out = {}
    for name, cls in runner.CONTROLLERS.items():
        for t in tunables(cls).values():
            o = out.get(t.name)
            if o is None:
                dest = OPTION_NAMES.get(t.name, t.name).replace("-", "_")
                out[t.name] = ControllerOption(
                    t.name, dest, t.kind, t.description, {name: t.default}
                )
                continue
            if o.kind != t.kind:
                raise TypeError(
                    f"controller option {t.name!r}: {name} and {next(iter(o.defaults))} "
                    "give it different kinds"
                )
            o.defaults[name] = t.default
    return out


def add_controller_arguments(p):
    """One option per controller keyword: kind, help and defaults from the controllers' classes."""
    for o in controller_option_table().values():
        kind = o.kind
        extra = {"choices": kind.choices} if kind.choices else {"type": _argument_type(kind.parse)}
        if kind.metavar:
            extra["metavar"] = kind.metavar
        p.add_argument(o.flag, dest=o.dest, default=None, help=o.help(), **extra)


def add_simulate_arguments(p):
    d = Settings()  # the run's defaults are Settings' own
    p.add_argument(
        "--controller",
        default=None,
        metavar="SPEC",
        help=f"controller on every unit: a name ({', '.join(runner.CONTROLLERS)}, or one an "
        "installed package offers: 'pneuseal controllers' lists them), PATH.py:CLASS or "
        "MODULE:CLASS (default: what the model recommends for each unit, else tde)",
    )
    p.add_argument(
        "--controller-option",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a tunable of the controller, typed and checked from its constructor's signature, "
        "e.g. kp=300; repeatable ('pneuseal controllers' lists each one's tunables)",
    )
    p.add_argument(
        "--duration",
        type=positive,
        default=d.duration_s,
        help=f"simulated time [s] (default {d.duration_s:g})",
    )
    p.add_argument(
        "--settle-time",
        type=_nonnegative,
        default=d.settle_time_s,
        metavar="S",
        help=f"the metrics (RMS and max error and force) cover t >= this [s] "
        f"(default {d.settle_time_s:g}); changes no sample",
    )
    p.add_argument("--model", default=None, help="MJCF file (default: bundled pneumatic_sea)")
    add_controller_arguments(p)
    p.add_argument(
        "--reference",
        action="append",
        default=None,
        metavar="SPEC",
        help="reference trajectory, e.g. cosine:0.5:3.14159 (amplitude, omega, offset), "
        "constant:0.2, minimum-snap:0:1:2; repeat once per unit",
    )
    p.add_argument(
        "--joint-option",
        action="append",
        default=None,
        metavar="UNIT:KEY=VALUE",
        help="controller setting for one unit (name or 0-based index), e.g. "
        "elbow:beta_bar=800; overrides the all-unit options; repeatable",
    )
    p.add_argument(
        "--param",
        action="append",
        default=None,
        metavar="UNIT.FIELD=VALUE",
        help="set a model parameter (absolute, SI), e.g. sea.air_mass_front_kg=4e-4; repeatable "
        "(names: UnitParams fields, piston_mass_kg, link_inertia_kgm2, mgh_nm); "
        "sea.polytropic_exponent=1.4 runs the adiabatic gas",
    )
    p.add_argument("--noise", action="store_true", help="add the paper's sensor noise")
    p.add_argument("--no-friction", action="store_true", help="turn friction off")
    p.add_argument("--no-disturbance", action="store_true", help="turn disturbances D1, D2 off")
    p.add_argument(
        "--seed",
        type=_nonnegative_int,
        default=None,
        help=f"noise seed (default {d.seed}; needs --noise)",
    )
    p.add_argument(
        "--velocity-estimate",
        choices=VELOCITY_ESTIMATES,
        default=d.velocity_estimate,
        help="backward difference of position (the paper's) or lag-compensated "
        f"(+ L/2 times the measured acceleration); default {d.velocity_estimate}",
    )
    p.add_argument(
        "--initial",
        choices=("rest", "equilibrium"),
        default="rest",
        help="start at rest (default) or at each unit's static equilibrium at its "
        "reference's initial angle, the motor already holding it",
    )
    p.add_argument(
        "--sensor-startup",
        choices=SENSOR_STARTUPS,
        default=d.sensor_startup,
        help=(
            "derivatives before their history exists: difference or zero "
            f"(default {d.sensor_startup})"
        ),
    )
    p.add_argument("--out", default=None, metavar="FILE.npz", help="save results (npz)")
    p.add_argument(
        "--record-every",
        type=_positive_int,
        default=d.record_every,
        metavar="N",
        help=f"keep every Nth sample in the results and the recording (default {d.record_every}); "
        "the metrics still use every sample",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--rrd", default=None, metavar="FILE.rrd", help="save a Rerun recording of the run"
    )
    p.add_argument(
        "--rerun",
        nargs="+",
        default=None,
        metavar="MODE",
        help="stream to a Rerun viewer: 'spawn' starts one, 'connect [URL]' uses a running one "
        "(default URL rerun+http://127.0.0.1:9876/proxy)",
    )


def controller_specs(args, pmodel):
    """The controller spec of each unit: ``--controller``, else the one the model recommends."""
    if args.controller is not None:
        try:  # a bad spec is one line, naming the option, before anything runs
            runner.resolve(args.controller)
        except PneusealError as exc:
            raise PneusealError(f"--controller: {exc}") from None
        return [args.controller] * len(pmodel.units)
    return [runner.recommended_controller(u) for u in pmodel.units]


def controller_options(args, specs=None):
    """The controller keywords given on the command line (the generated options and every
    ``--controller-option KEY=VALUE``), checked against each unit's controller."""
    specs = specs or [args.controller or "tde"]
    table = controller_option_table()
    opts = {
        o.keyword: getattr(args, o.dest)
        for o in table.values()
        if getattr(args, o.dest, None) is not None
    }
    for spec in dict.fromkeys(specs):
        accepted = runner.controller_parameters(spec)
        for key in opts:
            if key not in accepted:
                raise PneusealError(f"{table[key].flag} does not apply to --controller {spec}")
    for item in getattr(args, "controller_option", None) or ():
        key, eq, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not (eq and key):
            raise PneusealError(f"--controller-option {item!r}: expected KEY=VALUE, e.g. kp=300")
        for spec in dict.fromkeys(specs):
            kinds = {name: t.kind for name, t in tunables(runner.resolve(spec).cls).items()}
            if key not in kinds:
                raise PneusealError(
                    f"--controller-option {item!r}: {spec} has no tunable {key!r}; its tunables: "
                    f"{', '.join(kinds) or 'none'}"
                )
            try:
                parsed = kinds[key].parse(value)
            except ValueError as exc:
                raise PneusealError(f"--controller-option {item!r}: {exc}") from None
        if key in opts and opts[key] != parsed:
            raise PneusealError(
                f"--controller-option {item!r}: {key} is also given as "
                f"{table[key].flag if key in table else 'another --controller-option'}"
            )
        opts[key] = parsed
    return opts


def joint_options(args, options, names, specs=None):
    """``options`` for every unit, updated per unit by ``--joint-option UNIT:KEY=VALUE``.

    KEY is a controller keyword (beta_bar) or the matching CLI option (beta-bar); VALUE as that
    option takes it (a number for an unknown KEY, which the controller then refuses by name);
    ``names`` the model's unit names. Returns ``options`` itself when no --joint-option
    is given, else one dict per unit.
    """
    if not args.joint_option:
        return options
    per_unit = [dict(options) for _ in names]
    table = controller_option_table()
    aliases = {o.flag[2:]: o.keyword for o in table.values()}
    for item in args.joint_option:
        unit, sep, setting = item.partition(":")
        key, eq, value = setting.partition("=")
        if not (sep and eq and unit and key):
            raise PneusealError(
                f"--joint-option {item!r}: expected UNIT:KEY=VALUE, e.g. elbow:beta_bar=800"
            )
        index = names.index(unit) if unit in names else (int(unit) if unit.isdigit() else -1)
        if not 0 <= index < len(names):
            raise PneusealError(
                f"--joint-option {item!r}: no unit {unit!r}; units: {', '.join(names)}"
            )
        key = aliases.get(key, key)
        own = tunables(runner.resolve(specs[index]).cls) if specs else {}
        kind = own[key].kind if key in own else table[key].kind if key in table else None
        try:
            per_unit[index][key] = kind.parse(value) if kind is not None else float(value)
        except ValueError as exc:
            reason = str(exc) if kind is not None else f"{value!r} is not a number"
            raise PneusealError(f"--joint-option {item!r}: {reason}") from None
    return per_unit


def param_overrides(args):
    """``--param UNIT.FIELD=VALUE`` items as a dict (names checked by overrides.apply_overrides)."""
    out = {}
    for item in args.param or ():
        name, eq, value = item.partition("=")
        if not (eq and "." in name):
            raise PneusealError(
                f"--param {item!r}: expected UNIT.FIELD=VALUE, e.g. sea.air_mass_front_kg=4e-4"
            )
        try:
            out[name] = float(value)
        except ValueError:
            raise PneusealError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def run_arguments(args, pmodel):
    """The ``runner.run`` keyword arguments (besides the model) that the simulate options give."""
    refs = args.reference
    if refs is not None and len(refs) == 1:
        refs = refs[0]
    specs = controller_specs(args, pmodel)
    return dict(
        controller=args.controller,
        controller_options=joint_options(
            args, controller_options(args, specs), pmodel.unit_names, specs
        ),
        references=refs,
        settings=settings_from(args),
        overrides=param_overrides(args),
    )


def settings_from(args):
    seed = {} if args.seed is None else {"seed": args.seed}
    return Settings(
        duration_s=args.duration,
        settle_time_s=args.settle_time,
        friction=not args.no_friction,
        disturbance=not args.no_disturbance,
        noise=args.noise,
        velocity_estimate=args.velocity_estimate,
        sensor_startup=args.sensor_startup,
        record_every=getattr(args, "record_every", 1),
        **seed,
    )


class SimulateOption(NamedTuple):
    """One simulate option as a setting: its argparse dest, its long flag and its form."""

    dest: str
    flag: str
    form: str  # "switch" (present or not), "repeated" (one value per occurrence) or "value"

    def tokens(self, value):
        """The command-line tokens giving this option ``value`` (a bool for a switch, a string
        or list of strings for a repeated option, else one value; floats at full precision).
        Raises ValueError naming the expected type."""
        if self.form == "switch":
            if not isinstance(value, bool):
                raise ValueError(f"expected true or false, got {value!r}")
            return [self.flag] if value else []
        if self.form == "repeated":
            values = value if isinstance(value, list) else [value]
            if not values or not all(isinstance(v, str) for v in values):
                raise ValueError(f"expected a string or a list of strings, got {value!r}")
            return [t for v in values for t in (self.flag, v)]
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise ValueError(f"expected a number or a string, got {value!r}")
        return [self.flag, repr(value) if isinstance(value, float) else str(value)]


class _OptionRecorder:
    """Stands in for a parser: records what ``add_argument`` is asked for, adds nothing."""

    def __init__(self):
        self.options = {}

    def add_argument(self, *flags, dest=None, action=None, **_):
        flag = next(f for f in flags if f.startswith("--"))
        dest = dest or flag[2:].replace("-", "_")
        form = {"store_true": "switch", "append": "repeated"}.get(action, "value")
        self.options[dest] = SimulateOption(dest, flag, form)


def simulate_option_table():
    """{dest: SimulateOption} for every option ``add_simulate_arguments`` adds."""
    recorder = _OptionRecorder()
    add_simulate_arguments(recorder)
    return recorder.options
