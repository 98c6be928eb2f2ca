"""The one plant step: a pure, batched function of (state, parameters, command, dt).

It is called by the single env (Python floats, n = 1), the vector env (arrays of
shape (n,)), the rig emulator and the identification fit.  Nothing else in the
project integrates the physics.

Model (see README "The model" for the derivation and departures from the paper)::

    J dω/dt = T_drive(ω) − T_brake(ω, m, θ) − T_bearing(ω)
    T_brake = T_H(m, θ) + T_μ(ω)                      (paper Eq. 5, for ω > 0)
    T_H     = (2π/3) N (r_o³ − r_i³) τ_y(m) (1 − κ_θ (θ − θ_ref))   (Eq. 6, Bingham reading)
    τ_y(m)  = τ_sat tanh(k_H α_i m)                    (Carlson's MRF-132 fit, H = α_i m)
    T_μ     = (π / 2h) N μ_p (r_o⁴ − r_i⁴) ω          (Eq. 7)
    T_bearing = n_b c ω + T_coulomb
    T_drive = sign(x) min(k_s |x|, T_c + c_m m_load + (b_c + b_m m_load) |x|),  x = ω_nl − ω
    u = clip(i_cmd, 0, i_max) → dead time τ_d → di/dt = (u_d − i)/τ_i → dm/dt = (i − m)/τ_m
    C dθ/dt = T_brake ω − (θ − θ_amb)/R
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from numba import njit, types
from numba.extending import overload

from .params import TABLE_BANDS_RPM, PlantParams, Scalar

RPM = 60.0 / (2.0 * math.pi)  # rpm per rad/s


class PlantState(NamedTuple):
    """Named plant state; every field is a float (n = 1) or an array of shape (n,)."""

    omega: Scalar  # rad/s, shaft (wheel) speed
    i_coil: Scalar  # A, coil current
    m_mag: Scalar  # A, magnetic state: the current the fluid's field currently corresponds to
    theta: Scalar  # °C, fluid temperature
    torque: Scalar  # N·m, brake torque T_brake at this instant (a function of the fields above)
    u_hist: tuple  # A, driver outputs of this and previous steps, newest first (dead-time line)


class _ScalarOps:
    """math-module versions of the few array functions the physics needs (fast for n = 1)."""

    exp = staticmethod(math.exp)
    tanh = staticmethod(math.tanh)
    minimum = staticmethod(min)
    maximum = staticmethod(max)
    abs = staticmethod(abs)
    rint = staticmethod(round)  # to the nearest integer, half to even (as np.rint)

    @staticmethod
    def where(c, a, b):
        return a if c else b

    @staticmethod
    def floor_min(d):
        return int(math.floor(d))

    @staticmethod
    def ceil_max(d):
        return int(math.floor(d)) + 1


class _ArrayOps:
    exp = staticmethod(np.exp)
    tanh = staticmethod(np.tanh)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    abs = staticmethod(np.abs)
    where = staticmethod(np.where)
    rint = staticmethod(np.rint)

    @staticmethod
    def floor_min(d):
        return int(math.floor(float(np.min(d))))

    @staticmethod
    def ceil_max(d):
        return int(math.floor(float(np.max(d)))) + 1


def _ops(x):
    return _ArrayOps if isinstance(x, np.ndarray) else _ScalarOps


def history_length(max_dead_time: float, dt: float) -> int:
    """Length of the dead-time line needed for delays up to ``max_dead_time`` s at step ``dt`` s."""
    return int(math.floor(max_dead_time / dt)) + 2


def initial_state(params: PlantParams, omega0: Scalar, n: int | None = None, *, dt: float,
                  max_dead_time: float | None = None, theta0: Scalar | None = None) -> PlantState:
    """State at rest electrically: zero current, speed ``omega0`` rad/s.

    ``n=None`` gives Python floats (single plant); an int gives arrays of shape (n,).
    """
    L = history_length(float(np.max(params.dead_time)) if max_dead_time is None else max_dead_time, dt)
    th = params.theta_ambient if theta0 is None else theta0
    if n is None:
        w = float(omega0)
        st = PlantState(w, 0.0, 0.0, float(th), 0.0, (0.0,) * L)
    else:
        z = np.zeros(n)
        w = np.broadcast_to(np.asarray(omega0, dtype=float), (n,)).copy()
        st = PlantState(w, z, z.copy(), np.broadcast_to(np.asarray(th, float), (n,)).copy(), z.copy(),
                        tuple(np.zeros(n) for _ in range(L)))
    return st._replace(torque=brake_torque(st.omega, st.m_mag, st.theta, params))


def field_torque(m: Scalar, theta: Scalar, omega: Scalar, p: PlantParams) -> Scalar:
    """N·m, field-dependent brake torque T_H for magnetic state ``m`` (A) and temperature ``theta`` (°C)."""
    xp = _ops(m if isinstance(m, np.ndarray) else omega)
    return _field(m, theta, omega, p, xp, p.field_gain * p.tau_sat, p.k_field * p.alpha_i)


def _field(m, theta, omega, p: PlantParams, xp, gain, k):
    derate = xp.maximum(1.0 - p.derate_per_k * (theta - p.theta_ref), 0.0)
    if p.field_model == "table":
        return _table_torque(m, omega, p) * derate
    return gain * xp.tanh(k * m) * derate


def _table_torque(m: Scalar, omega: Scalar, p: PlantParams) -> Scalar:
    # Fig. 4: the speed band nearest the wheel speed picks one measured torque-current curve.
    cur, tab = p._table
    band = np.clip(np.rint(np.asarray(omega) * RPM / 200.0) - 1, 0, len(TABLE_BANDS_RPM) - 1).astype(int)
    mm = np.asarray(m, dtype=float)
    rows = np.stack([np.interp(mm, cur, tab[j]) for j in range(len(TABLE_BANDS_RPM))])
    out = np.take_along_axis(rows.reshape(len(TABLE_BANDS_RPM), -1), band.reshape(1, -1), 0).reshape(mm.shape)
    return float(out) if out.ndim == 0 else out


def brake_torque(omega: Scalar, m: Scalar, theta: Scalar, p: PlantParams) -> Scalar:
    """N·m, total brake torque T_H + T_μ resisting rotation (what the load cell reacts to)."""
    return field_torque(m, theta, omega, p) + p.viscous_gain * omega


def drive_torque(omega: Scalar, p: PlantParams) -> Scalar:
    """N·m, motor torque at the shaft through the belt, for shaft speed ``omega`` rad/s."""
    return _drive(omega, p, _ops(omega), p.drive_torque + p.drive_torque_per_kg * p.load_mass,
                  p.drive_slip_slope + p.drive_slip_slope_per_kg * p.load_mass)


def _drive(omega, p: PlantParams, xp, t_lim0, slope):
    x = p.drive_speed - omega
    lim = t_lim0 + slope * xp.abs(x)
    return xp.minimum(xp.maximum(p.drive_stiffness * x, -lim), lim)


def bearing_torque(omega: Scalar, p: PlantParams) -> Scalar:
    """N·m, bearing friction (viscous per bearing plus Coulomb), resisting rotation."""
    return (p.n_bearings * p.bearing_viscous) * omega + p.bearing_coulomb


def _period_constants(p: PlantParams, dt: float, substeps: int) -> tuple:
    """Discretization and torque constants of one period, cached on the parameters object (its
    fields are immutable floats, or arrays that only ``BatchSim`` rewrites in place at resets,
    updating this cache with ``update_period_constants`` or clearing it when it does)."""
    cache = p._cache  # an owner that rewrites array fields in place updates it (BatchSim's resets)
    key = (dt, substeps)
    if cache is not None and key in cache:
        return cache[key]
    out = _constants(p, dt, substeps)
    if p._scalar:  # entry 16: the compiled step's constants as one array (a fast call for n = 1)
        out = out + (None, _kernel_constants(out, p))
    if cache is not None:
        cache[key] = out if p._scalar else _packed(out)
    return out if cache is None else cache[key]


def _kernel_constants(c: tuple, p: PlantParams) -> np.ndarray:
    """``step1``'s constants after the state and ``u_d`` (e_i ... c_th) of scalar parameters, as an array."""
    return np.array(_kernel_args(c, p), dtype=float)


