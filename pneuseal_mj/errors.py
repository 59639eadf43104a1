"""Named exceptions. Each carries enough context for a one-line message."""


class PneusealError(Exception):
    """Base class for every error this package raises on purpose."""


class ModelError(PneusealError):
    """A model file or its pneumatic parameters are missing, malformed or unphysical."""


class ParameterError(PneusealError):
    """A simulation, controller or trajectory setting is out of its valid range."""


class SweepSpecError(ParameterError):
    """A sweep file (or a sweep option) is malformed; the message names the key."""


class CallbackSlotError(PneusealError):
    """The process-global MuJoCo passive-force callback slot is in an unexpected state."""


class SimulationError(PneusealError):
    """A run stopped early. ``result`` holds every sample computed before the stop."""

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result


class ChamberCollapseError(SimulationError):
    """A chamber volume reached zero or below: the gas law has no solution there."""

    def __init__(self, unit, chamber, time_s, piston_position_m, volume_m3, result=None):
        self.unit = unit
        self.chamber = chamber
        self.time_s = time_s
        self.piston_position_m = piston_position_m
        self.volume_m3 = volume_m3
        super().__init__(
            f"chamber {chamber} of pneumatic unit '{unit}' collapsed "
            f"(volume {volume_m3:.3e} m^3) at t = {time_s:.4f} s, "
            f"piston position x = {piston_position_m:.5g} m",
            result,
        )


class DivergenceError(SimulationError):
    """The state or the command became non-finite or left its plausible range."""


class MuJoCoError(SimulationError):
    """MuJoCo stopped a step with an error of its own (``mju_error``: an exhausted arena, an
    option it does not know); the message is MuJoCo's, as ``mujoco.FatalError`` would give it."""


class FitError(PneusealError):
    """No unit size or controller setting meets the fit's conditions.

    ``condition`` names the failing one ("range", "size", "gain" or "check"); the message says
    where and by how much.
    """

    def __init__(self, condition, message):
        self.condition = condition
        super().__init__(f"fit: {condition}: {message}")


class MemoryBudgetError(ParameterError):
    """A run's arrays would not fit in the memory available; raised before allocating them."""


class SimulationInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run. ``result`` holds every sample computed before it (status "interrupted").

    A ``KeyboardInterrupt``, not a ``PneusealError``, on purpose: ``except SimulationError`` in a
    user's sweep must not swallow Ctrl-C.
    """

    def __init__(self, result=None):
        super().__init__("interrupted")
        self.result = result


class ControllerError(SimulationError):
    """A controller's ``update`` raised, or returned something that is no finite force: NaN, an
    infinity, or a value of the wrong type or shape. Stops only the simulations that controller
    serves; the message names its class, the unit, what went wrong and the sample time."""
