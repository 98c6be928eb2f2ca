"""Guards: tests that a deliberate bug in the core makes fail (issue 14's mutation check).

Each test checks a behaviour against something computed independently of the code under
test: the plant step against a fine-step scipy solution of the documented ODE, the paper
PID's output against its control law written out, the stall charge against the formula,
the time-optimal bound's IAE against a replay of its command integrated another way.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines import PaperPID, time_optimal
from mrb_gym import metrics, presets, rollout
from mrb_gym.envs import observation as ob
from mrb_gym.plant import dynamics as D
from mrb_gym.scenarios import PAPER_TESTS
from mrb_gym.targets import bound_iae

DT = 0.01  # s


# -- the plant integrator against an independent reference ---------------------
def _reference_speed(p, omega0: float, cmd, T: float, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """(ω rad/s, coil current A) at t = dt, 2 dt, ..., T from the model equations of
    ``mrb_gym.plant.dynamics``' docstring, written out here and solved by DOP853 at rtol 1e-10.
    ``cmd(t)`` is the command in A; the driver clips it and the dead time delays it."""
    t_lim0 = p.drive_torque + p.drive_torque_per_kg * p.load_mass  # N·m
    slope = p.drive_slip_slope + p.drive_slip_slope_per_kg * p.load_mass  # N·m/(rad/s)
    t_sat = (2.0 * math.pi / 3.0) * p.n_surfaces * (p.r_outer ** 3 - p.r_inner ** 3) * p.tau_sat  # N·m
    c_visc = math.pi / (2.0 * p.gap) * p.n_surfaces * p.viscosity * (p.r_outer ** 4 - p.r_inner ** 4)  # N·m·s/rad

    def rhs(t, y):
        w, i, m, th = y
        td = t - p.dead_time
        u = 0.0 if td < 0.0 else min(max(cmd(td), 0.0), p.i_max)
        x = p.drive_speed - w
        lim = t_lim0 + slope * abs(x)
        t_drive = min(max(p.drive_stiffness * x, -lim), lim)
        t_brake = (t_sat * math.tanh(p.k_field * p.alpha_i * m) * max(1.0 - p.derate_per_k * (th - p.theta_ref), 0.0)
                   + c_visc * w)
        dw = (t_drive - t_brake - p.n_bearings * p.bearing_viscous * w - p.bearing_coulomb) / p.inertia
        return [dw, (u - i) / p.tau_coil, (i - m) / p.tau_mag,
                (t_brake * w - (th - p.theta_ambient) / p.thermal_resistance) / p.heat_capacity]

    n = round(T / dt)
    tt = dt * np.arange(1, n + 1)
    sol = solve_ivp(rhs, (0.0, T), [omega0, 0.0, 0.0, p.theta_ambient], method="DOP853", rtol=1e-10,
                    atol=1e-10, t_eval=tt, max_step=dt / 4)
    assert sol.success
    return sol.y[0], sol.y[1]


def _plant(p, omega0: float, cmd, T: float, substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    s = D.initial_state(p, omega0, dt=DT)
    w, i = [], []
    for k in range(round(T / DT)):
        s = D.step(s, p, cmd(k * DT + 1e-9), DT, substeps)
        w.append(s.omega)
        i.append(s.i_coil)
    return np.array(w), np.array(i)


@pytest.mark.parametrize("preset, tol", [("paper", 0.02), ("rig", 0.005)])
def test_plant_step_matches_a_fine_step_ode_solution(preset, tol):
    """Sudden braking (8 A for 5 s, then 2.5 A) against DOP853: Heun's error is 0.007 rad/s
    (paper actuator, torque rising in 15 ms) and 0.001 rad/s (rig); a corrector that reuses the
    period's starting torque is off by 0.08-0.09 rad/s, so ``tol`` sits between."""
    p = presets.for_scenario(presets.get_params(preset), PAPER_TESTS["paper-10kg-300rpm"])

    def cmd(t):
        return 8.0 if t < 5.0 - 1e-12 else 2.5

    w_ref, i_ref = _reference_speed(p, 127.5, cmd, 10.0)
    assert w_ref.min() < 60.0  # the test brakes hard: the torque term matters
    w, i = _plant(p, 127.5, cmd, 10.0)
    assert np.max(np.abs(w - w_ref)) < tol
    np.testing.assert_allclose(i, i_ref, atol=1e-6)  # the actuator chain is integrated exactly
    w4, _ = _plant(p, 127.5, cmd, 10.0, substeps=4)
    assert np.max(np.abs(w4 - w_ref)) < tol / 4  # second order: 4 substeps, ~16x smaller error


