"""The least-squares fit of a replayed log, its 95 % intervals and the refusal of what a log leaves open."""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..plant.params import PlantParams
from .quantities import BY_NAME, PARAMS, STAGES, values_of, with_values
from .replay import OUTPUTS, PLANT_DT, UNITS, Replay, RigLog, build_replay, simulate

Z95 = 1.959964  # two-sided 95 % normal quantile
#: Default refusal threshold on a positive parameter's 95 % CI half-width, relative: a log that
#: leaves a parameter ±10 % open does not identify it to the few per cent a twin needs (every
#: identifiable parameter of a 60 s excitation log comes out within ±3 %; docs/results.md).
MAX_REL_CI = 0.10


def noise_levels(base: PlantParams, rep: Replay) -> dict[str, float]:
    """Per-output weights: each sensor's noise std (with the speed quantization), floored."""
    s = base.sensors
    return {"speed": max(math.sqrt(s.speed_noise ** 2 + s.speed_quant ** 2 / 12.0), 1e-3),
            "torque": max(s.torque_noise, 1e-3), "current": max(s.current_noise, 1e-4)}


# --------------------------------------------------------------------------------------------
# the fit
# --------------------------------------------------------------------------------------------
@dataclass
class Estimate:
    name: str
    value: float
    ci_low: float
    ci_high: float
    unit: str

    @property
    def rel_halfwidth(self) -> float:
        return 0.5 * (self.ci_high - self.ci_low) / abs(self.value) if self.value else math.inf


@dataclass
class FitResult:
    params: PlantParams  # identified parameters (base + fitted)
    estimates: dict[str, Estimate]
    rms: dict[str, float]  # output -> RMS residual in its unit
    noise: dict[str, float]  # output -> weight (sensor noise std)
    replay: Replay
    sim: dict[str, NDArray]  # re-simulated outputs at the identified parameters
    nfev: int
    log: RigLog

    def meta(self, base_name: str) -> dict:
        return {"identified_by": "mrb_gym.identify", "source_log": str(Path(self.log.path).resolve()),
                "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "base": base_name, "log_duration_s": round(self.log.duration, 3),
                "ci95": {k: [e.ci_low, e.ci_high] for k, e in self.estimates.items()},
                "units": {k: e.unit for k, e in self.estimates.items()},
                "residual_rms": {f"{k} [{UNITS[k]}]": v for k, v in self.rms.items()},
                "kept_from_base": ["drive_torque_per_kg", "drive_slip_slope_per_kg", "bearing_viscous",
                                   "bearing_coulomb", "thermal", "geometry", "i_max", "sensor noise levels"],
                "note": "drive_torque/drive_slip_slope hold the fitted totals minus the base's per-kg parts "
                        "at load_mass; drive_speed is the log's operating point (scenarios recompute it)"}


def check_excitation(log: RigLog, min_duration: float = 10.0, min_current_range: float = 0.5,
                     min_speed_range: float = 20.0) -> None:
    """Refuse (ValueError) a log too short or too poorly excited for the fit."""
    if log.duration < min_duration:
        raise ValueError(f"{log.path}: log too short: {log.duration:.2f} s of control ticks; "
                         f"need at least {min_duration:g} s")
    cmd = log.command[log.sent]
    if cmd.size == 0 or np.ptp(cmd) < min_current_range:
        rng = float(np.ptp(cmd)) if cmd.size else 0.0
        raise ValueError(f"{log.path}: not excited: the coil-current command spans {rng:.3f} A "
                         f"(< {min_current_range:g} A); dead_time, tau_coil, tau_mag and the brake gain "
                         f"(tau_sat, k_field) cannot be identified")
    sp = log.speed[np.isfinite(log.speed)]
    span = float(np.percentile(sp, 99) - np.percentile(sp, 1)) if sp.size else 0.0
    if span < min_speed_range:
        raise ValueError(f"{log.path}: not excited: the speed spans {span:.2f} rad/s (< {min_speed_range:g}); "
                         f"inertia and the drive characteristic (drive_slip_slope_total) cannot be identified")


