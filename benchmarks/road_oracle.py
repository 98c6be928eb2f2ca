"""What a slip PI *told the surface* achieves on the road suite, and what a surface change costs in lock-up.

    python benchmarks/road_oracle.py                 # vehicle preset
    python benchmarks/road_oracle.py --preset rig
    python benchmarks/road_oracle.py --tradeoff      # also: what a lock-up limit at dry asphalt -> ice costs

The bound (``mrb_gym.road_bound``) is not reachable by feedback: it assumes peak friction from the
first instant and no speed-estimate error.  This script measures an *achievable* reference on the
same sensors instead: the slip PI of ``baselines.abs.SlipPI`` (same gains, same ±3 % speed
estimate, same noise), but told which surface is under the tyre (it integrates v̂ dt and knows where
the scenario's change lies) and given, per surface, the slip reference that stops shortest on that
surface's three suite speeds (a grid search; on ice μ does not fall past its peak, so the search
also covers high slips).  It is an oracle no car has, and it answers whether knowing the surface
is what a slip PI lacks (docs/road.md, "What is achievable": mostly it is not; the learned policy,
not told the surface, stops shorter on most stops).

Prints per scenario: bound, best classical stop, the oracle's stop and its share of the gap, then
the oracle's summary in the same terms as ``benchmarks/road_targets.py``.

Then the search behind ``road_eval.full_current_optimum``: per stop, at full current, the tyre's
highest slip over the peak slip of the surface under it, and the shortest stop of a few hundred
open-loop current schedules (full current with one window of 0, 50 % or 90 % current, 0.05-0.5 s
long, anywhere in the stop; and 200 random schedules of 0.1 s steps) against full current's.  On
the stops where the slip stays below the peak no schedule stops shorter, so full current is the
optimum there and ``road_eval.gap_share_ceiling`` counts those stops at a share of at most 0.

Then, for each surface change of the suite, the lock-up that holding slip-pi's slip into the change
costs at least: slip-pi up to the change, then 0 A from the first period whose observation shows the
new surface (one period after the tyre crosses: no controller that is not told reacts sooner, and
0 A is the fastest release the actuator has) until the lock-up ends.  Beside it the same release one
period earlier (at the crossing itself: a controller told where the surface changes).  A controller
that brakes below the first surface's peak near the change can lock for less; the last table prices
that (``soft_start``): noise-free open-loop schedules that hold a lower current for the first
0.2-0.4 s of the stop and then a steady one, each stop's lock-up at the suite's change with the
same blind release, against the same schedule's stop on the first surface alone (the controller
cannot tell the two apart before the change).  It is printed where slip-pi's blind release locks for
more than 0.1 s (the vehicle; the rig's brake cannot lock dry asphalt, so there is nothing to trade).

For each change onto a surface of more friction (ice -> dry asphalt), ``hold_then_full`` prices the other
side of the lock-up target: a constant current on the first surface, full current from the first period
that shows the second (or 50 ms later), noise-free.  On flat-μ ice a controller that keeps the wheel
turning can hold only the current whose torque the tyre carries; it prints the most that locks for at
most 0.1 s and its stop against the bound.

With ``--tradeoff`` (about 8 minutes on one core), a schedule search (``road_schedule_oracle.search``)
settles that trade for dry asphalt -> ice: per lock-up limit, the shortest dry stop among schedules
whose blind release keeps the lock-up at the change within the limit, once at the suite's change and
once for a change anywhere in 0.1-0.7 of the dry ideal stop (``change_tradeoff``).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from baselines.abs import CurrentSchedule, NoABS, SlipPI
from mrb_gym import road_bound, road_eval
from mrb_gym.envs.road import signals_from_observation
from mrb_gym.plant.road import surface
from mrb_gym.road_presets import get_road_preset, road_suite

SLIP_GRID = (0.03, 0.05, 0.07, 0.09, 0.11, 0.13, 0.15, 0.17, 0.2, 0.23, 0.26, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7)


class SurfaceToldSlipPI(SlipPI):
    """``SlipPI`` whose reference follows the surface under the tyre, per row: λ_ref = lam[surface],
    the surface found from the scenario's change positions and the distance ∫ v̂ dt (an oracle)."""

    name = who = "told-slip-pi"

    def __init__(self, base: SlipPI, scenarios, lam: dict[str, float]) -> None:
        super().__init__(base.kp, base.ki, base.lam_ref, base.v_d, base.i0, base.i_max, base.dt, base.v_min)
        self.scenarios, self.lam = list(scenarios), dict(lam)

    def memory(self) -> dict[str, float]:
        return {**super().memory(), "_x": 0.0}

    def act(self, o2, episode_start):
        v = signals_from_observation(o2).speed_estimate
        self.lam_ref = np.array([self.lam[sc.surfaces[int(np.searchsorted(sc.changes, x, side="right"))]]
                                 for sc, x in zip(self.scenarios, self._x)])
        self._x = self._x + v * self.dt
        return super().act(o2, episode_start)


