"""The rig's Modbus register map: one definition shared by the emulator and the client.

All addresses are 0-based protocol (wire) addresses.  32-bit values are IEEE-754 float32 or
uint32, high word first (big-endian word order, "ABCD").  The loop reads the whole input block
(``IR_COUNT`` registers, function code 04) and writes the whole command block (``HR_COUNT``
registers, function code 16) once per tick; see README.md, "Register map", for the table.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

# -- input registers (FC 04, read-only: rig -> controller) ----------------------------------
IR_SEQ = 0  # uint16, sample sequence counter, +1 per new sensor sample, wraps at 65536
IR_TIME = 1  # uint32 (2 regs), µs since rig start at which the sample was taken, wraps
IR_SPEED = 3  # float32, wheel speed, rad/s
IR_FORCE = 5  # float32, load-cell force, N (torque = force × 0.238 m arm, computed by the client)
IR_CURRENT = 7  # float32, measured coil current, A
IR_TEMP = 9  # float32, coil temperature, °C
IR_APPLIED = 11  # float32, current set-point the driver applies now (after enable/watchdog), A
IR_STATUS = 13  # uint16, status bits (ST_*)
IR_WDT_ECHO = 14  # uint16, watchdog timeout in force, ms
IR_COUNT = 15

# -- holding registers (FC 03 read, FC 16 write: controller -> rig) --------------------------
HR_COMMAND = 0  # float32, coil-current command, A (the rig clips to 0..i_max)
HR_CONTROL = 2  # uint16, bit 0: enable request (0 = disable, current forced to 0 A)
HR_HEARTBEAT = 3  # uint16, counter the controller increments every tick
HR_WDT = 4  # uint16, watchdog timeout, ms (0: keep the default 100 ms)
HR_COUNT = 5
HR_WRITE_COUNT = 4  # the per-tick write covers HR 0..3 (command, control, heartbeat)

# -- status bits (IR_STATUS) -----------------------------------------------------------------
ST_ENABLED = 1 << 0  # driver enabled and following the command
ST_WATCHDOG = 1 << 1  # watchdog expired: no write to HR 0..3 within the timeout, current 0 A
ST_ENABLE_REFUSED = 1 << 2  # enable requested but refused by the rig (interlock, fault)
ST_SENSOR_FAULT = 1 << 3  # the rig knows a sensor is bad (values not to be trusted)

CTRL_ENABLE = 1 << 0

DEFAULT_WATCHDOG = 0.100  # s


def f32_regs(x: float) -> tuple[int, int]:
    """Two registers (high word first) holding ``x`` as IEEE-754 float32."""
    hi, lo = struct.unpack(">HH", struct.pack(">f", x))
    return hi, lo


def regs_f32(hi: int, lo: int) -> float:
    """The float32 held in two registers (high word first)."""
    return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]


class Sample(NamedTuple):
    """The decoded input block (SI units)."""

    seq: int  # -, sequence counter
    time_us: int  # µs, rig clock at sampling
    speed: float  # rad/s
    force: float  # N
    current: float  # A
    temperature: float  # °C
    applied: float  # A, current set-point applied by the driver
    status: int  # status bits
    watchdog_ms: int  # ms


_IR = struct.Struct(">HIfffffHH")  # 15 registers, big-endian words, high word first
assert _IR.size == 2 * IR_COUNT


def encode_inputs(s: Sample) -> list[int]:
    """Register values (uint16) of the input block for ``s``."""
    raw = _IR.pack(s.seq & 0xFFFF, s.time_us & 0xFFFFFFFF, s.speed, s.force, s.current,
                   s.temperature, s.applied, s.status & 0xFFFF, s.watchdog_ms & 0xFFFF)
    return list(struct.unpack(f">{IR_COUNT}H", raw))


def decode_inputs(regs) -> Sample:
    """``Sample`` from the ``IR_COUNT`` input registers; a wrong length is a malformed frame."""
    if len(regs) != IR_COUNT:
        raise ValueError(f"malformed input block: expected {IR_COUNT} registers, got {len(regs)}")
    return Sample(*_IR.unpack(struct.pack(f">{IR_COUNT}H", *regs)))


def encode_command(command: float, enable: bool, heartbeat: int) -> list[int]:
    """Registers HR 0..3 for one tick: command (A), control word, heartbeat counter."""
    hi, lo = f32_regs(command)
    return [hi, lo, CTRL_ENABLE if enable else 0, heartbeat & 0xFFFF]
