"""Identify the plant's parameters from a rig log (sim-to-real).

``python -m mrb_gym.identify LOG --out params.json [--base rig] [--plot fit.png]``

The logged coil-current commands are replayed through the one plant step
(``mrb_gym.plant.dynamics.step``) on the rig's plant grid (the emulator's 2 ms), and the
simulated speed, load-cell torque and coil current are compared with the measured ones, each
residual divided by that sensor's noise level.  ``scipy.optimize.least_squares`` fits, in
log-space for the positive parameters, in stages (current chain from the measured current;
magnetic lag and brake gain from the torque; mechanics from the speed) and then jointly.

Timing: a log of ``python -m hw_adapter run`` carries the rig's sample counter (``seq``, one
count per plant step) and clock (``rig_time_us``), the loop's wake, read and write latencies.
The sample of each tick is placed on the plant step it was taken at, and each command on the
first plant step after its write; the loop's own latency is thus not part of the identified
dead time.  A log without those columns is replayed with samples at ``t`` and commands applied
one plant step after ``t``.

What one log cannot separate (kept from ``--base`` and said so in the output's ``_meta``):

* ``drive_torque_per_kg`` and ``drive_slip_slope_per_kg``: one log has one load; the totals
  ``drive_torque + drive_torque_per_kg·m`` and ``drive_slip_slope + drive_slip_slope_per_kg·m``
  are fitted and the per-kg parts kept from the base;
* ``bearing_viscous`` and ``bearing_coulomb``: the drive cannot be disengaged, so a bearing torque
  ``c ω + T_c`` is indistinguishable from a change of the drive line's slope and intercept
  (and of its no-load speed); the drive totals absorb any difference;
* thermal parameters, geometry, ``i_max``, speed-sensor resolution and noise levels.

``drive_speed`` (the motor set speed) is fitted as an operating-point nuisance: the scenarios
recompute it (``presets.for_scenario``).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from . import presets
from .plant import dynamics
from .plant.params import PlantParams, stack_params

#: Plant step of the rig emulator (``hw_adapter.emulator``), s.
PLANT_DT = 0.002
REQUIRED = ("t", "speed", "torque", "current", "command")
#: Optional timing columns of the adapter's log (used when present and finite).
TIMING = ("seq", "rig_time_us", "wake_late_ms", "read_ms", "latency_ms", "sent", "temperature")
MAX_DEAD_TIME = 0.4  # s, longest dead time the replay's delay line holds
OUTPUTS = ("speed", "torque", "current")
UNITS = {"speed": "rad/s", "torque": "N·m", "current": "A"}
Z95 = 1.959964  # two-sided 95 % normal quantile
#: Default refusal threshold on a positive parameter's 95 % CI half-width, relative: a log that
#: leaves a parameter ±10 % open does not identify it to the few per cent a twin needs (every
#: identifiable parameter of a 60 s excitation log comes out within ±3 %; README "Results").
MAX_REL_CI = 0.10


# --------------------------------------------------------------------------------------------
# the log
# --------------------------------------------------------------------------------------------
@dataclass
class RigLog:
    """Validated control ticks of a tick log (SI units, arrays of shape (n,))."""

    path: str
    t: NDArray  # s, loop time of each tick
    speed: NDArray  # rad/s, measured (NaN where the tick read nothing)
    torque: NDArray  # N·m, load-cell torque
    current: NDArray  # A, measured coil current
    command: NDArray  # A, command sent to the rig after the supervisor
    sent: NDArray  # bool, the command was written
    columns: dict = field(default_factory=dict)  # optional timing columns (NaN when absent)

    @property
    def duration(self) -> float:
        # s covered by the ticks: first to last plus one period
        return float(self.t[-1] - self.t[0] + np.median(np.diff(self.t))) if self.t.size > 1 else 0.0


def read_log(path: "str | Path") -> RigLog:
    """Read and validate a tick log of ``python -m hw_adapter run``.

    Raises
    ------
    ValueError
        Missing file or columns, a non-numeric cell, a non-increasing time, each naming the
        line (1 = header).
    """
    p = Path(path)
    try:
        f = open(p, newline="")
    except OSError as e:
        raise ValueError(f"{p}: cannot read the log ({e.strerror})") from None
    with f:
        rd = csv.reader(f)
        header = next(rd, None)
        if not header:
            raise ValueError(f"{p}: empty file (line 1: expected a CSV header)")
        header = [h.strip() for h in header]
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise ValueError(f"{p}: line 1: missing column(s) {missing} (a log of `python -m hw_adapter run`?)")
        idx = {c: header.index(c) for c in header}
        want = REQUIRED + tuple(c for c in TIMING if c in idx)
        ev = idx.get("event")
        rows: list[list[float]] = []
        t_prev = -math.inf
        for lineno, row in enumerate(rd, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise ValueError(f"{p}: line {lineno}: {len(row)} cells, the header has {len(header)}")
            if ev is not None and row[ev].strip() == "safe-stop":
                break  # the loop's final shutdown row, not a control tick
            vals = []
            for c in want:
                s = row[idx[c]].strip()
                if s == "":
                    if c in ("t", "command"):
                        raise ValueError(f"{p}: line {lineno}: column {c!r} is empty")
                    vals.append(math.nan)
                    continue
                try:
                    v = float(s)
                except ValueError:
                    raise ValueError(f"{p}: line {lineno}: column {c!r}: not a number: {s!r}") from None
                if math.isinf(v) or (math.isnan(v) and c in ("t", "command")):
                    raise ValueError(f"{p}: line {lineno}: column {c!r}: not a finite number: {s!r}")
                vals.append(v)
            if vals[0] <= t_prev:
                raise ValueError(f"{p}: line {lineno}: time t = {vals[0]:g} s does not increase "
                                 f"(previous {t_prev:g} s)")
            t_prev = vals[0]
            rows.append(vals)
    if not rows:
        raise ValueError(f"{p}: no control ticks after the header")
    a = np.asarray(rows, dtype=float)
    col = {c: a[:, k] for k, c in enumerate(want)}
    sent = col.pop("sent", np.ones(len(a))) != 0
    extra = {c: col.get(c, np.full(len(a), math.nan)) for c in TIMING if c != "sent"}
    return RigLog(str(p), col["t"], col["speed"], col["torque"], col["current"], col["command"], sent, extra)


# --------------------------------------------------------------------------------------------
# replay on the plant grid
# --------------------------------------------------------------------------------------------
@dataclass
class Replay:
    """The log mapped onto plant steps of ``dt`` s."""

    dt: float  # s, plant step
    u: NDArray  # A, command held over each plant step, shape (n_steps,)
    idx: NDArray  # int, plant step (1-based, after the start state) of each used sample
    t: NDArray  # s, loop time of each used sample
    meas: dict  # output name -> measured values at ``idx``
    omega0: float  # rad/s, initial speed
    theta0: float  # °C, initial temperature
    timed: bool  # True when the rig's sample counter and clock placed the samples


def _unwrap(x: NDArray, period: float) -> NDArray:
    d = np.diff(x)
    return x[0] + np.concatenate([[0.0], np.cumsum(d + period * (d < -period / 2))])


def build_replay(log: RigLog, dt: float = PLANT_DT, base: PlantParams | None = None) -> Replay:
    """Place samples and commands of ``log`` on a grid of plant steps of ``dt`` s."""
    c = log.columns
    ok = np.isfinite(log.speed) & np.isfinite(log.torque) & np.isfinite(log.current)
    if np.sum(ok) < 2:
        raise ValueError(f"{log.path}: fewer than two ticks with speed, torque and current readings")
    T = float(np.median(np.diff(log.t)))
    seq, tus = c["seq"], c["rig_time_us"]
    timed = bool(np.all(np.isfinite(seq[ok])) and np.all(np.isfinite(tus[ok])))
    k_ok = np.flatnonzero(ok)
    if timed:
        # the rig counts one sample per plant step: the counter is the step index
        j = _unwrap(seq[ok], 65536.0)
        s = _unwrap(tus[ok], 2.0 ** 32) * 1e-6  # s, rig clock of each sample
        wake = np.nan_to_num(c["wake_late_ms"][ok]) * 1e-3
        rd = np.nan_to_num(c["read_ms"][ok]) * 1e-3
        # rig clock at loop time 0: each read ended after its sample was published and
        # started before the next one was; the midpoint of the intersection of those bounds
        lo = np.max(s - log.t[ok] - wake - rd)
        hi = np.min(s + dt - log.t[ok] - wake)
        c0 = 0.5 * (lo + hi)
        j0 = j[0]
        js = (j - j0).astype(np.int64)
        lat = c["latency_ms"] * 1e-3
        lat = np.where(np.isfinite(lat), lat, np.nan_to_num(c["wake_late_ms"]) * 1e-3)
        w = c0 + log.t + lat  # rig clock of each write
        n_steps = int(js[-1])
        step_t = np.interp(np.arange(n_steps + 1), js, s)  # rig clock of each step
        # a command acts from the first step after its write, never before the sample it answers
        a = np.searchsorted(step_t, w, side="right")
        jt = np.interp(log.t, log.t[ok], js.astype(float))
        a = np.maximum(a, np.floor(jt).astype(np.int64) + 1)
    else:
        sub = max(1, int(round(T / dt)))
        dt = T / sub
        jt = np.round((log.t - log.t[k_ok[0]]) / dt).astype(np.int64)
        js = jt[ok]
        n_steps = int(js[-1])
        a = jt + 1
    sent = np.flatnonzero(log.sent)
    a_s = np.maximum.accumulate(a[sent])
    # each step holds the newest command that acts on it; 0 A before the first (the loop enables at 0 A)
    last = np.searchsorted(a_s, np.arange(n_steps + 1), side="right") - 1
    u = np.where(last >= 0, log.command[sent][np.maximum(last, 0)], 0.0)
    # u[j] is the command held over the step that ends at plant step j (j = 1..n_steps)
    first = ok & (log.t <= log.t[k_ok[0]] + 0.5) & (np.cumsum(log.command != 0) == 0)
    omega0 = float(np.mean(log.speed[first])) if np.any(first) else float(log.speed[k_ok[0]])
    th = c["temperature"][ok]
    theta0 = float(th[0]) if np.isfinite(th[0]) else float((base or PlantParams()).theta_ambient)
    keep = js > 0
    meas = {"speed": log.speed[ok][keep], "torque": log.torque[ok][keep], "current": log.current[ok][keep]}
    return Replay(dt, u[1:], js[keep], log.t[ok][keep], meas, omega0, theta0, timed)


# --------------------------------------------------------------------------------------------
# the fitted parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One fitted quantity: name, unit, log-space or linear, and how it enters PlantParams."""

    name: str
    unit: str
    log: bool = True
    ci_abs: float = 0.0  # refusal threshold on the CI half-width in the unit (linear parameters)