def _per_sim(c: tuple) -> tuple:
    """The entries of a constants tuple that may differ per sim (d, e_i, ..., coulomb, weights)."""
    return (c[0],) + c[3:14] + c[14]


def _packed(c: tuple) -> tuple:
    """``c`` with its per-sim (1-D) entries turned into rows of one 2-D block, appended as entry 15
    with their positions in ``_per_sim(c)``, so a partial reset updates them with one indexed write."""
    entries = _per_sim(c)
    pos = tuple(j for j, x in enumerate(entries) if np.ndim(x) == 1)
    if not pos:
        return c + (None,)
    block = np.array([entries[j] for j in pos])
    swap = list(entries)
    for row, j in zip(block, pos):
        swap[j] = row
    return (swap[0], c[1], c[2], *swap[1:12], tuple(swap[12:]), (block, pos))


def _constants(p: PlantParams, dt: float, substeps: int) -> tuple:
    ops = _ScalarOps if p._scalar else _ArrayOps
    d = p.dead_time / dt
    h = dt / substeps
    e_i = ops.exp(-h / p.tau_coil)
    e_m = ops.exp(-h / p.tau_mag)
    dtau = p.tau_coil - p.tau_mag
    # exact cascade gain τ_i (e_i − e_m)/(τ_i − τ_m); its limit h/τ e^(−h/τ) when the lags coincide
    if p._scalar:
        g = p.tau_coil * (e_i - e_m) / dtau if abs(dtau) > 1e-9 else (h / p.tau_mag) * e_m
    else:
        safe = np.where(np.abs(dtau) > 1e-9, dtau, 1.0)
        g = np.where(np.abs(dtau) > 1e-9, p.tau_coil * (e_i - e_m) / safe, (h / p.tau_mag) * e_m)
    vg = p.viscous_gain
    j0, j1 = ops.floor_min(d), ops.ceil_max(d)
    return (d, j0, j1, e_i, e_m, g, vg,
            vg + p.n_bearings * p.bearing_viscous,  # N·m·s/rad, all torque linear in ω
            1.0 / p.inertia, p.drive_torque + p.drive_torque_per_kg * p.load_mass,
            p.drive_slip_slope + p.drive_slip_slope_per_kg * p.load_mass,
            p.field_gain * p.tau_sat, p.k_field * p.alpha_i, p.bearing_coulomb, _delay_weights(d, j0, j1))


