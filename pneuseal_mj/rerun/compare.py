"""One Rerun recording that compares labelled runs: their curves overlaid in the same plots.

``write_comparison(path, runs, metrics=None)`` takes ``(label, SimulationResult)`` pairs (any
number, e.g. the runs of a study or a chosen subset of a sweep) and, optionally, a table of
metrics (one dict per row, e.g. one per run of a sweep, not necessarily the runs given). Used by
``pneuseal reproduce STUDY --rrd DIR``; the legend of every plot names the runs by their labels.

Entity tree (time series on the "sim" timeline, as in a single-run recording):

    runs/<label>/units/<unit>/...    the run's series, laid out as by ``rerun.log.RerunLogger``
    runs/<label>/world/...           the run's MuJoCo scene; poses from the recorded joint
                                     positions when the run did not record them
    runs/<label>/run/settings, status
    comparison/runs                  text: index, label, status and length of every run
    metrics/table                    text: the metrics table, if given
    metrics/columns/<column>         bar chart of a numeric column, one bar per table row

The default blueprint has the single-run layout: on the right the hinge angles (with the
reference), the tracking errors over the whole run and over t >= settle time, the motor forces
and the chamber pressures of all runs overlaid, one colour per run; on the left one 3D tab per
run (only the tab shown is drawn) above tabs with the metrics, the run list and the pistons'
positions. When some runs stopped early (diverged) and others completed, the y ranges are
fixed to the completed runs' values, since a diverging run's last samples would otherwise set
every plot's scale.
"""

import dataclasses
import math

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..errors import ParameterError
from ..files import check_writable
from ..simulation import SimulationResult
from .log import (
    ANGLE_VIEW,
    ERROR_VIEW,
    FORCE_VIEW,
    PRESSURE_VIEW,
    SETTLED_ERROR_VIEW,
    RunLayout,
    layout_blueprint,
    load_pmodel,
    main_plots,
)
from .scene import body_poses, path_part, unique_parts

# One colour per run (matplotlib's tab10), repeated past ten runs.
PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
REFERENCE_COLOR = (230, 0, 230)  # magenta, as in the reproduction figures
Y_MARGIN = 0.05  # fraction of the data span added on each side of a fixed y range

REFERENCE = "reference/desired_angle_rad"
SERIES_SUFFIX = {"pneumatics/p1_front_pa": " p1", "pneumatics/p2_back_pa": " p2"}


def run_color(j):
    return PALETTE[j % len(PALETTE)]


def _lighter(rgb, f=0.5):
    return tuple(int(c + f * (255 - c) + 0.5) for c in rgb)


def _check_runs(runs):
    runs = list(runs)
    if not runs:
        raise ParameterError("a comparison recording needs at least one run")
    labels = []
    for item in runs:
        if not (
            isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], SimulationResult)
        ):
            raise ParameterError("runs must be (label, SimulationResult) pairs")
        label = str(item[0])
        if not label.strip():
            raise ParameterError("every run needs a non-empty label")
        labels.append(label)
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise ParameterError(f"run labels must be unique (they name the curves); repeated: {dup}")
    return labels, [r for _, r in runs]


def _numeric(values):
    ok = all(
        v is None
        or (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool))
        for v in values
    )
    return ok and any(v is not None and math.isfinite(float(v)) for v in values)


def _fmt(v):
    if v is None:
        return "n/a"
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}" if math.isfinite(v) else "n/a"
    return str(v).replace("|", "\\|")


def _markdown_table(rows, columns):
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _metric_columns(metrics, axis):
    columns = list(dict.fromkeys(k for row in metrics for k in row))
    numeric = [c for c in columns if c != axis and _numeric([r.get(c) for r in metrics])]
    if axis is not None and not (axis in columns and _numeric([r.get(axis) for r in metrics])):
        raise ParameterError(f"metrics axis {axis!r} is not a numeric column of the metrics table")
    return columns, numeric


