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
"""

import copy
import math
import numbers
from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from controllers.base import Measurement

from . import gas
from .batch import DYNAMICS, BatchPlant, apply_overrides
from .errors import ParameterError
from .live import Window, require_display
from .loop_build import build_loop, per_item
from .model import DEFAULT_MODEL, PneumaticModel, bundled_models, models_dir
from .perturb import draw, nominal_values, parse_spec
from .plants import MuJoCoPlant, Observation
from .render import FrameRenderer
from .sampling import Loop, SinglePlant, hold_steps
from .simulation import Settings
from .trajectories import Cosine, from_spec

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
_FIRST = np.zeros(1, dtype=np.intp)  # the one simulation of a single environment
_RUN = Settings()  # the environment's run defaults are those of simulate's Settings


def _finite_number(name, value, minimum=None, strict=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and minimum is not None:
        ok = value > minimum if strict else value >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        raise ParameterError(f"{name} must be a finite number{bound}, got {value!r}")
    return float(value)


def _episode_seed(seed, rng):
    """The noise seed of an episode: ``seed`` if given, else one drawn from the env's generator."""
    if seed is None:
        return int(rng.integers(0, 2**63 - 1))
    if not (isinstance(seed, numbers.Integral) and seed >= 0):
        raise ParameterError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def _reward(error, force, error_weight, force_weight):
    """Reward of a step from the errors [rad] and forces [N] over the last axis (units)."""
    return -error_weight * (error * error).sum(axis=-1) - force_weight * (force * force).sum(
        axis=-1
    )


def _terminal_reward(force, force_weight, termination_penalty):
    """Reward of a step that ended its episode: no error term (that state does not exist)."""
    return -force_weight * float((force * force).sum()) - termination_penalty


def _check_actions(action, shape, max_force_n, unit_names):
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


class _Episode:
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


def _observation(measurements, references):
    """The observation vector from each unit's ``Measurement`` and five reference derivatives."""
    obs = np.empty(OBS_PER_UNIT * len(measurements))
    for i, (y, r) in enumerate(zip(measurements, references, strict=False)):
        j = OBS_PER_UNIT * i
        obs[j : j + 5] = y
        obs[j + 5 : j + 10] = r
    return obs


class _ClosedWhenCollected:
    """Closing on collection gives the callback slot (and a batch) back for an env never closed."""

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  interpreter shutdown: the module may be half gone
            pass


