"""``python -m hw_adapter run``: run a policy on the rig (or on a spawned emulator) over Modbus.

Exit status: 0 completed; 1 usage/configuration error (bad URL, unreachable rig, unknown policy);
3 safety trip (including a refused enable); 4 lost connection; 130 Ctrl-C; 143 SIGTERM.
Every non-zero exit prints one line ``hw_adapter: <reason>`` on stderr.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


class UsageError(Exception):
    """A configuration problem reported as one line, exit status 1."""


def resolve_policy(spec: str, dt: float, preset="rig"):
    """``mrb_gym.policy.make_policy``'s Policy, its error as a UsageError."""
    from mrb_gym.policy import make_policy as resolve

    try:
        return resolve(spec, preset, dt=dt)[1]
    except ValueError as e:
        raise UsageError(str(e).splitlines()[0]) from None


def resolve_scenario(spec: str):
    """``mrb_gym.scenarios.resolve_one``'s Scenario, its error as a UsageError."""
    from mrb_gym.scenarios import resolve_one

    try:
        return resolve_one(spec, "the rig")
    except ValueError as e:
        raise UsageError(str(e)) from None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn_emulator(preset: str, scenario: str, extra=(), port: int | None = None,
                   timeout: float = 20.0) -> tuple[subprocess.Popen, str]:
    """Start ``python -m hw_adapter.emulator`` on loopback; returns (process, rig URL)."""
    port = port or free_port()
    cmd = [sys.executable, "-m", "hw_adapter.emulator", "--host", "127.0.0.1", "--port", str(port),
           "--preset", preset, "--scenario", scenario, *extra]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + timeout
    line = p.stdout.readline()  # blocks until READY or exit; the emulator prints nothing else first
    if not line.startswith("READY ") or time.monotonic() > t_end:
        p.kill()
        err = (p.stderr.read() or "").strip().splitlines()
        raise UsageError(f"the emulator did not start: {err[-1] if err else 'no output'}")
    return p, line.split()[1]


def stop_emulator(p: subprocess.Popen, grace: float = 2.0) -> None:
    """End a spawned emulator: SIGTERM, then SIGKILL if it has not exited within ``grace`` s."""
    p.terminate()
    try:
        p.wait(grace)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m hw_adapter", description="Run a policy on the MR-brake rig.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a policy through a scenario on the rig")
    r.add_argument("--policy", default="pid", help="pid, pid-tuned, pretrained or an exported policy file")
    r.add_argument("--rig", default=None, help="rig URL (modbus-tcp://HOST:PORT, modbus-rtu:///dev/X?baud=&unit=);"
                   " default: spawn an emulator on loopback")
    r.add_argument("--scenario", default="paper-10kg-300rpm", help="paper test name or .json file")
    r.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    r.add_argument("--duration", type=float, default=None, help="s (default: the scenario's duration)")
    r.add_argument("--log", default=None, help="tick log CSV (default runs/hw/<scenario>-<policy>.csv)")
    r.add_argument("--preset", default="rig", help="preset for i_max, the load-cell arm and the sim comparison")
    r.add_argument("--seed", type=int, default=0, help="seed of the simulated reference run")
    r.add_argument("--timeout", type=float, default=None,
                   help="per-request answer timeout, s (default max(3 periods, 50 ms): the supervisor's max_late)")
    r.add_argument("--watchdog", type=float, default=None, help="rig watchdog timeout, s (default max(0.1, 3 periods))")
    r.add_argument("--slew", type=float, default=None, help="command slew limit, A/s (default 400)")
    r.add_argument("--stale-ticks", type=int, default=None, help="ticks without a new sample before a trip (2)")
    r.add_argument("--max-speed", type=float, default=None, help="over-speed trip, rad/s (160)")
    r.add_argument("--max-temp", type=float, default=None, help="over-temperature trip, °C (120)")
    r.add_argument("--emulator-fault", action="append", default=[], metavar="KIND",
                   help="spawned emulator only: inject a fault (drop, freeze, nan, range, late, refuse-enable)")
    r.add_argument("--emulator-fault-at", type=float, default=1.0, help="spawned emulator: fault onset, s")
    r.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIO",
                   help="run the loop (and a spawned emulator) under SCHED_FIFO, default priority 50; "
                        "needs root or CAP_SYS_NICE")
    r.add_argument("--no-compare", action="store_true", help="skip the simulated reference run and plot")
    r.add_argument("--quiet", action="store_true", help="no live status line")
    return ap


