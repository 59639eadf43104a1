"""The real Rerun viewer, headless (Mesa's software Vulkan), renders our recordings.

Each test opens a recording in one headless viewer (``rerun.viewer.Viewer``, one process per
test module) and checks its screenshot per
view region of the blueprint's known layout: the 3D scene is drawn, every plot shows the
colours of its series (lines and legend entries), the text view shows text. An empty
recording, or a blueprint that puts other things (or nothing) in these regions, fails.
Each data view of the default recording is also checked against the run's own samples
(``curve``): the series' colour spans the plot's time axis and follows the expected curve.
A recording truncated to its first samples, one of constant series and one with swapped
entity paths must each fail every data view's curve check (negative controls).
``scripts/setup.sh --viewer`` (run by scripts/test.sh) installs mesa-vulkan-drivers.
About 1-2 s per screenshot with software rendering, plus the viewer's start.
"""

import numpy as np
import pytest
from PIL import Image
from test_rerun import Recording

from pneuseal_mj import cli, runner
from pneuseal_mj.rerun import viewer as viewer_module
from pneuseal_mj.rerun.compare import PALETTE
from pneuseal_mj.rerun.log import ERROR_ENTITY, SERIES_COLORS, RerunLogger
from pneuseal_mj.rerun.viewer import WINDOW, Viewer, ViewerError
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

pytestmark = pytest.mark.slow  # the real Rerun viewer, on a software rasteriser

# The viewport between the top panel and the collapsed time panel, in logical pixels of the
# 1600 x 1000 window (measured on rerun 0.41; one PNG pixel per logical pixel).
VIEWPORT_TOP, VIEWPORT_BOTTOM = 36, 970
INSET, TITLE = 10, 30  # keep off the view borders and the view's title bar [logical px]
COLOR_TOL = 30  # max channel difference to count a pixel as a series colour
# A legend dot alone is ~45 px (measured: 44-70 px of a fig4 colour that shows in the legend
# only); the empty recording has 0 px of every colour.
MIN_COLOR_PX = 20
MIN_CHROMA = 0.005  # fraction of strongly coloured pixels in a 3D or line view
MIN_TEXT = 0.005  # fraction of bright (text) pixels in a text view
MIN_SETTLED_SPAN = 0.5  # the settled error fills at least half the plot's height
SETTLE_S = 2.0

# Regions (x0, x1, y0, y1) as fractions of the viewport: both blueprints put the 3D view top
# left (2/3 of the height) above tabs, and on the right four rows: angle | error, settled
# error | force | pressures (rerun_log.layout_blueprint and main_plots).
SCENE, TABS = (0, 0.5, 0, 2 / 3), (0, 0.5, 2 / 3, 1)
ANGLE, ERROR, SETTLED = (0.5, 1, 0, 0.25), (0.5, 0.75, 0.25, 0.5), (0.75, 1, 0.25, 0.5)
FORCE, PRESSURE = (0.5, 1, 0.5, 0.75), (0.5, 1, 0.75, 1)


def crop(img, region):
    scale = img.shape[1] / WINDOW[0]
    x0, x1, y0, y1 = region
    h = VIEWPORT_BOTTOM - VIEWPORT_TOP
    X0, X1 = x0 * WINDOW[0] + INSET, x1 * WINDOW[0] - INSET
    Y0, Y1 = VIEWPORT_TOP + y0 * h + TITLE, VIEWPORT_TOP + y1 * h - INSET
    return img[int(Y0 * scale) : int(Y1 * scale), int(X0 * scale) : int(X1 * scale)]


def color_mask(c, rgb):
    return np.abs(c - np.asarray(rgb)).max(axis=-1) <= COLOR_TOL


