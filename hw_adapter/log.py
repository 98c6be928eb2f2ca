"""Per-tick CSV log (flushed every tick) and the end-of-run report: metrics, sim-vs-rig, overlay plot."""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from .rigio import Reading

#: CSV columns and their units.
COLUMNS = (
    ("tick", "-"), ("t", "s"), ("wake_late_ms", "ms"), ("read_ms", "ms"), ("latency_ms", "ms"),
    ("missed", "-"), ("sent", "-"), ("seq", "-"), ("rig_time_us", "µs"), ("speed", "rad/s"),
    ("force", "N"), ("torque", "N·m"), ("current", "A"), ("temperature", "°C"), ("applied", "A"),
    ("status", "-"), ("target", "rad/s"), ("action", "A"), ("command", "A"), ("event", "-"),
    # appended in round 4 (older logs lack them; read_log gives NaN / ""):
    ("write_ms", "ms"),  # time the command write took to be acknowledged
    ("late_by", "-"),  # on a missed deadline: "loop" (woke up or computed late) or "rig" (answered late)
    # appended for road runs (empty where the map has no road-load signals; older logs lack them):
    ("vehicle_speed", "m/s"), ("accel", "m/s²"), ("distance", "m"),
)
NAMES = tuple(c for c, _ in COLUMNS)
TEXT_COLUMNS = ("event", "late_by")


@dataclasses.dataclass
class TickRecord:
    """One row of the tick log: what the loop did in one tick.  Times in s (the CSV has ms).

    The CSV columns are ``COLUMNS``: ``reading``'s nine fields fill ``seq`` .. ``status``, its
    road-load fields the last three.
    """

    tick: int
    t: float  # s, the tick's scheduled time since the run's first tick
    wake_late: float = 0.0  # s, how late the loop woke for this tick
    read: float = 0.0  # s, the read round trip
    latency: float = math.nan  # s, from the deadline's start to the acknowledged write
    missed: bool = False  # the command did not reach the rig within the period
    sent: bool = False  # a command was written this tick
    reading: "Reading | None" = None  # the rig's measurement (None: no read this tick)
    target: float = math.nan  # rad/s
    action: float = math.nan  # A, the policy's output before the supervisor
    command: float = 0.0  # A, what the supervisor let through (or held)
    event: str = ""  # "", "late", "withheld", "skipped", "trip", "stop" (the observer ended the run), "safe-stop"
    write: float = math.nan  # s, the write round trip
    late_by: str = ""  # on a missed deadline: "loop" or "rig"

    def csv_line(self) -> str:
        r = self.reading
        if r is None:
            meas = "," * 8  # the nine Reading columns, empty
        else:
            meas = (f"{r.seq},{r.time_us},{r.speed:.6g},{r.force:.6g},{r.torque:.6g},{r.current:.6g},"
                    f"{r.temperature:.6g},{r.applied:.6g},{r.status}")
        return (f"{self.tick},{self.t:.6f},{self.wake_late * 1e3:.4f},{self.read * 1e3:.4f},"
                f"{self.latency * 1e3:.4f},{int(self.missed)},{int(self.sent)},{meas},{self.target:.6g},"
                f"{self.action:.6g},{self.command:.6g},{self.event},{self.write * 1e3:.4f},{self.late_by},"
                f"{_road_cells(r)}\n")


def _road_cells(r: "Reading | None") -> str:
    """The road-load columns of a reading (empty cells where it has none)."""
    vals = (math.nan,) * 3 if r is None else (r.vehicle_speed, r.accel, r.distance)
    return ",".join(f"{x:.7g}" if math.isfinite(x) else "" for x in vals)


