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

from . import runner
from .controllers.tunables import format_value, tunables
from .errors import PneusealError, SimulationError, SimulationInterrupted
from .files import check_writable
from .model import PneumaticModel
from .progress import SampleBar
from .results import save_npz

# The simulate options live in run_options (sweeps read them too); their names stay importable here.
from .run_options import (  # noqa: F401
    add_simulate_arguments,
    at_least_two,
    controller_option_table,
    controller_options,
    joint_options,
    positive,
    run_arguments,
    settings_from,
)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"pneuseal: error: {message}\n")


def add_video_arguments(p):
    """``--video`` and its options (simulate); rendering is imported only when asked for."""
    p.add_argument(
        "--video",
        default=None,
        metavar="FILE.mp4",
        help="also write an H.264 MP4 of the run, drawn offscreen after it (needs the video extra)",
    )
    p.add_argument(
        "--video-size",
        type=_video_size,
        default="640x480",
        metavar="WxH",
        help="video frame size in pixels, even numbers (default 640x480)",
    )
    p.add_argument(
        "--video-fps",
        type=positive,
        default=30.0,
        metavar="N",
        help="video frames per second of simulated time (default 30)",
    )
    p.add_argument(
        "--camera",
        default=None,
        metavar="NAME",
        help="camera of the video: a camera of the model's scene.xml (default its first) or 'free'",
    )


def _video_size(text):
    from .render import parse_size  # keeps mujoco out of the parser's imports

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def make_video(args, pmodel, settings):
    """A ``video.Video`` for --video (every check made now, before the run), or None."""
    if not getattr(args, "video", None):
        return None
    from .video import Video  # rendering only when asked for

    size = args.video_size if isinstance(args.video_size, tuple) else _video_size(args.video_size)
    return Video(args.video, pmodel, settings, size, args.video_fps, args.camera)


def print_summary(result, out=None):
    out = out or sys.stdout
    every = result.settings.get("record_every", 1)
    kept = f" ({result.n_samples} kept, every {every})" if every > 1 else ""
    sim_time = result.n_simulated * result.settings["control_period_s"]
    print(
        f"model {result.settings.get('model_name')} ({result.settings.get('model')}), "
        f"controller {', '.join(c['type'] for c in result.settings['controllers'])}, "
        f"{result.n_simulated} samples{kept}, status: {result.status}",
        file=out,
    )
    stopped_at = result.n_simulated * result.settings["control_period_s"]
    for m in result.metrics():
        limited = (
            f", motor force limited by the model on {m['force_limited_samples']} samples"
            if m.get("force_limited_samples")
            else ""
        )
        if not m["samples_after_settle"]:
            why = (
                "run longer for tracking metrics"
                if result.status == "completed"
                else f"the run stopped at t = {stopped_at:.4g} s, before it"
            )
            print(
                f"  unit {m['unit']}: no samples after the {m['settle_time_s']:g} s settle time "
                f"({why}){limited}",
                file=out,
            )
            continue
        print(
            f"  unit {m['unit']}: after {m['settle_time_s']:g} s: "
            f"RMS error {m['rms_error_rad']:.3e} rad, "
            f"max |error| {m['max_abs_error_rad']:.3e} rad, RMS |F_m| {m['rms_force_n']:.1f} N, "
            f"max |F_m| {m['max_abs_force_n']:.1f} N{limited}",
            file=out,
        )
    rtf = sim_time / result.wall_time_s if result.wall_time_s > 0 else float("inf")
    print(
        f"  wall time {result.wall_time_s:.2f} s for {sim_time:.2f} s simulated "
        f"(real-time factor {rtf:.1f})",
        file=out,
    )


def rerun_logger(args, pmodel=None):
    """A ``RerunLogger`` for --rrd / --rerun, or None (headless: nothing is logged).

    rerun is imported only when asked for, so plain runs do not pay its import time.
    """
    if not getattr(args, "rrd", None) and not getattr(args, "rerun", None):
        return None
    from .rerun.log import RerunLogger, parse_rerun_option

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
        units = ", ".join(
            f"'{m['unit']}' on {m['force_limited_samples']} of {result.n_simulated} samples"
            for m in hit
        )
        _warn(
            f"the model's actuator limits clamped the motor force of unit {units}; "
            "'force' holds the applied force, 'command' the controller's"
        )


