"""The control loop with an in-process fake rig: whose lateness a missed deadline is."""
from __future__ import annotations

import time

import numpy as np
import pytest

from hw_adapter import regmap as rm
from hw_adapter.log import TickLog, read_log
from hw_adapter.loop import LoopConfig, run_loop
from hw_adapter.rigio import Reading
from hw_adapter.supervisor import Limits, Supervisor
from mrb_gym.scenarios import PAPER_TESTS

RATE = 100.0


class FakeRig:
    """A rig that answers every read after ``read_delay`` s (a slow field bus or controller)."""

    url = "fake://"

    def __init__(self, read_delay: float = 0.0) -> None:
        self.read_delay, self.seq, self.enabled, self.writes = read_delay, 0, False, []

    def read(self) -> Reading:
        if self.enabled and self.read_delay:
            time.sleep(self.read_delay)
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

    def __init__(self, delay: float) -> None:
        self.delay = delay

    def reset(self) -> None:
        pass

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        if self.delay:
            time.sleep(self.delay)
        return np.array([1.0]), None


def _run(tmp_path, rig, policy):
    sc = PAPER_TESTS["paper-10kg-700rpm"]
    log = TickLog(tmp_path / "t.csv")
    try:
        res = run_loop(rig, policy, sc, LoopConfig(rate=RATE, duration=2.0), Supervisor(Limits(), 1 / RATE), log, 8.0)
    finally:
        log.close()
    return res, read_log(tmp_path / "t.csv")


def test_slow_policy_is_the_loops_lateness(tmp_path):
    res, cols = _run(tmp_path, FakeRig(), SlowPolicy(0.025))
    assert res.outcome == "trip" and "loop late, not the rig" in res.reason and "--realtime" in res.reason
    by = cols["late_by"][cols["missed"] == 1]
    assert by.size >= 2 and (by == "loop").mean() > 0.5
    assert cols["event"][-1] == "safe-stop"


def test_slow_rig_is_the_rigs_lateness(tmp_path):
    res, cols = _run(tmp_path, FakeRig(read_delay=0.025), SlowPolicy(0.0))
    assert res.outcome == "trip" and res.reason.split(": ", 2)[1].startswith("rig answers late"), res.reason
    by = cols["late_by"][cols["missed"] == 1]
    assert by.size >= 2 and (by == "rig").mean() > 0.5
    assert np.nanmax(cols["read_ms"]) >= 25.0  # the log shows where the time went


@pytest.mark.parametrize("name", ["write_ms", "late_by"])
def test_new_log_columns_are_appended(name):
    from hw_adapter.log import NAMES

    assert NAMES.index(name) > NAMES.index("event")
