"""pneuseal sweep: the spec, the expansion, runs.csv, reruns, backends, Ctrl-C, bad input."""

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from pneuseal_mj import batch
from pneuseal_mj.cli import main
from pneuseal_mj.errors import SweepSpecError
from pneuseal_mj.model import model_path
from pneuseal_mj.results import load_npz
from pneuseal_mj.sweep import execute as sweep
from pneuseal_mj.sweep import spec as sweep_plan

# 0.6 s with the metrics from 0.3 s: 300 samples in every completed run's metrics, and a
# rerun without the settle time (the default 2 s) would have none.
SPEC = """
[base]
duration = 0.6
settle_time = 0.3
[grid]
beta_bar = [250.0, 400.0]
tau_c = [0.05, 0.0667]
[perturb]
samples = 2
seed = 7
"sea.air_mass_front_kg" = { relative = 0.1, distribution = "uniform" }
"sea.piston_disturbance_n" = { relative = 0.5, distribution = "normal" }
"""
METRIC_COLUMNS = [f"sea.{m}" for m in sweep_plan.METRICS]


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def wait_for_rows(out, n, proc, timeout_s=300):
    """Until DIR/sweep.json counts ``n`` rows written (a sweep on a pipe prints no progress:
    sweep.json, replaced whole after each chunk, is what an observer reads)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the sweep ended before {n} rows"
        try:
            if json.loads((out / "sweep.json").read_text())["runs_written"] >= n:
                return
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"no {n} rows in {timeout_s} s")


def kill_sweep_after_rows(spec, out, n, *options, wait_s=60):
    """``pneuseal sweep SPEC --out OUT OPTIONS`` in its own process, killed with SIGKILL (so no
    ``finally`` of it runs) once sweep.json counts ``n`` rows."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pneuseal_mj", "sweep", str(spec), "--out", str(out), *options],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        wait_for_rows(out, n, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=wait_s)
    finally:
        proc.kill()
        proc.stderr.close()


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def run_cli(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_rerun_matches(m, row):
    """One simulate's metrics ``m`` are the sweep row's: the batch equals single runs to 1e-10 rad
    (batch contract); forces: measured 2e-15 relative (summation order of the metrics), 1e-9
    leaves room for n eps ~ 1e-12 over 1e4 samples."""
    for key in ("rms_error_rad", "max_abs_error_rad"):
        assert abs(m[key] - float(row[f"sea.{key}"])) <= 1e-10
    for key in ("rms_force_n", "max_abs_force_n"):
        assert m[key] == pytest.approx(float(row[f"sea.{key}"]), rel=1e-9)


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The main spec run once with the local backend, series kept."""
    d = tmp_path_factory.mktemp("sweep")
    spec = write(d, SPEC)
    code = main(["sweep", str(spec), "--out", str(d / "out"), "--chunk-size", "3", "--keep-series"])
    assert code == 0
    return spec, d / "out"


def test_runs_csv_columns_rows_and_draws(local_sweep):
    spec, out = local_sweep
    rows = read_rows(out / "runs.csv")
    # full precision: the cells are the drawn values exactly
    for r, row in zip(sweep_plan.runs(sweep_plan.plan(spec)), rows, strict=False):
        assert {k: float(row[k]) for k in r.drawn} == r.drawn
    assert list(rows[0]) == [
        "run",
        "status",
        "beta_bar",
        "tau_c",
        "sea.air_mass_front_kg",
        "sea.piston_disturbance_n",
        *METRIC_COLUMNS,
    ]
    assert [int(r["run"]) for r in rows] == list(range(8))
    # grid points in product order, `samples` runs each
    assert [(r["beta_bar"], r["tau_c"]) for r in rows[::2]] == [
        ("250.0", "0.05"),
        ("250.0", "0.0667"),
        ("400.0", "0.05"),
        ("400.0", "0.0667"),
    ]
    for r in rows:
        assert r["status"] == "completed"
        assert all(np.isfinite(float(r[c])) and float(r[c]) > 0 for c in METRIC_COLUMNS)
        m = float(r["sea.air_mass_front_kg"])
        assert 3.6123e-4 * 0.9 <= m <= 3.6123e-4 * 1.1
    # common random numbers: sample s is the same plant at every grid point, samples differ
    for s in (0, 1):
        assert len({r["sea.air_mass_front_kg"] for r in rows[s::2]}) == 1
    assert rows[0]["sea.air_mass_front_kg"] != rows[1]["sea.air_mass_front_kg"]
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "completed" and info["runs_written"] == 8
    assert info["pneuseal_mj_version"] == sweep.package_version() != "unknown"
    assert info["spec"]["grid"]["beta_bar"] == [250.0, 400.0]
    assert (
        info["resolved"]["base"]["duration"] == 0.6
        and info["resolved"]["base"]["controller"] == "tde"
    )
    assert (
        info["resolved"]["base"]["settle_time"] == 0.3 and info["resolved"]["settle_time_s"] == 0.3
    )
    for name in (
        "metrics_vs_beta_bar",
        "metrics_vs_tau_c",
        "rms_error_distribution",
        "failed_share",
    ):
        assert (out / f"{name}.png").stat().st_size > 10_000, name


def test_a_row_reruns_exactly_as_one_simulate(local_sweep, tmp_path, capsys):
    _, out = local_sweep
    row = read_rows(out / "runs.csv")[5]
    argv = sweep_plan.simulate_command(out, 5)
    assert argv[:2] == ["pneuseal", "simulate"]
    assert f"sea.air_mass_front_kg={row['sea.air_mass_front_kg']}" in argv
    assert argv[argv.index("--settle-time") + 1] == "0.3"
    npz = tmp_path / "row5.npz"
    code, stdout, err = run_cli(capsys, *argv[1:], "--out", npz, "--quiet")
    assert code == 0, err
    z = load_npz(npz)
    assert z["settings"]["overrides"]["sea.air_mass_front_kg"] == float(
        row["sea.air_mass_front_kg"]
    )
    m = z["metrics"][0]
    assert z["settings"]["settle_time_s"] == 0.3 and m["samples_after_settle"] == 300
    assert_rerun_matches(m, row)
    # the CLI prints the same command, shell-quoted
    code, stdout, _ = run_cli(capsys, "sweep-command", out, 5)
    assert code == 0 and stdout.split() == argv


# TDE against the stable ESO on the same perturbed plants, each with its own settings. The
# ESO's default tau_o = 1/30 s collapses a chamber at 0.53 s (test_failed_runs_...), so a
# tau_o that did not reach the ESO's runs fails them within the 0.6 s.
COMPARE = """
[base]
duration = 0.6
settle_time = 0.3
[grid]
controller = ["tde", "eso"]
[options.eso]
tau_o = 0.0025
[options.tde]
beta_bar = 400.0
[perturb]
samples = 2
seed = 7
"sea.air_mass_front_kg" = { relative = 0.1, distribution = "uniform" }
"""


@pytest.fixture(scope="module")
def compare_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("compare")
    spec = write(d, COMPARE)
    code = main(["sweep", str(spec), "--out", str(d / "out"), "--no-figures"])
    assert code == 0
    return spec, d / "out"


def test_options_tables_apply_only_at_their_controllers_grid_points(compare_sweep):
    spec, out = compare_sweep
    p = sweep_plan.plan(spec)
    assert [pt["kwargs"]["controller_options"] for pt in p.points] == [
        {"beta_bar": 400.0},
        {"tau_o": 0.0025},
    ]
    rows = read_rows(out / "runs.csv")
    assert list(rows[0])[:6] == [
        "run",
        "status",
        "controller",
        "options.eso.tau_o",
        "options.tde.beta_bar",
        "sea.air_mass_front_kg",
    ]
    assert [(r["controller"], r["options.eso.tau_o"], r["options.tde.beta_bar"]) for r in rows] == [
        ("tde", "", "400.0"),
        ("tde", "", "400.0"),
        ("eso", "0.0025", ""),
        ("eso", "0.0025", ""),
    ]
    assert all(r["status"] == "completed" and float(r["sea.rms_error_rad"]) > 0 for r in rows)
    # the same plants for both controllers (common random numbers)
    assert [r["sea.air_mass_front_kg"] for r in rows[:2]] == [
        r["sea.air_mass_front_kg"] for r in rows[2:]
    ]
    info = json.loads((out / "sweep.json").read_text())
    assert info["resolved"]["controller_options"] == {
        "eso": {"tau_o": 0.0025},
        "tde": {"beta_bar": 400.0},
    }
    assert info["columns"] == list(rows[0])


@pytest.mark.parametrize(
    "run,option,absent",
    [(0, ["--beta-bar", "400.0"], "--tau-o"), (3, ["--tau-o", "0.0025"], "--beta-bar")],
)
def test_an_options_row_reruns_exactly_as_one_simulate(
    compare_sweep, tmp_path, capsys, run, option, absent
):
    _, out = compare_sweep
    row = read_rows(out / "runs.csv")[run]
    argv = sweep_plan.simulate_command(out, run)
    i = argv.index(option[0])
    assert argv[i : i + 2] == option and absent not in argv
    npz = tmp_path / "row.npz"
    code, _, err = run_cli(capsys, *argv[1:], "--out", npz, "--quiet")
    assert code == 0, err
    m = load_npz(npz)["metrics"][0]
    assert_rerun_matches(m, row)


def test_the_one_file_robustness_study_is_the_two_files_runs():
    # planned only (400 runs of 4 s would not be a fast test): same settings, same draws
    sweeps = Path(__file__).resolve().parents[1] / "docs" / "sweeps"
    both = sweep_plan.plan(sweeps / "robustness_both.toml")
    for i, name in enumerate(("robustness_tde.toml", "robustness_eso.toml")):
        alone = sweep_plan.plan(sweeps / name)
        assert both.points[i]["kwargs"] == alone.points[0]["kwargs"], name
        assert both.points[i]["nominal"] == alone.points[0]["nominal"], name
        assert list(both.draws) == list(alone.draws) and all(
            np.array_equal(both.draws[k], alone.draws[k]) for k in alone.draws
        ), name
    assert both.points[1]["kwargs"]["controller_options"] == {"tau_o": 0.0025}


def test_an_options_table_of_the_default_controller(tmp_path):
    p = sweep_plan.plan(
        write(tmp_path, "[options.tde]\nbeta_bar = 400.0\n")
    )  # no controller given: tde
    assert p.points[0]["tokens"] == ["--beta-bar", "400.0"]
    assert p.columns()[:3] == ["run", "status", "options.tde.beta_bar"]


def test_keep_series_writes_one_npz_per_run(local_sweep):
    _, out = local_sweep
    rows = read_rows(out / "runs.csv")
    files = sorted((out / "series").glob("run_*.npz"))
    assert [f.name for f in files] == [f"run_{i:06d}.npz" for i in range(8)]
    z = load_npz(files[3])
    assert z["theta"].shape == (600,) and z["status"] == "completed"
    assert z["settings"]["settle_time_s"] == 0.3  # [base] settle_time reached the run
    e = (z["theta_ref"] - z["theta"])[z["t"] >= 0.3]
    assert np.sqrt(np.mean(e**2)) == pytest.approx(float(rows[3]["sea.rms_error_rad"]), rel=1e-12)


@pytest.fixture(scope="module")
def ray_session():
    """A Ray already running in this process, as in a notebook: the sweeps below use it and
    leave it running (a sweep's own start of a local Ray: test_sweep_recording.py)."""
    import ray

    # ray.init installs its own SIGTERM handler and shutdown leaves it: the sweep tests that
    # follow in this process check that a sweep restores the handler it found
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        for s, handler in handlers.items():
            signal.signal(s, handler)


@pytest.mark.slow
@pytest.mark.parametrize("which,chunk,n_runs", [("local_sweep", 3, 8), ("compare_sweep", 2, 4)])
def test_ray_backend_gives_the_local_metrics(
    request, tmp_path, capsys, monkeypatch, ray_session, which, chunk, n_runs
):
    # compare_sweep: the [options.*] tables travel to the workers in the BatchJobs
    spec, out = request.getfixturevalue(which)
    monkeypatch.setattr(ray_session, "init", lambda *a, **k: pytest.fail("a second ray.init"))
    code, _, err = run_cli(
        capsys,
        "sweep",
        spec,
        "--out",
        tmp_path / "ray",
        "--backend",
        "ray",
        "--chunk-size",
        chunk,
        "--no-figures",
    )
    assert code == 0, err
    assert ray_session.is_initialized()  # the process's Ray, not the sweep's to shut down
    assert json.loads((tmp_path / "ray" / "sweep.json").read_text())["runs_written"] == n_runs
    local, ray = read_rows(out / "runs.csv"), read_rows(tmp_path / "ray" / "runs.csv")
    assert len(ray) == len(local) == n_runs
    for a, b in zip(local, ray, strict=False):
        assert [a[k] for k in list(a)[:6]] == [b[k] for k in list(b)[:6]]  # run, status, inputs
        for c in METRIC_COLUMNS:
            assert float(b[c]) == pytest.approx(float(a[c]), rel=1e-9, abs=1e-12), (a["run"], c)


def test_failed_runs_keep_their_status_and_no_metrics(tmp_path, capsys):
    # the printed ESO (tau_o = 1/30) collapses a chamber at 0.53 s; 1/400 is stable
    spec = write(
        tmp_path,
        """
        [base]
        duration = 0.8
        settle_time = 0.3
        controller = "eso"
        [grid]
        tau_o = [0.0333, 0.0025]
    """,
    )
    code, _, err = run_cli(capsys, "sweep", spec, "--out", tmp_path / "out")
    assert code == 0, err
    rows = read_rows(tmp_path / "out" / "runs.csv")
    assert "collapsed" in rows[0]["status"] and all(rows[0][c] == "" for c in METRIC_COLUMNS)
    assert rows[1]["status"] == "completed" and float(rows[1]["sea.rms_error_rad"]) > 0
    assert list(rows[0])[:3] == ["run", "status", "tau_o"]  # no [perturb]: no drawn columns
    assert (tmp_path / "out" / "failed_share.png").exists()


def test_sweep_json_gives_each_grid_points_settle_time(tmp_path):
    base = sweep_plan.plan(
        write(tmp_path, "[base]\nsettle_time = 0.25\n[grid]\nbeta_bar = [250.0, 300.0]\n")
    )
    assert sweep.describe(base, "local", 64)["resolved"]["settle_time_s"] == 0.25
    default = sweep_plan.plan(
        write(tmp_path, "[grid]\nbeta_bar = [250.0, 300.0]\n", "default.toml")
    )
    assert sweep.describe(default, "local", 64)["resolved"]["settle_time_s"] == 2.0
    axis = sweep_plan.plan(
        write(tmp_path, "[grid]\nsettle_time = [0.5, 1]\nbeta_bar = [250.0, 300.0]\n", "axis.toml")
    )
    assert [pt["kwargs"]["settings"].settle_time_s for pt in axis.points] == [0.5, 0.5, 1.0, 1.0]
    assert sweep.describe(axis, "local", 64)["resolved"]["settle_time_s"] == [0.5, 0.5, 1.0, 1.0]
    assert ["--settle-time", "1"] == axis.points[2]["tokens"][:2]


def test_draws_depend_only_on_spec_and_seed(tmp_path):
    a = sweep_plan.plan(write(tmp_path, SPEC))
    b = sweep_plan.plan(write(tmp_path, SPEC, "again.toml"))
    drawn = lambda p: [r.drawn for r in sweep_plan.runs(p)]  # noqa: E731
    assert drawn(a) == drawn(b)
    other = sweep_plan.plan(write(tmp_path, SPEC.replace("seed = 7", "seed = 8"), "seed8.toml"))
    assert drawn(other) != drawn(a)
    # adding a parameter leaves the others' draws alone
    more = sweep_plan.plan(
        write(tmp_path, SPEC + '"sea.temperature_k" = { relative = 0.01 }\n', "more.toml")
    )
    for x, y in zip(drawn(a), drawn(more), strict=False):
        assert {k: y[k] for k in x} == x and 293 * 0.99 <= y["sea.temperature_k"] <= 293 * 1.01
    # nominal x (1 + relative u): uniform u in [-1, 1)
    u = np.array(
        [(r.drawn["sea.air_mass_front_kg"] / 3.6123e-4 - 1) / 0.1 for r in sweep_plan.runs(a)]
    )
    assert np.all(np.abs(u) <= 1)


def test_chunks_split_at_size_and_model(tmp_path):
    p = sweep_plan.plan(write(tmp_path, SPEC))
    assert [len(c) for c in sweep_plan.chunks(p, 3)] == [3, 3, 2]
    # a model axis: one model per chunk; relative paths are relative to the spec file
    (tmp_path / "copy.xml").write_text(model_path().read_text())
    p = sweep_plan.plan(
        write(
            tmp_path,
            f"""
        [grid]
        model = ["{model_path()}", "copy.xml"]
        beta_bar = [250.0, 400.0]
    """,
            "models.toml",
        )
    )
    chunks = list(sweep_plan.chunks(p, 3))
    assert [len(c) for c in chunks] == [2, 2]
    assert chunks[1][0].point["model"] == str(tmp_path / "copy.xml")


def test_simulate_param_sets_the_model_value(tmp_path, capsys):
    npz = tmp_path / "p.npz"
    code, _, err = run_cli(
        capsys,
        "simulate",
        "--duration",
        "0.01",
        "--quiet",
        "--out",
        npz,
        "--param",
        "sea.air_mass_front_kg=4e-4",
        "--param",
        "sea.temperature_k=300",
    )
    assert code == 0, err
    # the first row is the initial state: p1 = m1 R T / V10 with the overridden values
    assert load_npz(npz)["p1"][0] == pytest.approx(4e-4 * 287 * 300 / 3e-4, rel=1e-12)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--param", "sea.nonsense=1"], "sea.nonsense"),
        (["--param", "sea.volume_front_m3=-1"], "volume_front_m3"),
        (["--param", "sea.piston_mass_kg"], "UNIT.FIELD=VALUE"),
        (["--param", "elbow.piston_mass_kg=1"], "elbow.piston_mass_kg"),
    ],
)
def test_simulate_param_bad_input(capsys, argv, needle):
    code, _, err = run_cli(capsys, "simulate", "--duration", "0.01", "--quiet", *argv)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_body_parameters_reach_the_model(sea):
    p = batch.apply_overrides(
        sea, {"sea.piston_mass_kg": 2.0, "sea.link_inertia_kgm2": 0.05, "sea.mgh_nm": 2.5}
    )
    # the mass matrix and the gravity torque of the new model, read back independently
    import mujoco

    d = mujoco.MjData(p.model)
    mujoco.mj_forward(p.model, d)
    M = np.zeros((p.model.nv, p.model.nv))
    mujoco.mj_fullM(p.model, d, M)
    u = p.units[0]
    assert M[u.slide_dof, u.slide_dof] == pytest.approx(2.0, rel=1e-9)
    assert M[u.hinge_dof, u.hinge_dof] == pytest.approx(0.05, rel=1e-9)
    d.qpos[u.hinge_qpos] = np.pi / 2
    mujoco.mj_forward(p.model, d)
    assert d.qfrc_bias[u.hinge_dof] == pytest.approx(2.5, rel=1e-9)
    assert sea.model.body_mass[1] == 1.5  # the original is untouched


