"""train.py: a short smoke run that saves, reloads and evaluates; config handling; determinism."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

import train
from agents.exported import load_policy
from agents.sb3_policy import SB3Policy
from mrb_gym.envs import observation as ob

SMOKE = ["--total-timesteps", "4096", "--n-envs", "8", "--eval-freq", "2048", "--checkpoint-freq", "2048",
         "--no-progress-bar", "--validation-episodes", "2"]




def small_bc_config(path):  # noqa: E302
    """The default config with a small warm start (one DAgger round, short roll-outs), for smoke runs."""
    text = train.DEFAULT_CONFIG.read_text()
    for key, val in (("steps_per_env", "300"), ("dagger_rounds", "1"), ("epochs", "3"), ("round_epochs", "2")):
        text, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {val} ", text, count=1, flags=re.M)
        assert n == 1, key
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    return SMOKE + ["--config", small_bc_config(tmp_path_factory.mktemp("cfg") / "small.toml")]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, smoke):
    out = tmp_path_factory.mktemp("runs")
    return train.train(train.parse_args(smoke + ["--out", str(out), "--seed", "5"]))


def test_smoke_run_writes_everything(run_dir):
    for f in ("model.zip", "vecnormalize.pkl", "best_model.zip", "best_vecnormalize.pkl", "ppo_mrbrake.npz",
              "config.json", "versions.json", "evaluations.json", "summary.json", "learning_curve.png"):
        assert (run_dir / f).is_file(), f
    assert list((run_dir / "checkpoints").glob("ppo_*_steps.zip"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["warm_start"] is None and cfg["config"]["train"]["warm_start"] == "none"  # PPO from scratch
    assert cfg["config"]["train"]["total_timesteps"] == 4096 and cfg["config"]["env"]["n_envs"] == 8
    assert cfg["config"]["env"]["randomize"] is True and cfg["config"]["env"]["noise"] is True
    v = json.loads((run_dir / "versions.json").read_text())
    assert {"torch", "stable_baselines3", "gymnasium", "numpy", "mrb_gym"} <= set(v)
    evals = json.loads((run_dir / "evaluations.json").read_text())
    assert len(evals) >= 2 and all(np.isfinite(e["mean_iae"]) for e in evals)
    assert all(np.isfinite(e["val_mean_iae"]) and 0.0 <= e["val_worst_dip"] for e in evals)


def test_validation_suite_scores_the_policy_and_can_pick_the_shipped_one(tmp_path, smoke):
    """train.validation_episodes: every evaluation judges the exported policy on random scenarios of
    the training distribution (suite train.validation_seed) against the paper PID and the bound;
    with select_on = "validation" the shipped file is the evaluation with the highest gain share."""
    from mrb_gym.bounds import time_optimal
    from mrb_gym.metrics import dip, trace_metrics
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import resolve_suite
    from mrb_gym.targets import suite_gain_shares

    text = train.DEFAULT_CONFIG.read_text()
    text, n = re.subn(r'^select_on = [^#\n]*', 'select_on = "validation" ', text, count=1, flags=re.M)
    assert n == 1
    cfg = tmp_path / "val.toml"
    cfg.write_text(text)
    # the last --config is the one argparse keeps
    run = train.train(train.parse_args(smoke + ["--config", str(cfg), "--out", str(tmp_path), "--seed", "2",
                                               "--no-tensorboard", "--total-timesteps", "6144", "--validation-episodes", "3"]))
    evals = json.loads((run / "evaluations.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["selected_on"] == "validation"
    assert summary["best_val_share"] == max(e["val_share"] for e in evals)
    # the shipped file, judged again on the same suite by evaluate.py's rule (its own PID roll-outs),
    # has the figures its evaluation recorded
    pol = load_policy(run / "ppo_mrbrake.npz")
    scs = resolve_suite("random", seed=train.VALIDATION_SEED, episodes=3)
    trs = run_suite(pol, scs, preset="rig", seed=train.VALIDATION_SEED)
    share = suite_gain_shares({"p": {s.name: t.charged_iae for s, t in zip(scs, trs)}}, scs, "rig",
                              {s.name: time_optimal(s, "rig") for s in scs}, seed=train.VALIDATION_SEED)["p"]
    assert share == pytest.approx(summary["best_val_share"], rel=1e-9)
    worst = max(dip(trace_metrics(t), s.final_target) for s, t in zip(scs, trs))
    best = [e for e in evals if e["val_share"] == summary["best_val_share"]][0]
    assert worst == pytest.approx(best["val_worst_dip"], rel=1e-9)


def test_the_runs_pid_reference_is_evaluate_pys(run_dir):
    """The bar a run records (summary.json's pid_mean_iae) is the paper PID's mean IAE on the six
    paper tests as evaluate.py computes it for the training preset (one design path, not two)."""
    import evaluate
    from mrb_gym.scenarios import PAPER_TESTS

    ev = evaluate.evaluate(["pid"], list(PAPER_TESTS.values()), "rig", "paper", bound=False, progress=False)
    iae = [r["metrics"]["iae"] for r in ev.results]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(iae) == 6 and summary["pid_mean_iae"] == pytest.approx(float(np.mean(iae)), rel=1e-12)


def test_selection_rule_with_a_dip_limit():
    """select_on = "validation" with select_max_dip: an evaluation that beats the PID within the dip
    limit beats any other, the highest share wins within each group, a NaN share never wins, and a
    policy worse than the PID is no candidate however small its dips; "paper" ranks by the
    paper-test IAE with stalls last."""
    evals = [dict(mean_iae=250.0, stalls=0, val_share=0.90, val_worst_dip=0.030),
             dict(mean_iae=249.0, stalls=0, val_share=0.80, val_worst_dip=0.008),
             dict(mean_iae=248.0, stalls=1, val_share=0.85, val_worst_dip=0.009),
             dict(mean_iae=251.0, stalls=0, val_share=float("nan"), val_worst_dip=0.0),
             dict(mean_iae=262.0, stalls=0, val_share=-0.05, val_worst_dip=0.001)]  # brakes too little to dip

    def pick(**kw):
        return min(range(len(evals)), key=lambda k: train.selection_score(evals[k], **kw))

    assert pick(select_on="paper") == 1
    assert pick(select_on="validation") == 0  # no limit: the highest share
    assert pick(select_on="validation", max_dip=0.01) == 2  # the best share within 1 %
    assert pick(select_on="validation", max_dip=0.005) == 0  # none that beats the PID within: the highest share
    assert train.selection_score(evals[3], "validation") == np.inf


def test_validation_settings_are_checked(tmp_path):
    base = train.load_config(train.DEFAULT_CONFIG)
    for change, msg in ((("select_on", "best"), "train.select_on must be one of"),
                        (("validation_episodes", 0), "needs train.validation_episodes >= 1"),
                        (("validation_seed", -1), "train.validation_seed must be"),
                        (("select_max_dip", -0.01), "train.select_max_dip must be a number in \\[0, 1\\]"),
                        (("select_max_dip", 2.0), "train.select_max_dip must be")):
        cfg = json.loads(json.dumps(base))
        cfg["train"]["select_on"] = "validation"
        cfg["train"][change[0]] = change[1]
        cfg["train"]["seed"] = 0
        with pytest.raises(ValueError, match=msg):
            train.check_config(cfg)


def test_default_training_explores_with_gsde_and_the_warm_start_without(run_dir, tmp_path, smoke):
    """From scratch: state-dependent noise held for sde_sample_freq steps (the fix for the early
    release, docs/training.md); after a clone: the plain Gaussian at bc.ppo_log_std_init."""
    from stable_baselines3 import PPO

    m = PPO.load(run_dir / "model.zip", device="cpu")
    cfg = train.load_config(train.DEFAULT_CONFIG)
    assert m.use_sde and m.sde_sample_freq == cfg["ppo"]["sde_sample_freq"] > 1
    assert m.policy.log_std.shape == (64, 1)  # one noise weight per actor feature
    run = train.train(train.parse_args(smoke + ["--out", str(tmp_path), "--warm-start", "lead-pi",
                                                "--no-tensorboard", "--total-timesteps", "2048", "--eval-freq", "0"]))
    w = PPO.load(run / "model.zip", device="cpu")
    assert not w.use_sde and w.policy.log_std.shape == (1,)
    assert float(w.policy.log_std.detach()[0]) == pytest.approx(cfg["bc"]["ppo_log_std_init"])


def test_learning_curves_of_several_runs_on_one_axis(run_dir, tmp_path, capsys):
    """scripts/plot_learning_curves.py: a PNG from run directories; a directory that is not a run
    is one line and exit 2, with nothing written."""
    from _scripts import load_script

    plc = load_script("scripts/plot_learning_curves.py")
    out = tmp_path / "curves.png"
    assert plc.main([str(run_dir), str(run_dir), "--label", "a", "--label", "b", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plc.main([str(run_dir), "--ymax", "1e4", "--out", str(tmp_path / "top.png")]) == 0
    assert (tmp_path / "top.png").is_file()
    capsys.readouterr()
    for argv, msg in (([str(tmp_path), "--out", str(tmp_path / "x.png")], "no evaluations.json"),
                      ([str(run_dir), "--label", "a", "--label", "b", "--out", str(tmp_path / "x.png")],
                       "--label given 2 times for 1 runs"),
                      ([str(run_dir), "--ymax", "1", "--out", str(tmp_path / "x.png")], "--ymax 1 rad is not above")):
        with pytest.raises(SystemExit) as e:
            plc.main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and msg in err[0]
        assert not (tmp_path / "x.png").exists()


def test_reload_and_evaluate(run_dir):
    sb3 = SB3Policy.load(run_dir / "best_model.zip", run_dir / "best_vecnormalize.pkl")
    exp = load_policy(run_dir / "ppo_mrbrake.npz")
    obs = np.random.default_rng(0).uniform(0, 1, (256, ob.OBS_DIM)).astype(np.float32)
    assert np.max(np.abs(sb3.predict(obs)[0] - exp.predict(obs)[0])) < 1e-5
    res = train.evaluate_paper_tests(exp, presets=("rig",))
    assert np.isfinite(res["mean_iae"]) and res["mean_iae"] > 0


def test_filtered_deceleration_and_log_uniform_loads_reach_training_and_the_exports(tmp_path, smoke):
    """env.accel_filter and env.load_distribution: the sims draw log-uniform loads, the network is
    trained behind the filter, and both the exported file and the run's SB3 zip (as evaluate.py
    loads it) carry the filter, so they act alike on the env's raw observations."""
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import PAPER_TESTS

    text = train.DEFAULT_CONFIG.read_text()
    for key, val in (("accel_filter", "0.25"), ("load_distribution", '"log-uniform"')):
        text, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {val} ", text, count=1, flags=re.M)
        assert n == 1, key
    cfg_path = tmp_path / "filtered.toml"
    cfg_path.write_text(text)
    cfg = train.load_config(cfg_path)
    env = train.make_env(cfg | {"env": cfg["env"] | {"n_envs": 2}}, seed=0)
    wrapper = env.venv.venv  # VecNormalize > NormalizedActionVecEnv > DecelFilterVecEnv > sims
    assert wrapper.accel_filter.beta == 0.25
    assert wrapper.venv.sim.sampler.load_distribution == "log-uniform"
    run = train.train(train.parse_args(smoke + ["--config", str(cfg_path), "--out", str(tmp_path), "--seed", "3",
                                               "--no-tensorboard", "--validation-episodes", "0"]))
    exp = load_policy(run / "ppo_mrbrake.npz")
    sb3 = SB3Policy.load(run / "best_model.zip")
    assert exp.accel_filter == 0.25 and sb3.accel_filter == 0.25
    test = [PAPER_TESTS["paper-10kg-300rpm"]]
    a, b = run_suite(exp, test, preset="rig", seed=0)[0], run_suite(sb3, test, preset="rig", seed=0)[0]
    np.testing.assert_allclose(a.command, b.command, atol=1e-4)


