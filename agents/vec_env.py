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
from mrb_gym.envs.road import HIGH as ROAD_HIGH
from mrb_gym.envs.road import LOW as ROAD_LOW
from mrb_gym.envs.road import RoadSim
from mrb_gym.envs.vector import _check_cap, seeded_rngs


class _OneSimMethods:
    """The VecEnv methods of a VecEnv whose sub-envs are rows of one batched sim: attributes and
    methods live on the VecEnv itself, so every sub-env answers alike."""

    def step_async(self, actions) -> None:
        self._actions = check_action(actions, (self.num_envs, 1))[:, 0]  # A; NaN, inf and text refused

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


def make_sb3_vec_env(num_envs: int = 8, seed: int | None = None, max_episode_steps: int | None = None,
                     **kwargs: Any):
    """An SB3 ``VecEnv`` over one BatchSim, so stable-baselines3 trains on the batched env directly.

    Seeded as SB3 seeds its VecEnvs: sub-env i gets ``seed + i`` (and then behaves as a single
    ``MRBrakeEnv`` reset with that seed); ``seed=None`` draws one fresh stream for the batch.
    Infos carry ``core.INFO_KEYS`` per sub-env, plus SB3's ``terminal_observation``,
    ``TimeLimit.truncated`` and ``episode`` when a sub-env's episode ends.
    """
    from stable_baselines3.common.vec_env import VecEnv

    cap = _check_cap(max_episode_steps)

    class MRBrakeSB3VecEnv(_OneSimMethods, VecEnv):
        """SB3 semantics: same-step autoreset, ``terminal_observation`` and ``TimeLimit.truncated`` in infos."""

        def __init__(self) -> None:
            self.sim = BatchSim(num_envs, **kwargs)
            self.max_episode_steps = cap
            self.render_mode = None  # SB3 asks every VecEnv for it
            super().__init__(num_envs, spaces.Box(ob.LOW, ob.HIGH, dtype=np.float32),
                             spaces.Box(0.0, self.sim.i_max, (1,), np.float32))
            self._rng = seeding.np_random(None)[0] if seed is None else seeded_rngs(
                [seed + i for i in range(num_envs)], num_envs)
            self._actions = np.zeros(num_envs)
            self._ep_ret = np.zeros(num_envs)

        def reset(self):
            seeds = getattr(self, "_seeds", None)
            if seeds and seeds[0] is not None:  # VecEnv.seed(s) asked for s + i per sub-env
                self._rng = seeded_rngs([int(x) for x in seeds], self.num_envs)
            self._reset_seeds()
            self.sim.reset(self._rng)
            self._ep_ret[:] = 0.0
            return self.sim.observe()

        def step_wait(self):
            r, term = self.sim.step(self._actions, self._rng)
            trunc = (self.sim.truncated() | (self.sim.steps >= self.max_episode_steps)) & ~term
            done = term | trunc
            obs = self.sim.observe()
            self._ep_ret += r
            info = self.sim.info()
            infos: list[dict] = [{k: (v[i] if isinstance(v, np.ndarray) else v) for k, v in info.items()}
                                 for i in range(self.num_envs)]
            if done.any():
                for k in np.flatnonzero(done):
                    infos[k].update({"terminal_observation": obs[k].copy(), "TimeLimit.truncated": bool(trunc[k]),
                                     "episode": {"r": float(self._ep_ret[k]), "l": int(self.sim.steps[k]), "t": 0.0}})
                self._ep_ret[done] = 0.0
                self.sim.reset(self._rng, done)
                obs = self.sim.observe()
            return obs, r.astype(np.float32), done, infos

    return MRBrakeSB3VecEnv()


