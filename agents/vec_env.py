"""stable-baselines3's ``VecEnv`` over one ``BatchSim``: SB3 trains on the batched env directly.

Here, above the core, because it needs stable-baselines3 (``pip install -e .[train]``); the
Gymnasium ``VectorEnv`` of the same simulation is ``mrb_gym.envs.vector.MRBrakeVectorEnv``.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from mrb_gym.envs import observation as ob
from mrb_gym.envs.core import BatchSim, check_action
from mrb_gym.envs.vector import DEFAULT_MAX_STEPS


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
