"""The one Policy protocol every controller implements (PID, PPO, exported, rig fallbacks)."""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@runtime_checkable
class Policy(Protocol):
    """stable-baselines3's ``predict`` signature, with the action in amperes.

    ``obs`` has shape (7,) or (n, 7) (see ``mrb_gym.envs.observation``); the action has
    shape (1,) or (n, 1), coil current in A.  ``episode_start`` (n,) bool marks rows whose
    episode just began, so a stateful controller clears their memory.
    """

    name: str

    def reset(self) -> None: ...

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]: ...
