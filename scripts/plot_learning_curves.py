"""Learning curves of several train.py runs on one axis: paper-test mean IAE (rad) against env steps.

    python scripts/plot_learning_curves.py RUN_DIR [RUN_DIR ...] --out curves.png [--label NAME ...] [--ymax RAD]

Each RUN_DIR is a train.py run directory (its ``evaluations.json``); the paper PID's line comes from
the first run's ``summary.json`` (the same tests, presets and seeds as the evaluations).
"""
from __future__ import annotations

import json
from pathlib import Path

import train
from mrb_gym.validation import OneLineParser


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog="plot_learning_curves.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="train.py run directories")
    ap.add_argument("--label", action="append", default=None, help="one per run (default: the directory name)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--ymax", type=float, default=None, help="top of the IAE axis, rad (default: 1.6x the PID's)")
    a = ap.parse_args(argv)
    if a.label is not None and len(a.label) != len(a.runs):
        ap.error(f"--label given {len(a.label)} times for {len(a.runs)} runs")
    curves = {}
    for run, label in zip(a.runs, a.label or [Path(r).name for r in a.runs]):
        f = Path(run) / "evaluations.json"
        if not f.is_file():
            ap.error(f"{run}: no evaluations.json (not a train.py run directory?)")
        curves[label] = json.loads(f.read_text())
    lowest = min(e["mean_iae"] for h in curves.values() for e in h)
    if a.ymax is not None and not a.ymax > lowest:  # NaN fails too
        ap.error(f"--ymax {a.ymax:g} rad is not above the lowest IAE plotted, {lowest:.2f} rad")
    summary = Path(a.runs[0]) / "summary.json"
    if not summary.is_file():
        ap.error(f"{a.runs[0]}: no summary.json (the run has not finished)")
    train.plot_learning_curve(curves, {"mean_iae": json.loads(summary.read_text())["pid_mean_iae"]}, Path(a.out), ymax=a.ymax)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
