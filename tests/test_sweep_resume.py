"""pneuseal sweep --resume / --overwrite: an interrupted sweep continues where it stopped, and
a DIR holding a sweep's results is never written over by accident.

The reference for every resumed sweep is the same spec run uninterrupted, in one chunk: the
resumed runs.csv must equal it byte for byte (rows in run order; a simulation of a batch is
independent of the others in it, so the chunking does not change a row; runs.csv has no
wall-time column).
"""

import json
import os
import shutil
import signal
import textwrap
import time

import pytest
from test_sweep import kill_sweep_after_rows

from pneuseal_mj import batch
from pneuseal_mj.cli import main
from pneuseal_mj.sweep import execute as sweep

SPEC = """
[base]
duration = 0.4
settle_time = 0.2
[grid]
beta_bar = [250.0, 400.0]
[perturb]
samples = 4
seed = 3
"sea.air_mass_front_kg" = { relative = 0.1 }
"""
N_RUNS = 8


def write(d, text, name="spec.toml"):
    path = d / name
    path.write_text(textwrap.dedent(text))
    return path


def run_cli(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def text(path):
    """A file's text with its line terminators as written (csv writes \\r\\n)."""
    return path.read_bytes().decode()


def snapshot(d):
    """Every file under d: (bytes, mtime_ns), to show nothing was touched."""
    return {
        p.relative_to(d): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(d.rglob("*"))
        if p.is_file()
    }


class Counting:
    """batch.run_batch, recording which runs each call simulated; optionally Ctrl-C after
    ``stop_after`` calls (as the user's Ctrl-C between two chunks)."""

    def __init__(self, monkeypatch, stop_after=None):
        self.calls, self.stop_after = [], stop_after
        real = batch.run_batch

        def run_batch(pmodel, jobs, **kw):
            if self.stop_after is not None and len(self.calls) == self.stop_after:
                raise KeyboardInterrupt
            self.calls.append([int(j.label.split()[1]) for j in jobs])
            return real(pmodel, jobs, **kw)

        monkeypatch.setattr(batch, "run_batch", run_batch)

    @property
    def runs(self):
        return sorted(r for c in self.calls for r in c)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec, run uninterrupted in one chunk: (spec path, its runs.csv text)."""
    d = tmp_path_factory.mktemp("ref")
    spec = write(d, SPEC)
    assert (
        main(
            [
                "sweep",
                str(spec),
                "--out",
                str(d / "out"),
                "--chunk-size",
                str(N_RUNS),
                "--no-figures",
            ]
        )
        == 0
    )
    return spec, text(d / "out" / "runs.csv")


def interrupted(tmp_path, spec, monkeypatch, capsys, chunks_done=2):
    """DIR after a Ctrl-C once ``chunks_done`` chunks of 2 finished."""
    out = tmp_path / "out"
    counting = Counting(monkeypatch, stop_after=chunks_done)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--chunk-size", 2, "--no-figures")
    assert code == 130 and "--resume continues" in err
    monkeypatch.undo()
    return out, counting.runs


def test_ctrl_c_then_resume_runs_only_the_missing_rows(reference, tmp_path, monkeypatch, capsys):
    spec, expected = reference
    out, first = interrupted(tmp_path, spec, monkeypatch, capsys)
    assert first == [0, 1, 2, 3]
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "interrupted" and info["runs_written"] == 4
    counting = Counting(monkeypatch)
    code, _, err = run_cli(
        capsys, "sweep", spec, "--out", out, "--resume", "--chunk-size", 3, "--no-figures"
    )
    assert code == 0, err
    assert counting.runs == [4, 5, 6, 7]  # the finished rows are not run again
    assert "4 of 8 runs already in runs.csv, 4 to run" in err
    assert text(out / "runs.csv") == expected
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "completed" and info["runs_written"] == N_RUNS and info["resumed"]


def test_sigterm_stops_the_sweep_as_ctrl_c_does(reference, tmp_path, monkeypatch, capsys):
    spec, expected = reference
    out = tmp_path / "out"
    real = batch.run_batch
    calls = []

    def run_batch(pmodel, jobs, **kw):
        calls.append(len(jobs))
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # `kill PID` while the second chunk runs
        return real(pmodel, jobs, **kw)

    monkeypatch.setattr(batch, "run_batch", run_batch)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--chunk-size", 2, "--no-figures")
    assert code == 130 and "--resume continues" in err
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "interrupted" and 2 <= info["runs_written"] <= 4
    monkeypatch.undo()
    assert run_cli(capsys, "sweep", spec, "--out", out, "--resume", "--no-figures")[0] == 0
    assert text(out / "runs.csv") == expected


def test_a_torn_last_line_is_detected_and_that_run_redone(reference, tmp_path, monkeypatch, capsys):
    """As after a power cut: sweep.json still says running, runs.csv ends in half a row."""
    spec, expected = reference
    out, _ = interrupted(tmp_path, spec, monkeypatch, capsys)
    lines = expected.splitlines(keepends=True)
    # header, runs 0-2 complete, and run 3 cut inside its metric cells (same number of commas
    # would not be needed to look complete: only the line terminator says the row is whole)
    (out / "runs.csv").write_text("".join(lines[:4]) + lines[4][:-9], newline="")
    info = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").write_text(json.dumps({**info, "status": "running"}))
    counting = Counting(monkeypatch)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume", "--no-figures")
    assert code == 0, err
    assert counting.runs == [3, 4, 5, 6, 7]
    assert "torn last line" in err
    assert text(out / "runs.csv") == expected


def test_a_damaged_or_foreign_row_is_redone(reference, tmp_path, monkeypatch, capsys):
    spec, expected = reference
    out, _ = interrupted(tmp_path, spec, monkeypatch, capsys, chunks_done=3)  # runs 0-5
    lines = expected.splitlines(keepends=True)
    row2 = lines[3].split(",")
    row2[2] = "999.0"  # the beta_bar cell: not this plan's row 2
    row4 = lines[5].split(",")[:3]  # a row cut short but terminated
    damaged = "".join(lines[:3]) + ",".join(row2) + lines[4] + ",".join(row4) + "\r\n" + lines[6]
    (out / "runs.csv").write_text(damaged, newline="")
    counting = Counting(monkeypatch)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume", "--no-figures")
    assert code == 0, err
    assert counting.runs == [2, 4, 6, 7]
    assert err.count("damaged row") == 2
    assert text(out / "runs.csv") == expected


def test_resuming_a_completed_sweep_runs_nothing(reference, tmp_path, monkeypatch, capsys):
    spec, expected = reference
    out = tmp_path / "out"
    assert run_cli(capsys, "sweep", spec, "--out", out, "--no-figures")[0] == 0
    counting = Counting(monkeypatch)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume", "--no-figures")
    assert code == 0 and counting.calls == [] and "8 of 8 runs already" in err
    assert text(out / "runs.csv") == expected


def test_resume_into_an_empty_dir_runs_the_whole_sweep(reference, tmp_path, capsys):
    spec, expected = reference
    code, _, err = run_cli(
        capsys, "sweep", spec, "--out", tmp_path / "new", "--resume", "--no-figures"
    )
    assert code == 0, err
    assert text(tmp_path / "new" / "runs.csv") == expected


@pytest.mark.parametrize(
    "change, needle",
    [
        (
            lambda spec: spec.write_text(spec.read_text().replace("seed = 3", "seed = 4")),
            "plan hash differs",
        ),
        (
            lambda spec: spec.write_text(
                spec.read_text().replace("duration = 0.4", "duration = 0.5")
            ),
            "plan hash differs",
        ),
        (
            lambda spec: spec.write_text(
                spec.read_text() + '"sea.piston_disturbance_n" = { relative = 0.1 }\n'
            ),
            "plan hash differs",
        ),
    ],
)
def test_resume_refuses_another_spec(reference, tmp_path, monkeypatch, capsys, change, needle):
    spec, _ = reference
    spec = write(tmp_path, spec.read_text(), "mine.toml")
    out, _ = interrupted(tmp_path, spec, monkeypatch, capsys)
    before = snapshot(out)
    change(spec)
    counting = Counting(monkeypatch)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume")
    assert (
        code == 2 and needle in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    )
    assert counting.calls == [] and snapshot(out) == before


def test_resume_refuses_another_version(reference, tmp_path, monkeypatch, capsys):
    spec, _ = reference
    out, _ = interrupted(tmp_path, spec, monkeypatch, capsys)
    info = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").write_text(json.dumps({**info, "pneuseal_mj_version": "0.0.1"}))
    before = snapshot(out)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume")
    assert (
        code == 2 and "written by pneuseal-mj 0.0.1" in err and len(err.strip().splitlines()) == 1
    )
    assert snapshot(out) == before


def test_an_existing_sweep_is_never_overwritten(reference, tmp_path, monkeypatch, capsys):
    """The finished sweep of one spec, then another spec to the same DIR: refused, untouched."""
    spec, expected = reference
    out = tmp_path / "out"
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0
    (out / "notes.txt").write_text("mine")
    before = snapshot(out)
    other = write(tmp_path, "[base]\nduration = 0.2\n", "other.toml")
    counting = Counting(monkeypatch)
    for s in (other, spec):  # another spec, and even the same spec without --resume
        code, _, err = run_cli(capsys, "sweep", s, "--out", out)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert (
            "already holds a sweep's results" in err and "--resume" in err and "--overwrite" in err
        )
    assert counting.calls == [] and snapshot(out) == before
    # runs.csv alone (no sweep.json) is results too
    (out / "sweep.json").unlink()
    before = snapshot(out)
    code, _, err = run_cli(capsys, "sweep", other, "--out", out, "--resume")
    assert code == 2 and "no readable sweep.json" in err and snapshot(out) == before


def test_overwrite_replaces_the_results_and_nothing_else(reference, tmp_path, capsys):
    spec, _ = reference
    out = tmp_path / "out"
    assert run_cli(capsys, "sweep", spec, "--out", out, "--keep-series")[0] == 0
    assert len(list((out / "series").glob("run_*.npz"))) == N_RUNS
    (out / "notes.txt").write_text("mine")
    other = write(
        tmp_path, "[base]\nduration = 0.2\n[grid]\ntau_c = [0.05, 0.0667]\n", "other.toml"
    )
    code, _, err = run_cli(capsys, "sweep", other, "--out", out, "--overwrite")
    assert code == 0, err
    rows = (out / "runs.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("run,status,tau_c,")
    assert not (out / "series").exists() or not list(
        (out / "series").glob("*.npz")
    )  # the old series
    assert (
        not (out / "metrics_vs_beta_bar.png").exists() and (out / "metrics_vs_tau_c.png").exists()
    )
    assert (out / "notes.txt").read_text() == "mine"
    code, _, err = run_cli(capsys, "sweep", other, "--out", out, "--overwrite", "--resume")
    assert code == 2 and "give one" in err


def test_a_second_sweep_into_a_running_dir_is_refused(reference, tmp_path, capsys):
    spec, _ = reference
    out = tmp_path / "out"
    out.mkdir()
    lock = sweep.DirectoryLock(out)  # as a sweep running there holds it
    try:
        code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume")
        assert code == 2 and "another sweep is running" in err
        assert list(out.iterdir()) == []
    finally:
        lock.release()
    assert run_cli(capsys, "sweep", spec, "--out", out, "--no-figures")[0] == 0  # released


def test_rows_are_on_disk_before_sweep_json_counts_them(reference, tmp_path, monkeypatch, capsys):
    """Each chunk's rows are flushed and fsynced before sweep.json is replaced by the new count."""
    spec, _ = reference
    out = tmp_path / "out"
    synced, seen = [], []
    real_fsync, real_write = os.fsync, sweep._write_json
    monkeypatch.setattr(
        os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or real_fsync(fd)
    )

    def write_json(path, data):
        if data.get("status") == "running" and (out / "runs.csv").exists():
            on_disk = len((out / "runs.csv").read_text().splitlines()) - 1
            seen.append((data["runs_written"], on_disk))
        real_write(path, data)

    monkeypatch.setattr(sweep, "_write_json", write_json)
    assert run_cli(capsys, "sweep", spec, "--out", out, "--chunk-size", 3, "--no-figures")[0] == 0
    assert [n for n, _ in seen] == [3, 6, 8] and all(n <= k for n, k in seen)
    assert sum(s.endswith("runs.csv") for s in synced) == 1 + 3  # the header and each chunk
    assert (
        sum(s.endswith("sweep.json.tmp") for s in synced) >= 5
    )  # every sweep.json before its rename
    assert not (out / "sweep.json.tmp").exists()


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_uninterrupted_rows(reference, tmp_path, capsys):
    """A real kill -9 (no finally runs: sweep.json stays "running"), then --resume."""
    spec, expected = reference
    out = tmp_path / "out"
    kill_sweep_after_rows(spec, out, 2, "--chunk-size", "1", "--no-figures")  # two chunks
    info = json.loads((out / "sweep.json").read_text())
    assert info["status"] == "running" and 2 <= info["runs_written"] < N_RUNS
    time.sleep(0.1)
    code, _, err = run_cli(capsys, "sweep", spec, "--out", out, "--resume", "--no-figures")
    assert code == 0, err
    assert text(out / "runs.csv") == expected
    shutil.rmtree(out)
