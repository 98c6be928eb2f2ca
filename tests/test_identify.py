"""Identification from rig logs: recovery of known parameters, refusals, the parameter file, the
excitation policy's bounds.  Logs come from the in-process emulator (``identify.synthesize_log``)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mrb_gym import identify as idf
from mrb_gym import presets
from mrb_gym.envs.core import BatchSim
from mrb_gym.envs.observation import build_observation
from mrb_gym.excitation import ExcitationConfig, ExcitationPolicy
from mrb_gym.identify.cli import main as identify_cli
from mrb_gym.plant.params import PlantParams

BASE = presets.get_params("rig")


def truth_params() -> PlantParams:
    """A rig 5-30 % off the rig preset in every identified quantity."""
    b = BASE
    sens = dataclasses.replace(b.sensors, torque_offset=0.05, torque_clearance=0.28)
    return b.replace(inertia=b.inertia * 1.2, drive_torque=b.drive_torque * 0.85,
                     drive_slip_slope=b.drive_slip_slope * 1.15, drive_stiffness=2.4, tau_sat=b.tau_sat * 0.88,
                     k_field=b.k_field * 1.12, viscosity=0.13, dead_time=0.05, tau_coil=0.12, tau_mag=0.06,
                     sensors=sens)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident")
    truth = truth_params()
    path = idf.synthesize_log(d / "excite.csv", truth, ExcitationPolicy(dt=0.01, seed=1, duration=20.0),
                              duration=20.0, seed=3)
    res = idf.fit(idf.read_log(path), BASE, max_rel_ci=math.inf)
    return truth, res, d


def test_recovery_of_known_parameters(fitted):
    """20 s of excitation: the well-excited parameters within the issue's targets (5 %, dead time
    10 %); viscosity, load-cell offset and clearance (tiny effects under 0.08 N·m noise) only
    inside their 95 % CI; residuals at the sensors' noise levels."""
    truth, res, _ = fitted
    tv = idf.values_of(truth)
    tv["drive_speed"] = presets.drive_speed_for(127.5, truth)  # what the scenario sets
    for k in ("inertia", "drive_torque_total", "drive_slip_slope_total", "drive_stiffness", "tau_sat", "k_field",
              "tau_coil", "tau_mag"):
        assert res.estimates[k].value == pytest.approx(tv[k], rel=0.05), k
    assert res.estimates["dead_time"].value == pytest.approx(tv["dead_time"], rel=0.10)
    # 95 % intervals: one recording may miss one of them (docs/results.md "Identification interval
    # coverage": torque_clearance held the truth in 18 of 20 recordings, tau_mag in 17).  Since the
    # sensor noise has a stream of its own (2026-12-15), this recording's (seed 3) clearance interval
    # ends 1 % short of the truth; the earlier stream's seed-3 draw happened to hold every interval.
    missed = {k: e for k, e in res.estimates.items()
              if not (e.ci_low <= tv[k] <= e.ci_high or abs(e.value / tv[k] - 1) < 0.02)}
    assert len(missed) <= 1, missed
    for k, e in missed.items():
        assert min(abs(e.ci_low / tv[k] - 1), abs(e.ci_high / tv[k] - 1)) < 0.05, (k, e, tv[k])
    for o in idf.OUTPUTS:
        assert res.rms[o] == pytest.approx(res.noise[o], rel=0.1), o
    # the start (rig preset) was clearly off: the fit moved
    assert abs(idf.values_of(BASE)["inertia"] / tv["inertia"] - 1) > 0.15


def test_poor_ci_is_refused_naming_the_parameter(fitted):
    _, res, _ = fitted
    idf.check_identified(res, max_rel_ci=1e3)  # loose enough: passes
    with pytest.raises(ValueError, match=r"too poorly excited to identify .*viscosity"):
        idf.check_identified(res, max_rel_ci=0.01)


