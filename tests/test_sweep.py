"""sweep.py: the sweep file's checks, the trial/best config files, and real studies on local Ray
(a 2-trial Optuna × seeds study killed mid-way and resumed; a study where one trial crashes)."""
from __future__ import annotations

import importlib.util
import json
import os
import pickle
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sweep
import train

ROOT = Path(train.__file__).resolve().parent
NO_RAY = importlib.util.find_spec("ray") is None or importlib.util.find_spec("optuna") is None
needs_ray = pytest.mark.skipif(NO_RAY, reason='ray[tune] and optuna not installed (pip install -e ".[sweep]")')


def tiny(tmp_path: Path, name: str, space: str, sweep_extra: str = "", scheduler: str = 'kind = "fifo"') -> Path:
    """A sweep file of few-thousand-step trials on the default config (PPO from scratch)."""
    p = tmp_path / f"{name}.toml"
    p.write_text(f"""
[sweep]
name = "{name}"
base = "{train.DEFAULT_CONFIG.as_posix()}"
storage = "{(tmp_path / 'store').as_posix()}"
{sweep_extra}

[scheduler]
{scheduler}

[fixed.train]
total_timesteps = 2048
eval_freq = 1024
checkpoint_freq = 0
validation_episodes = 0
[fixed.env]
n_envs = 4

{space}
""")
    return p


