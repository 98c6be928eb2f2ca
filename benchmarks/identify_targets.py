"""Identification targets of issue 6 on the real-time emulator.

``python benchmarks/identify_targets.py [--duration 60] [--mode auto|cli|adapter|inprocess] [--realtime] [--out runs/identify]``

1. Writes a rig with known, non-default parameters (10-30 % off the ``rig`` preset, bearings too).
2. Records an excitation log of at most 60 s on the emulator running that rig:
   ``cli`` runs ``python -m hw_adapter run --policy excite --preset truth.json`` (needs the adapter to
   resolve ``excite``); ``adapter`` drives the same spawned emulator (real time, Modbus TCP on
   loopback) with the adapter's own loop, supervisor and log writer from this script, because the
   CLI may not know ``excite`` yet; ``inprocess`` uses ``mrb_gym.identify.synthesize_log`` (no wall
   clock).  ``auto`` tries ``cli`` and falls back to ``adapter``.
3. Identifies the parameters from the log and prints each against the truth with its % error and 95 % CI.
   As ``python -m mrb_gym.identify`` does, a parameter whose 95 % CI is wider than ±10 % is refused;
   the refit holds it at the base's value (what the refusal tells the user to do).
   Targets: every identified parameter within 5 % (dead time 10 %).
4. Closing the loop, stand-in: the tuned classical PI (``baselines/tuned.py``) designed on the identified
   parameters and on the true ones, each run on the true plant through the paper's six tests; IAE
   within 10 %.  (The issue's target is a PPO policy trained on each, which needs long trainings.)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from mrb_gym import identify as idf
from mrb_gym import presets
from mrb_gym.excitation import ExcitationPolicy

SCENARIO = "paper-10kg-300rpm"
TARGET_REL = 0.05
TARGET_DEAD = 0.10


def truth_params():
    """The 'unknown' rig: every identified quantity moved 10-30 % from the rig preset."""
    b = presets.get_params("rig")
    sens = dataclasses.replace(b.sensors, torque_offset=0.06, torque_clearance=0.27)
    return b.replace(inertia=b.inertia * 1.18, drive_torque=b.drive_torque * 1.15,
                     drive_slip_slope=b.drive_slip_slope * 0.85, drive_stiffness=b.drive_stiffness * 1.25,
                     bearing_viscous=b.bearing_viscous * 1.2, bearing_coulomb=b.bearing_coulomb * 1.2,
                     tau_sat=b.tau_sat * 1.12, k_field=b.k_field * 0.88, viscosity=b.viscosity * 1.3,
                     dead_time=b.dead_time * 1.25, tau_coil=b.tau_coil * 0.8, tau_mag=b.tau_mag * 1.3,
                     sensors=sens)


def record_cli(truth: Path, log: Path, duration: float, seed: int, realtime: bool = False) -> bool:
    cmd = [sys.executable, "-m", "hw_adapter", "run", "--policy", "excite", "--preset", str(truth),
           "--scenario", SCENARIO, "--duration", str(duration), "--log", str(log), "--no-compare", "--quiet"]
    if realtime:  # SCHED_FIFO for loop and emulator: this shared machine pauses ordinary processes 10-60 ms
        cmd.append("--realtime")
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        print(f"cli: `{' '.join(cmd[1:])}` failed ({p.returncode}): {p.stderr.strip().splitlines()[-1:]}")
        return False
    print(f"cli: {p.stdout.strip().splitlines()[0]}")
    return True


def record_adapter(truth: Path, log_path: Path, duration: float, seed: int, realtime: bool = False) -> None:
    """The adapter's spawned emulator, loop, supervisor and log, with the excitation policy
    (``realtime``: this process and the emulator under SCHED_FIFO, as ``--realtime`` does)."""
    from hw_adapter.__main__ import spawn_emulator, stop_emulator
    from hw_adapter.connect import open_rig
    from hw_adapter.log import TickLog
    from hw_adapter.loop import LoopConfig, run_loop
    from hw_adapter.supervisor import Limits, Supervisor
    from mrb_gym.scenarios import PAPER_TESTS

    params = presets.get_params(str(truth))
    rate = 100.0
    T = 1.0 / rate
    i_max = float(params.i_max)
    if realtime:
        from hw_adapter.realtime import set_realtime

        set_realtime(50)
    emu, url = spawn_emulator(str(truth), SCENARIO, ("--realtime", "50") if realtime else ())
    try:
        rig = open_rig(url, torque_arm=float(params.sensors.torque_arm), timeout=0.05)  # s; a shared machine answers late at times
        rig.connect()
        rig.set_watchdog(max(0.1, 3 * T))
        log = TickLog(log_path)
        try:
            res = run_loop(rig, ExcitationPolicy(dt=T, i_max=i_max, seed=seed, duration=duration),
                           PAPER_TESTS[SCENARIO], LoopConfig(rate=rate, duration=duration),
                           Supervisor(Limits(i_max=i_max), T), log, i_max)
        finally:
            log.close()
            rig.close()
    finally:
        stop_emulator(emu)
        if realtime:  # back to ordinary scheduling: the fit that follows must not hog a core
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    print(f"adapter: {res.reason} (outcome {res.outcome})")
    if res.outcome != "ok":
        raise SystemExit(f"the excitation run did not complete: {res.reason}")


def closing_the_loop(identified, truth, start) -> list[tuple[str, float, float, float]]:
    """IAE (rad) on the true plant of the tuned PI designed on the identified, the true and the
    unidentified start (rig preset) parameters, per paper test."""
    from baselines.tuned import TunedPI
    from mrb_gym.metrics import episode_metrics
    from mrb_gym.rollout import run
    from mrb_gym.scenarios import PAPER_TESTS

    rows = []
    for name, sc in PAPER_TESTS.items():
        # designed on the 10 kg rig; the 15 kg tests run the true rig with more load
        iae = []
        for design in (identified, truth, start):
            tr = run(TunedPI(preset=design, dt=0.01), sc, preset=truth, seed=0, dt=0.01)
            m = episode_metrics(tr.t, tr.speed, tr.target, tr.current, tr.command, dt=0.01)
            iae.append(m["iae"])
        rows.append((name, iae[0], iae[1], iae[2]))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="s of excitation (target: at most 60)")
    ap.add_argument("--mode", default="auto", choices=("auto", "cli", "adapter", "inprocess"))
    ap.add_argument("--seed", type=int, default=1, help="excitation seed")
    ap.add_argument("--out", default="runs/identify", help="output folder")
    ap.add_argument("--realtime", action="store_true", help="run the CLI recording with --realtime (SCHED_FIFO)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    truth = truth_params()
    truth_file = out / "truth.json"
    truth.save(truth_file, meta={"by": "benchmarks/identify_targets.py", "note": "rig preset, perturbed 10-30 %"})
    log = out / "excite.csv"
    t0 = time.perf_counter()
    mode = a.mode
    if mode in ("auto", "cli"):
        if record_cli(truth_file, log, a.duration, a.seed, a.realtime):
            mode = "cli"
        elif mode == "cli":
            return 1
        else:
            mode = "adapter"
    if mode == "adapter":
        record_adapter(truth_file, log, a.duration, a.seed, a.realtime)
    elif mode == "inprocess":
        idf.synthesize_log(log, truth, ExcitationPolicy(dt=0.01, seed=a.seed, duration=a.duration),
                           scenario=SCENARIO, duration=a.duration, seed=a.seed)
    print(f"log {log} ({mode}, {time.perf_counter() - t0:.1f} s)")

    t1 = time.perf_counter()
    rl = idf.read_log(log)
    base = presets.get_params("rig")
    res = idf.fit(rl, base, max_rel_ci=math.inf, progress=lambda s: print("  " + s, flush=True))
    print(f"fit {time.perf_counter() - t1:.1f} s, {res.nfev} evaluations, replay timed: {res.replay.timed}")
    # what `python -m mrb_gym.identify` does with the default threshold: refuse what the log leaves
    # open (CI wider than ±10 %); its message says to --hold those, which is what a user does next
    held = idf.unidentified(res)
    if held:
        print("identify refuses: " + "; ".join(held.values()) + f" -> refit with --hold {','.join(held)}")
        for k in held:
            print(f"  (first fit: {k} {res.estimates[k].value:.5g}, CI ±{100 * res.estimates[k].rel_halfwidth:.1f} %)")
        t1 = time.perf_counter()
        res = idf.fit(rl, base, hold=list(held), progress=lambda s: print("  " + s, flush=True))
        print(f"refit {time.perf_counter() - t1:.1f} s, {res.nfev} evaluations")
    ident_file = out / "identified.json"
    res.params.save(ident_file, meta=res.meta("rig"))
    idf.plot_fit(res, out / "fit.png")

    tv = idf.values_of(truth)
    tv["drive_speed"] = presets.drive_speed_for(127.5, truth)  # the emulator's scenario sets it
    print(f"\n{'parameter':24s} {'identified':>12s} {'truth':>12s} {'error %':>8s} {'95 % CI ±%':>10s} target")
    ok_all = True
    rows = {}
    for k, e in res.estimates.items():
        err = 100.0 * (e.value / tv[k] - 1.0)
        tol = TARGET_DEAD if k == "dead_time" else TARGET_REL
        ok = abs(err) <= 100 * tol
        if k not in idf.NUISANCE:
            ok_all &= ok
        rows[k] = {"identified": e.value, "truth": tv[k], "error_pct": err, "ci95": [e.ci_low, e.ci_high]}
        print(f"{k:24s} {e.value:12.5g} {tv[k]:12.5g} {err:8.2f} {100 * e.rel_halfwidth:10.2f} "
              f"{'ok' if ok else 'MISS'}{' (operating point)' if k in idf.NUISANCE else ''}")
    for k in held:
        print(f"held from the base (refused by the CI check): {k} {getattr(res.params, k):.5g} "
              f"(truth {tv[k]:.5g}, {100 * (getattr(res.params, k) / tv[k] - 1):+.1f} %)")
    print("held from the base (not identifiable with the drive engaged): bearing_viscous "
          f"{res.params.bearing_viscous:.3g} (truth {truth.bearing_viscous:.3g}), bearing_coulomb "
          f"{res.params.bearing_coulomb:.3g} (truth {truth.bearing_coulomb:.3g}) N·m")
    print("residual RMS: " + ", ".join(f"{o} {res.rms[o]:.4g} {idf.UNITS[o]} (noise {res.noise[o]:.3g})"
                                       for o in idf.OUTPUTS))
    print(f"targets (every identified parameter within 5 %, dead time 10 %, log {rl.duration:.1f} s <= 60 s): "
          f"{'MET' if ok_all and rl.duration <= 60.0 + 1e-6 else 'NOT MET'}")

    print("\nclosing the loop (stand-in): tuned PI designed on identified vs true parameters, run on the true plant")
    print(f"{'test':22s} {'IAE ident':>10s} {'IAE true':>10s} {'dev %':>7s} {'IAE rig preset':>15s} {'dev %':>7s}")
    loop = closing_the_loop(res.params, truth, presets.get_params("rig"))
    for name, i_id, i_tr, i_rig in loop:
        print(f"{name:22s} {i_id:10.3f} {i_tr:10.3f} {100 * (i_id / i_tr - 1):7.2f} {i_rig:15.3f} "
              f"{100 * (i_rig / i_tr - 1):7.2f}")
    worst = max(abs(r[1] / r[2] - 1) for r in loop)
    worst_rig = max(abs(r[3] / r[2] - 1) for r in loop)
    print(f"worst IAE deviation {100 * worst:.2f} % (target 10 %): {'MET' if worst <= 0.10 else 'NOT MET'}; "
          f"the unidentified rig preset's: {100 * worst_rig:.2f} % (how much this stand-in can discriminate)")
    (out / "report.json").write_text(json.dumps({"mode": mode, "log_s": rl.duration, "parameters": rows,
                                                 "held": {k: getattr(res.params, k) for k in held},
                                                 "residual_rms": res.rms, "iae": loop}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
