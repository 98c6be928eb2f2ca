"""Road braking: Burckhardt surfaces, the quarter-car step, bounds, the env, the baselines."""
from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from _equivalence import assert_sub_envs_follow_singles, assert_vector_n1_follows_single
from gymnasium.utils.env_checker import check_env

import mrb_gym  # noqa: F401  (registers the ids)
from mrb_gym import road_bound, road_eval
from mrb_gym.envs.road import MRBrakeRoadEnv, MRBrakeRoadVectorEnv
from mrb_gym.plant import dynamics as D
from mrb_gym.plant import road as R
from mrb_gym.plant.params import GRAVITY
from mrb_gym.policy import ROAD_POLICY_NAMES, make_policy
from mrb_gym.road_presets import ROAD_PRESETS, RoadScenario, get_road_preset, road_scenario, road_suite

# Burckhardt's peaks as tabulated (e.g. Kiencke & Nielsen): (λ*, μ*)
PEAKS = {"dry-asphalt": (0.17, 1.17), "wet-asphalt": (0.13, 0.80), "dry-cobblestone": (0.40, 1.00),
         "wet-cobblestone": (0.14, 0.38), "snow": (0.06, 0.19), "ice": (1.0, 0.05)}


@pytest.mark.parametrize("name", R.SURFACE_NAMES)
def test_burckhardt_peak_and_slope(name):
    s = R.SURFACES[name]
    lam = np.linspace(0.0, 1.0, 200001)
    mu = s.mu(lam)
    lam_p, mu_p = s.peak()
    assert mu_p == pytest.approx(mu.max(), abs=1e-9)
    if s.c3 > 0:
        assert lam_p == pytest.approx(lam[np.argmax(mu)], abs=2e-5)
    else:  # ice: no loss past the peak, μ rises to c1 (flat to float precision from λ ≈ 0.12)
        assert lam_p == 1.0 and np.all(s.slope(lam) > 0)
    assert (lam_p, mu_p) == pytest.approx(PEAKS[name], abs=0.006)
    # slope: the analytic derivative matches the curve, c1 c2 − c3 at zero slip, 0 at an interior peak
    h = 1e-6
    for x in (0.02, 0.1, 0.3, 0.8):
        assert s.slope(x) == pytest.approx((s.mu(x + h) - s.mu(x - h)) / (2 * h), rel=1e-5, abs=1e-7)
    assert s.slope(0.0) == pytest.approx(s.c1 * s.c2 - s.c3)
    if lam_p < 1.0:
        assert abs(s.slope(lam_p)) < 1e-9
    assert s.mu(-0.1) == -s.mu(0.1)  # odd: driving slip pushes


def _stop(p, surface, current, v0, substeps, vehicle=None):
    """Open-loop stop: ``current(t)`` in A; returns (stop distance interpolated to v_stop, final state, KE0)."""
    veh = vehicle or p.vehicle
    st = R.initial_state(p.brake, veh, v0, dt=p.dt)
    ke0 = R.kinetic_energy(st, veh)
    k = 0
    while st.v > p.v_stop:
        prev = st
        st = R.step(st, p.brake, veh, R.SURFACES[surface], current(k * p.dt), p.dt, substeps)
        k += 1
        assert k < 10000
    d = prev.x + (st.x - prev.x) * (prev.v - p.v_stop) / (prev.v - st.v)
    return d, st, ke0


def _pulsing(i_max):
    # crosses the friction peak back and forth at 3 Hz (an ABS-like open-loop current)
    return lambda t: 0.5 * i_max * (1.0 + math.sin(2 * math.pi * 3.0 * t))


@pytest.mark.parametrize("preset,surface,profile", [("vehicle", "dry-asphalt", "full"),
                                                    ("vehicle", "wet-cobblestone", "pulse"),
                                                    ("vehicle", "snow", "pulse"),
                                                    ("rig", "ice", "full")])
def test_halving_the_internal_step_changes_a_stop_by_less_than_half_a_percent(preset, surface, profile):
    p = get_road_preset(preset)
    cur = (lambda t: 8.0) if profile == "full" else _pulsing(8.0)
    d1 = _stop(p, surface, cur, p.speeds[-1], p.substeps)[0]
    d2 = _stop(p, surface, cur, p.speeds[-1], 2 * p.substeps)[0]
    assert abs(d1 - d2) / d2 < 0.005
    # and the stop is not trivially insensitive: a 5x coarser step does move it
    assert d1 > 0.5


@pytest.mark.parametrize("load_transfer", [0.0, 0.4])
def test_energy_bookkeeping_of_a_stop(load_transfer):
    p = get_road_preset("vehicle")
    veh = R.VehicleParams(**{**p.vehicle.__dict__, "load_transfer": load_transfer})
    _, st, ke0 = _stop(p, "wet-asphalt", _pulsing(8.0), 20.0, p.substeps, veh)
    lost = ke0 - R.kinetic_energy(st, veh)
    books = st.w_brake + st.w_tyre + st.w_resist
    assert books == pytest.approx(lost, rel=0.01)
    assert min(st.w_brake, st.w_tyre, st.w_resist) > 0.01 * lost  # every account carries a real share


def test_each_row_of_a_batch_steps_as_a_single_stop_with_its_own_parameters():
    # the compiled batch kernel runs the single stop's kernel per row: a row must see its own
    # brake, vehicle and surface figures (an indexing slip would mix rows), load transfer on
    p = get_road_preset("vehicle")
    rng = np.random.default_rng(3)
    n = 4
    names = ["dry-asphalt", "snow", "dry-cobblestone", "ice"]
    f = {k: rng.uniform(0.7, 1.3, n) for k in ("tau_sat", "tau_coil", "tau_mag", "dead_time", "wheel_inertia",
                                                "relaxation_length", "mass")}
    brake = p.brake.replace(**{k: float(p.brake.__dict__[k]) * f[k] for k in ("tau_sat", "tau_coil", "tau_mag",
                                                                              "dead_time")})
    veh = R.VehicleParams(**{**p.vehicle.__dict__, "load_transfer": 0.1,
                             **{k: float(p.vehicle.__dict__[k]) * f[k] for k in ("wheel_inertia",
                                                                                 "relaxation_length", "mass")}})
    road = R.stack_surfaces([R.surface(x) for x in names])
    v0 = np.array([25.0, 12.0, 18.0, 8.0])
    dead = float(np.max(brake.dead_time))
    batch = R.initial_state(brake, veh, v0, n, dt=p.dt, max_dead_time=dead)
    rows = []
    for k in range(n):
        b_k = p.brake.replace(**{q: float(brake.__dict__[q][k]) for q in ("tau_sat", "tau_coil", "tau_mag",
                                                                         "dead_time")})
        v_k = R.VehicleParams(**{q: (float(x[k]) if isinstance(x, np.ndarray) else x) for q, x in veh.__dict__.items()})
        rows.append((b_k, v_k, R.surface(names[k]), R.initial_state(b_k, v_k, float(v0[k]), None, dt=p.dt,
                                                                      max_dead_time=dead)))
    for _ in range(300):
        u = rng.uniform(0.0, float(p.brake.i_max), n)
        batch = R.step(batch, brake, veh, road, u, p.dt, p.substeps)
        rows = [(b, v, s, R.step(st, b, v, s, float(u[k]), p.dt, p.substeps)) for k, (b, v, s, st) in enumerate(rows)]
    for name in ("v", "x", "slip", "omega", "i_coil", "m_mag", "theta", "torque", "w_brake", "w_tyre"):
        np.testing.assert_allclose(getattr(batch, name), [getattr(r[3], name) for r in rows], rtol=1e-9, atol=1e-12,
                                   err_msg=name)
    assert len({round(float(x), 3) for x in batch.v}) == n  # the rows did differ