# -- the paper PID's integral action ---------------------------------------------
def _obs(speed, target):
    w, wd = np.atleast_1d(speed).astype(float), np.atleast_1d(target).astype(float)
    z = np.zeros_like(w)
    return ob.build_observation(w, w, wd, z, z, z, z, DT, 8.0)


def test_paper_pid_integrates_the_error_into_its_output():
    """Constant small error (unsaturated, brake on): u_k = kp e + ki k e dt, the control law
    written out; a dead integrator gives a constant u, a sign-flipped one a falling u."""
    kp, ki = 44.0, 2.0
    pid = PaperPID(kp=kp, ki=ki, kd=0.03)
    e = 0.05  # rad/s: kp e = 2.2 A, inside 0..8 A
    o = _obs([30.0 + e], [30.0])
    e_obs = float(ob.speeds_from_observation(o)[2][0])  # the error the float32 observation carries
    u = np.array([pid.predict(o)[0].item() for _ in range(200)])
    k = np.arange(200)
    np.testing.assert_allclose(u, kp * e_obs + ki * k * e_obs * DT, rtol=1e-5)
    assert u[-1] - u[0] == pytest.approx(ki * 199 * e_obs * DT, rel=1e-4)  # 0.02 A of integral action


def test_paper_pid_default_integrator_accumulates_and_freezes_when_braking_stops():
    pid = PaperPID()  # the paper's gains: ki = 0.001 A/rad
    o = _obs([30.05], [30.0])
    for _ in range(100):
        pid.predict(o)
    e_obs = float(ob.speeds_from_observation(o)[2][0])
    assert pid._integ[0] == pytest.approx(100 * e_obs * DT, rel=1e-9)
    before = pid._integ[0]
    for _ in range(50):  # below the target: Eq. 9 switches the brake off and the integrator holds
        assert pid.predict(_obs([29.0], [30.0]))[0].item() == 0.0
    assert pid._integ[0] == before
    pid.reset()
    assert pid.predict(o)[0].item() == pytest.approx(44.0 * e_obs, rel=1e-5)  # reset clears it


# -- stall charging in metrics.charged_iae -----------------------------------------
def _trace(speed, target, dt=DT):
    n = len(speed)
    z = np.zeros(n)
    return rollout.Trace("t", dt * np.arange(1, n + 1), np.asarray(speed, float), np.asarray(speed, float),
                         np.asarray(target, float), z, z, z, z, z, z, n < 2000)


def test_charged_iae_charges_a_stall_its_final_error_for_the_rest_of_the_test():
    rng = np.random.default_rng(3)
    w = np.concatenate([np.linspace(120.0, 0.5, 500), rng.uniform(0.0, 0.9, 10)])  # stalls at 5.1 s
    tr = _trace(w, np.full(w.size, 31.42))
    plain = float(np.sum(np.abs(w - 31.42)) * DT)
    expect = plain + (2000 - w.size) * abs(w[-1] - 31.42) * DT
    assert metrics.charged_iae(tr, 20.0) == pytest.approx(expect, rel=1e-12)
    assert metrics.charged_iae(tr, 20.0) > plain + 400.0  # 14.9 s × ~31 rad/s charged


def test_charged_iae_of_a_full_episode_is_its_iae():
    t = DT * np.arange(1, 2001)
    w = np.maximum(127.5 - 20.0 * t, 52.37)
    tr = _trace(w, np.full(w.size, 52.37))
    m = metrics.episode_metrics(tr.t, tr.speed, tr.target, tr.current, tr.command)
    assert metrics.charged_iae(tr, 20.0) == pytest.approx(m["iae"], rel=1e-12)
    # closed form: the triangle (127.5 − 52.37)² / (2 × 20 rad/s²), sampled after each step
    assert m["iae"] == pytest.approx((127.5 - 52.37) ** 2 / 40.0, rel=0.01)


