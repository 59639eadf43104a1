import sys

# pytest rewrites the asserts of every test module, and of every module of hypothesis (a pytest
# plugin's package is rewritten too), and caches the result beside the source. Under
# PYTHONDONTWRITEBYTECODE=1 it rewrites them again on every run: measured 2.5 s of CPU for
# collecting the suite instead of 1.2 s, paid again by each xdist worker. So the caches are
# written while the tests are imported (they go to __pycache__, which git ignores), and the
# setting is restored once they are collected.
_DONT_WRITE_BYTECODE = sys.dont_write_bytecode
sys.dont_write_bytecode = False

import pytest  # noqa: E402

from pneuseal_mj.model import PneumaticModel  # noqa: E402
from pneuseal_mj.params import UnitParams  # noqa: E402


def pytest_collection_finish(session):
    sys.dont_write_bytecode = _DONT_WRITE_BYTECODE


# The longest files first. `pytest -n 2` hands whole files to the workers in collection order
# (--dist loadfile), each worker taking the next file when it is done; when a long file comes
# last, one worker runs it alone while the other idles. Longest first keeps both busy to the end.
# Order measured with --durations (per-file totals); a file not listed keeps its place after them.
LONGEST_FIRST = (
    "test_fuzz.py",
    "test_reproduce.py",
    "test_viewer.py",
    "test_sweep.py",
    "test_controllers.py",
    "test_callback_cache.py",
    "test_sweep_cluster.py",
    "test_live_view.py",
    "test_video.py",
    "test_sweep_resume.py",
    "test_sweep_recording.py",
    "test_fit_joints.py",
    "test_batch.py",
    "test_rerun_compare.py",
    "test_fuzz_inputs.py",
    "test_reference_plant.py",
    "test_fit.py",
    "test_docs.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


@pytest.fixture(scope="session")
def sea():
    """The bundled single-joint model."""
    return PneumaticModel.load()


@pytest.fixture(scope="session")
def table1():
    return UnitParams()


@pytest.fixture(scope="session")
def fig4_rrd(tmp_path_factory):
    """`pneuseal reproduce fig4 --rrd DIR` through the CLI: the recording, its metrics rows,
    the study's output directory ("out") and the paths the CLI printed ("printed").

    Made once per test session, not once per xdist worker: the files using it (the viewer's and
    the comparison's) may run on different workers, which share the base temporary directory's
    parent. The first worker to take the lock runs the study; the other waits, then reads the
    same files (nothing writes to them afterwards)."""
    import contextlib
    import csv
    import fcntl
    import io
    import os

    from pneuseal_mj import cli

    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    d = shared / "fig4rrd"
    with open(shared / "fig4rrd.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (d / "complete").exists():
            argv = ["reproduce", "fig4", "--outdir", str(d / "out"), "--rrd", str(d / "rrd")]
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                assert cli.main(argv) == 0
            d.joinpath("printed.txt").write_text(printed.getvalue())
            (d / "complete").touch()
    with open(d / "out" / "fig4_metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return {
        "rrd": d / "rrd" / "fig4.rrd",
        "rows": rows,
        "out": d / "out",
        "printed": (d / "printed.txt").read_text().split(),
    }


# Property tests (tests/test_fuzz.py). The default profile "ci": 200 examples per property,
# derandomized (CI sees the same inputs every run), no example database on disk. "explore"
# (`pytest tests/test_fuzz.py --hypothesis-profile explore`): a fresh random search each run,
# 1000 examples per property. Neither uses hypothesis' deadline: a run's wall time on a loaded
# machine varies 10x; a hang is caught by test_fuzz.time_limit instead.
from hypothesis import HealthCheck, settings  # noqa: E402

_common = dict(
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile("ci", max_examples=200, derandomize=True, **_common)
settings.register_profile("explore", max_examples=1000, derandomize=False, **_common)
settings.load_profile("ci")