def test_same_seed_same_result(run_dir, tmp_path, smoke):
    again = train.train(train.parse_args(smoke + ["--out", str(tmp_path), "--seed", "5", "--no-tensorboard"]))
    a, b = load_policy(run_dir / "ppo_mrbrake.npz"), load_policy(again / "ppo_mrbrake.npz")
    for (Wa, ba), (Wb, bb) in zip(a.weights, b.weights):
        np.testing.assert_array_equal(Wa, Wb)
        np.testing.assert_array_equal(ba, bb)
    other = train.train(train.parse_args(smoke + ["--out", str(tmp_path), "--seed", "6", "--no-tensorboard"]))
    c = load_policy(other / "ppo_mrbrake.npz")
    assert not np.array_equal(a.weights[0][0], c.weights[0][0])


def test_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[env]\nn_envs = 2\n")
    with pytest.raises(ValueError, match="bad.toml"):
        train.load_config(bad)
    with pytest.raises(ValueError, match="not found"):
        train.load_config(tmp_path / "nope.toml")


def test_warm_start_clones_the_teacher_and_is_recorded(tmp_path, smoke):
    run = train.train(train.parse_args(smoke + ["--out", str(tmp_path), "--warm-start", "lead-pi",
                                                "--no-tensorboard", "--total-timesteps", "2048"]))
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["warm_start"] == "lead-pi"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["bc_samples"] == 2 * 8 * 300 and summary["bc_rounds"] == 2  # teacher + one DAgger round


