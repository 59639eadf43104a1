"""Command line: ``pneuseal simulate ...`` (also ``python -m pneuseal_mj simulate``).

Bad input exits with status 2 and one line on stderr; a run that stops early (collapse,
divergence) exits with status 1 and one interrupted by Ctrl-C with status 130, after saving
what was computed. Results are saved before anything is printed, and a closed stdout (``| head``)
is ignored: the exit status stays that of the run.
"""

import argparse
import os
import sys
from pathlib import Path

from typing import NamedTuple

from controllers.tunables import NONNEGATIVE, POSITIVE, Count, Real, format_value, tunables

from . import runner
from .errors import PneusealError, SimulationError, SimulationInterrupted
from .files import check_writable
from .model import PneumaticModel
from .results import save_npz
from .sensors import SENSOR_STARTUPS, VELOCITY_ESTIMATES
from .simulation import Settings

# Controller keywords whose option is not the keyword with - for _ (the names the CLI had
# before its controller options were generated); every other keyword is its own option.
OPTION_NAMES = {"amplitude_n": "force-amplitude", "frequency_hz": "force-frequency",
                "lpf_cutoff_rad_s": "lpf-cutoff", "discretization": "eso-discretization"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"pneuseal: error: {message}\n")


def _argument_type(parse):
    """An argparse ``type`` from a kind's ``parse``: its ValueError becomes argparse's one line."""
    def convert(text):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


_positive = _argument_type(POSITIVE.parse)
_nonnegative = _argument_type(NONNEGATIVE.parse)
_finite = _argument_type(Real().parse)
_positive_int = _argument_type(Count(1).parse)
_nonnegative_int = _argument_type(Count(0).parse)


class ControllerOption(NamedTuple):
    """One ``simulate`` option for a controller keyword, from the registered controllers."""

    keyword: str        # the constructor argument
    dest: str           # the argparse dest (and sweep key): the option without -- and with _
    kind: object        # controllers.tunables kind: check, parse, choices, metavar
    description: str    # from the first registered class whose docstring documents it
    defaults: dict      # controller name -> default, from each one's signature

    @property
    def flag(self):
        return "--" + self.dest.replace("_", "-")

    def help(self):
        """The description, the controllers taking it and their defaults (first, then differing)."""
        (first, d0), *rest = self.defaults.items()
        others = "".join(f"; {name} {format_value(d)}" for name, d in rest if d != d0)
        text = f"{self.description} ({', '.join(self.defaults)}; default {format_value(d0)}{others})"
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
                out[t.name] = ControllerOption(t.name, dest, t.kind, t.description, {name: t.default})
                continue
            if o.kind != t.kind:
                raise TypeError(f"controller option {t.name!r}: {name} and {next(iter(o.defaults))} "
                                "give it different kinds")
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
    d = Settings()   # the run's defaults are Settings' own
    p.add_argument("--controller", default="tde", choices=sorted(runner.CONTROLLERS),
                   help="controller on every unit (default: tde)")
    p.add_argument("--duration", type=_positive, default=d.duration_s,
                   help=f"simulated time [s] (default {d.duration_s:g})")
    p.add_argument("--settle-time", type=_nonnegative, default=d.settle_time_s, metavar="S",
                   help=f"the metrics (RMS and max error and force) cover t >= this [s] "
                        f"(default {d.settle_time_s:g}); changes no sample")
    p.add_argument("--model", default=None, help="MJCF file (default: bundled pneumatic_sea)")
    add_controller_arguments(p)
    p.add_argument("--reference", action="append", default=None, metavar="SPEC",
                   help="reference trajectory, e.g. cosine:0.5:3.14159 (amplitude, omega, offset), "
                        "constant:0.2, minimum-snap:0:1:2; repeat once per unit")
    p.add_argument("--joint-option", action="append", default=None, metavar="UNIT:KEY=VALUE",
                   help="controller setting for one unit (name or 0-based index), e.g. "
                        "elbow:beta_bar=800; overrides the all-unit options; repeatable")
    p.add_argument("--param", action="append", default=None, metavar="UNIT.FIELD=VALUE",
                   help="set a model parameter (absolute, SI), e.g. sea.air_mass_front_kg=4e-4; repeatable "
                        "(names: UnitParams fields, piston_mass_kg, link_inertia_kgm2, mgh_nm); "
                        "sea.polytropic_exponent=1.4 runs the adiabatic gas")
    p.add_argument("--noise", action="store_true", help="add the paper's sensor noise")
    p.add_argument("--no-friction", action="store_true", help="turn friction off")
    p.add_argument("--no-disturbance", action="store_true", help="turn disturbances D1, D2 off")
    p.add_argument("--seed", type=_nonnegative_int, default=None, help=f"noise seed (default {d.seed}; needs --noise)")
    p.add_argument("--velocity-estimate", choices=VELOCITY_ESTIMATES, default=d.velocity_estimate,
                   help="backward difference of position (the paper's) or lag-compensated "
                        f"(+ L/2 times the measured acceleration); default {d.velocity_estimate}")
    p.add_argument("--initial", choices=("rest", "equilibrium"), default="rest",
                   help="start at rest (default) or at each unit's static equilibrium at its "
                        "reference's initial angle, the motor already holding it")
    p.add_argument("--sensor-startup", choices=SENSOR_STARTUPS, default=d.sensor_startup,
                   help=f"derivatives before their history exists: difference or zero (default {d.sensor_startup})")
    p.add_argument("--out", default=None, metavar="FILE.npz", help="save results (npz)")
    p.add_argument("--record-every", type=_positive_int, default=d.record_every, metavar="N",
                   help=f"keep every Nth sample in the results and the recording (default {d.record_every}); "
                        "the metrics still use every sample")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--rrd", default=None, metavar="FILE.rrd", help="save a Rerun recording of the run")
    p.add_argument("--rerun", nargs="+", default=None, metavar="MODE",
                   help="stream to a Rerun viewer: 'spawn' starts one, 'connect [URL]' uses a running one "
                        "(default URL rerun+http://127.0.0.1:9876/proxy)")


