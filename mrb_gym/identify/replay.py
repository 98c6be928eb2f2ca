"""Log replay: read a tick log of the rig adapter, place its samples and commands on the plant's
time grid, and re-simulate the sensor outputs for a batch of parameter sets."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from hw_adapter import log as tick_log

from ..plant import dynamics
from ..plant.params import PlantParams, stack_params
from .quantities import sim_params

#: Plant step of the rig emulator (``hw_adapter.emulator``), s.
PLANT_DT = 0.002
REQUIRED = ("t", "speed", "torque", "current", "command")
#: Optional timing columns of the adapter's log (used when present and finite).
TIMING = ("seq", "rig_time_us", "wake_late_ms", "read_ms", "latency_ms", "sent", "temperature")
MAX_DEAD_TIME = 0.4  # s, longest dead time the replay's delay line holds
OUTPUTS = ("speed", "torque", "current")
UNITS = {"speed": "rad/s", "torque": "N·m", "current": "A"}


@dataclass
class RigLog:
    """Validated control ticks of a tick log (SI units, arrays of shape (n,))."""

    path: str
    t: NDArray  # s, loop time of each tick
    speed: NDArray  # rad/s, measured (NaN where the tick read nothing)
    torque: NDArray  # N·m, load-cell torque
    current: NDArray  # A, measured coil current
    command: NDArray  # A, command sent to the rig after the supervisor
    sent: NDArray  # bool, the command was written
    columns: dict = field(default_factory=dict)  # optional timing columns (NaN when absent)

    @property
    def duration(self) -> float:
        # s covered by the ticks: first to last plus one period
        return float(self.t[-1] - self.t[0] + np.median(np.diff(self.t))) if self.t.size > 1 else 0.0


def read_log(path: "str | Path") -> RigLog:
    """Read and validate a tick log of ``python -m hw_adapter run`` (``hw_adapter.log.read_log``).

    The control ticks are the rows before the loop's final ``safe-stop`` row.

    Raises
    ------
    ValueError
        Missing file or columns, a non-numeric cell, an empty or non-finite time or command, a
        non-increasing time, each naming the line (1 = header).
    """
    p = Path(path)
    try:
        cols = tick_log.read_log(p, required=REQUIRED)
    except OSError as e:
        raise ValueError(f"{p}: cannot read the log ({e.strerror})") from None
    stop = np.flatnonzero(cols["event"] == "safe-stop")
    n = int(stop[0]) if stop.size else len(cols["line"])
    col = {c: np.asarray(cols[c][:n], dtype=float) for c in REQUIRED + TIMING}
    line = cols["line"][:n]
    if n == 0:
        raise ValueError(f"{p}: no control ticks after the header")
    for c in REQUIRED + TIMING:
        v = col[c]
        strict = c in ("t", "command")
        bad = np.isinf(v) | (np.isnan(v) & strict)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raw = cols[c][k]
            what = "is empty" if strict and math.isnan(raw) else f"not a finite number: {raw!r}"
            raise ValueError(f"{p}: line {line[k]}: column {c!r}{'' if what == 'is empty' else ':'} {what}")
    dec = np.flatnonzero(np.diff(col["t"]) <= 0)
    if dec.size:
        k = int(dec[0]) + 1
        raise ValueError(f"{p}: line {line[k]}: time t = {col['t'][k]:g} s does not increase "
                         f"(previous {col['t'][k - 1]:g} s)")
    sent = np.nan_to_num(col["sent"], nan=1.0) != 0  # a log without the column sent every command
    extra = {c: col[c] for c in TIMING if c != "sent"}
    return RigLog(str(p), col["t"], col["speed"], col["torque"], col["current"], col["command"], sent, extra)


@dataclass
class Replay:
    """The log mapped onto plant steps of ``dt`` s."""

    dt: float  # s, plant step
    u: NDArray  # A, command held over each plant step, shape (n_steps,)
    idx: NDArray  # int, plant step (1-based, after the start state) of each used sample
    t: NDArray  # s, loop time of each used sample
    meas: dict  # output name -> measured values at ``idx``
    omega0: float  # rad/s, initial speed
    theta0: float  # °C, initial temperature
    timed: bool  # True when the rig's sample counter and clock placed the samples
    write_halfwidth: float = 0.0  # s, median half-width of the window in which the rig took a command


def _unwrap(x: NDArray, period: float) -> NDArray:
    d = np.diff(x)
    return x[0] + np.concatenate([[0.0], np.cumsum(d + period * (d < -period / 2))])


def build_replay(log: RigLog, dt: float = PLANT_DT, base: PlantParams | None = None,
                 write_shift: float = 0.0) -> Replay:
    """Place samples and commands of ``log`` on a grid of plant steps of ``dt`` s.

    ``write_shift`` (s) moves every command's estimated arrival at the rig (timed logs only).
    """
    c = log.columns
    ok = np.isfinite(log.speed) & np.isfinite(log.torque) & np.isfinite(log.current)
    if np.sum(ok) < 2:
        raise ValueError(f"{log.path}: fewer than two ticks with speed, torque and current readings")
    T = float(np.median(np.diff(log.t)))
    seq, tus = c["seq"], c["rig_time_us"]
    timed = bool(np.all(np.isfinite(seq[ok])) and np.all(np.isfinite(tus[ok])))
    k_ok = np.flatnonzero(ok)
    if timed:
        # the rig counts one sample per plant step: the counter is the step index
        j = _unwrap(seq[ok], 65536.0)
        s = _unwrap(tus[ok], 2.0 ** 32) * 1e-6  # s, rig clock of each sample
        wake = np.nan_to_num(c["wake_late_ms"][ok]) * 1e-3
        rd = np.nan_to_num(c["read_ms"][ok]) * 1e-3
        # rig clock at loop time 0: each read ended after its sample was published and
        # started before the next one was; the midpoint of the intersection of those bounds
        lo = np.max(s - log.t[ok] - wake - rd)
        hi = np.min(s + dt - log.t[ok] - wake)
        c0 = 0.5 * (lo + hi)
        j0 = j[0]
        js = (j - j0).astype(np.int64)
        lat = c["latency_ms"] * 1e-3
        lat = np.where(np.isfinite(lat), lat, np.nan_to_num(c["wake_late_ms"]) * 1e-3)
        # the rig took the command between the write's start (after the wake-up and the read) and
        # its acknowledgement: the middle of that window, moved by ``write_shift`` (the fit's
        # timing consider term); the window's half-width is what the log cannot pin
        sent_at = np.minimum(np.nan_to_num(c["wake_late_ms"]) * 1e-3 + np.nan_to_num(c["read_ms"]) * 1e-3, lat)
        w = c0 + log.t + 0.5 * (sent_at + lat) + write_shift  # rig clock of each write
        half = float(np.median(0.5 * (lat - sent_at)[log.sent])) if np.any(log.sent) else 0.0
        n_steps = int(js[-1])
        step_t = np.interp(np.arange(n_steps + 1), js, s)  # rig clock of each step
        # a command acts from the first step after its write, never before the sample it answers
        a = np.searchsorted(step_t, w, side="right")
        jt = np.interp(log.t, log.t[ok], js.astype(float))
        a = np.maximum(a, np.floor(jt).astype(np.int64) + 1)
    else:
        half = 0.0
        sub = max(1, int(round(T / dt)))
        dt = T / sub
        jt = np.round((log.t - log.t[k_ok[0]]) / dt).astype(np.int64)
        js = jt[ok]
        n_steps = int(js[-1])
        a = jt + 1
    sent = np.flatnonzero(log.sent)
    a_s = np.maximum.accumulate(a[sent])
    # each step holds the newest command that acts on it; 0 A before the first (the loop enables at 0 A)
    last = np.searchsorted(a_s, np.arange(n_steps + 1), side="right") - 1
    u = np.where(last >= 0, log.command[sent][np.maximum(last, 0)], 0.0)
    # u[j] is the command held over the step that ends at plant step j (j = 1..n_steps)
    first = ok & (log.t <= log.t[k_ok[0]] + 0.5) & (np.cumsum(log.command != 0) == 0)
    omega0 = float(np.mean(log.speed[first])) if np.any(first) else float(log.speed[k_ok[0]])
    th = c["temperature"][ok]
    theta0 = float(th[0]) if np.isfinite(th[0]) else float((base or PlantParams()).theta_ambient)
    keep = js > 0
    meas = {"speed": log.speed[ok][keep], "torque": log.torque[ok][keep], "current": log.current[ok][keep]}
    return Replay(dt, u[1:], js[keep], log.t[ok][keep], meas, omega0, theta0, timed, half)


def simulate(rep: Replay, base: PlantParams, batch: Sequence[dict]) -> dict[str, NDArray]:
    """Noise-free sensor outputs of the replay for a batch of parameter sets.

    Parameters
    ----------
    rep : Replay
        Commands and sample steps.
    base : PlantParams
        Everything not in the batch's dicts.
    batch : sequence of dict
        ``values_of``-style dicts, one per plant.

    Returns
    -------
    dict
        ``speed`` (rad/s), ``torque`` (N·m, load cell: dead band and offset), ``current`` (A),
        each of shape (len(batch), n_samples).
    """
    n = len(batch)
    if n == 1:
        p = base.replace(**sim_params(base, batch[0]))
        st = dynamics.initial_state(p, rep.omega0, None, dt=rep.dt, max_dead_time=MAX_DEAD_TIME,
                                    theta0=rep.theta0)
        u = rep.u.tolist()
    else:
        p = stack_params([base.replace(**sim_params(base, b)) for b in batch])
        st = dynamics.initial_state(p, rep.omega0, n, dt=rep.dt, max_dead_time=MAX_DEAD_TIME, theta0=rep.theta0)
        u = [np.full(n, x) for x in rep.u]
    m = len(rep.idx)
    w, tq, cur = np.empty((m, n)), np.empty((m, n)), np.empty((m, n))
    want = rep.idx
    k = 0
    step, dt = dynamics.step, rep.dt
    for j in range(1, int(want[-1]) + 1):
        st = step(st, p, u[j - 1], dt)
        while k < m and want[k] == j:
            w[k], tq[k], cur[k] = st.omega, st.torque, st.i_coil
            k += 1
    off = np.array([b["torque_offset"] for b in batch])
    clr = np.maximum(np.array([b["torque_clearance"] for b in batch]), 0.0)
    # the load cell of mrb_gym.plant.sensors.measure, noise-free, per parameter set
    meas_t = np.maximum(tq - clr, 0.0) + off
    return {"speed": w.T, "torque": meas_t.T, "current": cur.T}
