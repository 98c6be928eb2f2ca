"""The road step: the MR brake on one wheel of a vehicle, with tyre slip, on a Burckhardt surface.

A pure, batched function of (state, parameters, command, dt) in the style of
``mrb_gym.plant.dynamics.step``; it reuses that module's actuator chain (driver clip, dead
time, coil and magnetic lags), its Bingham field torque with thermal derating and its thermal
state, so the brake is the same brake on the rig and on the road.

Model (one wheel carrying the vehicle mass share ``m``; SI units)::

    m dv/dt    = −F_x − F_roll − F_aero                    vehicle (v ≥ 0)
    J dω/dt    = F_x r − T_brake(ω, m_mag, θ)              wheel (ω ≥ 0: the Bingham brake sticks)
    σ dλ_t/dt  = (v − ω r) − max(v, ω r, ε) λ_t            tyre relaxation (Pacejka's transient slip)
    F_x        = μ(λ_t) F_z,   μ(λ) = sign λ (c1 (1 − e^(−c2 |λ|)) − c3 |λ|)    (Burckhardt 1993)
    F_z        = m (g + χ a),  a = −dv/dt                  load transfer χ (0: off)
    F_roll     = c_rr F_z,     F_aero = ½ ρ C_d A v²
    T_brake    = T_H(m_mag, θ) + T_μ ω                      (dynamics.brake_torque)

The steady state of the relaxation is the kinematic slip λ = (v − ω r)/max(v, ω r, ε); its
time constant σ/max(v, ω r) keeps the wheel–tyre mode bounded (≈ sqrt(μ' F_z r²/(J σ)),
about 200 rad/s for the vehicle preset) as v → 0, where the kinematic slip alone is singular.
Heun substeps of ``dt/substeps`` (1 ms by default) integrate it; ``tests/test_road.py``
checks that halving them changes a stop by less than 0.5 %.  The state carries the brake
work, the tyre slip losses and the resistance work, so a stop's energy can be audited.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numba import njit

from . import dynamics as D
from .params import GRAVITY, PlantParams, Scalar, _positive


# -- tyre–road friction ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Burckhardt:
    """Burckhardt's friction law μ(λ) = c1 (1 − exp(−c2 λ)) − c3 λ (fields float or shape (n,))."""

    c1: Scalar  # -, friction asymptote
    c2: Scalar  # -, rise rate per unit slip
    c3: Scalar  # -, friction loss per unit slip beyond the peak

    def __post_init__(self) -> None:
        for f in fields(self):
            _positive(f"Burckhardt.{f.name}", getattr(self, f.name), allow_zero=f.name == "c3")

    def mu(self, slip: Scalar) -> Scalar:
        """-, friction coefficient at slip ``slip`` (odd in the slip: driving slip pushes)."""
        a = np.abs(slip)
        return np.sign(slip) * (self.c1 * (1.0 - np.exp(-self.c2 * a)) - self.c3 * a)

    def slope(self, slip: Scalar) -> Scalar:
        """-, dμ/dλ at ``slip`` >= 0."""
        return self.c1 * self.c2 * np.exp(-self.c2 * np.asarray(slip)) - self.c3

    def peak(self) -> tuple[Scalar, Scalar]:
        """(λ*, μ*): the slip of peak friction (clipped to 1) and the peak friction, over 0 ≤ λ ≤ 1."""
        c1, c2, c3 = (np.asarray(v, dtype=float) for v in (self.c1, self.c2, self.c3))
        with np.errstate(divide="ignore"):
            lam = np.where(c3 > 0, np.log(np.maximum(c1 * c2 / np.where(c3 > 0, c3, 1.0), 1.0)) / c2, 1.0)
        lam = np.minimum(lam, 1.0)
        mu = c1 * (1.0 - np.exp(-c2 * lam)) - c3 * lam
        return (float(lam), float(mu)) if lam.ndim == 0 else (lam, mu)