def _span(arrays):
    """(low, high) over the arrays, with a margin; None when they hold no finite value."""
    vals = [a[np.isfinite(a)] for a in arrays]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    lo, hi = min(float(v.min()) for v in vals), max(float(v.max()) for v in vals)
    pad = Y_MARGIN * (hi - lo) if hi > lo else max(abs(hi), 1e-12) * Y_MARGIN
    return (lo - pad, hi + pad)


def _y_ranges(results, settle_s):
    """Fixed y ranges from the completed runs when some others stopped early; else none."""
    done = [r for r in results if r.status == "completed"]
    if not done or len(done) == len(results):
        return {}
    settled = [r.error[r.t >= settle_s] for r in done]
    spans = {
        ANGLE_VIEW: _span([r.theta for r in done] + [r.theta_ref for r in done]),
        ERROR_VIEW: _span([r.error for r in done]),
        SETTLED_ERROR_VIEW.format(settle=settle_s): _span(settled),
        FORCE_VIEW: _span([r.force for r in done]),
        PRESSURE_VIEW: _span([r.p1 for r in done] + [r.p2 for r in done]),
    }
    return {k: v for k, v in spans.items() if v is not None}


def _same_reference(results):
    """Whether every run tracked the same trajectories (by their settings: runs with other
    sample periods hold other samples of the same function)."""
    refs = [r.settings.get("references") for r in results]
    return refs[0] is not None and all(ref == refs[0] for ref in refs)


def write_comparison(
    path,
    runs,
    metrics=None,
    metrics_axis=None,
    title=None,
    model=None,
    settle_time_s=None,
    application_id="pneuseal-compare",
):
    """Write one .rrd comparing ``runs``, a sequence of ``(label, SimulationResult)``.

    ``metrics``: optional list of dicts (table rows); every numeric column becomes a bar chart
    with one bar per row, against the row index or, with ``metrics_axis``, against that
    column's values (a sweep's grid axis). ``model``: the PneumaticModel (or MJCF path) of all
    runs; by default each run's model file from its settings. ``settle_time_s``: start of the
    settled-error view (default: the first run's settle time). Returns ``path``.
    """
    check_writable(path)
    labels, results = _check_runs(runs)
    metrics = [dict(r) for r in metrics] if metrics else []
    columns, numeric = _metric_columns(metrics, metrics_axis) if metrics else ([], [])
    settle_s = float(
        results[0].settings.get("settle_time_s", 0.0) if settle_time_s is None else settle_time_s
    )
    models = {}
    layouts = []
    for label, part, r in zip(
        labels, unique_parts([path_part(lab, "run") for lab in labels]), results, strict=True
    ):
        key = id(model) if model is not None else r.settings.get("model")
        if key not in models:
            models[key] = load_pmodel(model, r)
        pmodel = models[key]
        if r.xpos is None:
            poses = body_poses(pmodel, r)
            if poses is not None:
                r = dataclasses.replace(r, xpos=poses[0], xquat=poses[1])
        layouts.append((label, RunLayout(pmodel, r, prefix=f"runs/{part}/"), r))

    one_reference = _same_reference(results)
    blueprint = _blueprint(
        layouts, settle_s, _y_ranges(results, settle_s), metrics, numeric, one_reference
    )
    rec = rr.RecordingStream(application_id, send_properties=True)
    try:
        rec.save(str(path), default_blueprint=blueprint)
    except Exception as exc:  # noqa: BLE001  rerun raises its own types for a bad path
        raise ParameterError(f"cannot open the Rerun recording {path}: {exc}") from None
    try:
        rec.send_recording_name(title or f"comparison of {len(layouts)} runs")
        rec.send_property(
            "comparison",
            rr.AnyValues(
                labels=labels,
                statuses=[r.status for r in results],
                samples=[r.n_samples for r in results],
            ),
        )
        for j, (label, layout, r) in enumerate(layouts):
            multi = len(r.unit_names) > 1
            layout.log_static(
                rec, r, _styler(label, j, r.unit_names, multi, one_reference and j == 0)
            )
            rec.log(
                f"{layout.prefix}run/status",
                rr.TextDocument(
                    f"{r.status}: {r.n_samples} samples, wall time {r.wall_time_s:.3f} s"
                ),
                static=True,
            )
            if r.n_samples:
                layout.send(rec, r, slice(0, r.n_samples))
        rows = [
            {
                "index": j,
                "run": label,
                "status": r.status,
                "samples": r.n_samples,
                "t_end_s": float(r.t[-1]) if r.n_samples else None,
            }
            for j, (label, _, r) in enumerate(layouts)
        ]
        rec.log(
            "comparison/runs",
            rr.TextDocument(
                (f"# {title}\n\n" if title else "") + _markdown_table(rows, list(rows[0])),
                media_type=rr.MediaType.MARKDOWN,
            ),
            static=True,
        )
        if metrics:
            rec.log(
                "metrics/table",
                rr.TextDocument(
                    _markdown_table(metrics, columns), media_type=rr.MediaType.MARKDOWN
                ),
                static=True,
            )
            axis = None if metrics_axis is None else _column(metrics, metrics_axis)
            bars = {"abscissa": axis} if axis is not None else {}
            for col, entity in zip(numeric, _metric_paths(numeric), strict=False):
                rec.log(entity, rr.BarChart(_column(metrics, col), **bars), static=True)
    finally:
        rec.disconnect()  # flushes and writes the footer; a reader sees no rows without it
    return path


