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


@pytest.fixture(scope="session")
def sea():
    """The bundled single-joint model."""
    return PneumaticModel.load()


@pytest.fixture(scope="session")
def table1():
    return UnitParams()


@pytest.fixture(scope="session")
def fig4_rrd(tmp_path_factory):
    """`pneuseal reproduce fig4 --rrd DIR` through the CLI: the recording and its metrics rows."""
    import csv

    from pneuseal_mj import cli

    d = tmp_path_factory.mktemp("fig4rrd")
    assert cli.main(["reproduce", "fig4", "--outdir", str(d / "out"), "--rrd", str(d / "rrd")]) == 0
    with open(d / "out" / "fig4_metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return {"rrd": d / "rrd" / "fig4.rrd", "rows": rows}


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
