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


# --- every metric of a two-segment episode, written out from METRICS' definitions ---------------
def _two_segments():
    """10 s at 0.01 s: target 80 then 40 rad/s (switch at sample 300); the speed falls 100 → 70.1,
    brakes to 40 (sample 500), dips 2 rad/s below it, rises 1 rad/s above it, then sits 0.3 above."""
    n, dt = 1000, 0.01
    t = dt * np.arange(1, n + 1)
    k = np.arange(n)
    wd = np.where(k < 300, 80.0, 40.0)
    w = np.select([k < 300, k < 500, k < 600, k < 700],
                  [100.0 - 0.1 * k, 70.0 - 0.15 * (k - 300), 40.0 - 2.0 * np.sin(np.pi * (k - 500) / 100),
                   40.0 + np.sin(np.pi * (k - 600) / 100)], 40.3)
    i = np.where(k < 10, 0.0, 3.0)  # A
    u = np.where(k < 300, 4.0, 2.0)
    u[0] = 5.0  # the first command 5 A, then 4 A, then 2 A from the switch
    return t, w, wd, i, u


def test_episode_metrics_of_a_two_segment_episode():
    t, w, wd, i, u = _two_segments()
    wm, tm = w + 1.0, np.full_like(w, 2.0)  # measured speed 1 rad/s high; load cell 2 N·m
    m = metrics.episode_metrics(t, w, wd, i, u, wm, tm, paper=(60.0, 2.5))
    e = w - wd
    assert m["iae"] == pytest.approx(np.sum(np.abs(e)) * 0.01, rel=1e-12)
    assert m["itae"] == pytest.approx(np.sum(t * np.abs(e)) * 0.01, rel=1e-12)
    # the last segment's target took effect at 3.00 s; within 1 % of 40 (≤ 40.4) at sample 498
    assert m["t_reach"] == pytest.approx(4.99 - 3.00)
    assert m["excursion_below"] == pytest.approx(2.0) and m["excursion_above"] == pytest.approx(1.0)
    # last sample outside the 2 % band (0.8 rad/s): sample 670, sin(0.70 π) = 0.809
    assert m["t_settle"] == pytest.approx(6.72 - 3.00)
    assert m["ss_error"] == pytest.approx(0.3)
    assert m["rms_current"] == pytest.approx(3.0 * math.sqrt(0.99))
    assert m["peak_current"] == 3.0
    assert m["energy"] == pytest.approx(4.0 * 9.0 * 990 * 0.01)  # R ∫ i² dt, R = 4 Ω
    assert m["current_tv"] == pytest.approx(5.0 + 1.0 + 2.0)  # from 0 A to 5, to 4, to 2
    # the paper's RMS on the *measured* speed: its window opens when it first comes within 1 % of
    # the target (101 − 0.1 k ≤ 80.8 at k = 202) and lasts 5 s (500 samples)
    assert m["rms_speed"] == pytest.approx(np.sqrt(np.mean(wm[202:702] ** 2)), rel=1e-12)
    assert m["rms_torque"] == pytest.approx(2.0)
    assert m["dev_rms_speed"] == pytest.approx(100.0 * (m["rms_speed"] - 60.0) / 60.0)
    assert m["dev_rms_torque"] == pytest.approx(-20.0)


def test_trace_metrics_and_charged_iae_of_a_stalled_two_segment_trace():
    from mrb_gym.rollout import Trace

    t, w, wd, i, u = _two_segments()
    z = np.zeros_like(t)
    full = Trace("two", t, w, w + 1.0, wd, z, np.full_like(t, 2.0), i, u, z, z, False, 10.0)
    ref = metrics.episode_metrics(t, w, wd, i, u, w + 1.0, np.full_like(t, 2.0), paper=(60.0, 2.5))
    assert metrics.trace_metrics(full, paper=(60.0, 2.5)) == ref  # every signal passed where it belongs
    # stalled at sample 599 (5.99 s of a 20 s test): the final error, against the *final* target, for the rest
    cut = Trace("two", *(x[:600] for x in (t, w, w, wd, z, z, i, u, z, z)), True, 20.0)
    want = (np.sum(np.abs(w[:600] - wd[:600])) + 1400 * abs(w[599] - 40.0)) * 0.01
    assert metrics.charged_iae(cut, 20.0) == pytest.approx(want, rel=1e-12)
    assert metrics.trace_metrics(cut, duration=20.0)["iae"] == pytest.approx(want, rel=1e-12)
    # the period is the trace's own (0.005 s here); one sample falls back to 0.01 s
    two = Trace("short", np.array([0.005, 0.01]), np.array([10.0, 9.0]), None, np.array([5.0, 5.0]),
                *(None,) * 6, True, 0.02)
    assert metrics.charged_iae(two, 0.02) == pytest.approx((5 + 4 + 2 * 4) * 0.005)
    one = Trace("one", np.array([0.01]), np.array([3.0]), None, np.array([1.0]), *(None,) * 6, True, 0.05)
    assert metrics.charged_iae(one, 0.05) == pytest.approx((2 + 4 * 2) * 0.01)