def test_a_run_goes_on_from_a_trained_model(run_dir, tmp_path, smoke):
    """--init-from RUN: the second run starts from RUN's best model (actor, critic and statistics), not
    from a random one, and records where it started."""
    from stable_baselines3 import PPO

    src = PPO.load(run_dir / "best_model.zip", device="cpu")
    again = train.train(train.parse_args(smoke + ["--out", str(tmp_path), "--seed", "6", "--no-tensorboard",
                                                  "--total-timesteps", "2048", "--init-from", str(run_dir)]))
    assert json.loads((again / "config.json").read_text())["init_from"] == str(run_dir / "best_model.zip")
    went_on = PPO.load(again / "model.zip", device="cpu")
    fresh = train.train(train.parse_args(smoke + ["--out", str(tmp_path / "fresh"), "--seed", "6", "--no-tensorboard",
                                                  "--total-timesteps", "2048"]))
    fresh = PPO.load(fresh / "model.zip", device="cpu")
    a, b, c = (m.policy.state_dict() for m in (src, went_on, fresh))
    for key in a:  # one update of 2048 samples moves the weights by Adam steps of ~3e-4, a new start by ~0.1
        assert (b[key] - a[key]).abs().max() < 0.02, key
    assert max(float((c[k] - a[k]).abs().max()) for k in a if "weight" in k) > 0.1
    norm_src = SB3Policy.load(run_dir / "best_model.zip").obs_norm.obs_rms
    norm_on = SB3Policy.load(again / "model.zip").obs_norm.obs_rms
    assert norm_on.count == pytest.approx(norm_src.count + 2048, abs=16)  # the source's statistics, updated on (+ the reset)


