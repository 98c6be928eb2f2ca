"""Rig emulator: a real Modbus server process running the simulated rig in real time.

``python -m hw_adapter.emulator [--port 5020 | --rtu /dev/pts/N] [--map FILE] [--preset rig] [--scenario NAME]``
``python -m hw_adapter.emulator --road [--preset vehicle|rig] [--scenario SURFACE-V0 | FIRST>SECOND-V0]``

The plant is ``mrb_gym.envs.core.BatchSim`` (n = 1, scalar): the env's plant step, sensors and
noise, stepped every ``--dt`` s of wall-clock time in a thread, with the last commanded current
held between steps (what a current driver does).  The Modbus server (pymodbus, asyncio) serves any
valid register map (``--map FILE``, default ``hw_adapter/maps/default.toml``: addresses outside the
map answer "illegal address") and implements the rig firmware's duties: the 0..i_max clip,
enable/disable and a watchdog that drops the coil current to 0 A when writes stop.

``--road``: a road-load dynamometer instead (``hw_adapter.road.RoadPlant``): the env's quarter car
(``mrb_gym.envs.road.RoadSim``, stepped by ``mrb_gym.plant.road.step``) on a road scenario, serving
the road-load signals (vehicle speed, acceleration, distance) of ``hw_adapter/maps/road.toml``.

Every run starts from the scenario's initial state: the disable that ends a run, and an enable
request after a disable (what the loop sends at the start of every run), reset the plant if it has
run enabled since the last reset;
so does writing 1 to the map's ``reset`` signal while disabled.

Fault injection (``--fault KIND``, repeatable, active ``--fault-at`` s after the first enable):
``drop`` closes the server (the link is lost), ``freeze`` stops the sensor sample (sequence
counter and values), ``nan`` reports a NaN speed, ``range`` reports an out-of-range speed
(−500 rad/s), ``late`` answers every request ``--late-ms`` late, ``refuse-enable`` never grants
the enable request.
"""
from __future__ import annotations