ESO_HINT = (
    f"; the paper's ESO gains (tau_o = {format_value(runner.default('eso', 'tau_o'))} s) are "
    "unstable on this plant, --tau-o 0.0025 (1/400 s) is stable (docs/REPRODUCTION.md)"
)


def cmd_simulate(args):
    if args.out:
        check_writable(args.out)
    if (
        args.out
        and getattr(args, "rrd", None)
        and Path(args.out).resolve() == Path(args.rrd).resolve()
    ):
        raise PneusealError(f"--out and --rrd name the same file {args.out}")
    if args.seed is not None and not args.noise:
        _warn("--seed has no effect without --noise")
    pmodel = PneumaticModel.load(args.model)  # once, for the units, the logger and the run
    run_args = run_arguments(args, pmodel)  # bad options fail here, before a logger opens
    video = make_video(args, pmodel, run_args["settings"])  # path, ffmpeg, OpenGL, camera: now
    logger = rerun_logger(args, pmodel)  # checks --rrd before the run
    code, message = 0, None
    shown = SampleBar(sys.stderr, enabled=not args.quiet)
    try:
        result = runner.run(
            model=pmodel,
            **run_args,
            initial=args.initial,
            progress=shown,
            logger=logger,
            on_sample=video.sampler if video else None,
        )
    except SimulationInterrupted as exc:
        result, code, message = exc.result, 130, "pneuseal: interrupted"
    except SimulationError as exc:
        result, code, message = exc.result, 1, f"pneuseal: simulation stopped: {exc}"
        if (
            args.controller == "eso"
            and args.tau_o is None
            and not args.joint_option
            and not any(o.startswith("tau_o") for o in args.controller_option or ())
        ):
            message += ESO_HINT
    finally:
        shown.close()  # a stopped run's bar ends its line before the message
    # Results first: a closed stdout or a second Ctrl-C while printing must not lose them.
    if result is not None and args.out:
        save_npz(result, args.out)
        if code:
            message += f" ({result.n_samples} samples saved to {args.out})"
    frames = video.write(result) if video is not None else None  # also the frames of a stopped run
    if result is not None:
        _limit_warning(result)

        def report():
            print_summary(result)
            if not code and args.out:
                print(f"  saved {args.out}")
            if getattr(args, "rrd", None):
                print(f"  saved Rerun recording {args.rrd}")
            if frames is not None:
                print(f"  saved video {args.video} ({frames} frames)")

        _stdout(report)
    if message:
        print(message, file=sys.stderr)
    return code


def cmd_view(args):
    """The closed loop live in MuJoCo's viewer (``live.LiveRun`` on ``runner.run``): closing the
    window ends the run with exit 0 and its results saved; backspace starts it over."""
    from . import live  # the viewer (GLFW) only for this command

    if args.out:
        check_writable(args.out)
    pmodel = PneumaticModel.load(args.model)
    run_args = run_arguments(args, pmodel)
    hook = None
    window = live.Window(
        pmodel, key_callback=lambda key: hook.key(key) if hook is not None else None
    )
    code, message = 0, None
    try:
        while True:
            hook = live.LiveRun(window, run_args["settings"].control_period_s, args.speed)
            logger = rerun_logger(args, pmodel)
            try:
                result = runner.run(
                    model=pmodel, **run_args, initial=args.initial, logger=logger, on_sample=hook
                )
            except live.RestartRequested:
                continue
            except live.ViewerClosed as exc:
                result = exc.result
            except SimulationInterrupted as exc:
                result, code, message = exc.result, 130, "pneuseal: interrupted"
            except SimulationError as exc:
                result, code, message = exc.result, 1, f"pneuseal: simulation stopped: {exc}"
            break
    finally:
        window.close()
    if args.out:
        save_npz(result, args.out)

    def report():
        print_summary(result)
        if args.out:
            print(f"  saved {args.out}")
        if getattr(args, "rrd", None):
            print(f"  saved Rerun recording {args.rrd}")

    _stdout(report)
    if message:
        print(message, file=sys.stderr)
    return code