# -- the time-optimal bound's IAE ---------------------------------------------------
@pytest.mark.parametrize("preset, name", [("paper", "paper-10kg-300rpm"), ("rig", "paper-15kg-700rpm")])
def test_bound_iae_matches_a_replay_of_its_command(preset, name):
    """Replay the bound's command through the plant at 1 ms and integrate |ω − ω_d| with the
    trapezoid rule from t = 0 (the bound sums rectangles after each step): within 0.2 %."""
    sc = PAPER_TESTS[name]
    b = time_optimal(sc, preset)
    p = presets.for_scenario(presets.get_params(preset), sc)
    h = float(b.t[1] - b.t[0])
    s = D.initial_state(p, sc.omega0, dt=h)
    w = [sc.omega0]
    for u in b.command:
        s = D.step(s, p, float(u), h)
        w.append(s.omega)
    err = np.abs(np.array(w) - sc.final_target)
    replay = float(np.sum(0.5 * (err[1:] + err[:-1])) * h)
    assert b.t[-1] == pytest.approx(sc.duration)
    assert bound_iae(sc, preset) == pytest.approx(replay, rel=2e-3)


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_bound_switch_is_the_latest_that_does_not_undershoot(preset):
    """The bound's IAE is set by its switching time.  (It is a time bound, not an IAE bound: the
    paper PID, which dips below the target, scores 198.6 rad against its 199.1 rad here.)"""
    sc = PAPER_TESTS["paper-10kg-500rpm"]
    b = time_optimal(sc, preset)
    # within the bound's 2 s look-ahead after the switch: switching 20 ms later than t_switch goes
    # below the target (the bisection's invariant), 20 ms earlier stays above but costs IAE
    from mrb_gym.bounds import LOOKAHEAD

    p = presets.for_scenario(presets.get_params(preset), sc)
    h = float(b.t[1] - b.t[0])
    k_s = round(b.t_switch / h)
    n = k_s + round(LOOKAHEAD / h)
    iae_window = float(np.sum(np.abs(b.speed[:n] - sc.final_target)) * h)
    for shift, undershoots in ((+20, True), (-20, False)):
        s = D.initial_state(p, sc.omega0, dt=h)
        w = []
        for k in range(n):
            s = D.step(s, p, float(p.i_max if k < k_s + shift else b.i_hold), h)
            w.append(s.omega)
        w = np.array(w)
        assert bool(w.min() < sc.final_target) is undershoots
        if not undershoots:
            assert np.sum(np.abs(w - sc.final_target)) * h > iae_window + 0.1  # rad


# -- stall detection and its charge in every env ---------------------------------------
def _until_stall(step, n_max=2000):
    """Step ``step()`` -> (reward, terminated) until the first env terminates; (k, rewards, terms)."""
    for k in range(n_max):
        r, term = step()
        if np.any(term):
            return k, np.atleast_1d(r), np.atleast_1d(term)
    raise AssertionError("no stall within the episode")


def test_every_env_detects_a_stall_at_the_same_step_and_charges_it_alike():
    """8 A stalls the wheel (ω < 1 rad/s with a 31.42 rad/s target); 0 A beside it does not.
    The single env, the gymnasium vector env and the SB3 adapter terminate the stalled episode
    at the same step with the same charged reward (its final error for the rest of the test)."""
    from agents.vec_env import make_sb3_vec_env
    from mrb_gym.envs import MRBrakeEnv, MRBrakeVectorEnv

    sc = PAPER_TESTS["paper-10kg-300rpm"]
    single = MRBrakeEnv(scenario=sc, noise=False)
    single.reset(seed=0)
    k1, r1, _ = _until_stall(lambda: single.step(np.array([8.0], np.float32))[1:3])
    assert single.sim.state.omega < 1.0 and k1 < 1500
    rest = (sc.duration - single.sim.t) * abs(single.sim.state.omega - sc.final_target)
    assert -r1[0] > rest > 100.0  # the charge dominates the stall step's reward

    vec = MRBrakeVectorEnv(2, scenario=sc, noise=False)
    vec.reset(seed=0)
    both = np.array([[8.0], [0.0]], np.float32)
    k2, r2, t2 = _until_stall(lambda: vec.step(both)[1:3])
    assert (k2, bool(t2[0]), bool(t2[1])) == (k1, True, False)
    assert r2[0] == pytest.approx(r1[0], rel=1e-9)

    sb3 = make_sb3_vec_env(2, seed=0, scenario=sc, noise=False)
    sb3.reset()

    def sb3_step():
        sb3.step_async(both)
        _, r, done, infos = sb3.step_wait()
        if done[0]:
            assert infos[0]["TimeLimit.truncated"] is False  # a termination, not the time limit
        return r, done

    k3, r3, d3 = _until_stall(sb3_step)
    assert (k3, bool(d3[0]), bool(d3[1])) == (k1, True, False)
    assert r3[0] == pytest.approx(r1[0], rel=1e-6)  # float32 rewards