PARAMS = (
    Param("inertia", "kg·m²"),
    Param("drive_torque_total", "N·m"),
    Param("drive_slip_slope_total", "N·m/(rad/s)"),
    Param("drive_stiffness", "N·m/(rad/s)"),
    Param("drive_speed", "rad/s"),
    Param("tau_sat", "Pa"),
    Param("k_field", "m/A"),
    Param("viscosity", "Pa·s"),
    Param("dead_time", "s"),
    Param("tau_coil", "s"),
    Param("tau_mag", "s"),
    Param("torque_offset", "N·m", log=False, ci_abs=0.05),
    Param("torque_clearance", "N·m", log=False, ci_abs=0.05),
)
BY_NAME = {p.name: p for p in PARAMS}
#: Stages: (parameters, outputs compared).  The joint polish fits all of them on all outputs.
STAGES = (
    (("dead_time", "tau_coil"), ("current",)),
    (("tau_mag", "tau_sat", "k_field", "viscosity", "torque_offset", "torque_clearance"), ("torque",)),
    (("inertia", "drive_torque_total", "drive_slip_slope_total", "drive_stiffness", "drive_speed"), ("speed",)),
)
NUISANCE = ("drive_speed",)  # fitted, reported, not a property of the rig


def values_of(p: PlantParams) -> dict[str, float]:
    """The fitted quantities of ``p`` (totals for the drive, sensor offset and clearance)."""
    m = float(p.load_mass)
    return {"inertia": float(p.inertia),
            "drive_torque_total": float(p.drive_torque + p.drive_torque_per_kg * m),
            "drive_slip_slope_total": float(p.drive_slip_slope + p.drive_slip_slope_per_kg * m),
            "drive_stiffness": float(p.drive_stiffness), "drive_speed": float(p.drive_speed),
            "tau_sat": float(p.tau_sat), "k_field": float(p.k_field), "viscosity": float(p.viscosity),
            "dead_time": float(p.dead_time), "tau_coil": float(p.tau_coil), "tau_mag": float(p.tau_mag),
            "torque_offset": float(p.sensors.torque_offset),
            "torque_clearance": float(p.sensors.torque_clearance)}


