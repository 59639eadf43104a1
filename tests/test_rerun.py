"""Rerun recordings, read back with rerun's own reader (rr.chunk.RrdReader)."""

import re
import signal
import socket
from collections import defaultdict

import mujoco
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr

from pneuseal_mj import cli, runner
from pneuseal_mj.errors import SimulationError
from pneuseal_mj.model import PneumaticModel, bundled_models, model_path
from pneuseal_mj.params import UnitParams
from pneuseal_mj.rerun.log import RerunLogger
from pneuseal_mj.rerun.scene import pressure_colors
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings

DURATION_S = 0.5  # 500 control samples: several logger chunks, well under a second to run
F32_EPS = np.finfo(np.float32).eps


class Recording:
    """Temporal rows (sorted by time) and static components of every entity in an .rrd."""

    def __init__(self, path):
        reader = rr.chunk.RrdReader(str(path))
        self.blueprints = reader.blueprints()
        self.blueprint_store = (
            reader.stream(store=self.blueprints[0]).collect() if self.blueprints else None
        )
        self.static = defaultdict(dict)  # entity -> component column -> first value
        temporal = defaultdict(list)
        for ch in reader.stream().collect().stream():
            rb = ch.to_record_batch()
            if ch.is_static:
                for name in rb.schema.names:
                    if not name.startswith("rerun."):
                        self.static[ch.entity_path][name] = rb.column(name).to_pylist()[0]
            else:
                temporal[ch.entity_path].append(rb)
        self.temporal = {}
        for path, batches in temporal.items():
            table = pa.Table.from_batches(batches).sort_by("sim")
            self.temporal[path] = table

    def times_ns(self, path):
        return self.temporal[path].column("sim").cast(pa.int64()).to_numpy()

    def column(self, path, name):
        """(rows, values) of a one-instance-per-row component."""
        arr = np.array(self.temporal[path].column(name).to_pylist(), dtype=np.float64)
        return arr.reshape(len(arr), -1)

    def scalars(self, path):
        return self.column(path, "Scalars:scalars")[:, 0]


def _assert_f32_close(actual, expected):
    # The recording must reproduce the results up to float32 rounding (half an ulp relative;
    # one ulp leaves room for one rounding step on either side), plus a floor for values near 0.
    np.testing.assert_allclose(
        actual, expected, rtol=F32_EPS, atol=F32_EPS * np.abs(expected).max()
    )


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """One default-model run through the CLI, saved both as npz and as .rrd."""
    d = tmp_path_factory.mktemp("rr1")
    rrd, npz = d / "run.rrd", d / "run.npz"
    rc = cli.main(
        ["simulate", "--duration", str(DURATION_S), "--rrd", str(rrd), "--out", str(npz), "--quiet"]
    )
    assert rc == 0
    return Recording(rrd), load_npz(npz)


def test_hinge_angle_has_one_row_per_sample_and_matches_npz(single):
    rec, npz = single
    n = len(npz["t"])
    assert n == round(DURATION_S / npz["settings"]["control_period_s"])
    path = "/units/sea/state/hinge_angle_rad"
    t_ns = rec.times_ns(path)
    assert len(t_ns) == n
    np.testing.assert_array_equal(t_ns, np.rint(npz["t"] * 1e9).astype(np.int64))
    _assert_f32_close(rec.scalars(path), npz["theta"])
    assert np.ptp(npz["theta"]) > 1e-3  # the comparison is not between two flat lines


def test_every_quantity_is_logged_per_sample(single):
    rec, npz = single
    n = len(npz["t"])
    expected = {
        "state/piston_position_m": npz["x"],
        "reference/desired_angle_rad": npz["theta_ref"],
        "controller/tracking_error_rad": npz["theta_ref"] - npz["theta"],
        "command/motor_force_n": npz["force"],
        "pneumatics/p1_front_pa": npz["p1"],
        "pneumatics/p2_back_pa": npz["p2"],
        "pneumatics/k_x_n_per_m": npz["k_x"],
        "pneumatics/k_theta_nm_per_rad": npz["k_theta"],
        "controller/internal/H_hat": npz["H_hat"],
        "controller/internal/v": npz["v"],
    }
    for leaf, values in expected.items():
        path = f"/units/sea/{leaf}"
        assert len(rec.times_ns(path)) == n, path
        _assert_f32_close(rec.scalars(path), values)
        label = rec.static[path]["SeriesLines:names"][0]
        assert label.startswith("sea: "), label
    # units appear in the legend labels of every dimensioned quantity
    assert "[Pa]" in rec.static["/units/sea/pneumatics/p1_front_pa"]["SeriesLines:names"][0]
    assert "[N]" in rec.static["/units/sea/command/motor_force_n"]["SeriesLines:names"][0]


