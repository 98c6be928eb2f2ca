"""evaluate.py: the JSON schema and every CLI error path (single scenarios to keep it quick)."""
from __future__ import annotations

import json

import numpy as np
import pytest

import evaluate
from mrb_gym import metrics

ONE = "paper-10kg-700rpm"


def _run(argv, capsys):
    code = evaluate.main(argv)
    return code, capsys.readouterr()


def test_json_schema_and_tables(tmp_path, capsys):
    out = tmp_path / "r.json"
    code, cap = _run(["--suite", ONE, "--policy", "pid", "--policy", "pid-tuned", "--json", str(out),
                      "--plots", str(tmp_path / "plots")], capsys)
    assert code == 0
    assert "Tables 2 and 3" in cap.out and "Time-optimal reference" in cap.out
    d = json.loads(out.read_text())
    assert d["preset"] == "paper" and d["suite"] == ONE
    assert [(r["policy"], r["scenario"]) for r in d["results"]] == [("pid", ONE), ("pid-tuned", ONE)]
    for r in d["results"]:
        assert set(r) == {"policy", "scenario", "metrics", "stalled"} and r["stalled"] is False
        assert set(r["metrics"]) == set(metrics.METRICS)
        assert all(v is None or isinstance(v, float) for v in r["metrics"].values())
        assert abs(r["metrics"]["dev_rms_speed"]) < 5.0
    assert set(d["units"]) == set(metrics.METRICS) and d["units"]["t_settle"] == "s"
    assert [s["policy"] for s in d["summary"]] == ["pid", "pid-tuned"]
    # the dip below the target beside the share, as a fraction of the target
    from mrb_gym.scenarios import PAPER_TESTS

    for s, r in zip(d["summary"], d["results"]):
        assert s["worst_dip"] == pytest.approx(r["metrics"]["excursion_below"] / PAPER_TESTS[ONE].final_target)
        assert s["dips_over_1pct"] == int(s["worst_dip"] > 0.01)
    assert "worst dip" in cap.out
    assert d["bounds"][0]["scenario"] == ONE and d["bounds"][0]["t_reach"] > 0
    assert (tmp_path / "plots" / f"{ONE}.png").stat().st_size > 10_000


def test_scenario_file_and_random_suite(tmp_path, capsys):
    f = tmp_path / "sc.json"
    f.write_text(json.dumps([{"name": "mine", "omega0": 100.0, "target": 60.0, "load_mass": 12.0,
                              "duration": 6.0}]))
    out = tmp_path / "r.json"
    code, cap = _run(["--suite", str(f), "--policy", "pid-tuned", "--json", str(out), "--no-plots"], capsys)
    d = json.loads(out.read_text())
    assert code == 0 and d["results"][0]["scenario"] == "mine"
    assert d["results"][0]["metrics"]["paper_rms_speed"] is None  # not one of the paper's tests
    code, cap = _run(["--suite", "random", "--seed", "4", "--episodes", "2", "--policy", "pid", "--no-plots",
                      "--no-bound", "--json", str(out)], capsys)
    d = json.loads(out.read_text())
    assert [r["scenario"] for r in d["results"]] == ["random-4-000", "random-4-001"]


def test_analysis_prints_margins(capsys):
    code, cap = _run(["--analysis"], capsys)
    assert code == 0 and "PM" in cap.out and "GM" in cap.out and "paper-15kg-300rpm" in cap.out


def test_pretrained_discovery_is_guarded(monkeypatch):
    monkeypatch.setattr(evaluate, "ROOT", evaluate.Path("/nonexistent"))
    assert evaluate.default_policies() == ["pid", "pid-tuned"]


@pytest.mark.parametrize("content, msg", [
    ("{not json", "not valid JSON"),
    (json.dumps([{"name": "x", "omega0": 100.0}]), "exactly one of 'target'"),
    (json.dumps([{"name": "x", "omega0": 100.0, "target": 50.0, "speed": 3}]), "unknown key"),
])
def test_malformed_scenario_file(tmp_path, content, msg, capsys):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(SystemExit) as ex:
        evaluate.main(["--suite", str(f), "--no-plots"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and "malformed scenario file" in err and msg in err and err.count("\n") == 1


def test_unreadable_model_file(tmp_path, capsys):
    f = tmp_path / "broken.npz"
    f.write_bytes(np.random.default_rng(0).bytes(64))
    with pytest.raises(SystemExit) as ex:
        evaluate.main(["--policy", str(f), "--suite", ONE, "--no-plots", "--no-bound"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and "unreadable policy file" in err and str(f) in err


def test_bad_parameter_file(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"inertia": -1.0}))
    with pytest.raises(SystemExit) as ex:
        evaluate.main(["--preset", str(f), "--suite", ONE, "--no-plots"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and "inertia" in err


def test_subprocess_exit_status(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, str(evaluate.ROOT / "evaluate.py"), "--policy", "bogus"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().startswith("evaluate.py: error: unknown policy")