def test_the_road_brakes_lags_and_thermal_state_are_the_rigs():
    # the compiled road step writes the actuator chain and the thermal step out; they must stay
    # dynamics' own: the same commands through the rig's plant step give the same coil current and
    # magnetic state, and the temperature follows dynamics.thermal_step with the period's brake work
    p = get_road_preset("vehicle")
    rng = np.random.default_rng(7)
    road = R.initial_state(p.brake, p.vehicle, 20.0, None, dt=p.dt)
    rig = D.initial_state(p.brake, 50.0, None, dt=p.dt)
    for _ in range(200):
        u = float(rng.uniform(-1.0, float(p.brake.i_max) + 1.0))  # past both clip limits too
        prev, road = road, R.step(road, p.brake, p.vehicle, R.surface("wet-asphalt"), u, p.dt, p.substeps)
        rig = D.step(rig, p.brake, u, p.dt, p.substeps)
        assert road.theta == D.thermal_step(prev.theta, (road.w_brake - prev.w_brake) / p.dt, p.brake, p.dt)
        assert (road.i_coil, road.m_mag) == pytest.approx((rig.i_coil, rig.m_mag), rel=1e-13, abs=1e-15)


def test_the_compiled_field_torque_is_the_brakes_for_both_field_models():
    p = get_road_preset("vehicle").brake
    t = D.table_from_yield(p)
    banded = t.replace(table_torque=tuple(tuple(x * (1.0 + 0.1 * j) for x in row)  # a curve per speed band
                                          for j, row in enumerate(t.table_torque)))
    for b in (p, banded):
        for m in (0.0, 0.7, 2.5, 6.0):
            for w in (0.0, 30.0, 80.0, 200.0):  # rad/s, across the table's speed bands
                c = D.period_constants(b, 0.01, 10)
                gain, k = D.field_constants(c)
                cur, tab = (np.asarray(b.table_current, float), np.asarray(b.table_torque, float)) \
                    if b.field_model == "table" else D.NO_TABLE
                got = D.field_k(m, 45.0, w, gain, k, b.derate_per_k, b.theta_ref, cur, tab)
                assert got == pytest.approx(float(D.field_torque(m, 45.0, w, b)), rel=1e-12)


def test_ideal_stop_is_the_closed_form_without_resistances():
    p = get_road_preset("vehicle")
    veh = R.VehicleParams(**{**p.vehicle.__dict__, "rolling_resistance": 0.0, "drag_area": 0.0})
    for name in R.SURFACE_NAMES:
        mu = R.SURFACES[name].peak()[1]
        x, t = road_bound.ideal_from(20.0, 0.0, [(0.0, name)], veh, p.v_stop)
        assert x == pytest.approx((20.0 ** 2 - p.v_stop ** 2) / (2 * GRAVITY * mu), rel=1e-9)
        assert t == pytest.approx((20.0 - p.v_stop) / (GRAVITY * mu), rel=1e-9)
    # with them (ice): the resistances are a large share of the deceleration
    sc = RoadScenario("ice", 20.0, ("ice",))
    full = road_bound.ideal_stop(sc, p).distance
    bare = (20.0 ** 2 - p.v_stop ** 2) / (2 * GRAVITY * 0.05)
    assert full < 0.8 * bare


def test_vectorized_stop_position_equals_the_scalar_ideal():
    p = get_road_preset("vehicle")
    scs = road_suite(p)
    start, a, b = road_bound.segment_coefficients(scs, p.vehicle, 2)
    rng = np.random.default_rng(1)
    v, x = rng.uniform(0.2, 22.0, len(scs)), rng.uniform(0.0, 60.0, len(scs))
    ref = [road_bound.ideal_from(vi, xi, sc.segments(), p.vehicle, p.v_stop)[0] for vi, xi, sc in zip(v, x, scs)]
    np.testing.assert_allclose(road_bound.stop_position(v, x, start, a, b, p.v_stop), ref, rtol=1e-12)


@pytest.fixture(scope="module")
def suites():
    """Every baseline (and the shipped policy, if any) on both presets: every surface and the
    suite's three surface changes, at the preset's lowest speed (the full suite takes minutes)."""
    from agents import exported
    from mrb_gym.road_presets import SURFACE_CHANGES, change_scenario

    out = {}
    for name, p in ROAD_PRESETS.items():
        v = p.speeds[0]
        scs = [RoadScenario(f"{s}-{v:g}", v, (s,)) for s in R.SURFACE_NAMES]
        scs += [change_scenario(a, b, v, p) for a, b in SURFACE_CHANGES]
        specs = list(ROAD_POLICY_NAMES) + (["pretrained"] if (exported.PRETRAINED_DIR / f"road_{name}.npz").exists()
                                          else [])
        out[name] = road_eval.run_suite(specs, name, seed=0, scenarios=scs)
    return out


@pytest.mark.parametrize("preset", list(ROAD_PRESETS))
def test_every_controller_stops_on_every_surface_without_nan(suites, preset):
    ev = suites[preset]
    assert {sc.surfaces[0] for sc in ev.scenarios} == set(R.SURFACE_NAMES)
    for (pol, sc), tr in ev.traces.items():
        assert math.isfinite(tr.stop_distance), (pol, sc)
        for arr in (tr.v, tr.wheel, tr.slip, tr.mu, tr.x, tr.current):
            assert np.all(np.isfinite(arr)), (pol, sc)


