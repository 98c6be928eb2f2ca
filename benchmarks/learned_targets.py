"""Issue-4 targets for a learned policy vs the paper PID (and the tuned PID when available).

    python benchmarks/learned_targets.py                        # the pretrained policy
    python benchmarks/learned_targets.py --policy runs/X/ppo_mrbrake.npz --suite-seed 7 --episodes 50

IAE = Σ|ω − ω_d|·dt (rad) over the whole 20 s.  Checked: (1) IAE below the paper PID's on every
paper test under both presets; (2) mean IAE on a seeded random suite (rig preset, randomized plant,
noise) ≥ 20 % below the paper PID's, with no stall and every episode reaching the 1 % band;
(3) settling time (last entry into the ±2 % band) within 1.15× of the time-optimal reference
(full current from t = 0 until the 1 % band is first reached, then the paper PID holds);
(4) excursion below the target after first reaching the 1 % band ≤ 1 % of the target.
"""
from __future__ import annotations

import argparse

import numpy as np

from mrb_gym.metrics import reach_index
from mrb_gym.rollout import Trace, run
from mrb_gym.scenarios import PAPER_TESTS, suite

SETTLE_BAND = 0.02  # fraction of the target


class TimeOptimalReference:
    """Full current while the measured speed is above the 1 % band, then the paper PID."""

    name = "time-optimal"

    def __init__(self, i_max: float = 8.0) -> None:
        from baselines.pid import PaperPID

        self.pid, self.i_max = PaperPID(i_max=i_max), i_max
        self.reset()

    def reset(self) -> None:
        self.pid.reset()
        self.reached = False

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        from mrb_gym.envs.observation import speeds_from_observation

        w, wd, _ = speeds_from_observation(np.asarray(obs).reshape(1, -1))
        u, _ = self.pid.predict(obs, episode_start=episode_start)
        self.reached = self.reached or bool(w[0] <= wd[0] * 1.01)
        return (u if self.reached else np.full_like(u, self.i_max)), state


def iae(tr: Trace) -> float:
    """rad; a stalled (shortened) episode is charged its final error for the rest of the 20 s."""
    dt = float(tr.t[1] - tr.t[0])
    rest = 2000 - len(tr.t)
    return float(np.abs(tr.speed - tr.target).sum() * dt + max(rest, 0) * abs(tr.speed[-1] - tr.target[-1]) * dt)


def settling_time(tr: Trace) -> float:
    """s, the time after which the speed stays within ±2 % of the final target (inf if never)."""
    out = np.abs(tr.speed - tr.target) > SETTLE_BAND * tr.target
    if out[-1]:
        return float("inf")
    k = np.flatnonzero(out)
    return float(tr.t[k[-1] + 1]) if k.size else float(tr.t[0])


def undershoot(tr: Trace) -> float:
    """Largest excursion below the target after first reaching the 1 % band, as a fraction of it."""
    k = reach_index(tr.speed, tr.target)
    if k is None:
        return float("inf")
    return float(max(0.0, np.max((tr.target[k:] - tr.speed[k:]) / tr.target[k:])))


def main(argv: list[str] | None = None) -> int:
    from agents.exported import PRETRAINED, load_policy
    from baselines.pid import PaperPID

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=str(PRETRAINED), help="exported .npz policy")
    ap.add_argument("--suite-seed", type=int, default=2024)
    ap.add_argument("--episodes", type=int, default=50)
    a = ap.parse_args(argv)
    pol = load_policy(a.policy)
    others = {"pid": PaperPID()}
    try:
        from baselines.tuned import TunedPID  # built by another developer; optional here

        others["pid-tuned"] = TunedPID()
    except Exception:  # not there yet, or a different API: compare with the paper PID only
        pass
    ok = True
    print(f"policy: {a.policy}")
    print(f"{'preset/test':28s} {'IAE ppo':>9s} " + " ".join(f"{'IAE ' + k:>13s}" for k in others)
          + f" {'settle ppo':>10s} {'settle opt':>10s} {'ratio':>6s} {'under %':>8s}")
    for preset in ("paper", "rig"):
        for k, (name, sc) in enumerate(PAPER_TESTS.items()):
            tr = run(pol, sc, preset=preset, seed=k)
            base = {n: iae(run(p, sc, preset=preset, seed=k)) for n, p in others.items()}
            ref = run(TimeOptimalReference(), sc, preset=preset, seed=k)
            ts, tr_ref = settling_time(tr), settling_time(ref)
            us = undershoot(tr)
            good = iae(tr) < base["pid"] and ts <= 1.15 * tr_ref and us <= 0.01 and not tr.terminated
            ok &= good
            print(f"{preset + '/' + name:28s} {iae(tr):9.2f} " + " ".join(f"{v:13.2f}" for v in base.values())
                  + f" {ts:10.2f} {tr_ref:10.2f} {ts / tr_ref:6.3f} {100 * us:8.2f} {'ok' if good else 'MISS'}")
    scs = suite(a.suite_seed, a.episodes)
    res = {n: [] for n in ("ppo", *others)}
    stalls = unreached = 0
    for k, sc in enumerate(scs):
        tr = run(pol, sc, preset="rig", seed=k, randomize=True)
        res["ppo"].append(iae(tr))
        stalls += int(tr.terminated)
        unreached += int(reach_index(tr.speed, tr.target) is None)
        for n, p in others.items():
            res[n].append(iae(run(p, sc, preset="rig", seed=k, randomize=True)))
    m = {n: float(np.mean(v)) for n, v in res.items()}
    gain = 1.0 - m["ppo"] / m["pid"]
    good = gain >= 0.20 and stalls == 0 and unreached == 0
    ok &= good
    print(f"random suite seed {a.suite_seed}, {a.episodes} scenarios (rig preset, randomized, noise): mean IAE "
          + ", ".join(f"{n} {v:.2f}" for n, v in m.items())
          + f"; ppo vs pid {100 * gain:+.1f} % (target >= +20 %); stalls {stalls}; never reached {unreached}"
          + f"  {'ok' if good else 'MISS'}")
    print("all targets met" if ok else "targets NOT all met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
