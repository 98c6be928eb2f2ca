"""Physics checks of the one plant step against closed-form results, and parameter validation."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mrb_gym import presets
from mrb_gym.plant import dynamics as D
from mrb_gym.plant.params import PlantParams, SensorParams, stack_params
from mrb_gym.plant.sensors import measure, normal_block, standard_normals

DT = 0.01


def hold(p, omega0, u, steps):
    s = D.initial_state(p, omega0, dt=DT)
    for _ in range(steps):
        s = D.step(s, p, u, DT)
    return s


def test_zero_current_torque_is_the_viscous_term():
    p = presets.get_params("paper")
    s = hold(p, 100.0, 0.0, 50)
    expect = math.pi / (2 * p.gap) * p.n_surfaces * p.viscosity * (p.r_outer**4 - p.r_inner**4) * s.omega
    assert s.torque == pytest.approx(expect, rel=1e-9)
    assert expect == pytest.approx(3.2e-4 * s.omega, rel=0.01)  # 0.04 N·m at 127.5 rad/s (notes)


def test_steady_state_torque_balance():
    p = presets.get_params("paper").replace(drive_speed=127.5, derate_per_k=0.0)
    s = hold(p, 127.5, 3.0, 40000)  # 400 s, ~20 mechanical time constants on the slip line
    resid = D.drive_torque(s.omega, p) - s.torque - D.bearing_torque(s.omega, p)
    assert abs(resid) < 1e-6
    assert s.omega < 127.0  # the brake holds it below the set speed


def test_field_torque_follows_yield_stress_curve():
    p = presets.get_params("paper")
    t1 = D.field_torque(1.0, p.theta_ref, 50.0, p)
    # Bingham disc with Carlson's MRF-132 fit: about 1 N·m per ampere for this brake (notes §3)
    assert t1 == pytest.approx(p.field_gain * p.tau_sat * math.tanh(p.k_field * p.alpha_i), rel=1e-12)
    assert 0.9 < t1 < 1.1
    # saturation: the curve bends over, never exceeds field_gain * tau_sat
    assert D.field_torque(1e4, p.theta_ref, 50.0, p) <= p.field_gain * p.tau_sat + 1e-12
    # derating: hotter fluid, less torque (0.2 %/K)
    assert D.field_torque(1.0, p.theta_ref + 50, 50.0, p) == pytest.approx(t1 * 0.9, rel=1e-9)


def test_first_order_coil_lag_and_dead_time():
    p = presets.get_params("paper").replace(dead_time=0.05, tau_coil=0.15, tau_mag=0.05)
    s = D.initial_state(p, 100.0, dt=DT)
    u, cur = 4.0, []
    for _ in range(60):
        s = D.step(s, p, u, DT)
        cur.append(s.i_coil)
    cur = np.array(cur)
    t = DT * np.arange(1, 61)
    assert np.all(cur[t <= 0.05 + 1e-9] == 0.0)  # nothing before the dead time
    after = t > 0.05 + 1e-9
    expect = u * (1 - np.exp(-(t[after] - 0.05) / 0.15))
    np.testing.assert_allclose(cur[after], expect, rtol=1e-9, atol=1e-12)


def test_fractional_dead_time_is_smooth():
    p = presets.get_params("paper").replace(tau_coil=0.15, tau_mag=0.05)
    finals = []
    for td in (0.040, 0.043, 0.046, 0.049):
        s = D.initial_state(p.replace(dead_time=td), 100.0, dt=DT)
        for _ in range(15):
            s = D.step(s, p.replace(dead_time=td), 4.0, DT)
        finals.append(s.i_coil)
    d = np.diff(finals)
    assert np.all(d < 0) and np.ptp(d) < 0.2 * abs(d.mean())  # monotone, near-linear in τ_d


def test_integrator_converges_halving_the_step():
    """Halving the internal step changes a sudden-braking trajectory by < 0.5 %."""
    p = presets.for_scenario(presets.get_params("rig"), __import__("mrb_gym.scenarios").scenarios.PAPER_TESTS[
        "paper-15kg-300rpm"])

    def traj(sub):
        s = D.initial_state(p, 127.5, dt=DT)
        out = []
        for k in range(1500):
            # open-loop sudden braking (full current, then a holding current): a feedback
            # switch would move by a whole period and measure the controller, not the integrator
            u = 8.0 if k < 900 else 3.6
            s = D.step(s, p, u, DT, substeps=sub)
            out.append((s.omega, s.torque))
        return np.array(out)

    a, b, c = traj(1), traj(2), traj(8)
    assert np.max(np.abs(a[:, 0] - b[:, 0]) / b[:, 0]) < 0.005
    assert np.max(np.abs(a[:, 1] - b[:, 1])) / np.max(np.abs(b[:, 1])) < 0.005
    assert np.max(np.abs(b[:, 0] - c[:, 0]) / c[:, 0]) < np.max(np.abs(a[:, 0] - c[:, 0]) / c[:, 0]) + 1e-12


def test_scalar_and_batched_steps_agree():
    p = presets.get_params("rig")
    ps = [p.replace(dead_time=0.03 + 0.01 * k, viscosity=0.1 * (k + 1)) for k in range(3)]
    pb = stack_params(ps)
    sb = D.initial_state(pb, np.array([120.0, 100.0, 80.0]), 3, dt=DT, max_dead_time=0.06)
    ss = [D.initial_state(q, w, dt=DT, max_dead_time=0.06) for q, w in zip(ps, (120.0, 100.0, 80.0))]
    rng = np.random.default_rng(1)
    for _ in range(200):
        u = rng.uniform(-1, 9, 3)
        sb = D.step(sb, pb, u, DT)
        ss = [D.step(s, q, float(x), DT) for s, q, x in zip(ss, ps, u)]
    np.testing.assert_allclose(sb.omega, [s.omega for s in ss], rtol=1e-12)
    np.testing.assert_allclose(sb.torque, [s.torque for s in ss], rtol=1e-12)


def test_the_table_the_step_reads_follows_every_copy_of_the_parameters():
    """The table model's arrays are converted once per parameter object: a copy with another table
    (checked or unchecked) steps with its own table, a copy of other fields with the same one."""
    p = D.table_from_yield(presets.get_params("rig"))
    doubled = tuple(tuple(2.0 * x for x in row) for row in p.table_torque)
    for q in (p.replace(table_torque=doubled), p._replace_unchecked(table_torque=doubled)):
        assert D.field_torque(4.0, p.theta_ref, 100.0, q) == pytest.approx(2.0 * D.field_torque(4.0, p.theta_ref, 100.0, p))
        s, s0 = (D.initial_state(x, 100.0, dt=DT, max_dead_time=0.06) for x in (q, p))
        for _ in range(30):  # past the dead time and the lags
            s, s0 = D.step(s, q, 8.0, DT), D.step(s0, p, 8.0, DT)
        assert s.torque > 1.5 * s0.torque
    yield_model = p._replace_unchecked(field_model="yield")
    assert D.table_arrays(yield_model) == D.NO_TABLE
    assert D.table_arrays(p._replace_unchecked(inertia=0.3))[1] is D.table_arrays(p)[1]


def test_brake_cannot_reverse_the_wheel():
    p = presets.get_params("paper").replace(drive_torque=0.0, drive_torque_per_kg=0.0, drive_slip_slope=0.0,
                                            drive_speed=0.0)
    s = hold(p, 5.0, 8.0, 300)
    assert s.omega == 0.0


def test_table_field_model_picks_band_by_speed():
    cur = (0.0, 4.0, 8.0)
    rows = tuple((0.0, 4.0 + 0.1 * j, 7.0 + 0.1 * j) for j in range(6))
    p = presets.get_params("paper").replace(field_model="table", table_current=cur, table_torque=rows)
    lo = D.field_torque(4.0, p.theta_ref, 200 * 2 * math.pi / 60, p)  # 200 rpm band
    hi = D.field_torque(4.0, p.theta_ref, 1200 * 2 * math.pi / 60, p)  # 1200 rpm band
    assert lo == pytest.approx(4.0) and hi == pytest.approx(4.5)
    arr = D.field_torque(np.array([2.0, 4.0]), np.array([p.theta_ref] * 2), np.array([21.0, 125.0]), p)
    np.testing.assert_allclose(arr, [2.0, 4.5])


def test_table_field_model_derates_with_temperature_in_every_band():
    # the measured curves (Fig. 4) hold at theta_ref; the yield stress, so the table's torque, falls
    # linearly with temperature above it (rises below it) and never turns negative
    cur = (0.0, 4.0, 8.0)
    rows = tuple((0.0, 4.0 + 0.1 * j, 7.0 + 0.1 * j) for j in range(6))
    p = presets.get_params("paper").replace(field_model="table", table_current=cur, table_torque=rows,
                                            derate_per_k=0.002)
    rpm = np.array([200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0])
    omega = rpm * 2 * math.pi / 60
    for dtheta, factor in ((0.0, 1.0), (50.0, 0.9), (-20.0, 1.04), (600.0, 0.0)):
        got = D.field_torque(np.full(6, 4.0), np.full(6, p.theta_ref + dtheta), omega, p)
        np.testing.assert_allclose(got, factor * (4.0 + 0.1 * np.arange(6)), atol=1e-12)
    # a batch mixing temperatures, speeds and currents: each element its own band and derating
    got = D.field_torque(np.array([2.0, 6.0, 8.0]), p.theta_ref + np.array([0.0, 25.0, 100.0]),
                         np.array([200.0, 800.0, 1200.0]) * 2 * math.pi / 60, p)
    np.testing.assert_allclose(got, [2.0, (4.3 + 0.5 * (7.3 - 4.3)) * 0.95, 7.5 * 0.8], atol=1e-12)


@pytest.mark.parametrize("field,value", [("inertia", -0.1), ("i_max", 0.0), ("gap", 0.0), ("tau_coil", -1.0),
                                         ("viscosity", float("nan")), ("dead_time", -0.01)])
def test_bad_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PlantParams(**{field: value})


def test_bad_sensor_and_geometry():
    with pytest.raises(ValueError, match="torque_arm"):
        SensorParams(torque_arm=0.0)
    with pytest.raises(ValueError, match="r_inner"):
        PlantParams(r_inner=0.05, r_outer=0.04)
    with pytest.raises(ValueError, match="field_model"):
        PlantParams(field_model="magic")


def test_parameter_file_round_trip_and_errors(tmp_path):
    p = presets.get_params("rig")
    f = tmp_path / "p.json"
    p.save(f)
    assert PlantParams.load(f) == p
    assert presets.get_params(str(f)) == p
    bad = tmp_path / "bad.json"
    bad.write_text('{"inertia": 0.3,\n "nonsense": 1}')
    with pytest.raises(ValueError, match="nonsense"):
        PlantParams.load(bad)
    bad.write_text('{"inertia": ')
    with pytest.raises(ValueError, match="not valid JSON"):
        PlantParams.load(bad)
    bad.write_text(json.dumps({"inertia": "heavy"}))
    with pytest.raises(ValueError, match="inertia"):
        PlantParams.load(bad)
    with pytest.raises(ValueError, match="unknown preset"):
        presets.get_params("nope")


def test_sensors_quantize_clear_and_noise():
    p = presets.get_params("rig")
    s = hold(p, 100.0, 0.0, 10)
    m = measure(s, p.sensors)
    q = p.sensors.speed_quant
    assert m.speed == pytest.approx(round(s.omega / q) * q)
    assert m.torque == 0.0  # viscous torque alone is inside the load-cell clearance
    assert m.force == pytest.approx(m.torque / 0.238)
    m2 = measure(s, p.sensors, (1.0, 1.0, 1.0))
    assert m2.current == pytest.approx(s.i_coil + p.sensors.current_noise)


def test_sensor_noise_draws_are_standard_normal_and_chunk_invariant():
    z = standard_normals(np.random.default_rng(0), 200_000)
    assert z.shape == (3, 200_000) and z.dtype == np.float64
    assert np.all(np.abs(z.mean(axis=1)) < 0.01) and np.all(np.abs(z.std(axis=1) - 1.0) < 0.01)
    assert np.all(np.abs(np.corrcoef(z)[np.triu_indices(3, 1)]) < 0.01)  # the three channels independent
    assert 4.5 < np.abs(z).max() < 4.86  # the 16-bit radius table: the tail beyond 4.854 sigma is cut (1.2e-6 of draws)
    # a single sim's block of k readings is k one-reading draws (what the n = 1 vector env takes per step)
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    assert normal_block(g1, 37) == [standard_normals(g2, 1)[:, 0].tolist() for _ in range(37)]


def test_dead_time_weights_follow_a_partial_reset():
    # BatchSim rewrites a few sims' dead times in place and updates the cached constants of those
    # sims only: they must equal the constants computed afresh
    p = presets.get_params("rig")
    arr = {"dead_time": np.array([0.028, 0.04, 0.052]), "tau_coil": np.array([0.1, 0.15, 0.2])}
    q = p.replace(**arr)
    c = D.period_constants(q, DT, 1)
    arr["dead_time"][1], arr["tau_coil"][1] = 0.031, 0.12
    sub = q._replace_unchecked(dead_time=arr["dead_time"][[1]], tau_coil=arr["tau_coil"][[1]])
    D.update_period_constants(q, np.array([1]), sub)
    fresh = D._constants(q, DT, 1)
    for a, b in zip(c[:14], fresh[:14]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(c[14], fresh[14]):
        np.testing.assert_array_equal(a, b)
    # the largest dead time replaced by a short one: the delay window shrinks, the cache is rebuilt
    arr["dead_time"][2] = 0.03
    D.update_period_constants(q, np.array([2]), q._replace_unchecked(dead_time=arr["dead_time"][[2]],
                                                                     tau_coil=arr["tau_coil"][[2]]))
    c, fresh = D.period_constants(q, DT, 1), D._constants(q, DT, 1)
    assert (c[1], c[2]) == (fresh[1], fresh[2]) == (2, 4)
    for a, b in zip(c[14], fresh[14]):
        np.testing.assert_array_equal(a, b)


def test_table_model_from_yield_curve_reproduces_yield_model():
    p = presets.get_params("paper")
    pt = D.table_from_yield(p, currents=[x * 0.25 for x in range(33)])
    for i in (0.5, 3.3, 7.9):
        assert D.field_torque(i, p.theta_ref, 60.0, pt) == pytest.approx(D.field_torque(i, p.theta_ref, 60.0, p),
                                                                          rel=2e-3)


def test_measure_written_out_with_given_noise():
    # the sensor model with explicit standard-normal draws: speed noise then 1-rpm quantization,
    # the load cell's clearance dead band, offset and noise, the force through the arm, current noise
    from types import SimpleNamespace

    s = SensorParams(speed_quant=0.1047, speed_noise=0.2, torque_arm=0.238, torque_clearance=0.3,
                     torque_noise=0.05, torque_offset=0.02, current_noise=0.01)
    for omega, torque, i in ((50.0, 2.0, 3.0), (np.array([50.0, 80.0]), np.array([2.0, 0.1]), np.array([3.0, 0.5]))):
        z = (np.full_like(np.asarray(omega, float), 1.5), np.full_like(np.asarray(omega, float), -2.0),
             np.full_like(np.asarray(omega, float), 0.5))
        if np.ndim(omega) == 0:
            z = tuple(float(x) for x in z)
        m = measure(SimpleNamespace(omega=omega, torque=torque, i_coil=i), s, z)
        w = np.rint((np.asarray(omega) + 0.2 * 1.5) / 0.1047) * 0.1047
        t = np.maximum(np.asarray(torque) - 0.3, 0.0) + 0.02 + 0.05 * -2.0
        np.testing.assert_allclose(m.speed, w, rtol=1e-12)
        np.testing.assert_allclose(m.torque, t, rtol=1e-12)
        np.testing.assert_allclose(m.force, t / 0.238, rtol=1e-12)
        np.testing.assert_allclose(m.current, np.asarray(i) + 0.01 * 0.5, rtol=1e-12)
    # no noise, no clearance: the true torque, the quantized speed
    m = measure(SimpleNamespace(omega=50.0, torque=2.0, i_coil=3.0), SensorParams(speed_quant=0.1047, speed_noise=0.2,
                torque_arm=0.238, torque_clearance=0.0, torque_noise=0.05, torque_offset=0.0, current_noise=0.01))
    assert (m.torque, m.current) == (2.0, 3.0) and m.speed == pytest.approx(round(50.0 / 0.1047) * 0.1047)


def test_sensor_normals_are_independent_standard_normals():
    z = standard_normals(np.random.default_rng(0), 200_000)
    assert z.shape == (3, 200_000)
    np.testing.assert_allclose(z.mean(axis=1), 0.0, atol=0.01)
    np.testing.assert_allclose(z.std(axis=1), 1.0, atol=0.01)
    c = np.corrcoef(z)
    c2 = np.corrcoef(z ** 2)  # Box-Muller pairs share a radius: only independent draws leave these at 0
    assert np.max(np.abs(c - np.eye(3))) < 0.01 and np.max(np.abs(c2 - np.eye(3))) < 0.02
    # the block draw gives the same numbers as one draw per reading
    blk = normal_block(np.random.default_rng(1), 5)
    assert blk[0] == pytest.approx(standard_normals(np.random.default_rng(1), 1)[:, 0].tolist())


@pytest.mark.parametrize("n", [None, 3])
def test_equal_coil_and_magnetic_lags_are_the_limit_of_unequal_ones(n):
    # τ_i = τ_m takes its own closed form (the general one divides by τ_i − τ_m): it must be the limit
    # of nearly equal lags, for one sim and for a batch
    base = presets.get_params("rig")

    def currents(scale):
        taus = (0.05, 0.03, 0.08)  # per sim in the batch (distinct, so the batch path holds arrays)
        p = base.replace(tau_coil=0.05, tau_mag=0.05 * scale)
        if n is not None:
            p = stack_params([base.replace(tau_coil=t, tau_mag=t * scale) for t in taus[:n]])
        st = D.initial_state(p, 100.0 if n is None else np.full(n, 100.0), n, dt=0.01)
        out = []
        for k in range(60):
            st = D.step(st, p, 8.0 if k < 30 else 1.0 if n is None else np.full(n, 8.0 if k < 30 else 1.0), 0.01)
            out.append((np.asarray(st.i_coil).ravel()[0], np.asarray(st.m_mag).ravel()[0]))
        return np.array(out)

    equal, near = currents(1.0), currents(1 + 1e-7)
    np.testing.assert_allclose(equal, near, atol=1e-5)
    assert equal[:, 1].max() > 5.0  # the magnetic state really moved


def test_a_fresh_state_has_no_current_no_field_and_only_the_viscous_torque():
    p = presets.get_params("rig")
    for n, w in ((None, 90.0), (2, np.array([90.0, 60.0]))):
        st = D.initial_state(p if n is None else stack_params([p] * n), w, n, dt=0.01)
        for field in (st.i_coil, st.m_mag):
            np.testing.assert_array_equal(field, 0.0)
        np.testing.assert_allclose(st.torque, p.viscous_gain * w, rtol=1e-12)  # zero field: the fluid's drag
        np.testing.assert_array_equal(st.theta, p.theta_ambient)
        np.testing.assert_array_equal(st.omega, w)


@pytest.mark.parametrize("n", [None, 3])
def test_initial_state_is_at_rest_at_the_given_speed_and_temperature(n):
    """Zero current, magnetic state and delay line, the torque the fluid's viscosity alone gives;
    ``theta0`` when given, else ambient."""
    p = presets.get_params("rig")
    for theta0, want in ((None, p.theta_ambient), (61.5, 61.5)):
        st = D.initial_state(p, 100.0, n, dt=0.01, theta0=theta0)
        np.testing.assert_array_equal(st.torque, D.brake_torque(st.omega, st.m_mag, st.theta, p))
        assert np.all(np.asarray(st.torque) > 0)  # viscous drag at 100 rad/s
        for field in (st.i_coil, st.m_mag, *st.u_hist):
            np.testing.assert_array_equal(field, np.zeros(()) if n is None else np.zeros(n))
        np.testing.assert_array_equal(st.omega, 100.0 if n is None else np.full(n, 100.0))
        np.testing.assert_array_equal(st.theta, want if n is None else np.full(n, want))
        assert len(st.u_hist) == D.history_length(float(np.max(p.dead_time)), 0.01)
        if n is not None:
            assert all(isinstance(f, np.ndarray) and f.dtype == np.float64 for f in st[:5])


def test_the_batch_kernel_steps_each_plant_as_the_one_plant_kernel_does():
    # the batch kernel runs step1's parts in passes over all plants (one substep, the tanh field):
    # each plant's period must be the one-plant kernel's, bit for bit, delay line included
    p = presets.get_params("rig")
    n = 64
    g = np.random.default_rng(4)
    q = p.replace(**{f: getattr(p, f) * g.uniform(0.7, 1.3, n) for f in ("dead_time", "tau_coil", "tau_mag",
                                                                          "viscosity", "drive_torque", "inertia")})
    st = D.initial_state(q, g.uniform(60.0, 130.0, n), n, dt=DT, max_dead_time=0.08)
    for k in range(30):
        st0, u = st, g.uniform(-1.0, 9.0, n)  # outside [0, i_max] too: the driver clips
        st = D.step(st0, q, u, DT)
        c = D.period_constants(q, DT, 1)
        K = D._kernel_args(c, q)
        for j in range(0, n, 7):
            at = lambda x: float(x[j]) if np.ndim(x) else float(x)  # noqa: E731
            hist = tuple(float(h[j]) for h in st.u_hist)
            u_d = sum(at(c[14][q_]) * hist[c[1] + q_] for q_ in range(len(c[14])))
            one = D._step1_packed(at(st0.omega), at(st0.i_coil), at(st0.m_mag), at(st0.theta), at(st0.torque),
                                  u_d, np.array([at(x) for x in K]), DT, 1, None, None, DT)
            assert one == (st.omega[j], st.i_coil[j], st.m_mag[j], st.theta[j], st.torque[j])
        assert st.u_hist[0][0] == min(max(u[0], 0.0), p.i_max)