def test_no_stall_when_the_target_is_a_stop_or_the_wheel_still_turns():
    from mrb_gym.envs import MRBrakeEnv
    from mrb_gym.scenarios import Scenario

    stop = MRBrakeEnv(scenario=Scenario("stop", 100.0, (0.0,), (0.0,), 10.0, 15.0), noise=False)
    stop.reset(seed=0)
    for _ in range(1500):  # the wheel stops at 0 rad/s: that is the target, not a stall
        _, _, term, trunc, _ = stop.step(np.array([8.0], np.float32))
        assert not term
    assert trunc and stop.sim.state.omega == 0.0


def test_saturated_reward_pays_the_stall_penalty_once():
    from mrb_gym.envs import MRBrakeEnv
    from mrb_gym.envs.core import RewardConfig

    sc = PAPER_TESTS["paper-10kg-300rpm"]
    runs = []
    for penalty in (100.0, 0.0):
        env = MRBrakeEnv(scenario=sc, noise=False, reward=RewardConfig(kind="saturated", stall_penalty=penalty))
        env.reset(seed=0)
        rewards, term = [], False
        while not term:
            _, r, term, trunc, _ = env.step(np.array([8.0], np.float32))
            assert not trunc
            rewards.append(r)
        runs.append(np.array(rewards))
    with_penalty, without = runs
    assert with_penalty.size == without.size
    np.testing.assert_array_equal(with_penalty[:-1], without[:-1])
    assert with_penalty[-1] - without[-1] == pytest.approx(-100.0)


# -- survivors of the mutation check (docs/testing.md) ---------------------------------
def test_table_model_band_is_the_nearest_at_every_speed():
    """Fig. 4 band of the nearest speed: also below 200 rpm (first band), above 1200 rpm (last)
    and on either side of a midpoint (699 rpm -> 600 rpm band, 701 rpm -> 800 rpm band)."""
    cur = (0.0, 8.0)
    rows = tuple((0.0, 1.0 + j) for j in range(6))  # band j gives (1 + j) N·m at 8 A
    p = presets.get_params("paper").replace(field_model="table", table_current=cur, table_torque=rows)
    rpm = 2 * math.pi / 60  # rad/s per rpm
    for speed_rpm, band in ((0.0, 0), (50.0, 0), (699.0, 2), (701.0, 3), (1200.0, 5), (1500.0, 5)):
        assert D.field_torque(8.0, p.theta_ref, speed_rpm * rpm, p) == pytest.approx(1.0 + band), speed_rpm
    arr = D.field_torque(np.array([8.0, 4.0]), np.full(2, p.theta_ref), np.array([50.0, 1500.0]) * rpm, p)
    np.testing.assert_allclose(arr, [1.0, 3.0])


def test_table_from_yield_switches_the_model_to_the_table():
    pt = D.table_from_yield(presets.get_params("paper"))
    assert pt.field_model == "table" and len(pt.table_torque) == 6


def test_suite_summary_worst_is_the_largest_magnitude_and_all_none_is_none():
    s = metrics.suite_summary([{"ss_error": 0.1, "iae": None}, {"ss_error": -0.4, "iae": None},
                               {"ss_error": 0.3, "iae": None}])
    assert s["worst"]["ss_error"] == -0.4  # not the first row's
    assert s["mean"]["iae"] is None and s["worst"]["iae"] is None


def _sb3(activation: str, normalize: bool):
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.scaling import NormalizedActionVecEnv
    from agents.vec_env import make_sb3_vec_env

    torch.set_num_threads(1)
    env = NormalizedActionVecEnv(make_sb3_vec_env(2, seed=1, scenario="random"))
    if normalize:
        env = VecNormalize(env)
        env.reset()
        for _ in range(20):
            env.step(np.random.default_rng(0).uniform(-1, 1, (2, 1)).astype(np.float32))
        env.training = False
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[activation]
    model = PPO("MlpPolicy", env, seed=2, device="cpu", policy_kwargs=dict(activation_fn=act, net_arch=[16]))
    with torch.no_grad():  # a non-trivial mean layer, so the exported action varies
        model.policy.action_net.weight.normal_(0.0, 1.0, generator=torch.Generator().manual_seed(0))
    return model, (env if normalize else None)


