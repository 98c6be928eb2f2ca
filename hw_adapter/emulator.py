"""Rig emulator: a real Modbus server process running the simulated rig in real time.

``python -m hw_adapter.emulator [--port 5020 | --rtu /dev/pts/N] [--preset rig] [--scenario NAME]``

The plant is ``mrb_gym.envs.core.BatchSim`` (n = 1, scalar): the env's plant step, sensors and
noise, stepped every ``--dt`` s of wall-clock time in a thread, with the last commanded current
held between steps (what a current driver does).  The Modbus server (pymodbus, asyncio) serves the
register map of ``hw_adapter.regmap`` and implements the rig firmware's duties: the 0..i_max clip,
enable/disable and a watchdog that drops the coil current to 0 A when writes stop.

Fault injection (``--fault KIND``, repeatable, active ``--fault-at`` s after the first enable):
``drop`` closes the server (the link is lost), ``freeze`` stops the sensor sample (sequence
counter and values), ``nan`` reports a NaN speed, ``range`` reports an out-of-range speed
(−500 rad/s), ``late`` answers every request ``--late-ms`` late, ``refuse-enable`` never grants
the enable request.
"""
from __future__ import annotations

import argparse
import asyncio
import math
import sys
import threading
import time

import numpy as np

from . import regmap as rm

FAULTS = ("drop", "freeze", "nan", "range", "late", "refuse-enable")
OUT_OF_RANGE_SPEED = -500.0  # rad/s, what the ``range`` fault reports


