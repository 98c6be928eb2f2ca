"""Can this machine run the rig loop's one-hour soak?  Wake-up lateness of a 1 ms sleeper.

    python benchmarks/stall_probe.py [--seconds 600] [--report-ms 20]

A thread at SCHED_FIFO priority 99 (where permitted; otherwise normal priority, said in the
output) sleeps 1 ms in a loop and prints every wake-up later than ``--report-ms``, with how much
the guest's steal counter (/proc/stat: time the hypervisor ran something else) rose over it.  The
100 Hz loop's supervisor trips after 50 ms without a fresh command, so a machine that shows
wake-ups 50 ms or more late cannot run ``rig_loop.py --soak --duration 3600`` without a trip
(docs/rig.md).  Linux only.
"""
from __future__ import annotations

import argparse
import os
import time


def steal_ticks() -> int:
    """USER_HZ ticks the hypervisor has spent running something else (0 on bare metal)."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="how long to probe (s)")
    ap.add_argument("--report-ms", type=float, default=20.0, help="print wake-ups later than this (ms)")
    a = ap.parse_args(argv)
    if not a.seconds > 0 or not a.report_ms > 0:
        ap.error("--seconds and --report-ms must be > 0")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
        prio = "SCHED_FIFO 99"
    except (PermissionError, AttributeError):
        prio = "normal priority (SCHED_FIFO needs root)"
    hz = os.sysconf("SC_CLK_TCK")
    print(f"stall probe: 1 ms sleeps at {prio} for {a.seconds:g} s; reporting wake-ups > {a.report_ms:g} ms late")
    t_end = time.monotonic() + a.seconds
    n, worst, over50, s0 = 0, 0.0, 0, steal_ticks()
    while time.monotonic() < t_end:
        st, t0 = steal_ticks(), time.monotonic()
        time.sleep(0.001)
        late = time.monotonic() - t0 - 0.001  # s
        n += 1
        worst = max(worst, late)
        over50 += late >= 0.05
        if late > a.report_ms / 1e3:
            print(f"{time.strftime('%H:%M:%S')} woke {late * 1e3:.1f} ms late; steal +{steal_ticks() - st} "
                  f"ticks ({1e3 / hz:g} ms each) over it", flush=True)
    steal = (steal_ticks() - s0) / hz
    print(f"{n} sleeps, worst {worst * 1e3:.1f} ms late, {over50} at 50 ms or more, steal {steal:.1f} s "
          f"over the {a.seconds:g} s: {'a' if over50 else 'no'} trip to expect from the machine in a soak this long")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
