"""Random search of the behaviour-cloning teacher's gains (``agents.teacher.GAINS``) for one preset.

    python scripts/tune_teacher.py --preset rig                 # ~2 min on one core
    python scripts/tune_teacher.py --preset paper --iterations 300 --seed 3

Each candidate runs the paper's six tests under the preset (``mrb_gym.targets.paper_test_rows``).
Cost (lower is better)::

    600 · (mean IAE − mean IAE tuned PI) / mean IAE tuned PI + 100 · max(0, mean − mean tuned + 0.2 rad)
    + Σ_tests [ 50 · max(0, IAE − IAE paper PID + 0.3 rad) + 2·10⁴ · max(0, undershoot − 0.007)
                + 300 · max(0, settling ratio − 1.1) ]

i.e. IAE against the tuned PI, with margins below the issue-4 limits (beat the paper PID by
0.3 rad per test, undershoot 0.7 % instead of 1 %, settling 1.1x the bound instead of 1.15x).
A candidate changes each gain with probability 1/2 by a normal step of a quarter (later a tenth)
of its range; it is kept if the cost drops.  Prints the best gains as a ``GAINS`` entry.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.teacher import GAINS, LeadPI  # noqa: E402
from mrb_gym.targets import paper_test_rows  # noqa: E402

#: Search range of each gain (units as in ``LeadPI``).
RANGES = dict(tau_lead=(0.0, 0.45), kp=(0.3, 12.0), ki=(0.2, 12.0), ff0=(0.5, 6.0), ff1=(-0.04, 0.03),
              e_big=(0.02, 0.25), eps=(0.05, 1.5))


def cost(rows) -> float:
    """The search objective of the module docstring for the rows of one preset."""
    mean = float(np.mean([r.iae for r in rows]))
    tuned = float(np.mean([r.iae_tuned for r in rows]))
    c = 600.0 * (mean - tuned) / tuned + 100.0 * max(0.0, mean - tuned + 0.2)
    for r in rows:
        c += (50.0 * max(0.0, r.iae - r.iae_pid + 0.3) + 2e4 * max(0.0, r.undershoot - 0.007)
              + 300.0 * max(0.0, r.ratio - 1.1))
    return c if math.isfinite(c) else math.inf


def tune(preset: str, iterations: int, seed: int = 0, start: dict | None = None,
         log=print) -> tuple[dict[str, float], float]:
    """(best gains, their cost) after ``iterations`` candidates, from ``start`` (default ``GAINS[preset]``)."""
    rng = np.random.default_rng(seed)
    t0 = LeadPI(**(start or GAINS[preset]))
    best = {k: float(getattr(t0, k)) for k in RANGES}
    best_cost = cost(paper_test_rows(LeadPI(**best), preset))
    log(f"start cost {best_cost:.3f}")
    for it in range(iterations):
        scale = 0.25 if it < 0.4 * iterations else 0.1
        cand = {k: float(np.clip(best[k] + scale * (hi - lo) * rng.normal(), lo, hi)) if rng.random() < 0.5
                else best[k] for k, (lo, hi) in RANGES.items()}
        c = cost(paper_test_rows(LeadPI(**cand), preset))
        if c < best_cost:
            best, best_cost = cand, c
            log(f"{it:4d} cost {c:.3f} " + json.dumps({k: round(v, 4) for k, v in best.items()}))
    return best, best_cost


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(GAINS), default="rig")
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    best, c = tune(a.preset, a.iterations, a.seed)
    rows = paper_test_rows(LeadPI(**best), a.preset)
    for r in rows:
        print(f"  {r.test:18s} IAE {r.iae:8.2f} (pid {r.iae_pid:8.2f}, tuned {r.iae_tuned:8.2f})  "
              f"settle/bound {r.ratio:5.3f}  undershoot {100 * r.undershoot:4.2f} %  {'ok' if r.ok else 'MISS'}")
    print(f"best cost {c:.3f}\n    {a.preset!r}: dict(" + ", ".join(f"{k}={v:.4g}" for k, v in best.items()) + "),")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
