"""Real-time scheduling for the rig loop and the emulator (Linux SCHED_FIFO)."""
from __future__ import annotations

import os

DEFAULT_PRIORITY = 50  # SCHED_FIFO priority: above every normal task, below the kernel's own threads


def set_realtime(priority: int = DEFAULT_PRIORITY, reset_on_fork: bool = False) -> None:
    """Put the calling thread (and the threads it starts later) under SCHED_FIFO ``priority``.

    On a time-shared machine ordinary scheduling pauses a process for 10-60 ms now and then,
    longer than the loop tolerates; SCHED_FIFO removes most of that.  The loop sleeps most of
    each period, and the kernel's RT throttling keeps 5 % of the CPU for everything else.

    Only the real-time part should run so: a FIFO process doing seconds of CPU work (imports,
    a simulated reference run, a plot) starves every other FIFO loop on its core; measured,
    a second run's start-up stalled a soak's loop by 100 ms.  Hence ``reset_on_fork``
    (children, e.g. a spawned emulator, start under normal scheduling and raise themselves
    after their imports) and :func:`drop_realtime` once the loop is done.

    Raises
    ------
    ValueError
        One line: the platform has no SCHED_FIFO, or the process may not use it (needs root or
        CAP_SYS_NICE), or the priority is out of range.
    """
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError("--realtime needs Linux SCHED_FIFO, which this platform lacks")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not (lo <= priority <= hi):
        raise ValueError(f"--realtime priority must be in {lo}..{hi}, got {priority}")
    policy = os.SCHED_FIFO | (getattr(os, "SCHED_RESET_ON_FORK", 0) if reset_on_fork else 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        raise ValueError("--realtime: not permitted to use SCHED_FIFO (run as root or grant CAP_SYS_NICE)") from None


def drop_realtime() -> None:
    """Back to normal scheduling (SCHED_OTHER); never raises."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
