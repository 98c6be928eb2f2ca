"""Bounds no road controller can beat: the ideal stop, and what the actuator's lags cost at least.

Ideal stop.  The tyre force never exceeds μ* F_z (Burckhardt's peak), so at every position
the vehicle's deceleration is at most ``A + B v²`` with (load transfer χ included)::

    A = (μ* + c_rr) g / (1 − (μ* + c_rr) χ),    B = ½ ρ C_d A / (m (1 − (μ* + c_rr) χ))

In E = v²/2 along the road, dE/dx ≥ −(A + 2 B E): solved in closed form per surface segment,
``E(x) = (E0 + A/2B) e^(−2Bx) − A/2B``.  Every stop's E(x) lies above it, so no controller
stops shorter (without the resistances it is v0² / (2 g μ*)).

Actuator lag and torque capacity.  The wheel only passes to the road what the brake gives it: from J dω/dt =
F_x r − T_brake, ∫₀ᵗ F_x dt ≤ (1/r) ∫₀ᵗ T_max dt while ω(t) ≤ ω(0) (the wheel never spins faster
than it started: the tyre force pulls it toward v/r ≤ v0/r), where T_max(t) is the brake torque
of a full-current command from t = 0 through the dead time and both lags (monotone in the
command, so no command gives more) plus the viscous term at ω0.  With the resistances at most
their value at v0, v(t) ≥ v_lo(t) = v0 − (∫T_max/r + F_res(v0) t)/m, and x(t) ≥ ∫ v_lo; from any
such (v, x) the rest of the stop is at least the ideal stop (monotone in v and x).  The bound
is the best of these over the switching time t1 (each t1 gives a valid bound).

Torque capacity after a surface change.  Over any interval, r ∫F dt = ∫T_brake dt + J Δω ≤ ∫T_max dt + J ω0
(J ω' = F r − T_brake, T_brake ≤ T_max, 0 ≤ ω ≤ ω0): the tyre never passes more than the brake's torque plus
the wheel's own angular momentum, a speed of at most δv = J ω0 / (r m), whatever the surface.  So from the
start x_j of any surface segment, reached at a speed of at least the ideal stop's v_j there, the vehicle
decelerates at most at A_T = (max T_max / r + F_res(v0)) / m after a one-off δv, and stops no shorter than
x_j + ((v_j − δv)² − v_stop²) / (2 A_T).  This is what binds where a rig-scale brake cannot reach a dry
surface's peak after an icy start (the ideal stop would brake at dry asphalt's peak there).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .plant import dynamics as D
from .plant.params import GRAVITY
from .plant.road import VehicleParams, surface


@dataclass(frozen=True)
class StopBound:
    """A lower bound of a stop (SI units)."""

    distance: float  # m, from v0 to v_stop
    time: float  # s, the ideal stop's duration (to v_stop)


def _coeffs(mu_peak, v: VehicleParams) -> tuple:
    """(A m/s², B 1/m) of the ideal deceleration A + B v² at peak friction ``mu_peak`` (floats, or
    arrays broadcasting with ``v``'s fields)."""
    f = mu_peak + v.rolling_resistance
    den = 1.0 - f * v.load_transfer
    return f * GRAVITY / den, v.drag_coefficient / (v.mass * den)


def _segment(e0: float, a: float, b: float, length: float, e_stop: float) -> tuple[float, float, bool]:
    """(energy at the end of the segment or at the stop, distance used, stopped?) along one surface."""
    if b > 0:
        k = a / (2.0 * b)
        d_stop = math.log((e0 + k) / (e_stop + k)) / (2.0 * b)
        if d_stop <= length:
            return e_stop, d_stop, True
        return (e0 + k) * math.exp(-2.0 * b * length) - k, length, False
    d_stop = (e0 - e_stop) / a
    if d_stop <= length:
        return e_stop, d_stop, True
    return e0 - a * length, length, False


def _seg_time(v0: float, v1: float, a: float, b: float) -> float:
    if b > 0:
        s = math.sqrt(b / a)
        return (math.atan(v0 * s) - math.atan(v1 * s)) / math.sqrt(a * b)
    return (v0 - v1) / a


def ideal_from(v: float, x: float, segments: list[tuple[float, str]], vehicle: VehicleParams,
               v_stop: float) -> tuple[float, float]:
    """(stop position m, remaining time s) of the ideal stop from speed ``v`` m/s at position ``x`` m.

    ``segments`` is [(start m, surface name)] along the road, starting at 0.
    """
    if v <= v_stop:
        return x, 0.0
    e, e_stop, t = 0.5 * v * v, 0.5 * v_stop * v_stop, 0.0
    starts = [s for s, _ in segments] + [math.inf]
    for k, (start, name) in enumerate(segments):
        end = starts[k + 1]
        if end <= x:
            continue
        a, b = _coeffs(surface(name).peak()[1], vehicle)
        v_in = math.sqrt(2.0 * e)
        e, used, done = _segment(e, a, b, end - max(x, start), e_stop)
        t += _seg_time(v_in, math.sqrt(2.0 * e), a, b)
        x = max(x, start) + used
        if done:
            return x, t
    raise AssertionError("the last segment is unbounded")  # pragma: no cover


def ideal_stop(scenario, preset) -> StopBound:
    """The ideal stop of ``scenario`` (a RoadScenario) on ``preset`` (a RoadPreset)."""
    veh = vehicle_for(scenario, preset)
    x, t = ideal_from(scenario.v0, 0.0, scenario.segments(), veh, preset.v_stop)
    return StopBound(x, t)


def vehicle_for(scenario, preset) -> VehicleParams:
    """The preset's vehicle with the scenario's mass (if it sets one)."""
    from dataclasses import replace

    return preset.vehicle if scenario.mass is None else replace(preset.vehicle, mass=scenario.mass)


def full_current_torque(brake, dt: float, omega0: float, substeps: int = 10) -> tuple:
    """(t s, T_max N·m): the brake torque of a full-current command from rest at t = 0 (dead
    time, both lags, field torque at ambient temperature) plus the viscous torque at ``omega0``
    rad/s (its largest value in a stop), on a grid of ``dt/substeps`` until it has settled
    (dead time + 12 × both lags); it is constant afterwards."""
    st = D.initial_state(brake, omega0, dt=dt)
    c = D.period_constants(brake, dt, substeps)
    e_i, e_m, g = c[3], c[4], c[5]
    i_max = float(np.max(brake.i_max))
    t_end = float(brake.dead_time) + 12.0 * (float(brake.tau_coil) + float(brake.tau_mag))
    ts, tq = [0.0], [0.0]
    hist, i, m = st.u_hist, 0.0, 0.0
    h = dt / substeps
    for k in range(int(math.ceil(t_end / dt))):
        hist, u_d = D.delayed_command(hist, brake, i_max, dt, c, D._ScalarOps)
        for j in range(substeps):
            i, m = D.lag_substep(u_d, i, m, e_i, e_m, g)
            ts.append(k * dt + (j + 1) * h)
            tq.append(D.field_torque(m, float(brake.theta_ambient), omega0, brake))
    return np.array(ts), np.array(tq) + float(brake.viscous_gain) * omega0


def brake_bound(scenario, preset, t_max: float = 120.0) -> StopBound:
    """The ideal stop plus the least the dead time, the lags and the brake's torque capacity
    cost (see the module docstring): ``distance`` >= ``ideal_stop(...).distance``."""
    veh = vehicle_for(scenario, preset)
    v0, r, m = scenario.v0, float(veh.wheel_radius), float(veh.mass)
    segs = scenario.segments()
    mu_max = max(surface(s).peak()[1] for _, s in segs)
    a_id, b_id = _coeffs(mu_max, veh)
    fz_max = m * (GRAVITY + float(veh.load_transfer) * (a_id + b_id * v0 * v0))
    f_res = float(veh.rolling_resistance) * fz_max + float(veh.drag_coefficient) * v0 * v0  # N, at most
    tf, tq = full_current_torque(preset.brake, preset.dt, v0 / r, preset.substeps)
    # the greedy tyre impulse: min(T_max/r, μ* F_z) is the largest force rate the wheel can pass on
    t_tail = np.arange(tf[-1] + preset.dt, t_max, preset.dt)
    t = np.concatenate((tf, t_tail))
    f_cap = np.minimum(np.concatenate((tq, np.full(len(t_tail), tq[-1]))) / r, mu_max * fz_max)
    h = np.diff(t, prepend=0.0)
    impulse = np.cumsum(0.5 * (f_cap + np.concatenate(([0.0], f_cap[:-1]))) * h)  # N·s
    v_lo = v0 - (impulse + f_res * t) / m
    if b_id > 0:  # and no faster than the ideal deceleration v' = −(A + B v²) anywhere
        s = math.sqrt(b_id / a_id)
        v_id = np.tan(np.maximum(math.atan(v0 * s) - math.sqrt(a_id * b_id) * t, 0.0)) / s
    else:
        v_id = np.maximum(v0 - a_id * t, 0.0)
    v_lb = np.maximum(np.maximum(v_lo, v_id), 0.0)
    x_lb = np.cumsum(0.5 * (v_lb + np.concatenate(([v0], v_lb[:-1]))) * h)
    best = ideal_from(v0, 0.0, segs, veh, preset.v_stop)[0]
    best = max(best, _torque_tail(v0, segs, veh, float(np.max(tq)), f_res, preset.v_stop))
    k_end = int(np.argmax(v_lb <= preset.v_stop)) if np.any(v_lb <= preset.v_stop) else len(t)
    for k in np.unique(np.concatenate((np.arange(0, min(k_end, len(tf)), 5),
                                       np.arange(len(tf), k_end, 10), [k_end - 1]))):
        best = max(best, ideal_from(float(v_lb[k]), float(x_lb[k]), segs, veh, preset.v_stop)[0])
    return StopBound(best, ideal_stop(scenario, preset).time)


def _torque_tail(v0: float, segs, veh: VehicleParams, t_max: float, f_res: float, v_stop: float) -> float:
    """The stop position no controller beats once the brake's torque, not the road, limits the
    deceleration (module docstring): the best over the segments' starts x_j of
    x_j + ((v_j − δv)² − v_stop²) / (2 A_T), with v_j the ideal stop's speed at x_j (m)."""
    r, m = float(veh.wheel_radius), float(veh.mass)
    a_t = (t_max / r + f_res) / m  # m/s², the most the brake (and the resistances at v0) can decelerate
    dv = float(veh.wheel_inertia) * (v0 / r) / (r * m)  # m/s, the wheel's angular momentum passed to the road
    best, e = 0.0, 0.5 * v0 * v0
    starts = [x for x, _ in segs] + [math.inf]
    for j, (x_j, name) in enumerate(segs):
        v_j = max(math.sqrt(2.0 * e) - dv, 0.0)
        best = max(best, x_j + max(v_j * v_j - v_stop * v_stop, 0.0) / (2.0 * a_t))
        a, b = _coeffs(surface(name).peak()[1], veh)
        e, _, done = _segment(e, a, b, starts[j + 1] - x_j, 0.5 * v_stop * v_stop)
        if done:
            break
    return best


def segment_coefficients(scenarios, vehicle: VehicleParams, n_seg: int) -> tuple:
    """Arrays (n_seg, n) of segment starts (m) and the ideal-deceleration coefficients A (m/s²),
    B (1/m) of each scenario's surfaces, padded with the last surface (``stop_position``'s input).
    ``vehicle`` fields may be arrays of shape (n,), one row per scenario."""
    n = len(scenarios)
    start = np.full((n_seg, n), np.inf)
    mu = np.zeros((n_seg, n))
    for j, sc in enumerate(scenarios):
        segs = sc.segments()
        if len(segs) > n_seg:
            raise ValueError(f"road scenario {sc.name!r} has {len(segs)} surfaces; at most {n_seg} supported")
        for k in range(n_seg):
            s0, name = segs[min(k, len(segs) - 1)]
            if k < len(segs):
                start[k, j] = s0
            mu[k, j] = _peak_mu(name)
    start[0] = 0.0
    a, b = _coeffs(mu, vehicle)  # the vehicle's fields broadcast over the rows (n,)
    return start, np.broadcast_to(a, mu.shape).copy(), np.broadcast_to(b, mu.shape).copy()


@functools.lru_cache(maxsize=None)
def _peak_mu(name: str) -> float:
    """-, peak friction of the named surface (a reset computes it for every row it starts)."""
    return float(surface(name).peak()[1])


def stop_position(v, x, start, a, b, v_stop: float):
    """m, ideal stop position from speeds ``v`` (n,) m/s at positions ``x`` (n,) m: ``ideal_from``
    for every row of ``segment_coefficients``' arrays (compiled: the road env calls it every step)."""
    v, x = np.asarray(v, dtype=float), np.asarray(x, dtype=float)
    return _stop_position(v, x, start, a, b, float(v_stop))


@njit(cache=True, error_model="numpy")
def _stop_position(v, x, start, a, b, v_stop):
    out = np.empty(v.shape[0])
    for j in range(v.shape[0]):
        out[j] = stop_row(v[j], x[j], start, a, b, j, v_stop)
    return out


@njit(cache=True, error_model="numpy")
def stop_row(v, x, start, a, b, j, v_stop):
    """m, ``stop_position`` of column ``j`` from speed ``v`` m/s at position ``x`` m (compiled code's entry)."""
    if v <= v_stop:
        return x
    e, es, pos = 0.5 * v * v, 0.5 * v_stop * v_stop, x
    n_seg = start.shape[0]
    for k in range(n_seg):
        end = start[k + 1, j] if k + 1 < n_seg else np.inf
        if not end > pos:
            continue
        ak, bk = a[k, j], b[k, j]
        lin = bk < 1e-12  # no drag: the kinetic energy falls linearly with distance
        kk = 0.0 if lin else ak / (2.0 * bk)
        d_stop = (e - es) / ak if lin else np.log((e + kk) / (es + kk)) / (2.0 * bk)
        p0 = max(pos, start[k, j])
        length = end - p0
        if d_stop <= length:
            return p0 + d_stop
        e = e - ak * length if lin else (e + kk) * np.exp(-2.0 * bk * length) - kk
        pos = end
    return np.nan
