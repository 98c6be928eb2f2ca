"""``python -m hw_adapter run``: run a policy on the rig (or on a spawned emulator) over Modbus.
``python -m hw_adapter probe URL --map FILE``: commissioning check of a rig's register map.

Exit status: 0 completed; 2 usage/configuration error (bad option, URL, map or output path,
unreachable rig, unknown policy; one line ``hw_adapter: error: <reason>``); 3 safety trip
(including a refused enable); 4 lost connection; 130 Ctrl-C; 143 SIGTERM.  Every non-zero exit
prints one line ``hw_adapter: ...`` on stderr.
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

from .usage import UsageError, load_regmap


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
        raise UsageError(str(e) + _road_hint(spec)) from None


def _road_hint(spec: str) -> str:
    """`` (a road stop: add --road)`` if ``spec`` names a road stop, else empty."""
    from mrb_gym.road_presets import road_scenario

    try:
        road_scenario(spec)
    except ValueError:
        return ""
    return " (a road stop: add --road)"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_parent() -> None:
    """preexec_fn: the child gets SIGKILL when the spawning thread's process dies (Linux prctl)."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the emulator's own parent-pid poll (--parent-pid) covers it


def spawn_emulator(preset: str, scenario: str, extra=(), port: int | None = None,
                   timeout: float = 20.0, regmap: str | None = None) -> tuple[subprocess.Popen, str]:
    """Start ``python -m hw_adapter.emulator`` on loopback; returns (process, rig URL).

    The emulator dies with this process on any exit, SIGKILL included (PR_SET_PDEATHSIG, and the
    emulator polls its parent's pid as a fallback).  ``regmap``: a register-map file to serve.
    """
    port = port or free_port()
    cmd = [sys.executable, "-m", "hw_adapter.emulator", "--host", "127.0.0.1", "--port", str(port),
           "--preset", preset, "--scenario", scenario, "--parent-pid", str(os.getpid()),
           *(("--map", str(regmap)) if regmap else ()), *extra]
    import tempfile

    # stderr to a file, not a pipe nobody reads once the run starts: a full pipe would block the rig
    err_f = tempfile.TemporaryFile(mode="w+")
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err_f, text=True,
                         preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    t_end = time.monotonic() + timeout
    line = p.stdout.readline()  # blocks until READY or exit; the emulator prints nothing else first
    if not line.startswith("READY ") or time.monotonic() > t_end:
        p.kill()
        p.wait()
        err_f.seek(0)
        err = err_f.read().strip().splitlines()
        raise UsageError(f"the emulator did not start: {err[-1] if err else 'no output'}")
    p.stderr_file = err_f  # kept open for the process's life (read it for post-mortems)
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
    r.add_argument("--policy", default=None, help="pid (default), pid-tuned, pretrained or an exported policy file; "
                   "with --road pretrained (default), abs-rule, slip-pi, abs-pid, no-abs or a file")
    r.add_argument("--rig", default=None, help="rig URL (modbus-tcp://HOST:PORT, modbus-rtu:///dev/X?baud=&unit=),"
                   " or 'sim': the simulated rig in process on a virtual clock (no wall clock, no bus);"
                   " default: spawn an emulator on loopback")
    r.add_argument("--scenario", default=None, help="paper test name or .json file (default paper-10kg-300rpm); "
                   "with --road a road stop SURFACE-V0 or FIRST>SECOND-V0, v0 in m/s (default dry-asphalt-14)")
    r.add_argument("--road", action="store_true",
                   help="a road policy on a road-load rig: the stop of --scenario, ending at the stop speed "
                        "(docs/road.md#on-the-rig; map default hw_adapter/maps/road.toml, preset default vehicle)")
    r.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    r.add_argument("--duration", type=float, default=None, help="s (default: the scenario's duration)")
    r.add_argument("--log", default=None, help="tick log CSV (default runs/hw/<scenario>-<policy>.csv, with a "
                   "fresh -N suffix if taken); an existing --log is refused unless --force")
    r.add_argument("--force", action="store_true", help="overwrite an existing --log (and its .json/.png)")
    r.add_argument("--map", default=None, metavar="FILE",
                   help="register map TOML (default: hw_adapter/maps/default.toml); also served by a spawned emulator")
    r.add_argument("--preset", default=None, help="preset for i_max, the load-cell arm and the sim comparison "
                   "(default rig; with --road a road preset, vehicle or rig, default vehicle)")
    r.add_argument("--seed", type=int, default=0, help="seed of the simulated reference run")
    r.add_argument("--timeout", type=float, default=None,
                   help="per-request answer timeout, s (default max(3 periods, 50 ms): the supervisor's max_late)")
    r.add_argument("--watchdog", type=float, default=None, help="rig watchdog timeout, s (default max(0.1, 3 periods))")
    r.add_argument("--slew", type=float, default=None, help="command slew limit, A/s (default 400)")
    r.add_argument("--stale-ticks", type=int, default=None, help="ticks without a new sample before a trip (2)")
    r.add_argument("--max-speed", type=float, default=None, help="over-speed trip, rad/s (160)")
    r.add_argument("--max-temp", type=float, default=None, help="over-temperature trip, °C (120)")
    r.add_argument("--emulator-fault", action="append", default=[], metavar="KIND",
                   help="spawned emulator or --rig sim: inject a fault (drop, freeze, nan, range, late, refuse-enable)")
    r.add_argument("--emulator-fault-at", type=float, default=1.0, help="spawned emulator or --rig sim: fault onset, s")
    r.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIO",
                   help="run the loop (and a spawned emulator) under SCHED_FIFO, default priority 50; "
                        "needs root or CAP_SYS_NICE")
    r.add_argument("--no-compare", action="store_true", help="skip the simulated reference run and plot")
    r.add_argument("--no-noise", action="store_true",
                   help="sensor noise off in the spawned emulator (or --rig sim) and in the simulated reference")
    r.add_argument("--quiet", action="store_true", help="no live status line")
    from .probe import add_parser as add_probe  # here: probe imports hw_adapter.usage, not this module

    add_probe(sub)
    return ap