def test_a_run_refuses_a_model_it_cannot_go_on_from(run_dir, tmp_path, smoke):
    def check(*extra, config=None):
        argv = smoke + ["--out", str(tmp_path), "--init-from", str(run_dir), *extra]
        if config is not None:
            argv += ["--config", config]
        train.check(train.parse_args(argv))

    check()  # the same config: fine
    with pytest.raises(ValueError, match="not both"):
        check("--warm-start", "lead-pi")
    with pytest.raises(ValueError, match="lies in this run's own directory"):  # which --force would empty first
        check("--out", str(run_dir.parent), "--run-name", run_dir.name, "--force")
    text = train.DEFAULT_CONFIG.read_text()
    for pattern, value, msg in ((r"^net_arch = .*", "net_arch = [32, 32]", r"net_arch \[64, 64\].*asks for \[32, 32\]"),
                                (r"^accel_filter = .*", "accel_filter = 0.25", "accel_filter = 1; this config has 0.25"),
                                (r"^action_margin = .*", "action_margin = 1.0", r"acts over \[0, 8\] A.*\[-1, 9\] A")):
        cfg = tmp_path / "other.toml"
        edited, n = re.subn(pattern, value, text, count=1, flags=re.M)
        if n == 0:  # a key the default config leaves out
            edited = text.replace("[env]\n", f"[env]\n{value}\n", 1)
        cfg.write_text(edited)
        with pytest.raises(ValueError, match=msg):
            check(config=str(cfg))


def test_the_paper_actuator_gets_its_own_config_unless_one_is_named(tmp_path):
    """--preset paper without --config trains with configs/ppo_paper.toml (the exploration and hold
    shaping tuned for its 0.015 s actuator), as does a parameter file with the paper's lags; the rig,
    a mix of both, or an explicit --config keep what they name."""
    from mrb_gym import presets

    paper_like = tmp_path / "fast.json"
    presets.get_params("paper").replace(inertia=0.9).save(paper_like)
    for argv, want in ((["--preset", "paper"], "ppo_paper.toml"), (["--preset", str(paper_like)], "ppo_paper.toml"),
                       ([], "ppo.toml"), (["--preset", "rig"], "ppo.toml"), (["--preset", "paper,rig"], "ppo.toml"),
                       (["--preset", "paper", "--config", str(train.DEFAULT_CONFIG)], "ppo.toml")):
        assert train.parse_args(argv).config.endswith("/" + want), argv
    cfg = train.resolve_config(train.parse_args(["--preset", "paper"]))
    assert cfg["ppo"]["use_sde"] is False and cfg["env"]["preset"] == "paper"


def test_learning_rate_schedule():
    f = train.schedule("lin_3e-4")
    assert f(1.0) == pytest.approx(3e-4) and f(0.5) == pytest.approx(1.5e-4) and train.schedule(1e-3) == 1e-3
    # with a wall budget (road training) the step reaches 0 at whichever end comes first
    import time

    g = train.schedule("lin_1.0", budget_s=100.0)
    assert g(0.8) == pytest.approx(0.8)  # not started: steps only
    g.t0 = time.perf_counter() - 50.0  # half the budget gone
    assert g(0.9) == pytest.approx(0.5, abs=0.01) and g(0.3) == pytest.approx(0.3)
    g.t0 = time.perf_counter() - 150.0
    assert g(0.9) == 0.0
    with pytest.raises(ValueError, match="lin_"):
        train.schedule("cosine")
    with pytest.raises(ValueError, match="warm start"):
        train.resolve_config(train.parse_args(["--warm-start", "dagger"]))


def test_default_config_trains_on_the_rig_and_mixed_presets_split_the_sims():
    cfg = train.load_config(train.DEFAULT_CONFIG)
    assert cfg["env"]["preset"] == "rig" and cfg["train"]["warm_start"] == "none"
    mixed = cfg | {"env": cfg["env"] | {"n_envs": 4, "preset": ["paper", "rig"]}}
    env = train.make_env(mixed, seed=0)
    assert env.num_envs == 4
    sims = [e.sim for e in env.venv.venv.envs]
    assert [s.n for s in sims] == [2, 2]
    assert sims[0].sensors.speed_quant == 0.0 and sims[1].sensors.speed_quant > 0  # paper vs rig sensors
    obs = env.reset()
    assert obs.shape == (4, ob.OBS_DIM) and np.all(np.isfinite(obs))
    obs, rew, done, infos = env.step(np.zeros((4, 1), np.float32))
    assert obs.shape == (4, ob.OBS_DIM) and rew.shape == (4,) and len(infos) == 4
    with pytest.raises(ValueError, match="multiple"):
        train.make_env(mixed | {"env": mixed["env"] | {"n_envs": 3}}, seed=0)


