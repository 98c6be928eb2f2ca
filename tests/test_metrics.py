"""Metrics against closed-form signals."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mrb_gym import metrics


def _ramp(dt=0.01, T=10.0):
    """Speed falling linearly 100 → 50 rad/s over 5 s, then 50 rad/s; target 50."""
    t = dt * np.arange(1, int(round(T / dt)) + 1)
    w = np.maximum(100.0 - 10.0 * t, 50.0)
    return t, w, np.full_like(t, 50.0)


def test_closed_form_ramp():
    t, w, wd = _ramp()
    i = np.where(t < 5.0, 8.0, 2.0)
    m = metrics.episode_metrics(t, w, wd, i, i)
    # IAE of the triangle 50 rad/s × 5 s / 2 (rectangle sum on the samples)
    assert m["iae"] == pytest.approx(125.0, rel=0.02)
    assert m["itae"] == pytest.approx(np.sum(t * np.abs(w - wd)) * 0.01)
    assert m["itae"] == pytest.approx(50 * 25 / 2 - 10 * 125 / 3, rel=0.02)  # ∫0^5 t (50 − 10 t) dt
    assert m["t_reach"] == pytest.approx(4.95, abs=0.011)  # within 1 % = 0.5 rad/s at t = 4.95 s
    assert m["t_settle"] == pytest.approx(4.9, abs=0.011)  # within 2 % = 1 rad/s
    assert m["excursion_below"] == 0.0 and m["excursion_above"] == 0.0
    assert m["ss_error"] == 0.0
    assert m["peak_current"] == 8.0
    assert m["rms_current"] == pytest.approx(math.sqrt((64 * 499 + 4 * 501) / 1000))
    assert m["energy"] == pytest.approx(metrics.COIL_RESISTANCE * (64 * 499 + 4 * 501) * 0.01)
    assert m["current_tv"] == pytest.approx(8.0 + 6.0)
    assert m["rms_speed"] is None and m["dev_rms_speed"] is None  # no torque given, no paper value


def test_excursions_and_never_settling():
    t, w, wd = _ramp()
    w2 = w.copy()
    w2[(t > 6) & (t < 6.5)] = 47.0  # dip 3 rad/s below
    w2[t > 9.5] = 53.0  # ends outside the 2 % band
    m = metrics.episode_metrics(t, w2, wd, np.zeros_like(t), np.zeros_like(t))
    assert m["excursion_below"] == pytest.approx(3.0)
    assert m["excursion_above"] == pytest.approx(3.0)
    assert m["t_settle"] is None
    assert m["ss_error"] == pytest.approx(3.0 * 0.5, abs=0.04)  # last 1 s: half at +3 rad/s


def test_never_reached():
    t = 0.01 * np.arange(1, 101)
    m = metrics.episode_metrics(t, np.full(100, 90.0), np.full(100, 50.0), np.zeros(100), np.zeros(100),
                                np.full(100, 90.0), np.zeros(100), paper=(50.0, 3.0))
    assert m["t_reach"] is None and m["rms_speed"] is None and m["dev_rms_speed"] is None
    assert m["paper_rms_speed"] == 50.0


def test_paper_rms_deviation():
    t, w, wd = _ramp()
    tq = np.full_like(t, 3.0)
    m = metrics.episode_metrics(t, w, wd, tq, tq, w, tq, paper=(50.5, 3.3))
    rs, rt = metrics.paper_rms(t, w, tq, wd)
    assert m["rms_speed"] == rs and m["rms_torque"] == rt == pytest.approx(3.0)
    assert m["dev_rms_torque"] == pytest.approx(100 * (3.0 - 3.3) / 3.3)


def test_multistep_counts_from_last_segment():
    t = 0.01 * np.arange(1, 1001)
    wd = np.where(t < 5.0 - 1e-9, 80.0, 40.0)
    w = np.where(t < 6.0, np.maximum(80.0, 0), 40.0)
    m = metrics.episode_metrics(t, w, wd, np.zeros_like(t), np.zeros_like(t))
    assert m["t_reach"] == pytest.approx(6.0 - 4.99 + 0.0, abs=0.02)


def test_suite_summary_mean_and_worst():
    rows = [{"iae": 1.0, "ss_error": -0.3, "t_settle": 2.0}, {"iae": 3.0, "ss_error": 0.2, "t_settle": None}]
    s = metrics.suite_summary(rows)
    assert s["mean"]["iae"] == 2.0 and s["worst"]["iae"] == 3.0
    assert s["worst"]["ss_error"] == -0.3  # largest magnitude, sign kept
    assert s["mean"]["t_settle"] == 2.0 and s["worst"]["t_settle"] is None  # one never settled
    assert set(s["mean"]) == set(metrics.METRICS)
    with pytest.raises(ValueError, match="rows"):
        metrics.suite_summary([])


def test_bad_inputs():
    with pytest.raises(ValueError, match="equal length"):
        metrics.episode_metrics(np.arange(3.0), np.arange(4.0), np.arange(3.0), np.arange(3.0), np.arange(3.0))
