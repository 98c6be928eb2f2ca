"""Road policies through the rig path: ``python -m hw_adapter run --road`` against the emulator's road
mode, every stop of the road suite, the rig's stop beside the simulated one.

    python benchmarks/road_rig.py                                  # pretrained, spawned emulators, vehicle
    python benchmarks/road_rig.py --rig sim --policies no-abs abs-rule slip-pi abs-pid pretrained
    python benchmarks/road_rig.py --preset rig --noise             # with the env's sensor noise

Each run is the real CLI with its own spawned emulator process (``--rig spawned``, real time: a
stop on ice from 20 m/s takes 24 s) or the in-process simulated rig on a virtual clock (``--rig
sim``).  Printed per stop: the simulated and the rig's stop distance (m), their difference (%),
stop times (s), longest lock-ups (s) and the run's missed deadlines; then, per policy, the mean
and the largest |difference|.  A run a machine stall trips (the supervisor stopping the rig for a
late answer or a stale sample) is rerun, up to ``--attempts`` times, and counted.  Noise is off by default (``--no-noise`` on both sides), so the
difference is the rig path's own: the loop's timing, the emulator's 2 ms plant step, the float32
registers.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrb_gym.road_presets import road_suite  # noqa: E402

#: What a stall of the whole machine looks like to the loop (as in tests/test_hw_adapter.py): the
#: supervisor is right to stop, but the run says nothing about the rig path's accuracy.
STALL = ("rig answers late", "loop late", "No response received", "stale reading")


def run(log: Path, preset: str, scenario: str, policy: str, rig: str, noise: bool, attempts: int,
        realtime: bool = False) -> dict:
    """The run's JSON summary (``returncode``, ``stderr``, ``stalls``: runs tripped by a machine stall, rerun)."""
    args = [sys.executable, "-m", "hw_adapter", "run", "--road", "--quiet", "--preset", preset, "--scenario", scenario,
            "--policy", policy, "--log", str(log), "--force", *(() if noise else ("--no-noise",)),
            *(("--rig", "sim") if rig == "sim" else ()), *(("--realtime",) if realtime else ())]
    for k in range(attempts):
        p = subprocess.run(args, capture_output=True, text=True)
        if not (p.returncode in (3, 4) and any(w in p.stderr for w in STALL)):
            break
    s = json.loads(log.with_suffix(".json").read_text()) if log.with_suffix(".json").exists() else {}
    s["returncode"], s["stderr"], s["stalls"] = p.returncode, p.stderr.strip(), k
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="vehicle", choices=("vehicle", "rig"))
    ap.add_argument("--policies", nargs="+", default=["pretrained"])
    ap.add_argument("--rig", default="spawned", choices=("spawned", "sim"))
    ap.add_argument("--noise", action="store_true", help="the env's sensor noise on (emulator and simulation)")
    ap.add_argument("--scenarios", nargs="*", default=None, help="road stops (default: the road suite)")
    ap.add_argument("--attempts", type=int, default=3, help="runs per stop while a machine stall trips it")
    ap.add_argument("--realtime", action="store_true", help="loop and spawned emulator under SCHED_FIFO (root)")
    a = ap.parse_args(argv)
    names = a.scenarios or [sc.name for sc in road_suite(a.preset)]
    print(f"{'scenario':22s} {'policy':10s} {'sim m':>8s} {'rig m':>8s} {'dev %':>7s} {'t sim':>6s} {'t rig':>6s} "
          f"{'lock sim':>8s} {'lock rig':>8s} {'missed':>6s}")
    devs: dict[str, list[float]] = {}
    stalls = 0
    with tempfile.TemporaryDirectory() as tmp:
        for pol in a.policies:
            for k, name in enumerate(names):
                s = run(Path(tmp) / f"{k}-{pol}.csv", a.preset, name, pol, a.rig, a.noise, a.attempts, a.realtime)
                stalls += s["stalls"]
                if s["returncode"] != 0 or "road" not in s:
                    print(f"{name:22s} {pol:10s} run failed (exit {s['returncode']}): {s['stderr'][-200:]}")
                    continue
                sim, rig = s["road"]["sim"], s["road"]["rig"]
                dev = 100.0 * (rig["stop_distance"] - sim["stop_distance"]) / sim["stop_distance"]
                devs.setdefault(pol, []).append(dev)
                print(f"{name:22s} {pol:10s} {sim['stop_distance']:8.3f} {rig['stop_distance']:8.3f} {dev:+7.2f} "
                      f"{sim['stop_time']:6.3f} {rig['stop_time']:6.3f} {sim['longest_lock']:8.2f} "
                      f"{rig['longest_lock']:8.2f} {s['timing']['missed']:6d}", flush=True)
    print(f"runs rerun after a machine stall tripped them: {stalls}")
    for pol, d in devs.items():
        print(f"{pol}: {len(d)} stops, mean difference {sum(d) / len(d):+.3f} %, largest |difference| "
              f"{max(abs(x) for x in d):.3f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