def controller_options(args):
    """The controller keywords given on the command line, checked against the controller."""
    table = controller_option_table()
    opts = {o.keyword: getattr(args, o.dest) for o in table.values() if getattr(args, o.dest, None) is not None}
    accepted = runner.controller_parameters(args.controller)
    for key in opts:
        if key not in accepted:
            raise PneusealError(f"{table[key].flag} does not apply to --controller {args.controller}")
    return opts


def joint_options(args, options, names):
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
            raise PneusealError(f"--joint-option {item!r}: expected UNIT:KEY=VALUE, e.g. elbow:beta_bar=800")
        index = names.index(unit) if unit in names else (int(unit) if unit.isdigit() else -1)
        if not 0 <= index < len(names):
            raise PneusealError(f"--joint-option {item!r}: no unit {unit!r}; units: {', '.join(names)}")
        key = aliases.get(key, key)
        try:
            per_unit[index][key] = table[key].kind.parse(value) if key in table else float(value)
        except ValueError as exc:
            reason = str(exc) if key in table else f"{value!r} is not a number"
            raise PneusealError(f"--joint-option {item!r}: {reason}") from None
    return per_unit


def param_overrides(args):
    """``--param UNIT.FIELD=VALUE`` items as a dict (names checked by batch.apply_overrides)."""
    out = {}
    for item in args.param or ():
        name, eq, value = item.partition("=")
        if not (eq and "." in name):
            raise PneusealError(f"--param {item!r}: expected UNIT.FIELD=VALUE, e.g. sea.air_mass_front_kg=4e-4")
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
    return dict(controller=args.controller,
                controller_options=joint_options(args, controller_options(args), pmodel.unit_names),
                references=refs, settings=settings_from(args), overrides=param_overrides(args))


def settings_from(args):
    seed = {} if args.seed is None else {"seed": args.seed}
    return Settings(duration_s=args.duration, settle_time_s=args.settle_time, friction=not args.no_friction,
                    disturbance=not args.no_disturbance, noise=args.noise, velocity_estimate=args.velocity_estimate,
                    sensor_startup=args.sensor_startup, record_every=getattr(args, "record_every", 1), **seed)


class Progress:
    """One self-overwriting line on stderr, for runs longer than a couple of seconds."""

    def __init__(self, enabled):
        self.enabled = enabled and sys.stderr.isatty()
        self._last = -1

    def __call__(self, k, n):
        pct = int(100 * k / max(n, 1))
        if self.enabled and pct != self._last:
            self._last = pct
            sys.stderr.write(f"\r  simulating {pct:3d}% ({k}/{n} samples)")
            if k >= n:
                sys.stderr.write("\n")
            sys.stderr.flush()


