"""What the rig measures: speed sensor, load cell on a 238 mm arm, coil-current sense.

Pure functions of the true signals and caller-drawn standard-normal noise, so the env,
the vector env and the emulator share them and keep their own seeded RNGs.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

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
    s = sensors
    w, t, i = state.omega, state.torque, state.i_coil
    if type(w) is np.ndarray and w.ndim == 1 and type(t) is np.ndarray and type(i) is np.ndarray:
        # n readings: compiled (as numpy passes they took ~27 µs at n = 4096); the same operations
        z0, z1, z2 = (w, w, w) if noise is None else (_row(noise[0], w), _row(noise[1], w), _row(noise[2], w))
        return Measurement(*_measure_n(w, t, i, z0, z1, z2, noise is not None, *sensor_constants(s)))
    xp = _ArrayOps if isinstance(w, np.ndarray) else _ScalarOps  # _ops, inlined (hot path)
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


def _row(z, like: np.ndarray) -> np.ndarray:
    return z if type(z) is np.ndarray and z.shape == like.shape else np.broadcast_to(np.asarray(z, float), like.shape)


@njit(cache=True, error_model="numpy", inline="always")
def measure_k(w, t, i, z0, z1, z2, noisy, sn, cn, tn, q, clr, off, arm):
    """``measure`` of one reading (compiled): (speed rad/s, torque N·m, force N, current A)."""
    if noisy:
        w = w + sn * z0
        i = i + cn * z2
    if q > 0.0:
        w = np.rint(w / q) * q
    if clr > 0.0:
        t = max(t - clr, 0.0)
    if off:
        t = t + off
    if noisy:
        t = t + tn * z1
    return w, t, t / arm, i


@njit(cache=True, error_model="numpy")
def _measure_n(omega, torque, i_coil, z0, z1, z2, noisy, sn, cn, tn, q, clr, off, arm):
    """``measure`` of n readings: (speed, torque, force, current) arrays (n,)."""
    n = omega.shape[0]
    out = np.empty((4, n))
    for k in range(n):
        out[0, k], out[1, k], out[2, k], out[3, k] = measure_k(omega[k], torque[k], i_coil[k], z0[k], z1[k], z2[k],
                                                               noisy, sn, cn, tn, q, clr, off, arm)
    return out[0], out[1], out[2], out[3]


def sensor_constants(s: SensorParams) -> tuple:
    """``measure_k``'s sensor arguments after ``noisy``: (σ_speed, σ_current, σ_torque, speed
    resolution, clearance, offset, arm)."""
    return (s.speed_noise, s.current_noise, s.torque_noise, s.speed_quant, s.torque_clearance, s.torque_offset,
            s.torque_arm)


# -- the sensor-noise draws ---------------------------------------------------------------------
# Standard normals by Box–Muller on table values, one 64-bit word of the generator per reading:
# bits 0-15 and 28-43 pick the radii r = √(−2 ln u) at u = (a + ½)/2^16, bits 16-27 and 44-55 the
# angles φ = 2π (b + ½)/2^12, and the reading's draws are r_1 cos φ_1, r_1 sin φ_1, r_2 cos φ_2.
# At n = 4096 readings a step the earlier float32 Box–Muller (4 uniforms and 7 transcendentals a
# reading) took ~112 µs of the ~340 µs a step may take at 12 M env-steps/s, this ~30 µs (measured,
# docs/environment.md).  What the tables cost: |z| ≤ 4.854 (a normal passes it 1.2e-6 of the
# time), the variance is 1 − 5e-6, and each angle is one of 4096; for sensor noise on a quantized
# speed sensor none of it shows.
_BITS_R, _BITS_PHI = 16, 12
_RADIUS = np.sqrt(-2.0 * np.log((np.arange(2 ** _BITS_R) + 0.5) / 2 ** _BITS_R))
_PHI = 2.0 * math.pi * (np.arange(2 ** _BITS_PHI) + 0.5) / 2 ** _BITS_PHI
_COS, _SIN = np.cos(_PHI), np.sin(_PHI)


@njit(cache=True, inline="always")
def normals_k(x, radius, cos, sin):
    """(z_speed, z_torque, z_current) of one reading from its 64-bit word ``x`` (the rule above)."""
    r1 = radius[x & np.uint64(0xFFFF)]
    b = (x >> np.uint64(16)) & np.uint64(0xFFF)
    return r1 * cos[b], r1 * sin[b], radius[(x >> np.uint64(28)) & np.uint64(0xFFFF)] * cos[(x >> np.uint64(44)) & np.uint64(0xFFF)]


@njit(cache=True)
def _normals_n(words, radius, cos, sin):
    z = np.empty((3, words.shape[0]))
    for k in range(words.shape[0]):
        z[0, k], z[1, k], z[2, k] = normals_k(words[k], radius, cos, sin)
    return z


#: ``normals_k``'s tables (radius, cos, sin), for kernels that draw a reading's normals from its word
NOISE_TABLES = (_RADIUS, _COS, _SIN)


def normals_from_words(words: np.ndarray) -> np.ndarray:
    """(3, m) standard normals of m readings from their 64-bit words (uint64 (m,))."""
    return _normals_n(np.ascontiguousarray(words), _RADIUS, _COS, _SIN)


def noise_words(rng: np.random.Generator, m: int) -> np.ndarray:
    """The m 64-bit words of m readings' noise (uint64 (m,)): ``rng``'s next raw outputs."""
    return rng.bit_generator.random_raw(m)


def standard_normals(rng: np.random.Generator, m: int) -> np.ndarray:
    """(3, m) standard-normal draws (speed, torque, current rows) for m readings taken together
    (one step of m sims): one 64-bit word of ``rng`` per reading."""
    return normals_from_words(noise_words(rng, m))


def normal_block(rng: np.random.Generator, k: int) -> list:
    """``k`` successive single readings' draws, [z_speed, z_torque, z_current] each: exactly what
    ``k`` calls of ``standard_normals(rng, 1)`` give (one word per reading, in order)."""
    return standard_normals(rng, k).T.tolist()


__all__ = ["Measurement", "measure", "standard_normals", "normal_block", "GRAVITY"]
