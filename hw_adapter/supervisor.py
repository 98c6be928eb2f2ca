"""The safety supervisor between any policy and the rig.

It owns the only path from an action to a coil-current command: NaN/inf actions trip, commands
are clamped to 0..i_max and slew-limited, and every reading is checked (stale, implausible,
over-speed, over-temperature) before a policy sees it.  A trip raises :class:`Trip`; the loop
then commands 0 A and disables the driver.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .rigio import Reading


class Trip(Exception):
    """A safety trip; ``str(trip)`` is the one-line reason."""


@dataclass(frozen=True)
class Limits:
    """Safety limits (SI units).  Defaults suit the paper's rig (127.5 rad/s drive, 8 A coil)."""

    i_max: float = 8.0  # A, command clamp (upper); the lower clamp is 0 A
    slew_rate: float = 400.0  # A/s, largest command change per second (8 A in 20 ms)
    stale_ticks: int = 2  # ticks without a new sequence number before a trip
    # s, longest run of consecutive missed deadlines tolerated (the rig holds the previous command
    # meanwhile): half the rig's 100 ms watchdog, so the loop trips before the firmware must.  A
    # time, not a tick count: on a shared machine the loop is sometimes descheduled for 20-35 ms,
    # which at 100 Hz is 2-4 ticks and far inside the brake's 0.25 s torque lag.
    max_late: float = 0.05
    max_speed: float = 160.0  # rad/s, over-speed trip (drive set speed 127.5 rad/s)
    min_speed: float = -1.0  # rad/s, lower plausibility bound (noise may dip slightly below 0)
    max_accel: float = 600.0  # rad/s², fastest speed change the inertia allows (with margin)
    speed_margin: float = 2.0  # rad/s, allowance for noise and quantization in the jump test
    max_temperature: float = 120.0  # °C, coil over-temperature trip
    max_abs_current: float = 12.0  # A, |measured current| above this is implausible
    max_abs_torque: float = 50.0  # N·m, |load-cell torque| above this is implausible

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"Limits.{f.name} must be a finite number, got {v!r}")
            if f.name != "min_speed" and v <= 0:
                raise ValueError(f"Limits.{f.name} must be > 0, got {v!r}")
        if self.stale_ticks < 1:
            raise ValueError("Limits.stale_ticks must be >= 1")


