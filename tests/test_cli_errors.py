"""Every bad input of issue 14 gives one line ``<tool>: error: ...`` and exit 2, before any work,
writing nothing (the table of docs/errors.md).  The CLIs run in-process through ``main(argv)``."""
from __future__ import annotations

import json
import os
import re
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
def _config(tmp: Path, name: str, pattern: str, repl: str) -> str:
    text, n = re.subn(pattern, repl, train.DEFAULT_CONFIG.read_text(), count=1, flags=re.MULTILINE)
    assert n == 1, pattern
    f = tmp / name
    f.write_text(text)
    return str(f)


TRAIN_PROBES = [
    # (id, argv built from the tmp dir, text the message must hold)
    ("n-envs 0", lambda d: ["--n-envs", "0"], "--n-envs (env.n_envs) must be an integer in [1, 4096], got 0"),
    ("n-envs -3", lambda d: ["--n-envs", "-3"], "in [1, 4096]"),
    ("n-envs abc", lambda d: ["--n-envs", "abc"], "invalid int value: 'abc'"),
    ("n-envs odd for 2 presets", lambda d: ["--n-envs", "3", "--preset", "paper,rig"], "multiple of the 2 presets"),
    ("total-timesteps 0", lambda d: ["--total-timesteps", "0"], "--total-timesteps (train.total_timesteps) must be "
                                                                 "an integer >= 1, got 0"),
    ("total-timesteps -5", lambda d: ["--total-timesteps", "-5"], "must be an integer >= 1, got -5"),
    ("eval-freq -1", lambda d: ["--eval-freq", "-1"], "--eval-freq (train.eval_freq) must be an integer >= 0"),
    ("checkpoint-freq -1", lambda d: ["--checkpoint-freq", "-1"], "train.checkpoint_freq"),
    ("seed -1", lambda d: ["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    ("run-name escapes", lambda d: ["--run-name", "../../escape"], "--run-name '../../escape' must stay inside"),
    ("run-name absolute", lambda d: ["--run-name", str(d / "elsewhere")], "must stay inside"),
    ("out read-only fs", lambda d: ["--out", "/proc/mrb-gym-runs"], "cannot write run directory"),
    ("out under a file", lambda d: ["--out", str(d / "afile" / "runs")], "is not a directory"),
    ("existing run dir", lambda d: ["--run-name", "done"], "exists and is not empty; pass --force"),
    ("preset unknown", lambda d: ["--preset", "nope"], "unknown preset 'nope'"),
    ("preset file missing", lambda d: ["--preset", "no-such-rig.json"], "parameter file not found"),
    ("config missing", lambda d: ["--config", "no-such.toml"], "config file not found"),
    ("config not TOML", lambda d: ["--config", _config(d, "bad.toml", r"^\[env\]", "[env")], "not valid TOML"),
    ("config misspelt key", lambda d: ["--config", _config(d, "k.toml", r"^n_envs =", "n_env =")],
     "unknown key 'n_env'; did you mean 'n_envs'?"),
    ("config misspelt ppo key", lambda d: ["--config", _config(d, "p.toml", r"^clip_range =", "clip_rang =")],
     "unknown key 'clip_rang'; did you mean 'clip_range'?"),
    ("config misspelt section", lambda d: ["--config", _config(d, "s.toml", r"^\[normalize\]", "[normalise]")],
     "unknown [normalise]; did you mean 'normalize'?"),
    ("config wrong type", lambda d: ["--config", _config(d, "t.toml", r"^total_timesteps = \S+", 'total_timesteps = "lots"')],
     "train.total_timesteps must be an integer, got 'lots'"),
    ("config float count", lambda d: ["--config", _config(d, "f.toml", r"^n_steps = \S+", "n_steps = 256.0")],
     "ppo.n_steps must be an integer, got 256.0"),
    ("config randomize yes", lambda d: ["--config", _config(d, "r.toml", r"^randomize = \S+", 'randomize = "yes"')],
     "env.randomize must be true, false or a table"),
    ("config missing key", lambda d: ["--config", _config(d, "m.toml", r"^n_envs = .*$", "")],
     "missing key 'n_envs'"),
    ("config bad schedule", lambda d: ["--config", _config(d, "l.toml", r"^learning_rate = \S+", 'learning_rate = "fast"')],
     "a schedule must be a number or 'lin_<number>', got 'fast'"),
    ("config negative rate", lambda d: ["--config", _config(d, "n.toml", r"^learning_rate = \S+", "learning_rate = -1e-3")],
     "ppo.learning_rate must be a number > 0"),
    ("config reward kind", lambda d: ["--config", _config(d, "rk.toml", r'^kind = "iae"', 'kind = "dense"')],
     "RewardConfig.kind must be one of"),
    ("warm-start unknown", lambda d: ["--warm-start", "dagger"], "warm start must be one of"),
    ("warm-start two actuators", lambda d: ["--warm-start", "lead-pi", "--preset", "paper,rig", "--n-envs", "4"],
     "different actuators"),
    ("config bad activation", lambda d: ["--config", _config(d, "a.toml", r'^activation = "tanh"', 'activation = "gelu"')],
     "policy.activation must be 'tanh' or 'relu'"),
    ("config teacher param", lambda d: ["--config", _config(d, "tp.toml", r"^\[bc.teacher_params\]", "[bc.teacher_params]\nkpp = 1.0")],
     "unknown key 'kpp'; did you mean 'kp'?"),
    ("unknown flag", lambda d: ["--n-env", "4", "--bogus"], "unrecognized arguments"),
]


@pytest.mark.parametrize("argv_of, msg", [p[1:] for p in TRAIN_PROBES], ids=[p[0] for p in TRAIN_PROBES])
def test_train_probe(tmp_path, capsys, argv_of, msg, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a relative --out (the default "runs") lands in the tmp dir
    (tmp_path / "afile").write_text("not a directory")
    done = tmp_path / "runs" / "done"
    done.mkdir(parents=True)
    (done / "best_model.zip").write_bytes(b"an earlier run")
    argv = argv_of(tmp_path)
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "runs")]
    before = _tree(tmp_path)
    err = _one_line_exit_2(train.main, argv, capsys, "train.py")
    assert msg in err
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


EVAL_PROBES = [
    ("seed -1", lambda d: ["--suite", "random", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    ("seed abc", lambda d: ["--seed", "abc"], "invalid int value: 'abc'"),
    ("episodes 0", lambda d: ["--suite", "random", "--episodes", "0"], "--episodes must be an integer in [1, 10000]"),
    ("episodes 1e6", lambda d: ["--suite", "random", "--episodes", "1000000"], "in [1, 10000], got 1000000"),
    ("duration 1e9", lambda d: ["--suite", _scenario_file(d, duration=1e9)],
     f"duration must be in (0, {MAX_DURATION:g}] s, got 1e+09 s"),
    ("override bogus", lambda d: ["--suite", _scenario_file(d, overrides={"bogus": 1})], "unknown override 'bogus'"),
    ("override misspelt", lambda d: ["--suite", _scenario_file(d, overrides={"inertai": 0.4})],
     "unknown override 'inertai'; did you mean 'inertia'?"),
    ("override inertia -1", lambda d: ["--suite", _scenario_file(d, overrides={"inertia": -1})],
     "override parameter inertia must be > 0"),
    ("override string", lambda d: ["--suite", _scenario_file(d, overrides={"inertia": "big"})],
     "override 'inertia' must be a finite number"),
    ("override load_mass", lambda d: ["--suite", _scenario_file(d, overrides={"load_mass": 3})],
     "override 'load_mass' is not allowed"),
    ("name with ../", lambda d: ["--suite", _scenario_file(d, name="../../escape")], "must be a plain name"),
    ("target above omega0", lambda d: ["--suite", _scenario_file(d, target=120.0)],
     "targets must be below omega0 = 100 rad/s"),
    ("profile above omega0", lambda d: ["--suite", _scenario_file(d, target=None, profile=[[0, 50], [3, 100]])],
     "targets must be below omega0"),
    ("switch after the end", lambda d: ["--suite", _scenario_file(d, target=None, profile=[[0, 50], [7, 30]])],
     "is not before the end"),
    ("missing load_mass", lambda d: ["--suite", _scenario_file(d, load_mass=None)], "missing key 'load_mass'"),
    ("missing duration", lambda d: ["--suite", _scenario_file(d, duration=None)], "missing key 'duration'"),
    ("misspelt field", lambda d: ["--suite", _scenario_file(d, duraton=5.0)], "did you mean 'duration'?"),
    ("string omega0", lambda d: ["--suite", _scenario_file(d, omega0="100")], "'omega0' must be a number"),
    ("json under a file", lambda d: ["--suite", "paper-10kg-700rpm", "--json", str(d / "afile" / "r.json")],
     "cannot write --json"),
    ("json is a directory", lambda d: ["--suite", "paper-10kg-700rpm", "--json", str(d)], "it is a directory"),
    ("json read-only fs", lambda d: ["--suite", "paper-10kg-700rpm", "--json", "/proc/mrb/r.json"], "cannot write --json"),
    ("plots under a file", lambda d: ["--suite", "paper-10kg-700rpm", "--plots", str(d / "afile" / "p")],
     "cannot write --plots"),
    ("policy unknown", lambda d: ["--policy", "bogus"], "unknown policy 'bogus'"),
    ("policy file missing", lambda d: ["--policy", str(d / "missing.npz")], "unreadable policy file"),
    ("preset unknown", lambda d: ["--preset", "nope"], "bad --preset"),
    ("suite unknown", lambda d: ["--suite", "nope"], "unknown suite"),
    ("unknown flag", lambda d: ["--polcy", "pid"], "unrecognized arguments"),
]


@pytest.mark.parametrize("argv_of, msg", [p[1:] for p in EVAL_PROBES], ids=[p[0] for p in EVAL_PROBES])
def test_evaluate_probe(tmp_path, capsys, argv_of, msg, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default --plots dir would land here
    (tmp_path / "afile").write_text("not a directory")
    argv = argv_of(tmp_path)
    before = _tree(tmp_path)
    err = _one_line_exit_2(evaluate.main, argv + ["--no-bound"], capsys, "evaluate.py")
    assert msg in err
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
    ({"reward": {"error_scale": 5}}, "reward must be a RewardConfig"),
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
