"""``ControllerPolicy``: any controller spec driving an environment, unit by unit."""

import numpy as np

from ..controllers.base import Measurement
from ..loop_build import build_loop
from .episode import OBS_PER_UNIT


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
