"""The batched Gymnasium env on one numpy BatchSim (gymnasium 1.x ``VectorEnv``; SB3's VecEnv: ``agents.vec_env``)."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import observation as ob
from .core import BatchSim, check_action

DEFAULT_MAX_STEPS = 2000


class MRBrakeVectorEnv(VectorEnv):
    """``num_envs`` MR-brake rigs stepped together in numpy (the ``vector_entry_point``).

    Same arguments as ``MRBrakeEnv`` plus ``num_envs`` and ``max_episode_steps``.
    Autoreset follows gymnasium's default NEXT_STEP mode: after a sub-env ends, the next
    ``step`` resets it, ignores its action and returns its first observation with reward 0.
    ``infos`` holds the true signals as arrays of shape (num_envs,).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = DEFAULT_MAX_STEPS, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.sim = BatchSim(num_envs, **kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps or np.iinfo(np.int64).max
        self.single_action_space = spaces.Box(0.0, self.sim.i_max, (1,), np.float32)
        self.single_observation_space = spaces.Box(ob.LOW, ob.HIGH, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._rng, _ = seeding.np_random(None)
        self._autoreset = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        if seed is not None:
            s = seed if isinstance(seed, int) else int(seed[0])
            self._rng, _ = seeding.np_random(s)
        self.sim.reset(self._rng)
        self._autoreset[:] = False
        return self.sim.observe(), self.sim.info()

    def step(self, actions):
        a = check_action(actions, (self.num_envs, 1))[:, 0]
        ar = self._autoreset
        r, term = self.sim.step(a, self._rng)
        if ar.any():
            # next-step autoreset: these envs start over; their action this step is ignored
            self.sim.reset(self._rng, ar)
            r = np.where(ar, 0.0, r)
            term = term & ~ar
        trunc = (self.sim.steps >= self.max_episode_steps) & ~term & ~ar
        self._autoreset = term | trunc
        return self.sim.observe(), r.astype(np.float64), term, trunc, self.sim.info()