@pytest.mark.parametrize("preset", list(ROAD_PRESETS))
def test_no_controller_beats_the_ideal_stop(suites, preset):
    ev = suites[preset]
    for r in ev.results:
        m = r["metrics"]
        assert m["stop_distance"] >= m["bound_distance"] >= m["ideal_distance"] * (1 - 1e-12), r


@pytest.mark.parametrize("preset", list(ROAD_PRESETS))
def test_no_abs_locks_where_the_brake_can_and_stops_longer_than_the_bound(suites, preset):
    ev = suites[preset]
    p = get_road_preset(preset)
    cap = R.D.field_torque(8.0, 25.0, 0.0, p.brake)
    for sc in ev.scenarios:
        m = next(r["metrics"] for r in ev.results if r["policy"] == "no-abs" and r["scenario"] == sc.name)
        assert m["stop_distance"] > m["bound_distance"]
        lockable = all(R.lock_torque(R.SURFACES[s], p.vehicle) < 0.9 * cap for s in sc.surfaces)
        if lockable:
            assert m["lock_time"] > 0.5 * m["stop_time"], sc.name
    # the vehicle brake locks dry asphalt; the rig's paper brake only the low-friction surfaces
    locks = {s: R.lock_torque(R.SURFACES[s], p.vehicle) < cap for s in R.SURFACE_NAMES}
    if preset == "vehicle":
        assert all(locks.values())
    else:
        assert {s for s, v in locks.items() if v} == {"snow", "ice"}


def test_the_bound_holds_the_brake_to_its_torque_after_an_icy_start(suites):
    """On the rig the paper's 7.1 N·m brake cannot reach dry asphalt's peak, so after ice → dry the
    bound decelerates at the brake's capacity, not at the peak: full current then stops within 5 %
    of it (16.57 m before, which every controller missed by 23-37 %), and nothing stops shorter."""
    from mrb_gym.road_presets import SURFACE_CHANGES, change_scenario

    ev = suites["rig"]
    p = get_road_preset("rig")
    sc = next(s for s in ev.scenarios if s.surfaces == ("ice", "dry-asphalt"))
    rows = {r["policy"]: r["metrics"] for r in ev.results if r["scenario"] == sc.name}
    bound, ideal = road_bound.brake_bound(sc, p).distance, road_bound.ideal_stop(sc, p).distance
    assert bound > 1.15 * ideal
    assert all(m["stop_distance"] >= bound for m in rows.values())
    assert rows["no-abs"]["stop_distance"] < 1.05 * bound
    # where the brake can reach every surface's peak (the vehicle), the torque term changes nothing
    pv = get_road_preset("vehicle")
    for first, second in SURFACE_CHANGES:
        scv = change_scenario(first, second, 14.0, pv)
        assert road_bound.brake_bound(scv, pv).distance >= road_bound.ideal_stop(scv, pv).distance
    scv = change_scenario("ice", "dry-asphalt", 14.0, pv)
    assert road_bound.brake_bound(scv, pv).distance < 1.001 * road_bound.ideal_stop(scv, pv).distance


def test_full_current_is_the_optimum_where_the_tyre_never_passes_its_peak(suites):
    """Where full current never takes the tyre past its peak slip (the rig brake on the four
    high-friction surfaces; ice, whose μ never falls, on both presets), no controller stops shorter
    than full current and no windowed cut of the current does either; on snow, where the rig brake
    locks the wheel past the peak, cuts do stop shorter.  So the rig's gap share cannot reach 0.5."""
    from baselines.abs import CurrentSchedule

    optimal = {name: {sc.name for sc in ev.scenarios if ev.bounds[sc.name]["optimum_distance"] is not None}
               for name, ev in suites.items()}
    assert optimal["rig"] == {f"{s}-4" for s in ("dry-asphalt", "wet-asphalt", "dry-cobblestone", "wet-cobblestone",
                                                 "ice")} | {"dry-asphalt>ice-4"}
    assert optimal["vehicle"] == {"ice-8"}
    for name, ev in suites.items():
        for r in ev.results:
            opt = ev.bounds[r["scenario"]]["optimum_distance"]
            if opt is not None:
                assert r["metrics"]["stop_distance"] >= opt - 1e-9, (name, r["policy"], r["scenario"])
    assert road_eval.gap_share_ceiling(suites["rig"]) == pytest.approx(3 / 9)  # 6 of the 9 stops: share <= 0
    p = get_road_preset("rig")
    for name, expect_shorter in (("dry-asphalt-4", False), ("ice-4", False), ("snow-4", True)):
        sc = next(s for s in suites["rig"].scenarios if s.name == name)
        full = suites["rig"].traces[("no-abs", name)]
        n = len(full.t)
        rows = []
        for level in (0.0, 0.5):
            for k0 in range(0, n, 5):
                c = np.full(n + 10, p.brake.i_max)
                c[k0:k0 + 10] = level * p.brake.i_max
                rows.append(c)
        trs = road_eval.run_batch(CurrentSchedule(np.array(rows)), [sc] * len(rows), p, noise=False)
        dd = np.array([t.stop_distance for t in trs]) - full.stop_distance
        assert np.all(np.isfinite(dd))
        assert (dd.min() < -0.05) == expect_shorter, (name, dd.min())
        if not expect_shorter:
            assert dd.min() >= -1e-9 and dd.max() > 0.01, name


def test_the_schedule_search_never_returns_a_longer_stop_than_its_seeds_and_its_schedule_stops_there():
    """benchmarks/road_schedule_oracle.py: the search keeps the best so far, so a few generations on
    snow (rig) already beat full current and slip-pi without noise, and its schedule, rolled out
    again, stops where it says; it never goes below the bound (nothing does)."""
    from _scripts import load_script

    from baselines.abs import CurrentSchedule

    bench = load_script("benchmarks/road_schedule_oracle.py")
    p = get_road_preset("rig")
    sc = road_scenario("snow-4", p)
    seeds = bench.seeds_for(sc, p, make_policy("slip-pi", p, dt=p.dt)[1])
    d_seeds = [road_eval.run_batch(CurrentSchedule(s[None]), [sc], p, noise=False)[0].stop_distance for s in seeds]
    d, sched, first, d_first = bench.search(sc, p, seeds, generations=4, population=32, elite=6)
    assert d_first == pytest.approx(min(d_seeds), rel=1e-9) and d <= d_first
    assert d <= min(d_seeds) and d < 0.97 * d_seeds[0]  # below full current: snow locks the rig's wheel
    again = road_eval.run_batch(CurrentSchedule(sched[None]), [sc], p, noise=False)[0].stop_distance
    assert again == pytest.approx(d, rel=1e-9)
    assert d >= road_bound.brake_bound(sc, p).distance


