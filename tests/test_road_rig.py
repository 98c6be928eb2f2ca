"""Road braking on the rig path: the emulator's road mode, the road-load register map, a road run.

The emulator tests step ``RigEmulator`` in-process (``step_plant``, no wall clock) and read what it
serves through the register map, so they assert physics and encoding, never timing.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mrb_gym  # noqa: F401 - registers the envs
from hw_adapter import regmap as rm
from hw_adapter.__main__ import main as hw_main
from hw_adapter.emulator import RigEmulator
from hw_adapter.emulator import main as emulator_main
from hw_adapter.log import control_rows, read_log
from hw_adapter.modbus import ModbusRig, parse_url
from hw_adapter.rigio import Reading
from hw_adapter.road import (
    STOP_COLUMNS,
    RoadObserver,
    RoadPlant,
    format_report,
    road_preset,
    road_report,
    road_scenario,
    stop_figures,
)
from mrb_gym.envs.road import signals_from_observation
from mrb_gym.policy import make_policy

PY = sys.executable
ROAD_MAP = rm.MAPS_DIR / "road.toml"


def _emulator(preset="vehicle", scenario="wet-cobblestone-14", dt=0.01, noise=False) -> RigEmulator:
    emu = RigEmulator(watchdog=60.0, regmap=rm.load_map(ROAD_MAP),
                      road=RoadPlant(preset, scenario, dt, noise=noise))
    _write(emu, 0.0, True)
    return emu


_LOOP = asyncio.new_event_loop()


def _write(emu: RigEmulator, command: float, enable: bool = True) -> None:
    """The loop's per-tick write (command, enable, heartbeat) through the emulator's Modbus handler."""
    vals = {"command": command, "enable": float(enable), "heartbeat": 1.0}
    for q in emu.map.writes:
        regs = [0] * q.count
        for sig in q.signals:
            for j, w in enumerate(sig.encode(vals[sig.name])):
                regs[sig.address - q.address + j] |= w
        assert _LOOP.run_until_complete(emu.set(16, q.address, regs)) is None


def _served(emu: RigEmulator) -> dict[str, float]:
    """Every read signal decoded from the registers the emulator serves (what a client reads)."""
    regs = emu.inputs["input"]
    return {s.name: s.decode([regs[a] for a in range(s.address, s.end)]) for s in emu._read_sigs}


def _reading(emu: RigEmulator):
    arm = emu.road.torque_arm
    return ModbusRig(parse_url("modbus-tcp://127.0.0.1:1"), torque_arm=arm, regmap=emu.map).reading(_served(emu))


def _pulsing(k: int, dt: float = 0.01) -> float:
    """A: a 3 Hz square wave between 2 and 8 A: across the friction peak, lock and release."""
    return 8.0 if int(k * dt * 6.0) % 2 == 0 else 2.0


def _env_run(scenario: str, commands, preset="vehicle"):
    sc = road_scenario(scenario, road_preset(preset))
    env = gym.make("MRBrakeRoad-v0", surface=sc, preset=preset, noise=False).unwrapped
    env.reset(seed=0)
    out = []
    for u in commands:
        _, _, term, _, info = env.step(np.array([u], dtype=np.float32))
        out.append((info["vehicle_speed"], info["wheel_speed"], info["distance"], info["current"], info["torque"]))
        if term:
            return np.array(out), info["stop_distance"]
    raise AssertionError("the env did not stop")


def test_road_map_is_valid_and_existing_maps_unchanged():
    m = rm.load_map(ROAD_MAP)
    assert [n for n in rm.ROAD_SIGNALS if m.has(n)] == ["vehicle_speed", "accel", "distance"]
    assert len(m.reads) == 1 and (m.reads[0].address, m.reads[0].count) == (0, 21)
    assert rm.UNITS["vehicle_speed"] == "m/s" and rm.UNITS["accel"] == "m/s²" and rm.UNITS["distance"] == "m"
    default = rm.default_map()
    assert (default.reads[0].address, default.reads[0].count) == (0, rm.IR_COUNT)
    for name in ("default", "plc-int16"):
        lim = rm.load_map(rm.MAPS_DIR / f"{name}.toml").limitations()
        assert not any(n in line for line in lim for n in rm.ROAD_SIGNALS), lim  # no road notes for a rig
    partial = rm.parse_map({**_toml(ROAD_MAP), "signals": {k: v for k, v in _toml(ROAD_MAP)["signals"].items()
                                                            if k != "accel"}}, "x.toml")
    assert any(line.startswith("no accel:") for line in partial.limitations())


def _toml(path):
    import tomllib

    return tomllib.loads(path.read_text())


def test_emulator_road_mode_matches_the_env_step_for_step():
    """Same plant step, same period: the served signals are the env's (float32 registers)."""
    sc = "wet-cobblestone-14"
    emu = _emulator(scenario=sc, dt=0.01)
    env_traj, env_stop = _env_run(sc, [_pulsing(k) for k in range(2000)])
    for k, (v, w, x, i, trq) in enumerate(env_traj):
        _write(emu, _pulsing(k))
        emu.step_plant(k * 0.01)
        s = _served(emu)
        assert s["vehicle_speed"] == pytest.approx(v, rel=1e-6, abs=1e-6), k
        assert s["speed"] == pytest.approx(w, rel=1e-6, abs=1e-6), k
        assert s["distance"] == pytest.approx(x, rel=1e-6, abs=1e-5), k
        assert s["current"] == pytest.approx(i, rel=1e-6, abs=1e-6), k
        assert s["force"] * emu.road.torque_arm == pytest.approx(trq, rel=1e-5, abs=1e-4), k
    assert emu.road.sim.stop_distance[0] == pytest.approx(env_stop, rel=1e-12)


