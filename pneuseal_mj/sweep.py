"""``pneuseal sweep SPEC.toml --out DIR``: many simulations from one TOML file.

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

Runs go in chunks to ``batch.run_batch``: on this machine's threads (``backend="local"``) or
as Ray tasks (``backend="ray"``), each task building its model and batch in its own process.
Only metrics come back unless series are kept, so memory is bounded by the chunk, not the sweep.
"""

import argparse
import csv
import itertools
import json
import logging
import math
import os
import socket
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from controllers.tunables import tunables

from . import batch, cli, perturb, registry, runner
from .loop_build import DEFAULT_CONTROLLER
from .errors import ParameterError, PneusealError, SweepSpecError
from .model import PneumaticModel
from .results import save_npz

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

SECTIONS = ("base", "grid", "perturb", "options")
# simulate options that are about output, not about the run
NOT_SETTINGS = {"help", "out", "quiet", "rrd", "rerun", "param", "controller_option"}
METRICS = ("rms_error_rad", "max_abs_error_rad", "rms_force_n", "max_abs_force_n")
RAY_EXTRA = 'pip install "pneuseal-mj[ray]"'


class _SpecParser(argparse.ArgumentParser):
    """The simulate options, raising instead of exiting, to check spec values one by one."""

    def error(self, message):
        raise SweepSpecError(message)


def _simulate_parser():
    p = _SpecParser(prog="pneuseal simulate", add_help=False)
    cli.add_simulate_arguments(p)
    return p


def simulate_options(parser=None):
    """{setting name: argparse action} for every simulate option a sweep may set."""
    parser = parser or _simulate_parser()
    return {a.dest: a for a in parser._actions if a.option_strings and a.dest not in NOT_SETTINGS}


def _long_option(action):
    return next(o for o in action.option_strings if o.startswith("--"))


class Tunable(NamedTuple):
    """A sweep key that is a tunable of a controller of the sweep with no generated simulate
    option of its own (a user's controller): it becomes ``--controller-option KEY=VALUE``."""

    key: str
    kind: object


def setting_tokens(action, value, where):
    """The simulate command-line tokens for one setting value (floats at full precision)."""
    if isinstance(action, Tunable):
        try:
            action.kind.check(action.key, value)
        except ValueError as exc:
            raise SweepSpecError(f"{where}: {exc}") from None
        text = ("true" if value else "false") if isinstance(value, bool) else repr(value) if isinstance(value, float) \
            else str(value)
        return ["--controller-option", f"{action.key}={text}"]
    opt = _long_option(action)
    if isinstance(action, argparse._StoreTrueAction):
        if not isinstance(value, bool):
            raise SweepSpecError(f"{where}: expected true or false, got {value!r}")
        return [opt] if value else []
    if isinstance(action, argparse._AppendAction):
        values = value if isinstance(value, list) else [value]
        if not values or not all(isinstance(v, str) for v in values):
            raise SweepSpecError(f"{where}: expected a string or a list of strings, got {value!r}")
        return [t for v in values for t in (opt, v)]
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise SweepSpecError(f"{where}: expected a number or a string, got {value!r}")
    return [opt, repr(value) if isinstance(value, float) else str(value)]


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
    base: dict                    # setting -> value
    base_params: dict             # UNIT.FIELD -> value
    axes: list                    # [(key, [values])]
    perturb: list                 # [Perturbation]
    samples: int
    seed: int
    models: dict                  # resolved model path (str or None) -> PneumaticModel
    unit_names: list
    points: list = field(default_factory=list)   # per grid point: dict of runner.run kwargs + tokens
    controller_options: dict = field(default_factory=dict)  # [options.NAME]: NAME -> {setting: value}
    draws: dict = field(default_factory=dict)    # parameter -> (samples,) standard draws

    @property
    def n_runs(self):
        return len(self.points) * self.samples

    def columns(self):
        per_unit = [f"{u}.{m}" for u in self.unit_names for m in METRICS]
        per_controller = [option_column(n, k) for n, opts in self.controller_options.items() for k in opts]
        return (["run", "status"] + [k for k, _ in self.axes] + per_controller
                + [p.name for p in self.perturb] + per_unit)


