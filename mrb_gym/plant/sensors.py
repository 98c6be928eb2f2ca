"""What the rig measures: speed sensor, load cell on a 238 mm arm, coil-current sense.

Pure functions of the true signals and caller-drawn standard-normal noise, so the env,
the vector env and the emulator share them and keep their own seeded RNGs.
"""
from __future__ import annotations

from typing import NamedTuple

from .dynamics import PlantState, _ops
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
    xp = _ops(state.omega)
    s = sensors
    w, t, i = state.omega, state.torque, state.i_coil
    if noise is not None:
        zs, zt, zi = noise
        w = w + s.speed_noise * zs
        t_noise = s.torque_noise * zt
        i = i + s.current_noise * zi
    else:
        t_noise = 0.0
    if s.speed_quant > 0.0:
        w = xp.rint(w / s.speed_quant) * s.speed_quant  # half to even for floats and arrays alike
    if s.torque_clearance > 0.0:
        t = xp.maximum(t - s.torque_clearance, 0.0)
    t = t + s.torque_offset + t_noise
    return Measurement(w, t, t / s.torque_arm, i)


def force_to_torque(force: Scalar, sensors: SensorParams) -> Scalar:
    """N·m from load-cell force in N through the lever arm (rig side of the same conversion)."""
    return force * sensors.torque_arm


__all__ = ["Measurement", "measure", "force_to_torque", "GRAVITY"]
