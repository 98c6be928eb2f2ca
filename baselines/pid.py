"""The paper's controller: PID on e = ω_a − ω_d gated by the shifting rule (Eqs. 8-9)."""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrb_gym.envs.observation import speeds_from_observation


def row_state(owner, n: int, episode_start, **init) -> None:
    """Keep a batched controller's per-row state at the batch's length ``n``.

    ``init`` maps ``owner``'s attribute names to initial values; the arrays are (re)made when the
    first is None or of another length (a new batch size), and the rows ``episode_start`` marks
    are set back to their initial values.
    """
    first = getattr(owner, next(iter(init)))
    if first is None or len(first) != n:
        for k, v in init.items():
            setattr(owner, k, np.full(n, v))
    if episode_start is not None:
        es = np.asarray(episode_start, dtype=bool).reshape(n)
        for k, v in init.items():
            getattr(owner, k)[es] = v


def batch_observation(obs: NDArray, who: str) -> tuple[NDArray, bool]:
    """(observations of shape (n, 8) as float64, whether the input was a single (8,) row).

    Raises ValueError naming ``who`` on NaN or inf (a controller must not act on them).
    """
    o = np.asarray(obs, dtype=np.float64)
    single = o.ndim == 1
    o2 = o.reshape(1, -1) if single else o
    if not np.all(np.isfinite(o2)):
        raise ValueError(f"{who}: observation contains NaN or inf")
    return o2, single


def shape_action(u: NDArray, single: bool) -> NDArray[np.float32]:
    """Action of shape (1,) for a single observation, else (n, 1), float32 amperes."""
    u = np.asarray(u, dtype=np.float32)
    return u.reshape(1) if single else u.reshape(-1, 1)


class BatchedController:
    """The Policy protocol over a batch of observation rows, for the baselines.

    A subclass names itself in messages (``who``), states its per-row memory (:meth:`memory`:
    attribute name -> initial value; cleared where ``episode_start`` is set, remade for a new
    batch size) and computes every row's current (:meth:`act`, A); :meth:`predict` does the shapes.
    """

    who = "controller"

    def memory(self) -> dict[str, float]:
        return {}

    def rows(self, obs: NDArray) -> tuple[NDArray, bool]:
        return batch_observation(obs, self.who)

    def act(self, rows: NDArray, episode_start: NDArray | None) -> NDArray:
        raise NotImplementedError

    def reset(self) -> None:
        for k in self.memory():
            setattr(self, k, None)

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        o2, single = self.rows(obs)
        mem = self.memory()
        if mem:
            row_state(self, len(o2), episode_start, **mem)
        return shape_action(self.act(o2, episode_start), single), state


class PaperPID(BatchedController):
    """PID + shifting rule, on the observation alone (as it would run on the rig).

    Gains as printed in the paper, read in SI with the output in amperes:
    ``kp = 44 A/(rad/s)``, ``ki = 0.001 A/rad`` (per rad/s·s), ``kd = 0.03 A·s/rad``.
    Shifting (Eqs. 8-9): ω_a ≤ ω_d → brake off (0 A, integrator frozen); otherwise
    u = clip(kp e + ki ∫e + kd ė_f, 0, i_max).  Anti-windup: the integrator only
    integrates while the output is unsaturated (conditional integration) and is clamped
    to [0, i_max/ki].  The derivative acts on the measured speed (no kick when the target
    steps), filtered by a first-order low-pass of ``deriv_tau`` = 0.02 s.
    """

    name, who = "pid", "PaperPID"

    def __init__(self, dt: float = 0.01, i_max: float = 8.0, kp: float = 44.0, ki: float = 0.001,
                 kd: float = 0.03, deriv_tau: float = 0.02) -> None:
        for nm, v in (("dt", dt), ("i_max", i_max), ("deriv_tau", deriv_tau)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PaperPID.{nm} must be > 0, got {v!r}")
        for nm, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PaperPID.{nm} must be >= 0, got {v!r}")
        self.dt, self.i_max, self.kp, self.ki, self.kd, self.deriv_tau = dt, i_max, kp, ki, kd, deriv_tau
        self._a = deriv_tau / (deriv_tau + dt)  # filter pole of the discrete derivative
        self.reset()

    @classmethod
    def for_plant(cls, params: Any, dt: float = 0.01) -> "PaperPID":
        """The paper's gains, saturating at ``params.i_max`` A, period ``dt`` s (the registry's factory)."""
        return cls(dt=dt, i_max=float(np.max(params.i_max)))

    def memory(self) -> dict[str, float]:
        return {"_integ": 0.0, "_prev": np.nan, "_deriv": 0.0}

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        w, wd, e = speeds_from_observation(o2)
        first = np.isnan(self._prev)
        dw = np.where(first, 0.0, (w - np.where(first, w, self._prev)) / self.dt)
        self._deriv = self._a * self._deriv + (1.0 - self._a) * dw
        self._prev = w
        on = e > 0.0  # Eq. 9: brake on only while the wheel is faster than desired
        u_raw = self.kp * e + self.ki * self._integ + self.kd * self._deriv
        u = np.clip(u_raw, 0.0, self.i_max)
        unsat = (u_raw > 0.0) & (u_raw < self.i_max)
        self._integ = np.where(on & unsat, self._integ + e * self.dt, self._integ)
        if self.ki > 0:
            np.clip(self._integ, 0.0, self.i_max / self.ki, out=self._integ)
        return np.where(on, u, 0.0)