#: Burckhardt's coefficients for the six standard surfaces: M. Burckhardt, *Fahrwerktechnik:
#: Radschlupf-Regelsysteme*, Vogel, Würzburg 1993, as tabulated in U. Kiencke and L. Nielsen,
#: *Automotive Control Systems*, Springer 2000 (2nd ed. 2005), Table "Friction coefficients".
SURFACES: dict[str, Burckhardt] = {
    "dry-asphalt": Burckhardt(1.2801, 23.99, 0.52),
    "wet-asphalt": Burckhardt(0.857, 33.822, 0.347),
    "dry-cobblestone": Burckhardt(1.3713, 6.4565, 0.6691),
    "wet-cobblestone": Burckhardt(0.4004, 33.708, 0.1204),
    "snow": Burckhardt(0.1946, 94.129, 0.0646),
    "ice": Burckhardt(0.05, 306.39, 0.0),
}
SURFACE_NAMES = tuple(SURFACES)


def surface(name: str) -> Burckhardt:
    """The named surface; an unknown name is a one-line ValueError listing the six."""
    try:
        return SURFACES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown surface {name!r}; expected one of {', '.join(SURFACE_NAMES)} "
                         "(or 'random' where a sampler is offered)") from None


def stack_surfaces(items: "list[Burckhardt]") -> Burckhardt:
    """One Burckhardt whose coefficients are arrays of shape (n,)."""
    return Burckhardt(*(np.array([getattr(s, f) for s in items], dtype=float) for f in ("c1", "c2", "c3")))


# -- the vehicle ----------------------------------------------------------------------------------
MAX_LOAD_TRANSFER = 0.7  # -, χ (μ + c_rr) < 1 for every surface's μ ≤ 1.4: no wheel lift (stoppie)


@dataclass(frozen=True)
class VehicleParams:
    """The wheel and the vehicle share it carries (fields float or shape (n,), SI units)."""

    mass: Scalar = 100.0  # kg, m: vehicle mass carried by the wheel (static share)
    wheel_radius: Scalar = 0.25  # m, r: effective rolling radius
    wheel_inertia: Scalar = 0.30  # kg·m², J: wheel, tyre and brake rotor
    relaxation_length: Scalar = 0.15  # m, σ: longitudinal tyre relaxation length
    rolling_resistance: Scalar = 0.015  # -, c_rr: rolling-resistance coefficient
    drag_area: Scalar = 0.30  # m², C_d A: aerodynamic drag area of the vehicle share
    air_density: Scalar = 1.2  # kg/m³, ρ
    load_transfer: Scalar = 0.0  # -, χ = ΔF_z / (m a): normal-load gain per deceleration (0: off)
    slip_eps: float = 0.01  # m/s, ε: floor of the slip's denominator

    def __post_init__(self) -> None:
        for name in ("mass", "wheel_radius", "wheel_inertia", "relaxation_length", "slip_eps"):
            _positive(f"VehicleParams.{name}", getattr(self, name))
        for name in ("rolling_resistance", "drag_area", "air_density", "load_transfer"):
            _positive(f"VehicleParams.{name}", getattr(self, name), allow_zero=True)
        if np.any(np.asarray(self.load_transfer) >= MAX_LOAD_TRANSFER):
            raise ValueError(f"VehicleParams.load_transfer must be < {MAX_LOAD_TRANSFER} (the wheel would lift), "
                             f"got {self.load_transfer!r}")

    @property
    def drag_coefficient(self) -> Scalar:
        """N/(m/s)², k = ½ ρ C_d A: F_aero = k v²."""
        return 0.5 * self.air_density * self.drag_area


class RoadState(NamedTuple):
    """Named road state; every field a float (n = 1) or an array of shape (n,)."""

    v: Scalar  # m/s, vehicle speed
    x: Scalar  # m, distance travelled
    slip: Scalar  # -, tyre slip λ_t (relaxed)
    omega: Scalar  # rad/s, wheel speed
    i_coil: Scalar  # A, coil current
    m_mag: Scalar  # A, magnetic state
    theta: Scalar  # °C, fluid temperature
    torque: Scalar  # N·m, brake torque at this instant
    u_hist: tuple  # A, driver outputs, newest first (dead-time line)
    w_brake: Scalar  # J, work done by the brake (∫ T_brake ω dt)
    w_tyre: Scalar  # J, tyre slip losses (∫ F_x (v − ω r) dt)
    w_resist: Scalar  # J, work of rolling and aerodynamic resistance (∫ (F_roll + F_aero) v dt)