class RigEmulator:
    """The simulated rig behind the register map.

    Parameters
    ----------
    preset : str
        Plant preset (``mrb_gym.presets.get_params``), default ``rig``.
    scenario : str
        Scenario fixing the initial speed, the drive's set speed and the load.
    dt : float
        Plant step, s (wall clock).
    seed : int
        Seed of the sensor-noise RNG.
    watchdog : float
        Default watchdog timeout, s.
    faults : sequence of str
        Fault kinds to inject (``FAULTS``).
    fault_at : float
        Time after the first enable request at which the faults start, s.
    late : float
        Extra answer delay of the ``late`` fault, s.
    """

    def __init__(self, preset: str = "rig", scenario: str = "paper-10kg-300rpm", dt: float = 0.002,
                 seed: int = 0, watchdog: float = rm.DEFAULT_WATCHDOG, faults=(), fault_at: float = 0.0,
                 late: float = 0.05) -> None:
        from mrb_gym.envs.core import BatchSim

        bad = [f for f in faults if f not in FAULTS]
        if bad:
            raise ValueError(f"unknown fault(s) {bad}; expected {list(FAULTS)}")
        if not (0.0 < watchdog <= 65.535):
            raise ValueError(f"watchdog must be in (0, 65.535] s, got {watchdog!r}")
        self.sim = BatchSim(1, preset=preset, scenario=scenario, scalar=True, dt=dt)
        self.rng = np.random.default_rng(seed)
        self.sim.reset(self.rng)
        self.dt, self.faults, self.fault_at, self.late = float(dt), frozenset(faults), float(fault_at), float(late)
        self.i_max = self.sim.i_max
        self.wdt_default = self.wdt = float(watchdog)
        # controller-side state (written by the Modbus handler, read by the plant thread)
        self.command, self.enable_req, self.last_write = 0.0, False, -math.inf
        self.enabled, self.wd_latched, self.refused = False, False, False
        self.first_enable: float | None = None
        self.seq, self.applied = 0, 0.0
        self.t0 = time.perf_counter()
        self._stop = threading.Event()
        self._publish(0.0)

    # -- plant thread ----------------------------------------------------------------------------
    def _fault(self, kind: str) -> bool:
        return (kind in self.faults and self.first_enable is not None
                and time.perf_counter() - self.first_enable >= self.fault_at)

    def _publish(self, now: float) -> None:
        if self._fault("freeze"):
            return  # a hung DAQ: neither the counter nor the values move
        m, st = self.sim.meas, self.sim.state
        speed = m.speed
        if self._fault("nan"):
            speed = math.nan
        elif self._fault("range"):
            speed = OUT_OF_RANGE_SPEED
        status = ((rm.ST_ENABLED if self.enabled else 0) | (rm.ST_WATCHDOG if self.wd_latched else 0)
                  | (rm.ST_ENABLE_REFUSED if self.refused else 0))
        self.seq = (self.seq + 1) & 0xFFFF
        s = rm.Sample(self.seq, int(now * 1e6), float(speed), float(m.force), float(m.current),
                      float(st.theta), self.applied, status, int(round(self.wdt * 1000)))
        self.inputs = rm.encode_inputs(s)  # one reference swap: the handler never sees a torn sample

    def _update_drive(self, now: float) -> None:
        if self.enable_req and not self.enabled:
            if "refuse-enable" in self.faults:
                self.refused = True
            elif not self.wd_latched:
                self.enabled = True
        elif not self.enable_req:
            self.enabled, self.wd_latched, self.refused = False, False, False
        if self.enabled and now - (self.last_write - self.t0) > self.wdt:
            # firmware watchdog: the controller went quiet; off until enable is cleared and set again
            self.enabled, self.wd_latched = False, True
        self.applied = min(max(self.command, 0.0), self.i_max) if self.enabled else 0.0

    def run_plant(self) -> None:
        """Step the plant in real time until :meth:`stop` (call in a thread)."""
        k = 0
        while not self._stop.is_set():
            k += 1
            due = self.t0 + k * self.dt
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:  # descheduled for long: resynchronize instead of racing
                k = int((time.perf_counter() - self.t0) / self.dt)
            now = time.perf_counter() - self.t0
            self._update_drive(now)
            self.sim.step(self.applied, self.rng)
            self._publish(now)

    def stop(self) -> None:
        self._stop.set()

    # -- Modbus side -------------------------------------------------------------------------------
    async def action(self, fc: int, start: int, address: int, count: int, registers, values):
        """pymodbus SimDevice hook, called on every register access."""
        if self._fault("late"):
            await asyncio.sleep(self.late)
        if fc == 4:
            registers[0:rm.IR_COUNT] = self.inputs
            return None
        if values is None:  # FC 03 reads the holding registers as stored
            return None
        now = time.perf_counter()
        for a, v in zip(range(address, address + len(values)), values):
            if a == rm.HR_CONTROL:
                self.enable_req = bool(v & rm.CTRL_ENABLE)
                if self.enable_req and self.first_enable is None:
                    self.first_enable = now
            elif a == rm.HR_WDT:
                self.wdt = v / 1000.0 if v else self.wdt_default
        if address <= rm.HR_COMMAND + 1 < address + len(values) and address <= rm.HR_COMMAND:
            cmd = rm.regs_f32(values[rm.HR_COMMAND - address], values[rm.HR_COMMAND + 1 - address])
            self.command = cmd if math.isfinite(cmd) else 0.0  # firmware: garbage never drives the coil
        if address < rm.HR_WRITE_COUNT:
            self.last_write = now
        return None

    def device(self, unit: int = 1):
        from pymodbus.simulator import DataType, SimData, SimDevice

        bits = [SimData(0, values=False, datatype=DataType.BITS)]
        hr = [SimData(0, values=[0] * rm.HR_COUNT, datatype=DataType.REGISTERS)]
        ir = [SimData(0, values=[0] * rm.IR_COUNT, datatype=DataType.REGISTERS, readonly=True)]
        return SimDevice(unit, simdata=(bits, list(bits), hr, ir), action=self.action)

    async def serve(self, tcp: tuple[str, int] | None = None, rtu: str | None = None, baud: int = 115200,
                    unit: int = 1, ready=None) -> None:
        """Serve until stopped (or until the ``drop`` fault fires)."""
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer

        dev = self.device(unit)
        if rtu is not None:
            server = ModbusSerialServer(dev, framer=FramerType.RTU, port=rtu, baudrate=baud, timeout=0.01)
            url = f"modbus-rtu://{rtu}?baud={baud}&unit={unit}"
        else:
            server = ModbusTcpServer(dev, address=tcp)
            url = f"modbus-tcp://{tcp[0]}:{tcp[1]}"
        plant = threading.Thread(target=self.run_plant, name="plant", daemon=True)
        plant.start()
        await server.serve_forever(background=True)
        if ready:
            ready(url)
        try:
            while not self._stop.is_set():
                await asyncio.sleep(0.01)
                if self._fault("drop"):
                    print("emulator: fault injection: dropping the connection", file=sys.stderr, flush=True)
                    break
        finally:
            self.stop()
            await server.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hw_adapter.emulator", description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1", help="TCP address to bind (default loopback)")
    ap.add_argument("--port", type=int, default=5020, help="TCP port (default 5020)")
    ap.add_argument("--rtu", metavar="DEVICE", help="serve Modbus RTU on this serial device instead of TCP")
    ap.add_argument("--baud", type=int, default=115200, help="RTU baud rate, bit/s")
    ap.add_argument("--unit", type=int, default=1, help="Modbus device id")
    ap.add_argument("--preset", default="rig", help="plant preset: rig, paper or a .json file")
    ap.add_argument("--scenario", default="paper-10kg-300rpm", help="scenario name or .json file")
    ap.add_argument("--dt", type=float, default=0.002, help="plant step, s")
    ap.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    ap.add_argument("--watchdog", type=float, default=rm.DEFAULT_WATCHDOG,
                    help="watchdog timeout, s (default 0.1)")
    ap.add_argument("--fault", action="append", default=[], choices=FAULTS, help="inject a fault (repeatable)")
    ap.add_argument("--fault-at", type=float, default=1.0, help="faults start this long after the first enable, s")
    ap.add_argument("--late-ms", type=float, default=50.0, help="answer delay of the 'late' fault, ms")
    ap.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIO",
                    help="run under SCHED_FIFO (default priority 50; needs root or CAP_SYS_NICE)")
    a = ap.parse_args(argv)
    if a.realtime is not None:
        from .realtime import set_realtime

        try:
            set_realtime(a.realtime)  # before the plant thread starts, so it inherits the policy
        except ValueError as e:
            print(f"emulator: {e}", file=sys.stderr)
            return 1
    # the plant thread and the server share the GIL: switch often so a request never waits 5 ms
    sys.setswitchinterval(0.0002)
    try:
        emu = RigEmulator(a.preset, a.scenario, a.dt, a.seed, a.watchdog, a.fault, a.fault_at, a.late_ms / 1000.0)
    except (ValueError, OSError) as e:
        print(f"emulator: {e}", file=sys.stderr)
        return 1

    def ready(url: str) -> None:
        print(f"READY {url}", flush=True)

    try:
        asyncio.run(emu.serve(None if a.rtu else (a.host, a.port), a.rtu, a.baud, a.unit, ready))
    except KeyboardInterrupt:
        return 0
    except (OSError, RuntimeError) as e:
        print(f"emulator: cannot serve: {str(e).splitlines()[0] if str(e) else e!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
