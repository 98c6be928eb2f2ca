"""``python -m hw_adapter probe URL [--map FILE] [--pulse A S]``: commission a rig's register map.

Reads every mapped signal ``--samples`` times, prints each with its SI unit, raw registers and
the rate at which it changes, and checks plausibility: every address answers, the speed lies
within the supervisor's limits, the sample counter and the rig clock advance, a watchdog exists
(a register, or the rig's own stated in the map).  It writes nothing unless ``--pulse A S`` asks
for a short test command of A amperes for S seconds, sent through the safety supervisor (slew
limit, trips) and ended by the usual safe stop (0 A, disabled).

Exit status: 0 every check passed; 2 a check failed or bad usage (one line naming the signal);
3 a safety trip during the pulse.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from . import regmap as rm


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("probe", help="read every mapped signal of a rig and check it (writes nothing unless --pulse)",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("url", help="rig URL (modbus-tcp://HOST:PORT or modbus-rtu:///dev/X?baud=&unit=)")
    p.add_argument("--map", default=None, metavar="FILE", help="register map TOML (default: the shipped default)")
    p.add_argument("--samples", type=int, default=10, help="reads of every signal, 2..1000 (default 10)")
    p.add_argument("--interval", type=float, default=0.05, help="s between reads, 0.001..10 (default 0.05)")
    p.add_argument("--timeout", type=float, default=0.2, help="answer timeout per request, s (default 0.2)")
    p.add_argument("--preset", default="rig", help="preset giving i_max and the load-cell arm (default rig)")
    p.add_argument("--pulse", nargs=2, type=float, metavar=("A", "S"), default=None,
                   help="command A amperes (0..i_max) for S seconds (0.01..5) through the supervisor, then stop")
    return p


def _fail(msg: str) -> int:
    print(f"hw_adapter: error: {msg}", file=sys.stderr)
    return 2


def _diagnose(rig, q: rm.Request, first_error: str) -> str:
    """Which signal of a failed request fails on its own, and why (one line)."""
    from .rigio import RigConnectionError

    for sig in q.signals:
        try:
            rig.read_request(rm.Request(q.table, sig.address, sig.nregs, (sig,)))
        except RigConnectionError as e:
            return _explain(sig, str(e))
    return f"the read of {q.table} {q.address}..{q.address + q.count - 1} failed ({first_error}) though each signal alone answers"


def _explain(sig: rm.Signal, err: str) -> str:
    hint = ""
    if "exception_code=2" in err:
        hint = ": illegal data address (the rig has no such register: wrong map?)"
    elif "exception_code=11" in err or "exception_code=10" in err or "No response" in err or "failed:" in err:
        hint = ": no device answers (wrong unit id, or the wrong line?)"
    elif "exception_code=1" in err:
        hint = ": illegal function (wrong table?)"
    short = err.split(": ", 1)[-1] if not hint else ""
    return f"signal {sig.name!r} ({sig.span()}, {sig.type}) does not read{hint or ': ' + short}"


def _check_args(a):
    """(register map, preset params, i_max A) of ``probe``'s options; UsageError naming a bad one."""
    from mrb_gym import presets

    from .usage import UsageError, load_regmap

    if not 2 <= a.samples <= 1000:
        raise UsageError(f"--samples must be in 2..1000, got {a.samples}")
    if not (math.isfinite(a.interval) and 0.001 <= a.interval <= 10):
        raise UsageError(f"--interval must be in 0.001..10 s, got {a.interval!r}")
    if not (math.isfinite(a.timeout) and 0.001 <= a.timeout <= 10):
        raise UsageError(f"--timeout must be in 0.001..10 s, got {a.timeout!r}")
    m = load_regmap(a.map)
    try:
        params = presets.get_params(a.preset)
    except (ValueError, OSError) as e:
        raise UsageError(f"preset {a.preset!r}: {e}") from None
    i_max = float(max(params.i_max) if hasattr(params.i_max, "__len__") else params.i_max)
    if a.pulse is not None:
        amp, dur = a.pulse
        if not (math.isfinite(amp) and 0.0 <= amp <= i_max):
            raise UsageError(f"--pulse current must be in 0..{i_max:g} A (the preset's i_max), got {amp!r}")
        if not (math.isfinite(dur) and 0.01 <= dur <= 5.0):
            raise UsageError(f"--pulse duration must be in 0.01..5 s, got {dur!r}")
    return m, params, i_max