import argparse
import asyncio
import gc
import logging
import math
import os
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
    regmap : RegisterMap or None
        Register layout to serve (None: the shipped default).
    parent : int or None
        Exit when this process id is no longer the parent (the spawning runner died).
    noise : bool
        Sensor noise on (the preset's); off makes runs comparable tick for tick (quantization stays).
    ideal_sensors : bool
        No sensor noise and no speed quantization (the 1 rpm steps make the PID's hold a limit
        cycle whose RMS torque varies by ~1 % with the loop's timing: measured).
    clock : callable
        Seconds now (default ``time.perf_counter``; ``hw_adapter.simrig`` passes a virtual clock
        and steps the plant itself with :meth:`step_plant`).
    road : hw_adapter.road.RoadPlant or None
        Emulate a road-load dynamometer: this quarter car is the plant (``preset``, ``scenario``,
        ``noise`` and ``ideal_sensors`` are then the RoadPlant's business), and the map must serve
        ``vehicle_speed``.
    """

    def __init__(self, preset: str = "rig", scenario: str = "paper-10kg-300rpm", dt: float = 0.002,
                 seed: int = 0, watchdog: float = rm.DEFAULT_WATCHDOG, faults=(), fault_at: float = 0.0,
                 late: float = 0.05, regmap: "rm.RegisterMap | None" = None, parent: int | None = None,
                 noise: bool = True, ideal_sensors: bool = False, clock=time.perf_counter, road=None) -> None:
        bad = [f for f in faults if f not in FAULTS]
        if bad:
            raise ValueError(f"unknown fault(s) {bad}; expected {list(FAULTS)}")
        if not (0.0 < watchdog <= 65.535):
            raise ValueError(f"watchdog must be in (0, 65.535] s, got {watchdog!r}")
        self.map = regmap or rm.default_map()
        self.road = road
        check_road_map(self.map, road is not None)
        self.sim = road if road is not None else _rig_sim(preset, scenario, dt, noise, ideal_sensors)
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
        self.dirty, self._reset_req = False, False  # ran enabled since the last reset; reset pending
        self.road_running = False  # --road: the road-load model runs (from the run's first brake command on)
        self._disable_seen = False  # a disable was written since the plant's last step
        self._parent = parent
        self.map.check_command_range(self.i_max)
        self._read_sigs = [s for s in self.map.signals.values() if s.name in rm.READ_SIGNALS]
        # addresses served: every mapped register, and the gaps a planned read spans
        self._valid: dict[str, set[int]] = {t: set() for t in rm.TABLES}
        self._writable: dict[str, dict[int, str]] = {t: {} for t in rm.TABLES}
        for sig in self.map.signals.values():
            self._valid[sig.table].update(range(sig.address, sig.end))
            if sig.name in rm.WRITE_SIGNALS:
                self._writable[sig.table].update({a: sig.name for a in range(sig.address, sig.end)})
        for q in self.map.reads:
            self._valid[q.table].update(range(q.address, q.address + q.count))
        self.held: dict[str, dict[int, int]] = {t: {} for t in rm.TABLES}
        self.clock = clock
        self.t0 = clock()
        self._stop = threading.Event()
        self._publish(0.0)

    # -- plant thread ----------------------------------------------------------------------------
    def _fault(self, kind: str) -> bool:
        return (kind in self.faults and self.first_enable is not None
                and self.clock() - self.first_enable >= self.fault_at)

    def _plant_signals(self) -> dict[str, float]:
        """The plant's read signals (SI units, regmap names) as the rig's sensors give them."""
        if self.road is not None:
            return self.road.signals()
        m, st = self.sim.meas, self.sim.state
        return {"speed": float(m.speed), "force": float(m.force), "current": float(m.current),
                "temperature": float(st.theta)}

    def _publish(self, now: float) -> None:
        if self._fault("freeze"):
            return  # a hung DAQ: neither the counter nor the values move
        p = self._plant_signals()
        speed = p["speed"]
        if self._fault("nan"):
            speed = math.nan
        elif self._fault("range"):
            speed = OUT_OF_RANGE_SPEED
        status = ((rm.ST_ENABLED if self.enabled else 0) | (rm.ST_WATCHDOG if self.wd_latched else 0)
                  | (rm.ST_ENABLE_REFUSED if self.refused else 0))
        self.seq = (self.seq + 1) & 0xFFFF
        s = rm.Sample(self.seq, int(now * 1e6), float(speed), p["force"], p["current"],
                      p["temperature"], self.applied, status, int(round(self.wdt * 1000)))
        vals = rm.sample_values(s)
        vals.update({n: p[n] for n in rm.ROAD_SIGNALS if n in p})
        out: dict[str, dict[int, int]] = {t: {} for t in rm.TABLES}
        for sig in self._read_sigs:
            v = vals[sig.name]
            if sig.type.startswith(("int", "uint")) and not sig.is_flag:
                # integer registers: saturate like a PLC's conversion, and count counters modulo
                v = self._fit(sig, v)
            regs = sig.encode(v)
            tab = out[sig.table]
            for j, w in enumerate(regs):
                tab[sig.address + j] = (tab.get(sig.address + j, 0) | w) if sig.bit is not None else w
        self.inputs = out  # one reference swap: the handler never sees a torn sample

    @staticmethod
    def _fit(sig: rm.Signal, v: float) -> float:
        bits = 16 * rm.TYPES[sig.type]
        raw = (v - sig.offset) / sig.scale
        if not math.isfinite(raw):
            raw = 0.0
        if sig.name in ("seq", "rig_time"):  # counters wrap
            raw = int(round(raw)) % (1 << bits)
            if sig.type.startswith("int") and raw >= 1 << (bits - 1):
                raw -= 1 << bits
        else:
            lo, hi = (0, (1 << bits) - 1) if sig.type.startswith("u") else (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
            raw = min(max(round(raw), lo), hi)
        return raw * sig.scale + sig.offset

    def _update_drive(self, now: float) -> None:
        if self._reset_req:
            self._reset_req = False
            self.sim.reset(self.rng)  # a new run starts from the scenario's initial state
            self.dirty = self.road_running = False
        if self._disable_seen:
            # a written disable clears the latch even if an enable follows before this step
            self._disable_seen = False
            self.enabled, self.wd_latched, self.refused = False, False, False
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
        if self.enabled:
            self.dirty = True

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
            self.step_plant(time.perf_counter() - self.t0)

    def step_plant(self, now: float) -> None:
        """One plant step ending at ``now`` s after start: firmware duties, the plant, the new sample."""
        self._update_drive(now)
        if self.road is None or self.road_running:
            # a road-load dyno holds the wheel and the emulated vehicle at the stop's initial state
            # (free rolling at v0) until the run's first brake command (> 0 A, enabled) starts the
            # stop: the controller's first reading then shows v0, as the env's first observation does
            self.sim.step(self.applied, self.rng)
        self._publish(now)

    def stop(self) -> None:
        self._stop.set()

    # -- Modbus side -------------------------------------------------------------------------------
    async def get(self, fc: int, address: int, count: int):
        """Values of a read request (also the read-back after a write); ExcCodes for a bad address."""
        if self._fault("late"):
            await asyncio.sleep(self.late)
        return self.get_now(fc, address, count)

    def get_now(self, fc: int, address: int, count: int):
        """:meth:`get` without the ``late`` fault's delay (the in-process rig adds it on its clock)."""
        from pymodbus.constants import ExcCodes

        table = _FC_TABLE.get(fc)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        valid, live, held = self._valid[table], self.inputs[table], self.held[table]
        out = []
        for a in range(address, address + count):
            if a not in valid:
                return ExcCodes.ILLEGAL_ADDRESS
            out.append(live[a] if a in live else held.get(a, 0))
        return [bool(x) for x in out] if table in rm.BIT_TABLES else out

    async def set(self, fc: int, address: int, values):
        """Apply a write request (FC 05/06/15/16) to the map's writable signals."""
        if self._fault("late"):
            await asyncio.sleep(self.late)
        return self.set_now(fc, address, values)

    def set_now(self, fc: int, address: int, values):
        """:meth:`set` without the ``late`` fault's delay."""
        from pymodbus.constants import ExcCodes

        table = _FC_TABLE.get(fc)
        if table not in rm.WRITABLE:
            return ExcCodes.ILLEGAL_FUNCTION
        addrs = range(address, address + len(values))
        if any(a not in self._writable[table] for a in addrs):
            return ExcCodes.ILLEGAL_ADDRESS
        held = self.held[table]
        for a, v in zip(addrs, values):
            held[a] = int(v)
        now = self.clock()
        touched = {self._writable[table][a] for a in addrs}
        m = self.map
        for name in touched:
            sig = m[name]
            v = sig.decode([held.get(a, 0) for a in range(sig.address, sig.end)])
            if name == "enable":
                req = bool(v)
                if req and not self.enable_req and self.dirty:
                    self._reset_req = True  # set before the enable, so the plant resets first
                if not req:
                    self._disable_seen = True
                    if self.enable_req and self.dirty:
                        # the run's closing disable: reset now, so a controller that reads before
                        # its next enable already sees the initial state (no jump at its tick 0)
                        self._reset_req = True
                self.enable_req = req
                if req and self.first_enable is None:
                    self.first_enable = now
            elif name == "command":
                self.command = v if math.isfinite(v) else 0.0  # firmware: garbage never drives the coil
                if self.road is not None and self.enable_req and self.command > 0.0:
                    self.road_running = True  # a road-load dyno starts the stop at the brake application
            elif name == "watchdog":
                self.wdt = v if v > 0 else self.wdt_default
            elif name == "reset" and v and not self.enable_req:
                self._reset_req = True
        if touched & {"command", "enable", "heartbeat"}:
            self.last_write = now
        return None

    def context(self, unit: int = 1):
        return _map_context_class()(self, unit)

    async def serve(self, tcp: tuple[str, int] | None = None, rtu: str | None = None, baud: int = 115200,
                    unit: int | None = None, ready=None) -> None:
        """Serve until stopped (or until the ``drop`` fault fires)."""
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer

        unit = self.map.unit if unit is None else unit
        ctx = self.context(unit)
        # the start-up objects (numpy, mrb_gym, pymodbus) need no scanning: a full GC pass over
        # them took 156 ms (measured), a stalled rig: the stale-sample trips of the soak runs
        gc.collect()
        gc.freeze()
        if rtu is not None:
            # a serial device with another id stays silent, as on a real RS-485 line
            server = ModbusSerialServer(ctx, framer=FramerType.RTU, port=rtu, baudrate=baud, timeout=0.01,
                                        ignore_missing_devices=True)
            url = f"modbus-rtu://{rtu}?baud={baud}&unit={unit}"
        else:
            server = ModbusTcpServer(ctx, address=tcp)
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
                if self._parent is not None and os.getppid() != self._parent:
                    break  # the process that spawned us is gone (PR_SET_PDEATHSIG's fallback)
        finally:
            self.stop()
            await server.shutdown()


def _rig_sim(preset, scenario, dt: float, noise: bool, ideal_sensors: bool):
    """The rig's plant: ``BatchSim`` (n = 1, scalar), the env's step, sensors and noise."""
    from mrb_gym.envs.core import BatchSim

    if ideal_sensors:  # no noise, no speed quantization: runs then differ only by their timing
        import dataclasses

        from mrb_gym.presets import get_params

        p = get_params(preset)
        preset = dataclasses.replace(p, sensors=dataclasses.replace(
            p.sensors, speed_quant=0.0, speed_noise=0.0, torque_noise=0.0, current_noise=0.0))
    sim = BatchSim(1, preset=preset, scenario=scenario, scalar=True, dt=dt, noise=noise)
    # a step of a throwaway copy loads the compiled plant kernel now (0.4-1 s at its first call in
    # a process), so the first tick the emulator serves is on time
    warm = BatchSim(1, preset=preset, scenario=scenario, scalar=True, dt=dt, noise=False)
    warm.reset(np.random.default_rng(0))
    warm.step(0.0, np.random.default_rng(0))
    return sim


def check_road_map(m: rm.RegisterMap, road: bool) -> None:
    """ValueError unless the map and the plant agree on road-load signals."""
    served = [n for n in rm.ROAD_SIGNALS if m.has(n)]
    if road and not m.has("vehicle_speed"):
        raise ValueError(f"--road: map {m.source} has no vehicle_speed signal, which a road-load rig must serve "
                         f"(use hw_adapter/maps/road.toml or add the road-load signals)")
    if served and not road:
        raise ValueError(f"map {m.source} has the road-load signal(s) {', '.join(served)}: serve it with --road")


_FC_TABLE = {1: "coil", 5: "coil", 15: "coil", 2: "discrete", 3: "holding", 6: "holding", 16: "holding",
             23: "holding", 4: "input"}


def _map_context_class():
    """A pymodbus server context answering from the emulator's register map.

    pymodbus 3.16's SimDevice addresses coils in distinct-table mode by register, not by bit
    (measured: reading coil 3 returned the bit of register 3), so the map is served by this
    small context instead; the server calls only ``async_getValues``/``async_setValues``.
    """
    from pymodbus.datastore import ModbusServerContext
    from pymodbus.exceptions import NoSuchIdException

    class MapContext(ModbusServerContext):
        def __init__(self, emu: "RigEmulator", unit: int) -> None:
            # the base __init__ is skipped: it only logs a deprecation warning and wraps devices
            self.emu, self.unit = emu, unit
            self.old_simulator, self.simdevices, self._devices = True, [], {unit: None}

        def device_ids(self):
            return [self.unit]

        def _dev(self, device_id: int) -> None:
            if device_id != self.unit:
                raise NoSuchIdException(f"device_id - {device_id} does not exist")

        async def async_getValues(self, device_id, func_code, address, count=1):
            self._dev(device_id)
            return await self.emu.get(func_code, address, count)

        async def async_setValues(self, device_id, func_code, address, values):
            self._dev(device_id)
            return await self.emu.set(func_code, address, list(values))

    return MapContext


PROG = "hw_adapter.emulator"


def _fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hw_adapter.emulator", description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1", help="TCP address to bind (default loopback)")
    ap.add_argument("--port", type=int, default=5020, help="TCP port, 0..65535 (0: any free port; default 5020)")
    ap.add_argument("--rtu", metavar="DEVICE", help="serve Modbus RTU on this serial device instead of TCP")
    ap.add_argument("--baud", type=int, default=115200, help="RTU baud rate, bit/s")
    ap.add_argument("--unit", type=int, default=None, help="Modbus device id (default: the map's, 1)")
    ap.add_argument("--map", default=None, metavar="FILE", help="register map TOML (default: the shipped default)")
    ap.add_argument("--preset", default=None, help="plant preset: rig (default), paper or a .json file; "
                    "with --road a road preset: vehicle (default) or rig")
    ap.add_argument("--scenario", default=None, help="scenario name or .json file (default paper-10kg-300rpm); "
                    "with --road a road stop SURFACE-V0 or FIRST>SECOND-V0, v0 in m/s (default dry-asphalt-14)")
    ap.add_argument("--road", action="store_true",
                    help="emulate a road-load dynamometer: the env's quarter car on a road (map default: road.toml)")
    ap.add_argument("--dt", type=float, default=0.002, help="plant step, s")
    ap.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    ap.add_argument("--no-noise", action="store_true", help="sensor noise off (quantization stays)")
    ap.add_argument("--ideal-sensors", action="store_true", help="no sensor noise and no speed quantization")
    ap.add_argument("--watchdog", type=float, default=rm.DEFAULT_WATCHDOG,
                    help="watchdog timeout, s (default 0.1)")
    ap.add_argument("--fault", action="append", default=[], choices=FAULTS, help="inject a fault (repeatable)")
    ap.add_argument("--fault-at", type=float, default=1.0, help="faults start this long after the first enable, s")
    ap.add_argument("--late-ms", type=float, default=50.0, help="answer delay of the 'late' fault, ms")
    ap.add_argument("--realtime", type=int, nargs="?", const=50, default=None, metavar="PRIO",
                    help="run under SCHED_FIFO (default priority 50; needs root or CAP_SYS_NICE)")
    ap.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)  # set by spawn_emulator
    a = ap.parse_args(argv)
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # a client's bad request is its error, not ours
    if not 0 <= a.port <= 65535:
        return _fail(f"--port must be in 0..65535, got {a.port}")
    if a.unit is not None and not 0 <= a.unit <= 247:
        return _fail(f"--unit must be in 0..247, got {a.unit}")
    if not 300 <= a.baud <= 4_000_000:
        return _fail(f"--baud must be in 300..4000000 bit/s, got {a.baud}")
    if not (math.isfinite(a.dt) and 1e-4 <= a.dt <= 0.01):
        return _fail(f"--dt must be in 0.0001..0.01 s, got {a.dt!r}")
    if not (math.isfinite(a.late_ms) and 0 <= a.late_ms <= 10_000) or not (math.isfinite(a.fault_at) and a.fault_at >= 0):
        return _fail("--late-ms must be in 0..10000 ms and --fault-at >= 0 s")
    try:
        regmap = rm.load_map(a.map if a.map or not a.road else rm.MAPS_DIR / "road.toml")
    except rm.MapError as e:
        return _fail(str(e))
    # the plant thread and the server share the GIL: switch often so a request never waits 5 ms
    sys.setswitchinterval(0.0002)
    try:
        road = None
        if a.road:
            from .road import RoadPlant

            # no quantization in the road sensor models: --ideal-sensors is --no-noise there
            road = RoadPlant(a.preset or "vehicle", a.scenario, a.dt, noise=not (a.no_noise or a.ideal_sensors))
        emu = RigEmulator(a.preset or "rig", a.scenario or "paper-10kg-300rpm", a.dt, a.seed, a.watchdog, a.fault,
                          a.fault_at, a.late_ms / 1000.0, regmap=regmap, parent=a.parent_pid, noise=not a.no_noise,
                          ideal_sensors=a.ideal_sensors, road=road)
    except (ValueError, OSError) as e:
        return _fail(str(e).splitlines()[0])
    if a.realtime is not None:
        # imported now, not under SCHED_FIFO in serve() (CPU that would starve other loops)
        import pymodbus.datastore
        import pymodbus.framer
        import pymodbus.server  # noqa: F401

        from .realtime import set_realtime

        try:
            # after the imports (seconds of CPU that would starve other real-time loops), before
            # the plant thread starts, so it inherits the policy
            set_realtime(a.realtime)
        except ValueError as e:
            return _fail(str(e))

    def ready(url: str) -> None:
        print(f"READY {url}", flush=True)

    try:
        asyncio.run(emu.serve(None if a.rtu else (a.host, a.port), a.rtu, a.baud, a.unit, ready))
    except KeyboardInterrupt:
        return 0
    except (OSError, RuntimeError) as e:
        print(f"{PROG}: error: cannot serve: {str(e).splitlines()[0] if str(e) else e!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
