"""Every bad input of issue 14 gives one line ``<tool>: error: ...`` and exit 2, before any work,
writing nothing (the table of docs/errors.md).  The CLIs run in-process through ``main(argv)``."""
from __future__ import annotations

import json
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import evaluate
import train
from mrb_gym.envs import MRBrakeEnv, MRBrakeVectorEnv
from mrb_gym.envs.core import BatchSim, Randomization
from mrb_gym.scenarios import MAX_DURATION, Scenario


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` with its size and mtime (ns): what "nothing written" compares."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*"))}


def _one_line_exit_2(main, argv, capsys, tool: str) -> str:
    with pytest.raises(SystemExit) as ex:
        main(argv)
    err = capsys.readouterr().err
    assert ex.value.code == 2, err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert err.startswith(f"{tool}: error: ") and "Traceback" not in err, err
    return err


# -- train.py -------------------------------------------------------------------
ROAD_CONFIG = train.DEFAULT_CONFIG.with_name("ppo_road.toml")
ROOT = Path(train.__file__).resolve().parent  # the checkout ({root} in the table)


def _config(tmp: Path, name: str, *edits: str, base: Path = train.DEFAULT_CONFIG) -> str:
    """``base`` with each (regex, replacement) pair of ``edits`` applied once, written to ``tmp/name``."""
    text = base.read_text()
    for pattern, repl in zip(edits[::2], edits[1::2]):
        text, n = re.subn(pattern, repl, text, count=1, flags=re.MULTILINE)
        assert n == 1, pattern
    f = tmp / name
    f.write_text(text)
    return str(f)


#: the bad-input table: one row per bad input, by CLI
BAD_INPUTS = tomllib.loads((Path(__file__).with_name("bad_inputs.toml")).read_text())


def _argv(row: dict, d: Path) -> list[str]:
    """A table row's argv in the scratch directory ``d`` (its config or scenario file written there)."""
    argv = [x.replace("{tmp}", str(d)).replace("{root}", str(ROOT)) for x in row.get("argv", [])]
    if "config" in row:
        argv = ["--config", _config(d, "edited.toml", *row["config"]), *argv]
    if "road_config" in row:  # the road training config (configs/ppo_road.toml), edited or as shipped
        edit = row["road_config"] or ["^task", "task"]
        argv = ["--config", _config(d, "road.toml", *edit, base=ROAD_CONFIG), *argv]
    if "scenario" in row or "drop" in row:
        argv = ["--suite", _scenario_file(d, **row.get("scenario", {}), **dict.fromkeys(row.get("drop", ()))), *argv]
    return argv


def _rows(tool: str):
    rows = BAD_INPUTS[tool]
    return pytest.mark.parametrize("row", rows, ids=[r["id"] for r in rows])


@_rows("train")
def test_train_probe(tmp_path, capsys, row, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a relative --out (the default "runs") lands in the tmp dir
    (tmp_path / "afile").write_text("not a directory")
    done = tmp_path / "runs" / "done"
    done.mkdir(parents=True)
    (done / "best_model.zip").write_bytes(b"an earlier run")
    argv = _argv(row, tmp_path)
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "runs")]
    before = _tree(tmp_path)
    err = _one_line_exit_2(train.main, argv, capsys, "train.py")
    assert row["msg"] in err
    assert _tree(tmp_path) == before  # nothing written, nothing overwritten


def test_force_replaces_a_run_directory_without_leaving_its_files(tmp_path):
    args = train.parse_args(["--out", str(tmp_path), "--run-name", "r", "--force"])
    run = tmp_path / "r"
    (run / "tb" / "ppo_1").mkdir(parents=True)
    (run / "best_model.zip").write_bytes(b"stale")
    (run / "evaluations.json").write_text("[]")
    train.check(args)  # --force: an existing run directory is accepted ...
    assert (run / "best_model.zip").exists()  # ... and left alone until training starts
    from mrb_gym.validation import fresh_dir, prepare_dir

    prepare_dir(fresh_dir(run, "run directory", force=True))  # what train() does first
    assert run.is_dir() and not any(run.iterdir())


# -- evaluate.py ----------------------------------------------------------------
def _scenario_file(d: Path, **fields) -> str:
    sc = {"name": "mine", "omega0": 100.0, "target": 60.0, "load_mass": 12.0, "duration": 6.0}
    sc.update(fields)
    for k in [k for k, v in sc.items() if v is None]:
        del sc[k]
    f = d / "sc.json"
    f.write_text(json.dumps([sc]))
    return str(f)


@_rows("evaluate")
def test_evaluate_probe(tmp_path, capsys, row, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default --plots dir would land here
    (tmp_path / "afile").write_text("not a directory")
    argv = _argv(row, tmp_path)
    before = _tree(tmp_path)
    err = _one_line_exit_2(evaluate.main, argv + ["--no-bound"], capsys, "evaluate.py")
    assert row["msg"].format(max_duration=f"{MAX_DURATION:g}") in err
    assert _tree(tmp_path) == before


def test_same_stem_policies_get_distinct_labels(tmp_path, capsys):
    """Two runs' ``ppo_mrbrake.npz`` are two rows, labelled ``<run>/ppo_mrbrake``, in the tables
    and the JSON; the same file given twice is one."""
    from agents.exported import PRETRAINED

    for run, f in (("run_a", PRETRAINED["paper"]), ("run_b", PRETRAINED["rig"])):
        (tmp_path / run).mkdir()
        (tmp_path / run / "ppo_mrbrake.npz").write_bytes(f.read_bytes())
    a, b = (str(tmp_path / r / "ppo_mrbrake.npz") for r in ("run_a", "run_b"))
    out = tmp_path / "new" / "dir" / "r.json"  # a missing directory is created
    assert evaluate.main(["--suite", "paper-10kg-700rpm", "--policy", a, "--policy", b, "--policy", a,
                          "--policy", "pid", "--no-plots", "--no-bound", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert [r["policy"] for r in d["results"]] == ["run_a/ppo_mrbrake", "run_b/ppo_mrbrake", "pid"]
    table = capsys.readouterr().out
    assert "run_a/ppo_mrbrake" in table and "run_b/ppo_mrbrake" in table
    assert evaluate.distinct_labels(["x/a/p.npz", "y/a/p.npz"], ["p", "p"]) == ["x/a/p", "y/a/p"]


# -- the library: env keyword arguments, actions, scenarios ------------------------
@pytest.mark.parametrize("kwargs, msg", [
    ({"randomize": "yes"}, "randomize must be True, False, a Randomization or a dict of its fields, got 'yes'"),
    ({"randomize": 1}, "randomize must be"),
    ({"noise": "off"}, "noise must be True, False or None"),
    ({"reward": 5.0}, "reward must be a RewardConfig"),
    ({"reward": {"iae_scal": 2.0}}, "reward: unknown key 'iae_scal'; did you mean 'iae_scale'?"),
    ({"randomize": {"viscosty": 0.2}}, "randomize: unknown key 'viscosty'; did you mean 'viscosity'?"),
    ({"dt": 0.0}, "dt must be a control period in (0, 0.1] s"),
    ({"substeps": 0}, "substeps must be an int >= 1"),
    ({"scenario": "nope"}, "unknown scenario 'nope'"),
    ({"preset": "nope"}, "unknown preset 'nope'"),
])
def test_env_keyword_arguments_are_checked(kwargs, msg):
    for make in (MRBrakeEnv, lambda **kw: MRBrakeVectorEnv(2, **kw)):
        with pytest.raises(ValueError) as e:
            make(**kwargs)
        assert msg in str(e.value) and "\n" not in str(e.value)


def test_randomization_fields_are_checked():
    with pytest.raises(ValueError, match="Randomization.viscosity"):
        Randomization(viscosity=1.5)
    BatchSim(1, randomize=Randomization(viscosity=0.1), scalar=True)  # a Randomization is accepted


@pytest.mark.parametrize("action", ["3", np.array(["3"]), b"3", [None], {"a": 1}])
def test_non_numeric_action_is_refused(action):
    env = MRBrakeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be numeric"):
        env.step(action)
    venv = MRBrakeVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action must be numeric"):
        venv.step(np.array([[action], [action]], dtype=object) if not isinstance(action, dict) else action)


def test_numeric_actions_still_work():
    env = MRBrakeEnv()
    env.reset(seed=0)
    for a in (np.array([3.0], np.float32), [3], 3, np.array([3], np.int64), np.float64(3.0)):
        env.step(a)


def test_scenario_in_code_is_checked_like_a_file():
    with pytest.raises(ValueError, match="duration must be in"):
        Scenario("long", 100.0, (0.0,), (50.0,), 10.0, 1e9)
    with pytest.raises(ValueError, match="below omega0"):
        Scenario("up", 100.0, (0.0,), (100.0,))
    with pytest.raises(ValueError, match="unknown override 'bogus'"):
        Scenario("o", 100.0, (0.0,), (50.0,), overrides=(("bogus", 1.0),))
    with pytest.raises(ValueError, match="plain name"):
        Scenario("a/b", 100.0, (0.0,), (50.0,))
    assert Scenario("ok", 100.0, (0.0,), (50.0,), overrides=(("viscosity", 0.2),)).overrides == (("viscosity", 0.2),)


def test_probe_table_runs_as_root_too():
    """The read-only probes use /proc, which refuses files even to root (CI runs as root)."""
    assert Path("/proc").is_dir() and not os.access("/proc/self", os.W_OK) or os.geteuid() == 0