def run(preset: str, seed: int) -> tuple[road_eval.RoadEvaluation, dict[str, float]]:
    p = get_road_preset(preset)
    scs = road_suite(p)
    ev = road_eval.run_suite(list(road_eval.CLASSICAL), p.name, seed, scs)
    base = SlipPI.for_preset(p)
    surfaces = sorted({s for sc in scs for s in sc.surfaces})
    single = [k for k, sc in enumerate(scs) if len(sc.surfaces) == 1]
    # one batched run per grid value, every surface at that slip; pick the best per surface
    total = {lam: {} for lam in SLIP_GRID}
    for lam in SLIP_GRID:
        trs = road_eval.run_batch(SurfaceToldSlipPI(base, scs, dict.fromkeys(surfaces, lam)), scs, p, seed=seed)
        for k in single:
            d = trs[k].stop_distance if np.isfinite(trs[k].stop_distance) else np.inf
            s = scs[k].surfaces[0]
            total[lam][s] = total[lam].get(s, 0.0) + d
    best = {s: min(SLIP_GRID, key=lambda lam: total[lam].get(s, np.inf)) for s in surfaces}
    trs = road_eval.run_batch(SurfaceToldSlipPI(base, scs, best), scs, p, seed=seed)
    ev.policies.append(SurfaceToldSlipPI.name)
    for sc, tr in zip(scs, trs):
        m = road_eval.road_metrics(tr, road_bound.brake_bound(sc, p), road_bound.ideal_stop(sc, p), sc.v0, p.dt)
        ev.results.append({"policy": SurfaceToldSlipPI.name, "scenario": sc.name, "metrics": m})
    return ev, best


def schedule_search(preset: str, seed: int = 0, n_random: int = 200) -> list[tuple[str, float, float, int, int]]:
    """Per stop of the suite: (name, highest tyre slip / peak slip at full current, shortest schedule stop
    minus full current's (m), schedules shorter, schedules run); only schedules that cut the current
    before full current's stop count."""
    p = get_road_preset(preset)
    scs, i_max = road_suite(p), p.brake.i_max
    fulls = road_eval.run_batch(NoABS(i_max), scs, p, noise=False)
    rng = np.random.default_rng(seed)
    out = []
    for sc, full in zip(scs, fulls):
        peak = np.array([surface(s).peak()[0] for s in full.surface])
        n = len(full.t)
        k = n + 20  # a few periods past full current's stop: a schedule that stops later still ends on i_max
        rows = []
        for width in (5, 20, 50):  # periods
            for level in (0.0, 0.5, 0.9):
                for k0 in range(0, n, 10):
                    c = np.full(k, i_max)
                    c[k0:k0 + width] = level * i_max
                    rows.append(c)
        steps = (k + 9) // 10
        for _ in range(n_random):
            knots = np.where(rng.random(steps) < 0.7, i_max, rng.uniform(0.0, i_max, steps))
            rows.append(np.repeat(knots, 10)[:k])
        rows = [c for c in rows if np.any(c[:n] < i_max)]
        trs = road_eval.run_batch(CurrentSchedule(np.array(rows)), [sc] * len(rows), p, noise=False)
        dd = np.array([t.stop_distance for t in trs]) - full.stop_distance
        out.append((sc.name, float(np.max(full.tyre_slip / peak)), float(np.nanmin(dd)), int(np.sum(dd < -1e-9)),
                    len(rows)))
    return out


