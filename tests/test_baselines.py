"""Baselines: the paper PID against the fitted Tables 2/3, the shifting gate, anti-windup,
the tuned PI's margins against python-control, and the time-optimal bound."""
from __future__ import annotations

import copy

import control
import numpy as np
import pytest

from baselines import PaperPID, TunedPI
from baselines.tuned import design_pi, nominal_params, operating_point, pi_controller
from mrb_gym import metrics, presets, rollout
from mrb_gym.bounds import time_optimal
from mrb_gym.envs import observation as ob
from mrb_gym.scenarios import PAPER_TABLES, PAPER_TESTS, Scenario


def _obs(speed, target, n=None):
    """Observations (n, 8) for speeds/targets in rad/s (other entries zero)."""
    w, wd = np.atleast_1d(speed).astype(float), np.atleast_1d(target).astype(float)
    z = np.zeros_like(w)
    return ob.build_observation(w, w, wd, z, z, z, z, 0.01, 8.0)


@pytest.mark.parametrize("name", sorted(PAPER_TESTS))
def test_pid_reproduces_paper_tables_within_5_percent(name):
    p = presets.get_params("paper")
    tr = rollout.run(PaperPID(i_max=float(p.i_max)), PAPER_TESTS[name], p, seed=0)
    rs, rt = metrics.paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target)
    ref_s, ref_t = PAPER_TABLES[name]["sim"]
    assert abs(rs - ref_s) / ref_s < 0.05
    assert abs(rt - ref_t) / ref_t < 0.05


def test_paper_shifting_gate_never_brakes_at_or_below_target():
    pid = PaperPID()
    rng = np.random.default_rng(1)
    wd = rng.uniform(10.0, 120.0, 500)
    w = wd - rng.uniform(0.0, 30.0, 500)
    w[:50] = wd[:50]  # ω_a = ω_d exactly
    o = _obs(w, wd)
    for _ in range(20):  # also after the integrator and derivative filter have run
        u, _ = pid.predict(o)
        assert np.all(u == 0.0)
    # the gate opens when the wheel is faster than desired
    u, _ = pid.predict(_obs(wd + 0.5, wd))
    assert np.all(u > 0)


def test_tuned_gate_brakes_off_below_band():
    pol = TunedPI("paper", targets=[20.0, 60.0, 100.0])
    rng = np.random.default_rng(2)
    wd = rng.uniform(10.0, 120.0, 500)
    w = wd * (1.0 - pol.gate - rng.uniform(0.0, 0.5, 500))
    for _ in range(20):
        u, _ = pol.predict(_obs(w, wd))
        assert np.all(u == 0.0)
    # at the target it brakes with about the holding current (the PI, not the gate, regulates there)
    pol.reset()
    u, _ = pol.predict(_obs([52.37], [52.37]))
    assert u.item() == pytest.approx(pol.schedule(np.array([52.37]))[2][0], rel=1e-3)


def test_paper_pid_anti_windup_bounds_integrator():
    pid = PaperPID(ki=0.5)
    o = _obs([100.0], [30.0])  # e = 70 rad/s: saturated for a long time
    for _ in range(5000):
        u, _ = pid.predict(o)
    assert u.item() == pytest.approx(8.0)
    assert 0.0 <= pid._integ[0] <= pid.i_max / pid.ki
    # conditional integration: saturated all along, so nothing accumulated
    assert pid._integ[0] == 0.0


