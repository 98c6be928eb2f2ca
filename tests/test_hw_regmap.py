"""Register maps: the shipped files, the codec, request grouping and validation (pure logic)."""
from __future__ import annotations

import copy
import struct
import sys
from pathlib import Path

import pytest

from hw_adapter import regmap as rm

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PLC = rm.MAPS_DIR / "plc-int16.toml"
TWO_READS = ROOT / "configs/regmaps/two-reads.toml"


def test_default_map_is_the_documented_layout():
    m = rm.default_map()
    where = {n: (s.table, s.address, s.type, s.bit) for n, s in m.signals.items()}
    assert where == {
        "seq": ("input", rm.IR_SEQ, "uint16", None), "rig_time": ("input", rm.IR_TIME, "uint32", None),
        "speed": ("input", rm.IR_SPEED, "float32", None), "force": ("input", rm.IR_FORCE, "float32", None),
        "current": ("input", rm.IR_CURRENT, "float32", None), "temperature": ("input", rm.IR_TEMP, "float32", None),
        "applied": ("input", rm.IR_APPLIED, "float32", None),
        "enabled": ("input", rm.IR_STATUS, "uint16", 0), "watchdog_tripped": ("input", rm.IR_STATUS, "uint16", 1),
        "enable_refused": ("input", rm.IR_STATUS, "uint16", 2), "sensor_fault": ("input", rm.IR_STATUS, "uint16", 3),
        "watchdog_echo": ("input", rm.IR_WDT_ECHO, "uint16", None),
        "command": ("holding", rm.HR_COMMAND, "float32", None), "enable": ("holding", rm.HR_CONTROL, "uint16", 0),
        "heartbeat": ("holding", rm.HR_HEARTBEAT, "uint16", None), "watchdog": ("holding", rm.HR_WDT, "uint16", None),
    }
    # one read of the 15 input registers, one write of holding 0..3, per tick
    assert [(q.table, q.address, q.count) for q in m.reads] == [("input", 0, rm.IR_COUNT)]
    assert [(q.table, q.address, q.count) for q in m.writes] == [("holding", 0, rm.HR_WRITE_COUNT)]
    assert m.limitations() == []


def test_default_codec_is_big_endian_abcd():
    smp = rm.Sample(65535, 4_000_000_123, 127.5, -3.25, 7.999, 41.5, 8.0, rm.ST_ENABLED | rm.ST_WATCHDOG, 100)
    regs = rm.encode_inputs(smp)
    ref = struct.unpack(">15H", struct.pack(">HIfffffHH", 65535, 4_000_000_123, 127.5, -3.25, 7.999, 41.5,
                                            8.0, smp.status, 100))
    assert regs == list(ref)
    back = rm.decode_inputs(regs)
    assert back.seq == 65535 and back.time_us == 4_000_000_123 and back.status == smp.status
    assert back.speed == 127.5 and back.watchdog_ms == 100
    with pytest.raises(ValueError, match="malformed"):
        rm.decode_inputs(regs[:-1])


@pytest.mark.parametrize("order,typ,value,words", [
    ("ABCD", "float32", 1.5, [0x3FC0, 0x0000]),
    ("CDAB", "float32", 1.5, [0x0000, 0x3FC0]),
    ("BADC", "float32", 1.5, [0xC03F, 0x0000]),
    ("DCBA", "float32", 1.5, [0x0000, 0xC03F]),
    ("CDAB", "int32", 0x12345678, [0x5678, 0x1234]),
    ("CDAB", "uint32", 0xDEADBEEF, [0xBEEF, 0xDEAD]),
    ("ABCD", "float64", 1.0, [0x3FF0, 0, 0, 0]),
    ("CDAB", "float64", 1.0, [0, 0, 0, 0x3FF0]),
])
def test_word_and_byte_orders(order, typ, value, words):
    s = rm.Signal("speed", "input", 0, typ, order)
    assert s.encode(value) == words
    assert s.decode(words) == value


def test_integer_scale_and_range():
    s = rm.Signal("speed", "holding", 0, "int16", scale=0.01)
    assert s.encode(127.53) == [12753] and s.decode([12753]) == pytest.approx(127.53)
    assert s.decode(s.encode(-0.5)) == pytest.approx(-0.5)  # two's complement
    with pytest.raises(ValueError, match="does not fit int16"):
        s.encode(400.0)
    off = rm.Signal("temperature", "input", 0, "uint16", scale=0.1, offset=-40.0)
    assert off.decode(off.encode(21.3)) == pytest.approx(21.3)


def test_plc_example_map():
    m = rm.load_map(PLC)
    assert m.unit == 2 and "temperature" in m.absent()
    assert m["enable"].table == "coil" and m["speed"].type == "int16" and m["command"].order == "CDAB"
    # one read (the gap at 105 is within max_read_gap) and one register write per tick; the coil on change
    assert [(q.table, q.address, q.count) for q in m.reads] == [("holding", 100, 10)]
    assert [(q.table, q.address, q.count) for q in m.writes] == [("holding", 200, 2)]
    assert any("over-temperature" in line for line in m.limitations())
    m.check_command_range(8.0)


