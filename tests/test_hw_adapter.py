"""hw_adapter end to end: real emulator processes, real Modbus TCP/RTU on loopback, the real CLI."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hw_adapter import regmap as rm
from hw_adapter.__main__ import free_port, spawn_emulator
from hw_adapter.log import read_log
from hw_adapter.rigio import open_rig

PY = sys.executable
RATE = 100.0


def run_cli(*args, timeout=60):
    return subprocess.run([PY, "-m", "hw_adapter", "run", "--quiet", *args], capture_output=True, text=True,
                          timeout=timeout)


#: What a stall of the whole machine looks like to the loop (these shared machines sometimes do
#: not schedule a process for 20-60 ms); the supervisor is right to stop, but such a run says
#: nothing about the behaviour a test is after.
STALL = ("rig answers late", "loop late", "No response received", "stale reading")


def run_undisturbed(make_url, *args, attempts=3, before: float | None = None):
    """``run_cli`` again (fresh emulator) while a run was cut short by a machine stall.

    ``make_url()`` starts an emulator and returns its URL (or None for the CLI's own);
    ``before`` (s): only stalls before this time count as disturbances (a fault injected
    later may itself make the rig answer late).  Returns the last CompletedProcess and URL.
    """
    for k in range(attempts):
        url = make_url()
        p = run_cli(*(("--rig", url) if url else ()), *args, *(("--force",) if k else ()))
        stalled = p.returncode != 0 and any(w in p.stderr for w in STALL)
        if stalled and before is not None:
            t = float(p.stderr.split("t=")[1].split(" s")[0]) if "t=" in p.stderr else 0.0
            stalled = t < before
        if not stalled:
            return p, url
    return p, url


@pytest.fixture
def emulator():
    procs = []

    def start(*extra, scenario="paper-10kg-700rpm"):
        p, url = spawn_emulator("rig", scenario, list(extra))
        procs.append(p)
        return p, url

    yield start
    for p in procs:
        p.kill()
        p.wait()


def rig_state(url):
    """(applied current A, status bits) as a fresh client sees them (it never writes)."""
    r = open_rig(url, timeout=0.5)
    r.connect()
    try:
        s = r.read()
        return s.applied, s.status
    finally:
        r.close()


def rig_commanded(url):
    """(commanded current A, control word) held in the rig's holding registers (FC 03)."""
    from pymodbus.client import ModbusTcpClient

    host, port = url.split("//")[1].split(":")
    c = ModbusTcpClient(host, port=int(port), timeout=0.5)
    assert c.connect()
    try:
        rr = c.read_holding_registers(rm.HR_COMMAND, count=rm.HR_WRITE_COUNT, device_id=1)
        assert not rr.isError(), rr
        return rm.regs_f32(*rr.registers[:2]), rr.registers[rm.HR_CONTROL]
    finally:
        c.close()


def one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("hw_adapter: ") and "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize("policy", ["pid", "pretrained"])
def test_policy_through_adapter_tracks_env(tmp_path, policy):
    # "pretrained" resolves to the rig's PPO export; its observation carries state (the error
    # integral), which the loop must build exactly as the env does
    log = tmp_path / f"{policy}.csv"
    p, _ = run_undisturbed(lambda: None, "--policy", policy, "--scenario", "paper-10kg-700rpm", "--duration", "6",
                           "--log", str(log))
    assert p.returncode == 0, p.stderr
    summary = json.loads(log.with_suffix(".json").read_text())
    cmp = summary["sim_vs_rig"]
    assert abs(cmp["dev_speed_pct"]) <= 5.0 and abs(cmp["dev_torque_pct"]) <= 5.0, cmp
    cols = read_log(log)
    assert len(cols["tick"]) == 601 and cols["event"][-1] == "safe-stop" and cols["command"][-1] == 0.0
    assert cols["command"].max() == 8.0  # the policy really drove the brake
    assert log.with_suffix(".png").stat().st_size > 10_000
    assert summary["timing"]["missed_pct"] <= 5.0  # loose here: the CI box is shared


def test_rtu_over_pty_pair(tmp_path):
    bridge = subprocess.Popen([PY, "-m", "hw_adapter.ptybridge"], stdout=subprocess.PIPE, text=True)
    emu = None
    try:
        _, dev_a, dev_b = bridge.stdout.readline().split()
        emu = subprocess.Popen([PY, "-m", "hw_adapter.emulator", "--rtu", dev_a, "--baud", "115200", "--unit", "3",
                                "--scenario", "paper-10kg-700rpm"], stdout=subprocess.PIPE, text=True)
        assert emu.stdout.readline().startswith("READY modbus-rtu://")
        log = tmp_path / "rtu.csv"
        # a stall of the shared machine (the emulator answering late) is rerun, as in the other tests;
        # the emulator starts each run from the scenario's initial state
        p, _ = run_undisturbed(lambda: f"modbus-rtu://{dev_b}?baud=115200&unit=3", "--rate", "50", "--duration",
                               "1.5", "--scenario", "paper-10kg-700rpm", "--no-compare", "--log", str(log))
        assert p.returncode == 0, p.stderr
        cols = read_log(log)
        # every tick is logged (sent, withheld or skipped); what load cannot break: most commands went
        # out over RTU and they braked the wheel
        assert len(cols["tick"]) == 76 and cols["event"][-1] == "safe-stop"
        assert cols["sent"][:-1].mean() > 0.5
        assert cols["speed"][-2] < cols["speed"][0] - 1.0  # braked over RTU
        # a wrong unit id gets no answer: one-line error, not a hang
        p = run_cli("--rig", f"modbus-rtu://{dev_b}?baud=115200&unit=4", "--duration", "1", "--no-compare",
                    "--log", str(tmp_path / "x.csv"))
        assert p.returncode == 2 and "does not answer" in one_line_error(p.stderr)
    finally:
        for q in (emu, bridge):
            if q is not None:
                q.kill()
                q.wait()


FAULT_AT = 0.6  # s after the first enable


@pytest.mark.parametrize("kind,code,words", [
    ("freeze", 3, "stale reading"),
    ("nan", 3, "speed is nan"),
    ("range", 3, "negative speed"),
    ("late", 4, "lost the rig"),
    ("drop", 4, "lost the rig"),
    ("refuse-enable", 3, "refused to enable"),
])
def test_fault_leads_to_safe_state(emulator, tmp_path, kind, code, words):
    log = tmp_path / f"{kind}.csv"
    p, url = run_undisturbed(lambda: emulator("--fault", kind, "--fault-at", str(FAULT_AT), "--late-ms", "60")[1],
                             "--scenario", "paper-10kg-700rpm", "--duration", "4", "--no-compare", "--log", str(log),
                             before=FAULT_AT - 0.05)
    assert p.returncode == code, (p.returncode, p.stderr)
    assert words in one_line_error(p.stderr)
    cols = read_log(log)
    assert cols["event"][-1] == "safe-stop" and cols["command"][-1] == 0.0
    T = 1.0 / RATE
    if kind != "refuse-enable":
        ctl = cols["t"][:-1]
        # ran normally up to the fault, then stopped within two ticks of its onset
        assert ctl[-1] >= FAULT_AT - 0.1 and ctl[-1] <= FAULT_AT + 2 * T + 1e-9, ctl[-1]
    if kind != "drop":
        assert rig_commanded(url) == (0.0, 0)  # the loop's last word: 0 A, disabled
    if kind not in ("drop", "freeze"):  # a frozen DAQ keeps showing its last sample
        applied, status = rig_state(url)
        assert applied == 0.0 and not status & rm.ST_ENABLED, (applied, status)


def test_emulator_watchdog_zeroes_current_when_loop_killed(emulator, tmp_path):
    _, url = emulator()
    loop = subprocess.Popen([PY, "-m", "hw_adapter", "run", "--quiet", "--rig", url, "--duration", "20",
                             "--no-compare", "--log", str(tmp_path / "k.csv")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 15
        while rig_state(url)[0] < 7.0:  # wait for the PID to drive the brake hard
            assert time.monotonic() < t_end and loop.poll() is None
            time.sleep(0.05)
        loop.send_signal(signal.SIGKILL)  # no chance to clean up: only the rig's watchdog helps
        loop.wait()
        time.sleep(0.1 + 0.05)
        applied, status = rig_state(url)
        assert applied == 0.0 and status & rm.ST_WATCHDOG and not status & rm.ST_ENABLED
    finally:
        loop.kill()


def test_sigterm_stops_safely(emulator, tmp_path):
    _, url = emulator()
    log = tmp_path / "term.csv"
    loop = subprocess.Popen([PY, "-m", "hw_adapter", "run", "--quiet", "--rig", url, "--duration", "20",
                             "--no-compare", "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        t_end = time.monotonic() + 15
        while rig_state(url)[0] < 7.0:
            assert time.monotonic() < t_end and loop.poll() is None
            time.sleep(0.05)
        loop.send_signal(signal.SIGTERM)
        _, err = loop.communicate(timeout=10)
    finally:
        loop.kill()
    assert loop.returncode == 143 and "SIGTERM" in one_line_error(err)
    applied, status = rig_state(url)
    # disabled by the loop itself (not by the watchdog)
    assert applied == 0.0 and not status & (rm.ST_ENABLED | rm.ST_WATCHDOG), status
    cols = read_log(log)
    assert cols["event"][-1] == "safe-stop" and cols["sent"][-1] == 1


@pytest.mark.parametrize("url,words", [
    ("http://127.0.0.1:5020", "unknown scheme"),
    ("modbus-tcp://127.0.0.1:notaport", "port must be an integer"),
    ("modbus-tcp://127.0.0.1:5020?speed=3", "unknown parameter"),
    ("modbus-rtu:///dev/ttyUSB0?baud=fast", "baud must be an integer"),
    ("modbus-rtu:///dev/does-not-exist-hw?baud=115200&unit=1", "rig unreachable"),
    ("127.0.0.1:5020", "bad rig URL"),
])
def test_bad_url_one_line(tmp_path, url, words):
    p = run_cli("--rig", url, "--duration", "1", "--log", str(tmp_path / "x.csv"), timeout=20)
    assert p.returncode == 2 and words in one_line_error(p.stderr)


def test_unreachable_rig_one_line(tmp_path):
    port = free_port()
    p = run_cli("--rig", f"modbus-tcp://127.0.0.1:{port}", "--duration", "1", "--log", str(tmp_path / "x.csv"),
                timeout=20)
    assert p.returncode == 2 and f"rig unreachable at 127.0.0.1:{port}" in one_line_error(p.stderr)


def test_realtime_flag_runs_or_says_why(tmp_path):
    """--realtime: SCHED_FIFO for the loop and the spawned emulator, or one line naming why not."""
    log = tmp_path / "rt.csv"
    p, _ = run_undisturbed(lambda: None, "--realtime", "--scenario", "paper-10kg-700rpm", "--duration", "1",
                           "--no-compare", "--log", str(log))
    if os.geteuid() == 0:
        assert p.returncode == 0, p.stderr
        assert read_log(log)["event"][-1] == "safe-stop"
    else:
        assert p.returncode == 2 and "SCHED_FIFO" in one_line_error(p.stderr)
    p = run_cli("--realtime", "200", "--duration", "1", "--no-compare", "--log", str(log), "--force")
    assert p.returncode == 2 and "priority must be in" in one_line_error(p.stderr)