#: Allowed ranges of the numeric options of ``run`` (checked before anything starts).
RANGES = {"rate": (10.0, 10000.0, "Hz"), "duration": (1e-3, 86400.0, "s"), "timeout": (1e-3, 10.0, "s"),
          "watchdog": (1e-3, 65.535, "s"), "emulator_fault_at": (0.0, 86400.0, "s"), "seed": (0, 2**32 - 1, "")}


def check_range(name: str, v) -> None:
    """UsageError naming the option and its allowed range unless ``v`` lies in ``RANGES[name]``."""
    lo, hi, unit = RANGES[name]
    if v is None:
        return
    if not (math.isfinite(v) and lo <= v <= hi):
        u = f" {unit}" if unit else ""
        raise UsageError(f"--{name.replace('_', '-')} must be in {lo:g}..{hi:g}{u}, got {v!r}")


def _outputs(csv: Path) -> list[Path]:
    return [csv, csv.with_suffix(".json"), csv.with_suffix(".png")]


def choose_log_path(explicit: str | None, default: Path, force: bool) -> Path:
    """The tick log's path, checked before the run: never overwrite silently.

    An explicit path that exists (or whose .json/.png does) is refused unless ``force``; the
    default path takes the first free ``-2``, ``-3``, ... suffix.  The directory must be writable.
    """
    if explicit is not None:
        p = Path(explicit)
        if p.suffix.lower() != ".csv":
            raise UsageError(f"--log {explicit}: expected a .csv path (the .json and .png go beside it)")
        taken = [q for q in _outputs(p) if q.exists()]
        if taken and not force:
            raise UsageError(f"--log {p}: {taken[0]} exists; pass --force to overwrite it, or choose another path")
        if p.is_dir():
            raise UsageError(f"--log {p} is a directory")
    else:
        p = default
        n = 1
        while any(q.exists() for q in _outputs(p)):
            n += 1
            p = default.with_name(f"{default.stem}-{n}{default.suffix}")
    d = p.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
        import tempfile

        with tempfile.NamedTemporaryFile(dir=d, prefix=".hw_adapter-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"log directory {d} is not writable: {e.strerror or e}") from None
    return p




SIM_RIG = "sim"  # --rig value: the in-process simulated rig on a virtual clock (hw_adapter.simrig)


@dataclasses.dataclass
class RunSetup:
    """What ``run`` checked before touching a rig."""

    scenario: object  # mrb_gym.scenarios.Scenario
    duration: float  # s
    regmap: object  # RegisterMap
    params: object  # PlantParams of --preset (--road: the road preset's brake)
    period: float  # s
    i_scale: float  # A, the env's observation scale
    limits: object  # supervisor Limits
    policy: object
    log_path: Path
    road: object = None  # --road: hw_adapter.road.RoadRun (``scenario`` is its stop as a road.LoopStop)


def _limits(a, i_scale: float, regmap, defaults: dict | None = None):
    """The supervisor's Limits: ``defaults`` (a road stop's), then the options given, then the map's checks."""
    from .supervisor import Limits

    lim_kw = {**(defaults or {}), **{k: v for k, v in (
        ("i_max", i_scale), ("slew_rate", a.slew), ("stale_ticks", a.stale_ticks), ("max_speed", a.max_speed),
        ("max_temperature", a.max_temp)) if v is not None}}
    try:
        limits = Limits(**lim_kw)
        regmap.check_command_range(limits.i_max)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not regmap.has("watchdog"):
        if a.watchdog is not None:
            raise UsageError(f"--watchdog: map {regmap.source} has no watchdog register; the rig's own "
                             f"watchdog is {regmap.rig_watchdog:g} s (stated in the map)")
        if regmap.rig_watchdog < 2.0 / a.rate:
            raise UsageError(f"map {regmap.source}: the rig's own watchdog ({regmap.rig_watchdog:g} s) is shorter "
                             f"than two control periods at {a.rate:g} Hz; raise --rate")
    return limits


def check_run_args(a) -> RunSetup:
    """Every check of ``run``'s options and files, before a rig or emulator is touched (UsageError)."""
    from mrb_gym import presets
    from mrb_gym.envs.core import BatchSim

    from .emulator import FAULTS

    for name in ("rate", "duration", "timeout", "watchdog", "emulator_fault_at", "seed"):
        check_range(name, getattr(a, name))
    bad = [f for f in a.emulator_fault if f not in FAULTS]
    if bad:
        raise UsageError(f"--emulator-fault {bad[0]!r}: expected one of {list(FAULTS)}")
    if a.emulator_fault and a.rig not in (None, SIM_RIG):
        raise UsageError("--emulator-fault applies only to the spawned emulator or --rig sim (omit --rig)")
    if a.road:
        return _check_road_args(a)
    a.preset, a.scenario, a.policy = a.preset or "rig", a.scenario or "paper-10kg-300rpm", a.policy or "pid"
    sc = resolve_scenario(a.scenario)
    duration = sc.duration if a.duration is None else a.duration
    check_range("duration", duration)
    regmap = load_regmap(a.map)
    try:
        params = presets.get_params(a.preset)
    except (ValueError, OSError) as e:
        raise UsageError(f"preset {a.preset!r}: {e}") from None
    T = 1.0 / a.rate
    i_scale = BatchSim(1, preset=a.preset, scenario=sc, scalar=True).i_max  # the env's observation scale
    limits = _limits(a, i_scale, regmap)
    policy = resolve_policy(a.policy, T, params)
    log_path = choose_log_path(a.log, Path(f"runs/hw/{sc.name}-{Path(a.policy).stem}.csv"), a.force)
    return RunSetup(sc, duration, regmap, params, T, i_scale, limits, policy, log_path)


def _check_road_args(a) -> RunSetup:
    """``check_run_args`` for ``--road``: the road preset, stop, policy, map and the stop's limits."""
    from . import regmap as rm
    from .road import LoopStop, resolve_road_run

    T = 1.0 / a.rate
    a.policy = a.policy or "pretrained"
    try:
        rr = resolve_road_run(a.preset, a.scenario, a.policy, T)
    except ValueError as e:
        raise UsageError(str(e)) from None
    a.preset, a.scenario = rr.preset.name, rr.scenario.name  # what a spawned emulator is started with
    duration = rr.time_limit if a.duration is None else a.duration  # s; the run ends at the stop speed
    check_range("duration", duration)
    from .emulator import check_road_map

    regmap = load_regmap(a.map or rm.MAPS_DIR / "road.toml")
    try:
        check_road_map(regmap, road=True)  # the emulator's own check: a road-load rig serves the vehicle speed
    except ValueError as e:
        raise UsageError(str(e)) from None
    limits = _limits(a, rr.i_max, regmap, rr.limit_defaults)
    log_path = choose_log_path(a.log, Path(f"runs/hw/road-{rr.scenario.name.replace('>', '_to_')}-"
                                           f"{Path(a.policy).stem}.csv"), a.force)
    return RunSetup(LoopStop(rr.scenario), duration, regmap, rr.preset.brake, T, rr.i_max, limits, rr.policy,
                    log_path, rr)


def _spawn(a) -> tuple:
    """(emulator process or None, URL) for ``--rig`` (None: spawn the emulator)."""
    if a.rig is not None:
        return None, a.rig
    extra = []
    for f in a.emulator_fault:
        extra += ["--fault", f]
    if extra:
        extra += ["--fault-at", str(a.emulator_fault_at)]
    if a.realtime is not None:
        extra += ["--realtime", str(a.realtime)]
    extra += ["--road"] * a.road + ["--no-noise"] * a.no_noise
    return spawn_emulator(a.preset, a.scenario, extra, regmap=a.map)


def _open(a, s: RunSetup, url: str):
    """The connected rig, its watchdog set; ``--rig sim`` builds the in-process one."""
    from .connect import open_rig
    from .rigio import RigError

    try:
        if url == SIM_RIG:
            from .simrig import SimRig

            road = {"road": s.road.plant(noise=not a.no_noise)} if s.road else {}
            rig = SimRig(preset=a.preset, scenario=s.scenario, seed=a.seed, regmap=s.regmap, noise=not a.no_noise,
                         faults=a.emulator_fault, fault_at=a.emulator_fault_at, **road)
        else:
            rig = open_rig(url, torque_arm=float(s.params.sensors.torque_arm),
                           # as long as the supervisor tolerates missed deadlines (a 20-35 ms OS stall
                           # is no lost rig), and shorter than the rig's 100 ms watchdog
                           timeout=a.timeout if a.timeout is not None else max(3 * s.period, s.limits.max_late),
                           regmap=s.regmap)
        rig.connect()
    except RigError as e:
        raise UsageError(str(e)) from None
    try:
        rig.set_watchdog(a.watchdog if a.watchdog is not None else max(0.1, 3 * s.period))
    except (RigError, ValueError) as e:
        rig.close()
        raise UsageError(f"cannot set the rig watchdog: {e}") from None
    return rig


def _drive(a, s: RunSetup, url: str):
    """Connect, log and run the loop; the rig is closed and real-time priority dropped whatever happens."""
    from . import log as lg
    from .loop import WALL, LoopConfig, run_loop
    from .supervisor import Supervisor

    rig = _open(a, s, url)
    try:
        log = lg.TickLog(s.log_path, overwrite=a.force or a.log is None)
    except OSError as e:
        rig.close()
        raise UsageError(f"cannot write the log {s.log_path}: {e.strerror or e}") from None
    for line in s.regmap.limitations():
        print(f"map {s.regmap.name}: {line}")
    cfg = LoopConfig(rate=a.rate, duration=s.duration, status=not a.quiet and sys.stderr.isatty() and url != SIM_RIG)
    try:
        return run_loop(rig, s.policy, s.scenario, cfg, Supervisor(s.limits, s.period, s.regmap.absent(),
                                                                    a.realtime is not None),
                        log, s.i_scale, clock=getattr(rig, "clock", WALL), observer=s.road and s.road.observer)
    finally:
        log.close()
        rig.close()
        if a.realtime is not None:
            from .realtime import drop_realtime

            drop_realtime()  # the reference run and the plot must not starve other real-time loops


def _set_realtime(a) -> None:
    if a.realtime is None:
        return
    import pymodbus.client  # noqa: F401 - imported now, not under SCHED_FIFO (CPU that starves other loops)

    from .realtime import set_realtime

    try:
        set_realtime(a.realtime, reset_on_fork=True)  # the emulator raises itself after its imports
    except ValueError as e:
        raise UsageError(str(e)) from None


def _compare(a, s: RunSetup, cols: dict) -> dict:
    """Paper-table comparison of the run with the simulated run of the same policy, and the overlay plot."""
    from mrb_gym.metrics import paper_rms
    from mrb_gym.rollout import run as sim_run

    from . import log as lg

    ref = resolve_policy(a.policy, s.period, s.params)
    tr = sim_run(ref, dataclasses.replace(s.scenario, duration=s.duration), preset=a.preset, seed=a.seed, dt=s.period,
                 noise=False if a.no_noise else None)
    ok = lg.control_rows(cols) & np.isfinite(cols["speed"])
    rig_rms = paper_rms(cols["t"][ok], cols["speed"][ok], cols["torque"][ok], cols["target"][ok])
    cmp = lg.compare(rig_rms, paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target))
    print(lg.format_table(s.scenario.name, cmp))
    png = s.log_path.with_suffix(".png")
    lg.overlay_plot(png, cols, tr, f"{a.policy} on {s.scenario.name}: simulation vs rig")
    print(f"overlay plot {png}")
    return cmp


