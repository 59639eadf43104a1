"""Streaming a simulation to Rerun: time series per unit, the MuJoCo scene in 3D
(``rerun.scene``), a blueprint.

``RerunLogger`` implements the ``simulate()`` logger protocol. The samples finished since the
last send go out every ``flush_interval_s`` of wall time as one ``send_columns`` call per
entity, so a live viewer updates while a long run is in progress and logging costs well under
a microsecond per sample instead of tens per ``log`` call.

Entity tree (everything on the "sim" timeline, a duration in seconds since t = 0):

    world/<body>                      body pose per sample (rerun.scene)
    world/<body>/<geom>               static shape in the body frame (rerun.scene)
    units/<unit>/state/               hinge_angle_rad, piston_position_m
    units/<unit>/reference/           desired_angle_rad
    units/<unit>/command/             motor_force_n (applied), commanded_force_n
    units/<unit>/pneumatics/          p1_front_pa, p2_back_pa, k_x_n_per_m, k_theta_nm_per_rad
    units/<unit>/controller/          tracking_error_rad (theta_d - theta), internal/<signal>
    run/settings, run/status          static text (the run's settings as JSON, how it ended)

The pistons are coloured by the chamber pressure difference (``rerun.scene``).

The default blueprint: the 3D scene above tabs of extra plots on the left; on the right the
angle and reference, the tracking error over the whole run beside the same error over
t >= settle time (its y axis then fits the settled error, not the start-up transient), the
force and the pressures. ``RunLayout`` (where a run's entities go, under a prefix) and
``main_plots`` / ``layout_blueprint`` are shared with ``rerun.compare``, which puts several
runs in one recording.
"""

import json
import socket
import sys
import time
import urllib.parse
from pathlib import Path
from time import perf_counter as _now

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..errors import ParameterError
from ..files import check_writable
from ..model import PneumaticModel
from ..results import jsonable
from .scene import Scene, path_part, unique_parts

TIMELINE = "sim"
DEFAULT_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
SPAWN_RECHECK_S = 0.5  # after rr.spawn's own wait for the port (several seconds)

# series key in SimulationResult -> (group/leaf entity name, legend label)
SERIES_ENTITIES = (
    ("theta", "state/hinge_angle_rad", "hinge angle θ [rad]"),
    ("x", "state/piston_position_m", "piston position x [m]"),
    ("theta_ref", "reference/desired_angle_rad", "desired angle θ_d [rad]"),
    ("force", "command/motor_force_n", "motor force F_m [N] (applied)"),
    ("command", "command/commanded_force_n", "commanded force [N] (before the model's limits)"),
    ("p1", "pneumatics/p1_front_pa", "front chamber p1 [Pa]"),
    ("p2", "pneumatics/p2_back_pa", "back chamber p2 [Pa]"),
    ("k_x", "pneumatics/k_x_n_per_m", "stiffness k_x [N/m]"),
    ("k_theta", "pneumatics/k_theta_nm_per_rad", "stiffness k_θ [N m/rad]"),
)
ERROR_ENTITY = "controller/tracking_error_rad"
SIGNAL_GROUP = "controller/internal"


