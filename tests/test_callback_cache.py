"""The compiled callback is compiled once per machine: later processes load it (without numba),
anything compiled in is in the cache key, a read-only installation caches per user, and a
damaged cache file is recompiled."""

import ctypes
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

import pneuseal_mj
from pneuseal_mj import callback, callback_cache
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.model import PneumaticModel

# One process: the callback's provenance, whether numba was imported, and the forces it applies
# at one state (hex of the float64 bits, so equality is bit for bit).
PROBE = """
import json, sys
import mujoco
from pneuseal_mj import callback_cache
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.model import PneumaticModel
pm = PneumaticModel.load()
with PneumaticForces(pm) as forces:
    d = pm.make_data(); forces.prepare(d)
    d.time, d.qpos[:], d.qvel[:] = 0.3, (0.01, 0.2), (0.4, -1.5)
    mujoco.mj_forward(pm.model, d)
    forces.check(d)
print(json.dumps({"stats": callback_cache.STATS, "numba": "numba" in sys.modules,
                  "forces": [float(v).hex() for v in d.qfrc_passive],
                  "files": sorted(str(p) for f in callback_cache.cache_dirs() if f.is_dir()
                                  for p in f.glob("passive-*.bin"))}))
"""


def probe(env, cwd, pythonpath=None, wrap=()):
    env = {
        k: v for k, v in os.environ.items() if k not in ("PNEUSEAL_CACHE_DIR", "XDG_CACHE_HOME")
    } | env
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    # cwd: not the checkout, whose pneuseal_mj would come first on sys.path ("" for -c)
    out = subprocess.run(
        [*wrap, sys.executable, "-c", PROBE],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_second_process_loads_the_callback_without_compiling(tmp_path):
    env = {"PNEUSEAL_CACHE_DIR": str(tmp_path)}
    first, second = probe(env, tmp_path), probe(env, tmp_path)
    assert first["stats"] == {"loaded": 0, "compiled": 1, "rejected": 0} and first["numba"]
    assert second["stats"] == {"loaded": 1, "compiled": 0, "rejected": 0}
    assert not second["numba"]  # loading needs no numba at all
    assert second["forces"] == first["forces"]
    assert len(first["files"]) == 1 and first["files"] == second["files"]


def test_every_constant_compiled_in_is_in_the_key():
    c = callback.kernel_constants()
    base = callback_cache.key(c)
    assert callback_cache.key(dict(c)) == base
    for name, value in c.items():
        changed = dict(c, **{name: value + (1,) if isinstance(value, tuple) else value + 1})
        assert callback_cache.file_name(callback_cache.key(changed)) != callback_cache.file_name(
            base
        ), name


def test_the_key_covers_versions_sources_and_the_cpu(monkeypatch):
    c = callback.kernel_constants()
    parts = json.loads(callback_cache.key(c))
    assert parts["mujoco"] == mujoco.__version__ and set(parts["versions"]) == {"numba", "llvmlite"}
    assert set(parts["sources"]) == {
        "callback_kernel.py",
        "gas.py",
        "friction.py",
        "disturbance.py",
    }
    assert parts["cpu"][0] and parts["cpu"][1] and "+" in parts["cpu"][2]
    monkeypatch.setenv("NUMBA_CPU_NAME", "generic")  # numba would compile for another CPU
    assert callback_cache.key(c) != json.dumps(parts, sort_keys=True)


def direct_forces(cb, pm, qpos, qvel, t=0.3):
    """qfrc_passive from calling the compiled function directly (not through MuJoCo)."""
    d = pm.make_data()
    PneumaticForces(pm).prepare(d)
    d.time, d.qpos[:], d.qvel[:] = t, qpos, qvel
    d.qfrc_passive[:] = 0.0
    cb.ctypes(pm.model._address, d._address)
    return d.qfrc_passive.copy()


@pytest.mark.slow
def test_a_changed_offset_or_slot_is_compiled_afresh_and_read_there(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUSEAL_CACHE_DIR", str(tmp_path))
    pm = PneumaticModel.load()
    c = callback.kernel_constants()
    stats = callback_cache.STATS
    qpos, qvel = (0.01, 0.2), (0.004, -0.3)
    before = dict(stats)
    right = direct_forces(callback_cache.compiled(c), pm, qpos, qvel)
    again = direct_forces(callback_cache.compiled(c), pm, qpos, qvel)
    assert stats["compiled"] - before["compiled"] == 1 and stats["loaded"] - before["loaded"] == 1
    assert np.array_equal(right, again)
    # qpos read at qvel's offset: a fresh compilation, whose forces are those at qpos = qvel
    moved = direct_forces(
        callback_cache.compiled(dict(c, **{"mjData.qpos": c["mjData.qvel"]})), pm, qpos, qvel
    )
    assert stats["compiled"] - before["compiled"] == 2
    assert np.array_equal(moved, direct_forces(callback_cache.compiled(c), pm, qvel, qvel))
    # the front area read from the back area's slot: another compilation, other forces
    swapped = direct_forces(callback_cache.compiled(dict(c, A1=c["A2"])), pm, qpos, qvel)
    assert stats["compiled"] - before["compiled"] == 3
    assert not np.array_equal(swapped, right)
    assert len(list(tmp_path.glob("passive-*.bin"))) == 3


@pytest.mark.slow
def test_a_damaged_cache_file_is_recompiled_not_run(tmp_path, monkeypatch):
    monkeypatch.setenv("PNEUSEAL_CACHE_DIR", str(tmp_path))
    pm = PneumaticModel.load()
    c = callback.kernel_constants()
    stats = callback_cache.STATS
    qpos, qvel = (0.01, 0.2), (0.004, -0.3)
    right = direct_forces(callback_cache.compiled(c), pm, qpos, qvel)
    (path,) = tmp_path.glob("passive-*.bin")
    good = path.read_bytes()
    code_start = good.index(b"\x7fELF")
    damages = {
        "one flipped byte of machine code": good[: code_start + 200]
        + bytes([good[code_start + 200] ^ 1])
        + good[code_start + 201 :],
        "truncated": good[: len(good) // 2],
        "overwritten with something else": b"\0" * len(good),
        "another key's file under this name": good.replace(b"mujoco", b"mujocO", 1),
    }
    # Each damage is caught where the file is read: rejected (counted), nothing returned, so
    # ``compiled`` compiles afresh. The path after a rejection is the same for every damage, so
    # it runs whole (compile, replace, load again) for the first; the others are read only.
    key_text = callback_cache.key(c)
    for n, (what, blob) in enumerate(damages.items()):
        path.write_bytes(blob)
        before = dict(stats)
        if n:
            assert callback_cache.load_code(key_text) is None, what
            assert stats["rejected"] - before["rejected"] == 1, what
            continue
        assert np.array_equal(direct_forces(callback_cache.compiled(c), pm, qpos, qvel), right), (
            what
        )
        assert (stats["rejected"] - before["rejected"], stats["compiled"] - before["compiled"]) == (
            1,
            1,
        ), what
        assert path.read_bytes() != blob, what  # replaced by the fresh compilation
        after = dict(stats)
        callback_cache.compiled(c)
        assert stats["loaded"] - after["loaded"] == 1, what
    # the intact file put back is read, not rejected: the checks above reject damage only
    path.write_bytes(good)
    before = dict(stats)
    assert callback_cache.load_code(key_text) == good[code_start:]
    assert stats["rejected"] == before["rejected"]


def _read_only_runner(folder):
    """A command prefix that runs a child with ``folder`` read-only: file modes for an ordinary
    user; for root (whom modes do not stop), a private read-only bind mount of it."""
    if os.geteuid() != 0:
        for p in [folder, *folder.rglob("*")]:
            p.chmod(p.stat().st_mode & ~0o222)
        return ()
    assert shutil.which("unshare"), (
        "the read-only installation test needs unshare(1) when run as root"
    )
    f = str(folder)
    return (
        "unshare",
        "-m",
        "sh",
        "-c",
        f'mount --bind "{f}" "{f}" && mount -o remount,bind,ro "{f}" && exec "$@"',
        "sh",
    )


@pytest.mark.slow
def test_a_read_only_installation_caches_in_the_user_cache_directory(tmp_path):
    install = tmp_path / "site"
    shutil.copytree(
        Path(pneuseal_mj.__file__).parent,
        install / "pneuseal_mj",
        ignore=shutil.ignore_patterns("__pycache__"),
    )
    user = tmp_path / "user-cache"
    wrap = _read_only_runner(install)
    env = {"XDG_CACHE_HOME": str(user)}
    try:
        first = probe(env, tmp_path, pythonpath=str(install), wrap=wrap)
        second = probe(env, tmp_path, pythonpath=str(install), wrap=wrap)
    finally:
        for p in [install, *install.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)
    assert first["stats"]["compiled"] == 1 and second["stats"] == {
        "loaded": 1,
        "compiled": 0,
        "rejected": 0,
    }
    assert [Path(f).parent for f in first["files"]] == [user / "pneuseal-mj"]
    assert not (install / "pneuseal_mj" / "__pycache__").exists()
    assert second["forces"] == first["forces"]


def test_the_loaded_code_needs_only_libm():
    cb = callback.compiled_callback()
    c = callback.kernel_constants()
    code = callback_cache.load_code(callback_cache.key(c))
    assert code is not None
    assert set(callback_cache.undefined_symbols(code)) <= {"pow", "sin"}
    # the counter is the compiled code's own: the address it reports is the one check() reads
    assert cb.counter_address == callback._stray.ctypes.data
    assert ctypes.c_int64.from_address(cb.counter_address).value == int(callback._stray[0])
