"""The control loop's time: the wall clock on a rig, a virtual clock in process.

``run_loop`` asks its clock for the time and waits on it; nothing else in the loop reads time.
So the same loop drives a rig in real time (:class:`WallClock`) and the in-process simulated rig
(:class:`VirtualClock`, ``hw_adapter.simrig``), where a 60 s run takes a second or two.
"""
from __future__ import annotations

import time


class WallClock:
    """``time.perf_counter`` seconds; :meth:`wait_until` sleeps, then spins to the deadline."""

    def now(self) -> float:
        return time.perf_counter()

    def wait_until(self, deadline: float, spin: float) -> None:
        """Sleep to ``spin`` s before ``deadline``, then busy-wait (a plain sleep wakes up to ms late)."""
        d = deadline - time.perf_counter() - spin
        if d > 0:
            time.sleep(d)
        while time.perf_counter() < deadline:
            pass

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


class VirtualClock:
    """Simulated seconds that move only when told: by waits, and by the simulated rig's round trips.

    Parameters
    ----------
    start : float
        Time at creation, s.
    wake_late : float
        How late every :meth:`wait_until` wakes, s (a real loop's scheduler lateness; default 50 µs).
    """

    def __init__(self, start: float = 0.0, wake_late: float = 5e-5) -> None:
        if not wake_late >= 0.0:
            raise ValueError(f"wake_late must be >= 0 s, got {wake_late!r}")
        self.t = float(start)
        self.wake_late = float(wake_late)

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds

    def wait_until(self, deadline: float, spin: float = 0.0) -> None:
        self.t = max(self.t, deadline) + self.wake_late

    def sleep(self, seconds: float) -> None:
        self.t += seconds
