"""The observation: built from measured signals only, by the env and by the rig loop alike."""
from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ..plant.dynamics import as_row

# Index of each entry of the observation vector, and the scale it is divided by.
SPEED, TARGET, ERROR, ACCEL, LAST_CMD, CURRENT, TORQUE, INTEGRAL = range(8)
NAMES = ("speed", "target", "error", "accel", "last_cmd", "current", "torque", "error_integral")
SPEED_SCALE = 150.0  # rad/s
ERROR_SCALE = 10.0  # rad/s
ACCEL_SCALE = 50.0  # rad/s²
TORQUE_SCALE = 10.0  # N·m
INTEGRAL_SCALE = 2.0  # rad
OBS_DIM = 8
# The error integral z integrates ω − ω_d only while the error is inside the band
# |ω − ω_d| <= max(BAND_REL·ω_d, BAND_MIN) and the last command was not saturated (0 or i_max),
# and is 0 otherwise: no wind-up while the brake is at full current far above the target (the
# classic conditional-integration anti-windup); clamped to ±INTEGRAL_MAX.  With z in the
# observation a policy has integral action of its own: at rest z stops changing only where
# ω = ω_d, whatever the bias of the function it computes (with the last command as its
# integrator instead, a bias of b A is a steady error of b/(k_i dt): 1 mA gives 0.1 rad/s).
BAND_REL = 0.1  # -, of the target
BAND_MIN = 2.0  # rad/s
SATURATED = 0.01  # -, of i_max: a last command this close to 0 or i_max counts as saturated
INTEGRAL_MAX = 10.0  # rad
# Bounds of the Box; entries are clipped to them (a bounded Box keeps SB3's checks quiet).
LOW = np.array([0.0, 0.0, -20.0, -20.0, 0.0, -1.0, -2.0, -5.0], dtype=np.float32)
HIGH = np.array([2.0, 2.0, 20.0, 20.0, 1.0, 2.0, 5.0, 5.0], dtype=np.float32)
_LOW, _HIGH = LOW.tolist(), HIGH.tolist()  # as Python floats, for the n = 1 path
_ENTRIES = range(8)


def integrate_error(z, speed, target, last_cmd, i_scale: float, dt: float, band=None):
    """rad; the error integral after one more period with measured ``speed``, ``target`` (rad/s)
    and the command ``last_cmd`` (A) of the period that led to it (see the rule above).

    Floats (one rig) or arrays of shape (n,) alike.  ``band``: the band half-width
    max(BAND_REL·target, BAND_MIN) in rad/s if the caller keeps it with the target.
    """
    e = speed - target
    lo, hi = SATURATED * i_scale, (1.0 - SATURATED) * i_scale
    if not isinstance(e, np.ndarray):
        if abs(e) > (max(BAND_REL * target, BAND_MIN) if band is None else band) or not lo < last_cmd < hi:
            return 0.0
        return min(max(z + e * dt, -INTEGRAL_MAX), INTEGRAL_MAX)
    if band is None:
        band = np.maximum(BAND_REL * target, BAND_MIN)
    n = len(e)
    return _integrate_n(as_row(z, n), as_row(e, n), as_row(band, n), as_row(last_cmd, n), lo, hi, dt)


@njit(cache=True, error_model="numpy", inline="always")
def integrate_k(z, e, band, last_cmd, lo, hi, dt):
    """``integrate_error``'s rule for one rig (compiled), error ``e`` rad/s."""
    if abs(e) <= band and lo < last_cmd < hi:
        return min(max(z + e * dt, -INTEGRAL_MAX), INTEGRAL_MAX)
    return 0.0


@njit(cache=True, error_model="numpy")
def _integrate_n(z, e, band, last_cmd, lo, hi, dt):
    """``integrate_error``'s rule for n rigs (compiled: the batch's numpy passes took ~30 µs at n = 4096)."""
    out = np.empty(e.shape[0])
    for k in range(e.shape[0]):
        out[k] = integrate_k(z[k], e[k], band[k], last_cmd[k], lo, hi, dt)
    return out