def print_summary(result, out=None):
    out = out or sys.stdout
    every = result.settings.get("record_every", 1)
    kept = f" ({result.n_samples} kept, every {every})" if every > 1 else ""
    sim_time = result.n_simulated * result.settings["control_period_s"]
    print(f"model {result.settings.get('model_name')} ({result.settings.get('model')}), "
          f"controller {', '.join(c['type'] for c in result.settings['controllers'])}, "
          f"{result.n_simulated} samples{kept}, status: {result.status}", file=out)
    stopped_at = result.n_simulated * result.settings["control_period_s"]
    for m in result.metrics():
        limited = (f", motor force limited by the model on {m['force_limited_samples']} samples"
                   if m.get("force_limited_samples") else "")
        if not m["samples_after_settle"]:
            why = ("run longer for tracking metrics" if result.status == "completed"
                   else f"the run stopped at t = {stopped_at:.4g} s, before it")
            print(f"  unit {m['unit']}: no samples after the {m['settle_time_s']:g} s settle time "
                  f"({why}){limited}", file=out)
            continue
        print(f"  unit {m['unit']}: after {m['settle_time_s']:g} s: RMS error {m['rms_error_rad']:.3e} rad, "
              f"max |error| {m['max_abs_error_rad']:.3e} rad, RMS |F_m| {m['rms_force_n']:.1f} N, "
              f"max |F_m| {m['max_abs_force_n']:.1f} N{limited}", file=out)
    rtf = sim_time / result.wall_time_s if result.wall_time_s > 0 else float("inf")
    print(f"  wall time {result.wall_time_s:.2f} s for {sim_time:.2f} s simulated "
          f"(real-time factor {rtf:.1f})", file=out)


def rerun_logger(args, pmodel=None):
    """A ``RerunLogger`` for --rrd / --rerun, or None (headless: nothing is logged).

    rerun is imported only when asked for, so plain runs do not pay its import time.
    """
    if not getattr(args, "rrd", None) and not getattr(args, "rerun", None):
        return None
    from .rerun_log import RerunLogger, parse_rerun_option

    return RerunLogger(rrd=args.rrd, model=pmodel, **parse_rerun_option(args.rerun))


def _stdout(write):
    """Run ``write()`` (printing to stdout) and flush; a reader that closed the pipe early
    (``| head -1``) is not an error: the rest of the output goes nowhere."""
    try:
        write()
        sys.stdout.flush()
    except BrokenPipeError:
        # Point the descriptor at /dev/null so the interpreter's final flush is quiet too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def _warn(message):
    print(f"pneuseal: warning: {message}", file=sys.stderr)


def _limit_warning(result):
    """One line when the model's actuator limits clamped the controller's command."""
    hit = [m for m in result.metrics() if m.get("force_limited_samples")]
    if hit:
        units = ", ".join(f"'{m['unit']}' on {m['force_limited_samples']} of {result.n_simulated} samples"
                          for m in hit)
        _warn(f"the model's actuator limits clamped the motor force of unit {units}; "
              "'force' holds the applied force, 'command' the controller's")


ESO_HINT = (f"; the paper's ESO gains (tau_o = {format_value(runner.default('eso', 'tau_o'))} s) are "
            "unstable on this plant, --tau-o 0.0025 (1/400 s) is stable (docs/REPRODUCTION.md)")


def cmd_simulate(args):
    if args.out:
        check_writable(args.out)
    if args.out and getattr(args, "rrd", None) and Path(args.out).resolve() == Path(args.rrd).resolve():
        raise PneusealError(f"--out and --rrd name the same file {args.out}")
    if args.seed is not None and not args.noise:
        _warn("--seed has no effect without --noise")
    pmodel = PneumaticModel.load(args.model)  # once, for the units, the logger and the run
    run_args = run_arguments(args, pmodel)  # bad options fail here, before a logger opens
    logger = rerun_logger(args, pmodel)  # checks --rrd before the run
    code, message = 0, None
    try:
        result = runner.run(model=pmodel, **run_args, initial=args.initial,
                            progress=Progress(not args.quiet), logger=logger)
    except SimulationInterrupted as exc:
        result, code, message = exc.result, 130, "pneuseal: interrupted"
    except SimulationError as exc:
        result, code, message = exc.result, 1, f"pneuseal: simulation stopped: {exc}"
        if args.controller == "eso" and args.tau_o is None and not args.joint_option:
            message += ESO_HINT
    # Results first: a closed stdout or a second Ctrl-C while printing must not lose them.
    if result is not None and args.out:
        save_npz(result, args.out)
        if code:
            message += f" ({result.n_samples} samples saved to {args.out})"
    if result is not None:
        _limit_warning(result)

        def report():
            print_summary(result)
            if not code and args.out:
                print(f"  saved {args.out}")
            if getattr(args, "rrd", None):
                print(f"  saved Rerun recording {args.rrd}")
        _stdout(report)
    if message:
        print(message, file=sys.stderr)
    return code


