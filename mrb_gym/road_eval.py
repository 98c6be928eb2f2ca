"""Road evaluation: roll policies over the road suite (one batch per policy), metrics, bounds, plots.

``evaluate.py --suite road`` calls :func:`main`; the library entry points are :func:`run_suite`,
:func:`road_metrics`, :func:`gap_share` and :func:`full_current_optimum` (with :func:`gap_share_ceiling`).
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from . import road_bound
from .envs.core import check_action
from .envs.road import RoadReward, RoadSim
from .metrics import COIL_RESISTANCE
from .plant.road import SURFACES, surface
from .road_presets import RoadPreset, RoadScenario, get_road_preset, road_stops, road_suite

#: The classical baselines whose best sets the gap a policy is measured against.
CLASSICAL = ("no-abs", "abs-rule", "slip-pi", "abs-pid")
DEFAULT_POLICIES = ("no-abs", "abs-rule", "slip-pi", "abs-pid", "pretrained")
UNITS = {"v0": "m/s", "stop_distance": "m", "stop_time": "s", "bound_distance": "m", "ideal_distance": "m",
         "distance_ratio": "-", "lock_time": "s", "longest_lock": "s", "mean_slip": "-", "peak_slip": "-",
         "energy": "J", "brake_work": "J", "stopped": "-"}


@dataclass
class RoadTrace:
    """One stop sampled each control period (true signals, SI)."""

    scenario: str
    t: NDArray  # s
    v: NDArray  # m/s, vehicle speed
    wheel: NDArray  # m/s, wheel circumferential speed ω r
    slip: NDArray  # -, kinematic slip
    tyre_slip: NDArray  # -, relaxed slip the tyre force follows
    mu: NDArray  # -, friction coefficient used
    x: NDArray  # m
    current: NDArray  # A
    command: NDArray  # A
    surface: list[str]  # surface under the tyre at each sample
    stop_distance: float  # m (NaN: not stopped within the time limit)
    stop_time: float  # s
    brake_work: float  # J


def run_batch(policy, scenarios: Sequence[RoadScenario], preset: "str | RoadPreset" = "vehicle", seed: int = 0,
              noise: bool = True, max_steps: int | None = None) -> list[RoadTrace]:
    """Run ``policy`` on every scenario at once (one batched RoadSim row each) until all stop, or for
    ``max_steps`` periods (None: the env's time limit, 60 s)."""
    p = get_road_preset(preset)
    n = len(scenarios)
    sim = RoadSim(n, preset=p, surface=list(scenarios), noise=noise, reward=RoadReward())
    if max_steps is None:
        max_steps = sim.horizon
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    policy.reset()
    start = np.ones(n, dtype=bool)
    cols: dict[str, list] = {k: [] for k in ("t", "v", "wheel", "slip", "tyre_slip", "mu", "x", "current", "command")}
    surf: list[list[str]] = [[] for _ in range(n)]
    done = np.zeros(n, dtype=bool)
    stop_d, stop_t = np.full(n, np.nan), np.full(n, np.nan)
    work = np.zeros(n)
    r = np.asarray(p.vehicle.wheel_radius, dtype=float)
    length = np.zeros(n, dtype=int)
    for k in range(max_steps):
        obs = sim.observe()
        a, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start[:] = False
        v_prev = np.asarray(sim.state.v, dtype=float).copy()
        _, term = sim.step(check_action(a, (n, 1))[:, 0], rng)
        info = sim.info()
        cols["t"].append(info["time"].copy())
        cols["v"].append(np.asarray(info["vehicle_speed"], float).copy())
        cols["wheel"].append(np.asarray(info["wheel_speed"], float) * r)
        for key, src in (("slip", "slip"), ("tyre_slip", "tyre_slip"), ("mu", "mu"), ("x", "distance"),
                         ("current", "current"), ("command", "command")):
            cols[key].append(np.asarray(info[src], float).copy())
        for j in np.flatnonzero(~done):
            sc = scenarios[j]
            surf[j].append(sc.surfaces[int(sim.seg_idx[j])])
        new = term & ~done
        if new.any():
            v1 = np.asarray(sim.state.v, dtype=float)
            frac = np.clip((v_prev - p.v_stop) / np.maximum(v_prev - v1, 1e-12), 0.0, 1.0)
            stop_d[new] = sim.stop_distance[new]
            stop_t[new] = (k + frac[new]) * p.dt
            work[new] = np.asarray(sim.state.w_brake, float)[new]
            length[new] = k + 1
            done |= new
        if done.all():
            break
    length[~done] = len(cols["t"])
    arr = {key: np.array(v) for key, v in cols.items()}
    return [RoadTrace(sc.name, *(arr[c][:length[j], j] for c in ("t", "v", "wheel", "slip", "tyre_slip", "mu",
                                                               "x", "current", "command")),
                      surf[j], float(stop_d[j]), float(stop_t[j]), float(work[j]))
            for j, sc in enumerate(scenarios)]


def longest_lock(tr: RoadTrace, dt: float, lock_ratio: float = 0.05) -> float:
    """s, the longest run of samples with ω r < ``lock_ratio`` v (the trace ends at the stop, so the
    vehicle moves in every sample)."""
    best = run = 0
    for lk in tr.wheel < lock_ratio * tr.v:
        run = run + 1 if lk else 0
        best = max(best, run)
    return best * dt


def road_metrics(tr: RoadTrace, bound: road_bound.StopBound, ideal: road_bound.StopBound, v0: float,
                 dt: float, lock_ratio: float = 0.05) -> dict[str, float | None]:
    """Per-stop metrics (units in ``UNITS``); lock-up: ω r < 5 % of v while the vehicle moves."""
    locked = tr.wheel < lock_ratio * tr.v
    stopped = math.isfinite(tr.stop_distance)
    d = tr.stop_distance if stopped else float(tr.x[-1])

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {"v0": v0, "stop_distance": num(d), "stop_time": num(tr.stop_time), "bound_distance": bound.distance,
            "ideal_distance": ideal.distance, "distance_ratio": num(d / bound.distance),
            "lock_time": float(np.sum(locked) * dt), "longest_lock": float(longest_lock(tr, dt, lock_ratio)),
            "mean_slip": float(np.mean(tr.slip)), "peak_slip": float(np.max(tr.slip)),
            "energy": float(COIL_RESISTANCE * np.sum(tr.current ** 2) * dt), "brake_work": tr.brake_work,
            "stopped": float(stopped)}


@dataclass
class RoadEvaluation:
    preset: str
    scenarios: list[RoadScenario]
    policies: list[str]
    results: list[dict] = field(default_factory=list)  # {"policy", "scenario", "metrics"}
    traces: dict[tuple[str, str], RoadTrace] = field(default_factory=dict)
    bounds: dict[str, dict] = field(default_factory=dict)

    def distance(self, policy: str, scenario: str) -> float:
        for r in self.results:
            if r["policy"] == policy and r["scenario"] == scenario:
                return r["metrics"]["stop_distance"]
        raise KeyError((policy, scenario))

    def to_json(self) -> dict:
        return {"preset": self.preset, "suite": "road", "units": UNITS, "results": self.results,
                "bounds": [{"scenario": k, **v} for k, v in self.bounds.items()], "gap_share": gap_share(self),
                "gap_share_total": gap_share_total(self), "gap_share_ceiling": gap_share_ceiling(self)}


def full_current_optimum(scenarios: Sequence[RoadScenario], preset: "str | RoadPreset" = "vehicle"
                         ) -> dict[str, float | None]:
    """Per stop: the shortest stop any controller can make (m) where that is full current from the first
    period; None on the other stops.

    Full current is the optimum where, at full current, the tyre's slip never passes the peak λ* of the
    surface under it (λ* = 1 on ice, whose μ never falls): μ(λ) rises up to λ*, so there more brake
    torque at any time means more tyre force, and no lower current, at any time, stops shorter.  For
    the model without the tyre's relaxation and the brake's thermal derating that is a comparison
    theorem (below the peak the wheel–vehicle pair is a cooperative system: dv/dt rises with ω, dω/dt
    with v; the lags pass more current on as more torque); with both it is checked numerically (``benchmarks/road_oracle.py``: no windowed or
    random current schedule stops shorter; ``tests/test_road.py``).  One noise-free full-current batch
    (it is open loop: the sensors do not matter)."""
    from .policy import make_policy

    p = get_road_preset(preset)
    _, full = make_policy("no-abs", p, dt=p.dt)
    out: dict[str, float | None] = {}
    for sc, tr in zip(scenarios, run_batch(full, scenarios, p, noise=False)):
        peak = np.array([surface(s).peak()[0] for s in tr.surface])
        below = bool(np.all(tr.tyre_slip <= peak * (1.0 + 1e-9)))
        out[sc.name] = tr.stop_distance if below and math.isfinite(tr.stop_distance) else None
    return out


def gap_share_ceiling(ev: RoadEvaluation, classical: Sequence[str] = CLASSICAL) -> float | None:
    """The highest mean gap share (``gap_share``) any controller can reach on ``ev``'s suite: on a stop
    whose optimum is full current (``full_current_optimum``; ``no-abs`` among the classical baselines
    makes it 0 there) the optimum's share, at most 1 (the bound) on the others.  None without classical
    baselines."""
    cl = [c for c in classical if c in ev.policies]
    if not cl:
        return None
    shares = []
    for sc in ev.scenarios:
        best, opt = min(ev.distance(c, sc.name) for c in cl), ev.bounds[sc.name]["optimum_distance"]
        gap = best - ev.bounds[sc.name]["bound_distance"]
        shares.append(1.0 if opt is None else ((best - opt) / gap if gap > 1e-9 else 0.0))
    return float(np.mean(shares))


def gap_share(ev: RoadEvaluation, classical: Sequence[str] = CLASSICAL) -> dict[str, float | None]:
    """Per policy: mean over the suite of (d_classical_best − d_policy)/(d_classical_best − d_bound),
    with d_classical_best the shortest stop of the classical baselines evaluated (None without them)."""
    cl = [c for c in classical if c in ev.policies]
    if not cl:
        return {}
    out: dict[str, float | None] = {}
    for pol in ev.policies:
        shares = []
        for sc in ev.scenarios:
            best = min(ev.distance(c, sc.name) for c in cl)
            gap = best - ev.bounds[sc.name]["bound_distance"]
            shares.append((best - ev.distance(pol, sc.name)) / gap if gap > 1e-9 else 0.0)
        out[pol] = float(np.mean(shares))
    return out


def gap_share_total(ev: RoadEvaluation, classical: Sequence[str] = CLASSICAL) -> dict[str, float | None]:
    """Per policy: (Σ d_classical_best − Σ d_policy)/(Σ d_classical_best − Σ d_bound) over the suite.

    The distance-weighted reading of ``gap_share``: on ice the best classical stop is within
    centimetres of the bound, so one scenario's ratio there can swing the mean by whole units."""
    cl = [c for c in classical if c in ev.policies]
    if not cl:
        return {}
    best = sum(min(ev.distance(c, sc.name) for c in cl) for sc in ev.scenarios)
    bound = sum(ev.bounds[sc.name]["bound_distance"] for sc in ev.scenarios)
    return {pol: float((best - sum(ev.distance(pol, sc.name) for sc in ev.scenarios)) / (best - bound))
            for pol in ev.policies}


def run_suite(policy_specs: Sequence[str] | None = None, preset: str = "vehicle", seed: int = 0,
              scenarios: Sequence[RoadScenario] | None = None, progress: bool = False) -> RoadEvaluation:
    """Every policy over ``scenarios`` (default: ``road_suite(preset)``) with bounds and metrics."""
    from .policy import make_policy

    p = get_road_preset(preset)
    scs = list(scenarios) if scenarios is not None else road_suite(p)
    pols: dict[str, Any] = {}
    for spec in (policy_specs or DEFAULT_POLICIES):
        try:
            label, pol = make_policy(spec, p, dt=p.dt)
        except ValueError as e:
            if policy_specs:
                raise
            print(f"evaluate.py: skipping {spec}: {e}", file=sys.stderr)  # a default, not one asked for
            continue
        pols.setdefault(label, pol)
    ev = RoadEvaluation(p.name, scs, list(pols))
    optimum = full_current_optimum(scs, p)
    for sc in scs:
        b, i = road_bound.brake_bound(sc, p), road_bound.ideal_stop(sc, p)
        ev.bounds[sc.name] = {"bound_distance": b.distance, "ideal_distance": i.distance, "ideal_time": i.time,
                              "optimum_distance": optimum[sc.name], "_b": b, "_i": i}
    for label, pol in pols.items():
        if progress:
            print(f"road: {label} ...", file=sys.stderr)
        for sc, tr in zip(scs, run_batch(pol, scs, p, seed=seed)):
            ev.traces[(label, sc.name)] = tr
            bd = ev.bounds[sc.name]
            ev.results.append({"policy": label, "scenario": sc.name,
                               "metrics": road_metrics(tr, bd["_b"], bd["_i"], sc.v0, p.dt)})
    for bd in ev.bounds.values():
        bd.pop("_b"), bd.pop("_i")
    return ev


def format_tables(ev: RoadEvaluation) -> str:
    """Per-scenario metrics, then each policy's mean ratio to the bound and its gap share."""
    cols = ("stop_distance", "stop_time", "bound_distance", "distance_ratio", "lock_time", "longest_lock",
            "mean_slip", "peak_slip", "energy")
    short = ("d_stop", "t_stop", "d_bound", "d/bound", "t_lock", "lock_max", "slip_avg", "slip_max", "E_coil")
    head = f"{'scenario':28s} {'policy':12s} " + " ".join(f"{s:>9s}" for s in short)
    units = f"{'':28s} {'':12s} " + " ".join(f"{UNITS[c]:>9s}" for c in cols)
    out = [f"Road suite, preset {ev.preset!r}: bound = ideal stop at peak friction with rolling and aero "
           "resistance plus the least the actuator's dead time, lags and torque capacity cost", head, units]
    for r in ev.results:
        m = r["metrics"]
        out.append(f"{r['scenario'][:28]:28s} {r['policy'][:12]:12s} " + " ".join(
            f"{'—':>9s}" if m[c] is None else f"{m[c]:9.3f}" for c in cols))
    share, total = gap_share(ev), gap_share_total(ev)
    out += ["", f"{'policy':12s} {'mean d/bound':>12s} {'worst d/bound':>13s} {'max lock s':>10s} "
                f"{'gap share':>9s} {'of sums':>8s}   (gap share: mean over the suite of "
                "(d_best_classical − d)/(d_best_classical − d_bound); of sums: the same ratio of summed distances)"]
    for pol in ev.policies:
        rows = [r["metrics"] for r in ev.results if r["policy"] == pol]
        ratios = [m["distance_ratio"] for m in rows if m["distance_ratio"] is not None]
        s = share.get(pol)
        out.append(f"{pol[:12]:12s} {np.mean(ratios):12.4f} {np.max(ratios):13.4f} "
                   f"{max(m['longest_lock'] for m in rows):10.2f} {'—' if s is None else format(s, '9.3f'):>9s} "
                   f"{'—' if total.get(pol) is None else format(total[pol], '8.3f'):>8s}")
    ceiling = gap_share_ceiling(ev)
    if ceiling is not None:
        n_opt = sum(ev.bounds[sc.name]["optimum_distance"] is not None for sc in ev.scenarios)
        out.append(f"gap share ceiling {ceiling:.3f}: on {n_opt} of {len(ev.scenarios)} stops full current is the "
                   "optimum (the tyre never passes its peak slip), so no controller stops shorter than no-abs there")
    return "\n".join(out)


def write_plots(ev: RoadEvaluation, directory: Path) -> list[Path]:
    """One PNG per scenario: speeds against time, slip against time, the trajectory on μ(λ)."""
    from .plotting import _plt

    plt = _plt()
    directory.mkdir(parents=True, exist_ok=True)
    files = []
    lam = np.linspace(0.0, 1.0, 400)
    for sc in ev.scenarios:
        fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(15, 4.2), dpi=90)
        for k, pol in enumerate(ev.policies):
            tr = ev.traces[(pol, sc.name)]
            c = f"C{k}"
            a0.plot(tr.t, tr.v, color=c, lw=1.3, label=f"{pol}: v")
            a0.plot(tr.t, tr.wheel, color=c, lw=0.8, ls="--")
            a1.plot(tr.t, tr.slip, color=c, lw=0.9, label=pol)
            a2.plot(tr.tyre_slip, tr.mu, ".", color=c, ms=1.5, label=pol)
        for name in dict.fromkeys(sc.surfaces):
            a2.plot(lam, SURFACES[name].mu(lam), "k-", lw=1.0, alpha=0.6)
            a2.annotate(name, (0.7, float(SURFACES[name].mu(0.7))), fontsize=7)
        a0.set(xlabel="time [s]", ylabel="speed [m/s]  (solid: vehicle v, dashed: wheel ω r)",
               title=f"{sc.name} (preset {ev.preset}); bound {ev.bounds[sc.name]['bound_distance']:.2f} m")
        a0.legend(fontsize=7)
        a1.set(xlabel="time [s]", ylabel="slip λ [-]", ylim=(-0.05, 1.05))
        a2.set(xlabel="tyre slip λ_t [-]", ylabel="friction μ [-]", xlim=(0, 1), title="trajectory on μ(λ)")
        a2.legend(fontsize=7, markerscale=6)
        fig.tight_layout()
        f = directory / f"road-{ev.preset}-{sc.name.replace('>', '_to_')}.png"
        fig.savefig(f)
        plt.close(fig)
        files.append(f)
    return files


def main(policies: Sequence[str] | None, preset: str, seed: int, json_path: str | None, plots: str | None,
         suite: str = "road") -> int:
    """``evaluate.py --suite road`` (or ``--suite`` road-stop names, ``road_presets.road_stops``): tables on
    stdout, optional JSON and plots; errors are one line, exit 2."""
    try:
        ev = run_suite(policies, preset, seed, scenarios=road_stops(suite, preset), progress=True)
        print(format_tables(ev))
        if json_path:
            Path(json_path).write_text(json.dumps(ev.to_json(), indent=2, allow_nan=False) + "\n")
            print(f"wrote {json_path}")
        if plots:
            files = write_plots(ev, Path(plots))
            print(f"wrote {len(files)} plot(s) to {plots}/")
    except (ValueError, OSError) as e:
        print(f"evaluate.py: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    return 0
