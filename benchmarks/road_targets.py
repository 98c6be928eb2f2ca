"""Issue 11's targets for a road policy, per preset, on ``evaluate.py --suite road``'s scenarios.

    python benchmarks/road_targets.py                      # the shipped pretrained road policies
    python benchmarks/road_targets.py --policy runs/x/road_vehicle.npz --presets vehicle

Targets (each printed as met / not met with its figure):
  * stop distance <= 1.10 x the bound on every scenario
  * no lock-up longer than 0.1 s
  * never more than 2 % longer than the best of abs-rule and slip-pi on any scenario
  * gap share >= 0.5: mean over the suite of (d_classical - d)/(d_classical - d_bound), d_classical the
    best of all classical baselines (no-abs, abs-rule, slip-pi, abs-pid); printed beside it, the ceiling
    no controller can pass (``road_eval.gap_share_ceiling``: 0 on the stops where full current is the
    optimum), and "out of reach" where that ceiling is below 0.5
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from mrb_gym import road_eval


def targets(ev: road_eval.RoadEvaluation, policy: str) -> list[tuple[str, float, bool]]:
    """[(target, figure, met)] for ``policy`` in ``ev``."""
    rows = {r["scenario"]: r["metrics"] for r in ev.results if r["policy"] == policy}
    ratio = max(m["distance_ratio"] for m in rows.values())
    lock = max(m["longest_lock"] for m in rows.values())
    vs_best = max(rows[sc.name]["stop_distance"] / min(ev.distance(c, sc.name) for c in ("abs-rule", "slip-pi"))
                  for sc in ev.scenarios)
    share = road_eval.gap_share(ev)[policy]
    return [("worst stop / bound <= 1.10", ratio, ratio <= 1.10),
            ("longest lock-up <= 0.1 s", lock, lock <= 0.1 + 1e-9),
            ("worst stop / best(abs-rule, slip-pi) <= 1.02", vs_best, vs_best <= 1.02),
            ("gap share >= 0.5", share, share >= 0.5)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="road_targets.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="pretrained", help="pretrained or an exported road policy .npz")
    ap.add_argument("--presets", default="vehicle,rig")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for preset in a.presets.split(","):
        try:
            ev = road_eval.run_suite(list(road_eval.CLASSICAL) + [a.policy], preset, a.seed)
        except ValueError as e:
            print(f"road_targets.py: error: {e}", file=sys.stderr)
            return 2
        pol = ev.policies[-1]
        share = road_eval.gap_share(ev)
        print(f"preset {preset}: policy {pol}; gap share per controller: "
              + ", ".join(f"{k} {v:+.3f}" for k, v in share.items()))
        print("  gap share of summed distances: "
              + ", ".join(f"{k} {v:+.3f}" for k, v in road_eval.gap_share_total(ev).items()))
        ceiling = road_eval.gap_share_ceiling(ev)
        for name, fig, ok in targets(ev, pol):
            note = ""
            if name.startswith("gap share"):
                note = f"  (ceiling {ceiling:.3f}{': out of reach' if ceiling < 0.5 else ''})"
            print(f"  {name:46s} {fig:8.3f}  {'met' if ok else 'NOT met'}{note}")
        ratios = {p: np.mean([r["metrics"]["distance_ratio"] for r in ev.results if r["policy"] == p])
                  for p in ev.policies}
        print("  mean stop / bound: " + ", ".join(f"{k} {v:.4f}" for k, v in ratios.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