class RerunLogger:
    """Logger for ``simulate()`` / ``runner.run(logger=...)`` that streams to Rerun.

    ``rrd``: path of a recording file to write; checked now, before any simulation, so a bad
    path fails at once (``ParameterError``). ``spawn``: start a viewer (needs the ``rerun``
    executable of rerun-sdk) and stream to it. ``connect``: URL of a running viewer, e.g.
    ``rerun+http://127.0.0.1:9876/proxy``. Any combination may be given, at least one.

    ``model``: the ``PneumaticModel`` (or MJCF path) being simulated, for the 3D scene; by
    default the model file named in the result's settings is loaded. One recording is written
    per run: ``begin`` opens it, ``end`` closes it (a second run with the same logger
    overwrites the file). ``flush_interval_s``: wall time [s] between sends while running;
    samples computed in between are sent together, as one column per entity. Each send costs
    ~0.2 ms per entity whatever its length; 0.5 s keeps a live viewer updating twice a second
    for about 1.5 % of a 10 s run's time (0.2 s cost about 3 %).
    """

    record_body_poses = True

    def __init__(
        self,
        rrd=None,
        spawn=False,
        connect=None,
        model=None,
        application_id="pneuseal",
        spawn_port=DEFAULT_PORT,
        flush_interval_s=0.5,
    ):
        if rrd is None and not spawn and not connect:
            raise ParameterError(
                "RerunLogger needs a destination: rrd=PATH, spawn=True or connect=URL"
            )
        if rrd is not None:
            check_writable(rrd)
        self.rrd = None if rrd is None else str(rrd)
        self.connect = connect
        self.model = model
        self.flush_interval_s = float(flush_interval_s)
        self.application_id = application_id
        self.spawn_url = None
        if spawn:
            try:
                # rr.spawn ignores the call unless given an enabled recording; the viewer of
                # this interpreter's environment is preferred over whatever is first on PATH.
                own = Path(sys.executable).with_name("rerun")
                rr.spawn(
                    port=spawn_port,
                    connect=False,
                    recording=rr.RecordingStream(application_id),
                    executable_path=str(own) if own.is_file() else None,
                )
            except Exception as exc:  # noqa: BLE001  the viewer binary is missing or failed to start
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                raise ParameterError(f"cannot start the Rerun viewer: {first}") from None
            self.spawn_url = f"rerun+http://127.0.0.1:{spawn_port}/proxy"
            # rr.spawn waits for the port but only warns when a viewer without a display exits.
            _probe_viewer(
                self.spawn_url,
                wait_s=SPAWN_RECHECK_S,
                what="the spawned Rerun viewer (it needs a display) is not listening",
            )
        if connect:
            _probe_viewer(connect)
        self.rec = None
        self.blueprint = None

    # -- the logger protocol ------------------------------------------------------------
    def begin(self, result):
        pmodel = self._pmodel(result)
        self._plan(pmodel, result)
        self.blueprint = self._blueprint(result)
        self.rec = rr.RecordingStream(self.application_id, send_properties=True)
        sinks = []
        if self.rrd is not None:
            sinks.append(rr.FileSink(self.rrd))
        for url in dict.fromkeys(u for u in (self.spawn_url, self.connect) if u):
            sinks.append(rr.GrpcSink(url))
        try:
            self.rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        except Exception as exc:  # noqa: BLE001  rerun raises its own types for a bad sink
            raise ParameterError(f"cannot open the Rerun recording: {exc}") from None
        self._log_static(pmodel, result)
        self._sent = 0
        self._last_send = _now()

    def chunk(self, result, start, stop):
        # Rows [0, stop) are final. Each send_columns costs ~0.1-0.2 ms whatever its length,
        # so rows are held back until flush_interval_s of wall time has passed: a live viewer
        # still updates during the run, and a 1 kHz run pays a couple of sends per second.
        if _now() - self._last_send >= self.flush_interval_s:
            self._send(result, stop)

    def _send(self, result, stop):
        start = self._sent
        self._last_send = _now()
        if stop <= start:
            return
        self._sent = stop
        self.layout.send(self.rec, result, slice(start, stop))

    def end(self, result):
        if self.rec is None:
            return
        self._send(result, result.n_samples)
        self.rec.log(
            "run/status",
            rr.TextDocument(
                f"{result.status}: {result.n_samples} samples, wall time {result.wall_time_s:.3f} s"
            ),
            static=True,
        )
        self.rec.send_property(
            "outcome", rr.AnyValues(status=result.status, samples=result.n_samples)
        )
        # disconnect() flushes and writes the file footer; the reader sees no rows without it.
        self.rec.disconnect()
        self.rec = None

    # -- setup ----------------------------------------------------------------------------
    def _pmodel(self, result):
        return load_pmodel(self.model, result)

    def _plan(self, pmodel, result):
        self.layout = RunLayout(pmodel, result)

    def _blueprint(self, result):
        units = self.layout.unit_paths
        settle_s = float(result.settings.get("settle_time_s", 0.0))

        def plot(name, leaves, **kwargs):
            return rrb.TimeSeriesView(
                origin="/units",
                name=name,
                contents=[f"/{u}/{leaf}" for u in units for leaf in leaves],
                **kwargs,
            )

        more = rrb.Tabs(
            plot("Piston position x [m]", ["state/piston_position_m"]),
            # differs from the applied force only where the model's ctrlrange/forcerange clamps it
            plot(
                "Applied and commanded force [N]",
                ["command/motor_force_n", "command/commanded_force_n"],
            ),
            plot("Stiffness k_x [N/m]", ["pneumatics/k_x_n_per_m"]),
            plot("Stiffness k_θ [N m/rad]", ["pneumatics/k_theta_nm_per_rad"]),
            plot("Controller internals", [f"{SIGNAL_GROUP}/**"]),
            rrb.TextDocumentView(origin="/run", name="Run"),
        )
        left = rrb.Vertical(
            rrb.Spatial3DView(origin="/world", name="MuJoCo scene"), more, row_shares=[2, 1]
        )
        return layout_blueprint(left, main_plots(plot, settle_s))

    def _log_static(self, pmodel, result):
        rec = self.rec
        settings = jsonable(result.settings)
        controllers = ", ".join(c.get("type", "?") for c in settings.get("controllers", []))
        rec.send_recording_name(f"{pmodel.name}: {controllers}, {settings.get('duration_s')} s")
        rec.send_property(
            "run",
            rr.AnyValues(
                model_name=pmodel.name,
                model=pmodel.source,
                units=list(result.unit_names),
                controllers=controllers,
                duration_s=float(settings.get("duration_s", 0.0)),
                control_period_s=float(settings.get("control_period_s", 0.0)),
                settings_json=json.dumps(settings),
            ),
        )
        single = len(result.unit_names) == 1

        def style(i, leaf, label):
            color = SERIES_COLORS.get(leaf) if single else None
            return {
                "names": [f"{result.unit_names[i]}: {label}"],
                **({"colors": [color]} if color else {}),
            }

        self.layout.log_static(rec, result, style)