def _report(a, s: RunSetup, res, url: str) -> int:
    """Print the outcome and timing, compare with the simulation, write the JSON summary; the exit code."""
    from mrb_gym.scenarios import PAPER_TABLES

    from . import log as lg

    cols = lg.read_log(s.log_path)
    timing = lg.timing_stats(cols, a.rate)
    summary = {"policy": a.policy, "scenario": s.scenario.name, "rig": url, "outcome": res.outcome,
               "reason": res.reason, "exit_code": res.exit_code, "timing": timing,
               "safe_stop_acked": res.safe_stop_acked}
    print(f"{res.reason}; log {s.log_path}")
    print(f"ticks {timing['ticks']}  missed {timing['missed']} ({timing['missed_pct']:.3f} %; loop "
          f"{timing['missed_loop']}, rig {timing['missed_rig']})  withheld "
          f"{timing['withheld']}  latency p50 {timing['latency_p50_ms']:.3f} ms  p99 {timing['latency_p99_ms']:.3f} ms"
          f"  max {timing['latency_max_ms']:.3f} ms")
    if res.outcome == "ok" and s.road:
        from .road import road_summary

        summary["road"] = road_summary(cols, s.road, a.seed, compare=not a.no_compare, noise=not a.no_noise)
    elif res.outcome == "ok":
        summary["metrics"] = lg.rig_metrics(cols, s.period, PAPER_TABLES.get(s.scenario.name, {}).get("exp"))
        if not a.no_compare:
            summary["sim_vs_rig"] = _compare(a, s, cols)
    lg.write_summary(s.log_path.with_suffix(".json"), summary)
    if res.exit_code:
        print(f"hw_adapter: {res.reason}", file=sys.stderr)
    return res.exit_code


def cmd_run(a) -> int:
    s = check_run_args(a)
    _set_realtime(a)
    emu, url = _spawn(a)
    try:
        res = _drive(a, s, url)
    finally:
        if emu is not None:
            died = emu.poll()  # a spawned emulator that ended by itself explains a lost rig
            stop_emulator(emu)
    if emu is not None and died is not None:
        emu.stderr_file.seek(0)
        tail = emu.stderr_file.read().strip().splitlines()
        res.reason += f" (the spawned emulator had exited with status {died}{': ' + tail[-1] if tail else ''})"
    return _report(a, s, res, url)


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        if a.cmd == "probe":
            from .probe import cmd_probe

            return cmd_probe(a)
        return cmd_run(a)
    except UsageError as e:
        print(f"hw_adapter: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. the log directory vanished during the run
        print(f"hw_adapter: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hw_adapter: interrupted before the run started", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