@pytest.mark.parametrize("activation, normalize", [("relu", True), ("tanh", False)])
def test_export_matches_sb3_for_relu_and_without_normalization(activation, normalize):
    from agents.exported import from_sb3
    from agents.sb3_policy import SB3Policy

    model, norm = _sb3(activation, normalize)
    exp = from_sb3(model, norm)
    assert exp.activation == activation
    obs = np.random.default_rng(1).uniform(ob.LOW, ob.HIGH, (2000, ob.OBS_DIM)).astype(np.float32)
    a_sb3, _ = SB3Policy(model, norm).predict(obs)
    a_np, _ = exp.predict(obs)
    assert np.ptp(a_sb3) > 0.5 and np.max(np.abs(a_np - a_sb3)) < 1e-4


def test_exported_policy_refuses_a_wrong_observation_and_saves_anywhere(tmp_path):
    from agents.exported import PRETRAINED, load_policy

    pol = load_policy(PRETRAINED["rig"])
    for bad in (np.zeros(6), np.zeros((3, 6)), np.zeros((2, 2, 8))):
        with pytest.raises(ValueError, match="observation must have shape"):
            pol.predict(bad)
    pol.metadata = {"source": tmp_path / "run", "n": 1}  # a Path is not JSON: saved as its text
    f = pol.save(tmp_path / "new" / "dir" / "p.npz")
    again = load_policy(f)
    assert again.metadata["source"] == str(tmp_path / "run")
    obs = np.random.default_rng(2).uniform(ob.LOW, ob.HIGH, (50, ob.OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(again.predict(obs)[0], pol.predict(obs)[0])


def test_load_pretrained_warns_only_on_a_lag_mismatch():
    import warnings

    from agents.exported import load_pretrained

    for name in ("paper", "rig"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the built-in presets match their own policies
            load_pretrained(name)
    slow = presets.get_params("rig").replace(tau_coil=0.4)
    with pytest.warns(UserWarning, match="actuator lags"):
        load_pretrained(slow)


def _reading(seq=1, t_us=0, speed=100.0, current=2.0, temp=30.0, torque=2.0):
    from hw_adapter import regmap as rm
    from hw_adapter.rigio import Reading

    return Reading(seq, t_us, speed, torque / 0.238, torque, current, temp, 0.0, rm.ST_ENABLED, 100)


@pytest.mark.parametrize("field, at_limit, beyond", [
    ("speed", 160.0, 160.01), ("speed", -1.0, -1.01), ("temp", 120.0, 120.1), ("current", 12.0, 12.01),
    ("current", -12.0, -12.01), ("torque", 50.0, 50.01)])
def test_supervisor_limits_trip_beyond_not_at_the_limit(field, at_limit, beyond):
    from hw_adapter.supervisor import Limits, Supervisor, Trip

    Supervisor(Limits(), 0.01).check_reading(_reading(**{field: at_limit}))
    with pytest.raises(Trip):
        Supervisor(Limits(), 0.01).check_reading(_reading(**{field: beyond}))


def test_supervisor_speed_jump_uses_the_rig_clock():
    """600 rad/s² + 2 rad/s allowed: 20 rad/s in 50 ms (rig time stamps in µs, wrapping at 2³²)
    is plausible; in 10 ms it is not; a gap of 1 s or more falls back to the control period."""
    from hw_adapter.supervisor import Limits, Supervisor, Trip

    for t0 in (0, 0xFFFFFFFF - 20_000):  # also across the uint32 wrap
        s = Supervisor(Limits(), 0.01)
        s.check_reading(_reading(1, t0, 100.0))
        s.check_reading(_reading(2, (t0 + 50_000) & 0xFFFFFFFF, 80.0))  # 20 rad/s in 50 ms: fine
        with pytest.raises(Trip, match="jumped"):
            s.check_reading(_reading(3, (t0 + 60_000) & 0xFFFFFFFF, 60.0))  # 20 rad/s in 10 ms
    s = Supervisor(Limits(), 0.01)
    s.check_reading(_reading(1, 0, 100.0))
    with pytest.raises(Trip, match="jumped"):
        s.check_reading(_reading(2, 2_000_000, 80.0))  # 2 s on the rig clock: judged over 10 ms


def test_supervisor_limits_are_validated():
    from hw_adapter.supervisor import Limits

    Limits(stale_ticks=1)  # the smallest valid count
    for bad in ({"stale_ticks": 0}, {"i_max": 0.0}, {"max_speed": float("nan")}, {"slew_rate": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Limits(**bad)