# Colours of the single-unit plots; several units get Rerun's automatic colours.
SERIES_COLORS = {
    "state/hinge_angle_rad": (40, 110, 230),
    "reference/desired_angle_rad": (120, 120, 120),
    ERROR_ENTITY: (220, 60, 40),
    "command/motor_force_n": (40, 160, 80),
    "pneumatics/p1_front_pa": (220, 60, 40),
    "pneumatics/p2_back_pa": (30, 80, 230),
}
ERROR_LABEL = "tracking error θ_d - θ [rad]"
# The right-hand column of every blueprint (view names; the tests look them up by name).
ANGLE_VIEW = "Hinge angle θ and reference θ_d [rad]"
ERROR_VIEW = "Tracking error θ_d - θ [rad]"
SETTLED_ERROR_VIEW = "Tracking error, t >= {settle:g} s [rad]"  # after the start-up transient
FORCE_VIEW = "Motor force F_m [N]"
PRESSURE_VIEW = "Chamber pressures p1, p2 [Pa]"


def load_pmodel(model, result):
    """``model`` (a PneumaticModel, MjModel or MJCF path) or, if None, the model file named in
    the result's settings, as a PneumaticModel."""
    if model is None:
        model = result.settings.get("model")
        if not model or model.startswith("<"):
            raise ParameterError("a Rerun recording needs model= for a model built in memory")
    if isinstance(model, PneumaticModel):
        return model
    if isinstance(model, mujoco.MjModel):
        return PneumaticModel(model)
    return PneumaticModel.load(model)


def settled_range(settle_s):
    """Visible time range t >= settle_s on the sim timeline: the plot's y axis then fits the
    settled error instead of the start-up transient, which is ten times larger."""
    return rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.absolute(seconds=settle_s),
        end=rrb.TimeRangeBoundary.infinite(),
    )


def main_plots(plot, settle_s, y_ranges=None):
    """The right-hand column: angle, error (whole run | settled), force, pressures.
    ``plot(name, leaves, **view_kwargs)`` makes one TimeSeriesView; ``y_ranges`` maps a view
    name to a fixed (low, high) y range."""
    y = y_ranges or {}

    def view(name, leaves, **kwargs):
        if name in y:
            kwargs["axis_y"] = rrb.ScalarAxis(range=y[name])
        return plot(name, leaves, **kwargs)

    settled = SETTLED_ERROR_VIEW.format(settle=settle_s)
    return rrb.Vertical(
        view(ANGLE_VIEW, ["state/hinge_angle_rad", "reference/desired_angle_rad"]),
        rrb.Horizontal(
            view(ERROR_VIEW, [ERROR_ENTITY]),
            view(settled, [ERROR_ENTITY], time_ranges=settled_range(settle_s)),
            column_shares=[1, 1],
        ),
        view(FORCE_VIEW, ["command/motor_force_n"]),
        view(PRESSURE_VIEW, ["pneumatics/p1_front_pa", "pneumatics/p2_back_pa"]),
    )


def layout_blueprint(left, right):
    """Left column (3D and extras) beside the plots; panels collapsed; the time cursor follows
    the end of the data, so a finished recording opens on its last state."""
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1, 1]),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
        collapse_panels=True,
    )


