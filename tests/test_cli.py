"""The command line contract: options, npz layout, one-line errors, partial results."""

import subprocess
import sys

import numpy as np
import pytest

from pneuseal_mj.cli import main
from pneuseal_mj.model import model_path
from pneuseal_mj.results import load_npz

CONTRACT = ("t", "theta", "theta_ref", "x", "force", "p1", "p2")


def run_cli(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse rejects malformed options this way
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_writes_the_npz_contract(tmp_path, capsys):
    out = tmp_path / "run.npz"
    code, stdout, err = run_cli(
        capsys, "simulate", "--duration", "2.5", "--out", str(out), "--quiet"
    )
    assert code == 0, err
    assert "RMS error" in stdout and "real-time factor" in stdout
    z = load_npz(out)
    for key in CONTRACT:
        assert z[key].dtype == np.float64 and z[key].shape == (2500,), key
    assert np.allclose(np.diff(z["t"]), 1e-3) and z["t"][0] == 0.0
    assert z["status"] == "completed"
    s = z["settings"]
    assert s["duration_s"] == 2.5 and s["controllers"][0]["type"] == "TDE"
    assert s["controllers"][0]["beta_bar"] == 250.0 and s["model_name"] == "pneumatic_sea"
    # pressures are the gas law at the recorded state
    assert z["p1"][0] == pytest.approx(3.6123e-4 * 287 * 293 / 3e-4)
    assert np.all(z["p1"] > 5e4) and np.all(z["p2"] > 5e4)
    # controller internals travel along
    assert z["H_hat"].shape == (2500,) and "sea.H_hat" in z


def test_module_entry_point_runs():
    r = subprocess.run(
        [sys.executable, "-m", "pneuseal_mj", "simulate", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "--controller" in r.stdout and "--no-friction" in r.stdout


def test_options_reach_the_controller(tmp_path, capsys):
    out = tmp_path / "ol.npz"
    code, _, err = run_cli(
        capsys,
        "simulate",
        "--controller",
        "open-loop",
        "--force-amplitude",
        "5",
        "--force-frequency",
        "2",
        "--duration",
        "0.5",
        "--no-friction",
        "--no-disturbance",
        "--out",
        str(out),
        "--quiet",
    )
    assert code == 0, err
    z = load_npz(out)
    assert z["force"] == pytest.approx(5 * np.sin(2 * np.pi * 2 * z["t"]))
    assert z["settings"]["friction"] is False and z["settings"]["disturbance"] is False


def test_settle_time_sets_the_metrics_window(tmp_path, capsys):
    # the same 0.5 s run: the default 2 s window is empty, a 0.3 s one holds t = 0.3 .. 0.499
    code, stdout, _ = run_cli(capsys, "simulate", "--duration", "0.5", "--quiet")
    assert code == 0 and "no samples after the 2 s settle time" in stdout
    out = tmp_path / "run.npz"
    code, stdout, err = run_cli(
        capsys,
        "simulate",
        "--duration",
        "0.5",
        "--settle-time",
        "0.3",
        "--out",
        str(out),
        "--quiet",
    )
    assert code == 0, err
    assert "after 0.3 s: RMS error" in stdout
    z = load_npz(out)
    assert z["settings"]["settle_time_s"] == 0.3
    m = z["metrics"][0]
    assert m["samples_after_settle"] == 200 and m["settle_time_s"] == 0.3
    e = (z["theta_ref"] - z["theta"])[z["t"] >= 0.3]
    assert m["rms_error_rad"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    # the window changes no sample: the run itself is the default one
    code, _, err = run_cli(
        capsys, "simulate", "--duration", "0.5", "--out", str(tmp_path / "d.npz"), "--quiet"
    )
    assert code == 0, err
    assert np.array_equal(load_npz(tmp_path / "d.npz")["theta"], z["theta"])


def test_the_cli_reference_lists_every_simulate_option():
    # the controller options are generated (test_tunables checks those); this covers the rest
    import argparse
    from pathlib import Path

    from pneuseal_mj.cli import add_simulate_arguments

    text = (Path(__file__).resolve().parents[1] / "docs" / "CLI.md").read_text()
    block = text[text.index("pneuseal simulate [options]") : text.index("pneuseal reproduce")]
    parser = argparse.ArgumentParser(add_help=False)
    add_simulate_arguments(parser)
    flags = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    assert "--settle-time" in flags
    assert not [f for f in flags if f not in block], "docs/CLI.md's simulate block lacks an option"


def bad_model(tmp_path, edit):
    p = tmp_path / "bad.xml"
    p.write_text(edit(model_path().read_text()))
    return str(p)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["simulate", "--controller", "pid"], "unknown controller 'pid'"),
        (["simulate", "--duration", "-1"], "must be a finite number > 0"),
        (["simulate", "--beta-bar", "inf"], "must be a finite number > 0"),
        (["simulate", "--seed", "-1"], "must be >= 0"),
        (
            ["simulate", "--settle-time", "-0.1"],
            "--settle-time: '-0.1' must be a finite number >= 0",
        ),
        (["simulate", "--settle-time", "inf"], "--settle-time: 'inf' must be a finite number >= 0"),
        (["simulate", "--duration", "0.00001"], "at least one control period"),
        (
            ["simulate", "--controller", "open-loop", "--force-amplitude", "inf"],
            "--force-amplitude: 'inf' must be a finite number",
        ),
        (
            ["simulate", "--controller", "open-loop", "--force-amplitude", "nan"],
            "--force-amplitude: 'nan' must be a finite number",
        ),
        (
            ["simulate", "--controller", "tde-learning", "--gamma", "nan"],
            "--gamma: 'nan' must be a finite number",
        ),
        (["simulate", "--reference", "cosine:nan"], "must be finite"),
        (["simulate", "--model", "/no/such/model.xml"], "not found"),
        (["simulate", "--out", "/no/such/dir/run.npz"], "does not exist"),
        (["simulate", "--controller", "open-loop", "--beta-bar", "100"], "does not apply"),
        (["simulate", "--reference", "spiral:3"], "unknown trajectory"),
    ],
)
def test_bad_input_is_one_line(capsys, argv, needle):
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda s: s[: len(s) // 3], "malformed MJCF"),
        (
            lambda s: s.replace(
                'data="0.0011 0.0009 0.0003 0.0003', 'data="0.0011 0.0009 0 0.0003'
            ),
            "volume_front_m3",
        ),
        (lambda s: s.replace("3.6123e-4 3.6123e-4", "-1 3.6123e-4"), "air_mass_front_kg"),
    ],
)
def test_bad_model_files(tmp_path, capsys, edit, needle):
    code, _, err = run_cli(
        capsys, "simulate", "--model", bad_model(tmp_path, edit), "--duration", "0.1"
    )
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and needle in err


