"""The control loop on a virtual clock: with a fake rig (whose lateness a missed deadline is) and
with the simulated rig in process (``hw_adapter.simrig``).  No wall clock, so load cannot change
what these tests see."""
from __future__ import annotations

import numpy as np
import pytest

from hw_adapter import regmap as rm
from hw_adapter.clock import VirtualClock
from hw_adapter.log import TickLog, read_log
from hw_adapter.loop import LoopConfig, run_loop
from hw_adapter.rigio import Reading
from hw_adapter.supervisor import Limits, Supervisor
from mrb_gym.scenarios import PAPER_TESTS

RATE = 100.0


class FakeRig:
    """A rig that answers every read after ``read_delay`` s (a slow field bus or controller)."""

    url = "fake://"

    def __init__(self, clock: VirtualClock, read_delay: float = 0.0) -> None:
        self.clock, self.read_delay, self.seq, self.enabled, self.writes = clock, read_delay, 0, False, []

    def read(self) -> Reading:
        if self.enabled and self.read_delay:
            self.clock.advance(self.read_delay)
        self.seq += 1
        return Reading(self.seq, self.seq * 2000, 100.0, 10.0, 2.38, 1.0, 30.0, 1.0,
                       rm.ST_ENABLED if self.enabled else 0, 100)

    def write(self, command: float, enable: bool) -> None:
        self.enabled = enable
        self.writes.append((command, enable))

    def safe_stop(self) -> bool:
        self.write(0.0, False)
        return True


class SlowPolicy:
    """A policy that takes ``delay`` s to answer (the controller PC's own lateness)."""

    def __init__(self, clock: VirtualClock, delay: float) -> None:
        self.clock, self.delay = clock, delay

    def reset(self) -> None:
        pass

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.clock.advance(self.delay)
        return np.array([1.0]), None


def _run(tmp_path, rig, policy, clock, duration=2.0, scenario="paper-10kg-700rpm", limits=None):
    sc = PAPER_TESTS[scenario]
    log = TickLog(tmp_path / "t.csv")
    try:
        res = run_loop(rig, policy, sc, LoopConfig(rate=RATE, duration=duration), Supervisor(limits or Limits(), 1 / RATE),
                       log, 8.0, clock=clock)
    finally:
        log.close()
    return res, read_log(tmp_path / "t.csv")


def test_slow_policy_is_the_loops_lateness(tmp_path):
    clock = VirtualClock()
    res, cols = _run(tmp_path, FakeRig(clock), SlowPolicy(clock, 0.025), clock)
    assert res.outcome == "trip" and "loop late, not the rig" in res.reason and "--realtime" in res.reason
    by = cols["late_by"][cols["missed"] == 1]
    assert by.size >= 2 and (by == "loop").mean() > 0.5
    assert cols["event"][-1] == "safe-stop"


def test_slow_rig_is_the_rigs_lateness(tmp_path):
    clock = VirtualClock()
    res, cols = _run(tmp_path, FakeRig(clock, read_delay=0.025), SlowPolicy(clock, 0.0), clock)
    assert res.outcome == "trip" and res.reason.split(": ", 2)[1].startswith("rig answers late"), res.reason
    by = cols["late_by"][cols["missed"] == 1]
    assert by.size >= 2 and (by == "rig").mean() > 0.5
    assert np.nanmax(cols["read_ms"]) >= 25.0  # the log shows where the time went


@pytest.mark.parametrize("name", ["write_ms", "late_by"])
def test_new_log_columns_are_appended(name):
    from hw_adapter.log import NAMES

    assert NAMES.index(name) > NAMES.index("event")


def _pid():
    from mrb_gym.policy import make_policy

    return make_policy("pid", "rig", dt=1 / RATE)[1]


def _pretrained():
    from agents.exported import PRETRAINED, load_policy

    return load_policy(PRETRAINED["rig"])


@pytest.mark.parametrize("make,ideal", [(_pid, True), (_pretrained, False)], ids=["pid", "filtered-ppo"])
def test_the_simulated_rig_runs_the_real_loop_like_the_env(tmp_path, make, ideal):
    """The loop on the in-process rig (emulator plant and firmware, default map, virtual clock):
    every tick on time, and the speed and torque as the env's roll-out of the same test, for the
    PID and for a policy that keeps state of its own (the filtered deceleration of the shipped rig policy).
    That policy's hold answers the sensor noise (its RMS speed moves by 0.4-0.8 % between ideal and
    noisy sensors, the PID's by 0.05 %), so it runs with the rig's sensor noise, as the env does."""
    from hw_adapter.log import compare, control_rows
    from hw_adapter.simrig import SimRig
    from mrb_gym.metrics import paper_rms
    from mrb_gym.rollout import run as sim_run

    rig = SimRig(preset="rig", scenario="paper-10kg-300rpm", seed=0, ideal_sensors=ideal)
    rig.connect()
    res, cols = _run(tmp_path, rig, make(), rig.clock, duration=20.0, scenario="paper-10kg-300rpm",
                     limits=Limits(i_max=rig.emu.i_max))
    assert res.outcome == "ok" and res.ticks == 2000 and res.safe_stop_acked
    ok = control_rows(cols)
    assert ok.sum() == 2000 and not cols["missed"][ok].any()
    # the tick's write was acknowledged a wake-up, a read and a write after the deadline
    assert np.allclose(cols["latency_ms"][ok], 0.05 + 0.2 + 0.2)
    tr = sim_run(make(), PAPER_TESTS["paper-10kg-300rpm"], preset="rig", seed=0, dt=1 / RATE)
    c = compare(paper_rms(cols["t"][ok], cols["speed"][ok], cols["torque"][ok], cols["target"][ok]),
                paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target))
    assert abs(c["dev_speed_pct"]) < 0.5 and abs(c["dev_torque_pct"]) < 3.0, c
    rig.clock.advance(0.005)  # the firmware applies a write at its next plant step (2 ms)
    rig.step_to_now()
    assert rig.emu.applied == 0.0 and not rig.emu.enabled  # the safe stop reached the firmware


