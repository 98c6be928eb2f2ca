"""Random search behind ``baselines.abs.ABS_GAINS``: the phase-based ABS's thresholds and ramps per road preset.

    python scripts/tune_road_abs.py --preset vehicle --samples 60 --seed 0

Objective (lower is better): mean over the road suite of stop distance / bound, plus the
longest lock-up in s.  Prints the best parameters as a Python dict.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from agents.road_train import suite_score
from baselines.abs import ABS_GAINS, ABSRule
from mrb_gym.road_presets import get_road_preset


def objective(params: dict, preset: str) -> float:
    p = get_road_preset(preset)
    return suite_score(ABSRule(i_max=p.i_max, dt=p.dt, **params), preset)["score"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tune_road_abs.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="vehicle")
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        get_road_preset(a.preset)
    except ValueError as e:
        print(f"tune_road_abs.py: error: {e}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(a.seed)
    best = dict(ABS_GAINS[a.preset])
    best_f = objective(best, a.preset)
    print(f"start {best_f:.4f} {best}", flush=True)
    for k in range(a.samples):
        # log-normal steps around the incumbent (a (1+1) evolution strategy)
        cand = {key: float(val * np.exp(0.3 * rng.standard_normal())) for key, val in best.items()}
        cand["slip_th"] = float(np.clip(cand["slip_th"], 0.05, 0.6))
        for key in ("release_frac", "reapply_frac"):
            cand[key] = float(np.clip(cand[key], 0.05, 1.0))
        f = objective(cand, a.preset)
        if f < best_f:
            best, best_f = cand, f
            print(f"{k}: {best_f:.4f} {best}", flush=True)
    print(f"best {best_f:.4f}")
    print({key: round(val, 4) for key, val in best.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
