"""The real Rerun viewer, headless (Xvfb + Mesa's software Vulkan), renders our recordings.

Each test opens a recording in the viewer with ``--screenshot-to`` and checks the image per
view region of the blueprint's known layout: the 3D scene is drawn, every plot shows the
colours of its series (lines and legend entries), the text view shows text. An empty
recording, or a blueprint that puts other things (or nothing) in these regions, fails.
``scripts/setup.sh --viewer`` (run by scripts/test.sh) installs xvfb and mesa-vulkan-drivers.
About 10-30 s per screenshot with software rendering.
"""

import numpy as np
import pytest
from PIL import Image
from test_rerun import Recording

from pneuseal_mj import cli, runner
from pneuseal_mj.rerun_compare import PALETTE
from pneuseal_mj.rerun_log import ERROR_ENTITY, SERIES_COLORS, RerunLogger
from pneuseal_mj.simulation import Settings
from pneuseal_mj.viewer import WINDOW, VirtualDisplay, screenshot

pytestmark = pytest.mark.slow  # each starts Xvfb and the Rerun viewer

# The viewport between the top panel and the collapsed time panel, in logical pixels of the
# 1600 x 1000 window (measured on rerun 0.41; the PNG has twice as many pixels per side).
VIEWPORT_TOP, VIEWPORT_BOTTOM = 36, 970
INSET, TITLE = 10, 30          # keep off the view borders and the view's title bar [logical px]
COLOR_TOL = 30                 # max channel difference to count a pixel as a series colour
MIN_COLOR_PX = 80              # a legend dot alone is ~180 px at the PNG's scale
MIN_CHROMA = 0.005             # fraction of strongly coloured pixels in a 3D or line view
MIN_TEXT = 0.005               # fraction of bright (text) pixels in a text view
MIN_SETTLED_SPAN = 0.5         # the settled error fills at least half the plot's height
SETTLE_S = 2.0

# Regions (x0, x1, y0, y1) as fractions of the viewport: both blueprints put the 3D view top
# left (2/3 of the height) above tabs, and on the right four rows: angle | error, settled
# error | force | pressures (rerun_log.layout_blueprint and main_plots).
SCENE, TABS = (0, .5, 0, 2 / 3), (0, .5, 2 / 3, 1)
ANGLE, ERROR, SETTLED = (.5, 1, 0, .25), (.5, .75, .25, .5), (.75, 1, .25, .5)
FORCE, PRESSURE = (.5, 1, .5, .75), (.5, 1, .75, 1)


def crop(img, region):
    scale = img.shape[1] / WINDOW[0]
    x0, x1, y0, y1 = region
    h = VIEWPORT_BOTTOM - VIEWPORT_TOP
    X0, X1 = x0 * WINDOW[0] + INSET, x1 * WINDOW[0] - INSET
    Y0, Y1 = VIEWPORT_TOP + y0 * h + TITLE, VIEWPORT_TOP + y1 * h - INSET
    return img[int(Y0 * scale):int(Y1 * scale), int(X0 * scale):int(X1 * scale)]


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
                    failures.append(f"{name}: {n} px of colour {' or '.join(map(str, alternatives))} "
                                    f"(< {MIN_COLOR_PX})")
        elif kind == "chroma":
            f = float(((c.max(axis=-1) - c.min(axis=-1)) > 60).mean())
            if f < MIN_CHROMA:
                failures.append(f"{name}: coloured fraction {f:.4f} (< {MIN_CHROMA})")
        elif kind == "text":
            f = float((c.mean(axis=-1) > 150).mean())
            if f < MIN_TEXT:
                failures.append(f"{name}: text fraction {f:.4f} (< {MIN_TEXT})")
        elif kind == "span":
            rows = np.flatnonzero(color_mask(c[:, c.shape[1] // 2:], arg).any(axis=1))
            span = (rows[-1] - rows[0]) / len(c) if rows.size else 0.0
            if span < MIN_SETTLED_SPAN:
                failures.append(f"{name}: colour {arg} spans {span:.2f} of the height (< {MIN_SETTLED_SPAN})")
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


def comparison(rrd):
    """Expectations for a study recording, from its data: in each plot, every group of runs
    whose curves coincide (the one drawn last hides the others, and a long legend is cut off)
    shows at least one of its colours."""
    rec = Recording(rrd)
    labels = rec.static["/__properties/comparison"]["labels"]
    unit_of = {comp["SeriesLines:names"][0]: path[:-len("state/hinge_angle_rad")]
               for path, comp in rec.static.items() if path.endswith("/state/hinge_angle_rad")}

    def groups(leaf, t_min_s=0.0):
        curves = []
        for j, label in enumerate(labels):
            path = unit_of[label] + leaf
            keep = rec.times_ns(path) >= t_min_s * 1e9
            if keep.any():
                curves.append((PALETTE[j % len(PALETTE)], rec.scalars(path)[keep]))
        span = max(np.ptp(v) for _, v in curves)
        out = []   # [(values, [colours])]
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

    return [("3D scene (first run's tab)", SCENE, "chroma", None),
            ("metrics table tab", TABS, "text", None),
            ("angle", ANGLE, "colors", groups("state/hinge_angle_rad")),
            ("error", ERROR, "colors", groups(ERROR_ENTITY)),
            ("settled error", SETTLED, "colors", groups(ERROR_ENTITY, SETTLE_S)),
            ("force", FORCE, "colors", groups("command/motor_force_n")),
            ("pressures", PRESSURE, "colors", groups("pneumatics/p1_front_pa"))]


@pytest.fixture(scope="module")
def display():
    with VirtualDisplay() as d:
        yield d


def test_default_recording_in_the_viewer(tmp_path, display):
    rrd = tmp_path / "default.rrd"
    assert cli.main(["simulate", "--rrd", str(rrd), "--quiet"]) == 0   # the default run, 10 s
    png = screenshot(rrd, tmp_path / "default.png", display)
    assert Image.open(png).size == (2 * WINDOW[0], 2 * WINDOW[1])
    assert check(png, DEFAULT) == [], png


def test_study_recording_in_the_viewer(tmp_path, display, fig4_rrd):
    png = screenshot(fig4_rrd["rrd"], tmp_path / "fig4.png", display)
    expectations = comparison(fig4_rrd["rrd"])
    assert len(expectations[2][3]) >= 3   # TDE, the paper's ESO and the stable ESO are distinct
    assert check(png, expectations) == [], png


def test_an_empty_recording_fails_the_check(tmp_path, display):
    # The default blueprint without any data: every region of the layout must fail.
    class BlueprintOnly(RerunLogger):
        def _log_static(self, pmodel, result):
            pass

        def _send(self, result, stop):
            pass

    rrd = tmp_path / "empty.rrd"
    runner.run(settings=Settings(duration_s=0.1), logger=BlueprintOnly(rrd=rrd))
    png = screenshot(rrd, tmp_path / "empty.png", display)
    failures = check(png, DEFAULT)
    assert len(failures) == sum(len(arg) if kind == "colors" else 1 for _, _, kind, arg in DEFAULT), failures