def _sim_params(base: PlantParams, vals: dict) -> dict:
    # the simulation carries the drive totals with zero per-kg parts (one load: same torque)
    kw = {k: vals[k] for k in ("inertia", "drive_stiffness", "drive_speed", "tau_sat", "k_field", "viscosity",
                               "dead_time", "tau_coil", "tau_mag")}
    kw.update(drive_torque=vals["drive_torque_total"], drive_torque_per_kg=0.0,
              drive_slip_slope=vals["drive_slip_slope_total"], drive_slip_slope_per_kg=0.0)
    return kw


def with_values(base: PlantParams, vals: dict) -> PlantParams:
    """``base`` carrying the fitted quantities ``vals``, the drive totals split with base's per-kg parts."""
    m = float(base.load_mass)
    kw = _sim_params(base, vals)
    tc, bs = vals["drive_torque_total"], vals["drive_slip_slope_total"]
    cm, bm = float(base.drive_torque_per_kg), float(base.drive_slip_slope_per_kg)
    # keep the base's per-kg parts unless the total is smaller than they alone give
    cm = cm if tc >= cm * m else tc / m
    bm = bm if bs >= bm * m else bs / m
    kw.update(drive_torque=tc - cm * m, drive_torque_per_kg=cm, drive_slip_slope=bs - bm * m,
              drive_slip_slope_per_kg=bm)
    sens = dataclasses.replace(base.sensors, torque_offset=vals["torque_offset"],
                               torque_clearance=max(vals["torque_clearance"], 0.0))
    return base.replace(sensors=sens, **kw)