BAD = [
    ("[bogus]\nx = 1\n", "[bogus]"),
    ("[base]\ndurration = 2.0\n", "base.durration"),
    ("[base]\nout = 'x.npz'\n", "base.out"),
    ("[grid]\nnot_an_option = [1, 2]\n", "grid.not_an_option"),
    ('[grid]\n"sea.bogus_field" = [1.0]\n', "grid.sea.bogus_field"),
    ('[grid]\n"elbow.temperature_k" = [300.0]\n', "grid.elbow.temperature_k"),
    ("[grid]\nbeta_bar = []\n", "grid.beta_bar"),
    ("[grid]\nbeta_bar = 250.0\n", "grid.beta_bar"),
    ("[grid]\nbeta_bar = [250.0, -1.0]\n", "grid.beta_bar"),
    ("[base]\nsettle_time = -0.5\n", "base.settle_time"),
    ("[grid]\nsettle_time = [1.0, nan]\n", "grid.settle_time"),
    ("[grid]\nnoise = [1, 2]\n", "grid.noise"),
    ("[base]\nbeta_bar = 250.0\n[grid]\nbeta_bar = [300.0]\n", "grid.beta_bar"),
    ("[base]\ncontroller = 'open-loop'\n[grid]\nbeta_bar = [300.0]\n", "--beta-bar"),
    ("[base]\ncontroller = 'pid'\n", "base.controller"),
    ('[grid]\n"sea.volume_front_m3" = [0.0003, -0.0001]\n', "sea.volume_front_m3=-0.0001"),
    ('[perturb]\nsamples = 0\n"sea.temperature_k" = { relative = 0.1 }\n', "perturb.samples"),
    ('[perturb]\nsamples = 2.5\n"sea.temperature_k" = { relative = 0.1 }\n', "perturb.samples"),
    ("[perturb]\nsamples = 3\n", "perturb"),
    ("[perturb]\nsamples = 3\nbeta_bar = { relative = 0.1 }\n", "perturb.beta_bar"),
    (
        '[perturb]\nsamples = 3\n"sea.volume_front_m3" = { relative = 1.0 }\n',
        "perturb.sea.volume_front_m3",
    ),
    (
        '[perturb]\nsamples = 3\n"sea.area_back_m2" = { relative = 1.5 }\n',
        "perturb.sea.area_back_m2",
    ),
    (
        "[perturb]\nsamples = 3\n"
        '"sea.air_mass_back_kg" = { relative = 0.01, distribution = "normal" }\n',
        "perturb.sea.air_mass_back_kg",
    ),
    (
        "[perturb]\nsamples = 3\n"
        '"sea.piston_mass_kg" = { relative = 0.1, distribution = "normal" }\n',
        "perturb.sea.piston_mass_kg",
    ),
    (
        '[perturb]\nsamples = 3\n"sea.piston_coulomb_n" = { relative = 1.2 }\n',
        "perturb.sea.piston_coulomb_n",
    ),
    (
        "[perturb]\nsamples = 3\n"
        '"sea.polytropic_exponent" = { relative = 0.1, distribution = "normal" }\n',
        "perturb.sea.polytropic_exponent",
    ),
    (
        '[perturb]\nsamples = 3\n"sea.temperature_k" = { relative = 0.1, shape = 2 }\n',
        "perturb.sea.temperature_k.shape",
    ),
    (
        "[perturb]\nsamples = 3\n"
        '"sea.temperature_k" = { relative = 0.1, distribution = "cauchy" }\n',
        "perturb.sea.temperature_k.distribution",
    ),
    (
        '[perturb]\nsamples = 3\n"sea.hinge_disturbance_phase_rad" = { relative = 0.1 }\n',
        "perturb.sea.hinge_disturbance_phase_rad",
    ),
    # the radii's supports overlap: some sample would have inner >= outer
    (
        '[perturb]\nsamples = 2\n"sea.vane_outer_radius_m" = { relative = 0.6 }\n',
        "perturb.sea.vane_outer_radius_m",
    ),
    ("[base]\nmodel = 'no_such_model.xml'\n", "base.model"),
    ("[base]\ninitial = 'equilibrium'\n", "initial"),
    ("not = [toml", "not a TOML file"),
    # [options.NAME]: per-controller settings
    ("[options]\ntau_o = 0.0025\n", "options.tau_o"),
    ("[options.pid]\ntau_o = 0.0025\n", "[options.pid]"),
    ("[grid]\ncontroller = ['tde', 'tde-lpf']\n[options.eso]\ntau_o = 0.0025\n", "[options.eso]"),
    ("[base]\ncontroller = 'eso'\n[options.tde]\nbeta_bar = 400.0\n", "[options.tde]"),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\nbeta_bar = 400.0\n",
        "options.eso.beta_bar",
    ),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\nduration = 1.0\n",
        "options.eso.duration",
    ),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\n\"sea.temperature_k\" = 300.0\n",
        "options.eso.sea.temperature_k",
    ),
    (
        "[base]\ncontroller = 'eso'\ntau_o = 0.0025\n[options.eso]\ntau_o = 0.003\n",
        "options.eso.tau_o",
    ),
    (
        "[base]\ncontroller = 'eso'\n[grid]\ntau_o = [0.0025]\n[options.eso]\ntau_o = 0.003\n",
        "options.eso.tau_o",
    ),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\ntau_o = -1.0\n",
        "options.eso.tau_o = -1.0",
    ),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\ntau_o = [0.0025, 0.003]\n",
        "options.eso.tau_o",
    ),
    (
        "[grid]\ncontroller = ['tde', 'eso']\n[options.eso]\neso_discretization = 'bogus'\n",
        "options.eso.eso_discretization",
    ),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_spec_is_one_line_exit_2_before_any_simulation(
    tmp_path, capsys, monkeypatch, text, needle
):
    ran = []
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: ran.append(1))
    spec = write(tmp_path, text)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", tmp_path / "out")
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("pneuseal: error:")
    assert needle in err
    assert not ran and not (tmp_path / "out").exists()


