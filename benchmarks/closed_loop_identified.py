"""Issue-6 closing-the-loop check: policies trained on identified vs true parameters, run on the truth.

    python benchmarks/identify_targets.py                     # writes runs/identify/{truth,identified}.json
    python train.py --preset runs/identify/truth.json      --run-name loop_truth      --out runs/identify
    python train.py --preset runs/identify/identified.json --run-name loop_identified --out runs/identify
    python train.py --preset rig                           --run-name loop_rigpreset  --out runs/identify
    python benchmarks/closed_loop_identified.py

Each exported policy runs the paper's six tests on the true plant (the emulator's parameters,
simulated with the same plant step and sensors); IAE = ∫|ω − ω_d| dt (rad).  Target: the policy
trained on the identified rig within 10 % of the one trained on the truth.  The policy trained on
the unidentified ``rig`` preset shows how much the check can discriminate.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from mrb_gym.metrics import trace_metrics
from mrb_gym.policy import make_policy
from mrb_gym.rollout import run
from mrb_gym.scenarios import PAPER_TESTS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default="runs/identify", help="folder of truth.json and the loop_* runs")
    a = ap.parse_args(argv)
    d = Path(a.dir)
    truth = str(d / "truth.json")
    runs = {k: d / f"loop_{k}" / "ppo_mrbrake.npz" for k in ("truth", "identified", "rigpreset")}
    missing = [str(p) for p in runs.values() if not p.exists()]
    if missing:
        raise SystemExit(f"closed_loop_identified: missing {missing}; run the commands in the docstring first")
    pols = {k: make_policy(str(p), truth)[1] for k, p in runs.items()}
    print(f"{'test':20s} {'IAE truth-trained':>18s} {'IAE ident-trained':>18s} {'dev %':>7s} "
          f"{'IAE rig-trained':>16s} {'dev %':>7s}")
    worst = worst_rig = 0.0
    for k, (name, sc) in enumerate(PAPER_TESTS.items()):
        iae = {n: trace_metrics(run(p, sc, preset=truth, seed=k))["iae"] for n, p in pols.items()}
        dv = 100.0 * (iae["identified"] / iae["truth"] - 1.0)
        dr = 100.0 * (iae["rigpreset"] / iae["truth"] - 1.0)
        worst, worst_rig = max(worst, abs(dv)), max(worst_rig, abs(dr))
        print(f"{name:20s} {iae['truth']:18.2f} {iae['identified']:18.2f} {dv:+7.2f} {iae['rigpreset']:16.2f} {dr:+7.2f}")
    ok = worst <= 10.0
    print(f"worst IAE deviation, identified vs truth: {worst:.2f} % (target <= 10 %): {'MET' if ok else 'MISSED'}; "
          f"rig-preset-trained vs truth: {worst_rig:.2f} % (what the check can discriminate)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