def test_teacher_gains_follow_the_actuator():
    from agents.teacher import GAINS

    assert train.make_teacher("lead-pi", {}, 8.0, ("paper",)).tau_lead == GAINS["paper"]["tau_lead"]
    t = train.make_teacher("lead-pi", {"teacher_params": {"kp": 1.0}}, 8.0, ("rig",))
    assert t.tau_lead == GAINS["rig"]["tau_lead"] and t.kp == 1.0
    with pytest.raises(ValueError, match="different actuators"):
        train.make_teacher("lead-pi", {}, 8.0, ("paper", "rig"))


def test_mixed_env_is_seeded():
    cfg = train.load_config(train.DEFAULT_CONFIG)
    cfg = cfg | {"env": cfg["env"] | {"n_envs": 4, "preset": ["paper", "rig"]}}
    runs = []
    for _ in range(2):
        env = train.make_env(cfg, seed=3)
        env.seed(3)
        env.reset()
        runs.append(np.concatenate([env.step(np.full((4, 1), 0.5, np.float32))[0] for _ in range(20)]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_teacher_choice_is_checked():
    with pytest.raises(ValueError, match="teacher"):
        train.make_teacher("nope", {}, 8.0)


@pytest.mark.parametrize("argv,msg", [(["--config", "no-such.toml"], "config file not found"),
                                      (["--preset", "no-such-rig.json"], "parameter file not found")])
def test_bad_config_or_preset_is_one_line_exit_2(argv, msg, capsys):
    import train

    with pytest.raises(SystemExit) as e:
        train.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_road_config_sampler_keys_reach_the_training_sims():
    # [env] low_start_share (RoadSampler.low_start_share) is what the training sims draw with: at 1 every
    # stop starts below the preset's speed range; the shipped config leaves it at 0 (draws as before)
    from agents.road_train import DEFAULT_ROAD_CONFIG, load_road_config, make_road_env
    from mrb_gym.road_presets import get_road_preset

    cfg = load_road_config(DEFAULT_ROAD_CONFIG)
    assert cfg["env"]["low_start_share"] == 0.0
    lo = get_road_preset(cfg["env"]["preset"]).speed_range[0]
    for share, below in ((1.0, True), (0.0, False)):
        cfg["env"]["low_start_share"], cfg["env"]["n_envs"] = share, 16
        env = make_road_env(cfg, 0)
        env.reset()
        assert all((sc.v0 < lo) == below for sc in env.venv.venv.sim.scenarios)
    # [env] change_prob (RoadSampler.change_prob, shipped at its 0.3): the share of stops with a surface change
    # (a second draw of the same surface is no change, so at 1 about 5 in 6 stops change)
    assert cfg["env"]["change_prob"] == 0.3
    cfg["env"]["low_start_share"], cfg["env"]["n_envs"] = 0.0, 64
    for prob in (0.0, 1.0):
        cfg["env"]["change_prob"] = prob
        env = make_road_env(cfg, 0)
        env.reset()
        changes = sum(len(sc.surfaces) > 1 for sc in env.venv.venv.sim.scenarios)
        assert changes == 0 if prob == 0 else changes >= 40, (prob, changes)


def test_road_selection_on_the_targets_measures_what_the_benchmark_reports():
    # train.select_on = "targets" ranks evaluations by the figures benchmarks/road_targets.py prints:
    # the gap share and the worst stop against the better of abs-rule and slip-pi must be its own
    from _scripts import load_script

    from agents.road_train import classical_distances, suite_score
    from mrb_gym import road_eval
    from mrb_gym.policy import make_policy
    from mrb_gym.road_presets import get_road_preset

    p = get_road_preset("vehicle")
    _, pol = make_policy("abs-pid", p, dt=p.dt)
    res = suite_score(pol, "vehicle", classical=classical_distances("vehicle"))
    bench = load_script("benchmarks/road_targets.py")
    ev = road_eval.run_suite(list(road_eval.CLASSICAL) + ["abs-pid"], "vehicle", 0)
    figs = {name: fig for name, fig, _ in bench.targets(ev, "abs-pid")}
    assert res["gap_share"] == pytest.approx(figs["gap share >= 0.5"], abs=1e-9)
    assert res["vs_classical"] == pytest.approx(figs["worst stop / best(abs-rule, slip-pi) <= 1.02"], rel=1e-12)
    assert res["worst_ratio"] == pytest.approx(figs["worst stop / bound <= 1.10"], rel=1e-12)


def test_road_selection_over_several_noise_draws_compares_each_stop_with_the_classical_stops_of_its_draw():
    # train.eval_draws = 2: the suite twice over in one batch, each copy with its own sensor noise, and the
    # classical references run on the same rows, so slip-pi scored as the policy is never behind itself
    from agents.road_train import classical_distances, suite_score
    from mrb_gym import road_eval
    from mrb_gym.policy import make_policy
    from mrb_gym.road_presets import get_road_preset, road_suite

    p = get_road_preset("vehicle")
    n = len(road_suite(p))
    cl = classical_distances("vehicle", draws=2)
    assert all(len(v) == 2 * n for v in cl.values())
    assert cl["bound"][:n] == cl["bound"][n:]  # the same stops ...
    assert cl["best"][:n] != cl["best"][n:]  # ... under other noise draws
    d = {c: np.array([t.stop_distance for t in road_eval.run_batch(make_policy(c, p, dt=p.dt)[1], road_suite(p) * 2,
                                                                    p, seed=0)]) for c in ("abs-rule", "slip-pi")}
    _, pol = make_policy("slip-pi", p, dt=p.dt)
    res = suite_score(pol, "vehicle", classical=cl, draws=2)
    # behind the better of the two only where abs-rule, in the same draw, stops shorter
    assert res["vs_classical"] == pytest.approx(max(1.0, float(np.max(d["slip-pi"] / d["abs-rule"]))), rel=1e-12)
    assert res["gap_share"] <= 1e-12  # never shorter than the best classical stop of its draw, which it is one of
    with pytest.raises(ValueError, match="same draws"):
        suite_score(pol, "vehicle", classical=classical_distances("vehicle"), draws=2)


def test_road_target_score_ranks_inside_the_limits_by_the_gap_and_charges_the_excess():
    from agents.road_train import target_score

    inside = target_score(0.45, 1.08, 1.015, 0.1)
    assert inside == pytest.approx(0.55)
    assert target_score(0.50, 1.08, 1.015, 0.1) < inside  # more of the gap, same limits: better
    assert target_score(0.55, 1.15, 1.015, 0.1) > inside  # 0.05 over the 1.10 bound limit costs 0.5
    assert target_score(0.55, 1.08, 1.035, 0.1) > inside  # 1.5 % over the 2 % limit costs 0.15
    assert target_score(0.45, 1.08, 1.015, 0.16) == pytest.approx(inside + 0.6)  # 0.06 s of lock-up over


def _small_road_config(path, **edits):
    """configs/ppo_road.toml shrunk for a smoke run (4 envs, 64-step rollouts, an evaluation every 256
    steps), with ``edits`` (key: TOML value) over it; returns the written path."""
    text = (train.DEFAULT_CONFIG.parent / "ppo_road.toml").read_text()
    for key, val in {"n_envs": "4", "n_steps": "64", "batch_size": "128", "eval_freq": "256", **edits}.items():
        text, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {val} ", text, count=1, flags=re.M)
        assert n == 1, key
    path.write_text(text)
    return str(path)


def test_road_training_smoke_run_ships_a_frame_stacked_policy(tmp_path, capsys):
    """`train.py --config configs/ppo_road.toml`, shortened: PPO from scratch on the road sims; the
    best export is a frame-stacked numpy policy that loads back and acts like the saved SB3 model."""
    from stable_baselines3 import PPO

    cfg = _small_road_config(tmp_path / "road.toml", select_on='"targets"')
    out = tmp_path / "runs"
    argv = ["--config", cfg, "--total-timesteps", "512", "--out", str(out), "--seed", "3", "--no-progress-bar"]
    train.main(argv)
    run = out / "ppo_road-vehicle_s3"
    for f in ("road_vehicle.npz", "best_model.zip", "best_vecnormalize.pkl", "model.zip", "config.json",
              "evaluations.json", "summary.json", "learning_curve.png"):
        assert (run / f).is_file(), f
    assert json.loads((run / "config.json").read_text())["warm_start"] is None
    pol = load_policy(run / "road_vehicle.npz")
    k = json.loads((run / "config.json").read_text())["config"]["env"]["frame_stack"]
    assert k == 4 and pol.frame_stack == k and pol.weights[0][0].shape[1] == 4 * 7
    evals = json.loads((run / "evaluations.json").read_text())
    assert len(evals) >= 2 and all(np.isfinite(e["mean_ratio"]) and e["mean_ratio"] >= 1.0 for e in evals)
    # select_on = "targets": the shipped export is the evaluation with the lowest target score
    best = min(evals, key=lambda e: e["target_score"])
    assert json.loads((run / "summary.json").read_text())["best_score"] == pytest.approx(best["target_score"])
    # TensorBoard holds each evaluation's road figures against its step, beside SB3's own curves
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(next((run / "tb").rglob("events.out.tfevents.*")).parent))
    ea.Reload()
    curve = [(e.step, e.value) for e in ea.Scalars("road/gap_share")]
    assert curve == [(h["timesteps"], pytest.approx(h["gap_share"], rel=1e-6)) for h in evals]
    # the export acts as the SB3 model it came from, on a stacked first observation (3 mean frames + obs)
    model = PPO.load(run / "best_model.zip", device="cpu")
    import pickle

    with open(run / "best_vecnormalize.pkl", "rb") as f:  # SB3's VecNormalize.load unpickles it the same way
        norm = pickle.load(f)
    o = np.linspace(0.1, 0.9, 7)
    a_exp, _ = pol.predict(o[None], episode_start=np.ones(1, dtype=bool))
    x = np.concatenate([np.zeros(21), np.clip((o - norm.obs_rms.mean) / np.sqrt(norm.obs_rms.var + norm.epsilon),
                                               -norm.clip_obs, norm.clip_obs)])
    y, _ = model.predict(x[None].astype(np.float32), deterministic=True)
    assert abs(float(pol.scaling.to_amps(np.clip(y, -1, 1))[0, 0]) - float(a_exp[0, 0])) < 1e-5
    # evaluate.py --suite road scores the run's SB3 zips as trained: the best zip acts as the export
    # saved with it, stack and action map included (the map read from the run's action_scaling.json)
    from baselines.abs import make_road_policy

    assert (run / "action_scaling.json").is_file()
    label, zp = make_road_policy(str(run / "best_model.zip"), "vehicle")
    assert label == "ppo:best_model" and zp.frame_stack == 4 and zp.scaling == pol.scaling
    obs = np.random.default_rng(0).uniform(0.0, 1.0, (6, 2, 7))  # 6 periods of 2 stops
    for t in range(6):
        start = np.full(2, t == 0)
        np.testing.assert_allclose(zp.predict(obs[t], episode_start=start)[0],
                                   pol.predict(obs[t], episode_start=start)[0], atol=1e-6)
    # the same run again is refused before anything is built; --force starts it afresh
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "exists and is not empty; pass --force" in err[0]
    (run / "stale.txt").write_text("an earlier run's file")
    train.main(argv + ["--force"])
    assert not (run / "stale.txt").exists() and (run / "road_vehicle.npz").is_file()


def test_a_road_run_goes_on_from_a_trained_road_model(tmp_path, capsys, run_dir):
    """--init-from RUN on the road config: the run starts from RUN's best model (actor, critic, std and
    statistics), judges that start first (at 0 steps, on the same suite, so it scores as RUN's own best
    evaluation did), names itself -ft and records where it started; a model it cannot go on from is refused."""
    from stable_baselines3 import PPO

    cfg = _small_road_config(tmp_path / "road.toml", preset='"rig"', eval_draws="1")
    out = tmp_path / "runs"
    base = ["--config", cfg, "--out", str(out), "--no-progress-bar", "--no-tensorboard"]
    train.main(base + ["--total-timesteps", "512", "--seed", "3"])
    src = out / "ppo_road-rig_s3"
    train.main(base + ["--total-timesteps", "256", "--seed", "4", "--init-from", str(src)])
    run = out / "ppo_road-rig-ft_s4"
    assert json.loads((run / "config.json").read_text())["init_from"] == str(src / "best_model.zip")
    first = json.loads((run / "evaluations.json").read_text())[0]
    best = min(json.loads((src / "evaluations.json").read_text()), key=lambda e: e["target_score"])
    assert first["timesteps"] == 0
    for key in ("mean_ratio", "worst_ratio", "longest_lock", "gap_share", "target_score"):
        assert first[key] == pytest.approx(best[key], rel=1e-9, abs=1e-12), key
    a, b = (PPO.load(r / n, device="cpu").policy.state_dict() for r, n in ((src, "best_model.zip"), (run, "model.zip")))
    for key in a:  # 256 samples: two Adam steps of ~3e-4 away from the start, where a new start is ~0.1 off
        assert (b[key] - a[key]).abs().max() < 0.02, key
    import pickle  # the statistics: the source's, updated on

    with open(src / "best_vecnormalize.pkl", "rb") as f, open(run / "vecnormalize.pkl", "rb") as g:
        n_src, n_run = pickle.load(f).obs_rms.count, pickle.load(g).obs_rms.count
    assert n_run == pytest.approx(n_src + 256, abs=8)
    # a third stage, from the second: named -ft2, and each run records its stage
    train.main(base + ["--total-timesteps", "256", "--seed", "4", "--init-from", str(run)])
    assert [json.loads((r / "config.json").read_text())["stage"]
            for r in (src, run, out / "ppo_road-rig-ft2_s4")] == [1, 2, 3]
    # refused before anything is built, in one line: another frame stack, a rig model, its own directory
    capsys.readouterr()
    k2 = _small_road_config(tmp_path / "k2.toml", preset='"rig"', frame_stack="2")
    for extra, start, msg in ((["--config", k2], src, "sees a stack of 4 observations; this config's env.frame_stack is 2"),
                              ([], run_dir, "road observations have shape (7,)"),
                              (["--run-name", src.name, "--force"], src, "lies in this run's own directory")):
        with pytest.raises(SystemExit) as e:
            train.main(base + extra + ["--seed", "4", "--init-from", str(start)])
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and msg in err[0], err
    assert (src / "best_model.zip").is_file()  # --force did not empty the source first


def test_the_paper_config_is_the_default_but_for_its_marked_values(tmp_path):
    """configs/ppo_paper.toml (docs/training.md round 7) loads and checks as train.py's config, and
    differs from configs/ppo.toml exactly in the values its comments mark PAPER."""
    paper_file = train.DEFAULT_CONFIG.with_name("ppo_paper.toml")
    args = train.parse_args(["--config", str(paper_file), "--out", str(tmp_path)])
    train.check(args)
    paper, rig = train.load_config(paper_file), train.load_config(train.DEFAULT_CONFIG)
    changed = {(sec, k) for sec in rig for k in rig[sec] if paper[sec].get(k) != rig[sec][k]}
    marked = {(sec, line.split("=")[0].strip()) for sec, line in _lines_by_section(paper_file) if "# PAPER" in line}
    assert changed == marked == {("env", "preset"), ("reward", "shaping_hold"), ("ppo", "use_sde"),
                                 ("policy", "log_std_init"), ("train", "total_timesteps"), ("train", "eval_freq")}
    assert set(paper) == set(rig) and all(set(paper[s]) == set(rig[s]) for s in rig)
    assert paper["env"]["preset"] == "paper" and paper["ppo"]["use_sde"] is False


def test_a_start_model_stage_is_read_from_the_run_that_wrote_it(tmp_path):
    """start_stage: 1 from scratch; one more than the source run's recorded stage; a run from before
    stages were recorded counts 2 if it had a start of its own, else 1; a zip from no run counts as 1."""
    from agents.road_train import start_stage

    def run(name, **meta):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(meta))
        return tmp_path / name / "best_model.zip"

    assert start_stage(None) == 1
    assert start_stage(run("a", stage=3, init_from="x")) == 4
    assert start_stage(run("b", init_from="runs/x/best_model.zip")) == 3
    assert start_stage(run("c", init_from=None)) == 2
    assert start_stage(tmp_path / "elsewhere.zip") == 2


