"""scripts/setup.sh installs only when pyproject.toml, constraints.txt, the extras or the venv's
Python changed since the last install (or with --force). Run on a copy of the checkout whose
.venv/bin/python is a stand-in that logs its calls, so no package is installed."""

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def checkout(tmp_path):
    for name in ("pyproject.toml", "setup.py", "constraints.txt"):
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    venv = tmp_path / ".venv" / "bin"
    venv.mkdir(parents=True)
    log = tmp_path / "calls.log"
    python = venv / "python"
    python.write_text(f'#!/bin/sh\necho "$*" >> "{log}"\n')
    python.chmod(0o755)
    (venv / "pneuseal").write_text("#!/bin/sh\n")
    (venv / "pneuseal").chmod(0o755)
    (tmp_path / ".venv" / "pyvenv.cfg").write_text("version = 3.11.7\n")
    return tmp_path


def setup(checkout, *args):
    out = subprocess.run(
        ["bash", str(checkout / "scripts" / "setup.sh"), *args], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    log = checkout / "calls.log"
    calls = log.read_text().splitlines() if log.exists() else []
    log.unlink(missing_ok=True)
    return calls


def test_setup_installs_once_then_only_after_a_change(checkout):
    first = setup(checkout)
    assert (
        len(first) == 1
        and first[0].startswith("-m pip install")
        and "-c constraints.txt" in first[0]
    )
    assert (checkout / ".venv" / ".setup-stamp").is_file()
    assert setup(checkout) == []  # nothing changed: no pip at all
    assert len(setup(checkout, "--force")) == 1  # --force reinstalls
    assert setup(checkout) == []
    with open(checkout / "constraints.txt", "a") as f:
        f.write("# another pin\n")
    assert len(setup(checkout)) == 1  # constraints changed
    assert setup(checkout) == []
    (checkout / "pyproject.toml").write_text((checkout / "pyproject.toml").read_text() + "\n")
    assert len(setup(checkout)) == 1  # pyproject changed
    (checkout / "setup.py").write_text((checkout / "setup.py").read_text() + "\n")
    assert len(setup(checkout)) == 1  # the package discovery changed
    (checkout / ".venv" / "pyvenv.cfg").write_text("version = 3.12.1\n")
    assert len(setup(checkout)) == 1  # another Python in the venv
    assert setup(checkout) == []


def test_a_failed_install_leaves_no_stamp(checkout):
    python = checkout / ".venv" / "bin" / "python"
    python.write_text("#!/bin/sh\nexit 1\n")
    out = subprocess.run(
        ["bash", str(checkout / "scripts" / "setup.sh")], capture_output=True, text=True
    )
    assert out.returncode != 0
    assert not (checkout / ".venv" / ".setup-stamp").exists()  # the next run tries again


def test_an_unknown_option_is_one_line_and_exit_2(checkout):
    out = subprocess.run(
        ["bash", str(checkout / "scripts" / "setup.sh"), "--fast"], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "--fast" in out.stderr
