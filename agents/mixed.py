"""Several SB3 VecEnvs side by side as one (e.g. half the sims on the ``paper`` preset, half on ``rig``).

``BatchSim`` runs one preset per instance; training on both actuators needs two of them.  The
sub-envs keep their own RNGs: ``seed(s)`` seeds sub-env k with ``s + 1000 k`` (reproducible).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np


def ConcatVecEnv(envs: Sequence[Any]):
    """One SB3 ``VecEnv`` over ``envs`` (same spaces); env indices run through them in order."""
    from stable_baselines3.common.vec_env import VecEnv

    class _Concat(VecEnv):
        def __init__(self) -> None:
            self.envs = list(envs)
            if not self.envs:
                raise ValueError("ConcatVecEnv: no envs")
            e0 = self.envs[0]
            for e in self.envs[1:]:
                if e.observation_space != e0.observation_space or e.action_space != e0.action_space:
                    raise ValueError("ConcatVecEnv: sub-envs must share observation and action spaces")
            self._sizes = [e.num_envs for e in self.envs]
            self._cuts = np.cumsum(self._sizes)[:-1]
            self.render_mode = None
            super().__init__(int(sum(self._sizes)), e0.observation_space, e0.action_space)

        def seed(self, seed: int | None = None):
            if seed is None:
                return [None] * self.num_envs
            out: list = []
            for k, e in enumerate(self.envs):
                out += list(e.seed(seed + 1000 * k) or [])
            return out

        def reset(self):
            return np.concatenate([e.reset() for e in self.envs])

        def step_async(self, actions) -> None:
            for e, a in zip(self.envs, np.split(np.asarray(actions), self._cuts)):
                e.step_async(a)

        def step_wait(self):
            res = [e.step_wait() for e in self.envs]
            obs = np.concatenate([r[0] for r in res])
            rew = np.concatenate([r[1] for r in res])
            done = np.concatenate([r[2] for r in res])
            infos: list[dict] = [i for r in res for i in r[3]]
            return obs, rew, done, infos

        def close(self) -> None:
            for e in self.envs:
                e.close()

        def _idx(self, indices):
            if indices is None:
                return list(range(self.num_envs))
            return [indices] if isinstance(indices, int) else list(indices)

        def _locate(self, i: int):
            k = int(np.searchsorted(np.cumsum(self._sizes), i, side="right"))
            return self.envs[k], i - (int(np.cumsum(self._sizes)[k - 1]) if k else 0)

        def get_attr(self, attr_name: str, indices=None):
            return [self._locate(i)[0].get_attr(attr_name, [self._locate(i)[1]])[0] for i in self._idx(indices)]

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            for i in self._idx(indices):
                e, j = self._locate(i)
                e.set_attr(attr_name, value, [j])

        def env_method(self, method_name: str, *args, indices=None, **kw):
            return [self._locate(i)[0].env_method(method_name, *args, indices=[self._locate(i)[1]], **kw)[0]
                    for i in self._idx(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._idx(indices))

    return _Concat()


def frozen_running_mean_std(rms: Any):
    """A copy of a VecNormalize ``RunningMeanStd`` whose ``update`` does nothing.

    After behaviour cloning the actor is fitted to these exact statistics; letting PPO's
    roll-outs keep moving them would shift every input of the clone under it.
    """

    out = FrozenRunningMeanStd(shape=rms.mean.shape)
    out.mean, out.var, out.count = rms.mean.copy(), rms.var.copy(), rms.count
    return out


try:
    from stable_baselines3.common.running_mean_std import RunningMeanStd as _RMS

    class FrozenRunningMeanStd(_RMS):
        """``RunningMeanStd`` that ignores updates (module level, so VecNormalize pickles it)."""

        def update(self, arr) -> None:  # noqa: D401
            return None
except ImportError:  # pragma: no cover - SB3 is a training dependency only
    pass