@pytest.mark.parametrize("preset,scenario", [("vehicle", "wet-cobblestone-14"), ("vehicle", "dry-asphalt>ice-14"),
                                             ("rig", "snow-7")])
def test_emulator_road_mode_at_its_2ms_step_stops_where_the_env_does(preset, scenario):
    """The emulator's own plant step (2 ms, each 10 ms command held): within 0.3 % of the env's stop.

    What differs is the discretisation, not the physics: the env's 10 ms period takes the 5 ms dead
    time as the period-average of two commands and switches the surface at the end of the period in
    which the tyre crosses the change (up to 0.14 m late at 14 m/s), the emulator does both per 2 ms
    step.  Measured: +0.057 % (wet cobblestone), +0.250 % (dry asphalt > ice), +0.000 % (rig, snow).
    """
    _, env_stop = _env_run(scenario, [_pulsing(k) for k in range(6000)], preset)
    emu = _emulator(preset, scenario, dt=0.002)
    k = 0
    while np.isnan(emu.road.sim.stop_distance[0]):
        if k % 5 == 0:
            _write(emu, _pulsing(k // 5))
        emu.step_plant(k * 0.002)
        k += 1
        assert k < 30000
    d = float(emu.road.sim.stop_distance[0])
    assert abs(d - env_stop) / env_stop < 3e-3, (d, env_stop)


def test_the_rig_observation_is_the_envs():
    """A road policy in closed loop through the served registers (Reading, RoadObserver) sees the
    observation the env gives, and stops at the same distance."""
    p = road_preset("vehicle")
    env = gym.make("MRBrakeRoad-v0", surface="wet-asphalt", v0=14.0, preset="vehicle", noise=False).unwrapped
    _, pol = make_policy("slip-pi", p, dt=p.dt)
    obs, _ = env.reset(seed=0)
    pol.reset()
    env_obs = []
    for k in range(3000):
        env_obs.append(obs)
        u, _ = pol.predict(obs, episode_start=np.array([k == 0]))
        obs, _, term, _, info = env.step(u)
        if term:
            break
    env_stop = info["stop_distance"]

    emu = _emulator(scenario="wet-asphalt-14", dt=0.01)  # serves the initial state before any step
    observer = RoadObserver(p, p.dt, emu.road.i_max)
    _, pol = make_policy("slip-pi", p, dt=p.dt)
    pol.reset()
    last, rig_obs = 0.0, []
    cols = {k: [] for k in STOP_COLUMNS}
    for k in range(3000):
        r = _reading(emu)
        for c, x in zip(STOP_COLUMNS, (k * p.dt, r.speed, r.vehicle_speed, r.distance, r.torque, r.current, last)):
            cols[c].append(x)
        if observer.stopped(r):
            break
        obs = observer(r, math.nan, last)
        rig_obs.append(obs)
        u = float(np.asarray(pol.predict(obs, episode_start=np.array([k == 0]))[0]).reshape(-1)[0])
        _write(emu, u)
        last = u
        emu.step_plant((k + 1) * p.dt)
    n = min(len(env_obs), len(rig_obs))
    assert abs(len(env_obs) - len(rig_obs)) <= 1 and n > 50
    np.testing.assert_allclose(np.array(rig_obs[:n]), np.array(env_obs[:n]), rtol=1e-4, atol=1e-4)
    d, t_stop, _, _ = stop_figures(cols["t"], cols["vehicle_speed"], cols["distance"], p.v_stop)
    assert abs(d - env_stop) / env_stop < 1e-3, (d, env_stop)
    assert t_stop == pytest.approx(info["time"], abs=0.011)
    rep = road_report(cols, road_scenario("wet-asphalt-14", p), p, make_policy("slip-pi", p, dt=p.dt)[1], noise=False)
    print(format_report(rep))
    for key in ("stop_distance", "stop_time", "lock_time", "peak_slip"):
        assert rep["rig"][key] == pytest.approx(rep["sim"][key], rel=2e-3, abs=0.011), key


# -- `python -m hw_adapter run --road` ----------------------------------------------------------
def _summary(log) -> dict:
    return json.loads(log.with_suffix(".json").read_text())


def test_road_run_on_the_in_process_rig_stops_where_the_sim_does(tmp_path):
    """The real loop (scheduling, supervisor, tick log) on ``--rig sim``: deterministic, no wall clock."""
    log = tmp_path / "road.csv"
    rc = hw_main(["run", "--road", "--rig", "sim", "--policy", "pretrained", "--scenario", "wet-cobblestone-14",
                  "--no-noise", "--log", str(log)])
    assert rc == 0
    s = _summary(log)
    assert s["outcome"] == "ok" and s["reason"].startswith("stopped: vehicle speed") and s["safe_stop_acked"]
    rig, sim = s["road"]["rig"], s["road"]["sim"]
    assert rig["stop_distance"] == pytest.approx(sim["stop_distance"], rel=5e-3)
    assert rig["stop_time"] == pytest.approx(sim["stop_time"], abs=0.02)
    assert rig["longest_lock"] <= sim["longest_lock"] + 0.02
    assert s["road"]["bound_distance"] < rig["stop_distance"]
    cols = read_log(log)
    ctl = control_rows(cols)
    assert cols["event"][ctl][-1] == "stop" and cols["vehicle_speed"][ctl][-1] <= 0.5
    assert np.all(np.isnan(cols["target"][ctl]))
    assert cols["command"][~ctl][-1] == 0.0  # the safe stop: 0 A, disabled


def test_a_road_rig_fault_stops_the_coil(tmp_path):
    """A NaN wheel speed mid-stop trips the supervisor: exit 3, 0 A and disable acknowledged."""
    log = tmp_path / "fault.csv"
    rc = hw_main(["run", "--road", "--rig", "sim", "--policy", "slip-pi", "--scenario", "snow-14",
                  "--emulator-fault", "nan", "--emulator-fault-at", "0.5", "--log", str(log)])
    assert rc == 3
    s = _summary(log)
    assert s["outcome"] == "trip" and "speed is nan" in s["reason"] and s["safe_stop_acked"]
    cols = read_log(log)
    assert cols["event"][-1] == "safe-stop" and cols["command"][-1] == 0.0 and cols["sent"][-1] == 1


STALL = ("rig answers late", "loop late", "No response received", "stale reading")
RT = ("--realtime",) if os.geteuid() == 0 else ()  # as tests/test_hw_adapter.py: busy neighbours cannot stall it


def test_road_run_against_a_spawned_emulator(tmp_path):
    """``run --road`` spawns ``hw_adapter.emulator --road`` and stops within 2 % of the simulated stop
    (the loop's read/write latency and the emulator's 2 ms step are the difference; measured
    -0.2 %).  A run cut short by a machine stall is rerun (up to 3 attempts), as the other hw tests do."""
    for attempt in range(3):
        log = tmp_path / f"spawned-{attempt}.csv"
        p = subprocess.run([PY, "-m", "hw_adapter", "run", "--road", "--quiet", *RT, "--policy", "pretrained",
                            "--scenario", "wet-asphalt-14", "--no-noise", "--log", str(log)],
                           capture_output=True, text=True, timeout=120)
        if not (p.returncode != 0 and any(w in p.stderr for w in STALL)):
            break
    assert p.returncode == 0, p.stderr
    assert "stop distance m" in p.stdout and "stopped: vehicle speed" in p.stdout
    road = _summary(log)["road"]
    assert road["rig"]["stop_distance"] == pytest.approx(road["sim"]["stop_distance"], rel=0.02)
    assert road["rig"]["longest_lock"] <= 0.1


def _bad_road_rows():
    import tomllib

    rows = tomllib.loads((Path(__file__).with_name("bad_inputs.toml")).read_text())["hw_road"]
    return pytest.mark.parametrize("row", rows, ids=[r["id"] for r in rows])


@_bad_road_rows()
def test_bad_road_options_are_one_line_exit_2(tmp_path, capsys, row):
    """The ``hw_road`` rows of the bad-input table (tests/bad_inputs.toml)."""
    args, words = [a.replace("{maps}", str(rm.MAPS_DIR)) for a in row["argv"]], row["msg"]
    log = tmp_path / "x.csv"
    assert hw_main(["run", "--road", "--rig", "sim", "--log", str(log), *args]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and err.startswith("hw_adapter: error: ") and words in err, err
    assert not out and not log.exists()


def test_a_road_stop_without_road_says_so(capsys):
    assert hw_main(["run", "--rig", "sim", "--scenario", "dry-asphalt-14"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "(a road stop: add --road)" in err


@pytest.mark.parametrize("args,words", [
    (["--road", "--scenario", "moon-14"], "unknown surface 'moon'"),
    (["--road", "--preset", "paper"], "unknown road preset 'paper'"),
    (["--road", "--map", str(rm.MAPS_DIR / "default.toml")], "has no vehicle_speed signal"),
    (["--map", str(ROAD_MAP)], "serve it with --road"),
])
def test_bad_emulator_road_options_are_one_line_exit_2(capsys, args, words):
    assert emulator_main(["--port", "0", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hw_adapter.emulator: error: ") and words in err, err


def test_bad_road_flag_exits_2_from_the_shell():
    """The same through real processes (the exit status the shell sees)."""
    for cmd in (["hw_adapter", "run", "--road", "--scenario", "ice-0.5"], ["hw_adapter.emulator", "--road",
                                                                           "--scenario", "snow>moon-4"]):
        p = subprocess.run([PY, "-m", *cmd], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and p.stderr.count("\n") == 1 and not p.stdout, p.stderr


def test_the_emulator_holds_v0_until_the_first_brake_command():
    """A road-load dyno starts the stop at the brake application, so the controller's first reading
    is the env's initial state; the disable that ends the run puts it back there."""
    emu = _emulator(scenario="dry-asphalt>ice-14", dt=0.002)  # enabled, 0 A
    for k in range(20):
        emu.step_plant(k * 0.002)
    s = _served(emu)
    assert s["vehicle_speed"] == 14.0 and s["distance"] == 0.0 and s["enabled"] == 1.0
    _write(emu, 3.0)
    for k in range(20, 40):
        emu.step_plant(k * 0.002)
    s = _served(emu)
    assert s["vehicle_speed"] < 14.0 and s["distance"] == pytest.approx(14.0 * 0.04, rel=0.02)
    _write(emu, 0.0, enable=False)
    emu.step_plant(40 * 0.002)
    s = _served(emu)
    assert s["vehicle_speed"] == 14.0 and s["distance"] == 0.0 and s["enabled"] == 0.0


def test_a_surface_change_on_the_in_process_rig_is_where_the_sim_has_it(tmp_path):
    """dry asphalt > ice: the stop is very sensitive to where the tyre meets the ice (a 0.2 m
    earlier change costs 3 m); the rig's stop is the env's within 1 % (measured +0.33 %)."""
    log = tmp_path / "change.csv"
    assert hw_main(["run", "--road", "--rig", "sim", "--policy", "slip-pi", "--scenario", "dry-asphalt>ice-14",
                    "--no-noise", "--log", str(log)]) == 0
    road = _summary(log)["road"]
    assert road["rig"]["stop_distance"] == pytest.approx(road["sim"]["stop_distance"], rel=0.01)


def test_the_wheel_acceleration_uses_the_rig_clock():
    """Samples taken 8 and 12 ms apart (a rig's plant step against the loop's ticks) still give the
    wheel's deceleration: the observation divides by the rig clock's interval, not the period."""
    p = road_preset("vehicle")
    obs = RoadObserver(p, 0.01, 8.0)
    decel = 50.0  # rad/s², the wheel's
    t_us = 1_000_000
    for k in range(12):
        t_us += 8000 if k % 2 else 12000
        r = Reading(k, t_us, 50.0 - decel * t_us * 1e-6, 0.0, 0.0, 0.0, 25.0, 0.0, 1, 100,
                    vehicle_speed=14.0, accel=-1.0, distance=0.0)
        o = obs(r, math.nan, 0.0)
    got = signals_from_observation(o).wheel_accel[0] / p.vehicle.wheel_radius  # rad/s²
    assert got == pytest.approx(-decel, rel=1e-3)