def test_the_rig_road_configs_are_the_road_config_but_for_their_marked_values():
    """configs/ppo_road_rig.toml, ppo_road_rig_ft.toml and ppo_road_rig_ft2.toml (the shipped rig road
    policy's three stages) load and check as road configs, differ from configs/ppo_road.toml exactly in
    the values their comments mark RIG (and FT, FT2), and each later stage starts from the run directory
    the stage before's documented command writes."""
    from agents.road_train import load_road_config

    road_file = train.DEFAULT_CONFIG.with_name("ppo_road.toml")
    road = load_road_config(road_file)
    stage1 = train.DEFAULT_CONFIG.with_name("ppo_road_rig.toml")
    stage2, stage3 = (train.DEFAULT_CONFIG.with_name(f"ppo_road_rig_{n}.toml") for n in ("ft", "ft2"))
    for path, marks in ((stage1, ("# RIG",)), (stage2, ("# RIG", "# FT ", "# FT:")), (stage3, ("# RIG", "# FT"))):
        cfg = load_road_config(path)
        changed = {(sec, k) for sec in road if isinstance(road[sec], dict) for k in road[sec]
                   if cfg[sec].get(k) != road[sec][k]}
        marked = {(sec, line.split("=")[0].strip()) for sec, line in _lines_by_section(path)
                  if any(m in line for m in marks)}
        assert changed == marked and {("env", "preset"), ("env", "low_start_share")} <= changed, path.name
        assert all(set(cfg[s]) == set(road[s]) for s in road if isinstance(road[s], dict))
    ft, ft2 = load_road_config(stage2), load_road_config(stage3)
    seed = re.search(r"ppo_road_rig.toml --seed (\d+)", stage1.read_text()).group(1)
    assert ft["train"]["init_from"] == f"runs/ppo_road-rig_s{seed}"  # train.py's default run name for stage 1
    seed = re.search(r"ppo_road_rig_ft.toml --seed (\d+)", stage2.read_text()).group(1)
    assert ft2["train"]["init_from"] == f"runs/ppo_road-rig-ft_s{seed}"  # and for stage 2


def _lines_by_section(path):
    sec = None
    for line in path.read_text().splitlines():
        if line.startswith("[") and line.rstrip().endswith("]"):
            sec = line.strip("[] \n").split(".")[0]
        elif sec and "=" in line and not line.lstrip().startswith("#"):
            yield sec, line
