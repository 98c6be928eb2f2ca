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
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mrb_gym.envs.observation import ObservationTracker

from .clock import WallClock
from .log import TickLog, TickRecord
from .regmap import ST_ENABLE_REFUSED, ST_ENABLED
from .rigio import Reading, RigConnectionError, RigError, RigIO
from .supervisor import Supervisor, Trip


class RunComplete(Exception):
    """Raised by an observer when the run is over before its duration (a road stop at its stop speed);
    ``str(e)`` is the reason.  The tick is logged with event ``stop`` and the run ends ``ok``."""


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


WALL = WallClock()


def _enable(rig: RigIO, sup: Supervisor, timeout: float, clock=WALL) -> None:
    """The run's start: disable (clears a latched watchdog), see the rig disabled, enable, see it enabled.

    A rig may reset its plant on the disable or the enable (the emulator does, after a run), so
    readings across the handshake are checked for range but not for speed jumps: a controller that
    died mid-braking leaves a slowed wheel that jumps back to the set speed here (CI saw 18.75 rad/s
    in 6 ms).  Waiting for the disabled status first keeps a rig still enabled by that controller
    from acknowledging this run's enable with its old state.
    """
    t_end = clock.now() + timeout
    for enable in (False, True):
        while True:
            rig.write(0.0, enable)
            r = rig.read()
            sup.restart()  # no jump test across the handshake (see above); range checks still apply
            sup.check_reading(r)
            if bool(r.status & ST_ENABLED) == enable:
                break
            if enable and r.status & ST_ENABLE_REFUSED or clock.now() > t_end:
                what = "enable" if enable else "disable (it still reports enabled)"
                raise Trip(f"rig refused to {what} (status bits 0x{r.status:04x})")
            clock.sleep(0.005)
    sup.restart()  # the enable starts a run: tick 0 is the first sample of its history


def rig_observer(period: float, i_scale: float) -> Callable[[Reading, float, float], np.ndarray]:
    """The env's observation from rig readings: ``observe(reading, target, last_command)``.

    A map without a current signal (NaN current): the driver follows the command, the best stand-in.
    """
    track = ObservationTracker(period, i_scale)

    def observe(r: Reading, target: float, last_cmd: float) -> np.ndarray:
        return track(r.speed, target, last_cmd, last_cmd if math.isnan(r.current) else r.current, r.torque)

    return observe


def run_loop(rig: RigIO, policy, scenario, cfg: LoopConfig, sup: Supervisor, log: TickLog,
             i_scale: float, clock=WALL, observer=None) -> LoopResult:
    """Drive ``policy`` on ``rig`` through ``scenario`` for ``cfg.duration`` s.

    ``rig`` must be connected.  Whatever happens (end, trip, lost link, Ctrl-C, SIGTERM,
    exception) the rig is commanded 0 A and disabled before this returns, and a final
    ``safe-stop`` row is logged.

    Parameters
    ----------
    i_scale : float
        Current scale of the observation, A (the env's i_max).
    clock : WallClock or VirtualClock
        Where time comes from (``hw_adapter.clock``); the virtual one with ``hw_adapter.simrig``.
    observer : callable or None
        ``observer(period, i_scale)`` returns ``observe(reading, target, last_command) -> obs``
        (default :func:`rig_observer`, the rig env's observation); ``observe`` may raise
        :class:`RunComplete` to end the run there (``hw_adapter.road``: at the stop speed).
    """
    return _Run(rig, policy, scenario, cfg, sup, log, clock, (observer or rig_observer)(1.0 / cfg.rate, i_scale)).run()