def build_observation(speed, prev_speed, target, last_cmd, current, torque, integral, dt: float,
                      i_scale: float, out: NDArray | None = None) -> NDArray[np.float32]:
    """Observation from measured quantities.

    Parameters
    ----------
    speed, prev_speed : float or ndarray (n,)
        Measured wheel speed now and one control period ago, rad/s.
    target : float or ndarray (n,)
        Target speed, rad/s.
    last_cmd : float or ndarray (n,)
        Coil-current command sent last period (after the driver clip), A.
    current : float or ndarray (n,)
        Measured coil current, A.
    torque : float or ndarray (n,)
        Measured brake torque (load cell × arm), N·m.
    integral : float or ndarray (n,)
        Error integral z, rad (:func:`integrate_error`).
    dt : float
        Control period, s.
    i_scale : float
        Current scale, A (the env's i_max).

    Returns
    -------
    ndarray, float32, shape (8,) or (n, 8)
        ``[ω/150, ω_d/150, (ω − ω_d)/10, (Δω/dt)/50, u/i_max, i/i_max, T/10, z/2]``, clipped to [LOW, HIGH].
    """
    if not isinstance(speed, np.ndarray):
        # n = 1: clamp in Python floats, then one small array (this path sets the single env's
        # speed).  The bounds are float32 values, so clamping before the cast to float32 gives
        # what clamping after it gives.
        vals = [speed / SPEED_SCALE, target / SPEED_SCALE, (speed - target) / ERROR_SCALE,
                (speed - prev_speed) / (dt * ACCEL_SCALE), last_cmd / i_scale, current / i_scale,
                torque / TORQUE_SCALE, integral / INTEGRAL_SCALE]
        for k in _ENTRIES:  # an index loop: half the time of a comprehension over zipped bounds
            if vals[k] < _LOW[k]:
                vals[k] = _LOW[k]
            elif vals[k] > _HIGH[k]:
                vals[k] = _HIGH[k]
        return np.array(vals, dtype=np.float32)
    # n rigs: compiled (the numpy passes took ~80 µs at n = 4096).  Each entry is the float64
    # signal (or difference) cast to float32, times its float32 inverse scale, clipped: the float32
    # arithmetic of the single env's float64 path may differ from it in the last bit.
    n = len(speed)
    obs = _observe_n(as_row(speed, n), as_row(prev_speed, n), as_row(target, n), as_row(last_cmd, n),
                     as_row(current, n), as_row(torque, n), as_row(integral, n), inv_scale(dt, i_scale), LOW, HIGH)
    if out is None:
        return obs
    out[...] = obs
    return out


@njit(cache=True, error_model="numpy", inline="always")
def observe_k(speed, prev, target, last_cmd, current, torque, integral, inv, low, high):
    """One rig's float32 observation entries (``build_observation``), clipped to [low, high]."""
    return (min(max(np.float32(speed) * inv[0], low[0]), high[0]),
            min(max(np.float32(target) * inv[1], low[1]), high[1]),
            min(max(np.float32(speed - target) * inv[2], low[2]), high[2]),
            min(max(np.float32(speed - prev) * inv[3], low[3]), high[3]),
            min(max(np.float32(last_cmd) * inv[4], low[4]), high[4]),
            min(max(np.float32(current) * inv[5], low[5]), high[5]),
            min(max(np.float32(torque) * inv[6], low[6]), high[6]),
            min(max(np.float32(integral) * inv[7], low[7]), high[7]))


@njit(cache=True, error_model="numpy", inline="always")
def store_k(o, k, v):
    """Row k of observations ``o`` (n, 8) from ``observe_k``'s entries."""
    o[k, 0], o[k, 1], o[k, 2], o[k, 3], o[k, 4], o[k, 5], o[k, 6], o[k, 7] = v


@njit(cache=True, error_model="numpy")
def _observe_n(speed, prev, target, last_cmd, current, torque, integral, inv, low, high):
    """(n, 8) float32 observations of n rigs (``build_observation``'s batch)."""
    n = speed.shape[0]
    o = np.empty((n, OBS_DIM), dtype=np.float32)
    for k in range(n):
        store_k(o, k, observe_k(speed[k], prev[k], target[k], last_cmd[k], current[k], torque[k], integral[k], inv, low,
                                high))
    return o


def inv_scale(dt: float, i_scale: float) -> NDArray[np.float32]:
    return np.array([1.0 / SPEED_SCALE, 1.0 / SPEED_SCALE, 1.0 / ERROR_SCALE, 1.0 / (dt * ACCEL_SCALE),
                     1.0 / i_scale, 1.0 / i_scale, 1.0 / TORQUE_SCALE, 1.0 / INTEGRAL_SCALE], dtype=np.float32)


