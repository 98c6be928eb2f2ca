"""A stateless lead-switching PI on the observation alone: the behaviour-cloning teacher of ``train.py``.

Every quantity it needs is in the observation, so an MLP of the observation can represent it
(a cloned *stateful* controller such as the paper PID or ``baselines.tuned.TunedPI`` cannot be,
since its integrator is hidden state).  The integrator is recovered from the last command::

    e = ω − ω_d,  Δω = a·dt (measured),  e_prev = e − Δω
    I_prev = u_last − k_p e_prev                 (the PI's integral part one period ago)
    I = clip(I_prev + k_i e dt, i_ff − δ, i_ff + δ),  u_PI = clip(I + k_p e, 0, i_max − ε)

Braking is bang-hold with lead: full current while the predicted error e + τ_lead·a is above 0
(a < 0 while braking: this lets go ``τ_lead`` before the target, so the actuator lag of the rig
does not carry the wheel below it); once out of full current the PI takes over, its integral
reset to the feedforward ``i_ff(ω_d)``; it goes back to full current only if e > e_big.
Whether the last period was full current is read from ``u_last`` (the PI output stays ε below
i_max).  Below (1 − gate)·ω_d the brake is off (the paper's shifting rule).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrb_gym.envs import observation as ob


@dataclass
class LeadPI:
    """Stateless teacher (see the module docstring); amperes out, the Policy protocol."""

    tau_lead: float = 0.2  # s, lead of the full-current switch-off
    kp: float = 0.45  # A/(rad/s)
    ki: float = 0.15  # A/rad
    ff0: float = 1.3  # A, holding-current feedforward i_ff = ff0 + ff1·ω_d
    ff1: float = 0.012  # A/(rad/s)
    delta: float = 1.5  # A, integral clamp around i_ff
    e_big: float = 0.05  # fraction of ω_d (floored at 1 rad/s) above which full current resumes
    gate: float = 0.05  # -, brake off below (1 − gate)·ω_d
    i_max: float = 8.0  # A
    dt: float = 0.01  # s
    eps: float = 1.0  # A, PI output ceiling below i_max (marks "not full current", learnably far from it)
    name: str = "lead-pi"

    def reset(self) -> None:
        """Stateless."""

    def amps(self, obs: NDArray) -> NDArray:
        o = np.asarray(obs, dtype=np.float64)
        o2 = o.reshape(-1, ob.OBS_DIM)
        w, wd, e = ob.speeds_from_observation(o2)
        dw = o2[:, ob.ACCEL] * (ob.ACCEL_SCALE * self.dt)
        a = dw / self.dt
        ulast = o2[:, ob.LAST_CMD] * self.i_max
        iff = self.ff0 + self.ff1 * wd
        was_bang = ulast >= self.i_max - 0.5 * self.eps
        integ = np.where(was_bang, iff, ulast - self.kp * (e - dw) + self.ki * e * self.dt)
        integ = np.clip(integ, iff - self.delta, iff + self.delta)
        u_pi = np.clip(integ + self.kp * e, 0.0, self.i_max - self.eps)
        bang = np.where(was_bang, e + self.tau_lead * a > 0.0, e > np.maximum(self.e_big * wd, 1.0))
        u = np.where(bang, self.i_max, u_pi)
        return np.where(w <= (1.0 - self.gate) * wd, 0.0, u)

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        u = self.amps(obs).astype(np.float32)
        return (u.reshape(1) if np.ndim(obs) == 1 else u.reshape(-1, 1)), state