def test_two_reads_map_needs_two_reads():
    m = rm.load_map(TWO_READS)
    assert len(m.reads) == 2 and len(m.writes) == 1


def _default_dict() -> dict:
    return tomllib.loads(rm.DEFAULT_MAP_PATH.read_text())


def _edit(fn):
    d = copy.deepcopy(_default_dict())
    fn(d)
    return d


@pytest.mark.parametrize("edit,words", [
    (lambda d: d["signals"]["force"].update(address=4), "signal 'force' (input 4..5) overlaps signal 'speed'"),
    (lambda d: d["signals"]["speed"].update(address=65535), "signal 'speed': address 65535 out of range"),
    (lambda d: d["signals"]["speed"].update(address=-1), "signal 'speed': address -1 out of range"),
    (lambda d: d["signals"]["speed"].update(table="coil"), "signal 'speed': type float32 does not fit the coil table"),
    (lambda d: d["signals"]["current"].update(type="bool"), "signal 'current': type bool does not fit the input table"),
    (lambda d: d["signals"]["force"].update(scale=0), "signal 'force': scale must not be 0"),
    (lambda d: d["signals"].pop("speed"), "signal 'speed' is required"),
    (lambda d: d["signals"].pop("enable"), "signal 'enable' is required"),
    (lambda d: d["signals"].pop("command"), "signal 'command' is required"),
    (lambda d: d["signals"].pop("watchdog"), "no 'watchdog' signal and no [rig] watchdog_s"),
    (lambda d: d["signals"]["command"].update(table="input"), "signal 'command': the controller writes it"),
    (lambda d: d["signals"]["enabled"].pop("bit"), "signal 'enabled' is a flag"),
    (lambda d: d["signals"]["speed"].update(bit=3), "signal 'speed': bit applies only to a 16-bit"),
    (lambda d: d["signals"]["speed"].update(type="float16"), "signal 'speed': type must be one of"),
    (lambda d: d["signals"]["speed"].update(order="BACD"), "signal 'speed': order must be one of"),
    (lambda d: d["signals"]["speed"].update(adress=3), "signal 'speed': unknown key 'adress' (did you mean 'address'?)"),
    (lambda d: d["signals"].update(sped=d["signals"].pop("speed")), "unknown signal 'sped' (did you mean 'speed'?)"),
    (lambda d: d.update(unit=300), "unit must be an integer device id in 0..247"),
])
def test_invalid_maps_name_the_signal(edit, words):
    with pytest.raises(rm.MapError) as e:
        rm.parse_map(_edit(edit), "x.toml")
    msg = str(e.value)
    assert words in msg and msg.startswith("map x.toml: ") and "\n" not in msg, msg


def test_bits_of_one_register_may_share_it_but_not_a_bit():
    rm.parse_map(_default_dict(), "ok.toml")  # four status bits in register 13
    with pytest.raises(rm.MapError, match="'watchdog_tripped' .* overlaps signal 'enabled'"):
        rm.parse_map(_edit(lambda d: d["signals"]["watchdog_tripped"].update(bit=0)), "x.toml")


def test_no_watchdog_register_needs_the_rigs_own():
    d = _edit(lambda d: d["signals"].pop("watchdog"))
    d["rig"] = {"watchdog_s": 0.2}
    m = rm.parse_map(d, "x.toml")
    assert m.rig_watchdog == 0.2 and any("watchdog_s" in line for line in m.limitations())


def test_command_range_must_cover_i_max():
    d = _edit(lambda d: d["signals"]["command"].update(type="int16", scale=0.001))
    rm.parse_map(d, "x.toml").check_command_range(8.0)  # 8000 counts
    d = _edit(lambda d: d["signals"]["command"].update(type="int16", scale=0.0001))
    with pytest.raises(rm.MapError, match="signal 'command'.*does not fit int16"):
        rm.parse_map(d, "x.toml").check_command_range(8.0)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(rm.MapError, match="cannot read"):
        rm.load_map(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[signals.speed\n")
    with pytest.raises(rm.MapError, match="not valid TOML"):
        rm.load_map(bad)


def test_read_grouping_respects_gaps_and_request_limits():
    d = _default_dict()
    d["signals"]["temperature"]["address"] = 40  # far from the rest: its own read
    m = rm.parse_map(d, "x.toml")
    assert [(q.address, q.count) for q in m.reads] == [(0, 9), (11, 4), (40, 2)]
    d["requests"] = {"max_read_gap": 30}
    m = rm.parse_map(d, "x.toml")
    assert [(q.address, q.count) for q in m.reads] == [(0, 42)]
