"""Bounds from the model: the time-optimal reference (the fastest the actuator limits allow, a bound,
not a policy) and the holding current it ends on.

For a single-step braking test (ω0 > ω_d) the command is full current i_max until a
switching time t_s, then the holding current i_hold of the target (the current whose steady
brake torque balances the drive at ω_d, :func:`holding_current`).  t_s is found
by bisection on the model (``mrb_gym.plant.dynamics.step``, noise-free) so that the speed,
after the actuator lags have let the torque fall, lands on the target without going below
it.  The brake torque rises monotonically with the current, so no command decelerates
faster than full current: the times at which the full-current trajectory enters the 1 %
band (``t_reach``) and the 2 % band (``t_settle``) are lower bounds for any controller on
this model.  The bang-hold trajectory attains ``t_settle_bang_hold`` (it stays in the 2 %
band from then on); with a slow actuator it switches before the target is reached, so it
is later than the lower bound, and the optimum lies between the two.  The bang-hold command
needs the model's holding current exactly and has no feedback: a bound, not a policy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from . import metrics, presets
from .plant import dynamics
from .plant.params import PlantParams
from .scenarios import Scenario

#: s, integration step of the bound: finer than the 10 ms control period so t_s is resolved to 1 ms.
BOUND_DT = 0.001
#: s, how long after the switch the speed is checked for going below the target
#: (the lags settle in well under this; the speed approach is then monotonic).
LOOKAHEAD = 2.0


def holding_current(params: PlantParams, target: float, theta: float) -> tuple[float, bool]:
    """(A, reachable): the current whose steady brake torque balances the drive at ``target`` rad/s.

    ``theta`` is the fluid temperature in °C (the yield stress derates with it).  Clipped to
    [0, i_max]: 0 A if the drive alone cannot exceed the target, i_max (reachable False) if
    even full current cannot hold it.
    """
    p = params

    def net(m: float) -> float:  # N·m, accelerating torque at the target with magnetic state m
        return (dynamics.drive_torque(target, p) - dynamics.brake_torque(target, m, theta, p)
                - dynamics.bearing_torque(target, p))

    i_max = float(p.i_max)
    if net(0.0) <= 0.0:
        return 0.0, True
    if net(i_max) > 0.0:
        return i_max, False
    return float(brentq(net, 0.0, i_max, xtol=1e-9)), True



@dataclass(frozen=True)
class TimeOptimal:
    """Bang-hold bound for one scenario (SI units); arrays sampled every ``BOUND_DT``."""

    scenario: str
    t_switch: float  # s, end of the full-current phase
    i_hold: float  # A, current just after the switch (it then follows the fluid temperature)
    t_reach: float | None  # s, lower bound: full current first within 1 % of the target (``metrics.reach_index``)
    t_settle: float | None  # s, lower bound: full current first inside the 2 % settling band
    t_settle_bang_hold: float | None  # s, attained: bang-hold stays in the 2 % band from then on
    t: NDArray  # s
    speed: NDArray  # rad/s
    torque: NDArray  # N·m, brake torque
    command: NDArray  # A

    def as_dict(self) -> dict:
        """The scalar figures (for JSON)."""
        return {"scenario": self.scenario, "t_switch": self.t_switch, "i_hold": self.i_hold,
                "t_reach": self.t_reach, "t_settle": self.t_settle, "t_settle_bang_hold": self.t_settle_bang_hold}


def time_optimal(scenario: Scenario, preset: "str | PlantParams" = "paper", dt: float = BOUND_DT) -> TimeOptimal:
    """Bang-hold bound of a single-step braking scenario.

    Parameters
    ----------
    scenario : Scenario
        One target (``len(targets) == 1``) below ``omega0``.
    preset : str or PlantParams
        Plant model (``presets.get_params``); set for the scenario with ``presets.for_scenario``.
    dt : float
        Integration step, s.

    Raises
    ------
    ValueError
        For multi-step profiles, targets not below ω0, or a target i_max cannot hold.
    """
    if len(scenario.targets) != 1:
        raise ValueError(f"time_optimal: scenario {scenario.name!r} has a multi-step profile; "
                         "the bound is defined for one target")
    wd = float(scenario.final_target)
    if not 0.0 < wd < scenario.omega0:
        raise ValueError(f"time_optimal: scenario {scenario.name!r} target {wd} rad/s must be in "
                         f"(0, omega0={scenario.omega0}) rad/s")
    if not 0.0 < dt <= 0.01:
        raise ValueError(f"time_optimal: dt must be in (0, 0.01] s, got {dt!r}")
    p = presets.for_scenario(presets.get_params(preset), scenario)
    th0 = float(p.theta_ambient)
    i0, ok = holding_current(p, wd, th0)
    if not ok:
        raise ValueError(f"time_optimal: scenario {scenario.name!r}: i_max = {p.i_max} A cannot hold {wd} rad/s")
    di_dth = holding_current(p, wd, th0 + 1.0)[0] - i0  # A/K; the derate is linear in θ

    def hold(s) -> float:  # A, holding current at the state's fluid temperature
        return i0 + di_dth * (s.theta - th0)

    i_max, n_total = float(p.i_max), int(round(scenario.duration / dt))
    # full current, keeping every state, until the speed first reaches the target
    bang = [dynamics.initial_state(p, scenario.omega0, None, dt=dt)]
    while bang[-1].omega > wd and len(bang) <= n_total:
        bang.append(dynamics.step(bang[-1], p, i_max, dt))
    look = int(round(LOOKAHEAD / dt))

    def undershoots(k: int) -> bool:  # switch after k full-current steps: does ω fall below ω_d?
        s = bang[k]
        for _ in range(look):
            s = dynamics.step(s, p, hold(s), dt)
            if s.omega < wd:
                return True
        return False

    lo, hi = 0, len(bang) - 1  # invariant: switching at lo does not undershoot, at hi it does
    if undershoots(lo):
        hi = lo
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if undershoots(mid) else (mid, hi)
    k_s = lo
    states, cmd = bang[1:k_s + 1], [i_max] * k_s
    s = bang[k_s]
    for _ in range(n_total - k_s):
        cmd.append(hold(s))
        s = dynamics.step(s, p, cmd[-1], dt)
        states.append(s)
    t = dt * np.arange(1, n_total + 1)
    w = np.array([s.omega for s in states])
    tq = np.array([s.torque for s in states])
    w_bang = np.array([s.omega for s in bang[1:]])
    kr = metrics.reach_index(w_bang, np.full_like(w_bang, wd))
    kb = metrics.reach_index(w_bang, np.full_like(w_bang, wd), band=metrics.SETTLE_BAND)
    ks = metrics.settling_index(w, np.full_like(w, wd))
    return TimeOptimal(scenario.name, k_s * dt, hold(bang[k_s]), _time(t, kr), _time(t, kb), _time(t, ks),
                       t, w, tq, np.array(cmd))


def _time(t: NDArray, k: int | None) -> float | None:
    return None if k is None else float(t[k])
