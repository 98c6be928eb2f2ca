"""The fixed-rate control loop: read → supervise → observe → policy → supervise → write.

Scheduling sleeps to ``spin`` s before each deadline and then spins (plain sleep wakes tens of µs
to ms late).  Tick k starts at ``t0 + k·T``; its command must reach the rig before ``t0 + (k+1)·T``,
otherwise the tick is a missed deadline.  A command computed too late is withheld (logged as
``withheld``), never sent stale; ticks the loop slept through are logged as ``skipped``.

Every missed deadline is put down to the loop or to the rig (log column ``late_by``): the loop's
part is its wake-up lateness plus its own compute time, the rig's part the read and the write
round trips; the larger part is to blame.  The supervisor's trip message says which.
"""
from __future__ import annotations

import gc
import math
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np

from mrb_gym.envs.observation import ObservationTracker

from .log import TickLog
from .regmap import ST_ENABLE_REFUSED, ST_ENABLED
from .rigio import RigConnectionError, RigError, RigIO
from .supervisor import Supervisor, Trip


class Terminated(BaseException):
    """SIGTERM arrived (raised from the signal handler so the loop unwinds through its safe stop)."""


@dataclass
class LoopResult:
    """How a run ended."""

    outcome: str  # "ok", "trip", "lost", "interrupted", "terminated", "error"
    reason: str  # one line
    ticks: int = 0
    safe_stop_acked: bool = False
    trip_tick: int | None = None

    @property
    def exit_code(self) -> int:
        return {"ok": 0, "trip": 3, "lost": 4, "interrupted": 130, "terminated": 143}.get(self.outcome, 1)


@dataclass
class LoopConfig:
    """Loop settings (SI units)."""

    rate: float = 100.0  # Hz, control rate
    duration: float = 20.0  # s
    spin: float = 0.0003  # s before each deadline at which sleeping stops and spinning starts
    enable_timeout: float = 0.5  # s to wait for the rig to report enabled
    status: bool = False  # live status line on stderr
    status_every: float = 0.5  # s between status-line updates


def wait_until(deadline: float, spin: float) -> None:
    """Sleep to ``spin`` s before ``deadline`` (perf_counter seconds), then busy-wait."""
    d = deadline - time.perf_counter() - spin
    if d > 0:
        time.sleep(d)
    while time.perf_counter() < deadline:
        pass


def _enable(rig: RigIO, sup: Supervisor, timeout: float) -> None:
    rig.write(0.0, False)  # clears a latched watchdog on the rig
    t_end = time.perf_counter() + timeout
    while True:
        rig.write(0.0, True)
        r = rig.read()
        sup.check_reading(r)
        if r.status & ST_ENABLED:
            # the enable starts a run: a rig (or emulator) may reset its state on it, so the
            # samples before it say nothing about the speed jump the first tick may show
            sup.restart()
            return
        if r.status & ST_ENABLE_REFUSED or time.perf_counter() > t_end:
            raise Trip(f"rig refused to enable (status bits 0x{r.status:04x})")
        time.sleep(0.005)