def _metric_paths(columns):
    return [
        f"metrics/columns/{part}"
        for part in unique_parts([path_part(c, "metric") for c in columns])
    ]


def _column(rows, col):
    return np.array(
        [np.nan if r.get(col) is None else float(r[col]) for r in rows], dtype=np.float64
    )


def _styler(label, j, unit_names, multi, reference_shown):
    color = run_color(j)

    def style(i, leaf, name):
        who = f"{label}: {unit_names[i]}" if multi else label
        if leaf is None:  # a controller internal
            return {"names": [f"{who}: {name}"]}
        if leaf == REFERENCE:
            if reference_shown:
                return {
                    "names": ["desired θ_d" + (f" ({unit_names[i]})" if multi else "")],
                    "colors": [REFERENCE_COLOR],
                }
            return {"names": [f"{who}: desired θ_d"], "colors": [_lighter(color)]}
        c = _lighter(color) if leaf == "pneumatics/p2_back_pa" else color
        return {"names": [who + SERIES_SUFFIX.get(leaf, "")], "colors": [c]}

    return style


def _blueprint(layouts, settle_s, y_ranges, metrics, numeric, one_reference):
    def plot(name, leaves, **kwargs):
        contents = [
            f"/{u}/{leaf}"
            for j, (_, lay, _) in enumerate(layouts)
            for u in lay.unit_paths
            for leaf in leaves
            if leaf != REFERENCE or not one_reference or j == 0
        ]
        return rrb.TimeSeriesView(origin="/runs", name=name, contents=contents, **kwargs)

    scenes = rrb.Tabs(
        *[
            rrb.Spatial3DView(origin=f"/{lay.world}", name=f"3D: {label}")
            for label, lay, _ in layouts
        ],
        active_tab=0,
    )
    extras = []
    if metrics:
        extras.append(rrb.TextDocumentView(origin="/metrics/table", name="Metrics"))
    extras.append(rrb.TextDocumentView(origin="/comparison/runs", name="Runs"))
    extras += [
        rrb.BarChartView(origin=f"/{entity}", name=col)
        for col, entity in zip(numeric, _metric_paths(numeric), strict=False)
    ]
    extras.append(plot("Piston position x [m]", ["state/piston_position_m"]))
    left = rrb.Vertical(scenes, rrb.Tabs(*extras, active_tab=0), row_shares=[2, 1])
    return layout_blueprint(left, main_plots(plot, settle_s, y_ranges))
