"""Sampled-data controllers for the pneumatic SEA. Pure numpy/Python: no MuJoCo import.

Every controller is a plain object built as ``cls(dt, **tunables)``, with ``reset()`` and
``update(t, y, ref) -> command [N]`` called once per sample (see ``base.Controller``). ``dt``
[s] (> 0: discrete time) has no default: the code that runs the controller gives it its loop's
period. Each tunable's kind, default and description live in the constructor's signature and
the class docstring (``tunables``).
"""

from .base import Controller, Measurement, poly_gains, repeated_pole_gains
from .eso import ESO
from .open_loop import OpenLoop
from .tde import TDE
from .tde_learning import TDELearning
from .tde_lpf import TDELowPass

__all__ = [
    "Controller",
    "Measurement",
    "poly_gains",
    "repeated_pole_gains",
    "OpenLoop",
    "TDE",
    "TDELearning",
    "TDELowPass",
    "ESO",
]
