"""An excitation Policy for system identification of the MR-brake rig.

The coil-current schedule is open-loop and fixed by a seed: it repeats a cycle of

0. **low-level switching** (0..``low_level`` × ``i_high``) while the wheel runs near its
   free-running speed: brake torque below the belt's traction knee shows the drive's stiffness;
1. **fast switching**: a multi-level PRBS (levels 0, ¼, ½, ¾, 1 × ``i_high``) with random
   hold times, log-uniform in [``fast_hold_min``, ``fast_hold_max``] s, so the dead time and the
   coil and magnetic lags show in every switch;
2. **long holds**: a few levels held ``hold_min``..``hold_max`` s, which brake the wheel down through
   a wide speed range (the belt drive's slip characteristic and the brake's speed dependence);
3. **coast-up**: 0 A (with a few short low-level pulses) while the drive accelerates the wheel back
   towards its free-running speed (the drive's stiffness near no-load speed).

The drive of the paper's rig cannot be disengaged, so a true coast-down (drive off, friction only)
is impossible; the 0 A segments are coast-ups.

Safe by construction: every action is within [0, ``i_high``] with ``i_high <= i_max``, and a speed
guard commands 0 A as soon as the measured speed falls below ``omega_min`` and keeps it there until
the speed has recovered above ``omega_resume``, so the wheel is never stalled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .envs.observation import speeds_from_observation


@dataclass(frozen=True)
class ExcitationConfig:
    """Shape of the excitation schedule (SI units)."""

    i_high: float = 8.0  # A, highest level (clipped to the driver's i_max)
    idle: float = 1.0  # s, 0 A at the start (free-running baseline: load-cell offset, speed)
    low: float = 2.0  # s, low-level PRBS per cycle (the drive's stiff region near no-load speed)
    # s, low-level PRBS of the first cycle: the only one that starts at the free-running speed,
    # since a coast-up recovers with J / slip slope ≈ 25 s and never gets back within 10 s
    low_first: float = 6.0
    low_level: float = 0.15  # -, its highest level as a fraction of i_high (brake torque below the drive's knee)
    fast: float = 4.0  # s, PRBS segment per cycle
    fast_hold_min: float = 0.02  # s, shortest PRBS hold
    fast_hold_max: float = 0.4  # s, longest PRBS hold
    n_holds: int = 3  # -, long holds per cycle
    hold_min: float = 1.5  # s, shortest long hold
    hold_max: float = 3.5  # s, longest long hold
    hold_level_min: float = 0.5  # -, lowest long-hold level as a fraction of i_high
    coast_min: float = 6.0  # s, shortest coast-up
    coast_max: float = 10.0  # s, longest coast-up
    pulse_prob: float = 0.3  # -, chance per second of coast-up of a short low-level pulse
    omega_min: float = 20.0  # rad/s, speed guard: below this the current is cut to 0 A
    omega_resume: float = 35.0  # rad/s, the guard releases once the speed is back above this

    def __post_init__(self) -> None:
        for name in ("i_high", "low", "low_first", "low_level", "fast", "fast_hold_min", "fast_hold_max", "hold_min", "hold_max",
                     "coast_min", "coast_max", "omega_min", "omega_resume"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ExcitationConfig.{name} must be a finite number > 0, got {v!r}")
        if not (0.0 <= self.idle and 0.0 <= self.pulse_prob <= 1.0 and 0.0 < self.hold_level_min <= 1.0):
            raise ValueError("ExcitationConfig: idle >= 0 s, pulse_prob in [0, 1], hold_level_min in (0, 1]")
        if self.fast_hold_min > self.fast_hold_max or self.hold_min > self.hold_max or self.coast_min > self.coast_max:
            raise ValueError("ExcitationConfig: each *_min must not exceed its *_max")
        if self.omega_resume <= self.omega_min:
            raise ValueError("ExcitationConfig.omega_resume must exceed omega_min (guard hysteresis)")
        if int(self.n_holds) < 0:
            raise ValueError("ExcitationConfig.n_holds must be >= 0")


def schedule(cfg: ExcitationConfig, dt: float, duration: float, seed: int, i_max: float) -> NDArray[np.float64]:
    """Open-loop current schedule, one value per control period.

    Parameters
    ----------
    cfg : ExcitationConfig
        Segment shapes.
    dt : float
        Control period, s.
    duration : float
        Length of the schedule, s (a run longer than this holds 0 A afterwards).
    seed : int
        Seed of the level and hold-time draws.
    i_max : float
        Driver limit, A; levels never exceed min(cfg.i_high, i_max).

    Returns
    -------
    ndarray, shape (ceil(duration/dt),)
        Coil-current commands, A, in [0, min(i_high, i_max)].
    """
    if not (dt > 0 and duration > 0 and i_max > 0):
        raise ValueError(f"schedule: dt, duration and i_max must be > 0 (got {dt!r}, {duration!r}, {i_max!r})")
    rng = np.random.default_rng(seed)
    hi = min(cfg.i_high, i_max)
    n = int(math.ceil(duration / dt))
    out: list[float] = []

    def hold(level: float, seconds: float) -> None:
        out.extend([level] * max(1, int(round(seconds / dt))))

    hold(0.0, cfg.idle)
    levels = hi * np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    lo_h, hi_h = math.log(cfg.fast_hold_min), math.log(cfg.fast_hold_max)
    first = True
    while len(out) < n:
        t_end = len(out) + (cfg.low_first if first else cfg.low) / dt
        first = False
        while len(out) < t_end:
            hold(float(hi * cfg.low_level * rng.integers(0, 4) / 3.0), rng.uniform(0.1, 0.5))
        t_end = len(out) + cfg.fast / dt
        prev = -1
        while len(out) < t_end:
            j = int(rng.integers(len(levels) - 1))
            j = j + 1 if j >= prev else j  # never repeat the level: every hold ends in a switch
            prev = j
            hold(float(levels[j]), math.exp(rng.uniform(lo_h, hi_h)))
        for _ in range(int(cfg.n_holds)):
            hold(float(hi * rng.uniform(cfg.hold_level_min, 1.0)), rng.uniform(cfg.hold_min, cfg.hold_max))
        coast = rng.uniform(cfg.coast_min, cfg.coast_max)
        t_end = len(out) + coast / dt
        while len(out) < t_end:
            if rng.uniform() < cfg.pulse_prob:
                hold(float(hi * rng.uniform(0.1, 0.4)), rng.uniform(0.05, 0.2))
            hold(0.0, 1.0)
    return np.clip(np.asarray(out[:n], dtype=float), 0.0, hi)


class ExcitationPolicy:
    """Seeded, safe excitation of the coil current (implements ``mrb_gym.policy.Policy``).

    Parameters
    ----------
    dt : float
        Control period, s (one ``predict`` call per period).
    i_max : float
        Driver limit, A; no action exceeds it.
    seed : int
        Seed of the schedule; the same seed and measured speeds give the same actions.
    duration : float
        Schedule length, s; afterwards the policy holds 0 A.
    config : ExcitationConfig, optional
        Segment shapes and the speed guard.
    """

    def __init__(self, dt: float = 0.01, i_max: float = 8.0, seed: int = 0, duration: float = 60.0,
                 config: ExcitationConfig | None = None) -> None:
        if not (isinstance(dt, (int, float)) and 0 < dt <= 1.0):
            raise ValueError(f"ExcitationPolicy: dt must be a control period in (0, 1] s, got {dt!r}")
        if not (isinstance(i_max, (int, float)) and math.isfinite(i_max) and i_max > 0):
            raise ValueError(f"ExcitationPolicy: i_max must be > 0 A, got {i_max!r}")
        self.dt, self.i_max, self.seed, self.duration = float(dt), float(i_max), int(seed), float(duration)
        self.config = config or ExcitationConfig()
        self.name = f"excite-s{self.seed}"
        self.plan = schedule(self.config, self.dt, self.duration, self.seed, self.i_max)
        self.reset()

    @classmethod
    def for_plant(cls, params: Any, dt: float = 0.01) -> "ExcitationPolicy":
        """The default 60 s schedule up to ``params.i_max`` A at period ``dt`` s (the registry's factory)."""
        return cls(dt=dt, i_max=float(np.max(params.i_max)))

    def reset(self) -> None:
        """Back to the start of the schedule, guard released."""
        self.k = 0
        self.guard: NDArray[np.bool_] | None = None

    def predict(self, obs: NDArray, state=None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        """Action for one period.

        Parameters
        ----------
        obs : ndarray, shape (8,) or (n, 8)
            Observation (``mrb_gym.envs.observation``); only the measured speed is used.
        episode_start : ndarray of bool, shape (n,), optional
            Any True restarts the schedule (all rows share one clock).

        Returns
        -------
        ndarray, float32, shape (1,) or (n, 1)
            Coil current, A, in [0, min(i_high, i_max)].
        """
        o = np.asarray(obs, dtype=np.float64)
        single = o.ndim == 1
        speed = np.atleast_1d(speeds_from_observation(o)[0])
        if episode_start is not None and np.any(episode_start):
            self.reset()
        if self.guard is None or self.guard.shape != speed.shape:
            self.guard = np.zeros(speed.shape, dtype=bool)
        c = self.config
        # hysteresis: cut below omega_min, release only above omega_resume (no chattering at the edge)
        self.guard = np.where(speed < c.omega_min, True, np.where(speed > c.omega_resume, False, self.guard))
        u = float(self.plan[self.k]) if self.k < len(self.plan) else 0.0
        self.k += 1
        a = np.where(self.guard, 0.0, u).astype(np.float32)
        return (a.reshape(1) if single else a.reshape(-1, 1)), None