def option_column(controller, key):
    """The runs.csv column of an ``[options.NAME]`` setting: its value where NAME runs, else empty."""
    return f"options.{controller}.{key}"


def _is_param(key):
    return "." in key


def load_spec(path):
    path = Path(path)
    try:
        text = path.read_bytes().decode()
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepSpecError(f"{path}: cannot read the sweep file ({getattr(exc, 'strerror', None) or exc})") from None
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
            raise SweepSpecError(f"unknown section [{key}]; a sweep file has [base], [grid], [perturb] "
                                 f"and [options.CONTROLLER]")
        if not isinstance(spec[key], dict):
            raise SweepSpecError(f"{key}: must be a table [{key}]")
    parser = _simulate_parser()
    options = simulate_options(parser)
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
                raise SweepSpecError(f"{section}.{key}: unknown model parameter; parameters are UNIT.FIELD "
                                     f"with UNIT in {unit_names} and FIELD a UnitParams field or one of "
                                     f"{list(batch.DYNAMICS)}")
        elif key not in options:
            raise SweepSpecError(f"{section}.{key}: unknown setting; settings are the long `pneuseal simulate` "
                                 f"options with _ for - ({', '.join(sorted(options))}) and model "
                                 f"parameters UNIT.FIELD")

    def check_value(section, key, value):
        where = f"{section}.{key}"
        if _is_param(key):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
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

    per_controller = _controller_options(options_section, base_all, grid, options, check_value, spec_dir)
    samples, seed, perturbations = _perturbations(perturb_section, dict(axes), check_key)
    p = Plan(str(spec_path), spec, base, base_params, axes, perturbations, samples, seed, models, unit_names,
             controller_options=per_controller)
    p.draws = {q.name: perturb.standard_draws(seed, q, samples) for q in perturbations}
    for values in itertools.product(*(v for _, v in axes)) if axes else [()]:
        p.points.append(_grid_point(p, dict(zip((k for k, _ in axes), values)), parser, options, spec_dir))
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
                raise SweepSpecError(f"{section}.controller: expected a controller spec string, got {v!r}")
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
            if name not in options and not any(getattr(a, "dest", None) == name for a in options.values()):
                options[name] = Tunable(name, t.kind)
    return base_all, grid