SHAPE_COMPONENT = {
    mujoco.mjtGeom.mjGEOM_BOX: "Boxes3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "Capsules3D:lengths",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "Cylinders3D:lengths",
    mujoco.mjtGeom.mjGEOM_SPHERE: "Ellipsoids3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "Ellipsoids3D:half_sizes",
}


def _assert_scene(rec, m, n):
    """Every geom of every body is a static shape under world/<body>/<geom>, in the body frame,
    and every moving body with geoms has one pose per sample."""
    for g in range(m.ngeom):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        path = f"/world/{body}/{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
        assert SHAPE_COMPONENT[int(m.geom_type[g])] in rec.static[path], path
        # float32 storage of values of order 0.1-1: 1e-7 is about one float32 ulp
        pose = rec.static[path]
        np.testing.assert_allclose(
            np.ravel(pose["Transform3D:translation"]), m.geom_pos[g], atol=1e-7
        )
        np.testing.assert_allclose(
            np.ravel(pose["Transform3D:quaternion"]), m.geom_quat[g][[1, 2, 3, 0]], atol=1e-7
        )
    moving = {int(m.geom_bodyid[g]) for g in range(m.ngeom)} - {0}
    for b in moving:
        path = f"/world/{mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)}"
        assert len(rec.times_ns(path)) == n, path


def test_static_geometry_for_every_body_with_geoms(single):
    rec, npz = single
    m = PneumaticModel.load(model_path()).model
    _assert_scene(rec, m, len(npz["t"]))


def test_link_pose_follows_hinge_angle_in_xyzw(single):
    # The link turns about +y by theta, so its xyzw quaternion is
    # (0, sin(theta/2), 0, cos(theta/2)): a wxyz/xyzw mix-up would put cos in the first slot.
    # Stored as float32: atol of a few eps.
    rec, npz = single
    q = rec.column("/world/link", "Transform3D:quaternion")
    half = npz["theta"] / 2
    expected = np.stack(
        [np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half)], axis=1
    )
    np.testing.assert_allclose(q, expected, atol=4 * F32_EPS)
    x = rec.column("/world/piston", "Transform3D:translation")
    np.testing.assert_allclose(
        x[:, 0], npz["x"], atol=4 * F32_EPS
    )  # piston slides along world x from 0


def test_piston_colour_shows_pressure_difference(single):
    rec, npz = single
    rows = rec.temporal["/world/piston/piston_head"]
    assert rows.num_rows == len(npz["t"])
    assert (
        "Cylinders3D:colors" not in rec.static["/world/piston/piston_head"]
    )  # would hide the series
    packed = np.array(rows.column("Cylinders3D:colors").to_pylist(), dtype=np.uint64)[
        :, 0
    ]  # 0xRRGGBBAA
    rgba = np.stack([(packed >> s) & 0xFF for s in (24, 16, 8, 0)], axis=1).astype(np.int64)
    ambient = UnitParams().ambient_pressure_pa
    # plumbing: each sample's colour is pressure_colors of that sample's recorded pressures
    np.testing.assert_array_equal(rgba, pressure_colors(npz["p1"], npz["p2"], ambient))
    # the mapping, checked without pressure_colors: redder than blue when p1 > p2 and bluer when
    # p2 > p1 (the run has both), further from grey the larger |p1 - p2|, saturated past ambient
    dp = (npz["p1"] - npz["p2"]) / ambient
    assert dp.min() < -0.1 and dp.max() > 0.1
    clear = np.abs(dp) > 0.02  # a few counts of 8-bit rounding either side of grey
    assert np.all(np.sign(rgba[clear, 0] - rgba[clear, 2]) == np.sign(dp[clear]))
    tint = np.abs(rgba[:, :3] - rgba[np.argmin(np.abs(dp)), :3]).sum(axis=1)
    for side in (dp > 0, dp < 0):
        order = np.argsort(np.abs(np.clip(dp[side], -1, 1)), kind="stable")
        assert np.all(np.diff(tint[side][order]) >= -3)  # monotonic up to 8-bit rounding
    assert len(set(map(tuple, rgba[dp >= 1]))) <= 1  # past one ambient: one full colour
    red_blue = pressure_colors(np.array([2e5, 1e5, 1e5]), np.array([1e5, 2e5, 1e5]), 101325.0)
    assert red_blue[0, 0] > red_blue[0, 2] and red_blue[1, 2] > red_blue[1, 0]
    assert red_blue[2, 0] == red_blue[2, 1] == red_blue[2, 2]