# --------------------------------------------------------------------------------------------
# simulation of the replay
# --------------------------------------------------------------------------------------------
def simulate(rep: Replay, base: PlantParams, batch: Sequence[dict]) -> dict[str, NDArray]:
    """Noise-free sensor outputs of the replay for a batch of parameter sets.

    Parameters
    ----------
    rep : Replay
        Commands and sample steps.
    base : PlantParams
        Everything not in the batch's dicts.
    batch : sequence of dict
        ``values_of``-style dicts, one per plant.

    Returns
    -------
    dict
        ``speed`` (rad/s), ``torque`` (N·m, load cell: dead band and offset), ``current`` (A),
        each of shape (len(batch), n_samples).
    """
    n = len(batch)
    if n == 1:
        p = base.replace(**_sim_params(base, batch[0]))
        st = dynamics.initial_state(p, rep.omega0, None, dt=rep.dt, max_dead_time=MAX_DEAD_TIME,
                                    theta0=rep.theta0)
        u = rep.u.tolist()
    else:
        p = stack_params([base.replace(**_sim_params(base, b)) for b in batch])
        st = dynamics.initial_state(p, rep.omega0, n, dt=rep.dt, max_dead_time=MAX_DEAD_TIME, theta0=rep.theta0)
        u = [np.full(n, x) for x in rep.u]
    m = len(rep.idx)
    w, tq, cur = np.empty((m, n)), np.empty((m, n)), np.empty((m, n))
    want = rep.idx
    k = 0
    step, dt = dynamics.step, rep.dt
    for j in range(1, int(want[-1]) + 1):
        st = step(st, p, u[j - 1], dt)
        while k < m and want[k] == j:
            w[k], tq[k], cur[k] = st.omega, st.torque, st.i_coil
            k += 1
    off = np.array([b["torque_offset"] for b in batch])
    clr = np.maximum(np.array([b["torque_clearance"] for b in batch]), 0.0)
    # the load cell of mrb_gym.plant.sensors.measure, noise-free, per parameter set
    meas_t = np.maximum(tq - clr, 0.0) + off
    return {"speed": w.T, "torque": meas_t.T, "current": cur.T}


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


