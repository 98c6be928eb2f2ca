"""Recordings for tests and benchmarks: the emulator's plant and the loop's timing, in process
(a tick log in the adapter's format, written without a wall clock)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hw_adapter.log import TickLog
from hw_adapter.regmap import ST_ENABLED
from hw_adapter.rigio import Reading
from hw_adapter.supervisor import Limits, Supervisor

from ..envs.core import BatchSim
from ..envs.observation import ObservationTracker
from ..plant.params import PlantParams
from ..scenarios import PAPER_TESTS
from .replay import PLANT_DT


def synthesize_log(path: "str | Path", params: "str | PlantParams", policy, *, scenario: str = "paper-10kg-300rpm",
                   duration: float = 30.0, seed: int = 0, rate: float = 100.0, dt: float = PLANT_DT,
                   idle: float = 0.5, latency: float = 4e-4) -> Path:
    """Write a tick log in the adapter's CSV format from an in-process emulator run.

    The plant is ``BatchSim`` (n = 1, scalar, sensors and noise) stepped every ``dt`` s with the
    last command held, as ``hw_adapter.emulator`` does; the loop reads the newest sample every
    ``1/rate`` s, asks ``policy``, passes the action through the adapter's ``Supervisor`` (clip
    and slew limit) and writes it ``latency`` s after the tick; the command acts from the next
    plant step.  No wall clock: a 60 s log takes a few seconds.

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
    idle : float
        s the emulator runs at 0 A before the first tick.
    latency : float
        s from the tick to the write.
    """
    sc = PAPER_TESTS[scenario]
    sim = BatchSim(1, preset=params, scenario=sc, scalar=True, dt=dt)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    T = 1.0 / rate
    sup = Supervisor(Limits(i_max=sim.i_max), T)
    log = TickLog(path)
    seq, step_no, applied, cmd = 1, 0, 0.0, 0.0
    phase = 0.37 * dt  # loop tick offset inside a plant step (a fixed, arbitrary phase)
    t_loop0 = idle + phase
    pending: list[tuple[float, float]] = []
    policy.reset()
    observe, last_cmd = ObservationTracker(T, sim.i_max), 0.0
    start = np.array([True])
    n_ticks = int(round(duration * rate))
    wake, read = 5e-5, 2e-4
    try:
        for k in range(n_ticks + 1):
            t_read = t_loop0 + k * T + wake + read
            while (step_no + 1) * dt <= t_read:  # the plant steps up to the read
                step_no += 1
                now = step_no * dt
                while pending and pending[0][0] < now:
                    cmd = pending.pop(0)[1]
                applied = cmd
                sim.step(applied, rng)
                seq = (seq + 1) & 0xFFFF
            if k == n_ticks:
                break
            m, st = sim.meas, sim.state
            r = Reading(seq, int(step_no * dt * 1e6) & 0xFFFFFFFF, float(m.speed), float(m.force),
                        float(m.torque), float(m.current), float(st.theta), applied, ST_ENABLED, 100)
            t = k * T
            target = sc.target_at(t)
            obs = observe(r.speed, target, last_cmd, r.current, r.torque)
            a, _ = policy.predict(obs, episode_start=start, deterministic=True)
            start = np.array([False])
            u = sup.command(a)
            pending.append((t_loop0 + k * T + latency, u))
            log.row(k, t, wake, read, latency, False, True, r, target, float(np.asarray(a).reshape(-1)[0]), u, "")
            last_cmd = u
        log.row(n_ticks, (n_ticks - 1) * T, 0.0, 0.0, math.nan, False, True, None, math.nan, math.nan, 0.0,
                "safe-stop")
    finally:
        log.close()
    return Path(path)