def test_tuned_anti_windup_bounds_integrator():
    pol = TunedPI("paper", targets=[20.0, 60.0, 100.0])
    for w in (100.0, 31.0):  # long saturation high, then long small positive error
        o = _obs([w], [30.0])
        for _ in range(20000):
            pol.predict(o)
        assert abs(pol._integ[0]) <= pol.i_max
    # saturated at i_max with e > 0 must not integrate
    pol.reset()
    for _ in range(100):
        pol.predict(_obs([100.0], [30.0]))
    assert pol._integ[0] == 0.0


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_tuned_margins_match_python_control(preset):
    pol = TunedPI(preset, targets=[31.42, 73.31])
    for d in pol.designs:
        # rebuild the loop independently from the reported gains and operating point
        op = d.op
        num, den = control.pade(op.delay, 3)
        plant = (control.tf([op.k_field], [op.inertia, op.b_eff]) * control.tf([1], [op.tau_coil, 1])
                 * control.tf([1], [op.tau_mag, 1]) * control.tf(num, den))
        gm, pm, wpc, wgc = control.margin(pi_controller(d.kp, d.ki) * plant)
        assert d.phase_margin == pytest.approx(pm, rel=1e-6)
        assert d.gain_margin == pytest.approx(gm, rel=1e-6)
        assert d.w_gain_cross == pytest.approx(wgc, rel=1e-6)
        assert d.w_phase_cross == pytest.approx(wpc, rel=1e-6)
        # the tuning rule's targets: 60 deg at the chosen crossover, |L| = 1 there
        assert pm == pytest.approx(60.0, abs=0.5)
        assert wgc == pytest.approx(d.wc_design, rel=0.02)
        assert abs(control.evalfr(pi_controller(d.kp, d.ki) * plant, 1j * wgc)) == pytest.approx(1.0, rel=1e-3)
        assert gm > 2.0  # > 6 dB


def test_operating_point_balances_torques():
    p = nominal_params("paper")
    from mrb_gym.plant import dynamics
    op = operating_point(p, 52.37, 0.01)
    net = (dynamics.drive_torque(52.37, p) - dynamics.brake_torque(52.37, op.i_hold, p.theta_ambient, p)
           - dynamics.bearing_torque(52.37, p))
    assert abs(net) < 1e-6 and 0 < op.i_hold < p.i_max and op.k_field > 0 and op.b_eff > 0


def test_design_rejects_bad_phase_margin():
    op = operating_point(nominal_params("paper"), 50.0, 0.01)
    with pytest.raises(ValueError, match="phase_margin"):
        design_pi(op, phase_margin=95.0)
    with pytest.raises(ValueError, match="target"):
        operating_point(nominal_params("paper"), -1.0, 0.01)


def test_tuned_holds_target_without_steady_error():
    sc = PAPER_TESTS["paper-10kg-500rpm"]
    tr = rollout.run(TunedPI("paper"), sc, "paper", seed=0)
    m = metrics.trace_metrics(tr)
    assert abs(m["ss_error"]) < 0.05 and m["t_settle"] is not None
    pid = metrics.trace_metrics(rollout.run(PaperPID(), sc, "paper", seed=0))
    assert m["current_tv"] < pid["current_tv"]  # less chattering than the near on/off paper PID


def test_time_optimal_is_a_lower_bound():
    sc = PAPER_TESTS["paper-10kg-700rpm"]
    b = time_optimal(sc, "rig")
    assert b.t_switch < b.t_reach  # slow actuator: switch before the target
    assert b.t_settle <= b.t_settle_bang_hold
    assert b.speed.min() >= sc.final_target - 1e-6  # lands without undershoot
    for pol in (PaperPID(), TunedPI("rig")):
        m = metrics.trace_metrics(rollout.run(pol, sc, "rig", seed=0, noise=False))
        assert m["t_reach"] >= b.t_reach - 0.01  # 0.01 s: the policies' sampling period
        if m["t_settle"] is not None:
            assert m["t_settle"] >= b.t_settle - 0.01


def test_time_optimal_rejects_multistep():
    sc = Scenario("two", 120.0, (0.0, 5.0), (80.0, 40.0))
    with pytest.raises(ValueError, match="multi-step"):
        time_optimal(sc)


def _reference_pid(ws, es, dt, kp, ki, kd, tau, i_max):
    """The paper PID + shifting rule written out once more, a scalar loop over the decoded speeds:
    derivative of the measured speed through a first-order filter of ``tau`` s, conditional
    integration while unsaturated, the integrator clamped to [0, i_max/ki], 0 A while e <= 0."""
    a = tau / (tau + dt)
    integ, prev, deriv, out = 0.0, None, 0.0, []
    for w, e in zip(ws, es):
        dw = 0.0 if prev is None else (w - prev) / dt
        deriv = a * deriv + (1.0 - a) * dw
        prev = w
        u_raw = kp * e + ki * integ + kd * deriv
        out.append(min(max(u_raw, 0.0), i_max) if e > 0 else 0.0)
        if e > 0 and 0.0 < u_raw < i_max:
            integ += e * dt
        integ = min(max(integ, 0.0), i_max / ki)
    return np.array(out)