def _delay_weights(d: Scalar, j0: int, j1: int) -> tuple:
    """Weights of hist[j0], ..., hist[j1] in the period-average of the delayed command (see
    ``delayed_command``): per episode constants, so a step is one multiply-add per period."""
    if j1 - j0 == 1:
        f = d - j0
        return (1.0 - f, f)
    return tuple(np.maximum(1.0 - np.abs(d - j), 0.0) for j in range(j0, j1 + 1))


def update_period_constants(p: PlantParams, ii: np.ndarray, sub: PlantParams) -> None:
    """Bring ``p``'s cached period constants up to date after its owner rewrote sims ``ii`` of the
    array fields in place (``sub``: the parameters of those sims alone).

    Only the rewritten sims are recomputed: ``BatchSim`` resets a few of n = 4096 sims on most
    steps, and recomputing every constant of every sim took about as long as a plant step.
    """
    for key in list(p._cache):
        old = p._cache[key]
        if old[15] is None:  # nothing per sim
            continue
        new = _constants(sub, *key)
        j0, j1 = old[1], old[2]
        per_sim_d = np.ndim(new[0]) == 1
        if per_sim_d:
            new = new[:14] + (_delay_weights(new[0], j0, j1),)  # in the batch's delay window
        block, pos = old[15]
        fresh = _per_sim(new)
        block[:, ii] = np.array([fresh[j] for j in pos])
        if per_sim_d and (_ArrayOps.floor_min(old[0]), _ArrayOps.ceil_max(old[0])) != (j0, j1):
            del p._cache[key]  # the delay window moved: recompute everything once, as a fresh batch


