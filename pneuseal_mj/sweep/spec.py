"""A sweep file and its runs: ``plan(SPEC.toml)`` reads and checks the file, ``runs`` and
``chunks`` expand it, ``row`` is one run's runs.csv row.

The file has up to four sections (format and examples: docs/SWEEP.md):

    [base]      settings shared by every run: any ``pneuseal simulate`` option under its long
                name with ``_`` for ``-`` (duration, controller, beta_bar, noise, reference, ...),
                and model parameters ``UNIT.FIELD`` (absolute, SI; see ``batch.parameter_names``)
    [grid]      axes: the same keys, each with a list of values; every combination runs
    [perturb]   ``samples`` (>= 1) and ``seed``, and per model parameter
                ``{ relative = R, distribution = "uniform" | "normal" }``: each sample draws
                nominal x (1 + R u), u uniform on [-1, 1) or standard normal
    [options.NAME]  options of controller NAME (one value each), applied only at the grid
                points whose controller is NAME: a ``controller`` axis compares controllers,
                each with its own settings, on the same perturbed plants

Run r is grid point ``r // samples`` (grid points in the order of ``itertools.product`` over
the axes as written) with perturbation sample ``r % samples``. Sample s draws the same u at
every grid point (common random numbers: grid points are compared on the same perturbed
plants), and each parameter has its own stream seeded by (seed, name), so the drawn values
depend only on the spec and the seed. Any row reruns alone as one ``pneuseal simulate``:
``simulate_command(DIR, run)`` (CLI: ``pneuseal sweep-command DIR RUN``) gives it.
"""

import argparse
import csv
import itertools
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

from .. import batch, perturb, registry, runner
from ..controllers.tunables import tunables
from ..errors import ParameterError, PneusealError, SweepSpecError
from ..loop_build import DEFAULT_CONTROLLER
from ..model import PneumaticModel
from ..run_options import (
    add_simulate_arguments,
    controller_option_table,
    run_arguments,
    simulate_option_table,
)

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

SECTIONS = ("base", "grid", "perturb", "options")
# simulate options that are about output, not about the run
# (and ``controller_option``: a tunable is a key of its own, ``Tunable``)
NOT_SETTINGS = {"out", "quiet", "rrd", "rerun", "param", "controller_option"}
METRICS = ("rms_error_rad", "max_abs_error_rad", "rms_force_n", "max_abs_force_n")
# A bound on one sweep's runs, checked before anything is allocated: a million runs of 10 s
# is weeks of one machine's time, and the plan checks every run's parameters up front.
MAX_RUNS = 1_000_000


class _SpecParser(argparse.ArgumentParser):
    """The simulate options, raising instead of exiting, to check spec values one by one."""

    def error(self, message):
        raise SweepSpecError(message)


def simulate_parser():
    """A parser of the simulate options that raises ``SweepSpecError`` instead of exiting."""
    p = _SpecParser(prog="pneuseal simulate", add_help=False)
    add_simulate_arguments(p)
    return p


def simulate_options():
    """{setting name: run_options.SimulateOption} for every simulate option a sweep may set."""
    return {k: o for k, o in simulate_option_table().items() if k not in NOT_SETTINGS}


class Tunable(NamedTuple):
    """A sweep key that is a tunable of a controller of the sweep with no generated simulate
    option of its own (a user's controller): it becomes ``--controller-option KEY=VALUE``."""

    dest: str
    kind: object

    def tokens(self, value):
        """``--controller-option KEY=VALUE`` for ``value``, checked by the tunable's kind."""
        self.kind.check(self.dest, value)
        text = (
            ("true" if value else "false")
            if isinstance(value, bool)
            else repr(value)
            if isinstance(value, float)
            else str(value)
        )
        return ["--controller-option", f"{self.dest}={text}"]


def setting_tokens(option, value, where):
    """The simulate command-line tokens for one setting value (floats at full precision)."""
    try:
        return option.tokens(value)
    except ValueError as exc:
        raise SweepSpecError(f"{where}: {exc}") from None


