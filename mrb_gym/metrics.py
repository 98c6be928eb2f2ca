"""Response metrics.  The paper's RMS values (Tables 2, 3) use the window defined here.

Every metric of one episode is in :func:`episode_metrics` (names and units in ``METRICS``);
:func:`suite_summary` gives the mean and the worst case over a suite.  Signals are sampled at
the control period, so integrals are rectangle sums over the samples (exact for the
zero-order-hold command).
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

#: The RMS window: it opens when the speed first comes within REACH_BAND of the target
#: (the paper's speed RMS values sit within 0.5 % of the target, so the window cannot hold
#: the deceleration) and lasts RMS_WINDOW seconds.
REACH_BAND = 0.01  # fraction of the target
RMS_WINDOW = 5.0  # s
#: Settling band: |ω − ω_d| ≤ SETTLE_BAND·ω_d (floored at SETTLE_FLOOR for targets near 0).
SETTLE_BAND = 0.02  # fraction of the target
SETTLE_FLOOR = 0.1  # rad/s
#: Steady-state error: mean of ω − ω_d over the last SS_WINDOW of the episode.
SS_WINDOW = 1.0  # s
#: Coil resistance assumed for the electrical energy R ∫ i² dt.  PlantParams has no resistance
#: (the paper gives none); 4 Ω is a typical small MR-brake coil.  A constant, independent of
#: the preset, so energies compare across presets; scale the figure linearly for another R.
COIL_RESISTANCE = 4.0  # Ω

#: name -> (unit, how the worst case over a suite is taken, description).
#: "max": largest value is worst; "absmax": largest magnitude; "": no meaningful worst case.
METRICS: dict[str, tuple[str, str, str]] = {
    "rms_speed": ("rad/s", "", "RMS measured speed over the paper window (Table 2)"),
    "rms_torque": ("N·m", "", "RMS measured brake torque over the paper window (Table 3)"),
    "paper_rms_speed": ("rad/s", "", "the paper's Table 2 value (null off the six tests)"),
    "paper_rms_torque": ("N·m", "", "the paper's Table 3 value (null off the six tests)"),
    "dev_rms_speed": ("%", "absmax", "(rms_speed − paper) / paper"),
    "dev_rms_torque": ("%", "absmax", "(rms_torque − paper) / paper"),
    "iae": ("rad", "max", "∫|ω − ω_d| dt over the episode"),
    "itae": ("rad·s", "max", "∫ t |ω − ω_d| dt over the episode"),
    "t_reach": ("s", "max", "time to first come within 1 % of the final target (or below it)"),
    "t_settle": ("s", "max", "time after which |ω − ω_d| stays within the 2 % band"),
    "excursion_below": ("rad/s", "max", "largest ω_d − ω after first reaching the target (undershoot)"),
    "excursion_above": ("rad/s", "max", "largest ω − ω_d after first reaching the target"),
    "ss_error": ("rad/s", "absmax", "mean ω − ω_d over the last 1 s"),
    "rms_current": ("A", "max", "RMS coil current over the episode"),
    "peak_current": ("A", "max", "largest coil current"),
    "energy": ("J", "max", "coil dissipation R ∫ i² dt, R = COIL_RESISTANCE = 4 Ω"),
    "current_tv": ("A", "max", "total variation Σ|Δu| of the current command (chattering)"),
}


def reach_index(speed: NDArray, target: NDArray, band: float = REACH_BAND) -> int | None:
    """First sample at which |ω − ω_d| ≤ band·ω_d (or ω ≤ ω_d), None if never."""
    hit = (np.abs(speed - target) <= band * np.abs(target)) | (speed <= target)
    k = np.flatnonzero(hit)
    return int(k[0]) if k.size else None


def paper_rms(t: NDArray, speed: NDArray, torque: NDArray, target: NDArray,
              window: float = RMS_WINDOW, band: float = REACH_BAND) -> tuple[float, float]:
    """(RMS speed rad/s, RMS torque N·m) over the paper-table window; NaN if never reached."""
    k = reach_index(speed, target, band)
    if k is None:
        return float("nan"), float("nan")
    sel = (t >= t[k]) & (t < t[k] + window - 1e-9)
    return float(np.sqrt(np.mean(speed[sel] ** 2))), float(np.sqrt(np.mean(torque[sel] ** 2)))


def last_segment_start(target: NDArray) -> int:
    """Index of the first sample of the final target segment (0 for a single step)."""
    ch = np.flatnonzero(np.diff(np.asarray(target, dtype=float)) != 0.0)
    return int(ch[-1] + 1) if ch.size else 0


def crossing_index(error: NDArray) -> int | None:
    """First sample at which the error ω − ω_d (rad/s) reaches 0 or changes sign; None if never."""
    e = np.asarray(error, dtype=float)
    s0 = np.sign(e[0]) if e.size else 0.0
    k = np.flatnonzero(e * s0 <= 0.0)
    return int(k[0]) if k.size else None


def settling_index(speed: NDArray, target: NDArray, band: float = SETTLE_BAND,
                   floor: float = SETTLE_FLOOR) -> int | None:
    """First sample after which |ω − ω_d| ≤ max(band·ω_d, floor) holds to the end; None if never.

    Parameters
    ----------
    speed, target : ndarray (k,)
        Speed and target in rad/s.
    band : float
        Band as a fraction of the target (-).
    floor : float
        Smallest band half-width, rad/s.
    """
    inside = np.abs(speed - target) <= np.maximum(band * np.abs(target), floor)
    if not inside.size or not inside[-1]:
        return None
    out = np.flatnonzero(~inside)
    return int(out[-1] + 1) if out.size else 0


def episode_metrics(t: NDArray, speed: NDArray, target: NDArray, current: NDArray, command: NDArray,
                    speed_measured: NDArray | None = None, torque_measured: NDArray | None = None,
                    paper: tuple[float, float] | None = None, dt: float | None = None) -> dict[str, float | None]:
    """All metrics of one episode (names and units in ``METRICS``).

    Parameters
    ----------
    t : ndarray (k,)
        Sample times, s (after each control step).
    speed, target : ndarray (k,)
        True wheel speed and target speed, rad/s.  The tracking metrics use the true speed.
    current, command : ndarray (k,)
        True coil current and the command after the driver clip, A.
    speed_measured, torque_measured : ndarray (k,), optional
        Measured speed (rad/s) and load-cell torque (N·m) for the paper's RMS values (the
        calibration uses measured signals, as the rig does); default: ``speed`` and no torque.
    paper : (float, float), optional
        The paper's (RMS speed rad/s, RMS torque N·m) for this test, for the deviations.
    dt : float, optional
        Sample period, s; default ``t[1] − t[0]``.

    Returns
    -------
    dict
        Metric name -> float, or None where undefined (never reached, not a paper test).
    """
    t, w, wd = (np.asarray(x, dtype=float) for x in (t, speed, target))
    i, u = np.asarray(current, dtype=float), np.asarray(command, dtype=float)
    if not (t.shape == w.shape == wd.shape == i.shape == u.shape) or t.ndim != 1 or t.size < 2:
        raise ValueError("episode_metrics: t, speed, target, current and command must be 1-D, "
                         f"equal length >= 2; got shapes {[x.shape for x in (t, w, wd, i, u)]}")
    h = float(t[1] - t[0]) if dt is None else float(dt)
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"episode_metrics: dt must be > 0 s, got {h!r}")
    e = w - wd
    wm = w if speed_measured is None else np.asarray(speed_measured, dtype=float)
    out: dict[str, float | None] = dict.fromkeys(METRICS)
    if torque_measured is not None:
        rs, rt = paper_rms(t, wm, np.asarray(torque_measured, dtype=float), wd)
        out["rms_speed"], out["rms_torque"] = _num(rs), _num(rt)
    if paper is not None:
        out["paper_rms_speed"], out["paper_rms_torque"] = float(paper[0]), float(paper[1])
        for key, ours, ref in (("dev_rms_speed", out["rms_speed"], paper[0]),
                               ("dev_rms_torque", out["rms_torque"], paper[1])):
            out[key] = None if ours is None else 100.0 * (ours - ref) / ref
    out["iae"] = float(np.sum(np.abs(e)) * h)
    out["itae"] = float(np.sum(t * np.abs(e)) * h)
    # reach and settling count from the start of the final target segment
    k0 = last_segment_start(wd)
    t0 = t[k0] - h  # the segment's target took effect one period before its first sample
    kr = reach_index(w[k0:], wd[k0:])
    if kr is not None:
        out["t_reach"] = float(t[k0 + kr] - t0)
        # excursions count from the first crossing of the target, not from the 1 % band edge
        # (which would report the approach itself as an excursion above)
        kc = crossing_index(e[k0:])
        after = e[k0 + (kr if kc is None else kc):]
        out["excursion_below"] = float(max(0.0, -np.min(after)))
        out["excursion_above"] = float(max(0.0, np.max(after)))
    ks = settling_index(w[k0:], wd[k0:])
    out["t_settle"] = None if ks is None else float(t[k0 + ks] - t0)
    out["ss_error"] = float(np.mean(e[t > t[-1] - SS_WINDOW + 1e-9]))
    out["rms_current"] = float(np.sqrt(np.mean(i ** 2)))
    out["peak_current"] = float(np.max(i))
    out["energy"] = float(COIL_RESISTANCE * np.sum(i ** 2) * h)
    out["current_tv"] = float(np.sum(np.abs(np.diff(u))) + abs(u[0]))  # the first step from 0 A counts
    return out


def charged_iae(trace, duration: float) -> float:
    """rad, IAE of a ``Trace`` over ``duration`` s; an episode that stalled (ended early) is
    charged its final error for the rest of the duration, so stalling never pays."""
    dt = float(trace.t[1] - trace.t[0]) if len(trace.t) > 1 else 0.01
    rest = max(0, int(round(duration / dt)) - len(trace.t))
    return float((np.sum(np.abs(trace.speed - trace.target)) + rest * abs(trace.speed[-1] - trace.target[-1])) * dt)


def trace_metrics(trace, paper: tuple[float, float] | None = None,
                  duration: float | None = None) -> dict[str, float | None]:
    """:func:`episode_metrics` of a ``mrb_gym.rollout.Trace``.

    With ``duration`` (s, the scenario's), ``iae`` is :func:`charged_iae`: a stalled episode pays
    its final error for the rest of the duration.  The other metrics cover the samples run.
    """
    m = episode_metrics(trace.t, trace.speed, trace.target, trace.current, trace.command,
                        trace.speed_measured, trace.torque_measured, paper)
    if duration is not None:
        m["iae"] = charged_iae(trace, duration)
    return m


def gain_share(iae: float, iae_pid: float, iae_bound: float | None) -> float | None:
    """Share of the achievable gain, (IAE_pid − IAE) / (IAE_pid − IAE_bound), all in rad.

    1 at the time-optimal bound, 0 at the paper PID, negative when worse than the PID.  None
    without a bound, or when the PID is already at the bound (no gain to share).
    """
    if iae_bound is None or not all(math.isfinite(x) for x in (iae, iae_pid, iae_bound)):
        return None
    room = iae_pid - iae_bound
    if room <= 1e-9 * max(abs(iae_pid), 1.0):
        return None
    return float((iae_pid - iae) / room)


def dip(m: Mapping[str, float | None], target: float) -> float:
    """The largest fall below the target after first reaching it, as a fraction of the target
    (``excursion_below`` / ω_d; 0 for a run that never fell below, or never reached it)."""
    return (m["excursion_below"] or 0.0) / target


DIP_LIMIT = 0.01  # the dip the rig task allows: 1 % of the target (docs/evaluation.md)


def mean_gain_share(iae: Sequence[float], iae_pid: Sequence[float],
                    iae_bound: Sequence[float | None]) -> float | None:
    """:func:`gain_share` averaged over a suite's scenarios (those with a defined share); None if none."""
    got = [g for g in map(gain_share, iae, iae_pid, iae_bound) if g is not None]
    return float(np.mean(got)) if got else None


def suite_summary(rows: Sequence[Mapping[str, float | None]]) -> dict[str, dict[str, float | None]]:
    """Mean and worst case of each metric over a suite.

    Parameters
    ----------
    rows : sequence of dict
        One metrics dict per scenario (from :func:`episode_metrics`).

    Returns
    -------
    dict
        ``{"mean": {name: value}, "worst": {name: value}}``.  A metric that is None in some
        scenario (e.g. the target never reached) has a None worst case for the cost-like
        metrics, since the worst case there is unbounded; its mean covers the defined values.
    """
    if not rows:
        raise ValueError("suite_summary: rows must hold at least one scenario's metrics")
    mean: dict[str, float | None] = {}
    worst: dict[str, float | None] = {}
    for name, (_, how, _) in METRICS.items():
        vals = [r.get(name) for r in rows]
        got = np.array([v for v in vals if v is not None], dtype=float)
        mean[name] = float(np.mean(got)) if got.size else None
        if not how or not got.size or (how == "max" and len(got) < len(vals)):
            worst[name] = None
        elif how == "max":
            worst[name] = float(np.max(got))
        else:
            worst[name] = float(got[np.argmax(np.abs(got))])
    return {"mean": mean, "worst": worst}


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)