def step(state: PlantState, params: PlantParams, i_cmd: Scalar, dt: float, substeps: int = 1) -> PlantState:
    """Advance the plant by one control period.

    Parameters
    ----------
    state : PlantState
        Fields of shape (n,) or floats.
    params : PlantParams
        Fields float or shape (n,).
    i_cmd : float or ndarray, shape (n,)
        Coil-current command in A, held over the period (zero-order hold).  The driver
        saturates it to [0, i_max]; NaN must be rejected by the caller.
    dt : float
        Control period in s.  The dead-time line holds one sample per period.
    substeps : int
        Heun substeps for the mechanics; the actuator chain is integrated exactly.

    Returns
    -------
    PlantState
        The state at t + dt.
    """
    p = params
    xp = _ArrayOps if isinstance(state.omega, np.ndarray) else _ScalarOps  # _ops, inlined (hot path)
    c = p._cache.get((dt, substeps)) or _period_constants(p, dt, substeps)
    # the period after the delay line is compiled (``step1``); the constants go in as they are
    # cached (floats, or the per-sim rows BatchSim rewrites in place at resets)
    s = state
    if xp is _ScalarOps:
        cur, tab = table_arrays(p)
        hist, u_d = delayed_command(state.u_hist, p, i_cmd, dt, c, xp)
        K = c[16] if len(c) > 16 else _kernel_constants(c, p)  # cached for scalar parameters
        w, i, m, th, torque = _step1_packed(s.omega, s.i_coil, s.m_mag, s.theta, s.torque, u_d, K, dt / substeps,
                                            substeps, cur, tab, dt)
        return PlantState(w, i, m, th, torque, hist)
    # n plants: the delay line's clip and weighted sum in the same kernel (as numpy passes they
    # took ~26 µs of a step at n = 4096); the same float operations in the same order
    out = plant_n(s.omega, s.i_coil, s.m_mag, s.theta, s.torque, i_cmd, *batch_args(state, p, dt, substeps, c))
    return state_from_rows(out, state.u_hist)


def state_from_rows(out: np.ndarray, u_hist: tuple) -> PlantState:
    """The state after ``plant_n`` from its rows ``out`` (6, n) and the delay line ``u_hist`` before it."""
    return PlantState(out[1], out[2], out[3], out[4], out[5], (out[0],) + u_hist[:-1])


def batch_args(state: PlantState, p: PlantParams, dt: float, substeps: int, c: tuple | None = None) -> tuple:
    """``plant_n``'s arguments after the state and the command, for n plants of parameters ``p``
    (``c``: their period constants, looked up if None); checks that the dead times fit the delay line."""
    c = c or p._cache.get((dt, substeps)) or _period_constants(p, dt, substeps)
    _check_delay_line(state.u_hist, p, dt, c)
    return (p.i_max, state.u_hist, c[14], c[1], _kernel_args(c, p), dt / substeps, substeps, *table_arrays(p), dt)


# -- the period, compiled: one plant's kernel, which the batch kernel runs per sim ----------------
NO_TABLE = (None, None)  # the kernels' (current, torque) table arguments when the field model is not "table"


def table_arrays(p: PlantParams) -> tuple:
    """The kernels' (current A, torque N·m) table arguments: Fig. 4's table as arrays, or ``NO_TABLE``
    (converted once, when the parameters were made)."""
    return p._table


def as_row(x, n: int) -> np.ndarray:
    """``x`` (a float or an array of shape (n,)) as a writable, C-ordered float array (n,), the form
    the batch kernels take: numba dispatches those fast (a read-only broadcast view costs ~8 µs a call)."""
    if not isinstance(x, np.ndarray):
        return np.full(n, x, dtype=float)
    a = np.asarray(x, dtype=float)
    return a if a.shape == (n,) and a.flags.c_contiguous and a.flags.writeable else np.array(np.broadcast_to(a, (n,)))


def _kernel_args(c: tuple, p: PlantParams) -> tuple:
    """``step1``'s constants after the state and ``u_d`` (e_i ... c_th): floats, or arrays (n,) per sim."""
    return (c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11], c[12], c[13], p.derate_per_k, p.theta_ref,
            p.drive_speed, p.drive_stiffness, p.theta_ambient, p.thermal_resistance, p.heat_capacity)