def cell(value):
    """A CSV cell: floats as repr (round-trips exactly), None as empty, bools as TOML."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return json.dumps(value)
    return str(value)


@dataclass
class Plan:
    """A validated sweep: everything needed to expand, run and rerun it."""

    spec_path: str
    spec: dict
    base: dict  # setting -> value
    base_params: dict  # UNIT.FIELD -> value
    axes: list  # [(key, [values])]
    perturb: list  # [Perturbation]
    samples: int
    seed: int
    models: dict  # resolved model path (str or None) -> PneumaticModel
    unit_names: list
    points: list = field(default_factory=list)  # per grid point: dict of runner.run kwargs + tokens
    controller_options: dict = field(
        default_factory=dict
    )  # [options.NAME]: NAME -> {setting: value}
    draws: dict = field(default_factory=dict)  # parameter -> (samples,) standard draws

    @property
    def n_runs(self):
        return len(self.points) * self.samples

    def columns(self):
        per_unit = [f"{u}.{m}" for u in self.unit_names for m in METRICS]
        per_controller = [
            option_column(n, k) for n, opts in self.controller_options.items() for k in opts
        ]
        return (
            ["run", "status"]
            + [k for k, _ in self.axes]
            + per_controller
            + [p.name for p in self.perturb]
            + per_unit
        )


def option_column(controller, key):
    """The runs.csv column of an ``[options.NAME]`` setting: its value where NAME runs, or empty."""
    return f"options.{controller}.{key}"


def _is_param(key):
    return "." in key


def load_spec(path):
    path = Path(path)
    try:
        text = path.read_bytes().decode()
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepSpecError(
            f"{path}: cannot read the sweep file ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(f"{path}: not a TOML file ({exc})") from None


def _resolve_model(value, spec_dir, where):
    if value is None:
        return None
    if not isinstance(value, str):
        raise SweepSpecError(f"{where}: expected a path string, got {value!r}")
    p = Path(value)
    return str(p if p.is_absolute() else (spec_dir / p).resolve())


def plan(spec_path, spec=None):
    """Read and check a sweep file; raises ``SweepSpecError`` naming the offending key.

    Everything is checked here, before any simulation: sections and keys, every value against
    the simulate option it sets, every grid point's controller options and references, and
    every run's model parameters.
    """
    spec_path = Path(spec_path)
    spec = load_spec(spec_path) if spec is None else spec
    for key in spec:
        if key not in SECTIONS:
            raise SweepSpecError(
                f"unknown section [{key}]; a sweep file has [base], [grid], [perturb] "
                f"and [options.CONTROLLER]"
            )
        if not isinstance(spec[key], dict):
            raise SweepSpecError(f"{key}: must be a table [{key}]")
    parser = simulate_parser()
    options = simulate_options()
    base_all, grid, perturb_section, options_section = (spec.get(s, {}) for s in SECTIONS)

    # model(s) first: parameter names depend on the units
    spec_dir = spec_path.resolve().parent
    where = "grid.model" if "model" in grid else "base.model"
    if "model" in grid:
        model_values = grid["model"] if isinstance(grid["model"], list) else None
        if not model_values:
            raise SweepSpecError("grid.model: expected a non-empty list of model paths")
        paths = [_resolve_model(v, spec_dir, where) for v in model_values]
    else:
        paths = [_resolve_model(base_all.get("model"), spec_dir, where)]
    models = {}
    for p in paths:
        if p not in models:
            try:
                models[p] = PneumaticModel.load(p)
            except PneusealError as exc:
                raise SweepSpecError(f"{where}: {exc}") from None
    names = set.intersection(*(set(batch.parameter_names(m)) for m in models.values()))
    unit_names = list(dict.fromkeys(u for m in models.values() for u in m.unit_names))

    base_all, grid = _controller_specs(base_all, grid, spec_dir, options)

    def check_key(section, key):
        if _is_param(key):
            if key not in names:
                raise SweepSpecError(
                    f"{section}.{key}: unknown model parameter; parameters are UNIT.FIELD "
                    f"with UNIT in {unit_names} and FIELD a UnitParams field or one of "
                    f"{list(batch.DYNAMICS)}"
                )
        elif key not in options:
            raise SweepSpecError(
                f"{section}.{key}: unknown setting; settings are the long `pneuseal simulate` "
                f"options with _ for - ({', '.join(sorted(options))}) and model "
                f"parameters UNIT.FIELD"
            )

    def check_value(section, key, value):
        where = f"{section}.{key}"
        if _is_param(key):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
            ):
                raise SweepSpecError(f"{where}: expected a finite number, got {value!r}")
            return float(value)
        if key == "model":
            return value
        try:
            parser.parse_args(setting_tokens(options[key], value, where))
        except SweepSpecError as exc:
            raise SweepSpecError(f"{where} = {value!r}: {exc}") from None
        return value

    base, base_params = {}, {}
    for key, value in base_all.items():
        check_key("base", key)
        value = check_value("base", key, value)
        (base_params if _is_param(key) else base)[key] = value
    axes = []
    for key, values in grid.items():
        check_key("grid", key)
        if key in base_all:
            raise SweepSpecError(f"grid.{key}: also set in [base]; give it in one place")
        if not isinstance(values, list):
            raise SweepSpecError(f"grid.{key}: expected a list of values, got {values!r}")
        if not values:
            raise SweepSpecError(f"grid.{key}: empty list (an axis needs at least one value)")
        axes.append((key, [check_value("grid", key, v) for v in values]))

    per_controller = _controller_options(
        options_section, base_all, grid, options, check_value, spec_dir
    )
    samples, seed, perturbations = _perturbations(perturb_section, dict(axes), check_key)
    n_runs = math.prod(len(v) for _, v in axes) * samples
    if n_runs > MAX_RUNS:  # before the draws (8 B per run and parameter) and the grid are built
        sizes = " x ".join([*(str(len(v)) for _, v in axes), f"{samples} samples"])
        raise SweepSpecError(
            f"{n_runs} runs ({sizes}): more than the {MAX_RUNS} a sweep file may have; "
            f"split it into several sweeps"
        )
    p = Plan(
        str(spec_path),
        spec,
        base,
        base_params,
        axes,
        perturbations,
        samples,
        seed,
        models,
        unit_names,
        controller_options=per_controller,
    )
    p.draws = {q.name: perturb.standard_draws(seed, q, samples) for q in perturbations}
    for values in itertools.product(*(v for _, v in axes)) if axes else [()]:
        p.points.append(
            _grid_point(
                p, dict(zip((k for k, _ in axes), values, strict=False)), parser, options, spec_dir
            )
        )
    _check_overrides(p)
    return p


def _controller_specs(base_all, grid, spec_dir, options):
    """[base]/[grid] with every ``controller`` spec resolved (a relative file path made absolute
    against the sweep file's folder, so a rerun from anywhere means the same file); the
    tunables of those controllers that have no simulate option become settings (``Tunable``)."""
    base_all, grid = dict(base_all), dict(grid)
    specs = []
    for section, values in (("base", base_all), ("grid", grid)):
        if "controller" not in values:
            continue
        raw = values["controller"]
        items = raw if section == "grid" and isinstance(raw, list) else [raw]
        fixed = []
        for v in items:
            if not isinstance(v, str):
                raise SweepSpecError(
                    f"{section}.controller: expected a controller spec string, got {v!r}"
                )
            spec = registry.spec_base_dir(v, spec_dir)
            try:
                registry.resolve(spec)
            except PneusealError as exc:
                raise SweepSpecError(f"{section}.controller = {v!r}: {exc}") from None
            fixed.append(spec)
            specs.append(spec)
        values["controller"] = fixed if section == "grid" and isinstance(raw, list) else fixed[0]
    for spec in specs or [DEFAULT_CONTROLLER]:
        for name, t in tunables(registry.resolve(spec).cls).items():
            if name not in options:
                options[name] = Tunable(name, t.kind)
    return base_all, grid


def _controller_options(section, base_all, grid, options, check_value, spec_dir=None):
    """``[options.NAME]`` tables: {NAME: {setting: value}}, each a controller of this sweep and
    each setting one of NAME's options, given nowhere else (else which value applies is unclear)."""
    used = grid.get("controller") or [base_all.get("controller", DEFAULT_CONTROLLER)]
    table = controller_option_table()
    out = {}
    for name, values in section.items():
        where = f"options.{name}"
        if not isinstance(values, dict):
            raise SweepSpecError(
                f"{where}: expected a table [options.CONTROLLER] of that controller's "
                f"options, e.g. [options.eso] tau_o = 0.0025"
            )
        spec = registry.spec_base_dir(name, spec_dir)
        try:
            accepted = runner.controller_parameters(spec)
        except PneusealError as exc:
            raise SweepSpecError(f"[{where}]: {exc}") from None
        if spec not in used:
            raise SweepSpecError(
                f"[{where}]: controller {name!r} does not run in this sweep "
                f"(its controllers: {', '.join(used)})"
            )
        own = sorted(
            {o.dest for o in table.values() if o.keyword in accepted}
            | {k for k in accepted if isinstance(options.get(k), Tunable)}
        )
        for key, value in values.items():
            if key not in own:
                raise SweepSpecError(
                    f"{where}.{key}: not an option of controller {name}; its options are "
                    f"{', '.join(own)}"
                )
            for section_name, section_values in (("base", base_all), ("grid", grid)):
                if key in section_values:
                    raise SweepSpecError(
                        f"{where}.{key}: also set in [{section_name}]; give it in one place"
                    )
            if isinstance(value, list):
                raise SweepSpecError(
                    f"{where}.{key}: expected one value, got a list (an axis inside an "
                    f"options table is not supported)"
                )
            check_value(where, key, value)
        out[spec] = dict(values)
    return out


def _perturbations(section, axes, check_key):
    try:
        samples, seed, out = perturb.parse_section(section)
    except ParameterError as exc:
        raise SweepSpecError(str(exc)) from None
    for q in out:
        check_key("perturb", q.name)
        if q.name in axes:
            raise SweepSpecError(
                f"perturb.{q.name}: also a [grid] axis; a parameter is either swept or perturbed"
            )
    return samples, seed, list(out)


def _grid_point(p, values, parser, options, spec_dir):
    """One grid point: runner.run keyword arguments, simulate tokens and nominal parameters."""
    settings = {**p.base, **{k: v for k, v in values.items() if not _is_param(k)}}
    controller = settings.get("controller", DEFAULT_CONTROLLER)
    own = p.controller_options.get(controller, {})
    settings.update(own)
    params = {**p.base_params, **{k: v for k, v in values.items() if _is_param(k)}}
    model_path = _resolve_model(settings.pop("model", None), spec_dir, "model")
    pmodel = p.models[model_path]
    tokens = ["--model", model_path] if model_path else []
    for key, value in settings.items():
        tokens += setting_tokens(options[key], value, key)
    where = "grid point " + (
        ", ".join(f"{k}={v!r}" for k, v in values.items()) if values else "[base]"
    )
    try:
        args = parser.parse_args(tokens)
        kwargs = run_arguments(args, pmodel)
        if args.initial != "rest":
            raise PneusealError(
                "initial: the batch engine starts every simulation at rest; "
                "--initial equilibrium is for single runs"
            )
        kwargs["settings"].validate()
        runner.build_loop(
            pmodel,
            kwargs["controller"],
            kwargs["controller_options"],
            kwargs["references"],
            kwargs["settings"],
        )
    except PneusealError as exc:
        raise SweepSpecError(f"{where}: {exc}") from None
    try:
        nominal = perturb.nominal_values(pmodel, p.perturb, params)
    except ParameterError as exc:
        raise SweepSpecError(str(exc)) from None
    kwargs.pop("overrides")
    return dict(
        model=model_path,
        values=values,
        tokens=tokens,
        params=params,
        nominal=nominal,
        kwargs=kwargs,
        where=where,
        options={option_column(controller, k): v for k, v in own.items()},
    )


def drawn(p, point, sample):
    """The perturbed parameters' absolute values of one run."""
    out = {}
    for q in p.perturb:
        out[q.name] = q.value(point["nominal"][q.name], p.draws[q.name][sample])
    return out


def _check_overrides(p):
    """Every run's model parameters are physical, before anything runs."""
    for point in p.points:
        pmodel = p.models[point["model"]]
        body = any(
            n.split(".", 1)[1] in batch.DYNAMICS
            for n in list(point["params"]) + [q.name for q in p.perturb]
        )
        for s in range(p.samples):
            overrides = {**point["params"], **drawn(p, point, s)}
            try:
                if body:
                    batch.apply_overrides(pmodel, overrides)
                else:
                    _check_unit_params(pmodel, overrides)
            except PneusealError as exc:
                keys = ", ".join(sorted(overrides))
                raise SweepSpecError(f"{point['where']}, sample {s} ({keys}): {exc}") from None


def _check_unit_params(pmodel, overrides):
    per_unit = {}
    for name, value in overrides.items():
        unit, field_name = name.split(".", 1)
        per_unit.setdefault(unit, {})[field_name] = value
    for unit, values in per_unit.items():
        replace(pmodel.unit(unit).params, **values).validate(unit)


@dataclass
class Run:
    run: int
    point: dict
    sample: int
    drawn: dict

    @property
    def overrides(self):
        return {**self.point["params"], **self.drawn}

    def job(self):
        return batch.BatchJob(
            **self.point["kwargs"], overrides=self.overrides, label=f"run {self.run}"
        )


def run_of(p, r):
    """Run ``r`` of the sweep: grid point ``r // samples``, perturbation sample ``r % samples``."""
    point = p.points[r // p.samples]
    return Run(r, point, r % p.samples, drawn(p, point, r % p.samples))


def runs(p, start=0):
    """Every run of the sweep in order, generated lazily."""
    for r in range(start, p.n_runs):
        yield run_of(p, r)


def chunks(p, size, run_ids=None):
    """Consecutive runs on one model, at most ``size`` per chunk: of every run, or of the run
    indices ``run_ids`` (ascending) when given (a resumed sweep's missing runs)."""
    chunk = []
    for r in runs(p) if run_ids is None else (run_of(p, i) for i in run_ids):
        if chunk and (len(chunk) == size or chunk[0].point["model"] != r.point["model"]):
            yield chunk
            chunk = []
        chunk.append(r)
    if chunk:
        yield chunk


def row(p, r, outcome):
    """The runs.csv row of one run: metrics only for completed runs."""
    values = {"run": r.run, "status": outcome.status}
    values.update(r.point["values"])
    values.update(r.point["options"])
    values.update(r.drawn)
    if outcome.status == "completed":
        pmodel = p.models[r.point["model"]]
        for unit, m in zip(pmodel.unit_names, outcome.metrics, strict=False):
            values.update({f"{unit}.{k}": m[k] for k in METRICS})
    return [cell(values.get(c)) for c in p.columns()]


def simulate_command(outdir, run):
    """The ``pneuseal simulate`` argv that reruns row ``run`` of a finished sweep in ``outdir``.

    The spec (sweep.json) gives the grid point's settings; the row (runs.csv) gives the drawn
    parameter values, which are written at full precision, so the rerun is the same simulation.
    """
    outdir = Path(outdir)
    try:
        info = json.loads((outdir / "sweep.json").read_text())
    except (OSError, ValueError) as exc:
        raise PneusealError(f"{outdir}: no readable sweep.json ({exc})") from None
    p = plan(info["spec_file"], info["spec"])  # the spec as it ran, even if the file changed since
    if not 0 <= run < p.n_runs:
        raise PneusealError(f"run {run} is not in the sweep (0 .. {p.n_runs - 1})")
    with open(outdir / "runs.csv", newline="") as fh:
        found = next((r for r in csv.DictReader(fh) if int(r["run"]) == run), None)
    if found is None:
        raise PneusealError(f"run {run} has no row in {outdir / 'runs.csv'} (interrupted sweep?)")
    point = p.points[run // p.samples]
    params = {
        **{k: cell(v) for k, v in point["params"].items()},
        **{q.name: found[q.name] for q in p.perturb},
    }
    return ["pneuseal", "simulate", *point["tokens"]] + [
        t for name, v in params.items() for t in ("--param", f"{name}={v}")
    ]


def read_rows(csv_path):
    """The rows of a runs.csv as dicts of cells (text)."""
    with open(csv_path, newline="") as fh:
        return list(csv.DictReader(fh))