def test_index_helpers_on_written_out_signals():
    ones = np.ones(4)
    assert metrics.reach_index(np.array([5.0, 3.0, 1.25, 1.0]), ones, band=0.25) == 2  # the band is closed
    assert metrics.reach_index(np.array([5.0, 1.0, 1.0]), ones[:3]) == 1
    assert metrics.reach_index(np.array([5.0, 4.0]), ones[:2]) is None
    assert metrics.crossing_index(np.array([-1.0, 2.0, 3.0, -0.5])) == 1
    assert metrics.crossing_index(np.array([2.0, 1.0, -1.0, 1.0, -1.0])) == 2
    assert metrics.crossing_index(np.array([0.0, 1.0])) == 0
    assert metrics.crossing_index(np.array([1.0, 2.0])) is None
    assert metrics.crossing_index(np.array([])) is None
    tgt = np.full(6, 40.0)
    assert metrics.settling_index(np.array([50.0, 45.0, 40.5, 41.0, 40.2, 40.1]), tgt) == 4
    assert metrics.settling_index(np.array([40.1, 45.0, 40.1]), tgt[:3]) == 2
    assert metrics.settling_index(np.array([40.1, 40.2, 45.0]), tgt[:3]) is None
    assert metrics.settling_index(np.array([40.1, 40.2]), tgt[:2]) == 0
    assert metrics.settling_index(np.array([0.05, 0.3, 0.09]), np.zeros(3)) == 2  # the 0.1 rad/s floor
    assert metrics.last_segment_start(np.array([5.0, 5.0, 3.0, 3.0, 3.0])) == 2
    assert metrics.last_segment_start(np.array([5.0, 5.0, 5.0])) == 0


def test_gain_share_and_the_suite_summary():
    assert metrics.gain_share(250.0, 258.0, 249.5) == pytest.approx(8.0 / 8.5)
    assert metrics.gain_share(249.5, 258.0, 249.5) == pytest.approx(1.0)
    assert metrics.gain_share(262.25, 258.0, 249.5) == pytest.approx(-0.5)
    assert metrics.gain_share(250.0, 258.0, None) is None
    assert metrics.gain_share(250.0, 249.5, 249.5) is None  # the PID at the bound: no gain to share
    assert metrics.gain_share(float("nan"), 258.0, 249.5) is None
    assert metrics.mean_gain_share([250.0, 262.25, 1.0], [258.0, 258.0, 2.0], [249.5, 249.5, None]) == \
        pytest.approx((8.0 / 8.5 - 0.5) / 2)
    assert metrics.mean_gain_share([1.0], [2.0], [None]) is None
    rows = [{"iae": 1.0, "t_reach": None, "ss_error": -2.0}, {"iae": 3.0, "t_reach": 2.0, "ss_error": 1.0}]
    s = metrics.suite_summary(rows)
    assert s["mean"]["iae"] == 2.0 and s["worst"]["iae"] == 3.0
    assert s["mean"]["t_reach"] == 2.0 and s["worst"]["t_reach"] is None  # never reached once: unbounded
    assert s["worst"]["ss_error"] == -2.0 and s["mean"]["ss_error"] == -0.5  # largest in magnitude
    assert s["mean"]["energy"] is None
    with pytest.raises(ValueError, match="at least one"):
        metrics.suite_summary([])


def test_episode_metrics_edges_its_checks_and_its_period():
    t, w, wd, i, u = _two_segments()
    # dt given explicitly is the one used (here twice the samples' spacing)
    assert metrics.episode_metrics(t, w, wd, i, u, dt=0.02)["iae"] == pytest.approx(
        2 * metrics.episode_metrics(t, w, wd, i, u)["iae"])
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="dt must be > 0"):
            metrics.episode_metrics(t, w, wd, i, u, dt=bad)
    # two samples are enough; one, or 2-D arrays, are refused
    two = metrics.episode_metrics(t[:2], w[:2], wd[:2], i[:2], u[:2])
    assert two["iae"] == pytest.approx((20.0 + 19.9) * 0.01)
    with pytest.raises(ValueError, match="1-D, equal length >= 2"):
        metrics.episode_metrics(t[:1], w[:1], wd[:1], i[:1], u[:1])
    with pytest.raises(ValueError, match="1-D, equal length >= 2"):
        metrics.episode_metrics(*(x.reshape(2, -1) for x in (t, w, wd, i, u)))
    # a load cell without a measured speed: the paper RMS is on the true speed
    m = metrics.episode_metrics(t, w, wd, i, u, torque_measured=np.full_like(w, 2.0))
    assert m["rms_speed"] == pytest.approx(np.sqrt(np.mean(w[192:692] ** 2)), rel=1e-12)  # 100 − 0.1 k ≤ 80.8
    # the steady-state window is the last 1 s: samples after t = 9.00 s, not the one at 9.00 s
    w2 = w.copy()
    w2[899] = 140.0
    assert metrics.episode_metrics(t, w2, wd, i, u)["ss_error"] == pytest.approx(0.3)


def test_an_approach_that_never_crosses_the_target_has_no_excursion_below():
    t = 0.01 * np.arange(1, 501)
    w = 40.0 + 30.0 * np.exp(-t)  # from above, within 1 % (0.4 rad/s) after ln(75) = 4.32 s, never below
    m = metrics.episode_metrics(t, w, np.full_like(t, 40.0), np.zeros_like(t), np.zeros_like(t))
    k = int(np.argmax(w <= 40.4))
    assert m["t_reach"] == pytest.approx(t[k]) and m["excursion_below"] == 0.0
    assert m["excursion_above"] == pytest.approx(w[k] - 40.0)  # counted from the reach, as nothing crosses


def test_paper_rms_band_and_the_settling_band_are_closed():
    t = 0.01 * np.arange(1, 1001)
    w = np.maximum(100.0 - 10.0 * t, 50.0)
    # a 10 % band opens the window when the speed is within 5 rad/s of 50: at 5.0 − 0.5 s
    rs, _ = metrics.paper_rms(t, w, np.ones_like(t), np.full_like(t, 50.0), band=0.1)
    k = int(np.argmax(np.abs(w - 50.0) <= 5.0 + 1e-9))
    assert rs == pytest.approx(np.sqrt(np.mean(w[k:k + 500] ** 2)), rel=1e-12)
    assert metrics.settling_index(np.array([51.0, 51.0]), np.array([50.0, 50.0])) == 0  # |e| = 2 % exactly