def _at(x, k):
    """``x[k]`` for an array (n,), ``x`` for a float or a 0-d array (the kernels take any of them
    for every constant)."""
    return x[k] if np.ndim(x) == 1 else x[()] if isinstance(x, np.ndarray) else x


@overload(_at)
def _at_compiled(x, k):
    if isinstance(x, types.Array):
        if x.ndim == 0:
            return lambda x, k: x[()]
        return lambda x, k: x[k]
    return lambda x, k: x


@njit(cache=True, error_model="numpy", inline="always")
def tanh_k(x):
    """tanh(x) as (1 − e)/(1 + e), e = exp(−2|x|): libm's tanh took ~18 ns a call here against ~7 for
    exp, and it was the plant step's largest cost at n = 4096 (docs/environment.md); the two agree to
    within 2.3e-16 absolute."""
    e = math.exp(-2.0 * abs(x))
    t = (1.0 - e) / (1.0 + e)
    return t if x >= 0.0 else -t


@njit(cache=True, error_model="numpy", inline="always")
def field_k(m, th, w, fgain, fk, der, th_ref, cur, tab):
    """N·m, ``field_torque`` for one plant (compiled): the tanh curve, or Fig. 4's table by speed band
    when ``tab`` is an array (None: numba drops the table's branch, and with it the arrays' cost)."""
    derate = max(1.0 - der * (th - th_ref), 0.0)
    if tab is not None:
        band = min(max(np.rint(w * RPM / 200.0) - 1.0, 0.0), tab.shape[0] - 1.0)
        return np.interp(m, cur, tab[int(band)]) * derate
    return fgain * tanh_k(fk * m) * derate


@njit(cache=True, error_model="numpy", inline="always")
def lags_field_k(i, m, th, w, u_d, e_i, e_m, g, fgain, fk, der, th_ref, cur, tab):
    """(coil current A, magnetic state A, field torque N·m) one substep on: the two lags exact
    (``lag_substep``), then ``field_k`` at the new magnetic state."""
    di = i - u_d
    i, m1 = u_d + di * e_i, u_d + di * g + (m - u_d) * e_m
    return i, m1, field_k(m1, th, w, fgain, fk, der, th_ref, cur, tab)