@pytest.mark.parametrize("path", ["/proc/pneuseal-run.npz", "/sys/pneuseal-run.npz"])
def test_unwritable_output_fails_before_running(capsys, path):
    # /proc and /sys refuse new files even to root, so this holds for CI's root user too
    code, stdout, err = run_cli(capsys, "simulate", "--out", path)
    assert code == 2 and "not writable" in err and stdout == ""
    assert len(err.strip().splitlines()) == 1


def test_diverging_run_exits_1_and_keeps_its_samples(tmp_path, capsys):
    out = tmp_path / "div.npz"
    code, stdout, err = run_cli(
        capsys, "simulate", "--beta-bar", "40", "--out", str(out), "--quiet"
    )
    assert code == 1
    assert len(err.strip().splitlines()) == 1 and "simulation stopped" in err and "saved" in err
    z = load_npz(out)
    assert 0 < len(z["t"]) < 10000 and z["status"] != "completed"
    for key in CONTRACT:
        assert np.isfinite(z[key]).all()


@pytest.mark.parametrize("outdir", ["/proc/pneuseal-out", "/etc/hostname"])
def test_reproduce_bad_outdir_is_one_line(capsys, outdir):
    code, stdout, err = run_cli(capsys, "reproduce", "fig1b", "--outdir", outdir)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "output directory" in err


def test_build_to_unwritable_path_is_one_line(capsys):
    from pneuseal_mj import build

    code = build.main([str(model_path("arm2/arm2.toml")), "-o", "/proc/x.xml"])
    err = capsys.readouterr().err
    assert code == 2 and "not writable" in err and len(err.strip().splitlines()) == 1
