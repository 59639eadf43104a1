"""Comparison recordings (rerun.compare) and `pneuseal reproduce --rrd`, read back through rerun."""

from collections import defaultdict

import numpy as np
import pytest
from test_rerun import Recording, _assert_f32_close

from pneuseal_mj import cli, runner, studies
from pneuseal_mj.errors import ParameterError, SimulationError
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.rerun.compare import PALETTE, REFERENCE_COLOR, body_poses, write_comparison
from pneuseal_mj.rerun.log import SERIES_ENTITIES, RerunLogger
from pneuseal_mj.simulation import Settings

# The comparison's settled-error view starts at the first run's settle time: 0.6 s, after the
# paper ESO's collapse (~0.53 s), with 400 samples of each completed run in view.
DURATION_S = 1.0
SETTLE_S = 0.6
SETTLED_VIEW = f"Tracking error, t >= {SETTLE_S:g} s [rad]"
STUDY_SETTLE_S = 2.0  # the studies' metrics window (their Settings' default)


def blueprint_views(rec):
    """Display name -> {class, origin, contents, time_ranges, y_range} of every view."""
    parts = defaultdict(dict)
    for ch in rec.blueprint_store.stream():
        rb = ch.to_record_batch()
        for name in rb.schema.names:
            if ":" in name and not name.startswith("rerun."):
                parts[ch.entity_path][name] = rb.column(name).to_pylist()[0]
    parts = dict(parts)
    views = {}
    for path, comp in parts.items():
        if "ViewBlueprint:display_name" in comp:
            views[comp["ViewBlueprint:display_name"][0]] = {
                "class": comp["ViewBlueprint:class_identifier"][0],
                "origin": comp["ViewBlueprint:space_origin"][0],
                "contents": parts.get(path + "/ViewContents", {}).get("ViewContents:query", []),
                "time_ranges": parts.get(path + "/VisibleTimeRanges", {}).get(
                    "VisibleTimeRanges:ranges"
                ),
                "y_range": (parts.get(path + "/ScalarAxis", {}).get("ScalarAxis:range") or [None])[
                    0
                ],
            }
    return views, parts


def _run(controller, options, settings=None):
    try:
        return runner.run(
            controller=controller,
            controller_options=options,
            settings=settings or Settings(duration_s=DURATION_S, settle_time_s=SETTLE_S),
        )
    except SimulationError as exc:
        return exc.result


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    runs = [
        ("TDE", _run("tde", {})),
        ("ESO paper tau_o 1/30", _run("eso", {"tau_o": 1 / 30})),  # collapses at ~0.53 s
        ("TDE + learning, gamma 0.1", _run("tde-learning", {"gamma": 0.1})),
    ]
    assert runs[1][1].status != "completed" and 0 < runs[1][1].t[-1] < SETTLE_S
    metrics = [
        {
            "run": label,
            "status": r.status,
            **{k: v for k, v in r.metrics(0.0)[0].items() if k != "unit"},
        }
        for label, r in runs
    ]
    path = tmp_path_factory.mktemp("cmp") / "cmp.rrd"
    write_comparison(path, runs, metrics=metrics, title="test comparison")
    return Recording(path), runs, metrics


SAFE = {
    "TDE": "TDE",
    "ESO paper tau_o 1/30": "ESO_paper_tau_o_1_30",
    "TDE + learning, gamma 0.1": "TDE_learning_gamma_0_1",
}


def test_every_run_is_a_subtree_with_all_its_samples(compared):
    rec, runs, _ = compared
    for label, r in runs:
        unit = f"/runs/{SAFE[label]}/units/sea"
        for key, leaf, _ in SERIES_ENTITIES:
            assert len(rec.times_ns(f"{unit}/{leaf}")) == r.n_samples, (label, leaf)
            _assert_f32_close(rec.scalars(f"{unit}/{leaf}"), r.series[key][:, 0])
        _assert_f32_close(rec.scalars(f"{unit}/controller/tracking_error_rad"), r.error[:, 0])
        np.testing.assert_array_equal(
            rec.times_ns(f"{unit}/state/hinge_angle_rad"), np.rint(r.t * 1e9).astype(np.int64)
        )
        for name, values in r.signals[0].items():
            _assert_f32_close(rec.scalars(f"{unit}/controller/internal/{name}"), values)
        assert rec.static[f"/runs/{SAFE[label]}/run/status"]["TextDocument:text"][0].startswith(
            r.status
        )
    # the runs differ, so a swapped subtree would be caught
    assert not np.allclose(runs[0][1].force[:100], runs[2][1].force[:100])