def initial_state(brake: PlantParams, vehicle: VehicleParams, v0: Scalar, n: int | None = None, *,
                  dt: float, max_dead_time: float | None = None) -> RoadState:
    """Free rolling at ``v0`` m/s (ω = v0/r, zero slip), zero current, ambient temperature.

    ``n=None`` gives Python floats; an int gives arrays of shape (n,).
    """
    pst = D.initial_state(brake, 1.0, n, dt=dt, max_dead_time=max_dead_time)
    if n is None:
        v = float(v0)
        w = v / float(vehicle.wheel_radius)
        z = 0.0
    else:
        v = np.broadcast_to(np.asarray(v0, dtype=float), (n,)).copy()
        w = v / vehicle.wheel_radius
        z = np.zeros(n)
    x, lam, wb, wt, wr = (z if n is None else z.copy() for _ in range(5))
    return RoadState(v, x, lam, w, pst.i_coil, pst.m_mag, pst.theta,
                     D.brake_torque(w, pst.m_mag, pst.theta, brake), pst.u_hist, wb, wt, wr)


def _mu(lam, s: Burckhardt, xp):
    a = xp.abs(lam)
    mag = s.c1 * (1.0 - xp.exp(-s.c2 * a)) - s.c3 * a
    return xp.where(lam < 0.0, -mag, mag)


def step_constants(brake: PlantParams, vehicle: VehicleParams, road: Burckhardt, dt: float, substeps: int,
                   n: int | None = None) -> tuple:
    """``step``'s per-stop constants (the period constants, the vehicle's, the surface's and the
    thermal figures) packed for the compiled step: ``(period constants, P, tail)`` with ``P`` of
    shape (22, n) (n = 1 for one stop, ``n`` None), rows in ``_P_ROWS``' order.  Valid while the
    three parameter objects are unchanged (a new surface needs new constants)."""
    c = D.period_constants(brake, dt, substeps)
    fgain, fk = D.field_constants(c)
    V, b = vehicle, brake
    cur, tab = D.table_arrays(b)
    chi = V.load_transfer
    transfer = isinstance(chi, np.ndarray) or chi != 0.0  # as plain floats: one formula for every row
    rows = (c[3], c[4], c[5], c[6], fgain, fk, b.derate_per_k, b.theta_ref, V.wheel_radius, 1.0 / V.wheel_inertia,
            V.mass, 1.0 / V.relaxation_length, V.rolling_resistance, V.drag_coefficient, chi, V.slip_eps,
            road.c1, road.c2, road.c3, b.theta_ambient, b.thermal_resistance, b.heat_capacity)
    P = np.empty((len(_P_ROWS), 1 if n is None else n))
    for j, x in enumerate(rows):
        P[j] = x
    return c, P, (dt / substeps, substeps, transfer, cur, tab, dt)


#: rows of ``step_constants``' P: the lags' e_i, e_m, g; T_μ's gain N·m·s/rad; the field's
#: gain·τ_sat N·m and k_H α_i 1/A; derating 1/K and its reference °C; the wheel's r m, 1/J 1/(kg m²);
#: the mass kg; 1/σ 1/m; c_rr; the drag coefficient kg/m; χ; ε m/s; Burckhardt's c1, c2, c3; the
#: ambient °C, thermal resistance K/W and heat capacity J/K
_P_ROWS = ("e_i", "e_m", "g", "vg", "fgain", "fk", "der", "th_ref", "r", "inv_j", "mass", "inv_sig", "crr", "kd",
           "chi", "eps", "c1", "c2", "c3", "th_amb", "r_th", "c_th")


