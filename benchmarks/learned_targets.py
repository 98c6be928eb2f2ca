"""Issue-4 targets for a learned policy against the paper PID and the tuned PI.

    python benchmarks/learned_targets.py                        # the pretrained policies, each on its preset
    python benchmarks/learned_targets.py --policy runs/X/ppo_mrbrake.npz --suite-seed 7 --episodes 50

Uses the shared metrics (``mrb_gym.metrics.trace_metrics``: IAE over the 20 s, settling in the
2 % band, excursion below the target after first reaching it) and the time-optimal bound
(``mrb_gym.bounds``).  Checked: (1) IAE below the paper PID's on every paper test under
both presets, and mean IAE not worse than the tuned PI's; (2) mean IAE on a seeded random
suite (rig preset, randomized plant, noise) >= 20 % below the paper PID's, no stall, every
episode reaching the target; (3) settling within 1.15x of the bound; (4) undershoot <= 1 %.
Exit status 0 if every target is met, 1 otherwise.

Also printed, as context for target (2): the IAE of the time-optimal bound (``bang-hold``, no
undershoot allowed) per paper test, and on the suite's own randomized plants (the same draws), the
largest IAE gain over the paper PID that any controller could reach there.
"""
from __future__ import annotations

import argparse

import numpy as np

from mrb_gym.metrics import charged_iae, trace_metrics
from mrb_gym.policy import make_policy
from mrb_gym.rollout import run_suite
from mrb_gym.scenarios import suite
from mrb_gym.targets import bound_iae, paper_test_rows


def _random_suite(a) -> bool:
    """Target (2) on the seeded random suite (rig preset, randomized plant, noise), and its physical limit."""
    ok = True
    others = {"pid": make_policy("pid", "rig")[1], "pid-tuned": make_policy("pid-tuned", "rig")[1]}
    _, pol = make_policy(a.policy, "rig")
    res = {n: [] for n in ("policy", *others)}
    stalls = unreached = 0
    scenarios = suite(a.suite_seed, a.episodes)
    for sc, tr in zip(scenarios, run_suite(pol, scenarios, preset="rig", randomize=True)):  # episode k: seed k
        m = trace_metrics(tr)
        res["policy"].append(charged_iae(tr, sc.duration))
        stalls += int(tr.terminated)
        unreached += int(m["t_reach"] is None)
    for n, p in others.items():
        res[n] = [charged_iae(r, sc.duration)
                  for sc, r in zip(scenarios, run_suite(p, scenarios, preset="rig", randomize=True))]
    mean = {n: float(np.mean(v)) for n, v in res.items()}
    gain = 1.0 - mean["policy"] / mean["pid"]
    good = gain >= 0.20 and stalls == 0 and unreached == 0
    ok &= good
    print(f"random suite seed {a.suite_seed}, {a.episodes} scenarios (rig preset, randomized, noise): mean IAE "
          + ", ".join(f"{n} {v:.2f}" for n, v in mean.items())
          + f"; policy vs pid {100 * gain:+.1f} % (target >= +20 %); stalls {stalls}; never reached {unreached}"
          + f"  {'ok' if good else 'MISS'}")
    # the physical limit of target (2): the time-optimal bound on the very plants the suite drew
    # (BatchSim with the same seed draws the same randomized parameters), against the PID's IAE
    # on the same episodes; a scenario full current cannot hold has no bound and is left out
    from mrb_gym.envs.core import BatchSim

    b_iae, p_iae = [], []
    for k, sc in enumerate(scenarios):
        sim = BatchSim(1, preset="rig", scenario=sc, randomize=True, scalar=True)
        sim.reset(np.random.default_rng(k))
        try:
            b_iae.append(bound_iae(sc, sim.params))
        except ValueError:
            continue
        p_iae.append(res["pid"][k])
    print(f"time-optimal bound on the same {len(b_iae)} randomized plants: mean IAE {np.mean(b_iae):.2f} vs pid "
          f"{np.mean(p_iae):.2f} on the same episodes: at most {100 * (1 - np.mean(b_iae) / np.mean(p_iae)):+.1f} % "
          "for any controller")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="pretrained",
                    help="pretrained (the one for each preset), lead-pi (the teacher), or an exported .npz policy")
    ap.add_argument("--suite-seed", type=int, default=2024)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--presets", default="paper,rig",
                    help="presets of the paper-test targets (the random suite runs when rig is one)")
    a = ap.parse_args(argv)
    ok = True
    print(f"policy: {a.policy}")
    print(f"{'preset/test':28s} {'IAE pol':>9s} {'IAE pid':>9s} {'IAE tuned':>9s} {'settle':>7s} "
          f"{'bound':>7s} {'ratio':>6s} {'under %':>8s} {'IAE bound':>9s}")
    chosen = [p.strip() for p in a.presets.split(",") if p.strip()]
    for preset in chosen:
        # ``pretrained`` and ``lead-pi`` resolve to the policy/gains for this preset's actuator;
        # the tuned PI is designed for the preset it runs on
        _, pol = make_policy(a.policy, preset)
        rows = paper_test_rows(pol, preset)
        for r in rows:
            ok &= r.ok
            print(f"{preset + '/' + r.test:28s} {r.iae:9.2f} {r.iae_pid:9.2f} {r.iae_tuned:9.2f} "
                  f"{r.t_settle if r.t_settle is not None else float('nan'):7.2f} "
                  f"{r.t_bound or float('nan'):7.2f} {r.ratio:6.3f} {100 * r.undershoot:8.2f} "
                  f"{r.iae_bound:9.2f} {'ok' if r.ok else 'MISS'}")
        mean, mean_tuned = np.mean([r.iae for r in rows]), np.mean([r.iae_tuned for r in rows])
        ok &= bool(mean <= mean_tuned)
        print(f"{preset}: mean IAE policy {mean:.2f} vs pid-tuned {mean_tuned:.2f} "
              f"{'ok' if mean <= mean_tuned else 'MISS'}")
    if "rig" in chosen:
        ok &= _random_suite(a)
    print("all targets met" if ok else "targets NOT all met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