def test_legend_names_are_the_run_labels_one_colour_per_run(compared):
    rec, runs, _ = compared
    for j, (label, _) in enumerate(runs):
        unit = f"/runs/{SAFE[label]}/units/sea"
        for leaf, name in (
            ("state/hinge_angle_rad", label),
            ("controller/tracking_error_rad", label),
            ("command/motor_force_n", label),
            ("pneumatics/p1_front_pa", label + " p1"),
            ("pneumatics/p2_back_pa", label + " p2"),
        ):
            style = rec.static[f"{unit}/{leaf}"]
            assert style["SeriesLines:names"] == [name]
            rgba = style["SeriesLines:colors"][0]
            rgb = ((rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255)
            if leaf != "pneumatics/p2_back_pa":  # p2 is a lighter shade of the run's colour
                assert rgb == PALETTE[j], (label, leaf)
    # one shared reference, drawn once, in its own colour
    ref = rec.static["/runs/TDE/units/sea/reference/desired_angle_rad"]
    assert ref["SeriesLines:names"] == ["desired θ_d"]
    assert ((ref["SeriesLines:colors"][0] >> 8) & 0xFFFFFF) == (
        REFERENCE_COLOR[0] << 16 | REFERENCE_COLOR[1] << 8 | REFERENCE_COLOR[2]
    )


def test_blueprint_overlays_the_runs_and_has_a_3d_tab_per_run(compared):
    rec, runs, _ = compared
    assert len(rec.blueprints) == 1
    views, _ = blueprint_views(rec)
    paths = [f"/runs/{SAFE[label]}/units/sea" for label, _ in runs]
    expect = {
        "Hinge angle θ and reference θ_d [rad]": ["state/hinge_angle_rad"],
        "Tracking error θ_d - θ [rad]": ["controller/tracking_error_rad"],
        SETTLED_VIEW: ["controller/tracking_error_rad"],
        "Motor force F_m [N]": ["command/motor_force_n"],
        "Chamber pressures p1, p2 [Pa]": ["pneumatics/p1_front_pa", "pneumatics/p2_back_pa"],
    }
    for name, leaves in expect.items():
        v = views[name]
        assert v["class"] == "TimeSeries"
        assert {f"{p}/{leaf}" for p in paths for leaf in leaves} <= set(v["contents"]), name
    angle = views["Hinge angle θ and reference θ_d [rad]"]["contents"]
    assert [c for c in angle if "reference" in c] == [f"{paths[0]}/reference/desired_angle_rad"]
    for label, _ in runs:
        assert views[f"3D: {label}"] == {
            "class": "3D",
            "origin": f"/runs/{SAFE[label]}/world",
            "contents": ["$origin/**"],
            "time_ranges": None,
            "y_range": None,
        }
    assert views["Metrics"]["origin"] == "/metrics/table"
    assert views["rms_error_rad"]["class"] == "BarChart"


def test_settled_error_view_and_y_ranges_from_the_completed_runs(compared):
    rec, runs, _ = compared
    views, _ = blueprint_views(rec)
    settled = views[SETTLED_VIEW]
    assert settled["time_ranges"] == [
        {"timeline": "sim", "range": {"start": int(SETTLE_S * 1e9), "end": None}}
    ]
    done = [r for _, r in runs if r.status == "completed"]
    # The collapsing run's last samples would set the scale; the fixed ranges cover the
    # completed runs plus a 5 % margin of their span on each side, and nothing more.
    for name, values in (
        ("Motor force F_m [N]", [r.force for r in done]),
        (SETTLED_VIEW, [r.error[r.t >= SETTLE_S] for r in done]),
    ):
        lo, hi = min(v.min() for v in values), max(v.max() for v in values)
        pad = 0.05 * (hi - lo)
        assert views[name]["y_range"] == pytest.approx([lo - pad, hi + pad], rel=1e-12), name
    stopped = runs[1][1]
    assert (
        np.abs(stopped.force).max() > views["Motor force F_m [N]"]["y_range"][1]
        or np.abs(stopped.p1).max() > views["Chamber pressures p1, p2 [Pa]"]["y_range"][1]
    )


def test_no_fixed_ranges_when_every_run_completed(tmp_path):
    r = _run("tde", {}, Settings(duration_s=0.3))
    path = write_comparison(tmp_path / "ok.rrd", [("a", r), ("b", r)])
    views, _ = blueprint_views(Recording(path))
    assert all(v["y_range"] is None for v in views.values())
    assert "Metrics" not in views and views["Runs"]["class"] == "TextDocument"


def test_metrics_table_and_bar_charts(compared):
    rec, runs, metrics = compared
    text = rec.static["/metrics/table"]["TextDocument:text"][0]
    assert text.splitlines()[0].startswith("| run | status | samples_after_settle")
    assert all(label in text for label, _ in runs)
    bars = rec.static["/metrics/columns/rms_error_rad"]
    expected = [m["rms_error_rad"] for m in metrics]
    _assert_f32_close(_bar_values(bars), np.array(expected))
    runs_text = rec.static["/comparison/runs"]["TextDocument:text"][0]
    assert "test comparison" in runs_text and "stopped" not in runs_text.splitlines()[2]


def _bar_values(static):
    """Values of a logged BarChart (one tensor, its numbers in "buffer")."""
    (tensor,) = static["BarChart:values"]
    return np.asarray(tensor["buffer"], dtype=np.float64)


def test_scene_per_run_from_the_recorded_angles(compared):
    rec, runs, _ = compared
    for label, r in runs:
        q = rec.column(f"/runs/{SAFE[label]}/world/link", "Transform3D:quaternion")
        half = r.theta[:, 0] / 2
        expected = np.stack(
            [np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half)], axis=1
        )
        np.testing.assert_allclose(q, expected, atol=4 * np.finfo(np.float32).eps)
        assert len(rec.times_ns(f"/runs/{SAFE[label]}/world/piston/piston_head")) == r.n_samples


