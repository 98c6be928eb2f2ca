"""Modbus TCP and Modbus RTU backend of :class:`hw_adapter.rigio.RigIO` (pymodbus 3.16, pyserial).

The register layout comes from a :class:`hw_adapter.regmap.RegisterMap` (default: the shipped
``default.toml``).  Per tick the loop costs the map's read requests (``RegisterMap.reads``; one
FC 04 of 15 input registers with the default map) and its write requests (``RegisterMap.writes``;
one FC 16 of holding registers 0..3).  An enable on a coil is written only when it changes.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from . import regmap as rm
from .rigio import Reading, RigConnectionError, RigError

# pymodbus logs every failed request at ERROR level; the loop reports failures itself, as one line.
logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


@dataclass(frozen=True)
class RigURL:
    """A parsed rig URL."""

    kind: str  # "tcp" or "rtu"
    host: str = ""  # tcp
    port: int = 502  # tcp
    device: str = ""  # rtu: serial device path
    baud: int = 115200  # rtu, bit/s
    unit: int | None = None  # Modbus device id (None: the register map's)
    text: str = ""


def parse_url(url: str) -> RigURL:
    """Parse ``modbus-tcp://HOST:PORT[?unit=N]`` or ``modbus-rtu:///dev/PATH?baud=B&unit=N``.

    Raises
    ------
    RigError
        One line naming what is wrong with the URL.
    """
    if not isinstance(url, str) or "://" not in url:
        raise RigError(f"bad rig URL {url!r}: expected modbus-tcp://HOST:PORT or "
                       "modbus-rtu:///dev/DEVICE?baud=115200&unit=1")
    u = urlsplit(url)
    try:
        q = {k: v[-1] for k, v in parse_qs(u.query, strict_parsing=bool(u.query)).items()}
    except ValueError:
        raise RigError(f"bad rig URL {url!r}: malformed query {u.query!r}") from None
    allowed = {"modbus-tcp": {"unit"}, "modbus-rtu": {"unit", "baud"}}
    if u.scheme not in allowed:
        raise RigError(f"bad rig URL {url!r}: unknown scheme {u.scheme!r} (use modbus-tcp or modbus-rtu)")
    extra = set(q) - allowed[u.scheme]
    if extra:
        raise RigError(f"bad rig URL {url!r}: unknown parameter(s) {sorted(extra)}")

    def _int(name: str, default: int, lo: int, hi: int) -> int:
        try:
            v = int(q.get(name, default))
        except ValueError:
            raise RigError(f"bad rig URL {url!r}: {name} must be an integer, got {q[name]!r}") from None
        if not lo <= v <= hi:
            raise RigError(f"bad rig URL {url!r}: {name} must be in {lo}..{hi}, got {v}")
        return v

    unit = _int("unit", 1, 0, 247) if "unit" in q else None
    if u.scheme == "modbus-tcp":
        if not u.hostname:
            raise RigError(f"bad rig URL {url!r}: missing host (modbus-tcp://HOST:PORT)")
        try:
            port = u.port if u.port is not None else 502
        except ValueError:
            raise RigError(f"bad rig URL {url!r}: port must be an integer in 0..65535") from None
        if u.path not in ("", "/"):
            raise RigError(f"bad rig URL {url!r}: unexpected path {u.path!r}")
        return RigURL("tcp", host=u.hostname, port=port, unit=unit, text=url)
    if u.netloc:
        raise RigError(f"bad rig URL {url!r}: use three slashes, modbus-rtu:///dev/ttyUSB0")
    if not u.path or u.path == "/":
        raise RigError(f"bad rig URL {url!r}: missing serial device path")
    baud = _int("baud", 115200, 300, 4_000_000)
    return RigURL("rtu", device=u.path, baud=baud, unit=unit, text=url)


_READ_FC = {"coil": "read_coils", "discrete": "read_discrete_inputs", "input": "read_input_registers",
            "holding": "read_holding_registers"}


class ModbusRig:
    """A rig reached over Modbus TCP or RTU, laid out by a register map.

    Parameters
    ----------
    url : RigURL
        Parsed address (:func:`parse_url`).
    torque_arm : float
        Load-cell lever arm, m (the rig reports force; torque = force × arm).
    timeout : float
        Answer timeout per request, s.  No retries: a late answer is a fault, not a retry.
    regmap : RegisterMap or None
        Register layout (None: the shipped default).
    """

    def __init__(self, url: RigURL, torque_arm: float = 0.238, timeout: float = 0.05,
                 regmap: "rm.RegisterMap | None" = None) -> None:
        self.spec, self.url = url, url.text
        self.map = regmap or rm.default_map()
        self.unit = url.unit if url.unit is not None else self.map.unit
        self.torque_arm, self.timeout = float(torque_arm), float(timeout)
        self._hb = 0
        self._client = None
        self._enable_sent: bool | None = None  # last enable value written (coil enables: on change only)
        self._wdt_sent: float | None = None
        self._seq_key = "seq" if self.map.has("seq") else ("rig_time" if self.map.has("rig_time") else None)

    def connect(self, check: bool = True) -> None:
        """Open the link; with ``check``, read once so a silent rig fails here (RigError)."""
        from pymodbus.client import ModbusSerialClient, ModbusTcpClient
        from pymodbus.framer import FramerType

        s = self.spec
        if s.kind == "tcp":
            c = ModbusTcpClient(s.host, port=s.port, timeout=self.timeout, retries=0,
                                reconnect_delay=0.0)
        else:
            c = ModbusSerialClient(s.device, framer=FramerType.RTU, baudrate=s.baud, timeout=self.timeout,
                                   retries=0, reconnect_delay=0.0)
        try:
            ok = c.connect()
        except Exception as e:  # pyserial raises on a missing device
            ok = False
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
        else:
            why = "connection refused or device missing"
        if not ok:
            c.close()
            where = f"{s.host}:{s.port}" if s.kind == "tcp" else s.device
            raise RigError(f"rig unreachable at {where} ({self.url}): {why}")
        self._client = c
        if not check:
            return
        # an RTU link has no connection: ask once so a silent line fails here, not in the loop
        try:
            self.read()
        except RigConnectionError as e:
            self.close()
            raise RigError(f"rig at {self.url} does not answer: {e}") from None

    def _check(self, rr, what: str):
        if rr.isError():
            raise RigConnectionError(f"rig returned a Modbus exception to {what}: {rr}")
        return rr

    def read_request(self, q: rm.Request) -> list:
        """Raw registers (or bools) of one planned read request; RigConnectionError names its signals."""
        if self._client is None:
            raise RigConnectionError("rig not connected")
        what = f"the read of {q.table} {q.address}..{q.address + q.count - 1} ({', '.join(s.name for s in q.signals)})"
        try:
            rr = getattr(self._client, _READ_FC[q.table])(q.address, count=q.count, device_id=self.unit)
        except Exception as e:
            raise RigConnectionError(f"{what} failed: {_one_line(e)}") from None
        self._check(rr, what)
        vals = rr.bits if q.table in rm.BIT_TABLES else rr.registers
        if len(vals) < q.count:
            raise RigConnectionError(f"malformed answer to {what}: {len(vals)} values, expected {q.count}")
        return list(vals[:q.count])

    def read_values(self) -> tuple[dict, dict]:
        """(SI values, raw words) of every mapped read signal, keyed by signal name."""
        vals, raws = {}, {}
        for q in self.map.reads:
            regs = self.read_request(q)
            for sig in q.signals:
                w = regs[sig.address - q.address:sig.end - q.address]
                raws[sig.name] = w
                vals[sig.name] = sig.decode(w)
        return vals, raws

    def read(self) -> Reading:
        v, _ = self.read_values()
        return self.reading(v)

    def reading(self, v: dict) -> Reading:
        """A :class:`Reading` from decoded signal values; absent optional signals become NaN."""
        nan = math.nan
        status = sum(b for n, b in rm.FLAG_BITS.items() if v.get(n))
        if "enabled" not in v and self._enable_sent:
            status |= rm.ST_ENABLED  # the rig cannot say: the map documents the assumption
        time_us = int(round(v["rig_time"] * 1e6)) if "rig_time" in v else 0
        seq = int(v[self._seq_key] * (1 if self._seq_key == "seq" else 1e6)) if self._seq_key else -1
        wd = v.get("watchdog_echo", self._wdt_sent if self._wdt_sent is not None else (self.map.rig_watchdog or nan))
        force = v["force"]
        return Reading(seq, time_us, v["speed"], force, force * self.torque_arm, v.get("current", nan),
                       v.get("temperature", nan), v.get("applied", nan), status,
                       int(round(wd * 1000)) if math.isfinite(wd) else 0,
                       vehicle_speed=v.get("vehicle_speed", nan), accel=v.get("accel", nan),
                       distance=v.get("distance", nan))

    def _write_regs(self, address: int, regs: list, what: str) -> None:
        try:
            rr = self._client.write_registers(address, regs, device_id=self.unit)
        except Exception as e:
            raise RigConnectionError(f"writing {what} to the rig failed: {_one_line(e)}") from None
        self._check(rr, f"the {what} write")

    def _write_enable_coil(self, enable: bool) -> None:
        sig = self.map["enable"]
        try:
            rr = self._client.write_coil(sig.address, bool(enable), device_id=self.unit)
        except Exception as e:
            raise RigConnectionError(f"writing the enable coil to the rig failed: {_one_line(e)}") from None
        self._check(rr, "the enable coil write")

    def write(self, command: float, enable: bool, force_enable: bool = False) -> None:
        if self._client is None:
            raise RigConnectionError("rig not connected")
        if not math.isfinite(command):
            raise ValueError(f"refusing to send a non-finite coil-current command {command!r}")
        m = self.map
        self._hb = (self._hb + 1) & 0xFFFF
        en = m["enable"]
        if en.table == "coil" and not enable and (force_enable or self._enable_sent is not False):
            self._write_enable_coil(False)  # disable first: no new command while still enabled
            self._enable_sent = False
        vals = {"command": command, "enable": 1.0 if enable else 0.0, "heartbeat": self._hb}
        for q in m.writes:
            regs = [0] * q.count
            for sig in q.signals:
                for j, w in enumerate(sig.encode(vals[sig.name])):
                    regs[sig.address - q.address + j] |= w
            self._write_regs(q.address, regs, "/".join(s.name for s in q.signals))
        if en.table == "coil" and enable and (force_enable or self._enable_sent is not True):
            self._write_enable_coil(True)
        self._enable_sent = bool(enable)

    def heartbeat(self) -> None:
        if not self.map.has("heartbeat"):
            return
        self._hb = (self._hb + 1) & 0xFFFF
        hb = self.map["heartbeat"]
        self._write_regs(hb.address, hb.encode(self._hb), "heartbeat")

    def set_watchdog(self, timeout: float) -> None:
        if not self.map.has("watchdog"):
            return  # the rig's own watchdog ([rig] watchdog_s) applies; the map documents it
        sig = self.map["watchdog"]
        try:
            regs = sig.encode(timeout) if math.isfinite(timeout) and timeout > 0 else [0]
        except ValueError as e:
            raise ValueError(f"watchdog timeout {timeout!r} s: {e}") from None
        if not any(regs):  # 0 means "the rig's default" on the wire: never send it by accident
            raise ValueError(f"watchdog timeout must be > 0 s and at least one count of the register "
                             f"({sig.scale:g} s), got {timeout!r}")
        self._write_regs(sig.address, regs, "watchdog")
        self._wdt_sent = float(timeout)

    def safe_stop(self) -> bool:
        if self._client is None:
            return False
        try:
            self.write(0.0, False, force_enable=True)
            return True
        except Exception:
            return False

    def close(self) -> None:
        c, self._client = self._client, None
        if c is not None:
            try:
                c.close()
            except Exception:
                pass


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else type(e).__name__