def test_blueprint_and_run_settings_are_saved(single):
    rec, npz = single
    assert len(rec.blueprints) == 1
    views = {}
    for ch in rec.blueprint_store.stream():
        rb = ch.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:

            def first(name, rb=rb):  # row 0, instance 0
                return rb.column(name).to_pylist()[0][0]

            views[first("ViewBlueprint:display_name")] = (
                first("ViewBlueprint:class_identifier"),
                first("ViewBlueprint:space_origin"),
            )
    assert views["MuJoCo scene"] == ("3D", "/world")
    for name in (
        "Hinge angle θ and reference θ_d [rad]",
        "Tracking error θ_d - θ [rad]",
        "Motor force F_m [N]",
        "Chamber pressures p1, p2 [Pa]",
    ):
        assert views[name][0] == "TimeSeries", name
    props = rec.static["/__properties/run"]
    assert props["model_name"] == ["pneumatic_sea"]
    assert props["duration_s"] == [DURATION_S]
    assert '"control_period_s": 0.001' in rec.static["/run/settings"]["TextDocument:text"][0]
    assert rec.static["/run/status"]["TextDocument:text"][0].startswith("completed")


def _two_unit_xml():
    """The bundled model with its unit duplicated: a second piston/link pair 0.3 m along y,
    with its own joints, actuator and <custom> unit."""
    xml = model_path().read_text()
    body = re.search(r"(<!-- master cylinder.*?)</worldbody>", xml, re.S).group(1)
    copy = re.sub(r'(name|joint)="(\w+)"', r'\1="\2_b"', body)
    unit = re.search(r'<text name="pneuseal:sea".*?(?=</custom>)', xml, re.S).group(0)
    unit_b = (
        unit.replace("pneuseal:sea", "pneuseal:sea_b")
        .replace("piston_slide", "piston_slide_b")
        .replace("link_hinge", "link_hinge_b")
    )
    xml = xml.replace("</custom>", unit_b + "</custom>", 1)
    xml = xml.replace("</worldbody>", f'<frame pos="0 0.3 0">{copy}</frame></worldbody>', 1)
    return xml.replace(
        "</actuator>",
        '<motor name="piston_motor_b" joint="piston_slide_b" gear="1"/></actuator>',
        1,
    )


def test_two_unit_model_has_both_units_geometry_and_series(tmp_path):
    xml_path = tmp_path / "two_units.xml"
    xml_path.write_text(_two_unit_xml())
    pmodel = PneumaticModel.load(xml_path)
    assert pmodel.unit_names == ["sea", "sea_b"]
    rrd = tmp_path / "two.rrd"
    # Different references, so a swapped column would be caught. The logger finds the model
    # through the result's settings (no model= given).
    result = runner.run(
        model=pmodel,
        references=["cosine:0.5:3.14159", "constant:0.2"],
        settings=Settings(duration_s=0.3),
        logger=RerunLogger(rrd=rrd),
    )
    rec = Recording(rrd)
    n = result.n_samples
    _assert_scene(rec, pmodel.model, n)
    for i, unit in enumerate(result.unit_names):
        for leaf, key in (
            ("state/hinge_angle_rad", "theta"),
            ("reference/desired_angle_rad", "theta_ref"),
            ("pneumatics/p2_back_pa", "p2"),
        ):
            path = f"/units/{unit}/{leaf}"
            assert len(rec.times_ns(path)) == n, path
            _assert_f32_close(rec.scalars(path), result.series[key][:, i])
    assert not np.allclose(result.theta_ref[:, 0], result.theta_ref[:, 1])
    assert {"/world/piston/piston_head", "/world/piston_b/piston_head_b"} <= set(rec.temporal)


def test_numpy_plant_recording_shows_the_scene_at_rest(tmp_path):
    rrd = tmp_path / "np.rrd"
    result = runner.run(
        plant="numpy", settings=Settings(duration_s=0.1), logger=RerunLogger(rrd=rrd)
    )
    rec = Recording(rrd)
    assert len(rec.times_ns("/units/sea/state/hinge_angle_rad")) == result.n_samples
    assert "/world/link" not in rec.temporal  # no poses recorded by this plant
    np.testing.assert_allclose(
        np.ravel(rec.static["/world/link"]["Transform3D:translation"]), [0.4, 0, 0.4], atol=1e-7
    )


