"""Modbus TCP and Modbus RTU backend of :class:`hw_adapter.rigio.RigIO` (pymodbus 3.16, pyserial).

Per tick the loop costs two requests: FC 04 reading the 15 input registers and FC 16 writing
holding registers 0..3 (command, control word, heartbeat).  Register layout: ``hw_adapter.regmap``.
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
    unit: int = 1  # Modbus device id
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

    unit = _int("unit", 1, 0, 247)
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


class ModbusRig:
    """A rig reached over Modbus TCP or RTU (see ``hw_adapter.regmap`` for the registers).

    Parameters
    ----------
    url : RigURL
        Parsed address (:func:`parse_url`).
    torque_arm : float
        Load-cell lever arm, m (the rig reports force; torque = force × arm).
    timeout : float
        Answer timeout per request, s.  No retries: a late answer is a fault, not a retry.
    """

    def __init__(self, url: RigURL, torque_arm: float = 0.238, timeout: float = 0.05) -> None:
        self.spec, self.url = url, url.text
        self.torque_arm, self.timeout = float(torque_arm), float(timeout)
        self._hb = 0
        self._client = None

    def connect(self) -> None:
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

    def read(self) -> Reading:
        if self._client is None:
            raise RigConnectionError("rig not connected")
        try:
            rr = self._client.read_input_registers(rm.IR_SEQ, count=rm.IR_COUNT, device_id=self.spec.unit)
        except Exception as e:
            raise RigConnectionError(f"reading the rig failed: {_one_line(e)}") from None
        self._check(rr, "the input-register read")
        try:
            s = rm.decode_inputs(rr.registers)
        except ValueError as e:
            raise RigConnectionError(str(e)) from None
        return Reading(s.seq, s.time_us, s.speed, s.force, s.force * self.torque_arm, s.current,
                       s.temperature, s.applied, s.status, s.watchdog_ms)

    def write(self, command: float, enable: bool) -> None:
        if self._client is None:
            raise RigConnectionError("rig not connected")
        if not math.isfinite(command):
            raise ValueError(f"refusing to send a non-finite coil-current command {command!r}")
        self._hb = (self._hb + 1) & 0xFFFF
        try:
            rr = self._client.write_registers(rm.HR_COMMAND, rm.encode_command(command, enable, self._hb),
                                              device_id=self.spec.unit)
        except Exception as e:
            raise RigConnectionError(f"writing to the rig failed: {_one_line(e)}") from None
        self._check(rr, "the command write")

    def heartbeat(self) -> None:
        self._hb = (self._hb + 1) & 0xFFFF
        try:
            rr = self._client.write_registers(rm.HR_HEARTBEAT, [self._hb], device_id=self.spec.unit)
        except Exception as e:
            raise RigConnectionError(f"writing to the rig failed: {_one_line(e)}") from None
        self._check(rr, "the heartbeat write")

    def set_watchdog(self, timeout: float) -> None:
        ms = int(round(timeout * 1000.0))
        if not 1 <= ms <= 65535:
            raise ValueError(f"watchdog timeout must be 0.001..65.535 s, got {timeout!r}")
        try:
            rr = self._client.write_registers(rm.HR_WDT, [ms], device_id=self.spec.unit)
        except Exception as e:
            raise RigConnectionError(f"writing to the rig failed: {_one_line(e)}") from None
        self._check(rr, "the watchdog write")

    def safe_stop(self) -> bool:
        if self._client is None:
            return False
        try:
            self.write(0.0, False)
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