def test_sweep_file_is_checked(tmp_path):
    good = tiny(tmp_path, "ok", "[space.ppo]\nlearning_rate = { loguniform = [1e-5, 1e-3] }\n"
                                "[space.train]\nseed = { grid = [0, 1, 2] }\n", "samples = 4")
    s = sweep.load_study(good)
    assert s.uses_optuna and s.seeds == [0, 1, 2] and s.n_trials() == 12
    assert s.base_config()["train"]["total_timesteps"] == 2048
    for space, extra, msg in [
        ("[space.ppo]\nlernin_rate = { uniform = [0, 1] }", "", "ppo.lernin_rate is not a key"),
        ("[space.nope]\nx = { uniform = [0, 1] }", "", "nope is not a key"),
        ("[space.ppo]\nlearning_rate = { loguniform = [0, 1] }", "", "loguniform needs low > 0"),
        ("[space.ppo]\nlearning_rate = { uniform = [1, 0] }", "", "low < high"),
        ("[space.ppo]\nlearning_rate = 3e-4", "", "must be one of"),
        ("[space.ppo]\nn_epochs = { randint = [2.5, 9] }", "", "randint takes integers"),
        ("[space.train]\nseed = { choice = [0, 1] }", "", "seeds are a grid"),
        ("[space.ppo]\nlearning_rate = { uniform = [1e-5, 1e-3] }\nn_epochs = { grid = [5, 10] }", "",
         "cannot be combined with Optuna"),
        ("[space.train]\nseed = { grid = [0, 1] }", "samples = 3", "needs a sampled key"),
        ("", "sampels = 3", "unknown key 'sampels'; did you mean 'samples'?"),
        ("", 'train_args = ["--preset", "no-such-rig.json"]', "parameter file not found"),
        ("", 'train_args = ["--no-such-flag"]', "not valid train.py flags"),
        ("", 'samples = "many"', "wrong type"),
    ]:
        with pytest.raises(sweep.SweepError, match=msg.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
            sweep.load_study(tiny(tmp_path, "bad", space, extra))
    with pytest.raises(sweep.SweepError, match="not found"):
        sweep.load_study(tmp_path / "nope.toml")


@pytest.mark.parametrize("argv,msg", [(["--sweep", "no-such.toml"], "sweep file not found"),
                                      (["--address", "auto"], "--address needs --sweep"),
                                      (["--sweep", "configs/sweep.toml", "--seed", "3"], "drop --seed"),
                                      (["--sweep", "configs/sweep.toml", "--address", "ray://nohost"], "expected auto"),
                                      (["--sweep", "configs/sweep.toml", "--address", "127.0.0.1:1"], "cannot reach")])
def test_cli_errors_are_one_line_exit_2(argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        train.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_shipped_sweep_files_parse():
    s = sweep.load_study(ROOT / "configs" / "sweep.toml")
    assert s.uses_optuna and s.scheduler["kind"] == "asha" and len(s.seeds) >= 2
    seeds = sweep.load_study(ROOT / "configs" / "sweep_seeds.toml")
    assert not seeds.uses_optuna and seeds.seeds == [0, 1, 2, 3, 4] and seeds.n_trials() == 5
    assert seeds.base_config() == train.load_config(train.DEFAULT_CONFIG)  # the default config, untouched


def test_trial_config_is_the_base_file_with_the_values_set(tmp_path):
    pytest.importorskip("tomlkit")
    s = sweep.load_study(tiny(tmp_path, "cfg", "[space.ppo]\nlearning_rate = { loguniform = [1e-5, 1e-3] }\n"
                                               "[space.policy]\nnet_arch = { choice = [[32], [64, 64]] }\n"))
    f = tmp_path / "c.toml"
    f.write_text(sweep.config_text(s, {("ppo", "learning_rate"): 1.5e-4, ("policy", "net_arch"): [32]}, note="x"))
    cfg = train.load_config(f)
    want = s.base_config()
    want["ppo"]["learning_rate"], want["policy"]["net_arch"] = 1.5e-4, [32]
    assert cfg == want
    text = f.read_text()
    lines = {}
    for ln in text.splitlines():  # the first line of each key: [ppo] comes before [bc]
        lines.setdefault(ln.split("=")[0].strip(), ln)
    assert lines["learning_rate"].startswith("learning_rate = 0.00015 # x (base: ")
    assert lines["net_arch"] == f"net_arch = [32] # x (base: {s.base_config()['policy']['net_arch']})"
    # the base file's own comments survive (it is meant to be read and edited)
    assert "[reward]" in text and text.count("#") > 20


def _trial_states(study_dir: Path) -> dict[str, str]:
    """Trial id → status from Ray Tune's experiment state file (what Tuner.restore reads)."""
    states: dict[str, str] = {}
    for f in study_dir.glob("experiment_state-*.json"):
        try:
            data = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError):  # being rewritten
            continue
        for t in data["trial_data"]:
            d = json.loads(t[0])
            states[d["trial_id"]] = d["status"]
    return states


def _proposed(study_dir: Path) -> int:
    """How many trials the searcher had proposed at its newest save (0 before its first)."""
    from ray.tune.search import SearchGenerator

    counts = [0]
    for f in study_dir.glob(SearchGenerator.CKPT_FILE_TMPL.format("*")):
        try:
            counts.append(pickle.loads(f.read_bytes())["counter"])
        except (OSError, EOFError, pickle.UnpicklingError):  # being replaced
            continue
    return max(counts)


# Ray on loopback only (its "local" mode; by default it listens on the machine's network address), with a
# cluster token as docs/sweep.md asks (Ray 2.61's `ray start` refuses to start a head without one; older Rays
# ignore the variable); the head and the driver share it. Ray starts its workers at nice 15: beside other
# load on this machine they got ~3 % of a core and a 37 s study passed its 600 s timeout, so the tests run
# them at nice 0 (docs/sweep.md, "Trials yield to other work")
LOCAL_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_worker_niceness": "0",
             "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """A one-node Ray cluster on this machine (``ray start --head``), as a cluster's head runs it.

    Started up to three times, each on a fresh port: on a loaded machine a start has exited with 1
    (its port, picked free here, or one of the ports Ray picks itself, taken in between), and a
    cluster that does not come up is the machine's state, not the sweep's; the last attempt's output
    is in the failure message."""
    log = tmp_path_factory.mktemp("ray") / "head.log"
    for _attempt in range(3):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with open(log, "w") as out:
            head = subprocess.Popen(["ray", "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                                     "--include-dashboard=false", "--disable-usage-stats"],
                                    env=os.environ | LOCAL_ENV, stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        t0 = time.monotonic()
        while head.poll() is None and time.monotonic() - t0 < 300:  # until its GCS accepts connections
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        if head.poll() is None:
            break
    tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
    assert head.poll() is None, f"ray start --head exited with {head.returncode} three times; last output:\n{tail}"
    yield f"127.0.0.1:{port}"
    # its own process group: the head and the Ray processes it started (SIGTERM would drain for 30 s)
    os.killpg(head.pid, signal.SIGKILL)
    head.wait(30)


def _driver(sweep_file: Path, *flags: str, state_every_s: float | None = None) -> dict:
    """subprocess keyword arguments of ``python train.py --sweep FILE FLAGS``."""
    env = os.environ | LOCAL_ENV
    if state_every_s is not None:
        env["TUNE_GLOBAL_CHECKPOINT_S"] = str(state_every_s)  # how often Ray Tune saves the experiment state
    return {"args": [sys.executable, str(ROOT / "train.py"), "--sweep", str(sweep_file), *flags], "cwd": ROOT,
            "env": env, "text": True}


@needs_ray
@pytest.mark.timeout(300)
def test_a_driver_without_the_cluster_token_is_told_so(tmp_path, ray_head):
    f = tiny(tmp_path, "notoken", "[space.ppo]\nlearning_rate = { loguniform = [1e-5, 1e-3] }\n")
    kw = _driver(f, "--address", ray_head)
    kw["env"] = kw["env"] | {"RAY_AUTH_TOKEN": "0" * 64, "HOME": str(tmp_path)}  # a wrong token, no ~/.ray
    res = subprocess.run(**kw, capture_output=True, check=False, timeout=240)
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-2000:]
    err = res.stderr.strip().splitlines()[-1]
    assert err.startswith(f"train.py: error: cannot join the Ray cluster at {ray_head}") and "token" in err.lower()
    assert not sweep.load_study(f).dir.exists() or not any(sweep.load_study(f).dir.glob("experiment_state-*"))


@needs_ray
@pytest.mark.timeout(900)
@pytest.mark.parametrize("stale", [False, True], ids=["consistent", "searcher-one-save-behind"])
def test_study_is_killed_resumed_and_reports(tmp_path, ray_head, stale):
    """Killed once one trial is done and one runs, the study resumes: the finished trial is kept, the other
    one finishes, nothing runs twice.  ``stale``: the kill landed between Ray Tune's two writes (its trial
    list saved, its searcher state not), made certain here by putting back the searcher state saved
    while the first trial ran; without ``sweep.reconcile`` that study hangs or raises on resume."""
    f = tiny(tmp_path, "resume", "[space.ppo]\nlearning_rate = { loguniform = [1e-5, 1e-3] }\n"
                                 "[space.train]\nseed = { grid = [0, 1] }\n",
             "samples = 1\nmax_concurrent = 1", 'kind = "asha"\ngrace_period = 2048')
    study = sweep.load_study(f)
    # the driver joins the running cluster (--address) and is killed once one trial is done and one runs
    proc = subprocess.Popen(**_driver(f, "--address", ray_head, state_every_s=1), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    t0, states, early = time.monotonic(), {}, {}
    try:
        while time.monotonic() - t0 < 600 and proc.poll() is None:
            states = _trial_states(study.dir)
            # "consistent": the searcher's save that follows the trial list's has the running trial in it
            # too (on a loaded machine the kill can otherwise land between the two writes)
            if sorted(states.values()) == ["RUNNING", "TERMINATED"] and (stale or _proposed(study.dir) == 2):
                break
            if list(states.values()) == ["RUNNING"] and not early:
                saved = [p for p in study.dir.glob("search*state-*") if p.stat().st_size > 0]
                if len(saved) == 2:  # the search generator's (wrappers') state and Optuna's
                    early = {p: p.read_bytes() for p in saved}
            time.sleep(0.05)
    finally:
        proc.kill()
        out1 = proc.communicate()[0]
    t_kill = time.time()
    assert sorted(states.values()) == ["RUNNING", "TERMINATED"], out1[-3000:]
    finished = next(t for t, s in states.items() if s == "TERMINATED")
    if stale:
        assert early, "no searcher state was saved while the first trial ran"
        for p, data in early.items():
            p.write_bytes(data)

    res = subprocess.run(**_driver(f, "--address", ray_head), capture_output=True, check=False, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "resuming the study" in res.stdout
    assert "study resume: 2 trials" in res.stdout and "ppo.learning_rate" in res.stdout  # the table
    assert "paper PID" in res.stdout and "best: mean" in res.stdout
    r = json.loads((study.dir / "results.json").read_text())
    assert [t["status"] for t in r["trials"]] == ["done", "done"]
    if stale:  # the searcher is told of the first trial's end; the second, unknown to it, is proposed again
        assert f"trial {finished} ended after the searcher's last save" in res.stdout
        assert "started after the searcher's last save: it starts again" in res.stdout
        assert finished in {t["trial"] for t in r["trials"]}
        assert len({t["params"]["ppo.learning_rate"] for t in r["trials"]}) == 1  # one proposal, two seeds
    else:
        assert {t["trial"] for t in r["trials"]} == set(states)  # the same two trials, none started anew
    assert sorted(t["seed"] for t in r["trials"]) == [0, 1]
    iae = [t["best_iae"] for t in r["trials"]]
    assert iae == sorted(iae) and all(v > 0 for v in iae)  # sorted by the objective
    # the trial that had finished before the kill was not run again
    done = next(t for t in r["trials"] if t["trial"] == finished)
    assert (Path(done["run_dir"]) / "summary.json").stat().st_mtime < t_kill
    # each trial is an ordinary train.py run: the same artefacts
    for t in r["trials"]:
        for name in ("model.zip", "vecnormalize.pkl", "ppo_mrbrake.npz", "evaluations.json", "summary.json"):
            assert (Path(t["run_dir"]) / name).is_file(), name
        cfg = json.loads((Path(t["run_dir"]) / "config.json").read_text())
        assert cfg["args"]["seed"] == t["seed"]
        assert cfg["config"]["ppo"]["learning_rate"] == t["params"]["ppo.learning_rate"]
    # per-seed statistics of the one configuration
    (c,) = r["configs"]
    assert c["n_seeds"] == 2 and c["worst"] == max(iae) and abs(c["mean"] - sum(iae) / 2) < 1e-9
    # the best config is a train.py config with the sampled value in it
    best = train.load_config(r["best_config"])
    assert best["ppo"]["learning_rate"] == r["trials"][0]["params"]["ppo.learning_rate"]
    assert best["train"]["total_timesteps"] == 2048
    # (into a fresh --out: a user's checkout may hold a run of that name under runs/)
    train.check(train.parse_args(["--config", r["best_config"], "--out", str(tmp_path / "check")]))


@needs_ray
@pytest.mark.timeout(700)
def test_a_crashing_trial_is_reported_and_the_study_goes_on(tmp_path):
    # "sigmoid" is not an activation train.py knows: that trial raises; the "tanh" one trains
    f = tiny(tmp_path, "crash", '[space.policy]\nactivation = { grid = ["sigmoid", "tanh"] }\n', "max_concurrent = 2")
    res = subprocess.run(**_driver(f), capture_output=True, check=False, timeout=600)  # local Ray, the default
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    r = json.loads((sweep.load_study(f).dir / "results.json").read_text())
    ok, bad = r["trials"]
    assert ok["status"] == "done" and ok["params"] == {"policy.activation": "tanh"} and ok["best_iae"] > 0
    assert bad["status"] == "error" and bad["params"] == {"policy.activation": "sigmoid"} and "sigmoid" in bad["error"]
    assert "error: " in res.stdout and train.load_config(r["best_config"])["policy"]["activation"] == "tanh"


def test_reporter_sends_the_best_so_far_and_holds_the_end_of_training_back():
    sent = []
    rep = sweep._Reporter(sent.append, total=3000)
    for ts, iae, stalls, improved in [(1000, 50.0, 0.0, True), (2000, 60.0, 0.0, False), (3000, 40.0, 1.0, True),
                                      (3072, 45.0, 0.0, False)]:  # periodic at 3000, then train.py's final one
        rep({"timesteps": ts, "mean_iae": iae, "stalls": stalls}, improved)
    assert [(m["timesteps"], m["iae"], m[sweep.METRIC]) for m in sent] == [(1000, 50.0, 50.0), (2000, 60.0, 50.0)]
    rep.finish()  # after train.train returned: only the last evaluation, marked finished
    assert len(sent) == 3 and sent[-1]["timesteps"] == 3072 and sent[-1]["finished"]
    assert sent[-1][sweep.METRIC] == 40.0 and sent[-1]["best_stalls"] == 1.0
    assert not any(m["finished"] for m in sent[:2])


@needs_ray
@pytest.mark.timeout(600)
def test_asha_stops_the_worse_trial_at_its_rung_and_the_table_says_so(tmp_path, monkeypatch):
    """The study's own ASHA settings (time attribute, grace period, metric) on a trial that is worse at
    the first rung: stopped there, labelled ``stopped`` with the steps it reached, and counted.

    The trials stand in for train.py (which this cannot make reliably worse after 1024 steps): each
    feeds fixed IAEs through the study's ``_Reporter``, exactly as ``run_trial`` does after each evaluation."""
    import ray
    from ray import tune

    f = tiny(tmp_path, "asha", "[space.ppo]\nlearning_rate = { grid = [1e-4, 2e-4] }\n", "max_concurrent = 1",
             'kind = "asha"\ngrace_period = 1024\nreduction_factor = 2')
    study = sweep.load_study(f)

    def fake_trial(config):
        from ray import tune as t

        params, _ = sweep.trial_params(study, config)
        base = 500.0 if params[("ppo", "learning_rate")] == 2e-4 else 300.0  # the second trial is worse
        rep = sweep._Reporter(t.report, 2048)
        for ts in (1024, 2048):
            rep({"timesteps": ts, "mean_iae": base - ts / 1e4, "stalls": 0.0}, True)
        rep.finish()

    for k, v in LOCAL_ENV.items():
        monkeypatch.setenv(k, v)  # the workers import sweep from the checkout
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a stale cluster
    try:
        tuner = tune.Tuner(fake_trial, param_space=sweep.param_space(study), tune_config=sweep.tune_config(study),
                           run_config=tune.RunConfig(name="asha", storage_path=str(tmp_path / "store"), verbose=0))
        rows = sweep.collect(study, tuner.fit())
    finally:
        ray.shutdown()
    good, bad = rows
    assert (good.status, good.timesteps, good.params) == ("done", 2048, {"ppo.learning_rate": 1e-4})
    assert (bad.status, bad.timesteps, bad.params) == ("stopped", 1024, {"ppo.learning_rate": 2e-4})
    assert bad.best_iae == pytest.approx(500.0 - 0.1024)
    assert [c["stopped"] for c in sweep.config_stats(rows)] == [0, 1]