def test_default_threshold_refuses_the_viscosity_and_says_to_hold_it(fitted):
    # the viscous torque (<= 0.05 N·m) hides in the load cell's clearance and noise: the default
    # refusal (95 % CI wider than ±10 %) names it, and only it, and tells the user what to do
    _, res, _ = fitted
    assert list(idf.unidentified(res)) == ["viscosity"]
    with pytest.raises(ValueError, match=r"viscosity \(95 % CI ±\d+ % > ±10 %\).*--hold viscosity"):
        idf.check_identified(res)


def test_parameter_file_round_trip(fitted):
    _, res, d = fitted
    out = d / "identified.json"
    res.params.save(out, meta=res.meta("rig"))
    loaded = presets.get_params(str(out))
    assert loaded == res.params
    assert set(loaded.to_dict()) == set(res.params.to_dict())
    import json
    meta = json.loads(out.read_text())["_meta"]
    assert set(meta["ci95"]) == set(res.estimates) and "speed [rad/s]" in meta["residual_rms"]
    # the drive totals survive the per-kg split; the file runs in the env like a preset does
    v = idf.values_of(loaded)
    assert v["drive_torque_total"] == pytest.approx(res.estimates["drive_torque_total"].value, rel=1e-12)
    sim = BatchSim(1, preset=str(out), scenario="paper-10kg-300rpm", scalar=True)
    sim.reset(np.random.default_rng(0))
    assert sim.params.inertia == pytest.approx(res.estimates["inertia"].value)


def test_unexcited_log_is_refused(tmp_path):
    class Constant:
        name = "constant"

        def reset(self):
            pass

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array([2.0], np.float32), None

    path = idf.synthesize_log(tmp_path / "flat.csv", "rig", Constant(), duration=12.0, seed=0)
    with pytest.raises(ValueError, match="not excited: the coil-current command spans"):
        idf.fit(idf.read_log(path), BASE)
    assert identify_cli([str(path), "--out", str(tmp_path / "p.json")]) == 2
    assert not (tmp_path / "p.json").exists()


def test_short_log_is_refused(tmp_path):
    path = idf.synthesize_log(tmp_path / "short.csv", "rig", ExcitationPolicy(seed=0, duration=5.0), duration=5.0)
    with pytest.raises(ValueError, match="log too short: 5.00 s"):
        idf.fit(idf.read_log(path), BASE)