def test_body_poses_from_joint_positions_equal_the_recorded_poses(tmp_path, sea):
    # A run whose logger records the plant's poses against the kinematics of its x and theta.
    r = runner.run(settings=Settings(duration_s=0.5), logger=RerunLogger(rrd=tmp_path / "p.rrd"))
    xpos, xquat = body_poses(sea, r)
    np.testing.assert_allclose(xpos, r.xpos, rtol=0, atol=1e-15)
    np.testing.assert_allclose(xquat, r.xquat, rtol=0, atol=1e-15)
    assert np.ptp(r.theta) > 0.3  # the link turned: not a comparison of rest poses


def test_metrics_against_a_grid_axis(tmp_path):
    r = _run("tde", {}, Settings(duration_s=0.2))
    rows = [{"gamma": g, "rms": 1e-3 * (1 + g)} for g in (0.0, 0.05, 0.1)]
    path = write_comparison(tmp_path / "grid.rrd", [("run", r)], metrics=rows, metrics_axis="gamma")
    rec = Recording(path)
    bars = rec.static["/metrics/columns/rms"]
    _assert_f32_close(_bar_values(bars), np.array([1e-3, 1.05e-3, 1.1e-3]))
    assert "/metrics/columns/gamma" not in rec.static
    with pytest.raises(ParameterError, match="axis"):
        write_comparison(tmp_path / "bad.rrd", [("run", r)], metrics=rows, metrics_axis="nope")


def test_bad_comparisons_are_named_errors(tmp_path):
    r = _run("tde", {}, Settings(duration_s=0.05))
    with pytest.raises(ParameterError, match="unique"):
        write_comparison(tmp_path / "d.rrd", [("a", r), ("a", r)])
    with pytest.raises(ParameterError, match="at least one"):
        write_comparison(tmp_path / "e.rrd", [])
    with pytest.raises(ParameterError, match="pairs"):
        write_comparison(tmp_path / "f.rrd", [r])
    with pytest.raises(ParameterError, match="not writable|does not exist|directory"):
        write_comparison("/proc/pneuseal.rrd", [("a", r)])


# --- pneuseal reproduce --rrd --------------------------------------------------------
@pytest.mark.slow
def test_reproduce_fig4_writes_one_recording_with_every_run(fig4_rrd):
    rec = Recording(fig4_rrd["rrd"])
    rows = fig4_rrd["rows"]
    assert len(rows) == 3
    views, _ = blueprint_views(rec)
    for row in rows:
        label = row["run"]
        sub = [
            p
            for p in rec.temporal
            if p.endswith("/units/sea/controller/tracking_error_rad")
            and rec.static[p]["SeriesLines:names"] == [label]
        ]
        assert len(sub) == 1, label
        t = rec.times_ns(sub[0]) * 1e-9
        e = rec.scalars(sub[0])
        # the recorded error reproduces the metrics table's RMS error (float32 storage)
        window = t >= STUDY_SETTLE_S if row["window"] == "t >= 2 s" else np.ones_like(t, bool)
        assert float(np.sqrt(np.mean(e[window] ** 2))) == pytest.approx(
            float(row["rms_error_rad"]), rel=1e-5
        )
        if row["status"] == "completed":
            assert len(t) == 10000
        assert f"3D: {label}" in views
    assert "rms_error_rad" in rec.static["/metrics/table"]["TextDocument:text"][0]


