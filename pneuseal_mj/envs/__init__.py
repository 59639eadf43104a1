"""Gymnasium environments of the pneumatic SEA, on the plant, sensors and timing of ``simulate``.

Importing this module registers ``pneuseal/PneumaticSEA-v0`` (the bundled single-joint SEA)
and one id per other bundled model (``pneuseal/Arm2-v0``: the two-joint arm), each with
``PneumaticSEAEnv`` for ``gym.make`` and ``PneumaticSEAVectorEnv`` (many environments on one
``batch.BatchPlant``) for ``gym.make_vec``. Needs the ``envs`` extra (gymnasium). See
docs/ENVS.md.

Timing is that of ``simulation.simulate``: ``reset`` observes the plant at t_0 = 0; ``step(a)``
holds the motor forces ``a`` [N] over [t_k, t_k + L) (``L / physics_dt`` physics steps, 10 at
the defaults: the frame skip), then observes at t_{k+1}. The sensors and their noise are those
of ``simulate`` with the same seed, so a controller driven through the environment computes the
same commands as in ``pneuseal simulate`` (tested to 1e-9 on the RMS error).

Observation (float64, ``OBS_PER_UNIT`` = 10 entries per unit, unit-major: entry ``10 i + j``
is field j of unit i in ``unit_names`` order), what the paper's controllers see:

    j  0 measured angle [rad]             5 reference theta_d [rad]
       1 velocity, backward diff [rad/s]  6 theta_d' [rad/s]
       2 measured acceleration [rad/s^2]  7 theta_d'' [rad/s^2]
       3 jerk, backward diff [rad/s^3]    8 theta_d''' [rad/s^3]
       4 snap, 2nd backward diff [rad/s^4] 9 theta_d'''' [rad/s^4]

With ``extra_observations=True`` the observation is a Dict: ``"measured"`` (the vector above),
``"pressure_pa"`` (P1, P2 per unit: 2 i, 2 i + 1) and ``"piston"`` (x [m], x_dot [m/s] per
unit), the last two true (noise-free) values.

Reward of the step from t_k to t_{k+1}:

    r = -error_weight * sum_i e_i(t_{k+1})^2 - force_weight * sum_i F_i(t_k)^2

with the true tracking error e = theta_d - theta [rad], ``error_weight`` [1/rad^2] and
``force_weight`` [1/N^2]. A step that ends in a chamber collapse or a divergence terminates
(``info["status"]`` gives the reason); it returns the last valid observation (t_k) and
``-force_weight sum F^2 - termination_penalty``, since the state at t_{k+1} does not exist.
After ``round(duration_s / L)`` steps the episode is truncated (status "completed").

Actions: one motor force [N] per unit. Finite values outside [-max_force_n, max_force_n] are
clipped to it (``info["action_clipped"]``); a NaN or infinite entry, or a wrong shape, raises
``ParameterError`` before anything is integrated.

``info`` (reset and every step), arrays of one entry per unit: ``time_s`` (the observation's
time t), true ``theta_rad``, ``theta_dot_rad_s``, ``theta_ddot_rad_s2``, ``x_m``,
``x_dot_m_s``, ``theta_ref_rad``, ``error_rad``, ``pressure_front_pa``, ``pressure_back_pa``;
``force_n`` (the force held over the step just taken; zeros at reset), ``action_clipped``,
``status`` ("running", "completed" or the error message), ``seed`` (the episode's noise seed:
``pneuseal simulate --seed`` with it reproduces the noise) and ``parameters`` (the perturbed
values drawn at reset, "UNIT.FIELD" -> absolute value).

The package: ``episode`` (what both share: draw, observation, reward, action check), ``single``,
``vector``, ``policy`` (``ControllerPolicy``); the registration of the ids is here.
"""

import gymnasium as gym

from ..model import DEFAULT_MODEL, bundled_models, models_dir
from .episode import OBS_PER_UNIT, OBSERVATION_FIELDS
from .policy import ControllerPolicy
from .single import PneumaticSEAEnv
from .vector import PneumaticSEAVectorEnv

__all__ = [
    "OBS_PER_UNIT",
    "OBSERVATION_FIELDS",
    "ControllerPolicy",
    "PneumaticSEAEnv",
    "PneumaticSEAVectorEnv",
    "register",
    "registered_ids",
]


def _env_id(relpath):
    folder = relpath.split("/")[0]
    name = (
        "PneumaticSEA"
        if relpath == DEFAULT_MODEL
        else "".join(w.capitalize() for w in folder.split("_"))
    )
    return f"pneuseal/{name}-v0"


def registered_ids():
    """``{env id: bundled model path relative to models/}``, one per bundled model."""
    out = {}
    for path in bundled_models():
        rel = path.relative_to(models_dir()).as_posix()
        out[_env_id(rel)] = rel
    return out


def register():
    """Register every bundled model's environment (idempotent; done on import)."""
    for env_id, rel in registered_ids().items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="pneuseal_mj.envs:PneumaticSEAEnv",
                vector_entry_point="pneuseal_mj.envs:PneumaticSEAVectorEnv",
                kwargs={"model": str(models_dir() / rel)},
            )


register()
