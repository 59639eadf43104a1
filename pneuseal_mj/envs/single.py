"""``PneumaticSEAEnv``: one environment on one ``MuJoCoPlant`` (package docstring)."""

import copy

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import gas
from ..errors import ParameterError
from ..live import Window, require_display
from ..loop_build import per_item
from ..model import PneumaticModel
from ..perturb import nominal_values, parse_spec
from ..plants import MuJoCoPlant, Observation
from ..render import FrameRenderer
from ..sampling import Loop, SinglePlant, hold_steps
from ..simulation import Settings
from ..trajectories import Cosine, from_spec
from .episode import (
    DEFAULT_MAX_FORCE_N,
    HUMAN_INTERVAL_S,
    OBS_PER_UNIT,
    RENDER_MODES,
    RUN_DEFAULTS,
    ClosedWhenCollected,
    Episode,
    check_actions,
    episode_seed,
    finite_number,
    observation_of,
    step_reward,
    terminal_reward,
)

_FIRST = np.zeros(1, dtype=np.intp)  # the one simulation of a single environment


class PneumaticSEAEnv(ClosedWhenCollected, gym.Env):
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

    metadata = {
        "render_modes": list(RENDER_MODES),
        "render_fps": 1.0 / RUN_DEFAULTS.control_period_s,
    }

    def __init__(
        self,
        model=None,
        control_period_s=RUN_DEFAULTS.control_period_s,
        duration_s=RUN_DEFAULTS.duration_s,
        reference=None,
        noise=RUN_DEFAULTS.noise,
        position_noise_rad=RUN_DEFAULTS.position_noise_rad,
        acceleration_noise_rad_s2=RUN_DEFAULTS.acceleration_noise_rad_s2,
        velocity_estimate=RUN_DEFAULTS.velocity_estimate,
        sensor_startup=RUN_DEFAULTS.sensor_startup,
        friction=RUN_DEFAULTS.friction,
        disturbance=RUN_DEFAULTS.disturbance,
        max_force_n=DEFAULT_MAX_FORCE_N,
        error_weight=1e4,
        force_weight=1e-6,
        termination_penalty=1e3,
        max_abs_angle_rad=RUN_DEFAULTS.max_abs_angle_rad,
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
        self.max_force_n = finite_number("max_force_n", max_force_n, 0.0, strict=True)
        self.error_weight = finite_number("error_weight", error_weight, 0.0)
        self.force_weight = finite_number("force_weight", force_weight, 0.0)
        self.termination_penalty = finite_number("termination_penalty", termination_penalty)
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
            seed = episode_seed(seed, None)  # a named error for a bad seed, before Gymnasium's
        super().reset(seed=seed)
        if options:
            raise ParameterError(f"reset takes no options, got {sorted(options)}")
        episode = Episode(self, episode_seed(seed, self.np_random))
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
        self._observation = observation_of(loop.measurements, [r[0] for r in loop.ref_values])

    def step(self, action):
        if self._done:
            raise ParameterError("the episode has ended (or never started): call reset() first")
        force, clipped = check_actions(
            action, self.action_space.shape, self.max_force_n, self.unit_names
        )
        clipped = bool(clipped)  # a 0-d array when clipped
        loop, episode = self._loop, self._episode
        loop.begin(episode.k)  # the sample held: what a failure message's time names
        loop.command[0] = force
        loop.hold(_FIRST)
        if not loop.failures:
            loop.measure(episode.k + 1)
        if loop.failures:
            self._release()
            reward = terminal_reward(force, self.force_weight, self.termination_penalty)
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
            step_reward(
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
