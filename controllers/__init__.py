"""Sampled-data controllers for the pneumatic SEA. Pure numpy/Python: no MuJoCo import.

Every controller is a plain object with ``dt`` [s] (> 0: discrete time), ``reset()`` and
``update(t, y, ref) -> command [N]``, called once per sample (see ``base.Controller``).
"""

from .base import Controller, Measurement, poly_gains, repeated_pole_gains
from .open_loop import OpenLoop
from .tde import TDE
from .eso import ESO
from .tde_learning import TDELearning
from .tde_lpf import TDELowPass

__all__ = ["Controller", "Measurement", "poly_gains", "repeated_pole_gains", "OpenLoop", "TDE",
           "TDELearning", "TDELowPass", "ESO"]