@njit(cache=True, error_model="numpy", inline="always")
def heun_k(w, t_f0, t_f1, lin, inv_j, t_lim0, slope, coul, w_nl, k_s, h):
    """rad/s, ω one Heun substep of ``h`` s on, with the field torque ``t_f0`` at its start and
    ``t_f1`` at its end (N·m); the drive is ``_drive``'s, at ω and at the predictor."""
    x = w_nl - w
    lim = t_lim0 + slope * abs(x)
    k1 = (min(max(k_s * x, -lim), lim) - t_f0 - lin * w - coul) * inv_j
    wp = max(w + h * k1, 0.0)
    x = w_nl - wp
    lim = t_lim0 + slope * abs(x)
    k2 = (min(max(k_s * x, -lim), lim) - t_f1 - lin * wp - coul) * inv_j
    return max(w + 0.5 * h * (k1 + k2), 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def thermal_k(w, th, t_f, vg, th_amb, r_th, c_th, dt):
    """(°C, N·m): ``thermal_step`` over the period at the end's brake torque, and that torque."""
    torque = t_f + vg * w
    return th + dt * (torque * w - (th - th_amb) / r_th) / c_th, torque


@njit(cache=True, error_model="numpy", inline="always")
def step1(w, i, m, th, torque, u_d, e_i, e_m, g, vg, lin, inv_j, t_lim0, slope, fgain, fk, coul, der, th_ref,
          w_nl, k_s, th_amb, r_th, c_th, h, substeps, cur, tab, dt):
    """One plant's control period after the delay line (compiled): ``substeps`` Heun steps of the
    mechanics with the lags exact (``lag_substep``), then ``thermal_step``; (ω, i, m, θ, T_brake)."""
    t_f0 = torque - vg * w  # field torque at the start of the period
    for _ in range(substeps):
        i, m1, t_f1 = lags_field_k(i, m, th, w, u_d, e_i, e_m, g, fgain, fk, der, th_ref, cur, tab)
        w = heun_k(w, t_f0, t_f1, lin, inv_j, t_lim0, slope, coul, w_nl, k_s, h)
        m, t_f0 = m1, t_f1
    th, torque = thermal_k(w, th, t_f0, vg, th_amb, r_th, c_th, dt)
    return w, i, m, th, torque


@njit(cache=True, error_model="numpy")
def _step1_packed(w, i, m, th, torque, u_d, K, h, substeps, cur, tab, dt):
    """``step1`` with its constants from ``_kernel_constants``' array ``K``."""
    return step1(w, i, m, th, torque, u_d, K[0], K[1], K[2], K[3], K[4], K[5], K[6], K[7], K[8], K[9], K[10], K[11],
                 K[12], K[13], K[14], K[15], K[16], K[17], h, substeps, cur, tab, dt)


# One core: a ``prange`` version on numba's threads stepped n = 4096 plants in 87-138 µs instead of
# 151-161 µs, but numba's OpenMP layer (the one pip's numba finds here) makes a process that has
# run it unable to fork: the child is terminated ("fork() called from a process already using GNU
# OpenMP"), and a multiprocessing pool hangs (docs/results.md, "The vector env's batch compiled").
@njit(cache=True, error_model="numpy")
def plant_n(w, i, m, th, torque, i_cmd, i_max, u_hist, wts, j0, K, h, substeps, cur, tab, dt):
    """``delayed_command`` and ``step1`` for n plants (state (n,); the command, i_max, each delay weight
    and each constant of ``K`` a float or an array (n,); the arguments after the command are
    ``batch_args``'): rows clipped command, ω, i, m, θ, T_brake of one array (6, n) (``state_from_rows``).  The one batch
    plant step: ``step`` calls it, and so does the vector env's compiled step (``envs.core``)."""
    n = w.shape[0]
    out = np.empty((6, n))
    for k in range(n):
        out[0, k] = min(max(_at(i_cmd, k), 0.0), _at(i_max, k))
    # the new line is (u, u_hist[0], ..., u_hist[-2]); u_d = Σ_q wts[q] line[j0 + q], summed left to
    # right, one pass per weight (a tuple entry picked once a pass, not once a plant)
    u_d = np.empty(n)
    for q in range(len(wts)):
        src = out[0] if j0 + q == 0 else u_hist[j0 + q - 1]
        wq = wts[q]
        if q == 0:
            for k in range(n):
                u_d[k] = _at(wq, k) * src[k]
        else:
            for k in range(n):
                u_d[k] = u_d[k] + _at(wq, k) * src[k]
    if substeps == 1 and tab is None:
        # step1's parts in two passes: the lags and the field (the exp) for every plant, then the
        # mechanics and the heat; each pass's plants are independent, which a plant's chain of
        # dependent operations is not (~26 µs less at n = 4096; the same operations, bit for bit)
        t_f1 = u_d  # (u_d[k] is read before t_f1[k] is written)
        for k in range(n):
            out[2, k], out[3, k], t_f1[k] = lags_field_k(i[k], m[k], th[k], w[k], u_d[k], _at(K[0], k), _at(K[1], k),
                                                         _at(K[2], k), _at(K[8], k), _at(K[9], k), _at(K[11], k),
                                                         _at(K[12], k), cur, tab)
        for k in range(n):
            vg = _at(K[3], k)
            w1 = heun_k(w[k], torque[k] - vg * w[k], t_f1[k], _at(K[4], k), _at(K[5], k), _at(K[6], k), _at(K[7], k),
                        _at(K[10], k), _at(K[13], k), _at(K[14], k), h)
            out[1, k] = w1
            out[4, k], out[5, k] = thermal_k(w1, th[k], t_f1[k], vg, _at(K[15], k), _at(K[16], k), _at(K[17], k), dt)
        return out
    for k in range(n):
        o = step1(w[k], i[k], m[k], th[k], torque[k], u_d[k], _at(K[0], k), _at(K[1], k), _at(K[2], k),
                  _at(K[3], k), _at(K[4], k), _at(K[5], k), _at(K[6], k), _at(K[7], k), _at(K[8], k), _at(K[9], k),
                  _at(K[10], k), _at(K[11], k), _at(K[12], k), _at(K[13], k), _at(K[14], k), _at(K[15], k),
                  _at(K[16], k), _at(K[17], k), h, substeps, cur, tab, dt)
        for j in range(5):
            out[j + 1, k] = o[j]
    return out


# -- the actuator chain and the thermal state, shared with mrb_gym.plant.road ------------------
def period_constants(p: PlantParams, dt: float, substeps: int) -> tuple:
    """Constants of one control period ``dt`` s split into ``substeps`` (see ``step``):
    ``(d, j0, j1, e_i, e_m, g, viscous_gain, lin, 1/J, ..., field_gain·τ_sat, k_H α_i, coulomb,
    dead-time weights)``."""
    return _period_constants(p, dt, substeps)  # scalar or array arithmetic follows the parameters


def delayed_command(u_hist: tuple, p: PlantParams, i_cmd: Scalar, dt: float, c: tuple, xp) -> tuple:
    """(new delay line, period-average of the delayed command u_d in A) for command ``i_cmd`` A.

    The driver saturates ``i_cmd`` to [0, i_max].  Dead time τ_d = (D + f) dt: over this period
    the delayed ZOH command is u[k−D] for a fraction (1 − f) and u[k−D−1] for f; its
    period-average drives the coil lag.  ``c`` is ``period_constants``' tuple.
    """
    u = xp.minimum(xp.maximum(i_cmd, 0.0), p.i_max)
    hist = (u,) + u_hist[:-1]
    _check_delay_line(u_hist, p, dt, c)
    j0 = c[1]
    w = c[14]  # (1 − f, f) when every sim has the same D; else max(1 − |d − j|, 0) for j = j0..j1
    u_d = w[0] * hist[j0] + w[1] * hist[j0 + 1]
    for k in range(2, len(w)):
        u_d = u_d + w[k] * hist[j0 + k]
    return hist, u_d


def _check_delay_line(u_hist: tuple, p: PlantParams, dt: float, c: tuple) -> None:
    if c[2] >= len(u_hist):
        raise ValueError(f"dead_time {float(np.max(p.dead_time))} s exceeds the state's delay line "
                         f"({len(u_hist) - 2} periods of {dt} s); rebuild the state with initial_state")


def lag_substep(u_d: Scalar, i: Scalar, m: Scalar, e_i: Scalar, e_m: Scalar, g: Scalar) -> tuple:
    """(coil current A, magnetic state A) one substep on: the exact solution of the two cascaded
    first-order lags driven by the constant ``u_d`` A (``e_i``, ``e_m``, ``g`` from ``period_constants``)."""
    di = i - u_d
    return u_d + di * e_i, u_d + di * g + (m - u_d) * e_m


def thermal_step(theta: Scalar, power: Scalar, p: PlantParams, dt: float) -> Scalar:
    """°C, fluid temperature after ``dt`` s dissipating ``power`` W.  Slow (C R ≈ 400 s on the
    rig): explicit Euler over the period is ample."""
    return theta + dt * (power - (theta - p.theta_ambient) / p.thermal_resistance) / p.heat_capacity


def field_constants(c: tuple) -> tuple:
    """(field_gain·τ_sat N·m/Pa·Pa, k_H α_i 1/A) from ``period_constants``' tuple, for the compiled ``field_k``."""
    return c[11], c[12]


def table_from_yield(p: PlantParams, currents: Sequence[float] = tuple(range(9))) -> PlantParams:
    """``p`` switched to the Fig. 4 table model, its six speed-band tables filled from the
    yield-stress curve (torque independent of speed, as the paper assumes).  A starting point
    for replacing the rows with a rig's measured torque-current characteristics."""
    cur = tuple(float(c) for c in currents)
    row = tuple(float(field_torque(c, p.theta_ref, 0.0, p)) for c in cur)
    return p.replace(field_model="table", table_current=cur, table_torque=(row,) * len(TABLE_BANDS_RPM))