def release_lock(preset: str, sc, delay: int, seed: int = 0) -> float:
    """Length (s) of the first lock-up after the scenario's first change when slip-pi's command is
    replaced by 0 A from ``delay`` periods after the tyre crosses it (0: at the crossing) until that
    lock-up ends: the lock-up the change itself forces on this actuator (0 if the wheel never locks)."""
    from mrb_gym.envs.road import RoadSim

    p = get_road_preset(preset)
    sim = RoadSim(1, preset=p, surface=[sc], noise=True)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    pi = SlipPI.for_preset(p)
    pi.reset()
    k_cross, run, start = None, 0, np.ones(1, dtype=bool)
    for k in range(int(60.0 / p.dt)):
        u, _ = pi.predict(sim.observe(), episode_start=start)
        start[:] = False
        _, done = sim.step(np.zeros(1) if (k_cross is not None and k >= k_cross + delay) else u[:, 0], rng)
        if k_cross is None and float(np.asarray(sim.state.x).reshape(-1)[0]) >= sc.changes[0]:
            k_cross = k + 1  # the first period that starts on the new surface
        if k_cross is not None:
            if sim.locked[0]:  # the step's own lock-up test, as the reward and road_metrics count it
                run += 1
            elif run or k >= k_cross + delay + int(1.0 / p.dt):  # the lock-up ended, or none within 1 s
                break
        if done[0]:
            break
    return run * p.dt


def first_surface_alone(sc):
    """The stop ``sc`` would be without its changes: a controller not told the surface cannot tell the two
    apart before the tyre reaches the first change."""
    from mrb_gym.road_presets import RoadScenario

    return RoadScenario(f"{sc.surfaces[0]}-{sc.v0:g}", sc.v0, sc.surfaces[:1])


def first_showing(t, sc) -> int:
    """The first period of trace ``t`` (a stop on ``sc``'s first surface alone) whose observation shows
    ``sc``'s change: period k's step crosses it, k + 1 starts on the new surface, k + 2 shows it (with no
    crossing, k is the trace's length)."""
    cross = int(np.argmax(t.x >= sc.changes[0])) if np.any(t.x >= sc.changes[0]) else len(t.x)
    return cross + 2