@pytest.mark.parametrize("bad", ["missing_dir/run.rrd", "."])
def test_unwritable_rrd_fails_before_the_run(tmp_path, monkeypatch, capsys, bad):
    calls = []
    monkeypatch.setattr(runner, "run", lambda **kw: calls.append(kw))
    path = tmp_path / bad
    rc = cli.main(["simulate", "--duration", "1", "--rrd", str(path), "--quiet"])
    err = capsys.readouterr()
    assert rc == 2 and not calls and err.out == ""
    assert (
        err.err.count("\n") == 1
        and err.err.startswith("pneuseal: error: ")
        and str(path.parent) in err.err
    )


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_viewer_fails_before_the_run(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(runner, "run", lambda **kw: calls.append(kw))
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    rc = cli.main(["simulate", "--rerun", "connect", url, "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and not calls and err.count("\n") == 1 and url in err


def test_streams_to_a_running_server(tmp_path):
    # A headless Rerun server (`rerun --save`: no viewer, it writes what it receives to a
    # file) stands in for a viewer; the test reads back what the server got.
    import subprocess
    import sys
    import time
    from pathlib import Path

    port, received = _free_port(), tmp_path / "received.rrd"
    server = subprocess.Popen(
        [
            str(Path(sys.executable).with_name("rerun")),
            "--port",
            str(port),
            "--save",
            str(received),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while True:  # until it listens
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline and server.poll() is None, (
                    "rerun server did not start"
                )
                time.sleep(0.2)
        rrd = tmp_path / "tee.rrd"
        result = runner.run(
            settings=Settings(duration_s=0.2),
            logger=RerunLogger(rrd=rrd, connect=f"rerun+http://127.0.0.1:{port}/proxy"),
        )
    finally:
        server.send_signal(signal.SIGINT)  # the server flushes the file and exits
        server.wait(timeout=60)
    for rec in (Recording(received), Recording(rrd)):
        _assert_f32_close(rec.scalars("/units/sea/state/hinge_angle_rad"), result.theta[:, 0])
        assert len(rec.times_ns("/units/sea/command/motor_force_n")) == result.n_samples


def test_logger_needs_a_destination():
    with pytest.raises(Exception, match="destination"):
        RerunLogger()


def test_a_run_that_stops_early_keeps_its_samples_in_the_recording(tmp_path):
    # 3 kN open loop pushes the piston through chamber 1 within ~0.1 s.
    rrd = tmp_path / "collapse.rrd"
    with pytest.raises(SimulationError) as info:
        runner.run(
            controller="open-loop",
            controller_options={"amplitude_n": 3000.0},
            settings=Settings(duration_s=1.0),
            logger=RerunLogger(rrd=rrd),
        )
    partial = info.value.result
    assert 0 < partial.n_samples < 1000
    rec = Recording(rrd)
    _assert_f32_close(rec.scalars("/units/sea/state/hinge_angle_rad"), partial.theta[:, 0])
    assert "collapsed" in rec.static["/run/status"]["TextDocument:text"][0]


@pytest.mark.parametrize("path", bundled_models(), ids=lambda p: p.stem)
def test_every_bundled_model_records_its_scene_and_units(tmp_path, path):
    rrd = tmp_path / f"{path.stem}.rrd"
    result = runner.run(
        model=path,
        controller="eso",
        settings=Settings(duration_s=0.05),
        logger=RerunLogger(rrd=rrd),
    )
    rec = Recording(rrd)
    _assert_scene(rec, PneumaticModel.load(path).model, result.n_samples)
    for i, unit in enumerate(result.unit_names):
        _assert_f32_close(rec.scalars(f"/units/{unit}/state/hinge_angle_rad"), result.theta[:, i])
        for name, values in result.signals[i].items():
            _assert_f32_close(rec.scalars(f"/units/{unit}/controller/internal/{name}"), values)


def test_samples_are_streamed_while_the_run_is_in_progress(tmp_path):
    # With no wall-time hold-back, every finished block of the loop goes out at once, so a
    # live viewer sees the run grow; only what remains is sent by end().
    sent = []

    class Spy(RerunLogger):
        def _send(self, result, stop):
            sent.append((self._sent, stop))
            super()._send(result, stop)

    settings = Settings(duration_s=0.5, chunk_samples=100)
    runner.run(settings=settings, logger=Spy(rrd=tmp_path / "live.rrd", flush_interval_s=0.0))
    blocks = [(a, b) for a, b in sent if b > a]
    assert blocks == [(k, k + 100) for k in range(0, 500, 100)]
