"""The least-squares fit of a replayed log, its 95 % intervals and the refusal of what a log leaves open."""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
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
    estimates: dict[str, Estimate]  # 95 % intervals: HAC + what the held parameters leave open
    rms: dict[str, float]  # output -> RMS residual in its unit
    noise: dict[str, float]  # output -> weight (sensor noise std)
    replay: Replay
    sim: dict[str, NDArray]  # re-simulated outputs at the identified parameters
    nfev: int
    log: RigLog
    estimates_iid: dict[str, Estimate] = field(default_factory=dict)  # intervals if residuals were white
    estimates_hac: dict[str, Estimate] = field(default_factory=dict)  # HAC alone (held ones exact)
    hac_lags: int = 0  # samples of residual correlation the intervals allow for
    held: dict[str, str] = field(default_factory=dict)  # parameter -> why it was kept from the base

    def meta(self, base_name: str) -> dict:
        return {"identified_by": "mrb_gym.identify", "source_log": str(Path(self.log.path).resolve()),
                "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "base": base_name, "log_duration_s": round(self.log.duration, 3),
                "held": dict(self.held), "ci_method": f"HAC (Newey-West, Bartlett kernel, {self.hac_lags} lags) + held parameters "
                              f"considered at ±{100 * HELD_REL_CI:g} % (95 %) + command timing",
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


#: Relative 95 % half-width assumed for every parameter the fit keeps from the base (held or not
#: separable from one log): its error moves the fitted ones, and the intervals carry that
#: ("consider" covariance).  The bearings and a held viscosity are rarely known better than this.
HELD_REL_CI = 0.5
#: Absolute 95 % half-width assumed for held linear parameters (load-cell offset, clearance), N·m.
HELD_ABS_CI = 0.1
#: PlantParams fields no log separates from the drive (always kept from the base), considered too.
CONSIDER = ("bearing_viscous", "bearing_coulomb")
_H = 1e-4  # step of the forward differences in the fit's coordinates


def _to_x(names: Sequence[str], v: dict) -> NDArray:
    """The fit's coordinates: log of positive parameters, the value of linear ones."""
    return np.array([math.log(max(v[k], 1e-12)) if BY_NAME[k].log else v[k] for k in names])


def _from_x(names: Sequence[str], x: NDArray, v: dict) -> dict:
    d = dict(v)
    for k, xi in zip(names, x):
        d[k] = math.exp(xi) if BY_NAME[k].log else float(xi)
    return d


def _scaled(rep: Replay, sig: dict, out: dict, outputs: Sequence[str]) -> NDArray:
    """Residuals (simulated − measured) / noise, shape (batch, outputs · samples), output-major."""
    return np.concatenate([((out[o] - rep.meas[o]) / sig[o]).reshape(out[o].shape[0], -1) for o in outputs], axis=1)


def _solve(rep: Replay, base: PlantParams, sig: dict, names: Sequence[str], outputs: Sequence[str], v: dict,
           max_nfev: int):
    """Least squares over ``names`` on ``outputs`` from ``v``: (values, scipy result or None)."""
    if not names:
        return v, None
    x0 = _to_x(names, v)
    cache: dict = {}

    def fun(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _scaled(rep, sig, simulate(rep, base, [_from_x(names, x, v)]), outputs)[0]
        return cache[key]

    def jac(x):
        # one batched roll-out: the point and a forward step in each coordinate
        pts = [x] + [x + _H * np.eye(len(x))[i] for i in range(len(x))]
        r = _scaled(rep, sig, simulate(rep, base, [_from_x(names, xx, v) for xx in pts]), outputs)
        cache.clear()
        cache[x.tobytes()] = r[0]
        return ((r[1:] - r[0]) / _H).T

    # log parameters within a factor 20 of the start (keeps a wild step from overflowing the roll-out)
    span = math.log(20.0)
    lb = np.array([x0[i] - span if BY_NAME[k].log else (0.0 if k == "torque_clearance" else -np.inf)
                   for i, k in enumerate(names)])
    ub = np.array([x0[i] + span if BY_NAME[k].log else np.inf for i, k in enumerate(names)])
    x0 = np.maximum(x0, lb + 1e-9)
    res = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                        max_nfev=max_nfev, xtol=1e-8, ftol=1e-10)
    return _from_x(names, res.x, v), res


def consider_covariance(rep: Replay, base: PlantParams, sig: dict, vals: dict, names: Sequence[str],
                        J: NDArray, held: Sequence[str]) -> NDArray:
    """Covariance the held parameters add to the fitted ones (Schmidt's "consider" parameters).

    A held parameter c off by δc moves the optimum by ``S_c δc`` with ``S_c = −(JᵀJ)⁺ Jᵀ ∂r/∂c``;
    with δc of standard deviation σ_c (``HELD_REL_CI`` in log space, ``HELD_ABS_CI`` for linear
    ones, as 95 % half-widths) the estimates gain ``Σ_c σ_c² S_c S_cᵀ``.

    Parameters
    ----------
    rep, base, sig, vals
        The replay, base parameters, noise weights and values at the optimum.
    names : sequence of str
        Fitted parameters (the columns of ``J``).
    J : ndarray, shape (m, len(names))
        Jacobian of the scaled residuals at the optimum.
    held : sequence of str
        Names in ``PARAMS`` or ``CONSIDER``.
    """
    n_p = len(names)
    out = np.zeros((n_p, n_p))
    if not held:
        return out
    r0 = _scaled(rep, sig, simulate(rep, base, [vals]), OUTPUTS)[0]
    pinv = np.linalg.pinv(J)
    for c in held:
        if c in BY_NAME:
            log = BY_NAME[c].log
            v = dict(vals)
            v[c] = vals[c] * math.exp(_H) if log else vals[c] + _H
            r1 = _scaled(rep, sig, simulate(rep, base, [v]), OUTPUTS)[0]
        else:
            log = True
            x = float(getattr(base, c))
            if x == 0.0:
                continue
            r1 = _scaled(rep, sig, simulate(rep, base.replace(**{c: x * math.exp(_H)}), [vals]), OUTPUTS)[0]
        s = -pinv @ ((r1 - r0) / _H)
        sd = (math.log(1.0 + HELD_REL_CI) if log else HELD_ABS_CI) / Z95
        out += sd ** 2 * np.outer(s, s)
    return out


def timing_covariance(log: RigLog, base: PlantParams, dt: float, sig: dict, vals: dict, J: NDArray,
                      rep: Replay) -> NDArray:
    """Covariance from when the rig took each command, which the log bounds but does not fix.

    A write reached the rig between its start and its acknowledgement (``Replay.write_halfwidth``
    either side of the middle the replay uses).  Where that window straddles a plant step's
    start, the command's first step is unknown, and the dead time and lags absorb the
    difference.  The window's offset is a consider parameter, uniform over ±half-width: a secant
    of the residuals between the replays with every write moved to either edge,
    ``S = −(JᵀJ)⁺ Jᵀ Δr / (2h)``, enters as ``(h²/3) S Sᵀ``.
    """
    h = rep.write_halfwidth
    if not rep.timed or h <= 0.0:
        return np.zeros((J.shape[1], J.shape[1]))
    r = [_scaled(rp, sig, simulate(rp, base, [vals]), OUTPUTS)[0]
         for rp in (build_replay(log, dt, base, write_shift=sh) for sh in (h, -h))]
    if r[0].shape != r[1].shape:
        return np.zeros((J.shape[1], J.shape[1]))
    s = -np.linalg.pinv(J) @ ((r[0] - r[1]) / (2.0 * h))
    return (h * h / 3.0) * np.outer(s, s)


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

    def solve(names, outputs, v):
        nonlocal nfev
        v, res = _solve(rep, base, sig, [k for k in names if k in free], outputs, v, max_nfev)
        nfev += res.nfev if res is not None else 0
        return v, res

    if staged:
        for names, outputs in STAGES:
            vals, res = solve(names, outputs, vals)
            if res is not None:
                say(f"stage {'/'.join(outputs)}: cost {res.cost:.4g} after {res.nfev} evaluations")
    vals, res = solve(free, OUTPUTS, vals)
    say(f"joint: cost {res.cost:.4g} after {res.nfev} evaluations")
    names = [k for k in free]
    J, r = res.jac, res.fun
    dof = max(len(r) - len(names), 1)
    cov_iid = _covariance(J) * float(r @ r) / dof  # inv(JᵀJ) · residual variance: white residuals only
    cov_hac, lags = hac_covariance(J, r, len(OUTPUTS))
    held = [k for k in BY_NAME if k not in free] + list(CONSIDER)
    cov = cov_hac + consider_covariance(rep, base, sig, vals, names, J, held)
    cov += timing_covariance(log, base, dt, sig, vals, J, rep)
    est = _estimates(names, vals, cov)
    est_iid, est_hac = _estimates(names, vals, cov_iid), _estimates(names, vals, cov_hac)
    sim = simulate(rep, base, [vals])
    rms = {o: float(np.sqrt(np.mean((sim[o][0] - rep.meas[o]) ** 2))) for o in OUTPUTS}
    result = FitResult(with_values(base, vals), est, rms, sig, rep, {o: sim[o][0] for o in OUTPUTS},
                       nfev, log, est_iid, est_hac, lags, {k: "--hold" for k in hold})
    check_identified(result, max_rel_ci)
    return result


def _estimates(names: Sequence[str], vals: dict, cov: NDArray) -> dict[str, Estimate]:
    """95 % intervals from a covariance in the fit's coordinates (log for positive parameters)."""
    est = {}
    for i, k in enumerate(names):
        sd = math.sqrt(cov[i, i]) if math.isfinite(cov[i, i]) and cov[i, i] >= 0 else math.inf
        v = vals[k]
        if BY_NAME[k].log:
            lo, hi = v * math.exp(-Z95 * sd), (v * math.exp(Z95 * sd) if sd < 700 else math.inf)
        else:
            lo, hi = v - Z95 * sd, v + Z95 * sd
        est[k] = Estimate(k, v, lo, hi, BY_NAME[k].unit)
    return est


def hac_lags(scores: NDArray) -> int:
    """Bartlett bandwidth, samples: twice the longest lag at which a score's autocorrelation
    stays above 0.1 (at least Newey and West's 4 (n/100)^(2/9); at most n/4)."""
    n = len(scores)
    g = scores - scores.mean(axis=0)
    f = np.fft.rfft(g, 2 * n, axis=0)
    ac = np.fft.irfft(f * np.conj(f), axis=0)[:n]
    ac = ac / np.where(ac[0] > 0, ac[0], 1.0)
    below = np.abs(ac) < 0.1
    first = np.where(below.any(axis=0), below.argmax(axis=0), n)  # first lag under 0.1, per score
    rule = int(4 * (n / 100.0) ** (2.0 / 9.0))
    return int(min(max(2 * int(first.max()), rule), n // 4))


def hac_covariance(J: NDArray, r: NDArray, n_outputs: int, lags: int | None = None) -> tuple[NDArray, int]:
    """Sandwich covariance of least-squares estimates with correlated residuals (Newey and West 1987).

    The residuals of a replay are not white: the speed quantization, the dead-time grid and any
    model error leave runs of same-signed residuals, and ``inv(JᵀJ)·s²`` then understates the
    variance (intervals that miss the truth).  Here ``B⁻¹ S B⁻¹`` with ``B = JᵀJ`` and ``S`` the
    Bartlett-weighted sum of the score autocovariances, the score of sample t being
    ``g_t = Σ_outputs J_{o,t}ᵀ r_{o,t}``.

    Parameters
    ----------
    J : ndarray, shape (n_outputs · n, P)
        Jacobian of the scaled residuals, rows output-major (all samples of one output, then the next).
    r : ndarray, shape (n_outputs · n,)
        Scaled residuals at the optimum, same order.
    n_outputs : int
        Outputs stacked in ``r``.
    lags : int, optional
        Bartlett bandwidth in samples; default ``hac_lags`` of the scores.

    Returns
    -------
    (ndarray, int)
        The (P, P) covariance (infinite on directions the data do not determine) and the lags used.
    """
    b_inv = _covariance(J)
    m, n_p = J.shape
    g = (J * r[:, None]).reshape(n_outputs, m // n_outputs, n_p).sum(axis=0)
    L = hac_lags(g) if lags is None else int(lags)
    S = g.T @ g
    for lag in range(1, L + 1):
        G = g[lag:].T @ g[:-lag]
        S += (1.0 - lag / (L + 1.0)) * (G + G.T)
    ok = np.isfinite(np.diag(b_inv))
    cov = np.full((n_p, n_p), np.inf)
    sub = b_inv[np.ix_(ok, ok)]
    cov[np.ix_(ok, ok)] = sub @ S[np.ix_(ok, ok)] @ sub
    return cov, L


def fit_holding(log: RigLog, base: PlantParams, *, hold: Sequence[str] = (), max_rel_ci: float = MAX_REL_CI,
                say: Callable[[str], None] | None = None, auto_hold: bool = True, **kw) -> FitResult:
    """``fit``, then, if the log leaves ``holdable`` parameters open (``unidentified``) and
    ``auto_hold``, the fit again with those kept at the base's value, each announced in one line
    through ``say``.  ``kw`` go to ``fit``.

    Raises ValueError (``check_identified``) if a parameter is left open that is not holdable
    (or any, without ``auto_hold``).
    """
    say = say or (lambda s: None)
    hold = list(hold)
    res = fit(log, base, hold=hold, max_rel_ci=math.inf, **kw)
    auto: dict[str, str] = {}
    for _ in range(3 if auto_hold else 0):  # holding one can, rarely, leave a correlated one open
        bad = unidentified(res, max_rel_ci)
        soft = {k: why for k, why in bad.items() if BY_NAME[k].holdable}
        if not soft or len(soft) < len(bad):
            break
        for k, why in soft.items():
            v = values_of(base)[k]
            say(f"holding {k} at the base's {v:.4g} {BY_NAME[k].unit}: the log leaves it open {_reason(why)}")
        hold = hold + list(soft)
        auto.update({k: f"left open by the log {_reason(why)}" for k, why in soft.items()})
        res = fit(log, base, hold=hold, max_rel_ci=math.inf, **kw)
        res.held.update(auto)
    check_identified(res, max_rel_ci)
    return res


def _reason(why: str) -> str:
    """``"(95 % CI ...)"`` of an ``unidentified`` entry ``"name (95 % CI ...)"``."""
    return why.split(" ", 1)[1]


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