def step(state: RoadState, brake: PlantParams, vehicle: VehicleParams, road: Burckhardt, i_cmd: Scalar,
         dt: float, substeps: int = 10, constants: tuple | None = None) -> RoadState:
    """Advance the wheel, the vehicle and the brake by one control period.

    Parameters
    ----------
    state : RoadState
        Fields of shape (n,) or floats.
    brake : PlantParams
        The MR brake and its actuator (``dynamics``' parameters; the rig's drive and bearing
        fields are not used on the road).
    vehicle : VehicleParams
        Fields float or shape (n,).
    road : Burckhardt
        The surface under the tyre over this period (coefficients float or shape (n,)).
    i_cmd : float or ndarray (n,)
        Coil-current command in A, held over the period; the driver clips it to [0, i_max].
    dt : float
        Control period in s (one dead-time sample per period).
    substeps : int
        Heun substeps of the mechanics (the actuator chain is exact per substep).
    constants : tuple, optional
        ``step_constants(brake, vehicle, road, dt, substeps, n)``, for a loop that steps the same
        parameters many times (the env); computed here when None.

    Returns
    -------
    RoadState
        The state at t + dt.
    """
    s = state
    xp = D._ops(s.v)
    scalar = xp is D._ScalarOps
    c, P, tail = constants or step_constants(brake, vehicle, road, dt, substeps, None if scalar else len(s.v))
    hist, u_d = D.delayed_command(s.u_hist, brake, i_cmd, dt, c, xp)
    if scalar:
        v, x, lam, w, i, m, th, torque, wb, wt, wr = step1(s.v, s.x, s.slip, s.omega, s.i_coil, s.m_mag, s.theta,
                                                           s.torque, s.w_brake, s.w_tyre, s.w_resist, u_d, P, 0,
                                                           *tail)
    else:
        n = len(s.v)
        v, x, lam, w, i, m, th, torque, wb, wt, wr = _step_n(
            s.v, s.x, s.slip, s.omega, s.i_coil, s.m_mag, s.theta, s.torque, s.w_brake, s.w_tyre, s.w_resist,
            D.as_row(u_d, n), P, *tail)
    return RoadState(v, x, lam, w, i, m, th, torque, hist, wb, wt, wr)


# -- the substep loop, compiled: one scalar kernel, which the batch kernel runs per row -----------


@njit(cache=True, error_model="numpy")
def _rates(v, w, lam, t_field, vg, r, inv_j, mass, inv_sig, crr, kd, chi, eps, c1, c2, c3, transfer):
    a = abs(lam)
    mu = c1 * (1.0 - np.exp(-c2 * a)) - c3 * a
    if lam < 0.0:
        mu = -mu
    drag = kd * v * v
    if transfer:
        acc = ((mu + crr) * GRAVITY + drag * (1.0 / mass)) / (1.0 - (mu + crr) * chi)  # m/s², deceleration
        fz = mass * (GRAVITY + chi * acc)
    else:
        acc = mu * GRAVITY + (crr * GRAVITY + drag * (1.0 / mass))
        fz = mass * GRAVITY
    fx = mu * fz
    tb = t_field + vg * w
    wr = w * r
    slip_v = v - wr
    dlam = (slip_v - max(max(v, wr), eps) * lam) * inv_sig
    return -acc, (fx * r - tb) * inv_j, dlam, tb * w, fx * slip_v, (crr * fz + drag) * v


@njit(cache=True, error_model="numpy")
def _period(v, x, lam, w, i, m, th, wb, wt, wr, t_f0, u_d, e_i, e_m, g, vg, fgain, fk, der, th_ref,
            r, inv_j, mass, inv_sig, crr, kd, chi, eps, c1, c2, c3, h, substeps, transfer, cur, tab):
    """One control period of one wheel: ``substeps`` Heun steps of the mechanics, the lags exact."""
    for _ in range(substeps):
        di = i - u_d  # dynamics.lag_substep
        i, m1 = u_d + di * e_i, u_d + di * g + (m - u_d) * e_m
        dv1, dw1, dl1, pb1, pt1, pr1 = _rates(v, w, lam, t_f0, vg, r, inv_j, mass, inv_sig, crr, kd, chi, eps,
                                              c1, c2, c3, transfer)
        vp = max(v + h * dv1, 0.0)
        wp = max(w + h * dw1, 0.0)
        t_f1 = D.field_k(m1, th, wp, fgain, fk, der, th_ref, cur, tab)
        dv2, dw2, dl2, pb2, pt2, pr2 = _rates(vp, wp, lam + h * dl1, t_f1, vg, r, inv_j, mass, inv_sig, crr, kd,
                                              chi, eps, c1, c2, c3, transfer)
        x = x + 0.5 * h * (v + vp)
        v = max(v + 0.5 * h * (dv1 + dv2), 0.0)
        w = max(w + 0.5 * h * (dw1 + dw2), 0.0)
        lam = lam + 0.5 * h * (dl1 + dl2)
        wb = wb + 0.5 * h * (pb1 + pb2)
        wt = wt + 0.5 * h * (pt1 + pt2)
        wr = wr + 0.5 * h * (pr1 + pr2)
        m, t_f0 = m1, t_f1
    return v, x, lam, w, i, m, wb, wt, wr, t_f0


