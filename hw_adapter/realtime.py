"""Real-time scheduling for the rig loop and the emulator (Linux SCHED_FIFO)."""
from __future__ import annotations

import os

DEFAULT_PRIORITY = 50  # SCHED_FIFO priority: above every normal task, below the kernel's own threads


def set_realtime(priority: int = DEFAULT_PRIORITY) -> None:
    """Put the calling thread (and the threads it starts later) under SCHED_FIFO ``priority``.

    On a time-shared machine ordinary scheduling pauses a process for 10-60 ms now and then,
    longer than the loop tolerates; SCHED_FIFO removes most of that.  The loop sleeps most of
    each period, and the kernel's RT throttling keeps 5 % of the CPU for everything else.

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
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ValueError("--realtime: not permitted to use SCHED_FIFO (run as root or grant CAP_SYS_NICE)") from None