def _controller_options(section, base_all, grid, options, check_value, spec_dir=None):
    """``[options.NAME]`` tables: {NAME: {setting: value}}, each a controller of this sweep and
    each setting one of NAME's options, given nowhere else (else which value applies is unclear)."""
    used = grid.get("controller") or [base_all.get("controller", DEFAULT_CONTROLLER)]
    table = cli.controller_option_table()
    out = {}
    for name, values in section.items():
        where = f"options.{name}"
        if not isinstance(values, dict):
            raise SweepSpecError(f"{where}: expected a table [options.CONTROLLER] of that controller's "
                                 f"options, e.g. [options.eso] tau_o = 0.0025")
        spec = registry.spec_base_dir(name, spec_dir)
        try:
            registry.resolve(spec)
        except PneusealError as exc:
            raise SweepSpecError(f"[{where}]: {exc}") from None
        if spec not in used:
            raise SweepSpecError(f"[{where}]: controller {name!r} does not run in this sweep "
                                 f"(its controllers: {', '.join(used)})")
        accepted = runner.controller_parameters(spec)
        own = sorted({o.dest for o in table.values() if o.keyword in accepted}
                     | {k for k in accepted if isinstance(options.get(k), Tunable)})
        for key, value in values.items():
            if key not in own:
                raise SweepSpecError(f"{where}.{key}: not an option of controller {name}; its options are "
                                     f"{', '.join(own)}")
            for section_name, section_values in (("base", base_all), ("grid", grid)):
                if key in section_values:
                    raise SweepSpecError(f"{where}.{key}: also set in [{section_name}]; give it in one place")
            if isinstance(value, list):
                raise SweepSpecError(f"{where}.{key}: expected one value, got a list (an axis inside an "
                                     f"options table is not supported)")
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
            raise SweepSpecError(f"perturb.{q.name}: also a [grid] axis; a parameter is either swept or perturbed")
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
    where = "grid point " + (", ".join(f"{k}={v!r}" for k, v in values.items()) if values else "[base]")
    try:
        args = parser.parse_args(tokens)
        kwargs = cli.run_arguments(args, pmodel)
        if args.initial != "rest":
            raise PneusealError("initial: the batch engine starts every simulation at rest; "
                                "--initial equilibrium is for single runs")
        kwargs["settings"].validate()
        runner.build_loop(pmodel, kwargs["controller"], kwargs["controller_options"], kwargs["references"],
                          kwargs["settings"])
    except PneusealError as exc:
        raise SweepSpecError(f"{where}: {exc}") from None
    try:
        nominal = perturb.nominal_values(pmodel, p.perturb, params)
    except ParameterError as exc:
        raise SweepSpecError(str(exc)) from None
    kwargs.pop("overrides")
    return dict(model=model_path, values=values, tokens=tokens, params=params, nominal=nominal,
                kwargs=kwargs, where=where, options={option_column(controller, k): v for k, v in own.items()})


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
        body = any(n.split(".", 1)[1] in batch.DYNAMICS
                   for n in list(point["params"]) + [q.name for q in p.perturb])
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
        return batch.BatchJob(**self.point["kwargs"], overrides=self.overrides, label=f"run {self.run}")


