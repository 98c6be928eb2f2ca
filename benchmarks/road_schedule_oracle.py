"""The best open-loop current schedule per road stop: what a controller that knew the surface and the
speeds exactly could stop in.

    python benchmarks/road_schedule_oracle.py                   # vehicle preset
    python benchmarks/road_schedule_oracle.py --preset rig
    python benchmarks/road_schedule_oracle.py --preset rig --lock-limit 0.1 --scenarios ice-7,snow-10

The plant is deterministic once the stop is known, so a noise-free schedule i(t) is one controller
(an oracle: it is told the surface, the speeds and where the surface changes).  Per stop a
cross-entropy search over schedules of 50 ms steps (``baselines.abs.CurrentSchedule``) starts from
the best of three noise-free runs: full current, slip-pi at the best slip reference of a grid, and
the policy (``--policy``, default ``pretrained``).  So it is never longer than any of them without
noise.  It minimises the stop distance alone, so it may lock the wheel where that costs nothing (on
ice).  Where ``road_eval.full_current_optimum`` proves full current optimal, that stop is taken as it
is, without a search.  ``--lock-limit S`` searches only among schedules whose longest lock-up is at
most S s (a penalty of ``LOCK_PENALTY`` m per s over it), so it says what issue 11's lock-up target
costs a controller that knows the stop; full current is then taken as it is only where it keeps
the limit.

What it is: an achievable stop, not a bound (a search can miss the optimum; the bound of
``mrb_gym.road_bound`` stays the floor).  Between the two lies what any controller can do.  Its
shortfall from the bound is what the bound leaves out.  The policy's shortfall from it is what the
sensors and the learning cost.

Prints per stop: bound, best classical, the policy (with sensor noise, as ``evaluate.py`` scores it),
the oracle, their ratios to the bound and their gap shares; then the means and the gap-share ceiling.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from baselines.abs import CurrentSchedule, NoABS, SlipPI
from mrb_gym import road_eval
from mrb_gym.policy import make_policy
from mrb_gym.road_presets import get_road_preset

SLIPS = (0.03, 0.05, 0.07, 0.1, 0.13, 0.17, 0.2, 0.25, 0.3, 0.4)
KNOT = 5  # control periods per schedule step (50 ms at 10 ms)


def _distance(trs) -> np.ndarray:
    d = np.array([t.stop_distance for t in trs])
    return np.where(np.isfinite(d), d, np.inf)


SEEDS = ("full current", "slip-pi", "policy")  # what seeds_for returns, in order


def search(sc, p, seeds: list[np.ndarray], generations: int = 60, population: int = 256, elite: int = 25,
           seed: int = 0, cost=None) -> tuple[float, np.ndarray, int, float]:
    """(m, A per period, index, m): the shortest noise-free stop found on ``sc`` and its schedule, by a
    cross-entropy search over steps of ``KNOT`` periods, and the seed it started from with that
    seed's own noise-free stop (the search's gain is the difference).  ``cost`` (rows of A per period
    -> one figure per row, lower is better; default: the stop distance on ``sc``) replaces what is
    minimised, e.g. a stop with a penalty on another stop's lock-up (``change_tradeoff``)."""
    i_max = p.brake.i_max
    n = max(len(s) for s in seeds) + 50
    if cost is None:
        def cost(rows: np.ndarray) -> np.ndarray:
            return _distance(road_eval.run_batch(CurrentSchedule(rows), [sc] * len(rows), p, noise=False))
    pad = [np.concatenate([s, np.full(n - len(s), s[-1])]) for s in seeds]
    d0 = cost(np.array(pad))
    first = int(np.argmin(d0))
    start = pad[first]
    steps = (n + KNOT - 1) // KNOT
    mu = np.array([start[k * KNOT:(k + 1) * KNOT].mean() for k in range(steps)])
    sig = np.full(steps, 0.075 * i_max)
    best_d, best_x, best = float(d0.min()), mu.copy(), start  # the seed itself, exactly: never longer than it
    rng = np.random.default_rng(seed)
    for _ in range(generations):
        x = np.clip(mu + sig * rng.standard_normal((population, steps)), 0.0, i_max)
        x[0] = best_x  # keep the best so far: the search never gets worse
        d = cost(np.repeat(x, KNOT, axis=1)[:, :n])
        top = np.argsort(d)[:elite]
        if d[top[0]] < best_d:
            best_d, best_x = float(d[top[0]]), x[top[0]].copy()
            best = np.repeat(best_x, KNOT)[:n]
        mu = x[top].mean(axis=0)
        sig = np.maximum(0.7 * sig + 0.3 * x[top].std(axis=0), 0.006 * i_max)
    return best_d, best, first, float(d0[first])


#: m per s of lock-up over ``--lock-limit``: 0.01 s over costs 2 m, more than any two schedules' stops differ by
LOCK_PENALTY = 200.0


def lock_penalized(d: np.ndarray, lock: np.ndarray, limit: float | None) -> np.ndarray:
    """Stops ``d`` (m) plus ``LOCK_PENALTY`` per s of lock-up ``lock`` over ``limit`` (None: ``d`` alone)."""
    return d if limit is None else d + LOCK_PENALTY * np.maximum(lock - limit - 1e-9, 0.0)