def add_fit_arguments(p):
    p.add_argument("model", help="MJCF file holding the hinges (any model that loads in MuJoCo)")
    p.add_argument(
        "--joint",
        required=True,
        action="append",
        help="a hinge to make pneumatic; repeat for several, all fitted together",
    )
    p.add_argument(
        "--name",
        action="append",
        default=None,
        help="the unit's name, once per --joint in joint order (default: from the joint, "
        "elbow_joint -> elbow)",
    )
    p.add_argument(
        "--range",
        nargs=2,
        type=float,
        action="append",
        default=None,
        metavar=("LO", "HI"),
        help="operating range [rad], once per --joint in joint order (default: the joint's limits)",
    )
    p.add_argument(
        "--reference",
        action="append",
        default=None,
        metavar="SPEC",
        help="reference to fit and check on, once per --joint in joint order "
        "(default: cosine over the range, period 2 s)",
    )
    p.add_argument(
        "--controller",
        action="append",
        default=None,
        metavar="SPEC",
        help="a candidate controller besides tde and tde-learning; repeatable",
    )
    p.add_argument("-o", "--out", required=True, metavar="OUT.xml", help="fitted model to write")
    p.add_argument(
        "--report",
        default=None,
        metavar="PREFIX",
        help="report files PREFIX.fit.md and PREFIX.fit.csv (default: OUT without .xml)",
    )
    from .fit import FitOptions  # fit's defaults are FitOptions' own

    d = FitOptions()
    for flag, field, kind, text in FIT_OPTIONS:
        default = getattr(d, field)
        p.add_argument(
            flag,
            dest=field,
            metavar=flag[2:].upper().replace("-", "_"),  # the flag's, not the field's
            type=kind,
            default=default,
            help=f"{text} (default {default:g})",
        )
    p.add_argument(
        "--no-schedule",
        dest="schedule",
        action="store_false",
        help="do not try beta_bar scheduled on the joint angle beside the constant gains",
    )


# pneuseal fit's options that set a FitOptions field: (flag, field, type, help without the
# default, which is the field's own)
FIT_OPTIONS = (
    ("--check-duration", "check_duration_s", positive, "nonlinear check on the reference [s]"),
    (
        "--volume-floor",
        "volume_floor",
        positive,
        "smallest chamber volume allowed, fraction of its trapped volume",
    ),
    ("--torque-margin", "torque_margin", float, "reachable torque >= (1 + margin) x demand"),
    (
        "--gain-margin",
        "gain_margin",
        positive,
        "loop stable with the unit's input gain x this at every point",
    ),
    (
        "--min-decay-rate",
        "min_decay_rate_1_s",
        float,
        "slowest closed-loop mode at least this fast [1/s]",
    ),
    (
        "--static-points",
        "static_points",
        at_least_two,
        "equilibria across each range for the linear margins",
    ),
    (
        "--reference-points",
        "reference_points",
        at_least_two,
        "samples of the reference for the linear margins",
    ),
)


def cmd_fit(args):
    from pathlib import Path

    from . import fit

    prefix = args.report or str(Path(args.out).with_suffix(""))
    for path in (args.out, f"{prefix}.fit.md", f"{prefix}.fit.csv"):
        check_writable(path)
    opts = fit.FitOptions(
        **{field: getattr(args, field) for _, field, _, _ in FIT_OPTIONS}, schedule=args.schedule
    )
    result = fit.fit_joints(
        args.model, args.joint, args.name, args.range, args.reference, opts, args.controller
    )
    for path in fit.write(result, args.out, prefix):
        print(f"  wrote {path}")
    print(
        f"controller {result.controller_label} (best check of "
        f"{', '.join(c.label for c in result.candidates)})"
    )
    for r in result.joints:
        c = r.check
        print(
            f"unit {r.unit} on {r.joint}: size {r.size_factor:g}x Table 1, "
            f"beta_bar {r.beta_bar:g}, tau_c {r.tau_c_s:.4g} s, start {r.start} "
            f"(piston {r.piston_rest_m:.4g} m, motor {r.start_force_n:.4g} N); "
            f"check: {c['status']}, "
            f"RMS error {c.get('rms_error_rad', float('nan')):.3g} rad"
        )
    return 0


_KIND_LABELS = {
    "Real": "number",
    "Count": "integer",
    "Integer": "integer",
    "Flag": "true|false",
    "Choice": "name",
    "Text": "text",
}


