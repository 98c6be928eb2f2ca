"""The rig's Modbus register map: a TOML file shared by the emulator, the client and the probe.

A map names, for every signal, its table (``coil``, ``discrete``, ``input``, ``holding``), 0-based
protocol address, type (``bool``, ``int16``, ``uint16``, ``int32``, ``uint32``, ``float32``,
``float64``), word and byte order (``ABCD``, ``CDAB``, ``BADC``, ``DCBA``), an optional bit of a
16-bit register, and ``scale``/``offset`` to SI units (``SI = raw * scale + offset``).  The shipped
default (``hw_adapter/maps/default.toml``) is the layout below; ``docs/regmap.md`` is the manual.

Default layout (the constants below; a test pins the TOML file to them): one FC 04 read of input
registers 0..14 and one FC 16 write of holding registers 0..3 per tick.
"""
from __future__ import annotations

import difflib
import math
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

# -- the default map's addresses (input registers, FC 04: rig -> controller) ------------------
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

# -- status bits (Reading.status, whatever the map's layout) ----------------------------------
ST_ENABLED = 1 << 0  # driver enabled and following the command
ST_WATCHDOG = 1 << 1  # watchdog expired: no write to HR 0..3 within the timeout, current 0 A
ST_ENABLE_REFUSED = 1 << 2  # enable requested but refused by the rig (interlock, fault)
ST_SENSOR_FAULT = 1 << 3  # the rig knows a sensor is bad (values not to be trusted)

CTRL_ENABLE = 1 << 0

DEFAULT_WATCHDOG = 0.100  # s

MAPS_DIR = Path(__file__).with_name("maps")
DEFAULT_MAP_PATH = MAPS_DIR / "default.toml"

# -- signals ------------------------------------------------------------------------------------
#: Signals the rig produces (the controller reads them), with their SI unit.
READ_SIGNALS = {
    "seq": "-", "rig_time": "s", "speed": "rad/s", "force": "N", "current": "A", "temperature": "°C",
    "applied": "A", "enabled": "-", "watchdog_tripped": "-", "enable_refused": "-", "sensor_fault": "-",
    "watchdog_echo": "s",
}
#: Road-load signals: what a dynamometer that emulates the vehicle computes (or a car measures);
#: ``run --road`` reads them (docs/regmap.md "Road-load signals").  Also read signals.
ROAD_SIGNALS = {
    "vehicle_speed": "m/s",  # the road-load model's vehicle speed (a car: its vehicle-speed estimate)
    "accel": "m/s²",  # longitudinal acceleration dv/dt of the emulated vehicle (negative braking)
    "distance": "m",  # distance the emulated vehicle has travelled since the stop began
}
READ_SIGNALS.update(ROAD_SIGNALS)
#: Signals the controller writes, with their SI unit.
WRITE_SIGNALS = {"command": "A", "enable": "-", "heartbeat": "-", "watchdog": "s", "reset": "-"}
UNITS = {**READ_SIGNALS, **WRITE_SIGNALS}
#: What safety needs: the speed, the command, a way to disable; the torque the policies observe.
REQUIRED = ("speed", "force", "command", "enable")
#: What the supervisor or the loop cannot do when an optional signal is absent.
WITHOUT = {
    "seq": "stale-sample check uses rig_time instead (off if rig_time is absent too)",
    "rig_time": "speed-jump check assumes one control period between samples",
    "current": "no coil-current plausibility check; policies observe the last command instead",
    "temperature": "no over-temperature trip",
    "applied": "applied current not logged",
    "enabled": "enable not confirmed by the rig (assumed granted once written)",
    "watchdog_tripped": "a rig watchdog expiry is not reported",
    "enable_refused": "a refused enable shows only as a timeout",
    "sensor_fault": "the rig cannot flag bad sensors",
    "watchdog_echo": "the watchdog timeout in force is not read back",
    "heartbeat": "the rig's watchdog must be fed by the command writes",
    "watchdog": "the rig's own watchdog timeout ([rig] watchdog_s) is used as stated",
    "reset": "the emulator resets on an enable after a disable only",
    "vehicle_speed": "no road run (run --road needs the vehicle speed)",
    "accel": "a road run differentiates vehicle_speed over the sample interval for the acceleration",
    "distance": "a road run integrates vehicle_speed for the stopping distance",
}
FLAG_BITS = {"enabled": ST_ENABLED, "watchdog_tripped": ST_WATCHDOG, "enable_refused": ST_ENABLE_REFUSED,
             "sensor_fault": ST_SENSOR_FAULT}
