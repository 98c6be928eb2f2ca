"""The observation: built from measured signals only, by the env and by the rig loop alike."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

# Index of each entry of the observation vector, and the scale it is divided by.
SPEED, TARGET, ERROR, ACCEL, LAST_CMD, CURRENT, TORQUE = range(7)
NAMES = ("speed", "target", "error", "accel", "last_cmd", "current", "torque")
SPEED_SCALE = 150.0  # rad/s
ERROR_SCALE = 10.0  # rad/s
ACCEL_SCALE = 50.0  # rad/s²
TORQUE_SCALE = 10.0  # N·m
OBS_DIM = 7
# Bounds of the Box; entries are clipped to them (a bounded Box keeps SB3's checks quiet).
LOW = np.array([0.0, 0.0, -20.0, -20.0, 0.0, -1.0, -2.0], dtype=np.float32)
HIGH = np.array([2.0, 2.0, 20.0, 20.0, 1.0, 2.0, 5.0], dtype=np.float32)


def build_observation(speed, prev_speed, target, last_cmd, current, torque, dt: float,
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
    dt : float
        Control period, s.
    i_scale : float
        Current scale, A (the env's i_max).

    Returns
    -------
    ndarray, float32, shape (7,) or (n, 7)
        ``[ω/150, ω_d/150, (ω − ω_d)/10, (Δω/dt)/50, u/i_max, i/i_max, T/10]``, clipped to [LOW, HIGH].
    """
    if not isinstance(speed, np.ndarray):
        # n = 1: clamp in Python, one small array (this path sets the single env's speed)
        vals = (speed / SPEED_SCALE, target / SPEED_SCALE, (speed - target) / ERROR_SCALE,
                (speed - prev_speed) / (dt * ACCEL_SCALE), last_cmd / i_scale, current / i_scale,
                torque / TORQUE_SCALE)
        o = np.array(vals, dtype=np.float32)
        np.minimum(o, HIGH, out=o)
        return np.maximum(o, LOW, out=o)
    # rows of a (7, n) float32 block are contiguous: fill, scale and clip there, then one
    # transposing copy to (n, 7) (about half the cost of strided column writes)
    rows = np.empty((OBS_DIM, len(speed)), dtype=np.float32)
    rows[SPEED] = speed
    rows[TARGET] = target
    np.subtract(speed, target, out=rows[ERROR], casting="same_kind")
    np.subtract(speed, prev_speed, out=rows[ACCEL], casting="same_kind")
    rows[LAST_CMD] = last_cmd
    rows[CURRENT] = current
    rows[TORQUE] = torque
    rows *= _inv_scale(dt, i_scale)[:, None]
    np.minimum(rows, HIGH[:, None], out=rows)
    np.maximum(rows, LOW[:, None], out=rows)
    if out is None:
        return rows.T.copy()
    out[...] = rows.T
    return out


def _inv_scale(dt: float, i_scale: float) -> NDArray[np.float32]:
    return np.array([1.0 / SPEED_SCALE, 1.0 / SPEED_SCALE, 1.0 / ERROR_SCALE, 1.0 / (dt * ACCEL_SCALE),
                     1.0 / i_scale, 1.0 / i_scale, 1.0 / TORQUE_SCALE], dtype=np.float32)


def speeds_from_observation(obs: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """(measured speed, target, error) in rad/s from observations of shape (7,) or (n, 7)."""
    o = np.asarray(obs, dtype=np.float64)
    return o[..., SPEED] * SPEED_SCALE, o[..., TARGET] * SPEED_SCALE, o[..., ERROR] * ERROR_SCALE
