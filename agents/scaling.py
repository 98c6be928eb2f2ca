"""The one place where the network's normalized action meets amperes.

The PPO actor acts in [-1, 1] (a symmetric box keeps SB3's Gaussian well conditioned: its
initial mean 0 sits mid-range, its unit std spans the whole box).  ``ActionScaling`` maps
that to the coil current; training wraps the env with ``NormalizedActionVecEnv`` (which
uses it), and the SB3 adapter and the exported policy use the very same object, stored in
the exported file, so the mapping cannot drift between training, simulation and the rig.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray


@dataclass(frozen=True)
class ActionScaling:
    """Affine map from the network's action y ∈ [-1, 1] to a coil current in A.

    ``current = low + (clip(y, -1, 1) + 1) / 2 · (high − low)``.
    """

    low: float = 0.0  # A, current at y = -1
    high: float = 8.0  # A, current at y = +1 (the driver's i_max)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.high > self.low):
            raise ValueError(f"ActionScaling needs finite low < high (A), got low={self.low!r}, high={self.high!r}")

    @classmethod
    def from_box(cls, box: spaces.Box) -> "ActionScaling":
        """The scaling onto an env's ampere action space Box(low, high, (1,))."""
        if box.shape != (1,):
            raise ValueError(f"expected a (1,) coil-current action space, got shape {box.shape}")
        return cls(float(box.low[0]), float(box.high[0]))

    #: train.py writes the run's scaling beside its models under this name (JSON, low_A/high_A)
    FILE = "action_scaling.json"

    def save_beside(self, run_dir: "str | Path") -> Path:
        """Write ``run_dir/action_scaling.json`` (train.py's layout), so a loader of the run's SB3
        ``.zip`` files applies the scaling the model was trained with."""
        p = Path(run_dir) / self.FILE
        p.write_text(json.dumps({"low_A": self.low, "high_A": self.high}))
        return p

    @classmethod
    def beside(cls, model_path: "str | Path") -> "ActionScaling":
        """The scaling saved beside ``model_path`` by train.py, or the default 0..8 A if there is none."""
        p = Path(model_path).parent / cls.FILE
        if not p.is_file():
            return cls()
        try:
            d = json.loads(p.read_text())
            return cls(float(d["low_A"]), float(d["high_A"]))
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{p}: not a readable action scaling file ({e})") from None

    def to_amps(self, y: NDArray) -> NDArray[np.float32]:
        """A, same shape as ``y``; ``y`` is clipped to [-1, 1] first (SB3's deterministic clip)."""
        yc = np.clip(np.asarray(y, dtype=np.float64), -1.0, 1.0)
        return (self.low + (yc + 1.0) * (0.5 * (self.high - self.low))).astype(np.float32)

    def from_amps(self, amps: NDArray) -> NDArray[np.float32]:
        """The inverse map (for tests and for warm starts), clipped to [-1, 1]."""
        y = 2.0 * (np.asarray(amps, dtype=np.float64) - self.low) / (self.high - self.low) - 1.0
        return np.clip(y, -1.0, 1.0).astype(np.float32)


def normalized_action_space() -> spaces.Box:
    """The network's action space, Box(-1, 1, (1,))."""
    return spaces.Box(-1.0, 1.0, (1,), np.float32)


def is_normalized_box(space: Any) -> bool:
    """True if an action space is Box(-1, 1, (1,)): a network acting in it goes through ``ActionScaling``;
    any other (1,) Box is in amperes already (a model trained on the env's own space)."""
    return bool(np.all(np.asarray(space.low) == -1.0) and np.all(np.asarray(space.high) == 1.0))


def NormalizedActionVecEnv(venv: Any, scaling: ActionScaling | None = None):
    """Wrap an SB3 ``VecEnv`` with an ampere action space so it takes actions in [-1, 1].

    Parameters
    ----------
    venv : stable_baselines3 VecEnv
        With ``action_space`` Box(0, i_max, (1,)) in A.
    scaling : ActionScaling, optional
        Defaults to the map onto ``venv.action_space``.

    Returns
    -------
    VecEnvWrapper
        Its ``scaling`` attribute is the map used (export it with the policy).
    """
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _Wrapper(VecEnvWrapper):
        def __init__(self) -> None:
            super().__init__(venv, action_space=normalized_action_space())
            self.scaling = scaling or ActionScaling.from_box(venv.action_space)

        def reset(self):
            return self.venv.reset()

        def step_async(self, actions) -> None:
            self.venv.step_async(self.scaling.to_amps(actions))

        def step_wait(self):
            return self.venv.step_wait()

    return _Wrapper()