def check(png, expectations):
    """Failures (strings) of ``expectations``: (name, region, kind, argument) with kind
    "colors" (each entry, a colour or a list of alternative colours, has >= MIN_COLOR_PX
    pixels), "chroma", "text" or "span": in the
    right half of the plot (the later half of its time range, away from the legend), the rows
    holding the colour cover >= MIN_SETTLED_SPAN of the height. A plot over the whole run
    fails that: its scale is set by the start-up transient, ~20 x the later error."""
    img = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
    failures = []
    if img.std() < 10:
        failures.append(f"blank image (std {img.std():.1f})")
    for name, region, kind, arg in expectations:
        c = crop(img, region)
        if kind == "colors":
            for alternatives in arg:
                alternatives = [alternatives] if isinstance(alternatives[0], int) else alternatives
                n = max(int(color_mask(c, rgb).sum()) for rgb in alternatives)
                if n < MIN_COLOR_PX:
                    failures.append(
                        f"{name}: {n} px of colour {' or '.join(map(str, alternatives))} "
                        f"(< {MIN_COLOR_PX})"
                    )
        elif kind == "chroma":
            f = float(((c.max(axis=-1) - c.min(axis=-1)) > 60).mean())
            if f < MIN_CHROMA:
                failures.append(f"{name}: coloured fraction {f:.4f} (< {MIN_CHROMA})")
        elif kind == "text":
            f = float((c.mean(axis=-1) > 150).mean())
            if f < MIN_TEXT:
                failures.append(f"{name}: text fraction {f:.4f} (< {MIN_TEXT})")
        elif kind == "span":
            rows = np.flatnonzero(color_mask(c[:, c.shape[1] // 2 :], arg).any(axis=1))
            span = (rows[-1] - rows[0]) / len(c) if rows.size else 0.0
            if span < MIN_SETTLED_SPAN:
                failures.append(
                    f"{name}: colour {arg} spans {span:.2f} of the height (< {MIN_SETTLED_SPAN})"
                )
    return failures


# Curve checks (``curve``). The plot is cut into SEGMENTS slices across its width; in each the
# rows the series' colour covers must match the range of the expected values of that slice
# under one affine value -> row map (fitted, 4 iterations without the outliers), within
# ROW_TOL of the view's height. The viewer draws one averaged value per pixel column when
# zoomed out, so the expected values are the samples averaged per pixel column first. The
# matched fraction counts the slices where the colour shows: a legend hides part of a small
# plot (half of the tracking error's), and a hidden slice says nothing either way.
# Measured (rerun 0.41, headless, software rendering), the default recording: matched 0.78
# (force) to 0.91 of the visible slices, time extent 0.90-0.99 of the view's width, fitted
# span 0.22 (force) to 0.90 of the height. The negative controls: truncated to 3 samples,
# matched <= 0.15 or span 0.000 (the angle: all 15 visible slices matched, of a curve spanning
# 0.000); constant, span <= 0.002 or no colour at all; swapped, matched <= 0.45 (the error, the
# command's shape with its spikes; 0.35 the angle). So MIN_FIT sits between 0.45 and 0.78,
# MIN_SPAN between 0.002 and 0.22; the extent alone catches a series that stops early on a
# longer timeline (the truncated settled error: 0).
SEGMENTS = 40
ROW_TOL = 0.05
MIN_FIT = 0.6  # fraction of the visible slices matched
MIN_WIDTH = 0.85  # the series spans this fraction of the view's width
MIN_SPAN = 0.15  # the fitted curve spans this fraction of the view's height


def crop_plot(img, region):
    """``crop`` up to the view's right border: the time axis ends there."""
    scale = img.shape[1] / WINDOW[0]
    x0, x1, y0, y1 = region
    h = VIEWPORT_BOTTOM - VIEWPORT_TOP
    return img[
        int((VIEWPORT_TOP + y0 * h + TITLE) * scale) : int((VIEWPORT_TOP + y1 * h - INSET) * scale),
        int((x0 * WINDOW[0] + INSET) * scale) : int((x1 * WINDOW[0] - 2) * scale),
    ]


def curve(mask, t, v):
    """(time extent, fraction of the visible slices matched, fitted span) of the colour
    ``mask`` (rows, columns) against the expected series ``v`` at times ``t``."""
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size < SEGMENTS:
        return cols.size / mask.shape[1], 0.0, 0.0
    c0, c1 = cols[0], cols[-1] + 1
    px = np.clip(((t - t[0]) / (t[-1] - t[0]) * (c1 - c0)).astype(int), 0, c1 - c0 - 1)
    count = np.bincount(px, minlength=c1 - c0)
    mean = np.bincount(px, weights=v, minlength=c1 - c0) / np.maximum(count, 1)
    seg = np.arange(c1 - c0) * SEGMENTS // (c1 - c0)
    rows = np.full((SEGMENTS, 2), np.nan)
    vals = np.full((SEGMENTS, 2), np.nan)
    for j in range(SEGMENTS):
        in_seg = seg == j
        r = np.flatnonzero(mask[:, c0:c1][:, in_seg].any(axis=1))
        if r.size and count[in_seg].any():
            m = mean[in_seg][count[in_seg] > 0]
            rows[j], vals[j] = (r.min(), r.max()), (m.max(), m.min())
    has = ~np.isnan(rows[:, 0])
    A = np.column_stack([vals[has].ravel(), np.ones(2 * has.sum())])
    y = rows[has].ravel()
    tol = ROW_TOL * mask.shape[0]
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    for _ in range(4):
        inliers = np.abs(A @ coef - y) <= tol
        if inliers.sum() < 2:
            break
        coef = np.linalg.lstsq(A[inliers], y[inliers], rcond=None)[0]
    ok = (np.abs(A @ coef - y) <= tol).reshape(-1, 2).all(axis=1)
    span = abs(coef[0]) * (np.nanmax(vals) - np.nanmin(vals)) / mask.shape[0]
    return (c1 - c0) / mask.shape[1], ok.sum() / has.sum(), span


def curve_failures(png, t, series, views):
    """Failures of ``views`` (name, region, colour, series key or "error", t_min [s]) against
    the run's samples: times ``t`` [s] and ``series`` {key: values} (an npz or result.series)."""
    img = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
    get = lambda k: np.asarray(series[k]).reshape(len(t), -1)[:, 0]  # noqa: E731
    failures = []
    for name, region, rgb, key, t_min in views:
        v = get("theta_ref") - get("theta") if key == "error" else get(key)
        keep = t >= t_min
        width, fit, span = curve(color_mask(crop_plot(img, region), rgb), t[keep], v[keep])
        if width < MIN_WIDTH or fit < MIN_FIT or span < MIN_SPAN:
            failures.append(
                f"{name}: time extent {width:.2f}, matched slices {fit:.2f}, span {span:.2f}"
            )
    return failures


RED, BLUE = SERIES_COLORS[ERROR_ENTITY], SERIES_COLORS["pneumatics/p2_back_pa"]
DEFAULT = [
    ("3D scene", SCENE, "chroma", None),
    ("piston position tab", TABS, "chroma", None),
    ("angle", ANGLE, "colors", [SERIES_COLORS["state/hinge_angle_rad"]]),
    ("error", ERROR, "colors", [RED]),
    ("settled error", SETTLED, "colors", [RED]),
    ("settled error scale", SETTLED, "span", RED),
    ("force", FORCE, "colors", [SERIES_COLORS["command/motor_force_n"]]),
    ("pressures", PRESSURE, "colors", [SERIES_COLORS["pneumatics/p1_front_pa"], BLUE]),
]
DATA_VIEWS = [  # the default recording's data views, for ``curve_failures``
    ("angle", ANGLE, SERIES_COLORS["state/hinge_angle_rad"], "theta", 0.0),
    ("error", ERROR, RED, "error", 0.0),
    ("settled error", SETTLED, RED, "error", SETTLE_S),
    ("force", FORCE, SERIES_COLORS["command/motor_force_n"], "force", 0.0),
    ("pressure p1", PRESSURE, SERIES_COLORS["pneumatics/p1_front_pa"], "p1", 0.0),
    ("pressure p2", PRESSURE, BLUE, "p2", 0.0),
]


def comparison(rrd):
    """Expectations for a study recording, from its data: in each plot, every group of runs
    whose curves coincide (the one drawn last hides the others, and a long legend is cut off)
    shows at least one of its colours."""
    rec = Recording(rrd)
    labels = rec.static["/__properties/comparison"]["labels"]
    unit_of = {
        comp["SeriesLines:names"][0]: path[: -len("state/hinge_angle_rad")]
        for path, comp in rec.static.items()
        if path.endswith("/state/hinge_angle_rad")
    }

    def groups(leaf, t_min_s=0.0):
        curves = []
        for j, label in enumerate(labels):
            path = unit_of[label] + leaf
            keep = rec.times_ns(path) >= t_min_s * 1e9
            if keep.any():
                curves.append((PALETTE[j % len(PALETTE)], rec.scalars(path)[keep]))
        span = max(np.ptp(v) for _, v in curves)
        out = []  # [(values, [colours])]
        for color, v in curves:
            for values, colors in out:
                # coincide: within 1e-3 of the plot's span (under half a pixel of its height)
                # on 90 % of the samples, e.g. two runs that differ only at start-up
                if len(values) == len(v) and np.mean(np.abs(values - v) <= 1e-3 * span) >= 0.9:
                    colors.append(color)
                    break
            else:
                out.append((v, [color]))
        return [colors for _, colors in out]

    return [
        ("3D scene (first run's tab)", SCENE, "chroma", None),
        ("metrics table tab", TABS, "text", None),
        ("angle", ANGLE, "colors", groups("state/hinge_angle_rad")),
        ("error", ERROR, "colors", groups(ERROR_ENTITY)),
        ("settled error", SETTLED, "colors", groups(ERROR_ENTITY, SETTLE_S)),
        ("force", FORCE, "colors", groups("command/motor_force_n")),
        ("pressures", PRESSURE, "colors", groups("pneumatics/p1_front_pa")),
    ]


@pytest.fixture(scope="module")
def viewer():
    with Viewer() as v:
        yield v


def test_default_recording_in_the_viewer(tmp_path, viewer):
    rrd, npz = tmp_path / "default.rrd", tmp_path / "default.npz"
    # the default run, 10 s
    assert cli.main(["simulate", "--rrd", str(rrd), "--out", str(npz), "--quiet"]) == 0
    png = viewer.screenshot(rrd, tmp_path / "default.png")
    assert Image.open(png).size == WINDOW
    assert check(png, DEFAULT) == [], png
    z = load_npz(npz)
    assert curve_failures(png, z["t"], z, DATA_VIEWS) == [], png


class _Doctored:
    """A result whose series are replaced (the rest is the run's)."""

    def __init__(self, result, series):
        self._result, self.series = result, series

    def __getattr__(self, name):
        return getattr(self._result, name)


class NegativeControl(RerunLogger):
    """Records a run wrongly: "truncated" (its first 3 samples only), "constant" (every series
    held at its first value) or "swapped" (angle and force, p1 and p2 under each other's paths)."""

    def __init__(self, how, **kwargs):
        super().__init__(**kwargs)
        self.how = how

    def _send(self, result, stop):
        if self.how == "truncated":
            return super()._send(result, min(stop, 3))
        series = dict(result.series)
        if self.how == "constant":
            series = {k: np.broadcast_to(v[:1], v.shape) for k, v in series.items()}
        else:
            for a, b in (("theta", "force"), ("p1", "p2")):
                series[a], series[b] = result.series[b], result.series[a]
        return super()._send(_Doctored(result, series), stop)


@pytest.mark.parametrize("how", ["truncated", "constant", "swapped"])
def test_negative_controls_fail_every_data_view(tmp_path, viewer, how):
    # Each control fails every data view; the measured margins are above SEGMENTS.
    rrd = tmp_path / f"{how}.rrd"
    result = runner.run(logger=NegativeControl(how, rrd=rrd))  # the default run, 10 s
    png = viewer.screenshot(rrd, tmp_path / f"{how}.png")
    failures = curve_failures(png, result.t, result.series, DATA_VIEWS)
    assert [f.split(":")[0] for f in failures] == [name for name, *_ in DATA_VIEWS], failures


def test_study_recording_in_the_viewer(tmp_path, viewer, fig4_rrd):
    png = viewer.screenshot(fig4_rrd["rrd"], tmp_path / "fig4.png")
    expectations = comparison(fig4_rrd["rrd"])
    assert len(expectations[2][3]) >= 3  # TDE, the paper's ESO and the stable ESO are distinct
    assert check(png, expectations) == [], png


def test_an_empty_recording_fails_the_check(tmp_path, viewer):
    # The default blueprint without any data: every region of the layout must fail.
    class BlueprintOnly(RerunLogger):
        def _log_static(self, pmodel, result):
            pass

        def _send(self, result, stop):
            pass

    rrd = tmp_path / "empty.rrd"
    runner.run(settings=Settings(duration_s=0.1), logger=BlueprintOnly(rrd=rrd))
    png = viewer.screenshot(rrd, tmp_path / "empty.png")
    failures = check(png, DEFAULT)
    assert len(failures) == sum(
        len(arg) if kind == "colors" else 1 for _, _, kind, arg in DEFAULT
    ), failures


def test_a_missing_recording_is_named_and_nothing_is_written(tmp_path, viewer):
    png = tmp_path / "missing.png"
    with pytest.raises(ViewerError, match="no recording at .*nowhere.rrd"):
        viewer.screenshot(tmp_path / "nowhere.rrd", png)
    assert not png.exists()


def test_a_viewer_that_does_not_start_raises_viewer_error(monkeypatch):
    # an executable that exits at once, as a viewer without a graphics adapter does
    monkeypatch.setattr(viewer_module, "viewer_executable", lambda: "/bin/false")
    with pytest.raises(ViewerError, match="exited with status 1 at start-up"):
        with Viewer():
            pass
