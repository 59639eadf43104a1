"""Hardening: results survive closed pipes and Ctrl-C, memory is checked before a run,
--record-every keeps metrics exact, clamped motors are recorded as applied, small input traps."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_rerun import Recording

from pneuseal_mj import cli, memory, runner
from pneuseal_mj.errors import (
    MemoryBudgetError,
    ModelError,
    ParameterError,
    SimulationError,
    SimulationInterrupted,
)
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import (
    MEMORY_HEADROOM_BYTES,
    MEMORY_MARGIN,
    SERIES,
    Settings,
    check_memory,
)

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "pneuseal_mj", "simulate"]


def run_cli(capsys, *argv):
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err):
    lines = [line for line in err.splitlines() if line.strip()]
    return len(lines) == 1 and "Traceback" not in err


def model_with(tmp_path, old, new, name="edited.xml"):
    text = model_path().read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


MOTOR = '<motor name="piston_motor" joint="piston_slide" gear="1"/>'


# --- 1. results first; a closed stdout is not an error ------------------------------------------


# slow: each of these three starts a fresh interpreter that imports mujoco and numba and compiles
# the callback (about 1.2 s of CPU each, whatever the simulated duration)
@pytest.mark.slow
@pytest.mark.parametrize(
    "extra,status,code",
    [
        ([], "completed", 0),
        (["--beta-bar", "40", "--duration", "10"], None, 1),  # a run that diverges keeps exit 1
    ],
)
def test_closed_stdout_keeps_results_and_exit_status(tmp_path, extra, status, code):
    out = tmp_path / "run.npz"
    proc = subprocess.Popen(
        CLI + ["--duration", "0.3", "--quiet", "--out", str(out)] + extra,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    proc.stdout.close()  # the reader is gone before the summary is printed (`| head -0`)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == code, err
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err
    z = load_npz(out)
    assert z["status"] == status if status else z["status"] != "completed"


@pytest.mark.slow
def test_pipe_into_head_keeps_results(tmp_path):
    out = tmp_path / "run.npz"
    cmd = " ".join(CLI + ["--duration", "0.3", "--quiet", "--out", str(out)])
    r = subprocess.run(
        ["bash", "-o", "pipefail", "-c", f"{cmd} | head -1"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert r.stdout.startswith("model pneumatic_sea") and len(r.stdout.splitlines()) == 1
    assert load_npz(out)["status"] == "completed"


# --- 2. Ctrl-C ----------------------------------------------------------------------------------


class InterruptAt:
    """A progress callback that presses Ctrl-C once k samples are done."""

    def __init__(self, k):
        self.k, self.calls = k, 0

    def __call__(self, k, n):
        self.calls += 1
        if k >= self.k:
            raise KeyboardInterrupt

    def close(self):  # the command line's progress bar ends its line
        pass


def test_ctrl_c_is_a_keyboard_interrupt_carrying_the_partial_result():
    with pytest.raises(SimulationInterrupted) as info:
        runner.run(settings=Settings(duration_s=2.0), progress=InterruptAt(500))
    exc = info.value
    assert isinstance(exc, KeyboardInterrupt) and not isinstance(exc, SimulationError)
    r = exc.result
    assert r.status == "interrupted" and r.n_samples == 500 and r.n_simulated == 500
    assert all(np.isfinite(v).all() for v in r.series.values())


def test_a_sweep_catching_simulation_error_still_stops_on_ctrl_c():
    finished = []
    with pytest.raises(KeyboardInterrupt):
        for beta in (
            40.0,
            250.0,
            250.0,
        ):  # the first diverges (SimulationError), the second is interrupted
            try:
                runner.run(
                    controller_options={"beta_bar": beta},
                    settings=Settings(duration_s=4.0),
                    progress=InterruptAt(1000) if finished else None,
                )
            except SimulationError:
                finished.append(beta)
                continue
    assert finished == [40.0]


def test_cli_ctrl_c_exits_130_with_the_partial_npz_and_recording(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SampleBar", lambda stream, enabled: InterruptAt(750))
    out, rrd = tmp_path / "r.npz", tmp_path / "r.rrd"
    code, stdout, err = run_cli(
        capsys, "simulate", "--duration", "3", "--out", str(out), "--rrd", str(rrd)
    )
    assert code == 130 and "interrupted" in err and "Traceback" not in err
    z = load_npz(out)
    assert z["status"] == "interrupted" and len(z["t"]) == 750
    assert "status: interrupted" in stdout and "run longer" not in stdout
    rec = Recording(rrd)
    assert rec.static["/run/status"]["TextDocument:text"][0].startswith("interrupted")
    assert len(rec.times_ns("/units/sea/state/hinge_angle_rad")) == 750


@pytest.mark.slow
def test_sigint_exits_130_with_the_partial_npz(tmp_path):
    import pty
    import re
    import select

    out = tmp_path / "r.npz"
    # stderr on a pseudo-terminal turns the progress line on: Ctrl-C is sent once the loop has
    # reported its first chunk, so the run is under way and there is always a partial result.
    # A shell without job control starts background jobs with SIGINT ignored, and children
    # inherit that (then Python installs no handler): give the child the default disposition.
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        CLI + ["--duration", "600", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=slave,
        cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    os.close(slave)

    def read(until, timeout_s=120.0):
        text, deadline = b"", time.monotonic() + timeout_s
        while until not in text and time.monotonic() < deadline:
            if select.select([master], [], [], 1.0)[0]:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # the child closed the terminal
                    break
                if not chunk:
                    break
                text += chunk
        return text

    err = read(b"simulating")
    assert b"simulating" in err, err
    proc.send_signal(signal.SIGINT)
    err += read(b"interrupted\r\n")
    proc.communicate(timeout=120)
    os.close(master)
    assert proc.returncode == 130, err
    z = load_npz(out)
    assert z["status"] == "interrupted" and 0 < len(z["t"]) < 600_000
    # the terminal writes \n as \r\n; the progress bar is redrawn with \r and no newline
    text = re.sub(r"\rsimulating: [^\r\n]*", "", err.decode().replace("\r\n", "\n"))
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pneuseal: interrupted"), err
    assert f"{len(z['t'])} samples saved to {out}" in lines[0]
    assert "Traceback" not in text


# --- 3. memory, --record-every, reference overflow ----------------------------------------------


def test_a_run_that_cannot_fit_is_refused_before_allocating(capsys):
    code, stdout, err = run_cli(capsys, "simulate", "--duration", "1e9")
    assert code == 2 and one_line(err) and stdout == ""
    assert (
        "TiB of results" in err and "--record-every" in err and "1,000,000,000,000 samples" in err
    )
    code, _, err = run_cli(capsys, "simulate", "--duration", "1e300")
    assert code == 2 and one_line(err) and len(err) < 400  # no 300-digit numbers


def test_the_suggested_record_every_fits(monkeypatch):
    available = 1 << 30
    monkeypatch.setattr(memory, "available_bytes", lambda: available)
    with pytest.raises(MemoryBudgetError, match="1 GiB of memory is available"):
        runner.run(settings=Settings(duration_s=1e6))  # refused before allocating 1e9 samples
    n_samples, signals = 10**9, 3
    with pytest.raises(MemoryBudgetError) as info:
        check_memory(n_samples, 1, signals, 0)
    n = int(str(info.value).split("N >= ")[1].split()[0])
    held = check_memory(-(-n_samples // n), 1, signals, 0)  # fits with the suggested N ...
    assert MEMORY_MARGIN * held + MEMORY_HEADROOM_BYTES <= available
    with pytest.raises(MemoryBudgetError):  # ... and not with N - 1
        check_memory(-(-n_samples // (n - 1)), 1, signals, 0)


def test_memory_available_reads_meminfo():
    text = Path("/proc/meminfo").read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("MemAvailable:"))
    kib = int(line.split()[1])
    assert memory.available_bytes() <= kib * 1024 * 1.5 and memory.available_bytes() > 0
    assert memory.format_bytes(8 * 10**12) == "7.28 TiB"


@pytest.mark.parametrize("noise", [False, True])
def test_record_every_keeps_every_nth_sample_and_exact_metrics(noise):
    # 1.5 s with a 1 s settle: 500 samples in the metrics, 450 of them not recorded, as many
    # as the default 2 s settle of a 3 s run left out in proportion
    base = Settings(duration_s=1.5, settle_time_s=1.0, noise=noise, seed=4)
    full = runner.run(settings=base)
    thin = runner.run(settings=Settings(**{**vars(base), "record_every": 10}))
    assert thin.n_samples == 150 and thin.n_simulated == full.n_simulated == 1500
    for k in SERIES:
        assert np.array_equal(thin.series[k], full.series[k][::10]), k
    assert np.array_equal(thin.t, full.t[::10])
    m1, m10 = full.metrics()[0], thin.metrics()[0]
    assert m10["samples_after_settle"] == m1["samples_after_settle"] == 500
    for key in ("rms_error_rad", "max_abs_error_rad", "rms_force_n", "max_abs_force_n"):
        assert m10[key] == pytest.approx(m1[key], rel=1e-12), key
    # at record_every 1 the running sums are today's array metrics, to round-off
    arrays = full.metrics(settle_time_s=1.0 - 1e-12)[0]  # another settle time: from the arrays
    for key in ("rms_error_rad", "max_abs_error_rad", "rms_force_n", "max_abs_force_n"):
        assert arrays[key] == pytest.approx(m1[key], rel=1e-12), key
    # the decimated arrays alone would not give them (the check above can fail)
    e = thin.error[thin.t >= 1.0, 0]
    assert float(np.max(np.abs(e))) < m1["max_abs_error_rad"] or float(
        np.sqrt(np.mean(e**2))
    ) != pytest.approx(m1["rms_error_rad"], rel=1e-12)


@pytest.mark.parametrize("every,chunk", [(7, 5), (300, 250), (1, 3)])
def test_record_every_with_any_chunk_size(every, chunk):
    # a chunk may keep no row at all (every > chunk), or start between kept samples
    full = runner.run(settings=Settings(duration_s=0.7))
    thin = runner.run(settings=Settings(duration_s=0.7, record_every=every, chunk_samples=chunk))
    for k in SERIES:
        assert np.array_equal(thin.series[k], full.series[k][::every]), k
    assert thin.n_simulated == 700 and thin.metrics(settle_time_s=0.2)[0][
        "samples_after_settle"
    ] == len(thin.t[thin.t >= 0.2])


def test_record_every_thins_npz_and_recording(tmp_path, capsys):
    out, rrd = tmp_path / "r.npz", tmp_path / "r.rrd"
    code, stdout, err = run_cli(
        capsys,
        "simulate",
        "--duration",
        "0.5",
        "--record-every",
        "10",
        "--out",
        str(out),
        "--rrd",
        str(rrd),
        "--quiet",
    )
    assert code == 0, err
    z = load_npz(out)
    assert len(z["t"]) == 50 and np.allclose(np.diff(z["t"]), 0.01)
    assert z["settings"]["record_every"] == 10 and "500 samples (50 kept, every 10)" in stdout
    rec = Recording(rrd)
    assert len(rec.times_ns("/units/sea/state/hinge_angle_rad")) == 50
    assert np.array_equal(
        rec.times_ns("/units/sea/state/hinge_angle_rad"), np.arange(50) * 10_000_000
    )


@pytest.mark.parametrize("spec", ["cosine:0.5:1e300", "cosine:1e308:2", "minimum-snap:0:1:1e-80"])
def test_overflowing_reference_is_one_line_before_the_run(capsys, spec):
    code, stdout, err = run_cli(capsys, "simulate", "--reference", spec)
    assert code == 2 and one_line(err) and "overflow" in err and stdout == ""


@pytest.mark.parametrize("bad", ["0", "-3", "1.5", "x"])
def test_record_every_must_be_a_positive_integer(capsys, bad):
    code, _, err = run_cli(capsys, "simulate", "--record-every", bad)
    assert code == 2 and one_line(err) and "--record-every" in err
    with pytest.raises(ParameterError):
        Settings(record_every=0).validate()


# --- 4. actuator limits -------------------------------------------------------------------------


def test_clamped_motor_records_the_applied_force(tmp_path, capsys):
    model = model_with(tmp_path, MOTOR, MOTOR.replace("/>", ' ctrlrange="-10 10"/>'))
    out = tmp_path / "r.npz"
    code, stdout, err = run_cli(
        capsys, "simulate", "--model", str(model), "--duration", "0.5", "--out", str(out), "--quiet"
    )
    z = load_npz(out)
    assert np.abs(z["force"]).max() <= 10.0
    assert np.abs(z["command"]).max() > 100.0  # the controller asked for far more
    clamped = int(np.sum(np.abs(z["command"]) > 10.0))  # independent of the plant's flags
    assert clamped > 0
    assert z["metrics"][0]["force_limited_samples"] == clamped
    assert np.array_equal(z["force"], np.clip(z["command"], -10, 10))
    warnings = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and f"on {clamped} of {len(z['t'])} samples" in warnings[0]
    assert f"limited by the model on {clamped} samples" in stdout
    assert code == (0 if z["status"] == "completed" else 1)


@pytest.mark.parametrize(
    "motor,expect,limited",
    [
        (MOTOR.replace('gear="1"', 'gear="2"'), lambda c: 2 * c, lambda c: 0),  # gear scales
        (
            MOTOR.replace("/>", ' forcerange="-7 7"/>'),
            lambda c: np.clip(c, -7, 7),  # forcerange clamps
            lambda c: int(np.sum(np.abs(c) > 7)),
        ),
    ],
)
def test_gear_and_forcerange_reach_the_recorded_force(tmp_path, motor, expect, limited):
    pm = PneumaticModel.load(model_with(tmp_path, MOTOR, motor))
    r = runner.run(
        pm,
        controller="open-loop",
        controller_options={"amplitude_n": 20},
        settings=Settings(duration_s=0.2),
    )
    c = r.command[:, 0]
    np.testing.assert_allclose(r.force[:, 0], expect(c), rtol=1e-12, atol=0)
    assert r.metrics()[0]["force_limited_samples"] == limited(c)
    assert limited(c) or "gear" in motor


def test_unlimited_motor_applies_the_command():
    r = runner.run(settings=Settings(duration_s=0.3))
    assert np.array_equal(r.force, r.command) and r.metrics()[0]["force_limited_samples"] == 0


# --- 5. smaller things --------------------------------------------------------------------------


def test_out_and_rrd_on_the_same_path_are_refused(tmp_path, capsys):
    p = tmp_path / "same"
    code, stdout, err = run_cli(
        capsys, "simulate", "--out", str(p), "--rrd", str(tmp_path / "." / "same")
    )
    assert code == 2 and one_line(err) and "same file" in err and not p.exists()


def test_unknown_key_in_unit_text_is_named(tmp_path, capsys):
    text = model_path().read_text()
    old = 'data="slide=piston_slide hinge=link_hinge"'
    assert old in text
    p = tmp_path / "m.xml"
    p.write_text(text.replace(old, 'data="slide=piston_slide hinge=link_hinge hnge=x"'))
    code, _, err = run_cli(capsys, "simulate", "--model", str(p))
    assert code == 2 and one_line(err) and "unknown key 'hnge'" in err


def test_seed_without_noise_warns(capsys):
    code, _, err = run_cli(capsys, "simulate", "--duration", "0.01", "--seed", "3", "--quiet")
    assert code == 0 and [ln for ln in err.splitlines() if "warning" in ln] == [
        "pneuseal: warning: --seed has no effect without --noise"
    ]
    code, _, err = run_cli(
        capsys, "simulate", "--duration", "0.01", "--seed", "3", "--noise", "--quiet"
    )
    assert code == 0 and "warning" not in err


def test_model_directory_and_full_parse_error(tmp_path, capsys):
    code, _, err = run_cli(capsys, "simulate", "--model", str(tmp_path))
    assert code == 2 and one_line(err) and "is a directory" in err
    p = tmp_path / "bad.xml"
    p.write_text(model_path().read_text().replace("</worldbody>", "</wrongbody>"))
    code, _, err = run_cli(capsys, "simulate", "--model", str(p))
    assert code == 2 and one_line(err) and "XML parse error" in err
    assert "Error=" in err or "mismatch" in err.lower()  # MuJoCo's reason, not only its first line


def test_stopped_run_summary_and_eso_hint(capsys):
    code, stdout, err = run_cli(
        capsys, "simulate", "--controller", "eso", "--duration", "3", "--quiet"
    )
    assert code == 1 and "run longer" not in stdout and "the run stopped at t = " in stdout
    assert "--tau-o 0.0025" in err and one_line(err)
    code, stdout, err = run_cli(
        capsys, "simulate", "--controller", "eso", "--tau-o", "0.01", "--duration", "3", "--quiet"
    )
    assert "--tau-o 0.0025" not in err  # the user chose the observer: no hint


@pytest.mark.parametrize(
    "spec,needle",
    [
        ("cosine:1:2:3:4", "cosine takes at most 3 values (amplitude_rad:omega_rad_s:offset_rad)"),
        ("cosine:1:two", "omega_rad_s 'two' is not a number"),
    ],
)
def test_reference_spec_messages_name_the_fields(capsys, spec, needle):
    code, _, err = run_cli(capsys, "simulate", "--reference", spec)
    assert code == 2 and one_line(err) and needle in err and "__init__" not in err


def test_model_docs_example_writes_under_out():
    text = (ROOT / "docs" / "MODEL.md").read_text()
    assert 'open("elbow_pneumatic.xml"' not in text and "out/elbow_pneumatic.xml" in text


def test_bad_unit_text_named_in_library():
    from pneuseal_mj.mjcf import parse_joint_text

    with pytest.raises(ModelError, match="unknown key 'valve'"):
        parse_joint_text("slide=a hinge=b valve=c", "pneuseal:u")
    with pytest.raises(ModelError, match="expected"):
        parse_joint_text("slide=a slide=b", "pneuseal:u")
    assert parse_joint_text(" hinge=h  slide=s ", "x") == ("s", "h")