def time_index(t_s):
    """A ``send_columns`` index for sample times [s]: exact integer nanoseconds (float
    seconds * 1e9 would truncate k*L to 1 ns below)."""
    ns = np.rint(np.asarray(t_s) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    return [rr.TimeColumn(TIMELINE, duration=ns)]


class RunLayout:
    """Where one run goes in a recording, under ``prefix`` ("" for a single run,
    ``runs/<label>/`` in a comparison): its units' series (``unit_paths``, ``signal_paths``)
    and its MuJoCo scene (``scene``, ``rerun.scene.Scene``). ``log_static`` writes the settings
    text, the series styles and the shapes; ``send`` the samples of a slice of the result."""

    def __init__(self, pmodel, result, prefix=""):
        self.prefix = prefix
        self.pmodel = pmodel
        self.scene = Scene(pmodel, prefix)
        self.scene.check(result)
        self.world = self.scene.world
        unit_parts = unique_parts(
            [path_part(n, f"unit{i}") for i, n in enumerate(result.unit_names)]
        )
        self.unit_paths = [f"{prefix}units/{u}" for u in unit_parts]
        self.signal_paths = [
            [
                (name, f"{unit}/{SIGNAL_GROUP}/{leaf}")
                for name, leaf in zip(
                    sig, unique_parts([path_part(n, "signal") for n in sig]), strict=True
                )
            ]
            for unit, sig in zip(self.unit_paths, result.signals, strict=False)
        ]

    def log_static(self, rec, result, style):
        """Static data: settings text, series styles, shapes. ``style(unit_index, leaf,
        label)`` gives the SeriesLines keywords (names, colors) of a unit's series."""
        settings = jsonable(result.settings)
        rec.log(
            f"{self.prefix}run/settings",
            rr.TextDocument(
                f"# {self.pmodel.name}\n\nModel file: `{self.pmodel.source}`\n\n```json\n"
                f"{json.dumps(settings, indent=2)}\n```\n",
                media_type=rr.MediaType.MARKDOWN,
            ),
            static=True,
        )
        for i, unit in enumerate(self.unit_paths):
            for _, leaf, label in SERIES_ENTITIES + ((None, ERROR_ENTITY, ERROR_LABEL),):
                rec.log(f"{unit}/{leaf}", rr.SeriesLines(**style(i, leaf, label)), static=True)
            units_of = result.signal_units[i] if result.signal_units else {}
            for name, path in self.signal_paths[i]:
                label = name + (f" [{units_of[name]}]" if name in units_of else "")
                rec.log(path, rr.SeriesLines(names=style(i, None, label)["names"]), static=True)
        self.scene.log_static(rec, result)

    def send(self, rec, result, sl):
        """Rows ``sl`` of the result: one send_columns call per entity."""
        index = time_index(result.t[sl])
        send, scalars = rec.send_columns, rr.Scalars.columns
        for i, unit in enumerate(self.unit_paths):
            for key, leaf, _ in SERIES_ENTITIES:
                send(f"{unit}/{leaf}", index, scalars(scalars=result.series[key][sl, i]))
            send(
                f"{unit}/{ERROR_ENTITY}",
                index,
                scalars(scalars=result.series["theta_ref"][sl, i] - result.series["theta"][sl, i]),
            )
            for name, path in self.signal_paths[i]:
                send(path, index, scalars(scalars=result.signals[i][name][sl]))
        self.scene.send(rec, index, result, sl)


def _probe_viewer(url, wait_s=0.0, what="no Rerun viewer reachable"):
    """Fail now if nothing listens at a viewer URL: rerun would otherwise retry in the
    background during the whole run, then wait at the end and drop the data."""
    parsed = urllib.parse.urlparse(url.split("+", 1)[-1] if url.startswith("rerun") else url)
    if not parsed.hostname:
        raise ParameterError(f"--rerun connect: {url!r} is not a URL like {DEFAULT_URL}")
    deadline = _now() + wait_s
    while True:
        try:
            socket.create_connection(
                (parsed.hostname, parsed.port or DEFAULT_PORT), timeout=2.0
            ).close()
            return
        except OSError as exc:
            if _now() >= deadline:
                raise ParameterError(f"{what} at {url} ({exc.strerror or exc})") from None
            time.sleep(0.1)


def parse_rerun_option(values):
    """``--rerun spawn`` or ``--rerun connect [URL]`` -> keyword arguments of ``RerunLogger``."""
    if not values:
        return {}
    mode, rest = values[0], values[1:]
    if mode == "spawn" and not rest:
        return {"spawn": True}
    if mode == "connect" and len(rest) <= 1:
        return {"connect": rest[0] if rest else DEFAULT_URL}
    raise ParameterError(f"--rerun takes 'spawn' or 'connect [URL]', got {' '.join(values)!r}")
