"""``PneumaticSEAVectorEnv``: many environments on one ``batch.BatchPlant`` (package docstring)."""

import numbers

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .. import gas
from ..batch import DYNAMICS, BatchPlant
from ..errors import ParameterError
from ..render import FrameRenderer
from ..sampling import Loop
from .episode import (
    OBS_PER_UNIT,
    RUN_DEFAULTS,
    ClosedWhenCollected,
    Episode,
    check_actions,
    episode_seed,
    observation_of,
    step_reward,
    terminal_reward,
)
from .single import PneumaticSEAEnv


class PneumaticSEAVectorEnv(ClosedWhenCollected, VectorEnv):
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
        "render_fps": 1.0 / RUN_DEFAULTS.control_period_s,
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
        self._geometry = np.zeros((8, n, nu))  # Episode.geometry of each environment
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
            seeds = [None if seed is None else episode_seed(seed, None) + i for i in range(n)]
        elif isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != n:
                raise ParameterError(f"seed: got {len(seed)} seeds for {n} environments")
            seeds = [None if x is None else episode_seed(x, None) for x in seed]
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
                    None if seed is None else episode_seed(seed, None)
                )
            episode = Episode(config, episode_seed(seed, self._rngs[i]))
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
            self._obs[i] = observation_of(loop.measurements_of[i], loop.ref[:, i, :].T)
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
        force, clipped = check_actions(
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
            k_now = np.array([e.k for e in self._episodes], dtype=np.int64)
            loop.begin_each(k_now)  # each environment's sample held, for its failure messages
            loop.command[:] = 0.0
            loop.command[step_ids] = force[step_ids]
            loop.hold(step_ids)
            held = [int(i) for i in step_ids if int(i) not in loop.failures]
            true = loop.measure_each(held, k_now + 1)
            ok = []
            for i in step_ids:
                failure = loop.failures.get(int(i))
                if failure is not None:
                    terminated[i] = True
                    self._status[i] = str(failure[1])
                    rewards[i] = terminal_reward(
                        force[i], config.force_weight, config.termination_penalty
                    )
                    continue
                self._episodes[i].k += 1
                self._obs[i] = observation_of(loop.measurements_of[i], loop.ref[:, i, :].T)
                ok.append(i)
            ok = np.array(ok, dtype=np.intp)
            if ok.size:
                self._store(ok, true)
                truncated[ok] = [self._episodes[i].k >= config.n_steps for i in ok]
                self._status[ok] = np.where(truncated[ok], "completed", "running")
                e = self._obs[ok, 5::OBS_PER_UNIT] - self._state["theta"][ok]
                rewards[ok] = step_reward(e, force[ok], config.error_weight, config.force_weight)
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