class PneumaticSEAEnv(_ClosedWhenCollected, gym.Env):
    """The closed loop of ``pneuseal simulate`` with the controller replaced by the agent.

    Arguments (SI; defaults are those of ``pneuseal simulate``):
      model: path, ``PneumaticModel`` or None (the bundled single-joint SEA).
      control_period_s: L, the sample and hold period (a whole number of physics steps).
      duration_s: episode length; truncation after round(duration_s / L) steps.
      reference: a trajectory (object or text spec such as "cosine:0.5:3.14159") for every
        unit, or a list with one per unit; default ``Cosine()``.
      noise, position_noise_rad, acceleration_noise_rad_s2, velocity_estimate, sensor_startup:
        the sensors, as in ``Settings``.
      friction (True, False or "viscous"), disturbance: the plant's uncertainties.
      max_force_n: action bound [N] (same for every unit).
      error_weight [1/rad^2], force_weight [1/N^2], termination_penalty: the reward.
      max_abs_angle_rad: |theta| above this terminates (divergence), as in ``simulate``.
      perturb: None or a spec like a sweep's ``[perturb]`` entries (``perturb.parse_spec``):
        every reset draws those parameters anew (domain randomisation).
      extra_observations: add true pressures and piston state (Dict observation).
      initial_theta, initial_x: per-unit initial hinge angle [rad] and piston position [m].
      render_mode: None, "rgb_array" (``render()`` returns the current state drawn offscreen,
        (height, width, 3) uint8) or "human" (``render()`` shows it in MuJoCo's viewer
        window, also called by every ``reset`` and ``step``); ``metadata["render_fps"]`` is
        1 / control_period_s, one frame per step (``render.FrameRenderer``, docs/VIDEO.md).
      render_size: (width, height) [pixels] of rgb_array frames; camera: as ``--camera``
        (None: the first camera of the model's scene.xml).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1.0 / _RUN.control_period_s}

    def __init__(
        self,
        model=None,
        control_period_s=_RUN.control_period_s,
        duration_s=_RUN.duration_s,
        reference=None,
        noise=_RUN.noise,
        position_noise_rad=_RUN.position_noise_rad,
        acceleration_noise_rad_s2=_RUN.acceleration_noise_rad_s2,
        velocity_estimate=_RUN.velocity_estimate,
        sensor_startup=_RUN.sensor_startup,
        friction=_RUN.friction,
        disturbance=_RUN.disturbance,
        max_force_n=DEFAULT_MAX_FORCE_N,
        error_weight=1e4,
        force_weight=1e-6,
        termination_penalty=1e3,
        max_abs_angle_rad=_RUN.max_abs_angle_rad,
        perturb=None,
        extra_observations=False,
        initial_theta=None,
        initial_x=None,
        render_mode=None,
        render_size=(640, 480),
        camera=None,
    ):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ParameterError(
                f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}"
            )
        if render_mode == "human":
            require_display()  # now, not at the first reset
        if not (
            isinstance(render_size, (tuple, list))
            and len(render_size) == 2
            and all(
                isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 8192
                for v in render_size
            )
        ):
            raise ParameterError(
                f"render_size must be (width, height) in pixels, got {render_size!r}"
            )
        self.render_mode, self._render_size, self._camera, self._drawing = (
            render_mode,
            tuple(render_size),
            camera,
            None,
        )
        if isinstance(model, PneumaticModel):
            # An own MjModel: the callback takes one holder per model object, and several
            # environments (a SyncVectorEnv) may be made from one PneumaticModel.
            self.pmodel = PneumaticModel(copy.copy(model.model), source=model.source)
        else:
            self.pmodel = PneumaticModel.load(model)
        n = len(self.pmodel.units)
        self.unit_names = list(self.pmodel.unit_names)
        if not isinstance(noise, bool) or not isinstance(disturbance, bool):
            raise ParameterError(
                f"noise and disturbance must be True or False, got {noise!r}, {disturbance!r}"
            )
        # Settings checks the loop's and sensors' arguments exactly as simulate does.
        self.settings = Settings(
            duration_s=duration_s,
            control_period_s=control_period_s,
            friction=friction,
            disturbance=disturbance,
            noise=noise,
            position_noise_rad=position_noise_rad,
            acceleration_noise_rad_s2=acceleration_noise_rad_s2,
            velocity_estimate=velocity_estimate,
            sensor_startup=sensor_startup,
            max_abs_angle_rad=max_abs_angle_rad,
        ).validate()
        L = self.settings.control_period_s
        self.metadata = {**self.metadata, "render_fps": 1.0 / L}  # one frame per step
        self.frame_skip = hold_steps(L, self.pmodel.timestep)
        self.n_steps = int(round(self.settings.duration_s / L))
        self.max_force_n = _finite_number("max_force_n", max_force_n, 0.0, strict=True)
        self.error_weight = _finite_number("error_weight", error_weight, 0.0)
        self.force_weight = _finite_number("force_weight", force_weight, 0.0)
        self.termination_penalty = _finite_number("termination_penalty", termination_penalty)
        refs = per_item(reference if reference is not None else Cosine(), n, "reference")
        self.references = [from_spec(r) if isinstance(r, str) else r for r in refs]
        for r in self.references:
            if not callable(getattr(r, "derivatives", None)):
                raise ParameterError(f"reference {r!r} has no derivatives(t) method")
        self.initial_theta = self._per_unit_state("initial_theta", initial_theta, n)
        self.initial_x = self._per_unit_state("initial_x", initial_x, n)
        self.perturbations = parse_spec(perturb) if perturb is not None else ()
        self._nominal = nominal_values(self.pmodel, self.perturbations)
        self.extra_observations = bool(extra_observations)

        self.action_space = spaces.Box(-self.max_force_n, self.max_force_n, (n,), np.float64)
        measured = spaces.Box(-np.inf, np.inf, (OBS_PER_UNIT * n,), np.float64)
        if self.extra_observations:
            self.observation_space = spaces.Dict(
                {
                    "measured": measured,
                    "pressure_pa": spaces.Box(0.0, np.inf, (2 * n,), np.float64),
                    "piston": spaces.Box(-np.inf, np.inf, (2 * n,), np.float64),
                }
            )
        else:
            self.observation_space = measured
        self._plant = None
        self._episode = None
        self._done = True

    @staticmethod
    def _per_unit_state(name, value, n):
        if value is None:
            return None
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            v = np.full(n + 1, np.nan)  # refused below
        v = np.broadcast_to(v, (n,)) if v.ndim == 0 else v
        if v.shape != (n,) or not np.isfinite(v).all():
            raise ParameterError(
                f"{name} must be one finite value or one per unit ({n}), got {value!r}"
            )
        return v.copy()

    @property
    def parameters(self):
        """The perturbed parameters of the current episode ("UNIT.FIELD" -> absolute value)."""
        return {} if self._episode is None else dict(self._episode.parameters)

    # --- episode ---------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        if seed is not None:
            seed = _episode_seed(seed, None)  # a named error for a bad seed, before Gymnasium's
        super().reset(seed=seed)
        if options:
            raise ParameterError(f"reset takes no options, got {sorted(options)}")
        episode = _Episode(self, _episode_seed(seed, self.np_random))
        s = self.settings
        self._release()
        self._episode = episode
        self._plant = MuJoCoPlant(
            episode.pmodel, s.friction, s.disturbance, self.initial_theta, self.initial_x
        )
        # the sample's rules are simulate's (sampling.Loop); the agent decides, not a controller
        self._loop = Loop(SinglePlant(self._plant), None, [self.references], [episode.settings])
        # The plant holds its slot in the MuJoCo callback while the episode runs (entering and
        # leaving it at every step would cost a third of the step).
        self._plant.__enter__()
        try:
            self._loop.measure(0)
        except BaseException:
            self._release()
            raise
        self._done = False
        self._remember()
        self._render_human()
        return self._output(), self._info(np.zeros(len(self.unit_names)), False, "running")

    def _remember(self):
        """Keep the loop's sample: the true state and the observation built from it."""
        loop = self._loop
        o = loop.obs
        self._true = Observation(o.theta[0], o.theta_dot[0], o.theta_ddot[0], o.x[0], o.x_dot[0])
        self._pressure = None
        self._observation = _observation(loop.measurements, [r[0] for r in loop.ref_values])

    def step(self, action):
        if self._done:
            raise ParameterError("the episode has ended (or never started): call reset() first")
        force, clipped = _check_actions(
            action, self.action_space.shape, self.max_force_n, self.unit_names
        )
        clipped = bool(clipped)  # a 0-d array when clipped
        loop, episode = self._loop, self._episode
        loop.command[0] = force
        loop.hold(_FIRST)
        if not loop.failures:
            loop.measure(episode.k + 1)
        if loop.failures:
            self._release()
            reward = _terminal_reward(force, self.force_weight, self.termination_penalty)
            return (
                self._output(),
                reward,
                True,
                False,
                self._info(force, clipped, str(loop.failures[0][1])),
            )
        episode.k += 1
        self._remember()
        obs = self._observation
        reward = float(
            _reward(
                obs[5::OBS_PER_UNIT] - self._true.theta, force, self.error_weight, self.force_weight
            )
        )
        truncated = episode.k >= self.n_steps
        if truncated:
            self._release()
        self._render_human()
        return (
            self._output(),
            reward,
            False,
            truncated,
            self._info(force, clipped, "completed" if truncated else "running"),
        )

    def _pressures(self):
        """True chamber pressures (P1, P2) [Pa] at the last valid sample, computed once."""
        if self._pressure is None:
            # unit by unit on floats: numpy's per-call overhead on arrays of one or two units
            # would be the largest cost of a step
            per_unit = [
                gas.pressures(x, theta, *g)
                for x, theta, g in zip(
                    self._true.x.tolist(),
                    self._true.theta.tolist(),
                    self._episode.unit_geometry,
                    strict=True,
                )
            ]
            self._pressure = tuple(np.array(p) for p in zip(*per_unit, strict=False))
        return self._pressure

    def _output(self):
        obs = self._observation.copy()
        if not self.extra_observations:
            return obs
        p1, p2 = self._pressures()
        return {
            "measured": obs,
            "pressure_pa": np.column_stack((p1, p2)).reshape(-1),
            "piston": np.column_stack((self._true.x, self._true.x_dot)).reshape(-1),
        }

    def _info(self, force, clipped, status):
        true = self._true  # fresh arrays from observe(), never written to afterwards
        ref = self._observation[5::OBS_PER_UNIT].copy()
        p1, p2 = self._pressures()
        return {
            "time_s": self._episode.k * self.settings.control_period_s,
            "theta_rad": true.theta,
            "theta_dot_rad_s": true.theta_dot,
            "theta_ddot_rad_s2": true.theta_ddot,
            "x_m": true.x,
            "x_dot_m_s": true.x_dot,
            "theta_ref_rad": ref,
            "error_rad": ref - true.theta,
            "pressure_front_pa": p1,
            "pressure_back_pa": p2,
            "force_n": force,
            "action_clipped": clipped,
            "status": status,
            "seed": self._episode.seed,
            "parameters": dict(self._episode.parameters),
        }

    def _release(self):
        """End the episode: give the plant's slot in the MuJoCo callback back."""
        self._done = True
        if self._plant is not None and self._plant.forces.active:
            self._plant.__exit__(None, None, None)

    # --- rendering -------------------------------------------------------------------------
    def render(self):
        """The current state drawn (rgb_array: an (height, width, 3) uint8 array; human: shown
        in the viewer window, returns None)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() without a render_mode: make the environment with "
                "render_mode='rgb_array' or 'human'"
            )
            return None
        if self._plant is None:
            raise ParameterError("call reset() before render()")
        if self._drawing is None:
            self._drawing = (
                FrameRenderer(self.pmodel, *self._render_size, camera=self._camera)
                if self.render_mode == "rgb_array"
                else Window(self.pmodel)
            )
        return (
            self._drawing.show(self._plant.data.qpos, min_interval_s=HUMAN_INTERVAL_S)
            if self.render_mode == "human"
            else self._drawing.frame(self._plant.data.qpos)
        )

    def _render_human(self):
        if self.render_mode == "human":
            self.render()

    def close(self):
        self._release()
        self._plant = None
        if self._drawing is not None:
            self._drawing.close()
            self._drawing = None


class PneumaticSEAVectorEnv(_ClosedWhenCollected, VectorEnv):
    """``num_envs`` environments stepped together on one ``batch.BatchPlant``.

    ``PneumaticSEAVectorEnv(num_envs, nthread=None, **kwargs)``: ``kwargs`` are
    ``PneumaticSEAEnv``'s arguments (validated by constructing one); ``nthread`` the batch's
    threads (None: the machine's cores). Each member environment behaves as a
    ``PneumaticSEAEnv`` with the same arguments and seed, to 1e-10 (tested against Gymnasium's
    ``SyncVectorEnv`` of single environments): the same observations, rewards, terminations and
    info, batched with a leading environment axis. Finished environments reset automatically in
    Gymnasium's next-step mode (``metadata["autoreset_mode"]``): the ``step`` after the one that
    ended an episode returns that environment's reset observation with reward 0 and ignores its
    action. ``reset(seed=s)`` seeds environment i with s + i (a list gives one seed each);
    ``options={"reset_mask": mask}`` resets only the masked ones.

    ``perturb`` may list ``UnitParams`` fields only: the batch shares one mass matrix structure,
    so the piston mass, link inertia and mgh are perturbed in the single environment.
    ``info`` holds the single environment's keys as arrays over environments (with Gymnasium's
    ``_key`` masks); ``status`` and ``parameters`` are object arrays.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 1.0 / _RUN.control_period_s,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs, nthread=None, **kwargs):
        if not (
            isinstance(num_envs, numbers.Integral)
            and not isinstance(num_envs, bool)
            and num_envs >= 1
        ):
            raise ParameterError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = config = PneumaticSEAEnv(**kwargs)
        if config.render_mode == "human":
            raise ParameterError(
                "the vector environment renders rgb_array only (one frame per environment)"
            )
        self.render_mode, self._drawing = config.render_mode, None
        self.metadata = {**self.metadata, "render_fps": config.metadata["render_fps"]}
        dynamics = [p.name for p in config.perturbations if p.field in DYNAMICS]
        if dynamics:
            raise ParameterError(
                f"the vector environment perturbs UnitParams fields only; {dynamics} "
                "change the mass matrix: use PneumaticSEAEnv for them"
            )
        if nthread is not None and not (isinstance(nthread, numbers.Integral) and nthread >= 1):
            raise ParameterError(f"nthread must be None or an integer >= 1, got {nthread!r}")
        self.num_envs = n = int(num_envs)
        self.unit_names = config.unit_names
        self.single_observation_space = config.observation_space
        self.single_action_space = config.action_space
        self.observation_space = batch_space(config.observation_space, n)
        self.action_space = batch_space(config.action_space, n)
        s = config.settings
        self.plant = BatchPlant(
            config.pmodel,
            n,
            nthread,
            friction=s.friction,
            disturbance=s.disturbance,
            initial_theta=config.initial_theta,
            initial_x=config.initial_x,
        )
        # the sample's rules are simulate's (sampling.Loop), each environment with its own
        # sample index (they reset one by one); the agent decides instead of a controller
        self._loop = Loop(self.plant, None, [config.references] * n, [s] * n, independent=True)
        # per-simulation parameter rows: written at each reset of a perturbed environment
        self._numeric = self.plant.batch.expand("numeric_data") if config.perturbations else None
        nu = len(self.unit_names)
        self._rngs = [None] * n
        self._episodes = [None] * n
        self._obs = np.zeros((n, OBS_PER_UNIT * nu))
        self._state = {
            k: np.zeros((n, nu)) for k in ("theta", "theta_dot", "theta_ddot", "x", "x_dot")
        }
        self._geometry = np.zeros((8, n, nu))  # _Episode.geometry of each environment
        self._force = np.zeros((n, nu))
        self._clipped = np.zeros(n, dtype=bool)
        self._status = np.full(n, "running", dtype=object)
        self._autoreset = np.zeros(n, dtype=bool)
        self._entered = False
        self._started = False

    def reset(self, *, seed=None, options=None):
        n = self.num_envs
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ParameterError(f"reset takes no options but reset_mask, got {sorted(options)}")
        if seed is None or isinstance(seed, numbers.Integral):
            seeds = [None if seed is None else _episode_seed(seed, None) + i for i in range(n)]
        elif isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != n:
                raise ParameterError(f"seed: got {len(seed)} seeds for {n} environments")
            seeds = [None if x is None else _episode_seed(x, None) for x in seed]
        else:
            raise ParameterError(
                f"seed must be None, an integer >= 0 or one per environment, got {seed!r}"
            )
        super().reset(seed=seeds[0])
        ids = np.arange(n)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ParameterError(
                    f"reset_mask must be a boolean array of shape ({n},) with a True entry"
                )
            ids = np.flatnonzero(mask)
            if not self._started and ids.size < n:
                raise ParameterError("the first reset must reset every environment (no reset_mask)")
        if self.plant is None:
            raise ParameterError("the vector environment is closed")
        if not self._entered:
            self.plant.__enter__()
            self._entered = True
        self._reset_envs(ids, [seeds[i] for i in ids])
        self._autoreset[ids] = False
        self._started = True
        return self._output(), self._info(ids)

    def _reset_envs(self, ids, seeds):
        config = self.config
        for i, seed in zip(ids, seeds, strict=False):
            if seed is not None or self._rngs[i] is None:
                # as gymnasium.Env.reset does: a seed makes a new generator, else keep the old one
                self._rngs[i], _ = seeding.np_random(
                    None if seed is None else _episode_seed(seed, None)
                )
            episode = _Episode(config, _episode_seed(seed, self._rngs[i]))
            self._episodes[i] = episode
            if self._numeric is not None:
                self._numeric[i] = episode.pmodel.model.numeric_data
            self._geometry[:, i] = episode.geometry
        self.plant.reset(np.asarray(ids, dtype=np.int32))  # ctrl back to 0, as in a new MjData
        loop = self._loop
        loop.restart(ids, [self._episodes[i].settings for i in ids])
        true = loop.measure_each(ids, np.zeros(self.num_envs, dtype=np.int64))
        self._store(ids, true)
        for i in ids:
            self._obs[i] = _observation(loop.measurements_of[i], loop.ref[:, i, :].T)
        self._force[ids] = 0.0
        self._clipped[ids] = False
        self._status[ids] = "running"

    def _store(self, ids, true):
        """Keep the true state of environments ``ids`` (their last valid sample)."""
        for key, value in zip(
            ("theta", "theta_dot", "theta_ddot", "x", "x_dot"), true, strict=True
        ):
            self._state[key][ids] = value[ids]

    def step(self, actions):
        if not self._started or self.plant is None:
            raise ParameterError(
                "call reset() before step() (and do not step a closed environment)"
            )
        config, n = self.config, self.num_envs
        force, clipped = _check_actions(
            actions, self.action_space.shape, config.max_force_n, self.unit_names
        )
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        reset_ids = np.flatnonzero(self._autoreset)
        step_ids = np.flatnonzero(~self._autoreset)
        if reset_ids.size:
            self._reset_envs(reset_ids, [None] * reset_ids.size)
        if step_ids.size:
            loop = self._loop
            loop.command[:] = 0.0
            loop.command[step_ids] = force[step_ids]
            loop.hold(step_ids)
            held = [int(i) for i in step_ids if int(i) not in loop.failures]
            k_next = np.array([e.k + 1 for e in self._episodes], dtype=np.int64)
            true = loop.measure_each(held, k_next)
            ok = []
            for i in step_ids:
                failure = loop.failures.get(int(i))
                if failure is not None:
                    terminated[i] = True
                    self._status[i] = str(failure[1])
                    rewards[i] = _terminal_reward(
                        force[i], config.force_weight, config.termination_penalty
                    )
                    continue
                self._episodes[i].k += 1
                self._obs[i] = _observation(loop.measurements_of[i], loop.ref[:, i, :].T)
                ok.append(i)
            ok = np.array(ok, dtype=np.intp)
            if ok.size:
                self._store(ok, true)
                truncated[ok] = [self._episodes[i].k >= config.n_steps for i in ok]
                self._status[ok] = np.where(truncated[ok], "completed", "running")
                e = self._obs[ok, 5::OBS_PER_UNIT] - self._state["theta"][ok]
                rewards[ok] = _reward(e, force[ok], config.error_weight, config.force_weight)
            self._force[step_ids] = force[step_ids]
            self._clipped[step_ids] = clipped[step_ids]
        self._autoreset = terminated | truncated
        return self._output(), rewards, terminated, truncated, self._info(np.arange(n))

    def _pressures(self):
        return gas.pressures(self._state["x"], self._state["theta"], *self._geometry)

    def _output(self):
        obs = self._obs.copy()
        if not self.config.extra_observations:
            return obs
        p1, p2 = self._pressures()
        n = self.num_envs
        return {
            "measured": obs,
            "pressure_pa": np.stack((p1, p2), axis=-1).reshape(n, -1),
            "piston": np.stack((self._state["x"], self._state["x_dot"]), axis=-1).reshape(n, -1),
        }

    def _info(self, ids):
        """The single environment's info keys batched as ``SyncVectorEnv`` batches them: arrays
        over environments, each with its ``_key`` mask (True for ``ids``); ``parameters`` is a
        dict of such arrays."""
        st = self._state
        ref = self._obs[:, 5::OBS_PER_UNIT].copy()
        p1, p2 = self._pressures()
        t = np.array([e.k for e in self._episodes]) * self.config.settings.control_period_s
        info = {
            "time_s": t,
            "theta_rad": st["theta"].copy(),
            "theta_dot_rad_s": st["theta_dot"].copy(),
            "theta_ddot_rad_s2": st["theta_ddot"].copy(),
            "x_m": st["x"].copy(),
            "x_dot_m_s": st["x_dot"].copy(),
            "theta_ref_rad": ref,
            "error_rad": ref - st["theta"],
            "pressure_front_pa": p1,
            "pressure_back_pa": p2,
            "force_n": self._force.copy(),
            "action_clipped": self._clipped.copy(),
            "status": self._status.copy(),
            "seed": np.array([e.seed for e in self._episodes], dtype=np.int64),
            "parameters": {
                name: np.array([e.parameters[name] for e in self._episodes])
                for name in self._episodes[0].parameters
            },
        }
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[ids] = True
        for group in (info, info["parameters"]):
            group.update({f"_{k}": mask.copy() for k in list(group)})
        return info

    def render(self):
        """rgb_array: a tuple with every environment's current state drawn offscreen."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() without a render_mode: make the environment with render_mode='rgb_array'"
            )
            return None
        if self.plant is None or not self._started:
            raise ParameterError(
                "call reset() before render() (and do not render a closed environment)"
            )
        c = self.config
        if self._drawing is None:
            self._drawing = FrameRenderer(c.pmodel, *c._render_size, camera=c._camera)
        return tuple(self._drawing.frame(q) for q in self.plant.batch.bind("qpos"))

    def close_extras(self, **kwargs):
        if self._drawing is not None:
            self._drawing.close()
            self._drawing = None
        if self._entered:
            self._entered = False
            self.plant.__exit__(None, None, None)
        # Free the mujoco.batch.Batch now: one left to the garbage collector (an env in a
        # reference cycle, as some wrappers make) and freed in a forked child hangs that child.
        self.plant = None
        self._numeric = None


class ControllerPolicy:
    """A controller per unit acting on the env: any spec (``registry``: a built-in name, an
    entry-point name, ``PATH.py:CLASS`` or ``MODULE:CLASS``), None for each unit's recommended one.

    >>> policy = ControllerPolicy(env)              # TDE with the model's recommended gains
    >>> obs, info = env.reset(seed=0); policy.reset()
    >>> action = policy(obs, info)

    Each unit's controller sees only its unit's observation entries, as in ``simulate``.
    """

    def __init__(self, env, controller=None, controller_options=None):
        env = env.unwrapped
        self.controllers, _ = build_loop(
            env.pmodel, controller, controller_options, settings=env.settings
        )
        self._extra = env.extra_observations
        self.reset()

    def reset(self):
        for c in self.controllers:
            c.reset()

    def __call__(self, observation, info):
        obs = (
            observation["measured"] if self._extra else observation
        ).tolist()  # same values, faster scalars
        t = info["time_s"]
        out = np.empty(len(self.controllers))
        for i, c in enumerate(self.controllers):
            j = OBS_PER_UNIT * i
            out[i] = c.update(t, Measurement(*obs[j : j + 5]), tuple(obs[j + 5 : j + 10]))
        return out


# --- registration ----------------------------------------------------------------------------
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
