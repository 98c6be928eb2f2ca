"""Sweep throughput on Ray Tune against bare ``python train.py`` runs of the same size, in the same run.

    python benchmarks/sweep_scaling.py [--steps 50000] [--trials 4] [--repeats 3]

Each repeat measures, one after the other (so the machine's load drifts over all of them alike):
  bare x1   ``--trials`` runs of ``python train.py`` one after another (a fresh interpreter each, as a trial)
  bare x2   the same runs two at a time (what the machine allows without Ray)
  ray  x1   a study of ``--trials`` trials (a grid over seeds), at most 1 concurrent trial
  ray  x2   the same study with 2 concurrent trials (one per core on a 2-core machine)
plus Ray's start-up (``ray.init``, once per study).  A run/trial is the default config (PPO from scratch)
with ``--steps`` env steps, an evaluation on the paper's six tests every steps/2 and at the end.

Prints medians over the repeats: trials per hour of each, the 2-vs-1 ratios, and Ray's overhead per
trial, (ray x1 wall time per trial) / (bare x1 wall time per run) - 1; target <= 10 %.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sweep
import train

ROOT = Path(train.__file__).resolve().parent


def write_files(tmp: Path, steps: int, trials: int) -> tuple[Path, Path]:
    """The train.py config of one run and a sweep file over ``trials`` seeds of it."""
    import tomlkit

    doc = tomlkit.parse(train.DEFAULT_CONFIG.read_text())
    doc["train"]["total_timesteps"] = steps
    doc["train"]["eval_freq"] = steps // 2
    doc["train"]["checkpoint_freq"] = 0
    cfg = tmp / "run.toml"
    cfg.write_text(tomlkit.dumps(doc))
    sw = tmp / "sweep.toml"
    sw.write_text(f'[sweep]\nname = "x"\nbase = "{cfg.as_posix()}"\nstorage = "{(tmp / "store").as_posix()}"\n'
                  f'[space.train]\nseed = {{ grid = {list(range(trials))} }}\n')
    return cfg, sw


def bare(cfg: Path, out: Path, seeds: list[int], parallel: int) -> float:
    """Wall time (s) of ``python train.py`` for each seed, ``parallel`` at a time."""
    env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    for k in range(0, len(seeds), parallel):
        procs = [subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--config", str(cfg), "--seed", str(s),
                                   "--out", str(out), "--run-name", f"bare_s{s}_{time.monotonic_ns()}",
                                   "--no-progress-bar"], env=env, stdout=subprocess.DEVNULL)
                 for s in seeds[k:k + parallel]]
        if any(p.wait() for p in procs):
            raise SystemExit("sweep_scaling.py: error: a bare train.py run failed")
    return time.perf_counter() - t0


def study_time(sweep_file: Path, name: str, concurrent: int) -> float:
    """Wall time (s) of ``Tuner.fit`` for a fresh study of the sweep file (Ray already up)."""
    import dataclasses

    study = dataclasses.replace(sweep.load_study(sweep_file), name=name, max_concurrent=concurrent)
    tuner = sweep.make_tuner(study)
    t0 = time.perf_counter()
    results = tuner.fit()
    wall = time.perf_counter() - t0
    rows = sweep.collect(study, results)
    if any(r.status != "done" for r in rows):
        raise SystemExit(f"sweep_scaling.py: error: trials did not finish: {[r.error for r in rows]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=50_000, help="env steps per run/trial")
    ap.add_argument("--trials", type=int, default=4, help="runs/trials per measurement (even)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats; the figures are medians")
    a = ap.parse_args()
    if a.trials < 2 or a.trials % 2 or a.steps < 2 or a.repeats < 1:
        ap.error("--trials must be even and >= 2, --steps >= 2, --repeats >= 1")
    import ray

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, ray {ray.__version__}; load average {os.getloadavg()[0]:.1f} at the start")
    print(f"run = PPO from scratch, {a.steps} env steps, evaluation every {a.steps // 2}; {a.trials} runs per "
          f"measurement; {a.repeats} repeats")
    seeds = list(range(a.trials))
    m: dict[str, list[float]] = {k: [] for k in ("bare1", "bare2", "init", "ray1", "ray2")}
    with tempfile.TemporaryDirectory(prefix="sweep_scaling_") as td:
        tmp = Path(td)
        cfg, sw = write_files(tmp, a.steps, a.trials)
        for rep in range(a.repeats):
            m["bare1"].append(bare(cfg, tmp / "bare", seeds, 1))
            m["bare2"].append(bare(cfg, tmp / "bare", seeds, 2))
            t0 = time.perf_counter()
            sweep.connect(None, sweep.load_study(sw))
            m["init"].append(time.perf_counter() - t0)
            try:
                m["ray1"].append(study_time(sw, f"c1_{rep}", 1))
                m["ray2"].append(study_time(sw, f"c2_{rep}", 2))
            finally:
                ray.shutdown()
            print(f"repeat {rep + 1}: " + ", ".join(f"{k} {v[-1]:.1f} s" for k, v in m.items())
                  + f"; load average {os.getloadavg()[0]:.1f}", flush=True)
    med = {k: statistics.median(v) for k, v in m.items()}
    per_hour = {k: a.trials * 3600 / med[k] for k in ("bare1", "bare2", "ray1", "ray2")}
    print(f"\nmedians over {a.repeats} repeats ({a.trials} runs each; the machine is shared, so they are noisy):")
    print(f"  bare train.py x1: {med['bare1'] / a.trials:6.1f} s/run   {per_hour['bare1']:6.0f} runs/h")
    print(f"  bare train.py x2: {med['bare2'] / a.trials:6.1f} s/run   {per_hour['bare2']:6.0f} runs/h  "
          f"(x2/x1 = {per_hour['bare2'] / per_hour['bare1']:.2f})")
    print(f"  Ray Tune x1     : {med['ray1'] / a.trials:6.1f} s/trial {per_hour['ray1']:6.0f} trials/h")
    print(f"  Ray Tune x2     : {med['ray2'] / a.trials:6.1f} s/trial {per_hour['ray2']:6.0f} trials/h  "
          f"(x2/x1 = {per_hour['ray2'] / per_hour['ray1']:.2f})")
    over = [r / b - 1 for r, b in zip(m["ray1"], m["bare1"])]
    print(f"  Ray overhead per trial (x1 vs bare x1): {med['ray1'] / med['bare1'] - 1:+.1%} of medians, "
          f"per repeat {', '.join(f'{o:+.1%}' for o in over)} (target <= +10 %)")
    print(f"  Ray start-up, once per study: {med['init']:.1f} s (= {med['init'] / (med['ray1'] / a.trials):.2f} "
          f"trials' time)")


if __name__ == "__main__":
    main()
