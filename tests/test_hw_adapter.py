"""hw_adapter end to end: real emulator processes, real Modbus TCP/RTU on loopback, the real CLI."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hw_adapter import regmap as rm
from hw_adapter.__main__ import free_port, spawn_emulator
from hw_adapter.connect import open_rig
from hw_adapter.log import read_log

PY = sys.executable
RATE = 100.0


#: Where the loop and the emulator may run under SCHED_FIFO (root), they do, as the rig docs
#: advise: busy processes of normal priority then cannot stall them (measured: with two busy loops
#: on both cores and the other sessions' jobs, runs without it tripped on late answers in 3 of 3
#: attempts).  The loop drops SCHED_FIFO before its reference run and plot.
RT = ("--realtime",) if os.geteuid() == 0 else ()


def run_cli(*args, timeout=60):
    return subprocess.run([PY, "-m", "hw_adapter", "run", "--quiet", *RT, *args], capture_output=True, text=True,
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
        p, url = spawn_emulator("rig", scenario, [*extra, *RT])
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


# -- register maps ---------------------------------------------------------------------------
PLC_MAP = str(rm.MAPS_DIR / "plc-int16.toml")
OMEGA0 = 127.5  # rad/s, initial speed of the paper tests (the drive's set speed)


def test_pid_on_a_non_default_map_matches_the_default_map(emulator, tmp_path):
    """Other addresses, int16 with scale factors, CDAB words, enable on a coil, no temperature.

    Both emulators run with ideal sensors (no noise, no 1 rpm speed quantization): the plant steps
    in wall-clock time, so noise differs between runs, and the quantization makes the PID's hold a
    limit cycle whose RMS torque moves by ~1 % with the loop's timing (measured: 0.7 % between two
    noise-free default-map runs).  With ideal sensors four runs agreed within 0.04 % (measured).
    """
    plc = rm.load_map(PLC_MAP)
    assert plc["speed"].type == "int16" and plc["command"].order == "CDAB" and plc["enable"].table == "coil"
    assert "temperature" in plc.absent() and plc["speed"].address != rm.IR_SPEED
    rt = ("--realtime",) if os.geteuid() == 0 else ()
    rms = {}
    for name, extra in (("default", ()), ("plc", ("--map", PLC_MAP))):
        log = tmp_path / f"{name}.csv"
        # a fresh emulator for every attempt, as run_undisturbed's retries assume
        p, _ = run_undisturbed(lambda x=extra: emulator("--ideal-sensors", *x, *rt)[1], "--policy", "pid", "--scenario", "paper-10kg-700rpm", "--duration", "12",
                               "--log", str(log), *extra, *rt, attempts=5)
        assert p.returncode == 0, p.stderr
        cmp = json.loads(log.with_suffix(".json").read_text())["sim_vs_rig"]
        rms[name] = (cmp["rms_speed_rig"], cmp["rms_torque_rig"])
        cols = read_log(log)
        assert cols["command"].max() == 8.0 and cols["event"][-1] == "safe-stop"
    assert "no temperature: no over-temperature trip" in p.stdout  # the run said what it cannot check
    assert np.isnan(read_log(tmp_path / "plc.csv")["temperature"][:-1]).all()
    for k, what in enumerate(("speed", "torque")):
        d, q = rms["default"][k], rms["plc"][k]
        assert abs(q - d) <= 0.005 * abs(d), (what, rms)


def probe(*args, timeout=60):
    return subprocess.run([PY, "-m", "hw_adapter", "probe", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("served", [None, PLC_MAP])
def test_probe_reads_every_signal(emulator, served):
    _, url = emulator(*(("--map", served) if served else ()))
    p = probe(url, *(("--map", served) if served else ()))
    assert p.returncode == 0, p.stdout + p.stderr
    m = rm.load_map(served)
    for n in m.signals:
        line = next((ln for ln in p.stdout.splitlines() if ln.split() and ln.split()[0] == n), None)
        assert line is not None, (n, p.stdout)
        if n in rm.READ_SIGNALS:
            assert line.rstrip().endswith("ok") and rm.UNITS[n] in line.split(), line
    assert p.stderr == ""


def test_probe_wrong_unit_or_map_names_the_signal(emulator):
    _, url = emulator()
    p = probe(url + "?unit=4")
    assert p.returncode == 2
    assert "signal 'seq' (input 0" in one_line_error(p.stderr) and "unit id" in p.stderr
    p = probe(url, "--map", PLC_MAP)  # the default rig probed with the PLC's map (its unit id is 2)
    assert p.returncode == 2
    assert "signal 'seq' (holding 100" in one_line_error(p.stderr) and "unit id" in p.stderr
    p = probe(url + "?unit=1", "--map", PLC_MAP)  # the right unit, the wrong layout
    assert p.returncode == 2
    assert "signal 'seq' (holding 100" in one_line_error(p.stderr) and "illegal data address" in p.stderr
    bad = probe(url, "--pulse", "20", "1")
    assert bad.returncode == 2 and "--pulse current must be in 0..8 A" in one_line_error(bad.stderr)


def test_probe_pulse_is_supervised_and_ends_safe(emulator):
    _, url = emulator()
    p = probe(url, "--pulse", "2", "0.3")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "pulse 2 A for 0.3 s" in p.stdout and "safe stop acknowledged" in p.stdout
    applied, status = rig_state(url)
    assert applied == 0.0 and not status & rm.ST_ENABLED
    assert rig_commanded(url) == (0.0, 0)


def test_emulator_serves_a_map_and_refuses_other_addresses(emulator):
    _, url = emulator("--map", PLC_MAP)
    r = open_rig(url, timeout=0.5, regmap=rm.load_map(PLC_MAP))
    r.connect()
    try:
        s = r.read()
        assert abs(s.speed - OMEGA0) < 1.0 and np.isnan(s.temperature)  # int16 in 0.01 rad/s; no temperature
    finally:
        r.close()
    with pytest.raises(Exception, match="does not answer"):
        d = open_rig(url + "?unit=2", timeout=0.5)  # the default map's addresses
        d.connect()


def test_bad_map_is_one_line_before_the_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(rm.DEFAULT_MAP_PATH.read_text().replace("scale = 1e-6", "scale = 0"))
    p = run_cli("--map", str(bad), "--duration", "1", "--log", str(tmp_path / "x.csv"), timeout=30)
    assert p.returncode == 2 and "signal 'rig_time': scale must not be 0" in one_line_error(p.stderr)
    assert not (tmp_path / "x.csv").exists()
    e = subprocess.run([PY, "-m", "hw_adapter.emulator", "--map", str(bad)], capture_output=True, text=True, timeout=30)
    assert e.returncode == 2 and e.stderr.startswith("hw_adapter.emulator: error: map ")


# -- no silent overwrite, ranges before the run ----------------------------------------------------
def test_existing_log_is_refused_unless_forced(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text("precious\n")
    p = run_cli("--duration", "1", "--no-compare", "--log", str(log), timeout=30)
    assert p.returncode == 2 and "exists; pass --force" in one_line_error(p.stderr)
    assert log.read_text() == "precious\n"
    p, _ = run_undisturbed(lambda: None, "--duration", "0.5", "--no-compare", "--log", str(log), "--force")
    assert p.returncode == 0, p.stderr
    assert read_log(log)["event"][-1] == "safe-stop"


def test_default_log_takes_a_fresh_suffix(tmp_path):
    for _ in range(2):
        p = subprocess.run([PY, "-m", "hw_adapter", "run", "--quiet", "--duration", "0.3", "--no-compare",
                            "--scenario", "paper-10kg-700rpm"], capture_output=True, text=True, timeout=60,
                           cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
        assert p.returncode in (0, 3), p.stderr  # a stall-trip still writes its log
    logs = sorted(q.name for q in (tmp_path / "runs/hw").glob("*.csv"))
    assert logs == ["paper-10kg-700rpm-pid-2.csv", "paper-10kg-700rpm-pid.csv"]


@pytest.mark.parametrize("args,words", [
    (("--rate", "1"), "--rate must be in 10..10000 Hz, got 1.0"),
    (("--rate", "nan"), "--rate must be in 10..10000 Hz"),
    (("--rate", "50", "--policy", "pretrained"), "pretrained: a policy trained to act every 0.01 s (100 Hz), asked "
                                                  "to act every 0.02 s (50 Hz)"),
    (("--duration", "-2"), "--duration must be in"),
    (("--timeout", "0"), "--timeout must be in"),
    (("--watchdog", "100"), "--watchdog must be in 0.001..65.535 s"),
    (("--stale-ticks", "0"), "stale_ticks"),
    (("--emulator-fault", "melt"), "--emulator-fault 'melt': expected one of"),
    (("--log", "/dev/null/x.csv"), "log directory /dev/null is not writable"),
    (("--log", "x.txt"), "expected a .csv path"),
])
def test_bad_options_one_line_before_the_run(tmp_path, args, words):
    p = run_cli(*args, *(() if "--log" in args else ("--log", str(tmp_path / "x.csv"))), timeout=30)
    assert p.returncode == 2 and words in one_line_error(p.stderr), p.stderr
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("args,words", [
    (("--port", "99999"), "--port must be in 0..65535, got 99999"),
    (("--unit", "300"), "--unit must be in 0..247"),
])
def test_emulator_bad_options_one_line(args, words):
    p = subprocess.run([PY, "-m", "hw_adapter.emulator", *args], capture_output=True, text=True, timeout=30)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and lines[0] == f"hw_adapter.emulator: error: {words}" \
        or words in lines[0], p.stderr


# -- emulator life cycle ---------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(x) for x in (task / "children").read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG are Linux")
def test_spawned_emulator_dies_with_a_sigkilled_runner(tmp_path):
    runner = subprocess.Popen([PY, "-m", "hw_adapter", "run", "--quiet", "--duration", "30", "--no-compare",
                               "--log", str(tmp_path / "k.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 30
        while not (tmp_path / "k.csv").exists():  # the log opens once the emulator answers
            assert time.monotonic() < t_end and runner.poll() is None, runner.stderr.read()
            time.sleep(0.05)
        emus = _children(runner.pid)
        assert emus, "no emulator child"
        runner.send_signal(signal.SIGKILL)
        runner.wait()
        t_end = time.monotonic() + 5
        while any(_alive(e) for e in emus):
            assert time.monotonic() < t_end, f"emulator {emus} outlived its SIGKILLed parent"
            time.sleep(0.05)
    finally:
        runner.kill()
        runner.wait()


def test_standalone_emulator_starts_every_run_afresh(emulator, tmp_path):
    _, url = emulator(scenario="paper-10kg-700rpm")
    runs = []
    for k in range(2):
        log = tmp_path / f"r{k}.csv"
        p, _ = run_undisturbed(lambda: url, "--scenario", "paper-10kg-700rpm", "--duration", "2", "--no-compare",
                               "--log", str(log))
        assert p.returncode == 0, p.stderr
        runs.append(read_log(log)["speed"])
    # the second run starts where the first did (not where it ended, ~40 rad/s lower) and brakes alike
    assert runs[0][150] < OMEGA0 - 20.0
    assert all(abs(sp[0] - OMEGA0) < 2.0 for sp in runs), [sp[0] for sp in runs]
    assert abs(runs[1][150] - runs[0][150]) < 3.0, (runs[0][150], runs[1][150])


def test_emulator_reset_register(tmp_path):
    d = rm.DEFAULT_MAP_PATH.read_text() + '\n[signals.reset]\ntable = "coil"\naddress = 0\ntype = "bool"\n'
    mp = tmp_path / "reset.toml"
    mp.write_text(d)
    p, url = spawn_emulator("rig", "paper-10kg-700rpm", ["--map", str(mp)])
    try:
        m = rm.load_map(mp)
        r = open_rig(url, timeout=0.5, regmap=m)
        r.connect()
        r.write(8.0, True)
        t_end = time.monotonic() + 10
        while r.read().speed > OMEGA0 - 20.0:
            r.write(8.0, True)
            assert time.monotonic() < t_end
            time.sleep(0.01)
        r.write(0.0, False)
        r._client.write_coil(0, True, device_id=1)
        time.sleep(0.05)
        assert abs(r.read().speed - OMEGA0) < 2.0
        r.close()
    finally:
        p.kill()
        p.wait()


def test_late_rig_is_blamed_on_the_rig(emulator, tmp_path):
    # answers 30 ms late (twice per tick, each under the 50 ms timeout): every tick misses its 10 ms
    # deadline by far more than a loaded machine delays the loop's wake-up (a stall that does is rerun)
    log = tmp_path / "late.csv"
    rt = ("--realtime",) if os.geteuid() == 0 else ()
    for _ in range(3):
        _, url = emulator("--fault", "late", "--fault-at", "0.3", "--late-ms", "30")
        p = run_cli("--rig", url, "--scenario", "paper-10kg-700rpm", "--duration", "3", "--no-compare",
                    "--log", str(log), "--force", *rt)
        if "loop late" not in p.stderr:
            break
    assert p.returncode == 3 and "rig answers late" in one_line_error(p.stderr), p.stderr
    cols = read_log(log)
    by = cols["late_by"][cols["missed"] == 1]
    assert (by == "rig").sum() >= 3, by


def test_emulator_clears_its_watchdog_latch_on_a_quick_disable_enable(emulator):
    # the loop writes disable and enable back to back (well within one 2 ms plant step)
    _, url = emulator("--watchdog", "0.05")
    r = open_rig(url, timeout=0.5)
    r.connect()
    try:
        r.write(1.0, True)
        time.sleep(0.2)  # no writes: the watchdog expires and latches
        assert r.read().status & rm.ST_WATCHDOG
        r.write(0.0, False)
        r.write(0.0, True)
        t_end = time.monotonic() + 2.0
        while not r.read().status & rm.ST_ENABLED:
            r.write(0.0, True)
            assert time.monotonic() < t_end, "latch not cleared"
            time.sleep(0.005)
    finally:
        r.safe_stop()
        r.close()
