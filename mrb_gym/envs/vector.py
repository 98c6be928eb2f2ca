"""The batched Gymnasium env on one numpy BatchSim (gymnasium 1.x ``VectorEnv``; SB3's VecEnv: ``agents.vec_env``)."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import observation as ob
from .core import BatchSim, check_action, reset_options


def seeded_rngs(seed: "int | Sequence[int] | None", n: int):
    """The BatchSim RNG for a reset seed: None -> None (keep the current stream); an int -> one
    Generator for the whole batch (fast); a sequence of n ints -> n Generators, sim k seeded
    with seed[k], so sim k draws what a single env reset with seed[k] draws."""
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return seeding.np_random(int(seed))[0]
    seeds = list(seed)
    if len(seeds) != n or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in seeds):
        raise ValueError(f"seed must be an int, None or a sequence of {n} ints (one per sub-env), got {seed!r}")
    return [seeding.np_random(int(x))[0] for x in seeds]


def _check_cap(max_episode_steps):
    if max_episode_steps is not None and not (isinstance(max_episode_steps, int) and max_episode_steps >= 1):
        raise ValueError(f"max_episode_steps must be None (the scenario's duration) or an int >= 1, "
                         f"got {max_episode_steps!r}")
    return max_episode_steps or np.iinfo(np.int64).max


class MRBrakeVectorEnv(VectorEnv):
    """``num_envs`` MR-brake rigs stepped together in numpy (the ``vector_entry_point``).

    Same arguments as ``MRBrakeEnv`` plus ``num_envs`` and ``max_episode_steps`` (an optional
    cap in steps on top of the scenario's duration, which ends every episode, as in the single env).
    Autoreset follows gymnasium's default NEXT_STEP mode: after a sub-env ends, the next
    ``step`` resets it, ignores its action and returns its first observation with reward 0.
    ``infos`` holds ``core.INFO_KEYS`` as arrays of shape (num_envs,).

    Seeding: ``reset(seed=s)`` with an int gives one random stream for the batch (the fast path;
    the sub-envs' draws interleave); ``reset(seed=[s_0, ..., s_(n-1)])`` gives sub-env i its own
    stream, and it then behaves exactly as ``MRBrakeEnv`` reset with ``seed=s_i``, across
    autoresets.  With ``num_envs=1`` an int seed is the single env's stream too.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.sim = BatchSim(num_envs, **kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = _check_cap(max_episode_steps)
        self._no_cap = np.iinfo(np.int64).max  # _check_cap's "no cap": no comparison needed
        self.single_action_space = spaces.Box(0.0, self.sim.i_max, (1,), np.float32)
        self.single_observation_space = spaces.Box(ob.LOW, ob.HIGH, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._rng, _ = seeding.np_random(None)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        rng = seeded_rngs(seed, self.num_envs)
        if rng is not None:
            self._rng = rng
        self.sim.reset(self._rng, scenario=reset_options(options).get("scenario"))
        self._autoreset[:] = False
        self._started = True
        return self.sim.observe(), self.sim.info()

    def step(self, actions):
        if not self._started:
            raise ResetNeeded("MRBrakeVectorEnv: call reset() before step()")
        a = check_action(actions, (self.num_envs, 1))[:, 0]
        ar = self._autoreset
        if ar.any():
            # next-step autoreset: these envs start over; their action this step is ignored, and
            # the noise draw of their discarded step is their first reading's (so each keeps the
            # single env's stream)
            ii = np.flatnonzero(ar)
            r, term = self.sim.step(a, self._rng, restart=ii)
            self.sim.restart(self._rng, ii)
            r[ii] = 0.0
            term[ii] = False
            ended = term | ar
        else:
            r, term = self.sim.step(a, self._rng)
            ended = term
        trunc = self.sim.truncated()
        if self.max_episode_steps < self._no_cap:
            trunc |= self.sim.steps >= self.max_episode_steps
        trunc &= ~ended
        self._autoreset = term | trunc
        return self.sim.observe(), r, term, trunc, self.sim.info()
