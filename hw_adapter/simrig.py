"""The simulated rig in process: the emulator's plant and firmware behind the Modbus rig's own
register encoding, on a virtual clock.

``run_loop(SimRig(...), ..., clock=rig.clock)`` is the adapter's real loop (scheduling, lateness
blame, supervisor, safe stop, tick log) with the field bus replaced by direct calls into
:class:`hw_adapter.emulator.RigEmulator`.  Requests still go through ``ModbusRig``'s planned reads
and the map's encode/decode, so a map's quantization and absent signals behave as over TCP.  No
wall clock: a 60 s run takes about a second, and it is deterministic for a seed.

Timing model: a request reaches the rig ``latency/2`` s after it is sent (the plant has stepped
up to that moment) and its answer returns ``latency/2`` s later; the emulator's ``late`` fault adds
its delay, ``drop`` loses the link.  The loop wakes ``clock.wake_late`` s after each deadline.
"""
from __future__ import annotations

from .clock import VirtualClock
from .emulator import RigEmulator
from .modbus import ModbusRig, RigURL

_FC = {"read_coils": 1, "read_discrete_inputs": 2, "read_holding_registers": 3, "read_input_registers": 4}


class _Answer:
    """What a pymodbus client returns: ``registers``/``bits`` or an exception code."""

    def __init__(self, values) -> None:
        self._err = values is not None and not isinstance(values, list)  # a write answers None
        self.registers = self.bits = values if isinstance(values, list) else []
        self.code = values

    def isError(self) -> bool:  # noqa: N802 - pymodbus's name
        return self._err

    def __str__(self) -> str:
        return f"exception {self.code!r}"


class _InProcessClient:
    """The subset of pymodbus's sync client ``ModbusRig`` calls, answered by a ``RigEmulator``."""

    def __init__(self, rig: "SimRig") -> None:
        self.rig = rig

    def _request(self, call, *args) -> _Answer:
        rig, emu = self.rig, self.rig.emu
        rig.clock.advance(rig.latency / 2)
        rig.step_to_now()
        if emu._fault("drop"):
            raise ConnectionError("fault injection: the emulator dropped the connection")
        if emu._fault("late"):
            rig.clock.advance(emu.late)
        ans = _Answer(call(*args))
        rig.clock.advance(rig.latency / 2)
        return ans

    def __getattr__(self, name: str):
        if name not in _FC:
            raise AttributeError(name)
        return lambda address, count=1, device_id=None: self._request(self.rig.emu.get_now, _FC[name], address, count)

    def write_registers(self, address: int, values, device_id=None) -> _Answer:
        return self._request(self.rig.emu.set_now, 16, address, list(values))

    def write_coil(self, address: int, value: bool, device_id=None) -> _Answer:
        return self._request(self.rig.emu.set_now, 5, address, [bool(value)])

    def close(self) -> None:
        pass


class SimRig(ModbusRig):
    """A :class:`~hw_adapter.rigio.RigIO` over an in-process :class:`RigEmulator` on a virtual clock.

    Parameters
    ----------
    emulator : RigEmulator or None
        The simulated rig; None builds one from ``emulator_kwargs`` (``preset``, ``scenario``,
        ``dt``, ``seed``, ``faults``, ``regmap``, ``noise``, ``ideal_sensors``, ...) on ``clock``.
    clock : VirtualClock or None
        Shared with ``run_loop`` (None: a new one at 0 s).
    latency : float
        Round trip of one request, s (default 0.2 ms, a Modbus TCP request on loopback).
    """

    def __init__(self, emulator: RigEmulator | None = None, clock: VirtualClock | None = None,
                 latency: float = 2e-4, **emulator_kwargs) -> None:
        if not latency >= 0.0:
            raise ValueError(f"latency must be >= 0 s, got {latency!r}")
        self.clock = clock or VirtualClock()
        if emulator is None:
            emulator = RigEmulator(clock=self.clock.now, **emulator_kwargs)
        elif emulator_kwargs:
            raise TypeError(f"emulator given: unexpected {sorted(emulator_kwargs)}")
        elif emulator.clock != self.clock.now:
            raise ValueError("the emulator must run on the SimRig's clock (RigEmulator(clock=clock.now))")
        self.emu, self.latency = emulator, float(latency)
        self._steps = 0  # plant steps taken since the emulator's start
        super().__init__(RigURL("sim", text="sim://in-process"), torque_arm=float(emulator.sim.params.sensors.torque_arm),
                         regmap=emulator.map)

    def step_to_now(self) -> None:
        """Step the plant through every step due by the clock's now (the command held, as a driver does)."""
        emu, now = self.emu, self.clock.now() - self.emu.t0
        while (self._steps + 1) * emu.dt <= now:
            self._steps += 1
            emu.step_plant(self._steps * emu.dt)

    def connect(self, check: bool = True) -> None:
        self._client = _InProcessClient(self)
        if check:
            self.read()
