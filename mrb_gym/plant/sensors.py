"""What the rig measures: speed sensor, load cell on a 238 mm arm, coil-current sense.

Pure functions of the true signals and caller-drawn standard-normal noise, so the env,
the vector env and the emulator share them and keep their own seeded RNGs.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .dynamics import PlantState, _ArrayOps, _ScalarOps
from .params import GRAVITY, Scalar, SensorParams


class Measurement(NamedTuple):
    speed: Scalar  # rad/s, measured wheel speed
    torque: Scalar  # N·m, brake torque implied by the load cell (force × arm)
    force: Scalar  # N, load-cell force
    current: Scalar  # A, measured coil current


def measure(state: PlantState, sensors: SensorParams, noise: tuple | None = None) -> Measurement:
    """Sensor readings for ``state``.

    ``noise`` is (z_speed, z_torque, z_current) of standard-normal draws shaped like the
    state fields, or None for noise-free readings.  The load-cell joint clearance is a dead
    band: torques smaller than it are not transmitted to the cell (the paper's explanation
    of the missed small torques).
    """
    xp = _ArrayOps if isinstance(state.omega, np.ndarray) else _ScalarOps  # _ops, inlined (hot path)
    s = sensors
    w, t, i = state.omega, state.torque, state.i_coil
    if noise is not None:
        w = w + s.speed_noise * noise[0]
        i = i + s.current_noise * noise[2]
    if s.speed_quant > 0.0:
        w = xp.rint(w / s.speed_quant) * s.speed_quant  # half to even for floats and arrays alike
    if s.torque_clearance > 0.0:
        t = xp.maximum(t - s.torque_clearance, 0.0)
    if s.torque_offset:  # adding 0.0 changes no reading (bar the sign of a zero): skipped, a batch op saved
        t = t + s.torque_offset
    if noise is not None:
        t = t + s.torque_noise * noise[1]
    return Measurement(w, t, t / s.torque_arm, i)


# -- the sensor-noise draws ---------------------------------------------------------------------
# Standard normals by Box–Muller on float32 uniforms, not numpy's float64 ziggurat: at n = 4096
# readings a step the ziggurat's 3 × 4096 normals took ~130 µs of the ~340 µs a step may take at
# 12 M env-steps/s (measured, docs/results.md), this ~60 µs.  Each reading takes 4 uniforms
# (u_1, u_2, v_1, v_2) and gives r_1 cos φ_1, r_1 sin φ_1, r_2 cos φ_2 with r_j = √(−2 ln(1 − u_j)),
# φ_j = 2π v_j; float32 uniforms bound |z| by √(2 · 24 ln 2) ≈ 5.8 (a 7e-9 tail is lost).
# ln(1 − u) is taken as np.log of 1 − u (exact in float32: u is a multiple of 2^-24), not np.log1p:
# numpy's float32 log is SIMD, its log1p goes through float64 libm (104 against 18 µs at 2 × 4096).
_TWO_PI = np.float32(2.0 * math.pi)
_MINUS_TWO = np.float32(-2.0)
_ONE = np.float32(1.0)


def _box_muller(u: np.ndarray) -> np.ndarray:
    """(3, m) float64 normals from (4, m) float32 uniforms (rows u_1, u_2, v_1, v_2), in float32."""
    r = np.subtract(_ONE, u[0:2])
    np.log(r, out=r)
    r *= _MINUS_TWO
    np.sqrt(r, out=r)
    phi = u[2:4] * _TWO_PI
    z = np.empty((3, u.shape[1]))
    np.multiply(r[0], np.cos(phi[0]), out=z[0])
    np.multiply(r[0], np.sin(phi[0]), out=z[1])
    np.multiply(r[1], np.cos(phi[1]), out=z[2])
    return z


def standard_normals(rng: np.random.Generator, m: int) -> np.ndarray:
    """(3, m) standard-normal draws (speed, torque, current rows) for m readings taken together
    (one step of m sims): 4 m float32 uniforms from ``rng``, rows first."""
    return _box_muller(rng.random((4, m), dtype=np.float32))


def normal_block(rng: np.random.Generator, k: int) -> list:
    """``k`` successive single readings' draws, [z_speed, z_torque, z_current] each: exactly what
    ``k`` calls of ``standard_normals(rng, 1)`` give (one draw of the same uniforms; float32
    numpy math gives the same value for an element whatever the array's length or stride)."""
    return _box_muller(rng.random((k, 4), dtype=np.float32).T).T.tolist()


__all__ = ["Measurement", "measure", "standard_normals", "normal_block", "GRAVITY"]