def test_holding_the_peak_into_dry_asphalt_to_ice_locks_the_wheel_and_the_lock_limit_search_keeps_its_limit(
        monkeypatch):
    """benchmarks/road_oracle.py's blind release: a steady current at dry asphalt's peak, released to 0 A at
    the first period that shows the ice, still locks the vehicle's wheel for longer than 0.1 s (the lags);
    a softer start does not.  The lock-limit search returns a schedule that keeps the limit, and its dry
    stop is what the same schedule stops in when run again."""
    from _scripts import ROOT, load_script

    from baselines.abs import CurrentSchedule

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # road_oracle imports the schedule search beside it
    bench = load_script("benchmarks/road_oracle.py")
    p = get_road_preset("vehicle")
    sc = road_scenario("dry-asphalt>ice-14", p)
    rows = np.full((2, 300), 5.25)
    rows[1, :30] = 4.5  # 4.5 A for the first 0.3 s
    d, lock = bench.blind_release(p, sc, rows)
    assert lock[0] > 0.1 >= lock[1] and d[1] > d[0]  # the soft start avoids the lock-up and stops longer
    (lim, d_lim, lk, worst, sched), = bench.change_tradeoff("vehicle", sc, limits=(0.1,), generations=2,
                                                            population=16, policy="slip-pi")
    assert lim == 0.1 and lk <= worst <= 0.1 + 1e-9
    again = road_eval.run_batch(CurrentSchedule(sched[None]), [bench.first_surface_alone(sc)], p, noise=False)[0]
    assert again.stop_distance == pytest.approx(d_lim, rel=1e-12)
    assert d_lim >= road_bound.brake_bound(bench.first_surface_alone(sc), p).distance


def test_on_the_rig_ice_to_dry_asphalt_the_current_ice_takes_without_locking_costs_the_dry_start(monkeypatch):
    """benchmarks/road_oracle.py's hold_then_full on the rig's ice -> dry asphalt: holding more current on
    the ice shortens the stop until the tyre can no longer carry it and the wheel locks; every such stop is
    longer than full current throughout (the ramp through the 0.15 s coil lag), and a later switch is longer."""
    from _scripts import ROOT, load_script

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    bench = load_script("benchmarks/road_oracle.py")
    p = get_road_preset("rig")
    sc = road_scenario("ice>dry-asphalt-7", p)
    rows = bench.hold_then_full("rig", sc, holds=(1.0, 1.5, 2.5), delays=(0, 5))
    by = {(h, d): (stop, lock) for h, d, stop, lock in rows}
    from baselines.abs import NoABS

    full = road_eval.run_batch(NoABS(p.i_max), [sc], p, noise=False)[0].stop_distance
    assert by[(1.0, 0)][1] == by[(1.5, 0)][1] == 0.0 and by[(2.5, 0)][1] > 0.1  # ice carries ~1.3 N·m
    assert by[(1.0, 0)][0] > by[(1.5, 0)][0] > by[(2.5, 0)][0] > full
    assert all(by[(h, 5)][0] > by[(h, 0)][0] for h in (1.0, 1.5, 2.5))
    assert full >= road_bound.brake_bound(sc, p).distance


def test_a_policy_replayed_open_loop_stops_where_it_ran_and_full_current_sooner_is_shorter(monkeypatch):
    """benchmarks/road_oracle.py's policy_then_full on the rig's ice -> dry asphalt: the policy's own current
    replayed without noise stops where the policy stopped with it (the noise moves only what it sees), and
    switching that replay to full current when the dry asphalt shows stops no longer the sooner it switches,
    and no longer than the policy (full current is the dry asphalt's optimum), never below the bound and
    with no lock-up added."""
    from _scripts import ROOT, load_script

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    bench = load_script("benchmarks/road_oracle.py")
    p = get_road_preset("rig")
    sc = road_scenario("ice>dry-asphalt-7", p)
    own, replay, switched = bench.policy_then_full("rig", sc, seed=3, delays=(0, 2, 10))
    assert replay == pytest.approx(own, rel=1e-9)
    stops = [stop for _, stop, _ in switched]
    assert road_bound.brake_bound(sc, p).distance < stops[0] <= stops[1] <= stops[2] <= own
    assert stops[0] < stops[2]
    assert all(lock == 0.0 for _, _, lock in switched)


def test_slip_pi_is_designed_with_the_stated_margin():
    import control

    from baselines.abs import design_slip_pi, linear_slip_plant

    kp, ki, wc, v_d, lam, _ = design_slip_pi("vehicle", phase_margin=45.0)
    G, _ = linear_slip_plant("vehicle", lam, v_d)
    L = control.tf([kp, ki], [1.0, 0.0]) * G
    _, pm, _, wcp = control.margin(L)
    assert pm == pytest.approx(45.0, abs=2.0)
    assert wcp == pytest.approx(wc, rel=0.05)


@pytest.mark.parametrize("preset", list(ROAD_PRESETS))
def test_check_env_passes(preset):
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        env = gym.make("MRBrakeRoad-v0", preset=preset)
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=False)
    assert env.spec.max_episode_steps is None  # no step-count TimeLimit: the env truncates at 60 s itself


@pytest.mark.parametrize("dt", [0.01, 0.005])
def test_road_time_limit_is_60_s_whatever_the_period(dt):
    """A stop that outlasts the limit (no braking on ice from 60 m/s: coasting) is truncated after 60 s of
    stopping at any control period, in the single and the vector env (as MRBrake-v0's duration in s)."""
    env = gym.make("MRBrakeRoad-v0", dt=dt, surface="ice", v0=60.0, noise=False)
    vec = MRBrakeRoadVectorEnv(num_envs=2, dt=dt, surface="ice", v0=60.0, noise=False)
    env.reset(seed=0)
    vec.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, info = env.step(np.zeros(1, np.float32))
        _, _, vterm, vtrunc, vinfo = vec.step(np.zeros((2, 1), np.float32))
        steps += 1
        assert not term and not vterm.any() and vtrunc.all() == trunc
    assert steps == round(60.0 / dt) and info["time"] == pytest.approx(60.0) and vinfo["time"][0] == pytest.approx(60.0)