def fit(log: RigLog, base: PlantParams, *, dt: float = PLANT_DT, hold: Sequence[str] = (),
        staged: bool = True, max_rel_ci: float = MAX_REL_CI, max_nfev: int = 40,
        progress: Callable[[str], None] | None = None) -> FitResult:
    """Least-squares identification of ``log`` starting from ``base``.

    Parameters
    ----------
    log : RigLog
        A validated log (``read_log``).
    base : PlantParams
        Start point and the source of every parameter not fitted.
    dt : float
        Plant step of the rig, s.
    hold : sequence of str
        Parameters (names of ``PARAMS``) to keep at the base's value.
    staged : bool
        Run the three stages before the joint polish.
    max_rel_ci : float
        Refuse if a positive parameter's 95 % CI half-width exceeds this fraction of its value
        (linear parameters: their ``ci_abs``).  ``inf`` disables the check.
    max_nfev : int
        Function-evaluation budget of each least-squares call.

    Raises
    ------
    ValueError
        A log too short or too poorly excited, naming the parameter it cannot identify.
    """
    say = progress or (lambda s: None)
    unknown = sorted(set(hold) - set(BY_NAME))
    if unknown:
        raise ValueError(f"unknown parameter(s) to hold {unknown}; expected some of {sorted(BY_NAME)}")
    check_excitation(log)
    rep = build_replay(log, dt, base)
    sig = noise_levels(base, rep)
    vals = values_of(base)
    free = [p.name for p in PARAMS if p.name not in hold]
    nfev = 0

    def to_x(names, v):
        return np.array([math.log(max(v[k], 1e-12)) if BY_NAME[k].log else v[k] for k in names])

    def from_x(names, x, v):
        d = dict(v)
        for k, xi in zip(names, x):
            d[k] = math.exp(xi) if BY_NAME[k].log else float(xi)
        return d

    def residuals(out: dict, outputs) -> NDArray:
        return np.concatenate([((out[o] - rep.meas[o]) / sig[o]).reshape(out[o].shape[0], -1) for o in outputs], axis=1)

    def solve(names, outputs, v):
        nonlocal nfev
        names = [k for k in names if k in free]
        if not names:
            return v, None
        x0 = to_x(names, v)
        h = 1e-4
        cache: dict = {}

        def fun(x):
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = residuals(simulate(rep, base, [from_x(names, x, v)]), outputs)[0]
            return cache[key]

        def jac(x):
            # one batched roll-out: the point and a forward step in each coordinate
            pts = [x] + [x + h * np.eye(len(x))[i] for i in range(len(x))]
            r = residuals(simulate(rep, base, [from_x(names, xx, v) for xx in pts]), outputs)
            cache.clear()
            cache[x.tobytes()] = r[0]
            return ((r[1:] - r[0]) / h).T

        # log parameters within a factor 20 of the start (keeps a wild step from overflowing the roll-out)
        span = math.log(20.0)
        lb = np.array([x0[i] - span if BY_NAME[k].log else (0.0 if k == "torque_clearance" else -np.inf)
                       for i, k in enumerate(names)])
        ub = np.array([x0[i] + span if BY_NAME[k].log else np.inf for i, k in enumerate(names)])
        x0 = np.maximum(x0, lb + 1e-9)
        res = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                            max_nfev=max_nfev, xtol=1e-8, ftol=1e-10)
        nfev += res.nfev
        return from_x(names, res.x, v), res

    if staged:
        for names, outputs in STAGES:
            vals, res = solve(names, outputs, vals)
            if res is not None:
                say(f"stage {'/'.join(outputs)}: cost {res.cost:.4g} after {res.nfev} evaluations")
    vals, res = solve(free, OUTPUTS, vals)
    say(f"joint: cost {res.cost:.4g} after {res.nfev} evaluations")
    names = [k for k in free]
    # covariance from the Jacobian at the optimum: inv(JᵀJ) · residual variance (scaled residuals)
    J, r = res.jac, res.fun
    dof = max(len(r) - len(names), 1)
    s2 = float(r @ r) / dof
    cov = _covariance(J) * s2
    est = {}
    for i, k in enumerate(names):
        sd = math.sqrt(cov[i, i]) if math.isfinite(cov[i, i]) and cov[i, i] >= 0 else math.inf
        v = vals[k]
        if BY_NAME[k].log:
            lo, hi = v * math.exp(-Z95 * sd), v * math.exp(Z95 * sd) if sd < 700 else math.inf
        else:
            lo, hi = v - Z95 * sd, v + Z95 * sd
        est[k] = Estimate(k, v, lo, hi, BY_NAME[k].unit)
    sim = simulate(rep, base, [vals])
    rms = {o: float(np.sqrt(np.mean((sim[o][0] - rep.meas[o]) ** 2))) for o in OUTPUTS}
    result = FitResult(with_values(base, vals), est, rms, sig, rep, {o: sim[o][0] for o in OUTPUTS},
                       nfev, log)
    check_identified(result, max_rel_ci)
    return result


def unidentified(res: FitResult, max_rel_ci: float = MAX_REL_CI) -> dict[str, str]:
    """The estimates whose 95 % CI is too wide, each with why (empty if all are identified).

    A positive parameter fails when its CI half-width exceeds ``max_rel_ci`` of its value; a
    linear one (offset, clearance) when the half-width exceeds its ``Param.ci_abs``.
    """
    bad: dict[str, str] = {}
    if not math.isfinite(max_rel_ci):
        return bad
    for k, e in res.estimates.items():
        p = BY_NAME[k]
        if p.log and e.rel_halfwidth > max_rel_ci:
            bad[k] = f"{k} (95 % CI ±{100 * e.rel_halfwidth:.0f} % > ±{100 * max_rel_ci:.0f} %)"
        elif not p.log and not 0.5 * (e.ci_high - e.ci_low) <= p.ci_abs:
            bad[k] = f"{k} (95 % CI ±{0.5 * (e.ci_high - e.ci_low):.3g} {p.unit} > ±{p.ci_abs:g})"
    return bad


def check_identified(res: FitResult, max_rel_ci: float = MAX_REL_CI) -> None:
    """Refuse (ValueError naming the parameters) estimates whose 95 % CI is too wide (:func:`unidentified`)."""
    bad = unidentified(res, max_rel_ci)
    if bad:
        raise ValueError(f"{res.log.path}: too poorly excited to identify {', '.join(bad.values())}; record a "
                         f"longer or richer excitation (python -m hw_adapter run --policy excite) or "
                         f"--hold {','.join(bad)}")


def _covariance(J: NDArray) -> NDArray:
    """inv(JᵀJ) with infinite variance on directions the data do not determine."""
    d = np.linalg.norm(J, axis=0)
    P = J.shape[1]
    cov = np.full((P, P), np.inf)
    okc = d > 0
    if not np.any(okc):
        return cov
    Jn = J[:, okc] / d[okc]
    w, V = np.linalg.eigh(Jn.T @ Jn)
    small = w < 1e-10 * max(w.max(), 1e-300)
    c = (V[:, ~small] / w[~small]) @ V[:, ~small].T
    sub = c / np.outer(d[okc], d[okc])
    undetermined = np.any(np.abs(V[:, small]) > 1e-3, axis=1) if np.any(small) else np.zeros(len(w), bool)
    sub[undetermined, :] = np.inf
    sub[:, undetermined] = np.inf
    cov[np.ix_(okc, okc)] = sub
    return cov