def _trace_pid(w, wd, dt, i_max, kp, ki, kd, tau):
    o = ob.build_observation(w, np.r_[w[0], w[:-1]], np.full_like(w, wd), 0 * w, 0 * w, 0 * w, 0 * w, dt, i_max)
    ws, _, es = ob.speeds_from_observation(o)
    pid = PaperPID(dt=dt, i_max=i_max, kp=kp, ki=ki, kd=kd, deriv_tau=tau)
    got = np.array([pid.predict(o[k])[0].item() for k in range(len(w))])
    return got, _reference_pid(ws, es, dt, kp, ki, kd, tau, i_max), pid


def test_paper_pid_law_step_by_step():
    """Every term of the law against the written-out reference, on speed traces that exercise
    them: a strong derivative (fast deceleration: the output driven below 0 A), saturation at i_max,
    the integrator pushed against its clamp, the error crossing zero (brake off), and small currents
    under 1 A."""
    dt, i_max, wd = 0.01, 8.0, 60.0
    t = np.arange(120) * dt
    w = wd + 30.0 * np.exp(-t / 0.3) * np.cos(2 * np.pi * t / 0.9)  # decaying, crosses the target
    w[40:60] = wd + 0.5  # a small steady error: the integrator winds to its clamp
    got, want, pid = _trace_pid(w, wd, dt, i_max, kp=0.5, ki=40.0, kd=0.6, tau=0.02)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert pid._integ[0] == pytest.approx(i_max / 40.0)  # held at its clamp (frozen while off)
    # a slow approach with a weak integrator: currents of a fraction of an ampere
    w2 = wd + 0.4 + 0.2 * np.cos(t)
    got2, want2, _ = _trace_pid(w2, wd, dt, i_max, kp=1.0, ki=2.0, kd=0.05, tau=0.02)
    np.testing.assert_allclose(got2, want2, rtol=1e-5, atol=1e-6)
    # the traces do reach each regime (else the comparisons above would prove little)
    both = np.r_[want, want2]
    assert (both == i_max).any() and (both == 0.0).any() and ((both > 0.0) & (both < 1.0)).sum() > 20


def test_batched_controllers_clear_only_the_rows_whose_episode_starts():
    """In a vector env each row is its own episode: ``episode_start`` clears that row's memory
    (integrator, previous speed, derivative filter) and no other's, for the PID and the road
    baselines alike; actions are float32, (1,) for one observation and (n, 1) for a batch."""
    pid = PaperPID(ki=0.5, kd=0.03)
    o = _obs([60.1, 60.1, 60.1], [60.0, 60.0, 60.0])  # e = 0.1 rad/s: unsaturated, integrating
    for _ in range(50):
        pid.predict(o)
    integ, prev = pid._integ.copy(), pid._prev.copy()
    assert (integ > 0).all() and np.isfinite(prev).all()
    pid.predict(o, episode_start=np.array([False, True, False]))
    # row 1 starts again: one step's integral (e·dt) and no previous speed; rows 0 and 2 go on
    assert pid._integ[1] == pytest.approx(0.1 * 0.01, rel=1e-3) and pid._integ[0] == pid._integ[2] > integ[0]
    pid.predict(o, episode_start=np.array([False, False, False]))  # no start: memory kept everywhere
    assert pid._integ[1] > 0.0
    u, _ = pid.predict(o)
    assert u.shape == (3, 1) and u.dtype == np.float32
    u1, _ = PaperPID().predict(_obs([70.0], [60.0])[0])
    assert u1.shape == (1,) and u1.dtype == np.float32
    # the road's stateful baselines follow the same rule (their memory attribute, per row)
    from baselines.abs import ABSRule, SlipPI
    from mrb_gym.envs.road import MRBrakeRoadVectorEnv

    venv = MRBrakeRoadVectorEnv(num_envs=2, surface="dry-asphalt", v0=20.0)
    obs, _ = venv.reset(seed=0)
    for pol, attr in ((ABSRule.for_preset("vehicle"), "_u"), (SlipPI.for_preset("vehicle"), "_z")):
        for _ in range(30):
            pol.predict(obs)
        kept = copy.deepcopy(pol)
        kept.predict(obs)  # the same step without a start
        pol.predict(obs, episode_start=np.array([True, False]))
        fresh = type(pol).for_preset("vehicle")
        fresh.predict(obs[:1])  # one step from a cleared memory
        assert getattr(pol, attr)[0] == pytest.approx(getattr(fresh, attr)[0])  # row 0 cleared
        assert getattr(pol, attr)[1] == getattr(kept, attr)[1]  # row 1 untouched
        assert getattr(kept, attr)[0] != pytest.approx(getattr(fresh, attr)[0])  # (so clearing showed)
    # abs-pid passes the starts on to its inner paper PID (its derivative filter shows the clearing)
    from baselines.abs import WheelSpeedPID

    pol = WheelSpeedPID.for_preset("vehicle")
    for _ in range(30):
        obs, *_ = venv.step(pol.predict(obs)[0])
    kept = copy.deepcopy(pol)
    kept.predict(obs)
    pol.predict(obs, episode_start=np.array([True, False]))
    assert pol.pid._deriv[0] == 0.0 != kept.pid._deriv[0] and pol.pid._deriv[1] == kept.pid._deriv[1]