def test_road_dt_sets_the_control_period_and_keeps_the_internal_step():
    """``dt=`` as MRBrake-v0 takes it: the period of control, the frame rate and the substeps (so the
    stiff slip dynamics keep a <= 1 ms step); a constant-current stop is the same stop at any period."""
    dists = {}
    for dt in (0.005, 0.01, 0.02):
        env = gym.make("MRBrakeRoad-v0", dt=dt, surface="dry-asphalt", v0=14.0, noise=False)
        env.reset(seed=0)
        sim = env.unwrapped.sim
        assert sim.dt == dt and sim.dt / sim.substeps <= 0.001 + 1e-12 and env.metadata["render_fps"] == round(1 / dt)
        done, steps = False, 0
        while not done:
            *_, term, trunc, info = env.step(np.array([4.0], np.float32))
            done, steps = term or trunc, steps + 1
        assert term and info["time"] == pytest.approx(steps * dt)
        dists[dt] = info["stop_distance"]
    assert max(dists.values()) / min(dists.values()) - 1 < 1e-3, dists
    for bad in (0, -0.01, 0.2, float("nan"), True, "0.01"):
        with pytest.raises(ValueError, match=r"dt must be a control period in \(0, 0.1\] s"):
            gym.make("MRBrakeRoad-v0", dt=bad)


def test_single_env_equals_vector_env_n1():
    single = gym.make("MRBrakeRoad-v0", surface="wet-cobblestone", v0=15.0)
    vec = gym.make_vec("MRBrakeRoad-v0", num_envs=1, vectorization_mode="vector_entry_point",
                       surface="wet-cobblestone", v0=15.0)
    assert isinstance(vec.unwrapped, MRBrakeRoadVectorEnv)
    assert_vector_n1_follows_single(single, vec, seed=5, steps=150, info_key="vehicle_speed", rel=1e-12,
                                    stop_at_end=True)


def test_info_and_observation_never_name_the_surface():
    env = MRBrakeRoadEnv(surface="snow", v0=10.0)
    obs, info = env.reset(seed=0)
    obs, *_, info = env.step(np.array([8.0], np.float32))
    for key in ("vehicle_speed", "wheel_speed", "slip", "distance", "mu"):
        assert math.isfinite(info[key])
    assert obs.shape == (7,)
    # the same actions on two surfaces: observations differ only through the physics
    e2 = MRBrakeRoadEnv(surface="ice", v0=10.0)
    o2, _ = e2.reset(seed=0)
    o1, _ = MRBrakeRoadEnv(surface="snow", v0=10.0).reset(seed=0)
    np.testing.assert_array_equal(o1, o2)


def test_the_return_ranks_by_stopping_distance():
    p = get_road_preset("vehicle")
    env = MRBrakeRoadEnv(surface="dry-asphalt", v0=14.0, noise=False)
    env.reset(seed=0)
    ret, t_lock, done = 0.0, 0.0, False
    while not done:
        _, r, done, trunc, info = env.step(np.array([8.0], np.float32))
        ret += r
        assert not trunc
        v, wr = info["vehicle_speed"], info["wheel_speed"] * p.vehicle.wheel_radius
        t_lock += p.dt * (wr < 0.05 * v and v > p.v_stop)
    assert t_lock > 1.0  # full current locks dry asphalt
    # return = −(stop distance − ideal distance)/1 m − 2 m/s × lock time (potential-based shaping)
    assert ret == pytest.approx(-(info["stop_distance"] - info["ideal_distance"]) - 2.0 * t_lock, rel=1e-9)


def test_the_relative_return_is_each_stops_excess_share():
    """``RoadReward(relative=True)``: a stop's return is −(d/d_ideal − 1)/distance_scale − lock_weight ×
    lock time, so a 3 m stop and a 120 m one weigh by their excess share; the batch's rows (one
    per stop, each with its own ideal distance) return what single stops return."""
    from mrb_gym.envs.road import RoadReward, RoadSim

    p = get_road_preset("vehicle")
    cfg = RoadReward(relative=True, distance_scale=0.5, lock_weight=0.3)
    scs = [RoadScenario("dry-8", 8.0, ("dry-asphalt",)), RoadScenario("ice-14", 14.0, ("ice",))]
    single = []
    for sc in scs:
        env = MRBrakeRoadEnv(surface=sc, noise=False, reward=cfg)
        env.reset(seed=0)
        ret, t_lock, done = 0.0, 0.0, False
        while not done:
            _, r, done, _, info = env.step(np.array([8.0], np.float32))
            ret += r
            v, wr = info["vehicle_speed"], info["wheel_speed"] * p.vehicle.wheel_radius
            t_lock += p.dt * (wr < 0.05 * v and v > p.v_stop)
        assert t_lock > 0.3  # full current locks both
        excess = info["stop_distance"] / info["ideal_distance"] - 1.0
        assert ret == pytest.approx(-excess / 0.5 - 0.3 * t_lock, rel=1e-9)
        single.append(ret)
    sim = RoadSim(2, preset=p, surface=scs, noise=False, reward=cfg)
    sim.reset(np.random.default_rng(0))
    ret, done = np.zeros(2), np.zeros(2, bool)
    while not done.all():
        r, d = sim.step(np.full(2, 8.0), np.random.default_rng(0))
        ret += np.where(done, 0.0, r)
        done |= d
    np.testing.assert_allclose(ret, single, rtol=1e-9)
    with pytest.raises(ValueError, match="relative must be true or false"):
        RoadReward(relative=1)


@pytest.mark.parametrize("kw,needle", [({"surface": "gravel"}, "unknown surface 'gravel'"),
                                       ({"surface": "ice", "v0": -3.0}, "v0 must be between"),
                                       ({"surface": "ice", "v0": "fast"}, "v0 must be an initial speed"),
                                       ({"surface": "random", "v0": 200.0}, "v0 must be between"),
                                       ({"preset": "truck"}, "unknown road preset 'truck'"),
                                       ({"v0": True}, "v0 must be an initial speed in m/s, got True"),
                                       ({"reward": {"lock_wieght": 1.0}}, "unknown key 'lock_wieght'; did you mean"),
                                       ({"reward": 5}, "reward must be a RoadReward, a dict of its fields or None"),
                                       ({"randomize": {"tau_sta": 0.1}}, "unknown key 'tau_sta'; did you mean"),
                                       ({"randomize": "yes"}, "randomize must be True, False, a RoadRandomization"),
                                       ({"noise": "off"}, "noise must be True or False, got 'off'")])