class TickLog:
    """CSV writer of :class:`TickRecord` rows, flushed after every row, so a crash loses at most the
    tick in progress.  :func:`read_log` reads it back.

    Parameters
    ----------
    path : str or Path
        CSV file; its parent directory is created.
    overwrite : bool
        False: refuse an existing file (FileExistsError), atomically (``open(..., "x")``).
    """

    def __init__(self, path: "str | Path", overwrite: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w" if overwrite else "x", newline="", buffering=1 << 16)
        self._f.write(",".join(NAMES) + "\n")
        self._f.flush()

    def write(self, rec: TickRecord) -> None:
        self._f.write(rec.csv_line())
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def read_log(path: "str | Path", required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Columns of a tick log: float arrays (``TEXT_COLUMNS`` as str), empty cells NaN, blank lines skipped.

    Every column of ``NAMES`` is present (NaN where the file lacks it); columns the file adds
    are kept, as floats where they are numbers.  ``line`` holds each row's line number in the
    file (1 = the header), for messages that name it.

    Raises
    ------
    ValueError
        One line naming the file and line: a missing ``required`` column, a row of the wrong
        length, a cell of a numeric column that is not a number.  (An unreadable file raises
        OSError.)
    """
    p = Path(path)
    with open(p, newline="") as f:
        rd = csv.reader(f)
        header = [h.strip() for h in next(rd, [])]
        if not header:
            raise ValueError(f"{p}: empty file (line 1: expected a CSV header)")
        missing = [c for c in required if c not in header]
        if missing:
            raise ValueError(f"{p}: line 1: missing column(s) {missing} (a log of `python -m hw_adapter run`?)")
        rows, lines = [], []
        for lineno, row in enumerate(rd, start=2):
            if not any(c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise ValueError(f"{p}: line {lineno}: {len(row)} cells, the header has {len(header)}")
            rows.append([c.strip() for c in row])
            lines.append(lineno)
    out: dict[str, np.ndarray] = {"line": np.array(lines, dtype=np.int64)}
    for name in dict.fromkeys(NAMES + tuple(header)):
        if name not in header:
            text = name in TEXT_COLUMNS
            out[name] = np.full(len(rows), "" if text else math.nan, dtype=object if text else float)
            continue
        k = header.index(name)
        cells = [r[k] for r in rows]
        if name in TEXT_COLUMNS:
            out[name] = np.array(cells, dtype=object)
            continue
        try:
            out[name] = np.array([float(v) if v else math.nan for v in cells])
        except ValueError:
            bad = next(j for j, v in enumerate(cells) if v and not _is_number(v))
            if name not in NAMES:  # a column this version does not know: kept as text
                out[name] = np.array(cells, dtype=object)
                continue
            raise ValueError(f"{p}: line {lines[bad]}: column {name!r}: not a number: {cells[bad]!r}") from None
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def control_rows(cols: dict[str, np.ndarray]) -> np.ndarray:
    """Mask of the control ticks (every row but the final ``safe-stop`` row)."""
    return np.array([e != "safe-stop" for e in cols["event"]], dtype=bool)


def timing_stats(cols: dict[str, np.ndarray], rate: float) -> dict[str, float]:
    """Deadline misses and latency percentiles of the control ticks (not the shutdown row)."""
    ctl = control_rows(cols)
    lat = cols["latency_ms"][ctl & (cols["sent"] == 1)]
    lat = lat[np.isfinite(lat)]
    n = int(np.sum(ctl))
    miss = int(np.nansum(cols["missed"][ctl]))
    pct = (lambda q: float(np.percentile(lat, q)) if lat.size else math.nan)
    by = cols["late_by"][ctl]
    return {"rate_hz": rate, "ticks": n, "missed": miss, "missed_pct": 100.0 * miss / max(n, 1),
            "missed_loop": int(np.sum(by == "loop")), "missed_rig": int(np.sum(by == "rig")),
            "latency_p50_ms": pct(50), "latency_p99_ms": pct(99), "latency_max_ms": float(np.max(lat)) if lat.size else math.nan,
            # the tick that ends a road stop sends nothing, and withholds nothing either
            "withheld": int(np.sum(ctl & (cols["sent"] == 0) & (cols["event"] != "stop")))}


def rig_metrics(cols: dict[str, np.ndarray], period: float, paper=None) -> dict:
    """``mrb_gym.metrics.episode_metrics`` of the measured rig signals (the rig has no true ones)."""
    from mrb_gym.metrics import episode_metrics

    ok = control_rows(cols) & np.isfinite(cols["speed"])
    if np.sum(ok) < 2:
        return {}
    c = {k: v[ok] for k, v in cols.items()}
    return episode_metrics(c["t"], c["speed"], c["target"], c["current"], c["command"],
                           c["speed"], c["torque"], paper=paper, dt=period)


def compare(rig: tuple[float, float], sim: tuple[float, float]) -> dict:
    """Paper Tables 2/3 style: RMS speed and torque, simulation, experiment (rig), deviation %."""
    def dev(e, s):
        return 100.0 * (e - s) / s if (math.isfinite(e) and math.isfinite(s) and s) else math.nan
    return {"rms_speed_sim": sim[0], "rms_speed_rig": rig[0], "dev_speed_pct": dev(rig[0], sim[0]),
            "rms_torque_sim": sim[1], "rms_torque_rig": rig[1], "dev_torque_pct": dev(rig[1], sim[1])}


def format_table(name: str, c: dict) -> str:
    """The comparison as a small text table."""
    return (f"{'test':22s} {'quantity':16s} {'simulation':>10s} {'rig':>10s} {'dev %':>7s}\n"
            f"{name:22s} {'RMS speed rad/s':16s} {c['rms_speed_sim']:10.3f} {c['rms_speed_rig']:10.3f} "
            f"{c['dev_speed_pct']:7.2f}\n"
            f"{'':22s} {'RMS torque N·m':16s} {c['rms_torque_sim']:10.3f} {c['rms_torque_rig']:10.3f} "
            f"{c['dev_torque_pct']:7.2f}")


def overlay_plot(path: "str | Path", cols: dict, trace, title: str) -> None:
    """Speed, torque and current of the rig run over the simulated run (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = control_rows(cols) & np.isfinite(cols["speed"])
    t = cols["t"][ok]
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(trace.t, trace.speed_measured, label="simulation (env)")
    ax[0].plot(t, cols["speed"][ok], label="rig (adapter)", alpha=0.8)
    ax[0].plot(t, cols["target"][ok], "k--", lw=0.8, label="target")
    ax[0].set_ylabel("speed [rad/s]")
    ax[0].legend(loc="upper right")
    ax[1].plot(trace.t, trace.torque_measured)
    ax[1].plot(t, cols["torque"][ok], alpha=0.8)
    ax[1].set_ylabel("torque [N·m]")
    ax[2].plot(trace.t, trace.current)
    ax[2].plot(t, cols["current"][ok], alpha=0.8)
    ax[2].set_ylabel("coil current [A]")
    ax[2].set_xlabel("time [s]")
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_summary(path: "str | Path", summary: dict) -> None:
    """JSON summary beside the log (NaN written as null)."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if dataclasses.is_dataclass(x):
            return clean(dataclasses.asdict(x))
        return x
    Path(path).write_text(json.dumps(clean(summary), indent=2) + "\n")