def test_paper_pid_without_integral_or_at_another_period():
    """ki = 0 (a PD with the shifting rule) runs (no division by ki), and ``for_plant`` keeps the period."""
    pid = PaperPID(ki=0.0)
    for _ in range(10):
        u, _ = pid.predict(_obs([70.0], [60.0]))
    assert u.item() == pytest.approx(min(44.0 * 10.0, 8.0))
    assert PaperPID.for_plant(presets.get_params("rig"), dt=0.02).dt == 0.02


@pytest.mark.parametrize("kwargs, name", [({"dt": -0.01}, "dt"), ({"dt": 0.0}, "dt"), ({"i_max": float("nan")}, "i_max"),
                                          ({"deriv_tau": -1.0}, "deriv_tau"), ({"kp": -1.0}, "kp"),
                                          ({"ki": float("inf")}, "ki"), ({"kd": -0.1}, "kd")])
def test_paper_pid_refuses_bad_gains_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=rf"PaperPID\.{name} must be"):
        PaperPID(**kwargs)


@pytest.mark.parametrize("target", [20.0, 60.0, 100.0, 126.0, 127.0, 127.4])
def test_holding_current_balances_the_drive(target):
    """The hold current makes drive = brake + bearing torque at the target (to 1e-6 N·m), down to the
    fractions of an ampere near the drive's free speed."""
    from mrb_gym.bounds import holding_current
    from mrb_gym.plant import dynamics

    p = presets.get_params("rig")
    i, ok = holding_current(p, target, 30.0)
    assert ok and 0.0 < i < float(p.i_max)
    net = dynamics.drive_torque(target, p) - dynamics.brake_torque(target, i, 30.0, p) - dynamics.bearing_torque(target, p)
    assert abs(net) < 1e-6


def test_holding_current_at_the_edges_and_the_bound_checks_its_step():
    from mrb_gym.bounds import BOUND_DT, holding_current, time_optimal

    p = presets.get_params("rig")
    assert holding_current(p, 5000.0, 30.0) == (0.0, True)  # above the drive's free speed: no brake needed
    assert holding_current(p.replace(i_max=1.0), 20.0, 30.0) == (1.0, False)  # 1 A cannot hold 20 rad/s
    sc = PAPER_TESTS["paper-10kg-300rpm"]
    for bad in (0.0, -1e-3, 0.02):
        with pytest.raises(ValueError, match="dt"):
            time_optimal(sc, p, dt=bad)
    to = time_optimal(sc, p)
    n = int(round(sc.duration / BOUND_DT))
    assert to.t.shape == to.speed.shape == to.torque.shape == to.command.shape == (n,)
    assert to.t[0] == pytest.approx(BOUND_DT) and to.t[-1] == pytest.approx(sc.duration)
    assert np.all(np.isfinite(to.torque)) and to.torque[: n // 4].min() > 0.0  # braking at full current
    assert (to.command[to.t <= to.t_switch] == float(p.i_max)).all()