def run_loop(rig: RigIO, policy, scenario, cfg: LoopConfig, sup: Supervisor, log: TickLog,  # noqa: C901 - still to split
             i_scale: float) -> LoopResult:
    """Drive ``policy`` on ``rig`` through ``scenario`` for ``cfg.duration`` s.

    ``rig`` must be connected.  Whatever happens (end, trip, lost link, Ctrl-C, SIGTERM,
    exception) the rig is commanded 0 A and disabled before this returns, and a final
    ``safe-stop`` row is logged.

    Parameters
    ----------
    i_scale : float
        Current scale of the observation, A (the env's i_max).
    """
    T = 1.0 / cfg.rate
    n_ticks = int(round(cfg.duration * cfg.rate))
    res = LoopResult("ok", f"completed {cfg.duration:g} s at {cfg.rate:g} Hz")
    old_term = None
    if threading_main():
        old_term = signal.signal(signal.SIGTERM, _raise_terminated)
    k = 0
    last_t = 0.0
    # the start-up objects (torch, numpy, pymodbus modules) need no scanning: freezing them keeps
    # the cyclic GC's full passes short.  (Disabling the GC instead let per-tick garbage pile up
    # and, about 27 s into a run, stalled the loop by 20-35 ms: measured, so not done.)
    gc.freeze()
    try:
        _enable(rig, sup, cfg.enable_timeout)
        policy.reset()
        observe = ObservationTracker(T, i_scale)
        last_cmd = 0.0
        start = np.array([True])
        next_status = 0.0
        prev_end, prev_by = -math.inf, "loop"  # when the previous tick ended, and whose part was larger
        t0 = time.perf_counter() + T
        while k < n_ticks:
            d = t0 + k * T
            wait_until(d, cfg.spin)
            wake = time.perf_counter() - d
            # lateness carried over from the previous tick (it ended after this deadline) is that
            # tick's: a rig that answered late delays the next wake-up too
            carried = min(max(prev_end - d, 0.0), wake)
            carry_loop, carry_rig = (carried, 0.0) if prev_by == "loop" else (0.0, carried)
            own_wake = wake - carried + carry_loop
            t = k * T
            last_t = t
            if wake > T:  # slept through whole periods: those ticks never ran
                skip = int(wake // T)
                by = "loop" if own_wake >= carry_rig else "rig"
                for j in range(skip):
                    log.row(k + j, (k + j) * T, wake, 0.0, math.nan, True, False, None,
                            scenario.target_at((k + j) * T), math.nan, last_cmd, "skipped", late_by=by)
                    sup.missed(True, by, own_wake, carry_rig)
                k += skip
                continue
            target = scenario.target_at(t)
            t_r0 = time.perf_counter()
            r = rig.read()
            t_r1 = time.perf_counter()
            try:
                sup.check_reading(r)
            except Trip:
                log.row(k, t, wake, t_r1 - t_r0, math.nan, False, False, r, target, math.nan, last_cmd, "trip")
                raise
            # a map without a current signal: the driver follows the command, the best stand-in
            obs = observe(r.speed, target, last_cmd, last_cmd if math.isnan(r.current) else r.current, r.torque)
            a, _ = policy.predict(obs, episode_start=start, deterministic=True)
            start = np.array([False])
            try:
                u = sup.command(a)
            except Trip:
                log.row(k, t, wake, t_r1 - t_r0, math.nan, False, False, r, target, math.nan, last_cmd, "trip")
                raise
            action = float(np.asarray(a, dtype=np.float64).reshape(-1)[0])
            t_c = time.perf_counter()
            read = t_r1 - t_r0
            loop_part = own_wake + (t_c - t_r1)  # woke late + own compute (policy, supervisor)
            if t_c > d + T:
                # the reading is a period old: do not send a stale command; the next tick reads afresh
                by = "loop" if loop_part >= read + carry_rig else "rig"
                log.row(k, t, wake, read, math.nan, True, False, r, target, action, u, "withheld", late_by=by)
                sup.last_cmd = last_cmd  # the rig never got u
                prev_end, prev_by = t_c, by
                sup.missed(True, by, loop_part, read + carry_rig)
            else:
                rig.write(u, True)
                t_w = time.perf_counter()
                miss = t_w > d + T
                rig_part = read + (t_w - t_c) + carry_rig
                by = ("loop" if loop_part >= rig_part else "rig") if miss else ""
                log.row(k, t, wake, read, t_w - d, miss, True, r, target, action, u, "late" if miss else "",
                        write=t_w - t_c, late_by=by)
                last_cmd = u
                prev_end, prev_by = t_w, by or ("loop" if loop_part >= rig_part else "rig")
                sup.missed(miss, by or "rig", loop_part, rig_part)
            k += 1
            if cfg.status and t >= next_status:
                next_status = t + cfg.status_every
                sys.stderr.write(f"\r t {t:6.2f}/{cfg.duration:g} s  speed {r.speed:7.2f} rad/s  target "
                                 f"{target:6.2f}  cmd {u:5.2f} A  i {r.current:5.2f} A  T {r.temperature:5.1f} °C ")
                sys.stderr.flush()
    except Trip as e:
        res = LoopResult("trip", f"safety trip at t={last_t:.3f} s (tick {k}): {e}", trip_tick=k)
    except RigConnectionError as e:
        res = LoopResult("lost", f"lost the rig at t={last_t:.3f} s (tick {k}): {e}", trip_tick=k)
    except KeyboardInterrupt:
        res = LoopResult("interrupted", f"interrupted (Ctrl-C) at t={last_t:.3f} s")
    except Terminated:
        res = LoopResult("terminated", f"terminated (SIGTERM) at t={last_t:.3f} s")
    except RigError as e:
        res = LoopResult("lost", str(e), trip_tick=k)
    except Exception as e:  # a policy or programming error: still stop the rig first
        msg = str(e).splitlines()[0] if str(e) else ""
        res = LoopResult("error", f"error at t={last_t:.3f} s: {type(e).__name__}: {msg}", trip_tick=k)
    finally:
        # ignore a second Ctrl-C/SIGTERM while the rig is being made safe
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if threading_main() else None
        try:
            res.safe_stop_acked = rig.safe_stop()
            log.row(k, last_t, 0.0, 0.0, math.nan, False, res.safe_stop_acked, None, math.nan, math.nan, 0.0,
                    "safe-stop")
        finally:
            if old_int is not None:
                signal.signal(signal.SIGINT, old_int)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
            gc.unfreeze()
        if cfg.status:
            sys.stderr.write("\n")
    res.ticks = k
    return res


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _raise_terminated(signum, frame):
    raise Terminated()