@pytest.mark.parametrize("quiet", [0.0, 0.5], ids=["still-enabled", "watchdog-latched"])
def test_a_run_after_a_controller_died_mid_braking_starts_clean(tmp_path, quiet):
    """A controller braked at 8 A for 1 s and died without its closing disable (``quiet`` s ago).
    The next run's handshake makes the emulator reset its plant: the wheel's jump back to the set
    speed is no speed-jump trip (CI once tripped on it: 18.75 rad/s in 6 ms), and tick 0 already
    reads the scenario's initial speed, not the old run's."""
    from hw_adapter.simrig import SimRig

    rig = SimRig(preset="rig", scenario="paper-10kg-700rpm", seed=0, ideal_sensors=True)
    rig.connect()
    for _ in range(100):
        rig.write(8.0, True)
        rig.clock.advance(0.01)
    rig.clock.advance(quiet)
    rig.step_to_now()
    assert rig.read().speed < 120.0  # the wheel was left slowed (set speed 127.5 rad/s)
    res, cols = _run(tmp_path, rig, _pid(), rig.clock, duration=1.0, limits=Limits(i_max=rig.emu.i_max))
    assert res.outcome == "ok", res.reason
    assert cols["speed"][0] == pytest.approx(PAPER_TESTS["paper-10kg-700rpm"].omega0)


def test_the_simulated_rig_is_deterministic(tmp_path):
    from hw_adapter.simrig import SimRig

    runs = []
    for k in range(2):
        rig = SimRig(preset="rig", scenario="paper-10kg-700rpm", seed=5)
        rig.connect()
        (tmp_path / str(k)).mkdir()
        runs.append(_run(tmp_path / str(k), rig, _pid(), rig.clock, limits=Limits(i_max=rig.emu.i_max))[1])
    for name in ("speed", "torque", "command", "latency_ms"):
        assert np.array_equal(runs[0][name], runs[1][name], equal_nan=True), name


@pytest.mark.parametrize("fault, outcome, words", [
    ("freeze", "trip", "stale reading"),
    ("late", "trip", "rig answers late"),
    ("drop", "lost", "lost the rig"),
    ("nan", "trip", "speed"),
])
def test_the_simulated_rigs_faults_stop_the_coil(tmp_path, fault, outcome, words):
    """The emulator's injected faults, in process: the loop trips (or loses the rig) with a message
    naming the fault, and the coil ends at 0 A whenever the firmware can still be reached."""
    from hw_adapter.simrig import SimRig

    rig = SimRig(preset="rig", scenario="paper-10kg-700rpm", seed=0, faults=[fault], fault_at=0.5, late=0.03)
    rig.connect()
    res, cols = _run(tmp_path, rig, _pid(), rig.clock, limits=Limits(i_max=rig.emu.i_max))
    assert res.outcome == outcome and words in res.reason, res.reason
    assert 0.4 <= res.trip_tick / RATE <= 1.0, res.trip_tick  # soon after the fault's onset
    assert cols["event"][-1] == "safe-stop"
    if fault != "drop":
        rig.clock.advance(0.005)  # the firmware applies a write at its next plant step (2 ms)
        rig.step_to_now()
        assert res.safe_stop_acked and rig.emu.applied == 0.0 and not rig.emu.enabled


def test_cli_runs_on_the_simulated_rig(tmp_path, capsys):
    """``python -m hw_adapter run --rig sim``: the whole run command (log, summary, sim-vs-rig table)
    without a wall clock or a bus; a fault injected there trips with exit 3 and 0 A."""
    import json

    from hw_adapter.__main__ import main

    assert main(["run", "--rig", "sim", "--policy", "pid", "--log", str(tmp_path / "a.csv")]) == 0
    summary = json.loads((tmp_path / "a.json").read_text())
    assert summary["rig"] == "sim" and summary["timing"]["ticks"] == 2000 and summary["timing"]["missed"] == 0
    assert abs(summary["sim_vs_rig"]["dev_speed_pct"]) < 1.0
    assert main(["run", "--rig", "sim", "--emulator-fault", "nan", "--emulator-fault-at", "1", "--duration", "4",
                 "--log", str(tmp_path / "b.csv")]) == 3
    assert "safety trip" in capsys.readouterr().err
    cols = read_log(tmp_path / "b.csv")
    assert cols["event"][-1] == "safe-stop" and cols["sent"][-1] == 1