def speeds_from_observation(obs: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """(measured speed, target, error) in rad/s from observations of shape (8,) or (n, 8)."""
    o = np.asarray(obs, dtype=np.float64)
    return o[..., SPEED] * SPEED_SCALE, o[..., TARGET] * SPEED_SCALE, o[..., ERROR] * ERROR_SCALE


class ObservationTracker:
    """The observation's memory (previous speed, error integral) for a loop that reads one sample
    at a time (the rig loop, the identification's closed-loop replay): the same observation as
    ``BatchSim`` gives for the same readings."""

    def __init__(self, dt: float, i_scale: float) -> None:
        self.dt, self.i_scale = float(dt), float(i_scale)
        self.reset()

    def reset(self) -> None:
        self.prev_speed: float | None = None
        self.integral = 0.0

    def __call__(self, speed: float, target: float, last_cmd: float, current: float,
                 torque: float) -> NDArray[np.float32]:
        """Observation from this period's readings (rad/s, A, N·m); call once per period."""
        if self.prev_speed is None:  # first sample: no difference, no integral yet (as at an env reset)
            prev = speed
        else:
            prev = self.prev_speed
            self.integral = integrate_error(self.integral, speed, target, last_cmd, self.i_scale, self.dt)
        self.prev_speed = speed
        return build_observation(speed, prev, target, last_cmd, current, torque, self.integral,
                                 self.dt, self.i_scale)


class DecelFilter:
    """First-order filter of the observation's deceleration entry, row by row:
    a_f ← a_f + β (a − a_f), with a_f = a at an episode's first observation.

    The raw entry is one period's difference of a quantized, noisy speed: on the rig preset it
    scatters by about 8.7 rad/s² around a deceleration of 6-21 rad/s², which hides how hard the
    wheel decelerates, and that is what the release from full braking must follow
    (docs/training.md, round 9); β = 0.25 brings the scatter to about 1.7 rad/s² at a lag of
    (1 − β)/β = 3 periods.  β = 1 is the raw entry.  A policy preprocessing (``agents.exported``'s
    ``accel_filter``, train.py's ``env.accel_filter``), not part of the env's observation, so the
    env, the vector env and the rig loop give the same observation to every policy.
    """

    def __init__(self, beta: float) -> None:
        if isinstance(beta, bool) or not isinstance(beta, (int, float, np.floating)) or not 0.0 < beta <= 1.0:
            raise ValueError(f"accel_filter must be a number in (0, 1] (1: no filter), got {beta!r}")
        self.beta = float(beta)
        self._f: NDArray | None = None  # (n,) filtered entries, in the observation's scale

    def reset(self) -> None:
        """Forget every row (the next call starts each row's filter at its observation)."""
        self._f = None

    def _advance(self, raw: NDArray, start: NDArray | None) -> NDArray:
        """This call's filtered entries (n,), without storing them."""
        if self._f is None or self._f.shape != raw.shape:
            return raw.copy()
        f = self._f + self.beta * (raw - self._f)
        if start is not None:
            f[start] = raw[start]
        return f

    def __call__(self, obs: NDArray, episode_start: NDArray | None = None) -> NDArray:
        """A copy of observations (n, 8) with the deceleration entry filtered; rows marked in
        ``episode_start`` (n,) bool begin again at their own entry."""
        o = np.array(obs, dtype=np.float64 if np.asarray(obs).dtype == np.float64 else np.float32)
        if o.ndim != 2 or o.shape[1] != OBS_DIM:
            raise ValueError(f"accel_filter: observations must have shape (n, {OBS_DIM}), got {np.shape(obs)}")
        start = None
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if start.shape != (o.shape[0],):
                raise ValueError(f"accel_filter: episode_start must have shape ({o.shape[0]},), "
                                 f"got {np.shape(episode_start)}")
        self._f = self._advance(o[:, ACCEL].astype(np.float64), start)
        o[:, ACCEL] = self._f
        return o

    def terminal(self, row: int, obs: NDArray) -> NDArray:
        """Row ``row``'s last observation (8,) of an episode that has just ended, filtered as its
        next call would have filtered it; the state is not changed (SB3's ``terminal_observation``)."""
        o = np.array(obs, dtype=np.float32)
        if self._f is not None:
            o[ACCEL] = self._f[row] + self.beta * (float(o[ACCEL]) - self._f[row])
        return o