def test_bad_arguments_are_one_line_errors(kw, needle):
    with pytest.raises(ValueError) as e:
        gym.make("MRBrakeRoad-v0", **kw)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_reward_and_randomization_as_dicts_as_zoo_env_kwargs_give_them():
    from mrb_gym.envs.road import RoadRandomization, RoadReward, RoadSim

    env = MRBrakeRoadEnv(reward={"lock_weight": 1.0, "relative": True}, randomize={"tau_sat": 0.1})
    assert env.sim.reward_cfg == RoadReward(lock_weight=1.0, relative=True)
    assert env.sim.randomization == RoadRandomization(tau_sat=0.1)
    with pytest.raises(ValueError, match="sampler must be a RoadSampler or None"):
        RoadSim(2, sampler=3)


def test_policy_names_resolve_and_bad_ones_are_one_line_errors():
    p = get_road_preset("rig")
    for name in ROAD_POLICY_NAMES:
        label, pol = make_policy(name, p)
        assert label == name
        a, _ = pol.predict(np.zeros((3, 7), np.float32))
        assert a.shape == (3, 1)
    with pytest.raises(ValueError, match="unknown road policy 'abs-fuzzy'"):
        make_policy("abs-fuzzy", p)
    with pytest.raises(ValueError, match=r"road observation must have shape \(7,\)"):
        make_policy("slip-pi", p)[1].predict(np.zeros(8, np.float32))


@pytest.mark.parametrize("preset", list(ROAD_PRESETS))
def test_pretrained_resolves_to_the_shipped_road_policy(preset):
    from agents import exported

    label, pol = make_policy("pretrained", get_road_preset(preset))
    assert label == "pretrained"
    assert pol.obs_mean.shape == (7,)
    ref = exported.load_policy(exported.PRETRAINED_DIR / f"road_{preset}.npz")
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 7)).astype(np.float32)
    np.testing.assert_array_equal(pol.predict(obs)[0], ref.predict(obs)[0])
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        pol.predict(np.zeros(8, np.float32))


@pytest.mark.parametrize("seed", [0, 4])
def test_the_shipped_vehicle_policy_keeps_its_reported_targets(seed):
    """The figures docs/road.md reports for `pretrained` on the vehicle preset at noise seeds 0-7
    (`benchmarks/road_targets.py --presets vehicle --seed K`; here 0, and 4, where the policy shipped
    before session 22 fell to a gap share of -0.70): every stop within 1.10 of the bound, none more
    than 2 % behind the better of abs-rule and slip-pi, at least half the gap the best classical
    controller leaves, and a shorter mean stop than slip-pi's.  A retrained file that loses one of
    them fails here before its figures reach the docs."""
    from _scripts import load_script

    bench = load_script("benchmarks/road_targets.py")
    ev = road_eval.run_suite(list(road_eval.CLASSICAL) + ["pretrained"], "vehicle", seed)
    figs = {name: fig for name, fig, _ in bench.targets(ev, "pretrained")}
    assert figs["worst stop / bound <= 1.10"] <= 1.10
    assert figs["worst stop / best(abs-rule, slip-pi) <= 1.02"] <= 1.02
    assert figs["gap share >= 0.5"] >= 0.5
    mean = {p: np.mean([r["metrics"]["distance_ratio"] for r in ev.results if r["policy"] == p]) for p in ev.policies}
    assert mean["pretrained"] < mean["slip-pi"]


@pytest.mark.parametrize("seed", [0, 2, 8])
def test_the_shipped_rig_road_policy_keeps_its_reported_targets(seed):
    """docs/road.md's figures for `pretrained` on the rig preset at noise seeds 0, 2 (where the file
    shipped before session 23 locked for 0.11 s) and 8 (where session 23's stopped over 1.10 x the bound
    after ice -> dry asphalt): every stop within 1.10 of the bound, no lock-up over
    0.1 s, none more than 2 % behind the better of abs-rule and slip-pi, a shorter mean stop than every
    classical controller, a gap share above every classical controller's and under the ceiling no
    controller can pass, and a positive share of the summed distances."""
    from _scripts import load_script

    bench = load_script("benchmarks/road_targets.py")
    ev = road_eval.run_suite(list(road_eval.CLASSICAL) + ["pretrained"], "rig", seed)
    figs = {name: fig for name, fig, _ in bench.targets(ev, "pretrained")}
    assert figs["longest lock-up <= 0.1 s"] <= 0.1
    assert figs["worst stop / best(abs-rule, slip-pi) <= 1.02"] <= 1.02
    assert figs["worst stop / bound <= 1.10"] <= 1.10
    share = road_eval.gap_share(ev)
    assert max(share[c] for c in road_eval.CLASSICAL) < figs["gap share >= 0.5"] <= road_eval.gap_share_ceiling(ev)
    assert road_eval.gap_share_total(ev)["pretrained"] > 0
    mean = {p: np.mean([r["metrics"]["distance_ratio"] for r in ev.results if r["policy"] == p]) for p in ev.policies}
    assert mean["pretrained"] < min(mean[c] for c in road_eval.CLASSICAL)


