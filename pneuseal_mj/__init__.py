"""pneuseal-mj: a pneumatic series elastic actuator simulated in MuJoCo.

The public API, imported on first use so that ``import pneuseal_mj`` loads neither MuJoCo nor
numba (each name's home module is in ``_API``):

    PneumaticModel.load(path), model_path(name), bundled_models()   the MJCF models
    Settings, run(...) -> SimulationResult (.metrics())               one simulation
    BatchJob, run_batch(model, jobs)                                  many, on mujoco.batch
    plan_sweep(spec), run_sweep(spec, out)                            a sweep file
    PneumaticSEAEnv, PneumaticSEAVectorEnv                            Gymnasium environments
    PneusealError and its subclasses                                  every deliberate error
"""

# First: MuJoCo picks its OpenGL backend when it is imported (headless rendering needs EGL).
from . import gl_backend

gl_backend.choose()

from .errors import (  # noqa: E402  after the OpenGL backend is chosen
    ChamberCollapseError,
    DivergenceError,
    FitError,
    ModelError,
    ParameterError,
    PneusealError,
    SimulationError,
    SweepSpecError,
)

# public name -> (module, attribute)
_API = {
    "PneumaticModel": ("model", "PneumaticModel"),
    "model_path": ("model", "model_path"),
    "bundled_models": ("model", "bundled_models"),
    "Settings": ("simulation", "Settings"),
    "SimulationResult": ("simulation", "SimulationResult"),
    "run": ("runner", "run"),
    "BatchJob": ("batch", "BatchJob"),
    "run_batch": ("batch", "run_batch"),
    "plan_sweep": ("sweep.spec", "plan"),
    "run_sweep": ("sweep.execute", "run_sweep"),
    "PneumaticSEAEnv": ("envs", "PneumaticSEAEnv"),
    "PneumaticSEAVectorEnv": ("envs", "PneumaticSEAVectorEnv"),
}

__all__ = [
    *_API,
    "PneusealError",
    "ModelError",
    "ParameterError",
    "SweepSpecError",
    "SimulationError",
    "ChamberCollapseError",
    "DivergenceError",
    "FitError",
]


def __getattr__(name):
    if name not in _API:
        raise AttributeError(f"module 'pneuseal_mj' has no attribute {name!r}")
    import importlib

    module, attribute = _API[name]
    value = getattr(importlib.import_module(f".{module}", __name__), attribute)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