def _unanswered(rig, m: rm.RegisterMap) -> str:
    """Empty if every planned read and every write signal's address answers (nothing is written), else why."""
    from .rigio import RigConnectionError

    for q in m.reads:
        try:
            rig.read_request(q)
        except RigConnectionError as e:
            return _diagnose(rig, q, str(e))
    for name in rm.WRITE_SIGNALS:
        if m.has(name):
            sig = m[name]
            try:
                rig.read_request(rm.Request(sig.table, sig.address, sig.nregs, (sig,)))
            except RigConnectionError as e:
                return _explain(sig, str(e))
    return ""


def _sample(rig, samples: int, interval: float) -> tuple[dict, dict, float]:
    """(values per signal, last raw words per signal, s the reads spanned); RigConnectionError names the sample."""
    from .rigio import RigConnectionError

    hist: dict[str, list[float]] = {}
    raws: dict[str, list] = {}
    t0 = time.perf_counter()
    for k in range(samples):
        if k:
            time.sleep(interval)
        try:
            v, r = rig.read_values()
        except RigConnectionError as e:
            raise RigConnectionError(f"sample {k + 1}: {e}") from None
        for n, x in v.items():
            hist.setdefault(n, []).append(x)
            raws[n] = r[n]
    return hist, raws, time.perf_counter() - t0


def _report(m: rm.RegisterMap, hist: dict, raws: dict, span: float, lim, arm: float) -> list[str]:
    """Print the signal table and the watchdog and map notes; the implausible signals, one line each."""
    problems = []
    print(f"{'signal':17s} {'where':24s} {'type':12s} {'value':>14s} {'unit':6s} {'raw':19s} {'changes/s':>9s}")
    for n, xs in hist.items():
        sig = m[n]
        changes = sum(1 for p, q in zip(xs, xs[1:], strict=False) if p != q) / span
        raw = " ".join(f"{w:04x}" if not isinstance(w, bool) else str(int(w)) for w in raws[n])
        bad = _plausible(n, xs, changes, lim, arm)
        if bad:
            problems.append(f"signal {n!r} ({sig.span()}): {bad}")
        print(f"{n:17s} {sig.span():24s} {sig.type + ' ' + (sig.order if sig.nregs > 1 else ''):12s} "
              f"{xs[-1]:14.6g} {rm.UNITS[n]:6s} {raw:19s} {changes:9.1f}  {'ok' if not bad else 'FAIL: ' + bad}")
    for n in ("command", "enable", "heartbeat", "watchdog", "reset"):
        if m.has(n):
            print(f"{n:17s} {m[n].span():24s} {m[n].type:12s} {'(written)':>14s} {rm.UNITS[n]:6s}")
    if m.has("watchdog"):
        print(f"watchdog: register {m['watchdog'].span()}"
              + (f" (reads back {hist['watchdog_echo'][-1]:g} s)" if "watchdog_echo" in hist else ""))
    elif m.rig_watchdog is not None:
        print(f"watchdog: the rig's own, {m.rig_watchdog:g} s (stated in the map; not checkable from here)")
    for line in m.limitations():
        print(f"note: {line}")
    return problems


def cmd_probe(a) -> int:
    from .connect import open_rig
    from .rigio import RigConnectionError, RigError
    from .supervisor import Limits
    from .usage import UsageError

    m, params, i_max = _check_args(a)
    try:
        rig = open_rig(a.url, torque_arm=float(params.sensors.torque_arm), timeout=a.timeout, regmap=m)
        rig.connect(check=False)
    except RigError as e:
        raise UsageError(str(e)) from None
    lim = Limits(i_max=i_max)
    try:
        print(f"probe {a.url}  map {m.name} ({m.source})  unit {rig.unit}  "
              f"{len(m.reads)} read(s) + {len(m.writes)} write(s) per tick")
        why = _unanswered(rig, m)  # 1. every address answers; if not, the signal that does not
        if why:
            return _fail(f"probe {a.url}: {why}")
        try:
            hist, raws, span = _sample(rig, a.samples, a.interval)  # 2. samples
        except RigConnectionError as e:
            return _fail(f"probe {a.url}: {e}")
        problems = _report(m, hist, raws, span, lim, rig.torque_arm)
        if problems:
            return _fail(f"probe {a.url}: {problems[0]}" + (f" (and {len(problems) - 1} more above)"
                                                             if len(problems) > 1 else ""))
        if a.pulse is not None:
            return _pulse(rig, m, lim, *a.pulse)
        print("probe: every signal answers and looks plausible")
        return 0
    finally:
        rig.close()