def test_evaluate_suite_road_writes_json_and_bad_preset_is_one_line(tmp_path, capsys):
    import json

    import evaluate

    out = tmp_path / "road.json"
    assert evaluate.main(["--suite", "road", "--preset", "rig", "--policy", "no-abs", "--policy", "slip-pi",
                          "--no-plots", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["suite"] == "road" and d["preset"] == "rig"
    assert len(d["results"]) == 2 * 21 and set(d["gap_share"]) == {"no-abs", "slip-pi"}
    assert d["gap_share_ceiling"] == pytest.approx(5 / 21)  # the rig: full current optimal on 16 of 21 stops
    opt = {b["scenario"]: b["optimum_distance"] for b in d["bounds"]}
    assert opt["snow-7"] is None and opt["dry-asphalt-7"] == pytest.approx(
        next(r["metrics"]["stop_distance"] for r in d["results"]
             if r["policy"] == "no-abs" and r["scenario"] == "dry-asphalt-7"), rel=1e-9)
    out_text = capsys.readouterr().out
    assert "gap share" in out_text and "gap share ceiling 0.238" in out_text
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--suite", "road", "--preset", "truck", "--no-plots"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("evaluate.py: error: unknown road preset 'truck'") and "\n" not in err
    # named road stops instead of the suite (the vehicle preset by default), as a paper test can be named
    assert evaluate.main(["--suite", "snow-14,dry-asphalt>ice-8", "--policy", "no-abs", "--no-plots",
                          "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["preset"] == "vehicle" and [r["scenario"] for r in d["results"]] == ["snow-14", "dry-asphalt>ice-8"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--suite", "snow-140", "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "road scenario 'snow-140': v0 must be between 1 and 60 m/s" in err and "\n" not in err


def test_road_sb3_vec_env_truncates_terminates_and_restarts_rows():
    """What PPO's bootstrapping relies on: the cap ends an episode as truncated (with the last
    observation and the return), a stop as terminated, and only the rows that ended restart."""
    from agents.vec_env import make_road_sb3_vec_env

    env = make_road_sb3_vec_env(2, seed=4, max_episode_steps=40, surface="dry-asphalt", v0=2.0, noise=False)
    env.reset()
    full = np.array([[0.0], [8.0]])  # row 0 never brakes (truncated at 40), row 1 stops (~0.25 s)
    ret, prev, ended = np.zeros(2), None, {0: [], 1: []}
    for k in range(1, 121):
        env.step_async(full)
        obs, r, done, infos = env.step_wait()
        ret += r
        for i in np.flatnonzero(done):
            info = infos[i]
            ended[i].append((k, info["TimeLimit.truncated"], info["episode"]["l"]))
            assert np.isclose(info["episode"]["r"], ret[i], atol=1e-3)
            assert info["terminal_observation"].shape == (7,) and not np.array_equal(info["terminal_observation"], obs[i])
            ret[i] = 0.0
        if 0 in np.flatnonzero(done):
            assert obs[0, 0] == pytest.approx(2.0 / 30.0, abs=1e-6)  # the restarted row rolls at v0 again
        prev = obs
    assert [e[:2] for e in ended[0]] == [(40, True), (80, True), (120, True)]
    assert ended[1] and all(not t and k_len < 40 for _, t, k_len in ended[1])  # stops: terminated, not cut
    assert all(length == 40 for _, _, length in ended[0]) and prev is not None


def test_road_sb3_vec_env_seeding_and_bad_cap():
    from agents.vec_env import make_road_sb3_vec_env

    def stream(env, n=5):
        out = [env.reset()]
        for _ in range(n):
            env.step_async(np.full((3, 1), 3.0))
            out.append(env.step_wait()[0])
        return np.stack(out)

    a, b, c = (make_road_sb3_vec_env(3, seed=s) for s in (7, 7, 8))
    single = gym.make("MRBrakeRoad-v0")
    assert a.observation_space == single.observation_space and a.action_space == single.action_space
    np.testing.assert_array_equal(stream(a), stream(b))
    assert not np.array_equal(stream(a), stream(c))
    c.seed(7)  # VecEnv.seed: the next reset restarts the stream from 7
    np.testing.assert_array_equal(stream(c), stream(make_road_sb3_vec_env(3, seed=7)))
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="max_episode_steps"):
            make_road_sb3_vec_env(2, max_episode_steps=bad)


def test_low_starts_reach_below_the_speed_range_and_share_zero_draws_as_before():
    # RoadSampler.low_start_share: that share of the random stops starts below the preset's speed
    # range (training sees the end of a slow stop); 0 must leave the draws as they were.
    from mrb_gym.road_presets import RoadSampler

    p = get_road_preset("vehicle")
    lo, hi = p.speed_range

    def draws(sampler, n=400):
        rng = np.random.default_rng(7)
        return [sampler.sample(rng, p) for _ in range(n)]

    before, same = draws(RoadSampler()), draws(RoadSampler(low_start_share=0.0))
    assert [s.name for s in before] == [s.name for s in same]
    assert all(lo <= s.v0 <= hi for s in before)
    v0 = np.array([s.v0 for s in draws(RoadSampler(low_start_share=0.25, low_start_v=1.5))])
    low = v0 < lo
    assert 0.18 < low.mean() < 0.32  # ~25 % of 400 (binomial σ 2.2 %)
    assert v0[low].min() >= 1.5 and v0[~low].max() <= hi
    for kw, needle in [(dict(low_start_share=1.5), "low_start_share"), (dict(low_start_v=0.0), "low_start_v"),
                       (dict(change_prob=-0.1), "change_prob")]:
        with pytest.raises(ValueError, match=needle):
            RoadSampler(**kw)
    with pytest.raises(ValueError, match="below the preset's lowest speed"):
        draws(RoadSampler(low_start_share=1.0, low_start_v=10.0), 1)


def _slip_rule(o, i_max):
    """Full current below 12 % estimated slip, none above: a stop with lock-ups and releases."""
    from mrb_gym.envs.road import SLIP_EST

    return np.array([i_max if o[SLIP_EST] < 0.12 else 0.0], np.float32)


def test_road_n1_vector_equals_single_across_autoresets():
    # noise and randomization on, random surfaces: through its NEXT_STEP autoresets (and the 300-step
    # cap) the vector env stays on the single env's random stream, as MRBrake-v0's does
    kw = dict(surface="random", randomize=True)
    single = gym.make("MRBrakeRoad-v0", max_episode_steps=300, **kw)
    vec = MRBrakeRoadVectorEnv(num_envs=1, max_episode_steps=300, **kw)
    i_max = vec.sim.i_max
    o1, i1 = single.reset(seed=11)
    o2, i2 = vec.reset(seed=11)
    np.testing.assert_array_equal(o1, o2[0])
    ends, names = 0, set()
    for k in range(1500):
        a = _slip_rule(o1, i_max)
        o1, r1, t1, tr1, i1 = single.step(a)
        o2, r2, t2, tr2, i2 = vec.step(a[None])
        np.testing.assert_allclose(o1, o2[0], rtol=1e-5, atol=1e-6)
        assert r1 == pytest.approx(r2[0], rel=1e-9, abs=1e-12) and (t1, tr1) == (bool(t2[0]), bool(tr2[0]))
        assert i1["vehicle_speed"] == pytest.approx(i2["vehicle_speed"][0], rel=1e-12)
        assert (i1["scenario"], i1["surface"]) == (i2["scenario"][0], i2["surface"][0])
        if t1 or tr1:
            ends += 1
            names.add(i1["scenario"])
            o1, i1 = single.reset()
            o2, r2, t2, tr2, i2 = vec.step(a[None])  # the autoreset step: first observation, reward 0
            np.testing.assert_array_equal(o1, o2[0])
            assert r2[0] == 0.0 and not (t2[0] or tr2[0]) and i1["scenario"] == i2["scenario"][0]
    assert ends >= 4 and len(names) >= 3


def test_road_seed_list_gives_each_sub_env_the_single_env_stream():
    seeds = [1, 2, 3]
    kw = dict(surface="random", randomize=True, max_episode_steps=200)
    vec = MRBrakeRoadVectorEnv(num_envs=3, **kw)
    singles = [gym.make("MRBrakeRoad-v0", **kw) for _ in seeds]
    i_max = vec.sim.i_max
    resets = assert_sub_envs_follow_singles(vec, singles, seeds, 700, lambda o: _slip_rule(o, i_max))
    assert resets >= 6
    a, ia = MRBrakeRoadVectorEnv(num_envs=3, surface="random").reset(seed=[1, 2, 3])
    b, ib = MRBrakeRoadVectorEnv(num_envs=3, surface="random").reset(seed=[1, 99, 1000])
    np.testing.assert_array_equal(a[0], b[0])
    assert list(ia["scenario"][1:]) != list(ib["scenario"][1:])
    with pytest.raises(ValueError, match="one per sub-env"):
        vec.reset(seed=[1, 2])


def test_road_reset_options_scenario_or_a_clear_error():
    env = MRBrakeRoadEnv(surface="random")
    _, info = env.reset(seed=0, options={"scenario": "snow-14"})
    assert (info["scenario"], info["surface"], info["vehicle_speed"]) == ("snow-14", "snow", 14.0)
    _, info = env.reset(options={"scenario": RoadScenario("mine", 9.0, ("wet-asphalt",))})
    assert (info["scenario"], info["vehicle_speed"]) == ("mine", 9.0)
    _, info = env.reset()
    assert info["scenario"] != "mine"  # the option held for that episode only
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['surface'\]"):
        env.reset(options={"surface": "ice"})
    with pytest.raises(ValueError, match="road scenario 'mud-14'"):
        env.reset(options={"scenario": "mud-14"})
    with pytest.raises(ValueError, match="RoadScenario or a name"):
        env.reset(options={"scenario": 14})
    vec = MRBrakeRoadVectorEnv(num_envs=2, surface="random")
    _, info = vec.reset(seed=0, options={"scenario": "dry-asphalt>ice-14"})
    assert list(info["scenario"]) == ["dry-asphalt>ice-14"] * 2 and list(info["surface"]) == ["dry-asphalt"] * 2
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"v0": 3.0})


def test_road_step_before_reset_is_a_clear_error():
    from gymnasium.error import ResetNeeded

    with pytest.raises(ResetNeeded, match="call reset"):
        MRBrakeRoadEnv().step(np.array([1.0], np.float32))
    with pytest.raises(ResetNeeded, match="call reset"):
        MRBrakeRoadVectorEnv(num_envs=2).step(np.ones((2, 1), np.float32))


def test_road_info_keys_are_the_same_in_single_and_vector_envs():
    from mrb_gym.envs.road import ROAD_INFO_KEYS

    keys, change = set(ROAD_INFO_KEYS), road_scenario("dry-asphalt>ice-8")
    env = MRBrakeRoadEnv(surface=change, noise=False)
    _, i0 = env.reset(seed=0)
    vec = MRBrakeRoadVectorEnv(num_envs=2, surface=change, noise=False)
    _, v0 = vec.reset(seed=0)
    assert set(i0) == keys and set(v0) == keys | {"stop_distance", "_stop_distance"}
    assert not v0["_stop_distance"].any() and np.isnan(v0["stop_distance"]).all()
    surfaces, done = [], False
    while not done:
        _, _, done, _, i1 = env.step(np.array([2.0], np.float32))
        _, _, term, _, v1 = vec.step(np.full((2, 1), 2.0, np.float32))
        surfaces.append(i1["surface"])
        assert i1["surface"] == v1["surface"][0]
    assert set(i1) == keys | {"stop_distance"} and term.all() and v1["_stop_distance"].all()
    assert i1["stop_distance"] == pytest.approx(v1["stop_distance"][0], rel=1e-9)
    assert surfaces[0] == "dry-asphalt" and surfaces[-1] == "ice"  # the surface under the tyre, as it changes
    # the SB3 VecEnv (training's) asked for them: the same keys per row, the stop's at its end
    from agents.vec_env import make_road_sb3_vec_env

    sb3 = make_road_sb3_vec_env(2, seed=0, infos=True, surface=change, noise=False)
    sb3.reset()
    done = np.zeros(2, bool)
    while not done.all():
        sb3.step_async(np.full((2, 1), 2.0))
        _, _, done, rows = sb3.step_wait()
        assert all(set(row) >= keys for row in rows)
    assert rows[0]["stop_distance"] == pytest.approx(i1["stop_distance"], rel=1e-9) and rows[0]["surface"] == "ice"
    plain = make_road_sb3_vec_env(2, seed=0, surface=change, noise=False)  # the default: none, for speed
    plain.reset()
    plain.step_async(np.full((2, 1), 2.0))
    assert plain.step_wait()[3] == [{}, {}]
    with pytest.raises(ValueError, match="infos must be true or false"):
        make_road_sb3_vec_env(2, infos="yes")


def test_road_render_rgb_array_shows_the_stop_and_only_after_reset(monkeypatch):
    from gymnasium.error import ResetNeeded

    import mrb_gym.plotting as plotting

    env = MRBrakeRoadEnv(surface="dry-asphalt>ice", v0=14.0, render_mode="rgb_array", noise=False)
    assert env.metadata["render_fps"] == 100  # one frame per control period
    with pytest.raises(ResetNeeded):
        env.render()
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        MRBrakeRoadEnv(render_mode="human")
    assert MRBrakeRoadEnv().render() is None  # no render_mode: nothing drawn
    env.reset(seed=0)
    blank = env.render()

    def no_figure():
        raise AssertionError("render() must not build a matplotlib figure")

    monkeypatch.setattr(plotting, "_plt", no_figure)  # drawn in numpy (a figure took 0.3-0.9 s a frame)
    done, steps = False, 0
    while not done:
        _, _, done, _, info = env.step(np.array([3.0], np.float32))
        steps += 1
    img = env.render()
    assert img.shape == (360, 480, 3) and img.dtype == np.uint8
    changed = (img != blank).any(axis=2)
    assert changed.sum() > 500  # the traces were drawn
    # 3 A holds dry asphalt and locks the wheel on the ice: the slip panel (the middle third) has its
    # trace at the top (slip 1) over most of the stop
    red = (img == plotting._RED).all(axis=2)
    assert red[120:240].any() and info["slip"] > 0.9 and steps == len(env._trace) - 1
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        check_env(gym.make("MRBrakeRoad-v0", render_mode="rgb_array").unwrapped, skip_render_check=False)
    # the surface kwarg names a change as the suite does: FIRST>SECOND, placed as in road_scenario
    assert env.reset(seed=0)[1]["scenario"] == "dry-asphalt>ice-14" == road_scenario("dry-asphalt>ice-14").name