def add_fit_arguments(p):
    p.add_argument("model", help="MJCF file holding the hinges (any model that loads in MuJoCo)")
    p.add_argument("--joint", required=True, action="append",
                   help="a hinge to make pneumatic; repeat for several, all fitted together")
    p.add_argument("--name", action="append", default=None,
                   help="the unit's name, once per --joint in joint order (default: from the joint, "
                        "elbow_joint -> elbow)")
    p.add_argument("--range", nargs=2, type=float, action="append", default=None, metavar=("LO", "HI"),
                   help="operating range [rad], once per --joint in joint order (default: the joint's limits)")
    p.add_argument("--reference", action="append", default=None, metavar="SPEC",
                   help="reference to fit and check on, once per --joint in joint order "
                        "(default: cosine over the range, period 2 s)")
    p.add_argument("--controller", action="append", default=None, metavar="SPEC",
                   help="a candidate controller besides tde and tde-learning; repeatable")
    p.add_argument("-o", "--out", required=True, metavar="OUT.xml", help="fitted model to write")
    p.add_argument("--report", default=None, metavar="PREFIX",
                   help="report files PREFIX.fit.md and PREFIX.fit.csv (default: OUT without .xml)")
    from .fit import FitOptions   # noqa: PLC0415  fit's defaults are FitOptions' own
    d = FitOptions()
    p.add_argument("--check-duration", type=_positive, default=d.check_duration_s,
                   help=f"nonlinear check on the reference [s] (default {d.check_duration_s:g})")
    p.add_argument("--volume-floor", type=_positive, default=d.volume_floor,
                   help=f"smallest chamber volume allowed, fraction of its trapped volume (default {d.volume_floor:g})")
    p.add_argument("--torque-margin", type=float, default=d.torque_margin,
                   help=f"reachable torque >= (1 + margin) x demand (default {d.torque_margin:g})")
    p.add_argument("--gain-margin", type=_positive, default=d.gain_margin,
                   help=f"loop stable with the unit's input gain x this at every point (default {d.gain_margin:g})")
    p.add_argument("--min-decay-rate", type=float, default=d.min_decay_rate_1_s,
                   help=f"slowest closed-loop mode at least this fast [1/s] (default {d.min_decay_rate_1_s:g})")


def cmd_fit(args):
    from . import fit
    from pathlib import Path
    prefix = args.report or str(Path(args.out).with_suffix(""))
    for path in (args.out, f"{prefix}.fit.md", f"{prefix}.fit.csv"):
        check_writable(path)
    opts = fit.FitOptions(volume_floor=args.volume_floor, torque_margin=args.torque_margin,
                          gain_margin=args.gain_margin, min_decay_rate_1_s=args.min_decay_rate,
                          check_duration_s=args.check_duration)
    result = fit.fit_joints(args.model, args.joint, args.name, args.range, args.reference, opts,
                            args.controller)
    for path in fit.write(result, args.out, prefix):
        print(f"  wrote {path}")
    print(f"controller {result.controller} (best check of {', '.join(c.name for c in result.candidates)})")
    for r in result.joints:
        c = r.check
        print(f"unit {r.unit} on {r.joint}: size {r.size_factor:g}x Table 1, "
              f"beta_bar {r.beta_bar:g}, tau_c {r.tau_c_s:.4g} s, start {r.start} "
              f"(piston {r.piston_rest_m:.4g} m, motor {r.start_force_n:.4g} N); check: {c['status']}, "
              f"RMS error {c.get('rms_error_rad', float('nan')):.3g} rad")
    return 0


def cmd_reproduce(args):
    from .studies import main_reproduce
    for path in main_reproduce(args.study, args.outdir, workers=max(1, args.workers), rrd_dir=args.rrd):
        print(path)
    return 0


def build_parser():
    parser = _Parser(prog="pneuseal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", help="run one closed-loop (or open-loop) simulation")
    add_simulate_arguments(sim)
    sim.set_defaults(func=cmd_simulate)
    fit = sub.add_parser("fit", help="size units and choose their controller for hinges of any model")
    add_fit_arguments(fit)
    fit.set_defaults(func=cmd_fit)
    rep = sub.add_parser("reproduce", help="figures and tables of the paper's Section 4 and of the studies beyond it")
    from .studies import NAMED_ONLY, STUDIES  # noqa: PLC0415  the study list lives with the studies
    rep.add_argument("study", choices=[*STUDIES, *NAMED_ONLY, "all"])
    rep.add_argument("--outdir", required=True, help="output directory (created if missing)")
    rep.add_argument("--workers", type=int, default=2, help="parallel simulations (default 2)")
    rep.add_argument("--rrd", default=None, metavar="DIR",
                     help="also write one Rerun recording per study, DIR/<study>.rrd, with its runs overlaid")
    rep.set_defaults(func=cmd_reproduce)
    from . import sweep  # noqa: PLC0415  sweep builds on this module
    sweep.add_arguments(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except PneusealError as exc:
        print(f"pneuseal: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pneuseal: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed by its reader outside cmd_simulate's own guard
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
