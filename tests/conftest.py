import pytest

from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.params import UnitParams


@pytest.fixture(scope="session")
def sea():
    """The bundled single-joint model."""
    return PneumaticModel.load()


@pytest.fixture(scope="session")
def table1():
    return UnitParams()


@pytest.fixture(scope="session")
def fig4_rrd(tmp_path_factory):
    """`pneuseal reproduce fig4 --rrd DIR` through the CLI: the study recording and its metrics rows."""
    import csv

    from pneuseal_mj import cli

    d = tmp_path_factory.mktemp("fig4rrd")
    assert cli.main(["reproduce", "fig4", "--outdir", str(d / "out"), "--rrd", str(d / "rrd")]) == 0
    with open(d / "out" / "fig4_metrics.csv") as f:
        rows = list(csv.DictReader(f))
    return {"rrd": d / "rrd" / "fig4.rrd", "rows": rows}


# Property tests (tests/test_fuzz.py): a fixed, derandomized search so CI sees the same inputs
# every run; no deadline (runs on a loaded machine vary), no example database on disk.
# HYPOTHESIS_PROFILE=explore searches afresh each run (with PNEUSEAL_FUZZ_SCALE=10: ten times longer).
import os  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

_common = dict(deadline=None, database=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("ci", derandomize=True, **_common)
settings.register_profile("explore", derandomize=False, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
