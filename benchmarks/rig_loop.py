"""Benchmark of the rig loop over Modbus TCP on loopback against the emulator.

1. ``--rate`` Hz (100) for ``--duration`` s (60): missed deadlines (target ≤ 0.5 %) and p99 tick
   latency (target ≤ 2 ms), latency measured from the tick's deadline to the acknowledged write.
2. A sweep of higher rates (``--sweep-duration`` s each): the highest that still meets 0.5 %.
3. The PID through the adapter vs the env with the ``rig`` preset on ``--scenario`` (target ≤ 5 %).
4. The peer, measured in the same run: a bare pymodbus client doing the same per-tick exchange
   (read the input block, write the command block) against the same kind of emulator, on the same
   schedule, with no policy, supervisor or log; the loop's latency is printed as a ratio to it.

5. ``--map2 FILE`` (default ``configs/regmaps/two-reads.toml``): the main run again with a register
   map that needs two reads per tick, its p99 beside the default map's (same run, same machine).

``--soak``: only the main run (e.g. ``--soak --duration 3600 --realtime 70``): ticks, missed
(loop's and rig's), p99, max, trips; a run that trips is counted and a fresh run continues with
the remaining time.

Every run is the real CLI (``python -m hw_adapter run``) with its own spawned emulator process.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

RT: list[str] = []  # ["--realtime"] when the benchmark runs under SCHED_FIFO


def cli(log: Path, *args: str) -> dict:
    p = subprocess.run([sys.executable, "-m", "hw_adapter", "run", "--quiet", "--log", str(log), *RT, *args],
                       capture_output=True, text=True)
    s = json.loads(log.with_suffix(".json").read_text()) if log.with_suffix(".json").exists() else {}
    s["returncode"], s["stderr"] = p.returncode, p.stderr.strip()
    return s


def peer_pymodbus(rate: float, duration: float) -> dict:
    """Latency of the bare protocol exchange (the floor any Modbus rig loop pays), in ms."""
    import time

    import numpy as np
    from pymodbus.client import ModbusTcpClient

    from hw_adapter import regmap as rm
    from hw_adapter.__main__ import spawn_emulator, stop_emulator

    emu, url = spawn_emulator("rig", "paper-10kg-300rpm", RT)
    try:
        host, port = url.split("//", 1)[1].rsplit(":", 1)
        c = ModbusTcpClient(host, port=int(port), timeout=1.0, retries=0)
        c.connect()
        T = 1.0 / rate
        n = int(round(duration * rate))
        lat = np.empty(n)
        t0 = time.perf_counter() + 0.05
        for k in range(n):
            due = t0 + k * T
            while (rest := due - time.perf_counter()) > 3e-4:  # sleep to just before, then spin
                time.sleep(rest - 3e-4)
            while time.perf_counter() < due:
                pass
            c.read_input_registers(rm.IR_SEQ, count=rm.IR_COUNT, device_id=1)
            c.write_registers(rm.HR_COMMAND, rm.encode_command(0.0, False, k & 0xFFFF), device_id=1)
            lat[k] = (time.perf_counter() - due) * 1e3
        c.close()
    finally:
        stop_emulator(emu, 5.0)
    return {"latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
            "missed_pct": float(100.0 * np.mean(lat > 1e3 * T))}


def soak(tmp: Path, a) -> int:
    """``--duration`` s of control ticks at ``--rate``; a run that trips is counted and a fresh one
    (new emulator) continues with the remaining time, so the figure is trips per soak, not the
    time to the first trip."""
    import numpy as np

    from hw_adapter.log import control_rows, read_log

    done, k, runs, lat, fails = 0.0, 0, [], [], 0
    tot = {"ticks": 0, "missed": 0, "missed_loop": 0, "missed_rig": 0, "withheld": 0}
    while a.duration - done > 0.5 / a.rate and fails < 5:
        log = tmp / f"soak{k}.csv"
        s = cli(log, "--rate", str(a.rate), "--duration", f"{a.duration - done:.6f}", "--no-compare")
        tm = s.get("timing", {})
        n = int(tm.get("ticks") or 0)
        fails = fails + 1 if n == 0 else 0
        done += n / a.rate
        for key in tot:
            tot[key] += int(tm.get(key) or 0)
        if log.exists():
            c = read_log(log)
            v = c["latency_ms"][control_rows(c) & (c["sent"] == 1)]
            lat.append(v[np.isfinite(v)])
        runs.append({"outcome": s.get("outcome"), "reason": s.get("reason"), "ticks": n, "t_s": n / a.rate})
        print(f"  run {k}: {n} ticks ({n / a.rate:.1f} s) [{s.get('outcome')}: {s.get('reason')}]", flush=True)
        k += 1
    v = np.concatenate(lat) if lat else np.array([])
    trips = sum(r["outcome"] != "ok" for r in runs)
    res = {**tot, "missed_pct": 100.0 * tot["missed"] / max(tot["ticks"], 1), "trips": trips, "runs": runs,
           "latency_p50_ms": float(np.percentile(v, 50)) if v.size else math.nan,
           "latency_p99_ms": float(np.percentile(v, 99)) if v.size else math.nan,
           "latency_max_ms": float(v.max()) if v.size else math.nan, "rate_hz": a.rate, "duration_s": done}
    print(f"soak {a.rate:g} Hz, {done:.0f} s of ticks: ticks {tot['ticks']}  missed {tot['missed']} "
          f"({res['missed_pct']:.3f} %; loop {tot['missed_loop']}, rig {tot['missed_rig']})  p50 "
          f"{res['latency_p50_ms']:.3f} ms  p99 {res['latency_p99_ms']:.3f} ms  max {res['latency_max_ms']:.3f} ms  "
          f"trips {trips} (runs {len(runs)})", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0 if trips == 0 else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=100.0, help="Hz")
    ap.add_argument("--duration", type=float, default=60.0, help="s, main run")
    ap.add_argument("--sweep", default="200,400,700,1000,1500", help="rates to try, Hz")
    ap.add_argument("--sweep-duration", type=float, default=10.0, help="s per sweep rate")
    ap.add_argument("--scenario", default="paper-10kg-300rpm", help="tracking scenario")
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    ap.add_argument("--map2", default=str(Path(__file__).resolve().parents[1] / "configs/regmaps/two-reads.toml"),
                    help="register map needing two reads per tick, measured beside the default ('' to skip)")
    ap.add_argument("--soak", action="store_true", help="only the main run (a long soak): no peer, sweep, maps, tracking")
    ap.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIO",
                    help="loop, emulators and the peer under SCHED_FIFO, default priority 50 (hw_adapter run "
                         "--realtime; needs root); a soak beside other real-time tests wants a higher one")
    a = ap.parse_args(argv)
    if a.realtime is not None:
        RT.extend(["--realtime", str(a.realtime)])
        from hw_adapter.realtime import set_realtime

        set_realtime(a.realtime, reset_on_fork=True)  # the peer client runs in this process; children raise themselves
    print(f"scheduling: {f'SCHED_FIFO priority {a.realtime} (--realtime)' if a.realtime is not None else 'normal (SCHED_OTHER)'}",
          flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="rig_loop_"))
    if a.soak:
        return soak(tmp, a)
    res: dict = {}
    s = cli(tmp / "main.csv", "--rate", str(a.rate), "--duration", str(a.duration), "--no-compare")
    tm = s.get("timing", {})
    res["main"] = tm
    res["main_outcome"], res["main_reason"] = s.get("outcome"), s.get("reason")
    print(f"{a.rate:g} Hz for {a.duration:g} s: ticks {tm.get('ticks')}  missed {tm.get('missed')} "
          f"({tm.get('missed_pct', math.nan):.3f} %; loop {tm.get('missed_loop')}, rig {tm.get('missed_rig')})  "
          f"p50 {tm.get('latency_p50_ms', math.nan):.3f} ms  "
          f"p99 {tm.get('latency_p99_ms', math.nan):.3f} ms  max {tm.get('latency_max_ms', math.nan):.3f} ms  "
          f"trips {int(s.get('outcome') == 'trip')}  [{s.get('outcome')}: {s.get('reason')}]", flush=True)
    if a.map2:
        s2 = cli(tmp / "map2.csv", "--rate", str(a.rate), "--duration", str(a.duration), "--no-compare",
                 "--map", a.map2)
        t2 = s2.get("timing", {})
        res["map2"] = {"map": a.map2, **t2, "outcome": s2.get("outcome")}
        print(f"two-read map ({Path(a.map2).name}), same rate and duration: missed {t2.get('missed_pct', math.nan):.3f} %"
              f"  p50 {t2.get('latency_p50_ms', math.nan):.3f} ms  p99 {t2.get('latency_p99_ms', math.nan):.3f} ms"
              f"  (default map p99 {tm.get('latency_p99_ms', math.nan):.3f} ms; ratio "
              f"{t2.get('latency_p99_ms', math.nan) / tm.get('latency_p99_ms', math.nan):.2f})  [{s2.get('outcome')}]",
              flush=True)
    peer = peer_pymodbus(a.rate, min(a.duration, 20.0))
    res["peer_pymodbus"] = peer
    print(f"peer (bare pymodbus exchange, same schedule): p50 {peer['latency_p50_ms']:.3f} ms  p99 "
          f"{peer['latency_p99_ms']:.3f} ms;  loop/peer ratio p50 "
          f"{tm.get('latency_p50_ms', math.nan) / peer['latency_p50_ms']:.2f}  p99 "
          f"{tm.get('latency_p99_ms', math.nan) / peer['latency_p99_ms']:.2f}", flush=True)
    best = a.rate if tm.get("missed_pct", 100) <= 0.5 and s.get("outcome") == "ok" else None
    res["sweep"] = []
    for r in (float(x) for x in a.sweep.split(",") if x.strip()):
        # the emulator publishes a new sample every 2 ms: allow that many repeated sequence numbers
        stale = max(2, math.ceil(r * 0.002) + 2)
        s = cli(tmp / f"r{r:g}.csv", "--rate", str(r), "--duration", str(a.sweep_duration), "--no-compare",
                "--stale-ticks", str(stale))
        tm = s.get("timing", {})
        ok = s.get("outcome") == "ok" and tm.get("missed_pct", 100) <= 0.5
        res["sweep"].append({"rate": r, "ok": ok, **tm, "outcome": s.get("outcome"), "reason": s.get("reason")})
        print(f"  {r:6g} Hz: missed {tm.get('missed_pct', math.nan):.3f} %  p99 "
              f"{tm.get('latency_p99_ms', math.nan):.3f} ms  [{s.get('outcome')}]"
              f"{'' if ok else '  ' + str(s.get('reason'))}", flush=True)
        if ok:
            best = max(best or 0.0, r)
    res["max_rate_hz"] = best
    print(f"highest rate meeting 0.5 % missed deadlines: {best} Hz")
    s = cli(tmp / "track.csv", "--policy", "pid", "--scenario", a.scenario, "--rate", "100")
    c = s.get("sim_vs_rig", {})
    res["tracking"] = c
    print(f"PID on {a.scenario}: RMS speed sim {c.get('rms_speed_sim', math.nan):.3f} rig "
          f"{c.get('rms_speed_rig', math.nan):.3f} rad/s ({c.get('dev_speed_pct', math.nan):+.2f} %), RMS torque "
          f"sim {c.get('rms_torque_sim', math.nan):.3f} rig {c.get('rms_torque_rig', math.nan):.3f} N·m "
          f"({c.get('dev_torque_pct', math.nan):+.2f} %)  [{s.get('outcome')}]  plot {tmp / 'track.png'}")
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    ok = (res["main"].get("missed_pct", 100) <= 0.5 and res["main"].get("latency_p99_ms", 99) <= 2.0
          and all(abs(c.get(k, 99)) <= 5.0 for k in ("dev_speed_pct", "dev_torque_pct")))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