def cmd_run(a) -> int:
    from mrb_gym import presets
    from mrb_gym.envs.core import BatchSim

    from . import log as lg
    from .loop import LoopConfig, run_loop
    from .rigio import RigError, open_rig
    from .supervisor import Limits, Supervisor

    if not (math.isfinite(a.rate) and 0.5 <= a.rate <= 10000):
        raise UsageError(f"--rate must be in 0.5..10000 Hz, got {a.rate!r}")
    sc = resolve_scenario(a.scenario)
    duration = sc.duration if a.duration is None else a.duration
    if not (math.isfinite(duration) and duration > 0):
        raise UsageError(f"--duration must be > 0 s, got {duration!r}")
    try:
        params = presets.get_params(a.preset)
    except (ValueError, OSError) as e:
        raise UsageError(f"preset {a.preset!r}: {e}") from None
    T = 1.0 / a.rate
    i_scale = BatchSim(1, preset=a.preset, scenario=sc, scalar=True).i_max  # the env's observation scale
    lim_kw = {k: v for k, v in (("i_max", i_scale), ("slew_rate", a.slew), ("stale_ticks", a.stale_ticks),
                                 ("max_speed", a.max_speed), ("max_temperature", a.max_temp)) if v is not None}
    try:
        limits = Limits(**lim_kw)
    except ValueError as e:
        raise UsageError(str(e)) from None
    policy = resolve_policy(a.policy, T, params)
    if a.realtime is not None:
        from .realtime import set_realtime

        try:
            set_realtime(a.realtime)
        except ValueError as e:
            raise UsageError(str(e)) from None
    log_path = Path(a.log or f"runs/hw/{sc.name}-{Path(a.policy).stem}.csv")
    emu = None
    url = a.rig
    if url is None:
        fault = []
        for f in a.emulator_fault:
            fault += ["--fault", f]
        if fault:
            fault += ["--fault-at", str(a.emulator_fault_at)]
        if a.realtime is not None:
            fault += ["--realtime", str(a.realtime)]
        emu, url = spawn_emulator(a.preset, a.scenario, fault)
    elif a.emulator_fault:
        raise UsageError("--emulator-fault applies only to the spawned emulator (omit --rig)")
    try:
        try:
            rig = open_rig(url, torque_arm=float(params.sensors.torque_arm),
                           # as long as the supervisor tolerates missed deadlines (a 20-35 ms OS stall
                           # is no lost rig), and shorter than the rig's 100 ms watchdog
                           timeout=a.timeout if a.timeout is not None else max(3 * T, limits.max_late))
            rig.connect()
        except RigError as e:
            raise UsageError(str(e)) from None
        try:
            rig.set_watchdog(a.watchdog if a.watchdog is not None else max(0.1, 3 * T))
        except (RigError, ValueError) as e:
            rig.close()
            raise UsageError(f"cannot set the rig watchdog: {e}") from None
        log = lg.TickLog(log_path)
        cfg = LoopConfig(rate=a.rate, duration=duration, status=not a.quiet and sys.stderr.isatty())
        try:
            res = run_loop(rig, policy, sc, cfg, Supervisor(limits, T), log, i_scale)
        finally:
            log.close()
            rig.close()
    finally:
        if emu is not None:
            stop_emulator(emu)
    cols = lg.read_log(log_path)
    timing = lg.timing_stats(cols, a.rate)
    summary = {"policy": a.policy, "scenario": sc.name, "rig": url, "outcome": res.outcome, "reason": res.reason,
               "exit_code": res.exit_code, "timing": timing, "safe_stop_acked": res.safe_stop_acked}
    print(f"{res.reason}; log {log_path}")
    print(f"ticks {timing['ticks']}  missed {timing['missed']} ({timing['missed_pct']:.3f} %)  withheld "
          f"{timing['withheld']}  latency p50 {timing['latency_p50_ms']:.3f} ms  p99 {timing['latency_p99_ms']:.3f} ms"
          f"  max {timing['latency_max_ms']:.3f} ms")
    if res.outcome == "ok":
        from mrb_gym.metrics import paper_rms
        from mrb_gym.scenarios import PAPER_TABLES

        paper = PAPER_TABLES.get(sc.name, {}).get("exp")
        summary["metrics"] = lg.rig_metrics(cols, T, paper)
        if not a.no_compare:
            from mrb_gym.rollout import run as sim_run

            ref = resolve_policy(a.policy, T, params)
            tr = sim_run(ref, dataclasses.replace(sc, duration=duration), preset=a.preset, seed=a.seed, dt=T)
            ok = lg.control_rows(cols) & np.isfinite(cols["speed"])
            rig_rms = paper_rms(cols["t"][ok], cols["speed"][ok], cols["torque"][ok], cols["target"][ok])
            sim_rms = paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target)
            cmp = lg.compare(rig_rms, sim_rms)
            summary["sim_vs_rig"] = cmp
            print(lg.format_table(sc.name, cmp))
            png = log_path.with_suffix(".png")
            lg.overlay_plot(png, cols, tr, f"{a.policy} on {sc.name}: simulation vs rig")
            print(f"overlay plot {png}")
    lg.write_summary(log_path.with_suffix(".json"), summary)
    if res.exit_code:
        print(f"hw_adapter: {res.reason}", file=sys.stderr)
    return res.exit_code


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return cmd_run(a)
    except UsageError as e:
        print(f"hw_adapter: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. the log directory cannot be created
        print(f"hw_adapter: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hw_adapter: interrupted before the run started", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
