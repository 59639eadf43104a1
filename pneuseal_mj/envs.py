"""Gymnasium environments of the pneumatic SEA, on the plant, sensors and timing of ``simulate``.

Importing this module registers ``pneuseal/PneumaticSEA-v0`` (the bundled single-joint SEA)
and one id per other bundled model (``pneuseal/Arm2-v0``: the two-joint arm). Needs the
``envs`` extra (gymnasium). See docs/ENVS.md.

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
"""

import math
import numbers

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controllers.base import Measurement

from . import gas, runner
from .errors import DivergenceError, ParameterError, SimulationError
from .model import DEFAULT_MODEL, PneumaticModel, bundled_models, models_dir
from .perturb import draw, parse_spec, unit_nominal_values, with_unit_values
from .plants import MuJoCoPlant
from .sensors import ACCELERATION_NOISE_RAD_S2, POSITION_NOISE_RAD, DifferentiatingSensor
from .simulation import Settings
from .trajectories import Cosine, from_spec

OBS_PER_UNIT = 10
OBSERVATION_FIELDS = (
    ("position_rad", "measured angle"), ("velocity_rad_s", "backward difference of the position"),
    ("acceleration_rad_s2", "measured acceleration"), ("jerk_rad_s3", "backward difference of the acceleration"),
    ("snap_rad_s4", "second backward difference of the acceleration"),
    ("theta_d_rad", "reference"), ("theta_d1_rad_s", "reference velocity"),
    ("theta_d2_rad_s2", "reference acceleration"), ("theta_d3_rad_s3", "reference jerk"),
    ("theta_d4_rad_s4", "reference snap"),
)
# Covers the TDE's largest command on the bundled models (4.56 kN in the first samples of the
# default SEA run, 1.97 kN on the arm's elbow), so the TDE policy is never clipped.
DEFAULT_MAX_FORCE_N = 5000.0


