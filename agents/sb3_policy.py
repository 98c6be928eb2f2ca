"""A ``Policy`` around a stable-baselines3 model: VecNormalize statistics and action scaling included."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrb_gym.envs import observation as ob

from .scaling import ActionScaling


class SB3Policy:
    """Amperes out of an SB3 actor that acts in [-1, 1] on VecNormalize-normalized observations.

    Parameters
    ----------
    model : stable_baselines3 BaseAlgorithm
        Trained on ``NormalizedActionVecEnv`` (action space Box(-1, 1, (1,))).
    obs_norm : VecNormalize or None
        Its frozen observation statistics are applied before the network (None: raw obs).
    scaling : ActionScaling
        The map from the network's action to A (``ActionScaling()`` = [0, 8] A).
    name : str
        Shown by evaluate.py.
    """

    def __init__(self, model: Any, obs_norm: Any = None, scaling: ActionScaling | None = None,
                 name: str = "ppo-sb3") -> None:
        space = model.action_space
        if tuple(space.shape) != (1,) or not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
            raise ValueError(f"SB3Policy expects a model acting in Box(-1, 1, (1,)), got {space}")
        self.model, self.obs_norm, self.scaling, self.name = model, obs_norm, scaling or ActionScaling(), name

    def reset(self) -> None:
        """Stateless (an MLP): nothing to clear."""

    def normalize(self, obs: NDArray) -> NDArray[np.float32]:
        """Observation (n, 8) as the network sees it."""
        o = np.asarray(obs, dtype=np.float32)
        return self.obs_norm.normalize_obs(o) if self.obs_norm is not None else o

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Coil current in A, shape (1,) for obs (8,), (n, 1) for obs (n, 8)."""
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o2 = o.reshape(1, -1) if single else o
        if o2.shape[1:] != (ob.OBS_DIM,):
            raise ValueError(f"{self.name}: observation must have shape (8,) or (n, 8), got {o.shape}")
        y, _ = self.model.predict(self.normalize(o2), deterministic=deterministic)
        a = self.scaling.to_amps(np.asarray(y).reshape(-1, 1))
        return (a.reshape(1) if single else a), state

    @classmethod
    def load(cls, model_path: str | Path, vecnormalize_path: str | Path | None = None,
             scaling: ActionScaling | None = None) -> "SB3Policy":
        """Load a ``model.zip`` written by train.py and, if given, its ``vecnormalize.pkl``."""
        import pickle

        from stable_baselines3 import PPO

        mp = Path(model_path)
        if not mp.is_file():
            raise ValueError(f"SB3 model file not found: {mp}")
        try:
            model = PPO.load(mp, device="cpu")
        except Exception as e:  # zipfile/pickle/torch errors: report the file, not the internals
            raise ValueError(f"{mp}: not a readable stable-baselines3 PPO model ({type(e).__name__}: {e})") from None
        if scaling is None:
            scaling = ActionScaling.beside(mp)
        norm = None
        if vecnormalize_path is not None:
            vp = Path(vecnormalize_path)
            try:
                with open(vp, "rb") as f:
                    norm = pickle.load(f)
            except (OSError, pickle.UnpicklingError, EOFError) as e:
                raise ValueError(f"{vp}: not a readable VecNormalize file ({e})") from None
            norm.training = False
        return cls(model, norm, scaling)
