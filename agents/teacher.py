"""A stateless lead-switching PI on the observation alone: the behaviour-cloning teacher of ``train.py``.

Every quantity it needs is in the observation (including the error integral z of
``mrb_gym.envs.observation``), so an MLP of the observation can represent it; a cloned
*stateful* controller such as the paper PID could not be, since its integrator is hidden state::

    e = ω − ω_d,   a = Δω/dt (measured),   z = ∫ e dt inside the band (observation)
    u_PI = clip(i_ff(ω_d) + k_p e + k_i z, 0, i_max − ε),   i_ff = ff0 + ff1·ω_d

Braking is bang-hold with lead: full current while the predicted error e + τ_lead·a is above 0
(a < 0 while braking: this lets go ``τ_lead`` before the target, so the actuator's lag does not
carry the wheel below it); once out of full current the PI takes over and goes back to full
current only if e > e_big·ω_d (floored at 1 rad/s).  Whether the last period was full current is
read from the last command (the PI output stays ε below i_max).  Below (1 − gate)·ω_d the brake
is off (the paper's shifting rule).

The lead must match the actuator: about the sum of dead time and lags (0.24 s on the ``rig``
preset, 0.015 s on ``paper``), which the observation does not reveal while the brake is
saturated; so each preset has its own gains (``configs/``).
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

    tau_lead: float = 0.3  # s, lead of the full-current switch-off
    kp: float = 2.0  # A/(rad/s)
    ki: float = 1.5  # A/rad
    ff0: float = 1.0  # A, holding-current feedforward i_ff = ff0 + ff1·ω_d
    ff1: float = 0.0  # A/(rad/s); negative: the holding current falls with speed (the drive's droop)
    e_big: float = 0.2  # fraction of ω_d (floored at 1 rad/s) above which full current resumes
    gate: float = 0.05  # -, brake off below (1 − gate)·ω_d
    i_max: float = 8.0  # A
    eps: float = 1.0  # A, PI output ceiling below i_max (marks "not full current", learnably far from it)
    name: str = "lead-pi"

    def __post_init__(self) -> None:
        for k in ("tau_lead", "kp", "ki", "ff0", "ff1", "e_big", "gate", "i_max", "eps"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and (v >= 0 or k == "ff1")):
                raise ValueError(f"LeadPI.{k} must be a finite number{'' if k == 'ff1' else ' >= 0'}, got {v!r}")
        if not 0 < self.eps < self.i_max:
            raise ValueError(f"LeadPI.eps must be in (0, i_max), got {self.eps!r}")

    @classmethod
    def for_preset(cls, preset: Any = "rig", **overrides: Any) -> "LeadPI":
        """The teacher with the gains for ``preset``'s actuator (``GAINS`` of the nearest built-in
        preset, ``mrb_gym.presets.nearest_builtin``), ``overrides`` on top (e.g. ``i_max``)."""
        from mrb_gym.presets import nearest_builtin

        unknown = set(overrides) - {f for f in cls.__dataclass_fields__}
        if unknown:
            raise ValueError(f"LeadPI: unknown parameter(s) {sorted(unknown)}")
        return cls(**{**GAINS[nearest_builtin(preset)], **overrides})

    @classmethod
    def for_plant(cls, params: Any, dt: float = 0.01) -> "LeadPI":
        """``for_preset(params)`` saturating at ``params.i_max`` A (the registry's factory; stateless, so
        ``dt`` is unused: the observation carries the period's speed change)."""
        return cls.for_preset(params, i_max=float(np.max(params.i_max)))

    def reset(self) -> None:
        """Stateless."""

    def amps(self, obs: NDArray) -> NDArray:
        o2 = np.asarray(obs, dtype=np.float64).reshape(-1, ob.OBS_DIM)
        w, wd, e = ob.speeds_from_observation(o2)
        a = o2[:, ob.ACCEL] * ob.ACCEL_SCALE
        z = o2[:, ob.INTEGRAL] * ob.INTEGRAL_SCALE
        was_bang = o2[:, ob.LAST_CMD] * self.i_max >= self.i_max - 0.5 * self.eps
        u_pi = np.clip(self.ff0 + self.ff1 * wd + self.kp * e + self.ki * z, 0.0, self.i_max - self.eps)
        bang = np.where(was_bang, e + self.tau_lead * a > 0.0, e > np.maximum(self.e_big * wd, 1.0))
        u = np.where(bang, self.i_max, u_pi)
        return np.where(w <= (1.0 - self.gate) * wd, 0.0, u)

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        u = self.amps(obs).astype(np.float32)
        return (u.reshape(1) if np.ndim(obs) == 1 else u.reshape(-1, 1)), state


#: Gains per built-in preset, from a random search on the paper's six tests under that preset
#: (``python scripts/tune_teacher.py --preset NAME``; cost: IAE against the tuned PI, with
#: penalties for losing to the paper PID on any test, undershoot above 0.7 % and settling beyond
#: 1.1x the time-optimal bound; README "Learned control").
GAINS: dict[str, dict[str, float]] = {
    "paper": dict(tau_lead=0.025, kp=11.85, ki=12.0, ff0=4.37, ff1=-0.0224, e_big=0.047, eps=0.82),
    "rig": dict(tau_lead=0.385, kp=0.79, ki=0.387, ff0=3.33, ff1=-0.0245, e_big=0.24, eps=0.66),
}
