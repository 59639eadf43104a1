"""What both environments share: an episode's draw and seed, the observation vector, the
reward, the action check and the constants of the observation.
"""

import math
import numbers
from dataclasses import replace

import numpy as np

from ..batch import apply_overrides
from ..errors import ParameterError
from ..perturb import draw
from ..simulation import Settings

OBS_PER_UNIT = 10
RENDER_MODES = ("rgb_array", "human")
HUMAN_INTERVAL_S = 1 / 60  # [s] wall time between window updates in "human" mode (steps are faster)
OBSERVATION_FIELDS = (
    ("position_rad", "measured angle"),
    ("velocity_rad_s", "backward difference of the position"),
    ("acceleration_rad_s2", "measured acceleration"),
    ("jerk_rad_s3", "backward difference of the acceleration"),
    ("snap_rad_s4", "second backward difference of the acceleration"),
    ("theta_d_rad", "reference"),
    ("theta_d1_rad_s", "reference velocity"),
    ("theta_d2_rad_s2", "reference acceleration"),
    ("theta_d3_rad_s3", "reference jerk"),
    ("theta_d4_rad_s4", "reference snap"),
)
# Covers the TDE's largest command on the bundled models (4.56 kN in the first samples of the
# default SEA run, 1.97 kN on the arm's elbow), so the TDE policy is never clipped.
DEFAULT_MAX_FORCE_N = 5000.0
RUN_DEFAULTS = Settings()  # the environment's run defaults are those of simulate's Settings


def finite_number(name, value, minimum=None, strict=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict else value >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise ParameterError(f"{name} must be a finite number{bound}, got {value!r}")
    return float(value)


def episode_seed(seed, rng):
    """The noise seed of an episode: ``seed`` if given, else one drawn from the env's generator."""
    if seed is None:
        return int(rng.integers(0, 2**63 - 1))
    if not (isinstance(seed, numbers.Integral) and seed >= 0):
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def step_reward(error, force, error_weight, force_weight):
    """Reward of a step from the errors [rad] and forces [N] over the last axis (units)."""
    return -error_weight * (error * error).sum(axis=-1) - force_weight * (force * force).sum(
        axis=-1
    )


def terminal_reward(force, force_weight, termination_penalty):
    """Reward of a step that ended its episode: no error term (that state does not exist)."""
    return -force_weight * float((force * force).sum()) - termination_penalty


def check_actions(action, shape, max_force_n, unit_names):
    """(forces [N] to apply, clipped mask per environment) from an action of ``shape``.

    Finite values beyond the bound are clipped; a NaN or an infinity, or a wrong size, raises
    ``ParameterError`` before anything is integrated.
    """
    a = np.array(action, dtype=np.float64)
    if a.shape != shape:
        if a.size != math.prod(shape):
            raise ParameterError(
                f"action must hold one force [N] per unit ({', '.join(unit_names)})"
                f"{' per environment' if len(shape) > 1 else ''}: shape {shape}, got {a.shape}"
            )
        a = a.reshape(shape)
    if (np.abs(a) <= max_force_n).all():  # the usual case; False for NaN
        return a, np.zeros(shape[:-1], dtype=bool) if len(shape) > 1 else False
    if not np.isfinite(a).all():
        where = np.argwhere(~np.isfinite(a))[0]
        env = f"environment {where[0]}, " if len(shape) > 1 else ""
        raise ParameterError(
            f"action for {env}unit '{unit_names[where[-1]]}' is {a[tuple(where)]}: "
            "forces must be finite (nothing was integrated)"
        )
    clipped = np.minimum(np.maximum(a, -max_force_n), max_force_n)
    return clipped, (clipped != a).any(axis=-1)


class Episode:
    """One environment's episode: its seed, the perturbed parameters drawn from it, and its
    sample index k.

    The single and the vector environment both keep one per environment, so an environment of
    either kind started with the same seed sees the same plant and the same noise. The sensor
    noise is ``sampling.NoiseStreams``' (``SeedSequence(seed).spawn(2)``, as in ``simulate``);
    the perturbation draw takes the third child, ``spawn(3)[2]``.
    """

    def __init__(self, env, seed):
        self.seed, self.k = seed, 0
        perturb_ss = np.random.SeedSequence(seed).spawn(3)[2]
        self.parameters = {}
        self.pmodel = env.pmodel
        if env.perturbations:
            self.parameters = draw(
                env.perturbations, env._nominal, np.random.default_rng(perturb_ss)
            )
            self.pmodel = apply_overrides(env.pmodel, self.parameters)
        # gas.pressures' arguments after (x, theta): (A1, A2, V10, V20, m1RT, m2RT, C, n) of each
        # unit, and the same as arrays over units
        self.unit_geometry = [
            (*u.params.geometry(), u.params.polytropic_exponent) for u in self.pmodel.units
        ]
        self.geometry = tuple(np.array(g) for g in zip(*self.unit_geometry, strict=False))
        self.settings = replace(env.settings, seed=seed)


def observation_of(measurements, references):
    """The observation vector from each unit's ``Measurement`` and five reference derivatives."""
    obs = np.empty(OBS_PER_UNIT * len(measurements))
    for i, (y, r) in enumerate(zip(measurements, references, strict=False)):
        j = OBS_PER_UNIT * i
        obs[j : j + 5] = y
        obs[j + 5 : j + 10] = r
    return obs


class ClosedWhenCollected:
    """Closing on collection gives the callback slot (and a batch) back for an env never closed."""

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  interpreter shutdown: the module may be half gone
            pass