def controller_listing(specs=None):
    """Lines describing each controller: its name, where it comes from, the first line of its
    docstring, whether it is vectorized, and per tunable its kind, default and description
    (whose ``[unit]`` is the unit)."""
    from .registry import available, entry_point_errors, is_vectorized, resolve

    if specs:
        entries = [(spec, resolve(spec)) for spec in specs]
    else:
        entries = [(name, resolve(name)) for name in available()]
    lines = []
    for name, r in entries:
        doc = (r.cls.__doc__ or "").strip().splitlines()
        origin = {
            "registered": "built in",
            "entry-point": f"entry point {r.source.get('class')}",
            "file": r.source.get("path"),
            "module": r.source.get("module"),
        }[r.source["kind"]]
        lines.append(
            f"{name}  ({origin}; "
            f"{'vectorized' if is_vectorized(r.cls) else 'one instance per simulation'})"
        )
        if doc:
            lines.append(f"    {doc[0]}")
        for t in tunables(r.cls).values():
            kind = t.kind.metavar or _KIND_LABELS.get(type(t.kind).__name__, type(t.kind).__name__)
            req = getattr(t.kind, "requirement", None) or (
                "one of " + ", ".join(t.kind.choices) if t.kind.choices else ""
            )
            lines.append(
                f"    --controller-option {t.name}=...  {kind}{f' ({req})' if req else ''}, "
                f"default {format_value(t.default)}{': ' + t.description if t.description else ''}"
            )
    for name, message in ({} if specs else entry_point_errors()).items():
        lines.append(f"{name}  (does not load: {message})")
    return lines


def cmd_controllers(args):
    lines = controller_listing(args.spec)
    _stdout(lambda: print("\n".join(lines)))
    return 0


def cmd_reproduce(args):
    from .studies import main_reproduce

    for path in main_reproduce(
        args.study,
        args.outdir,
        workers=max(1, args.workers),
        rrd_dir=args.rrd,
        video_dir=args.video,
    ):
        print(path)
    return 0


def build_parser(simulate_only=False):
    """The command line; ``simulate_only``: just ``simulate`` (the other commands' options import
    fit, the studies and the sweep, which a simulation does not need)."""
    parser = _Parser(prog="pneuseal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", help="run one closed-loop (or open-loop) simulation")
    add_simulate_arguments(sim)
    add_video_arguments(sim)
    sim.set_defaults(func=cmd_simulate)
    if simulate_only:
        return parser
    view = sub.add_parser(
        "view", help="run the closed loop live in MuJoCo's viewer (pause, restart, drag a body)"
    )
    add_simulate_arguments(view)
    view.add_argument(
        "--speed",
        type=positive,
        default=1.0,
        help="simulated seconds per wall-clock second (default 1: real time)",
    )
    view.set_defaults(func=cmd_view)
    ctl = sub.add_parser("controllers", help="list the available controllers with their tunables")
    ctl.add_argument(
        "spec",
        nargs="*",
        help="controller specs to describe (default: every registered "
        "and entry-point controller), e.g. my_ctl.py:PD",
    )
    ctl.set_defaults(func=cmd_controllers)
    fit = sub.add_parser(
        "fit", help="size units and choose their controller for hinges of any model"
    )
    add_fit_arguments(fit)
    fit.set_defaults(func=cmd_fit)
    rep = sub.add_parser(
        "reproduce", help="figures and tables of the paper's Section 4 and of the studies beyond it"
    )
    from .studies import NAMED_ONLY, STUDIES  # the study list lives with the studies

    rep.add_argument("study", choices=[*STUDIES, *NAMED_ONLY, "all"])
    rep.add_argument("--outdir", required=True, help="output directory (created if missing)")
    rep.add_argument("--workers", type=int, default=2, help="parallel simulations (default 2)")
    rep.add_argument(
        "--rrd",
        default=None,
        metavar="DIR",
        help="also write one Rerun recording per study, DIR/<study>.rrd, with its runs overlaid",
    )
    rep.add_argument(
        "--video",
        default=None,
        metavar="DIR",
        help="also an MP4 of every run of a simulating study, DIR/<study>/<NN>-<label>.mp4 "
        "(640x480, 30 frames/s; drawn offscreen after each run)",
    )
    rep.set_defaults(func=cmd_reproduce)
    from .sweep import execute as sweep  # sweep builds on this module

    sweep.add_arguments(sub)
    return parser


def _one_line(message):
    """The message on one line: each control character in it (a newline in a key) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(simulate_only=argv[:1] == ["simulate"])
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except PneusealError as exc:
        print(f"pneuseal: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pneuseal: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed by its reader outside cmd_simulate's own guard
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