def _no_simulation(monkeypatch):
    calls = []
    monkeypatch.setattr(studies, "simulate_runs", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(studies.runs, "_execute", lambda *a, **k: calls.append(a))
    return calls


@pytest.mark.parametrize("case", ["existing-file", "below-a-file", "proc", "study-file-is-a-dir"])
def test_reproduce_bad_rrd_is_one_line_before_any_simulation(tmp_path, monkeypatch, capsys, case):
    calls = _no_simulation(monkeypatch)
    afile = tmp_path / "afile"
    afile.write_text("x")
    rrd = {
        "existing-file": afile,
        "below-a-file": afile / "rrd",
        "proc": "/proc/pneuseal-rrd",
        "study-file-is-a-dir": tmp_path / "rrd",
    }[case]
    if case == "study-file-is-a-dir":
        (tmp_path / "rrd" / "fig4.rrd").mkdir(parents=True)
    rc = cli.main(["reproduce", "fig4", "--outdir", str(tmp_path / "out"), "--rrd", str(rrd)])
    err = capsys.readouterr()
    assert rc == 2 and not calls and err.out == ""
    assert (
        err.err.count("\n") == 1 and err.err.startswith("pneuseal: error: ") and str(rrd) in err.err
    )


def test_reproduce_unknown_study_is_one_line(tmp_path, monkeypatch, capsys):
    calls = _no_simulation(monkeypatch)
    with pytest.raises(SystemExit) as info:  # argparse's choices, through the one-line parser
        cli.main(["reproduce", "fig9", "--outdir", str(tmp_path), "--rrd", str(tmp_path)])
    err = capsys.readouterr().err
    assert info.value.code == 2 and not calls and err.count("\n") == 1 and "fig9" in err
    with pytest.raises(ParameterError, match="unknown study 'fig9'"):
        studies.main_reproduce("fig9", str(tmp_path), rrd_dir=str(tmp_path), log=None)
    assert not calls


def test_studies_without_runs_write_no_recording(tmp_path, capsys):
    assert (
        cli.main(
            ["reproduce", "fig1b", "--outdir", str(tmp_path / "o"), "--rrd", str(tmp_path / "r")]
        )
        == 0
    )
    assert list((tmp_path / "r").iterdir()) == []
    assert ".rrd" not in capsys.readouterr().out


def test_model_is_loaded_once_per_file(compared, monkeypatch, tmp_path):
    # every run of a study shares the model: one load for the whole comparison
    loads = []
    original = PneumaticModel.load.__func__
    monkeypatch.setattr(
        PneumaticModel, "load", classmethod(lambda cls, p=None: loads.append(p) or original(cls, p))
    )
    _, runs, _ = compared
    write_comparison(tmp_path / "once.rrd", runs)
    assert len(loads) == 1


def test_reference_drawn_once_only_when_every_run_tracks_the_same(tmp_path):
    a = _run("tde", {}, Settings(duration_s=0.2))
    b = _run(
        "tde", {}, Settings(duration_s=0.2, control_period_s=5e-4)
    )  # other samples, same function
    c = runner.run(references="constant:0.2", settings=Settings(duration_s=0.2))

    def refs(runs, name):
        views, _ = blueprint_views(Recording(write_comparison(tmp_path / name, runs)))
        return [
            p
            for p in views["Hinge angle θ and reference θ_d [rad]"]["contents"]
            if "reference" in p
        ]

    assert refs([("a", a), ("b", b)], "same.rrd") == [
        "/runs/a/units/sea/reference/desired_angle_rad"
    ]
    assert refs([("a", a), ("c", c)], "other.rrd") == [
        f"/runs/{x}/units/sea/reference/desired_angle_rad" for x in "ac"
    ]


def test_two_joint_runs_name_their_units(tmp_path):
    from pneuseal_mj.model import model_path

    arm = PneumaticModel.load(model_path("arm2/arm2.xml"))
    runs = [
        (
            f"beta_bar {bb:g}",
            runner.run(
                model=arm, controller_options={"beta_bar": bb}, settings=Settings(duration_s=0.1)
            ),
        )
        for bb in (400.0, 500.0)
    ]
    rec = Recording(write_comparison(tmp_path / "arm.rrd", runs, model=arm))
    for label, r in runs:
        for i, unit in enumerate(r.unit_names):
            path = f"/runs/beta_bar_{label[9:]}/units/{unit}/state/hinge_angle_rad"
            assert rec.static[path]["SeriesLines:names"] == [f"{label}: {unit}"]
            _assert_f32_close(rec.scalars(path), r.theta[:, i])
    # the scene moves, its poses computed from the recorded joint angles of both units
    poses = [
        p
        for p, t in rec.temporal.items()
        if p.startswith("/runs/beta_bar_400/world/") and "Transform3D:translation" in t.column_names
    ]
    assert len(poses) >= 2 and all(rec.temporal[p].num_rows == runs[0][1].n_samples for p in poses)
