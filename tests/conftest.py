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