# --------------------------------------------------------------------------------------------
# reporting
# --------------------------------------------------------------------------------------------
def format_report(res: FitResult) -> str:
    """Each estimate with its 95 % CI, and the residual RMS per output."""
    lines = [f"{'parameter':24s} {'value':>12s} {'95 % CI':>27s} {'±%':>6s}  unit"]
    for k, e in res.estimates.items():
        tag = "  (operating point)" if k in NUISANCE else ""
        lines.append(f"{k:24s} {e.value:12.5g} [{e.ci_low:12.5g}, {e.ci_high:12.5g}] "
                     f"{100 * e.rel_halfwidth:6.2f}  {e.unit}{tag}")
    lines.append("residual RMS: " + ", ".join(f"{o} {res.rms[o]:.4g} {UNITS[o]} (noise {res.noise[o]:.3g})"
                                              for o in OUTPUTS))
    return "\n".join(lines)


def plot_fit(res: FitResult, path: "str | Path") -> None:
    """PNG of measured against re-simulated speed, load-cell torque and coil current."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = res.replay
    t = rep.t - rep.t[0]
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for a, o in zip(ax, OUTPUTS):
        a.plot(t, rep.meas[o], lw=0.6, alpha=0.7, label="measured")
        a.plot(t, res.sim[o], lw=0.9, label="re-simulated (identified)")
        a.set_ylabel(f"{o} [{UNITS[o]}]")
        a.text(0.01, 0.92, f"RMS residual {res.rms[o]:.3g} {UNITS[o]}", transform=a.transAxes, fontsize=8, va="top")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[-1].set_xlabel("time [s]")
    ax[0].set_title(f"identification of {Path(res.log.path).name}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# synthetic logs (tests, benchmarks): the emulator's plant and the loop's timing, in process
# --------------------------------------------------------------------------------------------
def synthesize_log(path: "str | Path", params: "str | PlantParams", policy, *, scenario: str = "paper-10kg-300rpm",
                   duration: float = 30.0, seed: int = 0, rate: float = 100.0, dt: float = PLANT_DT,
                   idle: float = 0.5, latency: float = 4e-4) -> Path:
    """Write a tick log in the adapter's CSV format from an in-process emulator run.

    The plant is ``BatchSim`` (n = 1, scalar, sensors and noise) stepped every ``dt`` s with the
    last command held, as ``hw_adapter.emulator`` does; the loop reads the newest sample every
    ``1/rate`` s, asks ``policy``, passes the action through the adapter's ``Supervisor`` (clip
    and slew limit) and writes it ``latency`` s after the tick; the command acts from the next
    plant step.  No wall clock: a 60 s log takes a few seconds.

    Parameters
    ----------
    path : str or Path
        CSV to write.
    params : str or PlantParams
        The rig's true parameters (preset name, .json file or object).
    policy : Policy
        Controller (e.g. ``ExcitationPolicy``).
    duration : float
        s of control ticks.
    seed : int
        Sensor-noise seed.
    idle : float
        s the emulator runs at 0 A before the first tick.
    latency : float
        s from the tick to the write.
    """
    from hw_adapter.log import TickLog
    from hw_adapter.regmap import ST_ENABLED
    from hw_adapter.rigio import Reading
    from hw_adapter.supervisor import Limits, Supervisor

    from .envs.core import BatchSim
    from .envs.observation import ObservationTracker
    from .scenarios import PAPER_TESTS

    sc = PAPER_TESTS[scenario]
    sim = BatchSim(1, preset=params, scenario=sc, scalar=True, dt=dt)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    T = 1.0 / rate
    sup = Supervisor(Limits(i_max=sim.i_max), T)
    log = TickLog(path)
    seq, step_no, applied, cmd = 1, 0, 0.0, 0.0
    phase = 0.37 * dt  # loop tick offset inside a plant step (a fixed, arbitrary phase)
    t_loop0 = idle + phase
    pending: list[tuple[float, float]] = []
    policy.reset()
    observe, last_cmd = ObservationTracker(T, sim.i_max), 0.0
    start = np.array([True])
    n_ticks = int(round(duration * rate))
    wake, read = 5e-5, 2e-4
    try:
        for k in range(n_ticks + 1):
            t_read = t_loop0 + k * T + wake + read
            while (step_no + 1) * dt <= t_read:  # the plant steps up to the read
                step_no += 1
                now = step_no * dt
                while pending and pending[0][0] < now:
                    cmd = pending.pop(0)[1]
                applied = cmd
                sim.step(applied, rng)
                seq = (seq + 1) & 0xFFFF
            if k == n_ticks:
                break
            m, st = sim.meas, sim.state
            r = Reading(seq, int(step_no * dt * 1e6) & 0xFFFFFFFF, float(m.speed), float(m.force),
                        float(m.torque), float(m.current), float(st.theta), applied, ST_ENABLED, 100)
            t = k * T
            target = sc.target_at(t)
            obs = observe(r.speed, target, last_cmd, r.current, r.torque)
            a, _ = policy.predict(obs, episode_start=start, deterministic=True)
            start = np.array([False])
            u = sup.command(a)
            pending.append((t_loop0 + k * T + latency, u))
            log.row(k, t, wake, read, latency, False, True, r, target, float(np.asarray(a).reshape(-1)[0]), u, "")
            last_cmd = u
        log.row(n_ticks, (n_ticks - 1) * T, 0.0, 0.0, math.nan, False, True, None, math.nan, math.nan, 0.0,
                "safe-stop")
    finally:
        log.close()
    return Path(path)


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mrb_gym.identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("log", help="tick log CSV of `python -m hw_adapter run` (ideally --policy excite)")
    ap.add_argument("--out", required=True, help="identified PlantParams JSON (loads wherever a preset does)")
    ap.add_argument("--base", default="rig", help="start point and source of unfitted parameters: rig, paper or .json")
    ap.add_argument("--plot", default=None, help="PNG of measured vs re-simulated response")
    ap.add_argument("--dt", type=float, default=PLANT_DT, help="plant step of the rig, s (emulator: 0.002)")
    ap.add_argument("--hold", default="", help="comma-separated parameters to keep from --base")
    ap.add_argument("--no-stages", action="store_true", help="joint fit only (skip the staged start)")
    ap.add_argument("--max-rel-ci", type=float, default=MAX_REL_CI,
                    help=f"refuse if a parameter's 95 %% CI half-width exceeds this fraction (default {MAX_REL_CI:g})")
    ap.add_argument("--max-nfev", type=int, default=40, help="evaluations per least-squares call")
    a = ap.parse_args(argv)
    try:
        base = presets.get_params(a.base)
        if not (0 < a.dt <= 0.1):
            raise ValueError(f"--dt must be in (0, 0.1] s, got {a.dt!r}")
        log = read_log(a.log)
        hold = [h.strip() for h in a.hold.split(",") if h.strip()]
        res = fit(log, base, dt=a.dt, hold=hold, staged=not a.no_stages, max_rel_ci=a.max_rel_ci,
                  max_nfev=a.max_nfev, progress=lambda s: print(s, file=sys.stderr, flush=True))
    except ValueError as e:
        print(f"identify: {e}", file=sys.stderr)
        return 2
    print(format_report(res))
    res.params.save(a.out, meta=res.meta(a.base))
    print(f"parameters {a.out}")
    if a.plot:
        plot_fit(res, a.plot)
        print(f"plot {a.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
