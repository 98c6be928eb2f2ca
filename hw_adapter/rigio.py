"""The rig I/O protocol the control loop talks to, independent of the field bus.

A backend (``hw_adapter.modbus``) implements :class:`RigIO`; ``hw_adapter.connect.open_rig`` picks
one from a URL (above the backends, so this protocol imports none of them).  Errors a user can act on
are :class:`RigError` with a one-line message.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Protocol


class RigError(Exception):
    """A rig problem to report to the user as one line (bad URL, unreachable, malformed frame)."""


class RigConnectionError(RigError):
    """The rig stopped answering or the link was lost."""


class Reading(NamedTuple):
    """One measurement from the rig, in SI units.

    ``torque`` is ``force`` (N) times the load-cell arm (m), as in the simulation's
    ``SensorParams.torque_arm``.
    """

    seq: int  # -, rig sample sequence counter (wraps; the rig clock in µs if the map has no counter, -1 if neither)
    time_us: int  # µs, rig clock at sampling (uint32, wraps)
    speed: float  # rad/s, wheel speed
    force: float  # N, load-cell force
    torque: float  # N·m, brake torque implied by the force
    current: float  # A, measured coil current (NaN if the register map has none)
    temperature: float  # °C, coil temperature (NaN if the register map has none)
    applied: float  # A, current set-point the rig applies now (NaN if the register map has none)
    status: int  # status bits (hw_adapter.regmap.ST_*)
    watchdog_ms: int  # ms, watchdog timeout in force on the rig
    # the road-load signals of a dynamometer that emulates the vehicle (NaN if the map has none)
    vehicle_speed: float = math.nan  # m/s, the emulated vehicle's speed (a car: its estimate)
    accel: float = math.nan  # m/s², its longitudinal acceleration dv/dt
    distance: float = math.nan  # m, the distance it has travelled since the run started


class RigIO(Protocol):
    """What the control loop needs from a rig."""

    url: str

    def connect(self) -> None:
        """Open the link; :class:`RigError` if the rig cannot be reached."""

    def read(self) -> Reading:
        """The latest measurement."""

    def write(self, command: float, enable: bool) -> None:
        """Command ``command`` A with the driver enabled or not; also feeds the rig's watchdog."""

    def heartbeat(self) -> None:
        """Feed the rig's watchdog without changing the command."""

    def set_watchdog(self, timeout: float) -> None:
        """Rig watchdog timeout, s."""

    def safe_stop(self) -> bool:
        """Command 0 A and disable; True if the rig acknowledged.  Never raises."""

    def close(self) -> None:
        """Close the link.  Never raises."""