@njit(cache=True, error_model="numpy")
def step1(v, x, lam, w, i, m, th, torque, wb, wt, wr, u_d, P, k, h, substeps, transfer, cur, tab, dt):
    """One wheel's control period (compiled): the state's floats in ``RoadState`` order (the delay
    line aside) after the period-average delayed command ``u_d`` A, with column ``k`` of
    ``step_constants``' P; the fluid temperature as ``dynamics.thermal_step``."""
    vg = P[3, k]
    v1, x1, lam1, w1, i1, m1, wb1, wt1, wr1, t_f = _period(
        v, x, lam, w, i, m, th, wb, wt, wr, torque - vg * w, u_d, P[0, k], P[1, k], P[2, k], vg, P[4, k], P[5, k],
        P[6, k], P[7, k], P[8, k], P[9, k], P[10, k], P[11, k], P[12, k], P[13, k], P[14, k], P[15, k], P[16, k],
        P[17, k], P[18, k], h, substeps, transfer, cur, tab)
    th1 = th + dt * ((wb1 - wb) / dt - (th - P[19, k]) / P[20, k]) / P[21, k]
    return v1, x1, lam1, w1, i1, m1, th1, t_f + vg * w1, wb1, wt1, wr1


@njit(cache=True, error_model="numpy")
def _step_n(v, x, lam, w, i, m, th, torque, wb, wt, wr, u_d, P, h, substeps, transfer, cur, tab, dt):
    """``step1`` for n wheels (the state and ``u_d`` of shape (n,)): rows of an (11, n) array."""
    out = np.empty((11, v.shape[0]))
    for k in range(v.shape[0]):
        o = step1(v[k], x[k], lam[k], w[k], i[k], m[k], th[k], torque[k], wb[k], wt[k], wr[k], u_d[k], P, k, h,
                  substeps, transfer, cur, tab, dt)
        for j in range(11):
            out[j, k] = o[j]
    return out


def kinematic_slip(v: Scalar, omega: Scalar, vehicle: VehicleParams) -> Scalar:
    """-, λ = (v − ω r)/max(v, ω r, ε) for vehicle speed ``v`` m/s and wheel speed ``omega`` rad/s."""
    wr = omega * vehicle.wheel_radius
    return (v - wr) / np.maximum(np.maximum(v, wr), vehicle.slip_eps)


def kinetic_energy(state: RoadState, vehicle: VehicleParams) -> Scalar:
    """J, ½ m v² + ½ J ω²."""
    return 0.5 * vehicle.mass * state.v ** 2 + 0.5 * vehicle.wheel_inertia * state.omega ** 2


def normal_load(mu: Scalar, v: Scalar, vehicle: VehicleParams) -> Scalar:
    """N, F_z at friction ``mu`` and speed ``v`` m/s (with load transfer: F_z = m (g + χ a))."""
    V = vehicle
    acc = ((mu + V.rolling_resistance) * GRAVITY + V.drag_coefficient * v * v / V.mass) / (
        1.0 - (mu + V.rolling_resistance) * V.load_transfer)
    return V.mass * (GRAVITY + V.load_transfer * acc)


def lock_torque(road: Burckhardt, vehicle: VehicleParams, v: float = 0.0) -> float:
    """N·m, brake torque that holds the tyre at peak friction at ``v`` m/s: μ* F_z r (more locks it)."""
    _, mu = road.peak()
    return float(mu * normal_load(mu, v, vehicle) * vehicle.wheel_radius)


__all__ = ["Burckhardt", "SURFACES", "SURFACE_NAMES", "surface", "stack_surfaces", "VehicleParams", "RoadState",
           "initial_state", "step", "step_constants", "kinematic_slip", "kinetic_energy", "normal_load", "lock_torque"]