class _Run:
    """One run of :func:`run_loop`: the tick schedule, the lateness bookkeeping and the safe stop."""

    def __init__(self, rig, policy, scenario, cfg: LoopConfig, sup: Supervisor, log: TickLog, clock, observe):
        self.rig, self.policy, self.scenario, self.cfg, self.sup, self.log = rig, policy, scenario, cfg, sup, log
        self.clock, self.observe = clock, observe
        self.T = 1.0 / cfg.rate
        self.k, self.last_t, self.last_cmd = 0, 0.0, 0.0
        self.start = np.array([True])
        self.next_status = 0.0
        self.prev_end, self.prev_by = -math.inf, "loop"  # when the previous tick ended, and whose part was larger

    def run(self) -> LoopResult:
        cfg = self.cfg
        res = LoopResult("ok", f"completed {cfg.duration:g} s at {cfg.rate:g} Hz")
        old_term = signal.signal(signal.SIGTERM, _raise_terminated) if threading_main() else None
        # the start-up objects (torch, numpy, pymodbus modules) need no scanning: freezing them keeps
        # the cyclic GC's full passes short.  (Disabling the GC instead let per-tick garbage pile up
        # and, about 27 s into a run, stalled the loop by 20-35 ms: measured, so not done.)
        gc.freeze()
        try:
            _enable(self.rig, self.sup, cfg.enable_timeout, self.clock)
            self.policy.reset()
            self._ticks()
        except BaseException as e:  # every way out of the ticks is reported, the rig stopped below
            res = self._outcome(e)
        finally:
            self._safe_stop(res, old_term)
        res.ticks = self.k
        return res

    def _outcome(self, e: BaseException) -> LoopResult:
        at, k = f"t={self.last_t:.3f} s", self.k
        if isinstance(e, RunComplete):
            return LoopResult("ok", f"{e} at {at} (tick {k})")
        if isinstance(e, Trip):
            return LoopResult("trip", f"safety trip at {at} (tick {k}): {e}", trip_tick=k)
        if isinstance(e, RigConnectionError):
            return LoopResult("lost", f"lost the rig at {at} (tick {k}): {e}", trip_tick=k)
        if isinstance(e, KeyboardInterrupt):
            return LoopResult("interrupted", f"interrupted (Ctrl-C) at {at}")
        if isinstance(e, Terminated):
            return LoopResult("terminated", f"terminated (SIGTERM) at {at}")
        if isinstance(e, RigError):
            return LoopResult("lost", str(e), trip_tick=k)
        if not isinstance(e, Exception):
            raise e  # SystemExit and the like: not ours to swallow (the finally still stops the rig)
        # a policy or programming error: still stop the rig first
        msg = str(e).splitlines()[0] if str(e) else ""
        return LoopResult("error", f"error at {at}: {type(e).__name__}: {msg}", trip_tick=k)

    def _ticks(self) -> None:
        n_ticks = int(round(self.cfg.duration * self.cfg.rate))
        T, clock = self.T, self.clock
        t0 = clock.now() + T
        while self.k < n_ticks:
            d = t0 + self.k * T
            clock.wait_until(d, self.cfg.spin)
            wake = clock.now() - d
            # lateness carried over from the previous tick (it ended after this deadline) is that
            # tick's: a rig that answered late delays the next wake-up too
            carried = min(max(self.prev_end - d, 0.0), wake)
            carry_loop, carry_rig = (carried, 0.0) if self.prev_by == "loop" else (0.0, carried)
            own_wake = wake - carried + carry_loop
            self.last_t = self.k * T
            if wake > T:  # slept through whole periods: those ticks never ran
                self._skip(int(wake // T), wake, "loop" if own_wake >= carry_rig else "rig", own_wake, carry_rig)
                continue
            self._tick(d, wake, own_wake, carry_rig)
            self.k += 1

    def _skip(self, n: int, wake: float, by: str, own_wake: float, carry_rig: float) -> None:
        for j in range(n):
            tick = self.k + j
            self.log.write(TickRecord(tick, tick * self.T, wake, missed=True, target=self.scenario.target_at(tick * self.T),
                                      command=self.last_cmd, event="skipped", late_by=by))
            self.sup.missed(True, by, own_wake, carry_rig)
        self.k += n

    def _tick(self, d: float, wake: float, own_wake: float, carry_rig: float) -> None:
        k, t, clock, sup = self.k, self.last_t, self.clock, self.sup
        target = self.scenario.target_at(t)
        t_r0 = clock.now()
        r = self.rig.read()
        t_r1 = clock.now()
        read = t_r1 - t_r0
        try:
            sup.check_reading(r)
            a, _ = self.policy.predict(self.observe(r, target, self.last_cmd), episode_start=self.start,
                                       deterministic=True)
            self.start = np.array([False])
            u = sup.command(a)
        except (Trip, RunComplete) as e:  # the tick's reading is logged, no command sent
            self.log.write(TickRecord(k, t, wake, read, reading=r, target=target, command=self.last_cmd,
                                      event="stop" if isinstance(e, RunComplete) else "trip"))
            raise
        action = float(np.asarray(a, dtype=np.float64).reshape(-1)[0])
        t_c = clock.now()
        loop_part = own_wake + (t_c - t_r1)  # woke late + own compute (policy, supervisor)
        rec = TickRecord(k, t, wake, read, reading=r, target=target, action=action, command=u)
        if t_c > d + self.T:
            # the reading is a period old: do not send a stale command; the next tick reads afresh
            rec.missed, rec.event = True, "withheld"
            rec.late_by = "loop" if loop_part >= read + carry_rig else "rig"
            self.log.write(rec)
            sup.last_cmd = self.last_cmd  # the rig never got u
            self.prev_end, self.prev_by = t_c, rec.late_by
            sup.missed(True, rec.late_by, loop_part, read + carry_rig)
        else:
            self.rig.write(u, True)
            t_w = clock.now()
            rig_part = read + (t_w - t_c) + carry_rig
            by = "loop" if loop_part >= rig_part else "rig"
            rec.missed, rec.sent, rec.latency, rec.write = t_w > d + self.T, True, t_w - d, t_w - t_c
            if rec.missed:
                rec.event, rec.late_by = "late", by
            self.log.write(rec)
            self.last_cmd = u
            self.prev_end, self.prev_by = t_w, by
            sup.missed(rec.missed, by if rec.missed else "rig", loop_part, rig_part)
        if self.cfg.status and t >= self.next_status:
            self.next_status = t + self.cfg.status_every
            sys.stderr.write(f"\r t {t:6.2f}/{self.cfg.duration:g} s  speed {r.speed:7.2f} rad/s  target "
                             f"{target:6.2f}  cmd {u:5.2f} A  i {r.current:5.2f} A  T {r.temperature:5.1f} °C ")
            sys.stderr.flush()

    def _safe_stop(self, res: LoopResult, old_term) -> None:
        # ignore a second Ctrl-C/SIGTERM while the rig is being made safe
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if threading_main() else None
        try:
            res.safe_stop_acked = self.rig.safe_stop()
            self.log.write(TickRecord(self.k, self.last_t, sent=res.safe_stop_acked, event="safe-stop"))
        finally:
            if old_int is not None:
                signal.signal(signal.SIGINT, old_int)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
            gc.unfreeze()
        if self.cfg.status:
            sys.stderr.write("\n")


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _raise_terminated(signum, frame):
    raise Terminated()