def make_road_sb3_vec_env(num_envs: int = 16, seed: int | None = None, max_episode_steps: int | None = None,
                          infos: bool = False, **kwargs: Any):
    """An SB3 ``VecEnv`` over one RoadSim: same-step autoreset; a stop ends as terminated, the
    ``max_episode_steps``-th period (None: the stop's 60 s time limit at the preset's period) as
    truncated (``TimeLimit.truncated``, so PPO bootstraps there);
    infos carry ``terminal_observation`` and ``episode`` when a sub-env's episode ends.

    ``infos=True``: every row's info holds the road env's keys too (``envs.road.ROAD_INFO_KEYS``,
    ``stop_distance`` once stopped, the values of the period before a same-step reset).  Off by
    default: building 64 dicts a period costs about three times the simulation's own step.

    The rows share one random stream (the RoadSim's): ``seed`` starts it, and ``VecEnv.seed(s)``
    restarts it from ``s`` at the next ``reset``.
    """
    if not isinstance(infos, bool):
        raise ValueError(f"infos must be true or false, got {infos!r}")
    from stable_baselines3.common.vec_env import VecEnv

    cap = _check_cap(max_episode_steps)

    class RoadSB3VecEnv(_OneSimMethods, VecEnv):
        def __init__(self) -> None:
            self.sim = RoadSim(num_envs, **kwargs)
            self.cap = min(cap, self.sim.horizon)
            self.render_mode = None
            super().__init__(num_envs, spaces.Box(ROAD_LOW, ROAD_HIGH, dtype=np.float32),
                             spaces.Box(0.0, self.sim.i_max, (1,), np.float32))
            self._rng, _ = seeding.np_random(seed)
            self._actions = np.zeros(num_envs)
            self._ep_ret = np.zeros(num_envs)

        def reset(self):
            seeds = getattr(self, "_seeds", None)
            if seeds and seeds[0] is not None:  # VecEnv.seed(s): one stream for the batch, from s
                self._rng, _ = seeding.np_random(int(seeds[0]))
            self._reset_seeds()
            self.sim.reset(self._rng)
            self._ep_ret[:] = 0.0
            return self.sim.observe()

        def step_wait(self):
            r, term = self.sim.step(self._actions, self._rng)
            trunc = (self.sim.steps >= self.cap) & ~term
            done = term | trunc
            obs = self.sim.observe()
            self._ep_ret += r
            rows: list[dict] = [{} for _ in range(self.num_envs)] if not infos else _row_infos(self.sim, self.num_envs)
            if done.any():
                for k in np.flatnonzero(done):
                    rows[k].update({"terminal_observation": obs[k].copy(), "TimeLimit.truncated": bool(trunc[k]),
                                    "episode": {"r": float(self._ep_ret[k]), "l": int(self.sim.steps[k]), "t": 0.0}})
                self._ep_ret[done] = 0.0
                self.sim.reset(self._rng, done)
                obs = self.sim.observe()
            return obs, r.astype(np.float32), done, rows

    return RoadSB3VecEnv()


def _row_infos(sim: RoadSim, n: int) -> list[dict]:
    """The road sim's info split into one dict per row (``stop_distance`` only where stopped)."""
    info = sim.info()
    stopped = info.pop("_stop_distance")
    stop = info.pop("stop_distance")
    rows = [{k: v[i] for k, v in info.items()} for i in range(n)]
    for i in np.flatnonzero(stopped):
        rows[i]["stop_distance"] = float(stop[i])
    return rows


def DecelFilterVecEnv(venv: Any, beta: float):
    """Wrap a rig SB3 ``VecEnv`` so its observations' deceleration entry is filtered with β
    (``mrb_gym.envs.observation.DecelFilter``), as the exported policy with ``accel_filter = β``
    filters it: each row starts again at an episode's first observation (SB3's same-step
    autoreset), and ``terminal_observation`` is filtered as the row's next step would have been."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _Wrapper(VecEnvWrapper):
        def __init__(self) -> None:
            super().__init__(venv)
            self.accel_filter = ob.DecelFilter(beta)

        def reset(self):
            self.accel_filter.reset()
            return self.accel_filter(self.venv.reset())

        def step_wait(self):
            obs, rew, done, infos = self.venv.step_wait()
            for i in np.flatnonzero(done):
                if "terminal_observation" in infos[i]:
                    infos[i]["terminal_observation"] = self.accel_filter.terminal(i, infos[i]["terminal_observation"])
            return self.accel_filter(obs, done), rew, done, infos

    return _Wrapper()
