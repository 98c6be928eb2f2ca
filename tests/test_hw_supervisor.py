"""The supervisor's rules and the register codec (pure logic, no protocol involved)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hw_adapter import regmap as rm
from hw_adapter.rigio import Reading
from hw_adapter.supervisor import Limits, Supervisor, Trip

T = 0.01


def reading(seq=1, t_us=0, speed=100.0, force=10.0, current=2.0, temp=30.0):
    return Reading(seq, t_us, speed, force, force * 0.238, current, temp, 0.0, rm.ST_ENABLED, 100)


def test_clamp_and_slew():
    s = Supervisor(Limits(i_max=8.0, slew_rate=400.0), T)
    assert s.command(np.array([20.0])) == pytest.approx(4.0)  # slew: 4 A per 10 ms
    assert s.command(np.array([20.0])) == pytest.approx(8.0)  # clamp at i_max
    assert s.command(np.array([-3.0])) == pytest.approx(4.0)
    assert s.command(np.array([-3.0])) == pytest.approx(0.0)  # clamp at 0 A


@pytest.mark.parametrize("bad", [np.array([math.nan]), np.array([math.inf]), np.array([1.0, 2.0]), "x"])
def test_bad_action_trips(bad):
    with pytest.raises(Trip):
        Supervisor(Limits(), T).command(bad)


def test_stale_after_k_ticks():
    s = Supervisor(Limits(stale_ticks=2), T)
    assert s.check_reading(reading(seq=5))
    assert not s.check_reading(reading(seq=5))
    with pytest.raises(Trip, match="stale"):
        s.check_reading(reading(seq=5))


@pytest.mark.parametrize("kw,words", [
    ({"speed": math.nan}, "speed is nan"), ({"speed": -5.0}, "negative speed"),
    ({"speed": 200.0}, "over-speed"), ({"temp": 130.0}, "over-temperature"),
    ({"current": 40.0}, "coil current"), ({"force": 1e4}, "torque"), ({"force": math.inf}, "force is inf"),
])
def test_implausible_readings_trip(kw, words):
    with pytest.raises(Trip, match=words):
        Supervisor(Limits(), T).check_reading(reading(**kw))


def test_speed_jump_the_inertia_cannot_make():
    s = Supervisor(Limits(max_accel=600.0, speed_margin=2.0), T)
    s.check_reading(reading(seq=1, t_us=0, speed=100.0))
    s.check_reading(reading(seq=2, t_us=10_000, speed=93.5))  # 6.5 rad/s in 10 ms: within 6 + 2
    with pytest.raises(Trip, match="jumped"):
        s.check_reading(reading(seq=3, t_us=20_000, speed=80.0))


def test_missed_deadlines_trip_when_consecutive():
    s = Supervisor(Limits(max_late=2 * T), T)
    s.missed(True)
    s.missed(False)
    s.missed(True)
    with pytest.raises(Trip, match="late"):
        s.missed(True)


def test_missed_deadline_tolerance_is_a_time():
    # 50 ms: 5 ticks at 100 Hz, 20 at 400 Hz, never fewer than 2
    assert Supervisor(Limits(), 0.01).late_ticks == 5
    assert Supervisor(Limits(), 0.0025).late_ticks == 20
    assert Supervisor(Limits(), 0.1).late_ticks == 2
    s = Supervisor(Limits(), 0.01)
    for _ in range(4):
        s.missed(True)  # 40 ms: tolerated
    with pytest.raises(Trip, match="50 ms without a fresh command"):
        s.missed(True)


def test_register_codec_round_trip():
    smp = rm.Sample(65535, 4_000_000_123, 127.5, -3.25, 7.999, 41.5, 8.0, rm.ST_ENABLED | rm.ST_WATCHDOG, 100)
    regs = rm.encode_inputs(smp)
    assert len(regs) == rm.IR_COUNT and all(0 <= r <= 0xFFFF for r in regs)
    back = rm.decode_inputs(regs)
    assert back.seq == 65535 and back.time_us == 4_000_000_123 and back.status == smp.status
    assert back.speed == pytest.approx(127.5) and back.current == pytest.approx(7.999, rel=1e-6)
    assert rm.regs_f32(*rm.f32_regs(1.5)) == 1.5
    assert rm.encode_command(2.5, True, 70000)[2:] == [rm.CTRL_ENABLE, 70000 & 0xFFFF]
    with pytest.raises(ValueError, match="malformed"):
        rm.decode_inputs(regs[:-1])


def test_clamp_where_the_slew_limit_cannot_hide_it():
    # a slew limit far above any step: only the clamp keeps the command in 0..i_max
    s = Supervisor(Limits(i_max=8.0, slew_rate=1e6), T)
    assert s.command(np.array([20.0])) == 8.0
    assert s.command(np.array([-3.0])) == 0.0
    assert s.command(np.array([5.5])) == 5.5


def test_lateness_names_the_loop_or_the_rig():
    s = Supervisor(Limits(max_late=2 * T), T)
    s.missed(True, "loop", 0.030, 0.001)
    with pytest.raises(Trip, match=r"loop late, not the rig: 2 consecutive.*up to 30.0 ms late.*--realtime"):
        s.missed(True, "loop", 0.012, 0.001)
    s = Supervisor(Limits(max_late=2 * T), T, realtime=True)
    s.missed(True, "loop", 0.030, 0.001)
    with pytest.raises(Trip, match="overloaded even under --realtime"):
        s.missed(True, "loop", 0.030, 0.001)
    s = Supervisor(Limits(max_late=2 * T), T)
    s.missed(True, "rig", 0.0001, 0.012)
    s.missed(False)  # an on-time tick ends the run of misses and its blame
    s.missed(True, "rig", 0.0001, 0.012)
    with pytest.raises(Trip, match=r"rig answers late: 2 consecutive.*took up to 14.0 ms"):
        s.missed(True, "rig", 0.0002, 0.014)


def test_absent_signals_switch_their_checks_off():
    s = Supervisor(Limits(), T, absent=("temperature", "current"))
    assert s.check_reading(reading(temp=math.nan, current=math.nan))
    with pytest.raises(Trip, match="temperature is nan"):
        Supervisor(Limits(), T).check_reading(reading(temp=math.nan))
    # an absent signal switches off its own check only: the signals after it are still checked
    for present, absent in (("current", ("force",)), ("temperature", ("force", "current")), ("force", ("speed",))):
        with pytest.raises(Trip, match=f"{present} is nan"):
            Supervisor(Limits(), T, absent=absent).check_reading(reading(**{
                {"current": "current", "temperature": "temp", "force": "force"}[present]: math.nan}))
    # only one of counter and rig clock missing: the other still tells a new sample from a stale one
    for gone in ("seq", "rig_time"):
        s = Supervisor(Limits(stale_ticks=2), T, absent=(gone,))
        s.check_reading(reading(seq=5, t_us=1000))
        s.check_reading(reading(seq=5, t_us=1000) if gone == "rig_time" else reading(seq=5, t_us=1000))
        with pytest.raises(Trip, match="stale"):
            s.check_reading(reading(seq=5, t_us=1000))
    # no counter and no rig clock: every reading counts as new (the stale check cannot work)
    s = Supervisor(Limits(), T, absent=("seq", "rig_time"))
    for _ in range(5):
        assert s.check_reading(reading(seq=-1))


def test_restart_forgets_the_sample_history():
    s = Supervisor(Limits(), T)
    s.check_reading(reading(seq=1, speed=75.0))
    s.restart()  # the rig reset its plant on the run's enable
    assert s.check_reading(reading(seq=2, t_us=2000, speed=127.5))