def _plausible(name: str, xs: list[float], changes: float, lim, arm: float) -> str:
    """Empty if the samples of ``name`` look right, else why not."""
    if not all(math.isfinite(x) for x in xs):
        return f"not finite ({xs[-1]!r})"
    lo_hi = {"speed": (lim.min_speed, lim.max_speed), "current": (-lim.max_abs_current, lim.max_abs_current),
             "applied": (-lim.max_abs_current, lim.max_abs_current), "temperature": (-40.0, lim.max_temperature),
             "force": (-lim.max_abs_torque / arm, lim.max_abs_torque / arm), "watchdog_echo": (0.001, 65.535)}
    if name in lo_hi:
        lo, hi = lo_hi[name]
        bad = [x for x in xs if not lo <= x <= hi]
        if bad:
            return f"{bad[0]:.6g} {rm.UNITS[name]} outside the plausible {lo:g}..{hi:g} {rm.UNITS[name]}"
    if name in ("seq", "rig_time") and changes == 0:
        return "does not advance (a hung DAQ, or not the counter)"
    if name == "rig_time" and any((b - a) < 0 for a, b in zip(xs, xs[1:], strict=False) if b - a > -1e3):
        return "runs backwards"
    return ""


def _pulse(rig, m: rm.RegisterMap, lim, amp: float, dur: float, rate: float = 100.0) -> int:
    """A supervised test command of ``amp`` A for ``dur`` s, then the safe stop."""
    from .loop import _enable
    from .rigio import RigError
    from .supervisor import Supervisor, Trip

    T = 1.0 / rate
    sup = Supervisor(lim, T, m.absent())
    peak_applied, last = 0.0, None
    try:
        _enable(rig, sup, 0.5)
        t0 = time.perf_counter()
        k = 0
        while k * T < dur:
            d = t0 + k * T
            while time.perf_counter() < d:
                time.sleep(min(0.001, max(d - time.perf_counter(), 0)))
            r = rig.read()
            sup.check_reading(r)
            rig.write(sup.command(amp), True)
            last = r
            if math.isfinite(r.applied):
                peak_applied = max(peak_applied, r.applied)
            k += 1
    except Trip as e:
        ok = rig.safe_stop()
        print(f"hw_adapter: probe: safety trip during the pulse: {e} (safe stop {'acknowledged' if ok else 'NOT acknowledged'})",
              file=sys.stderr)
        return 3
    except RigError as e:
        rig.safe_stop()
        return _fail(f"probe: the rig failed during the pulse: {e}")
    except KeyboardInterrupt:
        rig.safe_stop()
        print("hw_adapter: probe: interrupted during the pulse (rig stopped)", file=sys.stderr)
        return 130
    finally_ok = rig.safe_stop()
    t_end = time.perf_counter() + 0.25  # the driver applies the new set-point at its next sample
    while True:
        after = rig.read()
        if not after.applied or not math.isfinite(after.applied) or time.perf_counter() > t_end:
            break
        time.sleep(0.005)
    print(f"pulse {amp:g} A for {dur:g} s: measured current at the end {last.current:.3f} A, applied peak "
          f"{peak_applied:.3f} A, speed {last.speed:.2f} rad/s; safe stop "
          f"{'acknowledged' if finally_ok else 'NOT acknowledged'}, applied now {after.applied:.3f} A")
    if not finally_ok:
        return _fail("probe: the rig did not acknowledge the safe stop after the pulse")
    if math.isfinite(after.applied) and after.applied:
        return _fail(f"probe: the rig still applies {after.applied:.3f} A 0.25 s after the safe stop")
    return 0