def test_unwritable_out_and_missing_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: pytest.fail("simulated"))
    spec = write(tmp_path, SPEC)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for argv, needle in [
        ((spec, "--out", blocker / "out"), "--out"),
        ((tmp_path / "missing.toml", "--out", tmp_path / "o"), "missing.toml"),
        ((spec, "--out", tmp_path / "o", "--chunk-size", "0"), "--chunk-size"),
        ((spec, "--out", tmp_path / "o", "--address", "1.2.3.4:6379"), "--address"),
    ]:
        code, _, err = run_cli(capsys, "sweep", *argv)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_ray_missing_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: pytest.fail("simulated"))
    code, _, err = run_cli(
        capsys, "sweep", write(tmp_path, SPEC), "--out", tmp_path / "o", "--backend", "ray"
    )
    assert (
        code == 2 and 'pip install "pneuseal-mj[ray]"' in err and len(err.strip().splitlines()) == 1
    )


def test_an_unreachable_ray_address_is_one_line_without_waiting_for_ray(
    tmp_path, capsys, monkeypatch
):
    import socket

    import ray

    calls = []
    monkeypatch.setattr(
        ray, "init", lambda *a, **k: calls.append(k) or pytest.fail("ray.init reached")
    )
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: pytest.fail("simulated"))
    with socket.socket() as s:  # a port nothing listens on once this socket is closed
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    for address in (f"127.0.0.1:{closed}", f"ray://127.0.0.1:{closed}"):
        code, _, err = run_cli(
            capsys,
            "sweep",
            write(tmp_path, SPEC),
            "--out",
            tmp_path / "o",
            "--backend",
            "ray",
            "--address",
            address,
        )
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"cannot reach the Ray cluster at {address}" in err and "refused" in err
    assert not calls and not (tmp_path / "o").exists()
    # a listening head passes the check and goes on to Ray
    with socket.socket() as head:
        head.bind(("127.0.0.1", 0))
        head.listen()
        sweep.check_reachable(f"127.0.0.1:{head.getsockname()[1]}")
    sweep.check_reachable("auto")  # not host:port: Ray's to resolve


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_rows(tmp_path):
    spec = write(tmp_path, SPEC.replace("samples = 2", "samples = 50"))
    out = tmp_path / "out"
    # `python -m pneuseal_mj`, with Ctrl-C's handler installed even where SIGINT is inherited
    # ignored (a test run started as a background job of a non-interactive shell)
    main = (
        "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "sys.argv[0] = 'pneuseal'; "
        "runpy.run_module('pneuseal_mj', run_name='__main__', alter_sys=True)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", main, "sweep", str(spec), "--out", str(out), "--chunk-size", "2"],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        # a shell without job control starts background jobs with SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        wait_for_rows(out, 4, proc)  # two finished chunks
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read()
        code = proc.wait(timeout=120)
    finally:
        proc.kill()
    assert code == 130, rest
    assert "interrupted" in rest
    rows = read_rows(out / "runs.csv")
    assert 4 <= len(rows) < 200
    assert [int(r["run"]) for r in rows] == list(range(len(rows)))
    assert all(r["status"] == "completed" and float(r["sea.rms_error_rad"]) > 0 for r in rows)
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "interrupted" and info["runs_written"] == len(rows)


def test_spec_errors_are_named_exceptions(tmp_path):
    with pytest.raises(SweepSpecError, match="grid.beta_bar"):
        sweep_plan.plan(write(tmp_path, "[grid]\nbeta_bar = []\n"))


def test_a_remote_worker_builds_the_model_from_the_shipped_text(tmp_path):
    from pneuseal_mj import runner
    from pneuseal_mj.simulation import Settings

    path = tmp_path / "sea.xml"
    path.write_text(model_path().read_text())
    payload = sweep.model_payload(str(path))
    path.unlink()  # as on another machine
    pm = sweep.load_payload(payload)
    assert pm.model.signature != 0  # a model the callback serves (an unpickled one has 0)
    settings = Settings(duration_s=0.3)
    a, b = runner.run(pm, settings=settings), runner.run(model_path(), settings=settings)
    assert np.array_equal(a.theta, b.theta) and np.array_equal(a.force, b.force)
