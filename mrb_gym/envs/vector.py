"""Batched envs on one numpy BatchSim: a gymnasium 1.x ``VectorEnv`` and an SB3 ``VecEnv``."""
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


def make_sb3_vec_env(num_envs: int = 8, seed: int | None = None, max_episode_steps: int = DEFAULT_MAX_STEPS,
                     **kwargs: Any):
    """An SB3 ``VecEnv`` over one BatchSim, so stable-baselines3 trains on the batched env directly."""
    from stable_baselines3.common.vec_env import VecEnv

    class MRBrakeSB3VecEnv(VecEnv):
        """SB3 semantics: same-step autoreset, ``terminal_observation`` and ``TimeLimit.truncated`` in infos."""

        def __init__(self) -> None:
            self.sim = BatchSim(num_envs, **kwargs)
            self.max_episode_steps = max_episode_steps
            self.render_mode = None  # SB3 asks every VecEnv for it
            super().__init__(num_envs, spaces.Box(ob.LOW, ob.HIGH, dtype=np.float32),
                             spaces.Box(0.0, self.sim.i_max, (1,), np.float32))
            self._rng, _ = seeding.np_random(seed)
            self._actions = np.zeros(num_envs)
            self._ep_ret = np.zeros(num_envs)

        def reset(self):
            if self._seeds[0] is not None if hasattr(self, "_seeds") and self._seeds else False:
                self._rng, _ = seeding.np_random(int(self._seeds[0]))
            self._reset_seeds()
            self.sim.reset(self._rng)
            self._ep_ret[:] = 0.0
            return self.sim.observe()

        def step_async(self, actions) -> None:
            self._actions = check_action(actions, (self.num_envs, 1))[:, 0]

        def step_wait(self):
            r, term = self.sim.step(self._actions, self._rng)
            trunc = (self.sim.steps >= self.max_episode_steps) & ~term
            done = term | trunc
            obs = self.sim.observe()
            self._ep_ret += r
            infos: list[dict] = [{} for _ in range(self.num_envs)]
            if done.any():
                for k in np.flatnonzero(done):
                    infos[k] = {"terminal_observation": obs[k].copy(), "TimeLimit.truncated": bool(trunc[k]),
                                "episode": {"r": float(self._ep_ret[k]), "l": int(self.sim.steps[k]), "t": 0.0},
                                "scenario": self.sim.scenarios[k].name}
                self._ep_ret[done] = 0.0
                self.sim.reset(self._rng, done)
                obs = self.sim.observe()
            return obs, r.astype(np.float32), done, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices=None):
            return [getattr(self, attr_name)] * len(self._idx(indices))

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *args, indices=None, **kw):
            return [getattr(self, method_name)(*args, **kw) for _ in self._idx(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._idx(indices))

        def _idx(self, indices):
            if indices is None:
                return range(self.num_envs)
            return [indices] if isinstance(indices, int) else list(indices)

    return MRBrakeSB3VecEnv()