def lock_limited(sc, p, limit: float | None):
    """A ``search`` cost: the noise-free stop on ``sc``, ``lock_penalized`` by its longest lock-up over
    ``limit`` (None: the stop alone, the default cost)."""
    if limit is None:
        return None

    def cost(rows: np.ndarray) -> np.ndarray:
        trs = road_eval.run_batch(CurrentSchedule(rows), [sc] * len(rows), p, noise=False)
        return lock_penalized(_distance(trs), np.array([road_eval.longest_lock(t, p.dt) for t in trs]), limit)
    return cost


def seeds_for(sc, p, policy) -> list[np.ndarray]:
    """Noise-free command traces (A) of full current, slip-pi's best slip reference on ``sc``, and ``policy``."""
    base = SlipPI.for_preset(p)
    pis = [SlipPI(base.kp, base.ki, lam, base.v_d, base.i0, base.i_max, base.dt, base.v_min) for lam in SLIPS]
    trs = [road_eval.run_batch(pi, [sc], p, noise=False)[0] for pi in pis]
    slip = trs[int(np.argmin(_distance(trs)))]
    out = [road_eval.run_batch(NoABS(p.brake.i_max), [sc], p, noise=False)[0].command, slip.command]
    out.append(road_eval.run_batch(policy, [sc], p, noise=False)[0].command)
    return [np.asarray(c, dtype=float) for c in out]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="road_schedule_oracle.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="vehicle")
    ap.add_argument("--policy", default="pretrained", help="pretrained or an exported road policy .npz")
    ap.add_argument("--seed", type=int, default=0, help="noise seed of the scored runs and the search's seed")
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--lock-limit", type=float, default=None, metavar="S",
                    help="search only among schedules whose longest lock-up is at most S s (issue 11: 0.1); "
                         "default: no limit, the stop distance alone")
    ap.add_argument("--scenarios", default=None, help="comma-separated stop names of the suite (default: all)")
    a = ap.parse_args(argv)
    if a.lock_limit is not None and not (np.isfinite(a.lock_limit) and a.lock_limit >= 0):
        print(f"road_schedule_oracle.py: error: --lock-limit must be >= 0 s, got {a.lock_limit}", file=sys.stderr)
        return 2
    try:
        ev = road_eval.run_suite(list(road_eval.CLASSICAL) + [a.policy], a.preset, a.seed)
        p = get_road_preset(a.preset)
        _, policy = make_policy(a.policy, p, dt=p.dt)
    except ValueError as e:
        print(f"road_schedule_oracle.py: error: {e}", file=sys.stderr)
        return 2
    pol = ev.policies[-1]
    print(f"preset {ev.preset}: open-loop oracle (noise-free, told the stop) against {pol} (sensor noise, seed {a.seed})")
    print(f"{'scenario':24s} {'bound m':>8s} {'classical m':>20s} {'policy m':>9s} {'oracle m':>9s} "
          f"{'pol/bnd':>7s} {'orc/bnd':>7s} {'pol share':>9s} {'orc share':>9s} {'orc lock s':>10s} "
          f"{'started from (noise-free m)':>28s} {'s':>4s}")
    ratios, shares, pol_shares = [], [], []
    names = a.scenarios.split(",") if a.scenarios else [sc.name for sc in ev.scenarios]
    unknown = sorted(set(names) - {sc.name for sc in ev.scenarios})
    if unknown:
        print(f"road_schedule_oracle.py: error: no stop {unknown[0]!r} in the {ev.preset} suite", file=sys.stderr)
        return 2
    for sc in ev.scenarios:
        if sc.name not in names:
            continue
        t0 = time.time()
        bound = ev.bounds[sc.name]["bound_distance"]
        who = min(road_eval.CLASSICAL, key=lambda c: ev.distance(c, sc.name))
        d_c, d_p = ev.distance(who, sc.name), ev.distance(pol, sc.name)
        opt = ev.bounds[sc.name]["optimum_distance"]
        full_lock = next(r["metrics"]["longest_lock"] for r in ev.results
                         if r["policy"] == "no-abs" and r["scenario"] == sc.name)
        if opt is not None and (a.lock_limit is None or full_lock <= a.lock_limit):
            d_o, lock = opt, full_lock
            origin = "full current (optimal)"
        else:
            d_o, sched, first, d_first = search(sc, p, seeds_for(sc, p, policy), generations=a.generations,
                                                seed=a.seed, cost=lock_limited(sc, p, a.lock_limit))
            origin = f"{SEEDS[first]} ({d_first:.2f})"
            tr = road_eval.run_batch(CurrentSchedule(sched[None]), [sc], p, noise=False)[0]
            lock = road_eval.longest_lock(tr, p.dt)
        gap = d_c - bound
        s_o, s_p = ((d_c - d_o) / gap, (d_c - d_p) / gap) if gap > 1e-9 else (0.0, 0.0)
        ratios.append(d_o / bound)
        shares.append(s_o)
        pol_shares.append(s_p)
        print(f"{sc.name:24s} {bound:8.2f} {d_c:10.2f} ({who:7s}) {d_p:9.2f} {d_o:9.2f} {d_p / bound:7.3f} "
              f"{d_o / bound:7.3f} {s_p:+9.2f} {s_o:+9.2f} {lock:10.2f} {origin:>28s} {time.time() - t0:4.0f}", flush=True)
    print(f"oracle: mean stop/bound {np.mean(ratios):.4f}, worst {np.max(ratios):.3f}, gap share (mean) "
          f"{np.mean(shares):+.3f}; {pol}: gap share (mean) {np.mean(pol_shares):+.3f}; "
          f"gap share ceiling {road_eval.gap_share_ceiling(ev):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