def test_malformed_log_names_the_line(tmp_path, capsys):
    good = idf.synthesize_log(tmp_path / "ok.csv", "rig", ExcitationPolicy(seed=0, duration=1.0), duration=1.0)
    lines = good.read_text().splitlines()
    header = lines[0].split(",")
    ci = header.index("torque")

    def broken(name, row_index, col, value):
        rows = [ln.split(",") for ln in lines]
        rows[row_index][col] = value
        p = tmp_path / name
        p.write_text("\n".join(",".join(r) for r in rows) + "\n")
        return p

    with pytest.raises(ValueError, match=r"line 6: column 'torque': not a number: 'abc'"):
        idf.read_log(broken("text.csv", 5, ci, "abc"))
    with pytest.raises(ValueError, match=r"line 8: time t = 0\.01 s does not increase"):
        idf.read_log(broken("time.csv", 7, header.index("t"), "0.01"))
    p = tmp_path / "cols.csv"
    p.write_text("tick,t,speed\n0,0.0,127.5\n")
    with pytest.raises(ValueError, match=r"line 1: missing column\(s\) \['torque', 'current', 'command'\]"):
        idf.read_log(p)
    assert identify_cli([str(broken("text2.csv", 5, ci, "abc")), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "line 6" in err[0]


def test_excitation_bounds_and_determinism():
    cfg = ExcitationConfig()
    a = ExcitationPolicy(dt=0.01, i_max=6.0, seed=7, duration=60.0)
    b = ExcitationPolicy(dt=0.01, i_max=6.0, seed=7, duration=60.0)
    c = ExcitationPolicy(dt=0.01, i_max=6.0, seed=8, duration=60.0)
    assert np.array_equal(a.plan, b.plan) and not np.array_equal(a.plan, c.plan)
    assert a.plan.min() == 0.0 and a.plan.max() <= 6.0 and np.ptp(a.plan) > 5.0
    # both fast switching (holds of a few ticks) and long holds are present
    edges = np.flatnonzero(np.diff(a.plan) != 0)
    holds = np.diff(edges) * 0.01
    assert holds.min() <= 0.03 and holds.max() >= cfg.hold_min
    # speed guard with hysteresis: cut below omega_min, stays cut until above omega_resume
    rng = np.random.default_rng(0)
    a.reset()
    speeds = np.concatenate([np.full(150, 100.0), np.linspace(100, 5, 400), np.linspace(5, 120, 600),
                             rng.uniform(0, 160, 3000)])
    guard = False
    for w in speeds:
        obs = build_observation(w, w, 30.0, 0.0, 0.0, 0.0, 0.0, 0.01, 6.0)
        u = float(a.predict(obs)[0][0])
        guard = True if w < cfg.omega_min else (False if w > cfg.omega_resume else guard)
        assert 0.0 <= u <= 6.0
        if guard:
            assert u == 0.0, w
    # batched observations: one action per row, each with its own guard
    obs = np.stack([build_observation(w, w, 30.0, 0.0, 0.0, 0.0, 0.0, 0.01, 6.0) for w in (10.0, 100.0)])
    c.reset()
    for _ in range(200):
        act = c.predict(obs)[0]
    assert act.shape == (2, 1) and act[0, 0] == 0.0


def test_excitation_keeps_the_wheel_turning_on_the_plant():
    """Closed loop on the rig preset: the guard keeps the wheel above ~omega_min for a full 60 s run."""
    sim = BatchSim(1, preset="rig", scenario="paper-10kg-300rpm", scalar=True, dt=0.01)
    rng = np.random.default_rng(0)
    sim.reset(rng)
    pol = ExcitationPolicy(dt=0.01, i_max=sim.i_max, seed=2, duration=60.0)
    w = []
    for _ in range(6000):
        u = float(pol.predict(sim.observe())[0][0])
        sim.step(u, rng)
        w.append(sim.state.omega)
    w = np.array(w)
    assert w.min() > 0.5 * pol.config.omega_min and np.ptp(w) > 60.0


def test_hac_intervals_hold_where_white_ones_do_not():
    """Least squares under AR(1) residuals (ρ = 0.9): inv(JᵀJ)·s² intervals cover the truth far less
    than 95 % of the time; the HAC sandwich (``hac_covariance``) brings coverage back near 95 %."""
    rng = np.random.default_rng(0)
    n, rho, reps = 600, 0.9, 300
    t = np.linspace(0.0, 1.0, n)
    J = np.stack([np.ones(n), np.sin(6.0 * t)], axis=1)  # slowly varying regressor, like a replay's
    hit_iid = hit_hac = 0
    for _ in range(reps):
        e = np.empty(n)
        e[0] = rng.normal()
        for k in range(1, n):
            e[k] = rho * e[k - 1] + math.sqrt(1 - rho ** 2) * rng.normal()
        y = J @ np.array([1.0, 0.5]) + e
        beta, *_ = np.linalg.lstsq(J, y, rcond=None)
        r = J @ beta - y  # residual sign as in the fit (model − measured)
        cov_iid = np.linalg.inv(J.T @ J) * float(r @ r) / (n - 2)
        cov_hac, lags = idf.hac_covariance(J, r, 1)
        for cov, kind in ((cov_iid, "iid"), (cov_hac, "hac")):
            ok = abs(beta[1] - 0.5) <= idf.Z95 * math.sqrt(cov[1, 1])
            hit_iid += ok and kind == "iid"
            hit_hac += ok and kind == "hac"
    assert hit_iid / reps < 0.6
    assert 0.85 <= hit_hac / reps <= 0.99
    # white residuals: the sandwich agrees with the classical covariance
    r = rng.normal(size=n)
    cov_hac, _ = idf.hac_covariance(J, r, 1)
    assert cov_hac[1, 1] == pytest.approx(np.linalg.inv(J.T @ J)[1, 1] * float(r @ r) / n, rel=0.25)


def test_cli_checks_out_before_the_fit_and_never_overwrites(tmp_path, capsys, monkeypatch):
    from mrb_gym.identify import cli

    log = idf.synthesize_log(tmp_path / "ok.csv", "rig", ExcitationPolicy(seed=0, duration=1.0), duration=1.0)
    monkeypatch.setattr(cli, "fit_holding", lambda *a, **k: pytest.fail("the fit ran before the inputs were checked"))
    (tmp_path / "d").mkdir()
    existing = tmp_path / "p.json"
    existing.write_text("{}")
    (tmp_path / "afile").write_text("")
    for argv, msg in (([str(log), "--out", str(tmp_path / "afile" / "x.json")], "is not a directory"),
                      ([str(log), "--out", str(existing)], "exists; choose another path or pass --force"),
                      ([str(log), "--out", str(tmp_path / "y.json"), "--plot", str(tmp_path / "d")], "it is a directory"),
                      ([str(log), "--out", str(tmp_path / "y.json"), "--hold", "viscosty"], "unknown parameter")):
        assert identify_cli(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("python -m mrb_gym.identify: error:") and msg in err[0], err
    assert existing.read_text() == "{}"


def test_cli_holds_what_the_log_leaves_open_and_keeps_the_result_when_the_plot_fails(fitted, tmp_path, capsys,
                                                                                     monkeypatch):
    """The README flow as written: no --hold; the viscosity is held and said so in one line; a plot
    that cannot be written is an error after the parameter file is safely written."""
    import importlib

    from mrb_gym.identify import cli, report

    fit_mod = importlib.import_module("mrb_gym.identify.fit")  # the module (the package re-exports fit())

    _, first, d = fitted
    calls = []
    real_fit = fit_mod.fit

    def fit_once_cached(log, base, **kw):  # the first (unheld) fit is the fixture's: saves a 20 s fit
        calls.append(kw.get("hold"))
        return first if len(calls) == 1 else real_fit(log, base, **kw)

    monkeypatch.setattr(fit_mod, "fit", fit_once_cached)
    monkeypatch.setattr(report, "plot_fit", lambda *a: (_ for _ in ()).throw(OSError(28, "No space left on device")))
    monkeypatch.setattr(cli, "plot_fit", report.plot_fit)
    out = tmp_path / "identified.json"
    assert identify_cli([str(d / "excite.csv"), "--out", str(out), "--plot", str(tmp_path / "fit.png")]) == 2
    cap = capsys.readouterr()
    assert calls == [[], ["viscosity"]]
    held = [ln for ln in cap.err.splitlines() if "holding" in ln]
    assert len(held) == 1 and "holding viscosity at the base's 0.1 Pa·s: the log leaves it open" in held[0]
    assert cap.err.strip().splitlines()[-1].startswith("python -m mrb_gym.identify: error: cannot write --plot")
    import json
    meta = json.loads(out.read_text())["_meta"]
    assert "viscosity" in meta["held"] and "viscosity" not in meta["ci95"]
    assert presets.get_params(str(out)).viscosity == BASE.viscosity


def test_the_write_window_comes_from_the_logged_timing(fitted):
    """The in-process recorder starts each write after a 0.05 ms wake-up and a 0.2 ms read and has
    it acknowledged 0.4 ms after the tick: the rig took it within ±0.075 ms of the window's middle."""
    _, res, d = fitted
    assert res.replay.timed
    assert res.replay.write_halfwidth == pytest.approx(0.5 * (0.4e-3 - 0.05e-3 - 0.2e-3), rel=0.02)
    log = idf.read_log(d / "excite.csv")
    shifted = idf.build_replay(log, idf.PLANT_DT, BASE, write_shift=2 * idf.PLANT_DT)
    # moving every write by two plant steps moves the commands with it
    assert np.count_nonzero(shifted.u != res.replay.u) > 100