def run_of(p, r):
    """Run ``r`` of the sweep: grid point ``r // samples``, perturbation sample ``r % samples``."""
    point = p.points[r // p.samples]
    return Run(r, point, r % p.samples, drawn(p, point, r % p.samples))


def runs(p, start=0):
    """Every run of the sweep in order, generated lazily."""
    for r in range(start, p.n_runs):
        yield run_of(p, r)


def chunks(p, size):
    """Consecutive runs on one model, at most ``size`` per chunk."""
    chunk = []
    for r in runs(p):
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
        for unit, m in zip(pmodel.unit_names, outcome.metrics):
            values.update({f"{unit}.{k}": m[k] for k in METRICS})
    return [cell(values.get(c)) for c in p.columns()]


# --- backends ---------------------------------------------------------------------------

def model_payload(path):
    """What a worker needs to build a model: its path and, for files, the MJCF text.

    Not a pickled MjModel: unpickling gives a model whose ``signature`` is 0, which the
    callback does not serve (it takes such models for the compiler's own calls).
    """
    return (path, None if path is None else Path(path).read_text())


def load_payload(payload):
    """The model of ``model_payload``: from the path where it exists (a local worker), else
    compiled from the shipped text (a worker on another machine; single-file models only)."""
    path, text = payload
    if path is None or Path(path).is_file():
        return PneumaticModel.load(path)
    return PneumaticModel.from_xml_string(text, source=path)


def _chunk_task(payload, jobs, nthread, keep_series):
    """Run one chunk in this process (a Ray worker): builds its own model and batch."""
    return batch.run_batch(load_payload(payload), jobs, nthread=nthread, keep_series=keep_series)


def local_backend(p, chunk_list, threads, keep_series):
    """Yields (chunk, outcomes) in order, each chunk a batch on this machine's threads."""
    for chunk in chunk_list:
        pmodel = p.models[chunk[0].point["model"]]
        yield chunk, batch.run_batch(pmodel, [r.job() for r in chunk], nthread=threads, keep_series=keep_series)


def import_ray():
    try:
        import ray
    except ImportError:
        raise PneusealError(f"--backend ray needs Ray, which is not installed: {RAY_EXTRA}") from None
    return ray


REACH_TIMEOUT_S = 5.0


def check_reachable(address, timeout_s=REACH_TIMEOUT_S):
    """A ``host:port`` (or ``ray://host:port``) cluster address must accept a TCP connection
    within ``timeout_s`` [s]: Ray itself retries an unreachable head for minutes before it
    gives up. ``auto``/``local`` and addresses without a port are left to Ray."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise PneusealError(f"--backend ray: cannot reach the Ray cluster at {address}: {reason} "
                            f"(no TCP connection within {timeout_s:g} s)") from None


class RayBackend:
    """Chunks as Ray tasks; at most two per CPU of the cluster in flight (bounded memory).

    What travels to a worker: the model's path and MJCF text (put once per model), the
    chunk's ``BatchJob`` list (settings, controller options, reference specs, overrides) and
    the thread count; what comes back: one ``BatchOutcome`` per run (metrics; series only with
    --keep-series). Each worker installs the MuJoCo callback in its own process.
    """

    def __init__(self, address=None, threads=None):
        self.ray = import_ray()
        self.address = address
        self.threads = threads or 1
        quiet = dict(log_to_driver=False, logging_level=logging.ERROR)
        try:
            if address:
                self.ray.init(address=address, **quiet)
            else:
                self.ray.init(num_cpus=os.cpu_count(), include_dashboard=False, **quiet)
        except Exception as exc:  # noqa: BLE001  Ray raises several kinds; one line for all
            where = f"the Ray cluster at {address}" if address else "a local Ray instance"
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise PneusealError(f"--backend ray: cannot start or reach {where}: {first}") from None
        self.task = self.ray.remote(num_cpus=self.threads)(_chunk_task)

    def run(self, p, chunk_list, keep_series):
        ray = self.ray
        model_refs = {path: ray.put(model_payload(path)) for path in p.models}
        cpus = int(ray.cluster_resources().get("CPU", 1))
        limit = max(2, 2 * cpus // self.threads)
        pending = {}
        chunk_iter = iter(chunk_list)
        try:
            while True:
                while len(pending) < limit:
                    chunk = next(chunk_iter, None)
                    if chunk is None:
                        break
                    path = chunk[0].point["model"]
                    ref = self.task.remote(model_refs[path], [r.job() for r in chunk], self.threads, keep_series)
                    pending[ref] = chunk
                if not pending:
                    return
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self):
        self.ray.shutdown()


# --- outputs ----------------------------------------------------------------------------

def check_outdir(out):
    """Create DIR if needed and check runs.csv can be written there (before any simulation)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / "runs.csv"
        existed = probe.exists()
        with open(probe, "a"):
            pass
        if not existed:
            probe.unlink()
    except OSError as exc:
        raise SweepSpecError(f"--out {out}: not a writable directory ({exc.strerror})") from None
    return out


def package_version():
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("pneuseal-mj")
    except PackageNotFoundError:
        return "unknown"


def describe(p, backend, chunk_size):
    """The resolved spec for sweep.json."""
    defaults = vars(_simulate_parser().parse_args([]))
    if defaults.get("controller") is None:   # no --controller: what the models recommend per unit
        recommended = list(dict.fromkeys(runner.recommended_controller(u) for m in p.models
                                         for u in PneumaticModel.load(m).units))
        defaults["controller"] = recommended[0] if len(recommended) == 1 else recommended
    # the metrics window each grid point ran with: one number, or one per grid point if it is an axis
    settle_times = [pt["kwargs"]["settings"].settle_time_s for pt in p.points]
    return {
        "pneuseal_mj_version": package_version(),
        "spec_file": str(Path(p.spec_path).resolve()),
        "spec": p.spec,
        "resolved": {
            "base": {k: v for k, v in defaults.items() if k in simulate_options()} | p.base,
            "base_parameters": p.base_params,
            "grid": [{"axis": k, "values": v} for k, v in p.axes],
            "controller_options": p.controller_options,
            "perturb": {"samples": p.samples, "seed": p.seed,
                        "parameters": [vars(q) for q in p.perturb],
                        "nominal_per_grid_point": [pt["nominal"] for pt in p.points]},
            "models": [m or str(PneumaticModel.load().source) for m in p.models],
            "unit_names": p.unit_names,
            "settle_time_s": settle_times[0] if len(set(settle_times)) == 1 else settle_times,
        },
        "grid_points": len(p.points),
        "runs": p.n_runs,
        "columns": p.columns(),
        "backend": backend,
        "chunk_size": chunk_size,
        "rerun": "pneuseal sweep-command DIR RUN prints the pneuseal simulate command of one row",
    }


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
    params = {**{k: cell(v) for k, v in point["params"].items()}, **{q.name: found[q.name] for q in p.perturb}}
    return (["pneuseal", "simulate", *point["tokens"]]
            + [t for name, v in params.items() for t in ("--param", f"{name}={v}")])


def read_rows(csv_path):
    """The rows of a runs.csv as dicts of cells (text)."""
    with open(csv_path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_json(path, data):
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    tmp.replace(path)


def _sort_rows(path):
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    if any(int(a[0]) > int(b[0]) for a, b in zip(rows, rows[1:])):
        rows.sort(key=lambda r: int(r[0]))
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)
    return len(rows)


def run_sweep(spec_path, out, backend="local", address=None, chunk_size=64, threads=None,
              keep_series=False, figures=True, rrd=None, rrd_runs=None, log=None):
    """Run a sweep and write DIR/runs.csv, DIR/sweep.json and the figures. Returns the run count.

    ``rrd``: also a Rerun recording of the metrics and of ``rrd_runs`` chosen runs
    (``sweep_recording``), written once every run has finished.
    Raises ``SweepSpecError`` (bad file) or ``PneusealError`` before any simulation; on Ctrl-C
    the rows of the finished chunks are in runs.csv and ``KeyboardInterrupt`` propagates.
    """
    from . import sweep_recording
    log = log or sys.stderr
    if chunk_size < 1:
        raise SweepSpecError(f"--chunk-size {chunk_size}: must be >= 1")
    if threads is not None and threads < 1:
        raise SweepSpecError(f"--threads {threads}: must be >= 1")
    if address and backend != "ray":
        raise SweepSpecError("--address applies to --backend ray only")
    sweep_recording.check_options(rrd, rrd_runs, out)
    if backend == "ray":
        import_ray()
        if address:
            check_reachable(address)   # before --out is made: an unreachable head leaves nothing
    p = plan(spec_path)
    out = check_outdir(out)
    if rrd is not None:
        sweep_recording.check_options(rrd, rrd_runs, out)   # now that --out exists
    ray_backend = RayBackend(address, threads) if backend == "ray" else None

    def execute(chunk_list, keep):
        return (ray_backend.run(p, chunk_list, keep) if ray_backend
                else local_backend(p, chunk_list, threads, keep))

    try:
        info = describe(p, backend, chunk_size)
        written = _run_chunks(p, out, execute, chunk_size, keep_series, info, log)
        if figures:
            from .sweep_figures import write_figures
            for path in write_figures(out, p):
                print(f"  wrote {path}", file=log)
        if rrd is not None:
            chosen = sweep_recording.write(p, out / "runs.csv", rrd, rrd_runs or sweep_recording.DEFAULT_RUNS,
                                           execute, log=log)
            info["rrd"] = {"path": str(rrd), "runs": [{"run": run, "chosen": why} for run, why in chosen]}
            _write_json(out / "sweep.json", info)
            print(f"  wrote {rrd}", file=log)
    finally:
        if ray_backend is not None:
            ray_backend.close()
    return written


def _run_chunks(p, out, execute, chunk_size, keep_series, info, log):
    """Every chunk through ``execute``, rows appended to runs.csv as chunks finish."""
    info.update(status="running", runs_written=0)
    _write_json(out / "sweep.json", info)
    if keep_series:
        (out / "series").mkdir(exist_ok=True)
    csv_path = out / "runs.csv"
    n_chunks = sum(1 for _ in _chunk_sizes(p, chunk_size))
    written = failed = 0
    t0 = time.perf_counter()
    status = "failed"
    try:
        with open(csv_path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(p.columns())
            fh.flush()
            for i, (chunk, outcomes) in enumerate(execute(chunks(p, chunk_size), keep_series), 1):
                for r, o in zip(chunk, outcomes):
                    writer.writerow(row(p, r, o))
                    failed += o.status != "completed"
                    if keep_series and o.result is not None:
                        save_npz(o.result, out / "series" / f"run_{r.run:06d}.npz")
                fh.flush()
                written += len(chunk)
                elapsed = time.perf_counter() - t0
                left = elapsed / written * (p.n_runs - written)
                print(f"sweep: chunk {i}/{n_chunks} done (runs {chunk[0].run}-{chunk[-1].run}): "
                      f"{written}/{p.n_runs} runs, {failed} failed, {elapsed:.1f} s elapsed, ~{left:.0f} s left",
                      file=log, flush=True)
        status = "completed"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:  # on every exit path: rows in run order, and sweep.json saying how far it got
        n = _sort_rows(csv_path)
        info.update(status=status, runs_written=n, runs_failed=failed,
                    wall_time_s=time.perf_counter() - t0)
        _write_json(out / "sweep.json", info)
    return written


def _chunk_sizes(p, size):
    """The sizes ``chunks`` will give, without building the runs."""
    model, n = None, 0
    for point in p.points:
        for _ in range(p.samples):
            if n and (n == size or point["model"] != model):
                yield n
                n = 0
            model = point["model"]
            n += 1
    if n:
        yield n


def cmd_sweep(args):
    try:
        run_sweep(args.spec, args.out, backend=args.backend, address=args.address,
                  chunk_size=args.chunk_size, threads=args.threads, keep_series=args.keep_series,
                  figures=not args.no_figures, rrd=args.rrd, rrd_runs=args.rrd_runs)
    except KeyboardInterrupt:
        print(f"pneuseal: sweep interrupted; the finished runs are in {Path(args.out) / 'runs.csv'}",
              file=sys.stderr)
        return 130
    also = f"; recording {args.rrd}" if args.rrd else ""
    print(f"wrote {Path(args.out) / 'runs.csv'} and {Path(args.out) / 'sweep.json'}{also}")
    return 0


def cmd_sweep_command(args):
    import shlex
    print(shlex.join(simulate_command(args.dir, args.run)))
    return 0


def add_arguments(sub):
    sw = sub.add_parser("sweep", help="many simulations from a TOML sweep file (docs/SWEEP.md)")
    sw.add_argument("spec", metavar="SPEC.toml", help="the sweep file (docs/SWEEP.md)")
    sw.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    sw.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="local: batches on this machine's threads (default); ray: chunks as Ray tasks")
    sw.add_argument("--address", default=None, help="Ray cluster address (default: start a local instance)")
    sw.add_argument("--chunk-size", type=int, default=64, metavar="N", help="simulations per batch / Ray task (default 64)")
    sw.add_argument("--threads", type=int, default=None, metavar="N",
                    help="threads per batch (local default: all cores; ray default: 1 per task)")
    sw.add_argument("--keep-series", action="store_true",
                    help="also save every run's time series as DIR/series/run_NNNNNN.npz (simulate's npz)")
    sw.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    sw.add_argument("--rrd", default=None, metavar="FILE.rrd",
                    help="also a Rerun recording: the metrics of every run and the time series of a few "
                         "chosen ones (best, worst, median by RMS error, failed), rerun after the sweep")
    sw.add_argument("--rrd-runs", type=int, default=None, metavar="N",
                    help="how many runs the recording shows in full (default 5)")
    sw.set_defaults(func=cmd_sweep)
    sc = sub.add_parser("sweep-command", help="print the pneuseal simulate command of one sweep row")
    sc.add_argument("dir", metavar="DIR")
    sc.add_argument("run", type=int, metavar="RUN")
    sc.set_defaults(func=cmd_sweep_command)