class Supervisor:
    """Checks readings and turns actions into safe commands.

    Parameters
    ----------
    limits : Limits
        Thresholds.
    period : float
        Control period, s (sets the slew step and the fallback for the jump test).
    absent : iterable of str
        Optional signals the register map lacks (``RegisterMap.absent()``): their checks are off.
    realtime : bool
        The loop already runs under SCHED_FIFO (changes the advice of a loop-lateness trip).
    """

    def __init__(self, limits: Limits, period: float, absent=(), realtime: bool = False) -> None:
        self.lim, self.period = limits, float(period)
        self.absent = frozenset(absent)
        self.realtime = bool(realtime)
        self.no_counter = "seq" in self.absent and "rig_time" in self.absent
        self.du_max = limits.slew_rate * self.period  # A per tick
        # ticks of consecutive misses that trip; never fewer than 2 (one late tick is no fault)
        self.late_ticks = max(2, math.ceil(limits.max_late / self.period - 1e-9))
        self.last_cmd = 0.0
        self._seq: int | None = None
        self._time_us: int | None = None
        self._speed: float | None = None
        self.stale = 0
        self.late = 0
        self._late_by: list[tuple[str, float, float]] = []  # (cause, loop part s, rig part s) of the run

    def restart(self) -> None:
        """Forget the sample history (a new run: the rig may have reset its plant on enable)."""
        self._seq = self._time_us = self._speed = None
        self.stale = 0

    def check_reading(self, r: Reading) -> bool:
        """Raise :class:`Trip` for a bad reading; return True if it is a new sample."""
        L = self.lim
        vals = (("speed", r.speed), ("force", r.force), ("current", r.current), ("temperature", r.temperature))
        for name, v in vals:
            if name in self.absent:
                continue
            if not math.isfinite(v):
                raise Trip(f"implausible reading: {name} is {v!r}")
        if r.speed < L.min_speed:
            raise Trip(f"implausible reading: negative speed {r.speed:.3f} rad/s")
        if r.speed > L.max_speed:
            raise Trip(f"over-speed: {r.speed:.2f} rad/s > {L.max_speed:g} rad/s")
        if "temperature" not in self.absent and r.temperature > L.max_temperature:
            raise Trip(f"over-temperature: coil at {r.temperature:.1f} °C > {L.max_temperature:g} °C")
        if "current" not in self.absent and abs(r.current) > L.max_abs_current:
            raise Trip(f"implausible reading: coil current {r.current:.2f} A")
        if abs(r.torque) > L.max_abs_torque:
            raise Trip(f"implausible reading: torque {r.torque:.2f} N·m")
        new = self.no_counter or r.seq != self._seq
        if not new:
            self.stale += 1
            if self.stale >= L.stale_ticks:
                raise Trip(f"stale reading: no new sequence number for {self.stale} ticks (seq {r.seq})")
            return False
        self.stale = 0
        if self._speed is not None:
            dt = ((r.time_us - self._time_us) & 0xFFFFFFFF) / 1e6 if "rig_time" not in self.absent else 0.0
            if not 0.0 < dt < 1.0:
                dt = self.period
            jump = abs(r.speed - self._speed)
            if jump > L.max_accel * dt + L.speed_margin:
                raise Trip(f"implausible reading: speed jumped {jump:.2f} rad/s in {dt * 1e3:.1f} ms")
        self._seq, self._time_us, self._speed = r.seq, r.time_us, r.speed
        return True

    def command(self, action) -> float:
        """Safe coil-current command (A) for a policy action; NaN/inf or a wrong shape trips."""
        try:
            vals = [float(x) for x in (action.reshape(-1) if hasattr(action, "reshape") else [action])]
        except (TypeError, ValueError):
            raise Trip(f"policy returned a non-numeric action {action!r}") from None
        if len(vals) != 1:
            raise Trip(f"policy returned {len(vals)} values; expected one coil current (A)")
        u = vals[0]
        if not math.isfinite(u):
            raise Trip(f"policy returned a non-finite action ({u!r} A)")
        u = min(max(u, 0.0), self.lim.i_max)
        u = min(max(u, self.last_cmd - self.du_max), self.last_cmd + self.du_max)
        self.last_cmd = u
        return u

    def missed(self, miss: bool, cause: str = "rig", loop_late: float = 0.0, rig_late: float = 0.0) -> None:
        """Count consecutive missed deadlines; trip once they span ``Limits.max_late``.

        Parameters
        ----------
        miss : bool
            This tick's command did not reach the rig in time.
        cause : {"loop", "rig"}
            Whose lateness it was: the loop's (woke up late or computed too long) or the rig's
            (answered late).
        loop_late, rig_late : float
            The loop's part (wake-up lateness + compute) and the rig's part (read + write), s.
        """
        if not miss:
            self.late = 0
            self._late_by.clear()
            return
        self.late += 1
        self._late_by.append((cause, float(loop_late), float(rig_late)))
        if self.late >= self.late_ticks:
            raise Trip(self.lateness_reason())

    def lateness_reason(self) -> str:
        """One line naming whose lateness the current run of missed deadlines was."""
        n = self.late
        head = f"{n} consecutive missed deadlines ({n * self.period * 1e3:.0f} ms without a fresh command)"
        loop_n = sum(c == "loop" for c, _, _ in self._late_by)
        worst_loop = max((lo for _, lo, _ in self._late_by), default=0.0) * 1e3
        worst_rig = max((ri for _, _, ri in self._late_by), default=0.0) * 1e3
        if 2 * loop_n >= len(self._late_by):
            advice = ("the machine is overloaded even under --realtime" if self.realtime
                      else "run with --realtime (SCHED_FIFO)")
            return (f"loop late, not the rig: {head}; the controller PC woke the loop up to {worst_loop:.1f} ms late "
                    f"while the rig answered within {worst_rig:.1f} ms: {advice}")
        return (f"rig answers late: {head}; its answers took up to {worst_rig:.1f} ms "
                f"(the loop was late by at most {worst_loop:.1f} ms)")
