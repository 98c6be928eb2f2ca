"""Recordings for tests and benchmarks: the adapter's loop on the simulated rig, in process
(a tick log in the adapter's format, written without a wall clock)."""
from __future__ import annotations

from pathlib import Path

from hw_adapter.log import TickLog
from hw_adapter.loop import LoopConfig, run_loop
from hw_adapter.simrig import SimRig
from hw_adapter.supervisor import Limits, Supervisor

from ..plant.params import PlantParams
from ..scenarios import PAPER_TESTS
from .replay import PLANT_DT


def synthesize_log(path: "str | Path", params: "str | PlantParams", policy, *, scenario: str = "paper-10kg-300rpm",
                   duration: float = 30.0, seed: int = 0, rate: float = 100.0, dt: float = PLANT_DT,
                   idle: float = 0.5, latency: float = 2e-4) -> Path:
    """Write a tick log from a run of the adapter's own loop on the simulated rig in process.

    ``hw_adapter.loop.run_loop`` drives ``policy`` on ``hw_adapter.simrig.SimRig`` (the emulator's
    plant, sensors, noise and firmware behind the default register map) on a virtual clock: the
    same scheduling, supervisor (clip and slew limit), enable sequence and log as a rig run, so the
    log is what ``python -m hw_adapter run`` writes.  No wall clock: a 60 s log takes about a second.

    Parameters
    ----------
    path : str or Path
        CSV to write.
    params : str or PlantParams
        The rig's true parameters (preset name, .json file or object).
    policy : Policy
        Controller (e.g. ``ExcitationPolicy``).
    duration : float
        s of control ticks.
    seed : int
        Sensor-noise seed.
    rate : float
        Control rate, Hz.
    dt : float
        Plant step, s.
    idle : float
        s the emulator runs at 0 A before the loop starts.
    latency : float
        Round trip of one request, s (a tick's read and its write each take one; 0.2 ms, Modbus TCP on
        loopback).
    """
    rig = SimRig(preset=params, scenario=PAPER_TESTS[scenario], dt=dt, seed=seed, latency=latency)
    rig.connect(check=False)
    rig.clock.advance(idle)
    T = 1.0 / rate
    log = TickLog(path)
    try:
        res = run_loop(rig, policy, PAPER_TESTS[scenario], LoopConfig(rate=rate, duration=duration),
                       Supervisor(Limits(i_max=rig.emu.i_max), T), log, rig.emu.i_max, clock=rig.clock)
    finally:
        log.close()
    if res.outcome != "ok":
        raise RuntimeError(f"the simulated recording did not complete: {res.reason}")
    return Path(path)