def _finite_number(name, value, minimum=None, strict=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict else value >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise ParameterError(f"{name} must be a finite number{bound}, got {value!r}")
    return float(value)


class PneumaticSEAEnv(gym.Env):
    """The closed loop of ``pneuseal simulate`` with the controller replaced by the agent.

    Arguments (SI; defaults are those of ``pneuseal simulate``):
      model: path, ``PneumaticModel`` or None (the bundled single-joint SEA).
      control_period_s: L, the sample and hold period (a whole number of physics steps).
      duration_s: episode length; truncation after round(duration_s / L) steps.
      reference: a trajectory (object or text spec such as "cosine:0.5:3.14159") for every
        unit, or a list with one per unit; default ``Cosine()``.
      noise, position_noise_rad, acceleration_noise_rad_s2, velocity_estimate: the sensors.
      friction (True, False or "viscous"), disturbance: the plant's uncertainties.
      max_force_n: action bound [N] (same for every unit).
      error_weight [1/rad^2], force_weight [1/N^2], termination_penalty: the reward.
      max_abs_angle_rad: |theta| above this terminates (divergence), as in ``simulate``.
      perturb: None or a spec like a sweep's ``[perturb]`` entries (``perturb.parse_spec``):
        every reset draws those parameters anew (domain randomisation). Only ``UnitParams``
        fields for now.
      extra_observations: add true pressures and piston state (Dict observation).
      initial_theta, initial_x: per-unit initial hinge angle [rad] and piston position [m].
    """

    metadata = {"render_modes": []}

    def __init__(self, model=None, control_period_s=1e-3, duration_s=10.0, reference=None,
                 noise=False, position_noise_rad=POSITION_NOISE_RAD,
                 acceleration_noise_rad_s2=ACCELERATION_NOISE_RAD_S2, velocity_estimate="backward",
                 friction=True, disturbance=True, max_force_n=DEFAULT_MAX_FORCE_N,
                 error_weight=1e4, force_weight=1e-6, termination_penalty=1e3,
                 max_abs_angle_rad=50.0, perturb=None, extra_observations=False,
                 initial_theta=None, initial_x=None, render_mode=None):
        if render_mode is not None:
            raise ParameterError(f"render_mode: this environment does not render, got {render_mode!r}")
        self.pmodel = model if isinstance(model, PneumaticModel) else PneumaticModel.load(model)
        n = len(self.pmodel.units)
        self.unit_names = list(self.pmodel.unit_names)
        if not isinstance(noise, bool) or not isinstance(disturbance, bool):
            raise ParameterError(f"noise and disturbance must be True or False, got {noise!r}, {disturbance!r}")
        # Settings checks the loop's and sensors' arguments exactly as simulate does.
        self.settings = Settings(
            duration_s=duration_s, control_period_s=control_period_s, friction=friction,
            disturbance=disturbance, noise=noise, position_noise_rad=position_noise_rad,
            acceleration_noise_rad_s2=acceleration_noise_rad_s2, velocity_estimate=velocity_estimate,
            max_abs_angle_rad=max_abs_angle_rad).validate()
        L = self.settings.control_period_s
        ratio = L / self.pmodel.timestep
        self.frame_skip = int(round(ratio))
        if self.frame_skip < 1 or abs(ratio - self.frame_skip) > 1e-9 * ratio:
            raise ParameterError(f"control period {L} s is not a whole number of physics steps "
                                 f"({self.pmodel.timestep} s)")
        self.n_steps = int(round(self.settings.duration_s / L))
        self.max_force_n = _finite_number("max_force_n", max_force_n, 0.0, strict=True)
        self.error_weight = _finite_number("error_weight", error_weight, 0.0)
        self.force_weight = _finite_number("force_weight", force_weight, 0.0)
        self.termination_penalty = _finite_number("termination_penalty", termination_penalty)
        refs = runner._per_unit(reference if reference is not None else Cosine(), n, "reference")
        self.references = [from_spec(r) if isinstance(r, str) else r for r in refs]
        for r in self.references:
            if not callable(getattr(r, "derivatives", None)):
                raise ParameterError(f"reference {r!r} has no derivatives(t) method")
        self.initial_theta = self._per_unit_state("initial_theta", initial_theta, n)
        self.initial_x = self._per_unit_state("initial_x", initial_x, n)
        self.perturbations = parse_spec(perturb) if perturb is not None else ()
        self._nominal = unit_nominal_values(self.pmodel, self.perturbations)
        self.extra_observations = bool(extra_observations)

        self.action_space = spaces.Box(-self.max_force_n, self.max_force_n, (n,), np.float64)
        measured = spaces.Box(-np.inf, np.inf, (OBS_PER_UNIT * n,), np.float64)
        if self.extra_observations:
            self.observation_space = spaces.Dict({
                "measured": measured,
                "pressure_pa": spaces.Box(0.0, np.inf, (2 * n,), np.float64),
                "piston": spaces.Box(-np.inf, np.inf, (2 * n,), np.float64)})
        else:
            self.observation_space = measured
        self._plant = None
        self._done = True
        self.parameters = {}

    @staticmethod
    def _per_unit_state(name, value, n):
        if value is None:
            return None
        v = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if np.ndim(value) == 0 else np.asarray(value, float)
        if v.shape != (n,) or not np.isfinite(v).all():
            raise ParameterError(f"{name} must be one finite value or one per unit ({n}), got {value!r}")
        return v.copy()

    # --- episode ---------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options:
            raise ParameterError(f"reset takes no options, got {sorted(options)}")
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63 - 1))
        elif not (isinstance(seed, numbers.Integral) and seed >= 0):
            raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
        self.seed_used = seed = int(seed)
        pos_ss, acc_ss, perturb_ss = np.random.SeedSequence(seed).spawn(3)
        pmodel = self.pmodel
        self.parameters = {}
        if self.perturbations:
            self.parameters = draw(self.perturbations, self._nominal, np.random.default_rng(perturb_ss))
            pmodel = with_unit_values(self.pmodel, self.parameters)
        s = self.settings
        self._release()
        self._plant = MuJoCoPlant(pmodel, s.friction, s.disturbance, self.initial_theta, self.initial_x)
        # The geometry for the pressures in info, as arrays over units.
        self._geometry = tuple(np.array(g) for g in zip(*(u.params.geometry() for u in pmodel.units)))
        n, nu = self.n_steps + 1, len(self.unit_names)
        if s.noise:
            # Same streams and draw order as simulate: sample k gets the same noise there.
            self._noise_pos = np.random.default_rng(pos_ss).normal(0.0, s.position_noise_rad, (n, nu))
            self._noise_acc = np.random.default_rng(acc_ss).normal(0.0, s.acceleration_noise_rad_s2, (n, nu))
        else:
            self._noise_pos = self._noise_acc = np.zeros((n, nu))
        self._sensors = [DifferentiatingSensor(s.control_period_s, s.velocity_estimate) for _ in range(nu)]
        self._k = 0
        self._done = False
        # The plant holds its slot in the MuJoCo callback while the episode runs (entering and
        # leaving it at every step would cost a third of the step).
        self._plant.__enter__()
        try:
            true = self._plant.observe()
        except BaseException:
            self._release()
            raise
        self._true, self._pressure = true, None
        self._observation = self._measure(true)
        return self._output(), self._info(np.zeros(nu), False, "running")

    def step(self, action):
        if self._done:
            raise ParameterError("the episode has ended (or never started): call reset() first")
        force, clipped = self._check_action(action)
        plant, max_angle = self._plant, self.settings.max_abs_angle_rad
        # Loading another model between two steps runs MuJoCo's passive stage for it; that is
        # harmless here (this plant's physics is registered), so it must not trip the check.
        plant.forces.forgive_stray_calls()
        try:
            plant.set_command(force)
            plant.advance(self.frame_skip)
            true = plant.observe()
            if not (np.abs(true.theta) <= max_angle).all():  # also catches NaN
                i = int(np.flatnonzero(~(np.abs(true.theta) <= max_angle))[0])
                raise DivergenceError(
                    f"unit '{self.unit_names[i]}': hinge angle {true.theta[i]:.3g} rad at "
                    f"t = {(self._k + 1) * self.settings.control_period_s:.4f} s exceeds "
                    f"{max_angle} rad (diverged)")
        except SimulationError as exc:
            self._release()
            reward = -self.force_weight * float(force @ force) - self.termination_penalty
            return self._output(), reward, True, False, self._info(force, clipped, str(exc))
        self._k += 1
        self._true = true
        self._pressure = None
        self._observation = obs = self._measure(true)
        e = obs[5::OBS_PER_UNIT] - true.theta
        reward = -self.error_weight * float(e @ e) - self.force_weight * float(force @ force)
        truncated = self._k >= self.n_steps
        if truncated:
            self._release()
        return (self._output(), reward, False, truncated,
                self._info(force, clipped, "completed" if truncated else "running"))

    def _check_action(self, action):
        """(force [N] to apply, whether it was clipped); refuses what cannot be integrated."""
        a = np.array(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            if a.size != self.action_space.shape[0]:
                raise ParameterError(f"action must hold one force [N] per unit ({len(self.unit_names)}), "
                                     f"got shape {a.shape}")
            a = a.reshape(-1)
        if (np.abs(a) <= self.max_force_n).all():  # the usual case; False for NaN
            return a, False
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ParameterError(f"action for unit '{self.unit_names[i]}' is {a[i]}: forces must be "
                                 "finite (nothing was integrated)")
        return np.minimum(np.maximum(a, -self.max_force_n), self.max_force_n), True

    def _measure(self, true):
        k, t = self._k, self._k * self.settings.control_period_s
        obs = np.empty(OBS_PER_UNIT * len(self.unit_names))
        for i, sensor in enumerate(self._sensors):
            y = sensor.measure(true.theta[i] + self._noise_pos[k, i], true.theta_ddot[i] + self._noise_acc[k, i])
            j = OBS_PER_UNIT * i
            obs[j:j + 5] = y
            obs[j + 5:j + 10] = self.references[i].derivatives(t)
        return obs

    def _pressures(self):
        """True chamber pressures (P1, P2) [Pa] at the last valid sample, computed once."""
        if self._pressure is None:
            self._pressure = gas.pressures(self._true.x, self._true.theta, *self._geometry)
        return self._pressure

    def _output(self):
        obs = self._observation.copy()
        if not self.extra_observations:
            return obs
        p1, p2 = self._pressures()
        return {"measured": obs, "pressure_pa": np.column_stack((p1, p2)).reshape(-1),
                "piston": np.column_stack((self._true.x, self._true.x_dot)).reshape(-1)}

    def _info(self, force, clipped, status):
        true = self._true  # fresh arrays from observe(), never written to afterwards
        ref = self._observation[5::OBS_PER_UNIT].copy()
        p1, p2 = self._pressures()
        return {"time_s": self._k * self.settings.control_period_s,
                "theta_rad": true.theta, "theta_dot_rad_s": true.theta_dot,
                "theta_ddot_rad_s2": true.theta_ddot, "x_m": true.x, "x_dot_m_s": true.x_dot,
                "theta_ref_rad": ref, "error_rad": ref - true.theta,
                "pressure_front_pa": p1, "pressure_back_pa": p2, "force_n": force,
                "action_clipped": clipped, "status": status, "seed": self.seed_used,
                "parameters": dict(self.parameters)}

    def _release(self):
        """End the episode: give the plant's slot in the MuJoCo callback back."""
        self._done = True
        if self._plant is not None and self._plant.forces.active:
            self._plant.__exit__(None, None, None)

    def close(self):
        self._release()
        self._plant = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  interpreter shutdown: the module may be half gone
            pass


class ControllerPolicy:
    """One of the package's controllers per unit (``runner.CONTROLLERS``) acting on the env.

    >>> policy = ControllerPolicy(env)              # TDE with the model's recommended gains
    >>> obs, info = env.reset(seed=0); policy.reset()
    >>> action = policy(obs, info)

    Each unit's controller sees only its unit's observation entries, as in ``simulate``.
    """

    def __init__(self, env, controller="tde", controller_options=None):
        env = env.unwrapped
        n = len(env.unit_names)
        names = runner._per_unit(controller, n, "controller")
        options = runner._per_unit(controller_options or {}, n, "controller options")
        options = [runner._with_model_defaults(u, c, o) for u, c, o in zip(env.pmodel.units, names, options)]
        dt = env.settings.control_period_s
        self.controllers = [runner.make_controller(c, dt, o) for c, o in zip(names, options)]
        self._extra = env.extra_observations
        self.reset()

    def reset(self):
        for c in self.controllers:
            c.reset()

    def __call__(self, observation, info):
        obs = (observation["measured"] if self._extra else observation).tolist()  # same values, faster scalars
        t = info["time_s"]
        out = np.empty(len(self.controllers))
        for i, c in enumerate(self.controllers):
            j = OBS_PER_UNIT * i
            out[i] = c.update(t, Measurement(*obs[j:j + 5]), tuple(obs[j + 5:j + 10]))
        return out


# --- registration ----------------------------------------------------------------------------
def _env_id(relpath):
    folder = relpath.split("/")[0]
    name = "PneumaticSEA" if relpath == DEFAULT_MODEL else "".join(w.capitalize() for w in folder.split("_"))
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
            gym.register(env_id, entry_point="pneuseal_mj.envs:PneumaticSEAEnv",
                         kwargs={"model": str(models_dir() / rel)})


register()