def blind_release(p, sc, rows: np.ndarray, after_s: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(m, s) per row of open-loop schedules ``rows`` (A per period), noise-free: the stop on the change's
    first surface alone, and the longest lock-up on ``sc`` when the same schedule runs until the first
    period that shows the new surface and 0 A from there (``after_s`` of it: the lock-up the change
    forces ends well within that).  The two stops are the same stop until the tyre crosses, so the
    crossing is read from the first."""
    alone = road_eval.run_batch(CurrentSchedule(rows), [first_surface_alone(sc)] * len(rows), p, noise=False)
    d = np.array([t.stop_distance for t in alone])
    rel = rows.copy()
    shows = np.array([first_showing(t, sc) for t in alone])
    for j, k in enumerate(shows):
        rel[j, k:] = 0.0
    steps = int(shows.max()) + int(round(after_s / p.dt))
    if rel.shape[1] < steps:
        rel = np.pad(rel, ((0, 0), (0, steps - rel.shape[1])))
    locks = [road_eval.longest_lock(t, p.dt) for t in road_eval.run_batch(CurrentSchedule(rel), [sc] * len(rows), p,
                                                                          noise=False, max_steps=steps)]
    return np.where(np.isfinite(d), d, np.inf), np.array(locks)


def hold_then_full(preset: str, sc, holds=None, delays=(0, 5)) -> list[tuple[float, int, float, float]]:
    """For a change onto a surface of more friction ``sc``: [(hold A, delay periods, stop m, longest lock-up s)]
    of open-loop schedules that hold ``hold`` A on the first surface and full current from the first period
    that shows the new one, plus ``delay`` periods (0: a detection as fast as a controller not told the
    surface can have), noise-free.  The most a lock-free controller can hold on a flat-μ surface such as
    ice is the current whose torque the tyre carries; it starts the second surface from there, through the
    actuator's lags."""
    p = get_road_preset(preset)
    if holds is None:  # 0 to 3/8 of full current in steps of 1/160 (0.05 A of 8 A): ice takes little
        holds = np.round(np.arange(0.0, 0.375 * p.i_max + 1e-9, p.i_max / 160), 6)
    holds = np.asarray(holds, dtype=float)
    alone = road_eval.run_batch(CurrentSchedule(holds[:, None]), [first_surface_alone(sc)] * len(holds), p, noise=False)
    n = int(60.0 / p.dt)
    pars, rows = [], []
    for h, t in zip(holds, alone):
        for d in delays:
            r = np.full(n, h)
            r[first_showing(t, sc) + d:] = p.i_max
            pars.append((float(h), int(d)))
            rows.append(r)
    trs = road_eval.run_batch(CurrentSchedule(np.array(rows)), [sc] * len(rows), p, noise=False)
    return [(h, d, t.stop_distance, road_eval.longest_lock(t, p.dt)) for (h, d), t in zip(pars, trs)]


def policy_then_full(preset: str, sc, spec: str = "pretrained", seed: int = 0,
                     delays=(0, 2)) -> tuple[float, float, list[tuple[int, float, float]]]:
    """For a change onto a surface of more friction ``sc``: (the policy ``spec``'s stop at noise seed ``seed``,
    its own commanded current replayed open loop and noise-free, [(delay periods, stop m, longest lock-up s)]
    of that replay switched to full current from the first period that shows the new surface plus ``delay``).
    The sensor noise moves only what the policy sees, so the plain replay is its stop; the switched ones
    keep its first-surface phase and price what it did after the change."""
    from mrb_gym.policy import make_policy

    p = get_road_preset(preset)
    _, pol = make_policy(spec, p, dt=p.dt)
    own = road_eval.run_batch(pol, [sc], p, seed=seed)[0]
    k0, n = first_showing(own, sc), int(60.0 / p.dt)  # until the crossing the stop is the first surface's alone
    rows = []
    for d in (None, *delays):
        r = np.full(n, p.i_max)
        r[:len(own.command)] = own.command
        if d is not None:
            r[k0 + d:] = p.i_max
        rows.append(r)
    trs = road_eval.run_batch(CurrentSchedule(np.array(rows)), [sc] * len(rows), p, noise=False)
    return own.stop_distance, trs[0].stop_distance, [(int(d), t.stop_distance, road_eval.longest_lock(t, p.dt))
                                                     for d, t in zip(delays, trs[1:])]


def soft_start(preset: str, sc, steady=(5.0, 5.25, 5.5), soft=(3.0, 4.0, 4.5, 5.0), hold=(0.2, 0.3, 0.4)):
    """For the change ``sc``: [(steady A, soft A, soft for s, stop on the first surface alone m, lock-up at
    the change s)] of open-loop schedules (``soft`` A for ``hold`` s, then ``steady`` A), noise-free, the
    release to 0 A at the first period that shows the new surface, sorted by the stop."""
    p = get_road_preset(preset)
    pars = [(a, a, 0.0) for a in steady] + [(a, b, t) for a in steady for b in soft if b < a for t in hold]
    rows = np.full((len(pars), int(60.0 / p.dt)), 0.0)
    for j, (a, b, t) in enumerate(pars):
        rows[j] = a
        rows[j, :int(round(t / p.dt))] = b
    d, locks = blind_release(p, sc, rows)
    return sorted(((a, b, t, di, lk) for (a, b, t), di, lk in zip(pars, d, locks)), key=lambda r: r[3])


#: shares of the first surface's ideal stop where ``--tradeoff`` places changes (training's sampler: 0.1-0.7)
TRADEOFF_AT = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


def change_tradeoff(preset: str, sc, limits=(None, 0.12, 0.10, 0.08), at=None, generations: int = 60,
                    population: int = 128, seed: int = 0, policy: str = "pretrained"):
    """For the change ``sc``: per lock-up limit L (s; None: no limit), the shortest noise-free stop on the
    first surface alone that a cross-entropy search over open-loop schedules (``road_schedule_oracle.search``)
    finds among those whose blind release (``blind_release``) locks the wheel at the change for at most L,
    as [(L, m, s of lock-up at ``sc``'s change, s of the longest over ``at``, the schedule in A per period)].

    A controller not told the surface runs one schedule on both stops up to the change, so this prices what
    a lock-up limit at the change costs the stop without it.  With ``at`` (shares of the first surface's
    ideal stopping distance, as ``road_presets.change_scenario``) the limit must hold for a change at each
    of those places: a controller that is not told *where* the surface changes either cannot time its
    caution to one place.  An estimate from a search, not a bound (a search can miss the optimum).  The
    search starts from the soft starts of ``soft_start``, full current, slip-pi and ``policy``, each run
    noise-free on the first surface alone."""
    from road_schedule_oracle import lock_penalized, search, seeds_for

    from mrb_gym.policy import make_policy
    from mrb_gym.road_presets import change_scenario

    p = get_road_preset(preset)
    alone = first_surface_alone(sc)
    others = (change_scenario(*sc.surfaces, sc.v0, p, share, sc.mass) for share in (at or ()))
    places = [sc] + [x for x in others if x != sc]  # the suite's own place (0.4) is run once
    base = seeds_for(alone, p, make_policy(policy, p, dt=p.dt)[1])
    n = max(len(s) for s in base)
    soft = [np.concatenate([np.full(int(round(t / p.dt)), b), np.full(n, a)]) for a, b, t, _, _ in soft_start(preset, sc)]

    def stops(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        runs = [blind_release(p, place, rows) for place in places]
        return runs[0][0], runs[0][1], np.max([lk for _, lk in runs], axis=0)

    out = []
    for lim in limits:
        def cost(rows: np.ndarray, lim=lim) -> np.ndarray:
            d, _, worst = stops(rows)
            return lock_penalized(d, worst, lim)

        _, sched, _, _ = search(alone, p, [s[:n + 30] for s in base + soft], generations=generations,
                                population=population, elite=max(population // 10, 4), seed=seed, cost=cost)
        d, lk, worst = stops(sched[None])
        out.append((lim, float(d[0]), float(lk[0]), float(worst[0]), sched))
    return out


def print_holds(ev, seed: int = 0) -> None:
    """``hold_then_full``'s summary for each change of ``ev``'s suite onto a surface of more friction on which
    full current is the optimum (the rig's ice -> dry asphalt): the most current held with lock-ups within
    0.1 s, and its stop against the bound, per detection delay; then ``policy_then_full`` for `pretrained`."""
    ms = get_road_preset(ev.preset).dt * 1e3
    for sc in ev.scenarios:
        if not (sc.changes and surface(sc.surfaces[1]).peak()[1] > surface(sc.surfaces[0]).peak()[1]):
            continue
        alone = ev.bounds.get(f"{sc.surfaces[1]}-{sc.v0:g}", {})
        if alone.get("optimum_distance") is None:  # full current passes the second surface's peak slip there
            print(f"\n{sc.name}: full current does not brake {sc.surfaces[1]} best on this preset (its slip passes "
                  "the peak), so its ABS, not the hold on the first surface, sets the stop")
            continue
        bound = ev.bounds[sc.name]["bound_distance"]
        rows = hold_then_full(ev.preset, sc)
        print(f"\n{sc.name}: a constant current on {sc.surfaces[0]}, full current from the first period that shows "
              f"{sc.surfaces[1]} (+0 / +50 ms; open loop, noise-free; bound {bound:.2f} m, no-abs "
              f"{ev.distance('no-abs', sc.name) / bound:.3f} x)")
        for d in sorted({r[1] for r in rows}):
            best = max((r for r in rows if r[1] == d and r[3] <= 0.1), key=lambda r: r[0], default=None)
            if best is None:
                print(f"  detection +{d * ms:.0f} ms: every current held locks for more than 0.1 s")
            else:
                print(f"  the most current held with lock-ups within 0.1 s: {best[0]:.2f} A, detection +{d * ms:.0f} ms: "
                      f"stop {best[2]:.2f} m = {best[2] / bound:.3f} x the bound")
        own, _, switched = policy_then_full(ev.preset, sc, seed=seed)
        print(f"  pretrained (noise seed {seed}) stops at {own / bound:.3f} x; its own current on {sc.surfaces[0]}, then "
              f"full current from the first period that shows {sc.surfaces[1]}: "
              + ", ".join(f"+{d * ms:.0f} ms {stop / bound:.3f} x" for d, stop, _ in switched))


def print_soft_starts(ev, sc, a) -> None:
    """The soft-start table for dry asphalt -> ice ``sc`` (``soft_start``), and with ``a.tradeoff`` the
    schedule search's trade-off (``change_tradeoff``) under it."""
    rows = soft_start(ev.preset, sc)
    best = min(ev.distance(c, f"dry-asphalt-{sc.v0:g}") for c in ("abs-rule", "slip-pi"))
    print(f"\n{sc.name}: soft starts (open loop, noise-free), the stop on dry asphalt alone against the "
          f"better of abs-rule and slip-pi ({best:.2f} m), and the lock-up at the change")
    print(f"{'steady A':>8s} {'soft A':>6s} {'for s':>5s} {'dry m':>7s} {'vs best':>7s} {'d/bound':>7s} {'lock s':>6s}")
    bound = ev.bounds[f"dry-asphalt-{sc.v0:g}"]["bound_distance"]
    for st, b, t, d, lk in rows:
        print(f"{st:8.2f} {b:6.2f} {t:5.1f} {d:7.3f} {d / best - 1:+7.1%} {d / bound:7.3f} {lk:6.2f}")
    if not a.tradeoff:
        return
    print(f"\n{sc.name}: the shortest dry stop a schedule search finds under a lock-up limit at the change "
          f"(open loop, noise-free, {a.generations} generations; the 2 % limit is {1.02 * best:.2f} m), "
          f"the limit at the suite's change only, and at a change anywhere in {TRADEOFF_AT[0]:g}-"
          f"{TRADEOFF_AT[-1]:g} of the dry ideal stop (as training's sampler places them)")
    print(f"{'where':>9s} {'limit s':>7s} {'dry m':>7s} {'vs best':>7s} {'d/bound':>7s} {'lock s':>6s} "
          f"{'worst s':>7s}")
    for where, at in (("suite's", None), ("anywhere", TRADEOFF_AT)):
        for lim, d, lk, worst, _ in change_tradeoff(ev.preset, sc, at=at, generations=a.generations, seed=a.seed):
            print(f"{where:>9s} {'none' if lim is None else format(lim, '.2f'):>7s} {d:7.3f} "
                  f"{d / best - 1:+7.1%} {d / bound:7.3f} {lk:6.2f} {worst:7.2f}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="road_oracle.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="vehicle")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tradeoff", action="store_true",
                    help="also search what a lock-up limit at dry asphalt -> ice costs the dry stop (minutes)")
    ap.add_argument("--generations", type=int, default=60, help="of the --tradeoff search")
    a = ap.parse_args(argv)
    try:
        ev, best = run(a.preset, a.seed)
    except ValueError as e:
        print(f"road_oracle.py: error: {e}", file=sys.stderr)
        return 2
    name = SurfaceToldSlipPI.name
    print(f"preset {ev.preset}: slip reference told per surface: "
          + ", ".join(f"{s} {lam:.2f}" for s, lam in best.items()))
    print(f"{'scenario':24s} {'bound m':>8s} {'best classical m':>22s} {'told m':>8s} {'share':>7s} {'lock s':>6s}")
    cl = list(road_eval.CLASSICAL)
    for sc in ev.scenarios:
        who = min(cl, key=lambda c: ev.distance(c, sc.name))
        b, d_best, d = ev.bounds[sc.name]["bound_distance"], ev.distance(who, sc.name), ev.distance(name, sc.name)
        m = next(r["metrics"] for r in ev.results if r["policy"] == name and r["scenario"] == sc.name)
        share = (d_best - d) / (d_best - b) if d_best - b > 1e-9 else 0.0
        print(f"{sc.name:24s} {b:8.2f} {d_best:13.2f} ({who:7s}) {d:8.2f} {share:+7.2f} {m['longest_lock']:6.2f}")
    ratios = [r["metrics"]["distance_ratio"] for r in ev.results if r["policy"] == name]
    locks = [r["metrics"]["longest_lock"] for r in ev.results if r["policy"] == name]
    print(f"{name}: mean stop/bound {np.mean(ratios):.4f}, worst {np.max(ratios):.3f}, longest lock {max(locks):.2f} s, "
          f"gap share (mean) {road_eval.gap_share(ev)[name]:+.3f}, of sums {road_eval.gap_share_total(ev)[name]:+.3f}")
    optimum = {sc.name: ev.bounds[sc.name]["optimum_distance"] for sc in ev.scenarios}
    print(f"\nfull current against open-loop schedules (noise-free):\n{'scenario':24s} {'slip/peak':>9s} "
          f"{'shortest - full m':>17s} {'shorter':>7s} {'of':>5s}  optimum")
    for name, ratio, dmin, shorter, n in schedule_search(ev.preset, a.seed):
        print(f"{name:24s} {ratio:9.3f} {dmin:+17.4f} {shorter:7d} {n:5d}  "
              f"{'full current' if optimum[name] is not None else '—'}")
    print(f"gap share ceiling {road_eval.gap_share_ceiling(ev):.3f} (no controller above it)\n")
    forced = {}
    for sc in ev.scenarios:
        if sc.changes:
            forced[sc.name], told = release_lock(ev.preset, sc, 1, a.seed), release_lock(ev.preset, sc, 0, a.seed)
            print(f"{sc.name}: lock-up after the change, slip-pi released at the first period that shows it "
                  f"{forced[sc.name]:.2f} s (released at the crossing: {told:.2f} s)")
    print_holds(ev, a.seed)
    for sc in ev.scenarios:
        if sc.changes and sc.surfaces == ("dry-asphalt", "ice"):
            if forced[sc.name] <= 0.1:  # the rig: its brake cannot lock dry asphalt, so nothing to trade
                print(f"\n{sc.name}: slip-pi's blind release locks for {forced[sc.name]:.2f} s, within 0.1 s: "
                      "no soft start to price")
            else:
                print_soft_starts(ev, sc, a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