BOOL_SIGNALS = frozenset(FLAG_BITS) | {"enable", "reset"}

TYPES = {"bool": 0, "int16": 1, "uint16": 1, "int32": 2, "uint32": 2, "float32": 2, "float64": 4}
_FMT = {"int16": "h", "uint16": "H", "int32": "i", "uint32": "I", "float32": "f", "float64": "d"}
ORDERS = ("ABCD", "CDAB", "BADC", "DCBA")
TABLES = ("coil", "discrete", "input", "holding")
BIT_TABLES = ("coil", "discrete")
WRITABLE = ("coil", "holding")
_SIGNAL_KEYS = ("table", "address", "type", "order", "scale", "offset", "bit")
_TOP_KEYS = ("unit", "name", "rig", "requests", "signals")
MAX_REGS, MAX_BITS = 125, 2000  # Modbus limits of one read request (FC 03/04, FC 01/02)


class MapError(ValueError):
    """A register map that cannot be used; ``str(e)`` is one line naming the file and the signal."""


@dataclass(frozen=True)
class Signal:
    """One mapped signal.

    ``SI value = raw * scale + offset`` (e.g. an int16 speed in 0.01 rad/s: scale 0.01).
    """

    name: str
    table: str  # coil | discrete | input | holding
    address: int  # 0-based protocol address of the first register (or bit)
    type: str = "float32"  # bool | int16 | uint16 | int32 | uint32 | float32 | float64
    order: str = "ABCD"  # word/byte order of multi-register values; ABCD: high word first, big-endian
    scale: float = 1.0  # SI units per raw count
    offset: float = 0.0  # SI value at raw 0
    bit: int | None = None  # bit 0..15 of a 16-bit register holding a flag

    @property
    def nregs(self) -> int:
        """Registers (or bits, for coil/discrete) the signal occupies."""
        return 1 if self.table in BIT_TABLES else TYPES[self.type]

    @property
    def end(self) -> int:
        return self.address + self.nregs  # one past the last

    @property
    def is_flag(self) -> bool:
        return self.table in BIT_TABLES or self.bit is not None

    def decode(self, words) -> float:
        """SI value from the signal's raw registers (bools for coil/discrete), flags as 0.0/1.0."""
        if self.table in BIT_TABLES:
            return 1.0 if words[0] else 0.0
        if self.bit is not None:
            return 1.0 if (int(words[0]) >> self.bit) & 1 else 0.0
        w = list(words)
        if self.order in ("CDAB", "DCBA"):
            w.reverse()
        if self.order in ("BADC", "DCBA"):
            w = [((x & 0xFF) << 8) | (x >> 8) for x in w]
        raw = struct.unpack(">" + _FMT[self.type], struct.pack(f">{len(w)}H", *w))[0]
        return raw * self.scale + self.offset

    def encode(self, value: float) -> list:
        """Raw registers (or ``[bool]``) for the SI ``value``; ValueError if it does not fit the type."""
        if self.table in BIT_TABLES:
            return [bool(value)]
        if self.bit is not None:
            return [(1 << self.bit) if value else 0]
        raw = (float(value) - self.offset) / self.scale
        if self.type.startswith(("int", "uint")):
            if not math.isfinite(raw):
                raise ValueError(f"signal {self.name!r}: {value!r} is not finite")
            raw = int(round(raw))
            bits = 8 * struct.calcsize(_FMT[self.type])
            lo, hi = (0, (1 << bits) - 1) if self.type.startswith("u") else (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
            if not lo <= raw <= hi:
                raise ValueError(f"signal {self.name!r}: {value!r} {UNITS[self.name]} does not fit "
                                 f"{self.type} with scale {self.scale:g} (raw {raw} outside {lo}..{hi})")
        b = struct.pack(">" + _FMT[self.type], raw)
        w = list(struct.unpack(f">{len(b) // 2}H", b))
        if self.order in ("BADC", "DCBA"):
            w = [((x & 0xFF) << 8) | (x >> 8) for x in w]
        if self.order in ("CDAB", "DCBA"):
            w.reverse()
        return w

    def span(self) -> str:
        a = f"{self.table} {self.address}" + (f"..{self.end - 1}" if self.nregs > 1 else "")
        return a + (f" bit {self.bit}" if self.bit is not None else "")


class Request(NamedTuple):
    """One Modbus request of the per-tick plan: a contiguous block of one table."""

    table: str
    address: int
    count: int
    signals: tuple  # the Signals it carries


@dataclass(frozen=True)
class RegisterMap:
    """A validated register map (see the module docstring and ``docs/regmap.md``)."""

    signals: dict  # name -> Signal
    unit: int = 1  # Modbus device id (a URL's ``unit=`` overrides it)
    name: str = "default"
    rig_watchdog: float | None = None  # s, the controller's own fixed watchdog when it has no register
    max_read_gap: int = 0  # unmapped registers a read may span to join two signals into one request
    source: str = "<builtin>"
    reads: tuple = field(default=(), compare=False)  # Requests per tick (computed)
    writes: tuple = field(default=(), compare=False)  # holding-register Requests written every tick

    def has(self, name: str) -> bool:
        return name in self.signals

    def __getitem__(self, name: str) -> Signal:
        return self.signals[name]

    def absent(self) -> list[str]:
        """Optional signals the map leaves out."""
        return [n for n in UNITS if n not in self.signals]

    def limitations(self) -> list[str]:
        """One line per absent optional signal: what the supervisor or the loop then cannot check."""
        road = self.has("vehicle_speed")  # the road-load signals matter only on a road-load rig
        return [f"no {n}: {WITHOUT[n]}" for n in self.absent() if n != "reset" and (road or n not in ROAD_SIGNALS)]

    def write_every_tick(self) -> tuple:
        """Write signals sent every tick (command, heartbeat, and enable if it is a holding register)."""
        return tuple(s for n in ("command", "enable", "heartbeat") if (s := self.signals.get(n))
                     and s.table == "holding")

    def check_command_range(self, i_max: float) -> None:
        """MapError unless the command signal represents 0..i_max A."""
        s = self.signals["command"]
        for v in (0.0, i_max):
            try:
                s.encode(v)
            except ValueError as e:
                raise MapError(f"map {self.source}: {e}") from None


def _plan(sigs: list[Signal], max_gap: int, readonly_only: bool) -> tuple:
    """Group signals of one table into contiguous requests (gaps up to ``max_gap`` registers)."""
    out: list[Request] = []
    limit = MAX_BITS if sigs and sigs[0].table in BIT_TABLES else MAX_REGS
    cur: list[Signal] = []
    start = end = 0
    for s in sorted(sigs, key=lambda s: (s.address, s.bit or 0)):
        if cur and s.address - end <= max_gap and max(end, s.end) - start <= limit:
            cur.append(s)
            end = max(end, s.end)
            continue
        if cur:
            out.append(Request(cur[0].table, start, end - start, tuple(cur)))
        cur, start, end = [s], s.address, s.end
    if cur:
        out.append(Request(cur[0].table, start, end - start, tuple(cur)))
    return tuple(out)


def _nearest(word: str, choices) -> str:
    m = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_keys(d, keys, where: str, err) -> None:
    """``where`` must be a table whose keys are all in ``keys`` (an unknown one is named, with a suggestion)."""
    if not isinstance(d, dict):
        raise err(f"{where}: expected a table")
    for k in d:
        if k not in keys:
            raise err(f"{where}: unknown key {k!r}{_nearest(k, keys)}")


def _parse_header(data, err) -> tuple[int, float | None, int]:
    """(unit, the rig's own watchdog s or None, max read gap) of a map's top-level tables."""
    if not isinstance(data, dict):
        raise err("expected a table of keys")
    for k in data:
        if k not in _TOP_KEYS:
            raise err(f"unknown key {k!r}{_nearest(k, _TOP_KEYS)}")
    unit = data.get("unit", 1)
    if not (_is_int(unit) and 0 <= unit <= 247):
        raise err(f"unit must be an integer device id in 0..247, got {unit!r}")
    rig, req = data.get("rig", {}), data.get("requests", {})
    _check_keys(rig, ("watchdog_s",), "[rig]", err)
    _check_keys(req, ("max_read_gap",), "[requests]", err)
    wd = rig.get("watchdog_s")
    if wd is not None and not (_is_number(wd) and 0 < wd <= 65.535):
        raise err(f"[rig] watchdog_s must be in (0, 65.535] s, got {wd!r}")
    gap = req.get("max_read_gap", 0)
    if not (_is_int(gap) and 0 <= gap <= MAX_REGS):
        raise err(f"[requests] max_read_gap must be an integer in 0..{MAX_REGS}, got {gap!r}")
    return unit, wd, gap


def parse_map(data: dict, source: str = "<dict>") -> RegisterMap:
    """Validate a map given as a dict (the parsed TOML); raise :class:`MapError` naming the signal."""
    def err(msg: str) -> MapError:
        return MapError(f"map {source}: {msg}")

    unit, wd, gap = _parse_header(data, err)
    raw = data.get("signals")
    if not isinstance(raw, dict) or not raw:
        raise err("no [signals.*] tables")
    sigs: dict[str, Signal] = {}
    for name, d in raw.items():
        if name not in UNITS:
            raise err(f"unknown signal {name!r}{_nearest(name, UNITS)}")
        sigs[name] = _parse_signal(name, d, err)
    for name in REQUIRED:
        if name not in sigs:
            raise err(f"signal {name!r} is required (safety needs speed, force, command and enable) but missing")
    if "watchdog" not in sigs and wd is None:
        raise err("no 'watchdog' signal and no [rig] watchdog_s: state the rig controller's own watchdog "
                  "timeout, or the run cannot rely on one")
    _check_overlaps(list(sigs.values()), err)
    reads = []
    for t in TABLES:
        reads += _plan([s for s in sigs.values() if s.table == t and s.name in READ_SIGNALS], gap, True)
    hold = [s for n in ("command", "enable", "heartbeat") if (s := sigs.get(n)) and s.table == "holding"]
    return RegisterMap(signals=sigs, unit=unit, name=str(data.get("name", Path(source).stem)),
                       rig_watchdog=None if wd is None else float(wd), max_read_gap=gap, source=source,
                       reads=tuple(reads), writes=tuple(_plan(hold, 0, False)))


def _signal_table_type(name: str, d: dict, err) -> tuple[str, str]:
    table = d.get("table")
    if table not in TABLES:
        raise err(f"signal {name!r}: table must be one of {list(TABLES)}, got {table!r}")
    if name in WRITE_SIGNALS and table not in WRITABLE:
        raise err(f"signal {name!r}: the controller writes it, so its table must be coil or holding, not {table}")
    default_type = "bool" if table in BIT_TABLES else ("uint16" if name in BOOL_SIGNALS else "float32")
    typ = d.get("type", default_type)
    if typ not in TYPES:
        raise err(f"signal {name!r}: type must be one of {list(TYPES)}, got {typ!r}")
    if (typ == "bool") != (table in BIT_TABLES):
        raise err(f"signal {name!r}: type {typ} does not fit the {table} table "
                  f"({'bool only' if table in BIT_TABLES else 'registers hold int16..float64'})")
    return table, typ


def _signal_bit(name: str, d: dict, table: str, typ: str, err) -> int | None:
    bit = d.get("bit")
    if bit is not None:
        if table in BIT_TABLES or typ not in ("uint16", "int16"):
            raise err(f"signal {name!r}: bit applies only to a 16-bit input or holding register")
        if not (_is_int(bit) and 0 <= bit <= 15):
            raise err(f"signal {name!r}: bit must be 0..15, got {bit!r}")
    if name in BOOL_SIGNALS and table not in BIT_TABLES and bit is None:
        raise err(f"signal {name!r} is a flag: give the bit of the register (bit = 0..15) or use a coil/discrete")
    if name not in BOOL_SIGNALS and (table in BIT_TABLES or bit is not None):
        raise err(f"signal {name!r} is a value in {UNITS[name]}, not a flag: map it to an input or holding register")
    return bit


def _parse_signal(name: str, d, err) -> Signal:
    _check_keys(d, _SIGNAL_KEYS, f"signal {name!r}", err)
    table, typ = _signal_table_type(name, d, err)
    addr = d.get("address")
    if not _is_int(addr):
        raise err(f"signal {name!r}: address must be an integer, got {addr!r}")
    n = 1 if table in BIT_TABLES else TYPES[typ]
    if not (0 <= addr and addr + n - 1 <= 0xFFFF):
        raise err(f"signal {name!r}: address {addr} out of range (0..{0x10000 - n} for {typ})")
    order = d.get("order", "ABCD")
    if order not in ORDERS:
        raise err(f"signal {name!r}: order must be one of {list(ORDERS)}, got {order!r}")
    bit = _signal_bit(name, d, table, typ, err)
    scale, offset = d.get("scale", 1.0), d.get("offset", 0.0)
    for k, v in (("scale", scale), ("offset", offset)):
        if not _is_number(v):
            raise err(f"signal {name!r}: {k} must be a finite number, got {v!r}")
    if scale == 0:
        raise err(f"signal {name!r}: scale must not be 0")
    return Signal(name, table, addr, typ, order, float(scale), float(offset), bit)


def _check_overlaps(sigs: list[Signal], err) -> None:
    for i, a in enumerate(sigs):
        for b in sigs[i + 1:]:
            if a.table != b.table or a.end <= b.address or b.end <= a.address:
                continue
            same_reg_bits = (a.bit is not None and b.bit is not None and a.address == b.address
                             and a.bit != b.bit)
            if not same_reg_bits:
                raise err(f"signal {b.name!r} ({b.span()}) overlaps signal {a.name!r} ({a.span()})")


def load_map(path: "str | Path | None" = None) -> RegisterMap:
    """The register map in TOML file ``path`` (None: the shipped default); MapError if invalid."""
    p = DEFAULT_MAP_PATH if path is None else Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise MapError(f"map {p}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise MapError(f"map {p}: not valid TOML: {e}") from None
    return parse_map(data, str(p))


_DEFAULT: RegisterMap | None = None


def default_map() -> RegisterMap:
    """The shipped default map (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_map(None)
    return _DEFAULT


# -- the default map's codec (emulator peer benchmark, tests) -----------------------------------
class Sample(NamedTuple):
    """The decoded input block (SI units, rig clock in µs)."""

    seq: int  # -, sequence counter
    time_us: int  # µs, rig clock at sampling
    speed: float  # rad/s
    force: float  # N
    current: float  # A
    temperature: float  # °C
    applied: float  # A, current set-point applied by the driver
    status: int  # status bits
    watchdog_ms: int  # ms


def f32_regs(x: float) -> tuple[int, int]:
    """Two registers (high word first) holding ``x`` as IEEE-754 float32."""
    hi, lo = struct.unpack(">HH", struct.pack(">f", x))
    return hi, lo


def regs_f32(hi: int, lo: int) -> float:
    """The float32 held in two registers (high word first)."""
    return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]


def sample_values(s: Sample) -> dict[str, float]:
    """The read signals of ``s`` in SI units (flags 0/1), keyed by signal name."""
    v = {"seq": s.seq & 0xFFFF, "rig_time": (s.time_us & 0xFFFFFFFF) * 1e-6, "speed": s.speed, "force": s.force,
         "current": s.current, "temperature": s.temperature, "applied": s.applied,
         "watchdog_echo": s.watchdog_ms / 1000.0}
    v.update({n: 1.0 if s.status & b else 0.0 for n, b in FLAG_BITS.items()})
    return v


def encode_inputs(s: Sample, m: RegisterMap | None = None) -> list[int]:
    """Input registers 0..IR_COUNT-1 of the default map for ``s``."""
    m = m or default_map()
    regs = [0] * IR_COUNT
    for name, val in sample_values(s).items():
        sig = m.signals[name]
        for j, w in enumerate(sig.encode(val)):
            regs[sig.address + j] |= w
    return regs


def decode_inputs(regs, m: RegisterMap | None = None) -> Sample:
    """``Sample`` from the default map's ``IR_COUNT`` input registers; a wrong length is a malformed frame."""
    if len(regs) != IR_COUNT:
        raise ValueError(f"malformed input block: expected {IR_COUNT} registers, got {len(regs)}")
    m = m or default_map()
    v = {n: m.signals[n].decode(regs[m.signals[n].address:m.signals[n].end]) for n in READ_SIGNALS
         if n not in ROAD_SIGNALS}
    status = sum(b for n, b in FLAG_BITS.items() if v[n])
    return Sample(int(v["seq"]), int(round(v["rig_time"] * 1e6)), v["speed"], v["force"], v["current"],
                  v["temperature"], v["applied"], status, int(round(v["watchdog_echo"] * 1000)))


def encode_command(command: float, enable: bool, heartbeat: int) -> list[int]:
    """Default map's holding registers 0..3 for one tick: command (A), control word, heartbeat counter."""
    hi, lo = f32_regs(command)
    return [hi, lo, CTRL_ENABLE if enable else 0, heartbeat & 0xFFFF]
