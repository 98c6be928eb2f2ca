"""Standard RL clients: rl-baselines3-zoo and SB3 models scored by evaluate.py, exported with parity;
train.py's layout; malformed zips; stalled episodes marked and charged; the achievable-gain share."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import evaluate
from agents import export
from agents.exported import ExportedPolicy, load_policy
from agents.sb3_policy import SB3Policy, find_vecnormalize, load_vecnormalize
from agents.scaling import ActionScaling
from mrb_gym import metrics, rollout, targets
from mrb_gym.envs import observation as ob
from mrb_gym.scenarios import PAPER_TESTS

ROOT = Path(__file__).resolve().parents[1]
ENV = "MRBrakeRig-v0"
TEST = "paper-10kg-700rpm"  # the shortest braking: quickest roll-outs


def _zoo_train(algo: str, log: Path, *extra: str, env_id: str = ENV, conf: Path | None = None) -> Path:
    """Run rl-baselines3-zoo's own train CLI for a few thousand steps; returns the run directory."""
    pytest.importorskip("rl_zoo3")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", env_id, "--gym-packages", "mrb_gym",
           "--conf-file", str(conf or ROOT / "configs" / "zoo" / f"{algo}.yml"), "--seed", "1", "-f", str(log),
           "--device", "cpu", "--num-threads", "1", "--verbose", "0", *extra]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    run = log / algo / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file() and (run / env_id / "vecnormalize.pkl").is_file()
    return run


@pytest.fixture(scope="module")
def zoo_ppo(tmp_path_factory):
    # one 4096-sample update (8 envs x 512) and one evaluation, so best_model.zip exists too
    return _zoo_train("ppo", tmp_path_factory.mktemp("zoo"), "-n", "4096", "--eval-freq", "4096",
                      "--eval-episodes", "1")


@pytest.fixture(scope="module")
def zoo_sac(tmp_path_factory):
    return _zoo_train("sac", tmp_path_factory.mktemp("zoo"), "-n", "800", "--eval-freq", "-1", "-params",
                      "learning_starts:300", "batch_size:64")


def _reference_iae(model_zip: Path, stats: Path, algo_cls, preset: str = "rig") -> float:
    """Charged IAE of ``TEST`` by SB3 directly: VecNormalize.load's statistics, ``predict`` in A."""
    import gymnasium as gym
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    model = algo_cls.load(model_zip, device="cpu")
    norm = VecNormalize.load(str(stats), DummyVecEnv([lambda: gym.make(ENV)]))
    norm.training = False
    # a model acting in [-1, 1] was trained through the zoo's RescaleAction: use gymnasium's own map
    rescale = (RescaleAction(gym.make(ENV), np.float32(-1.0), np.float32(1.0)).action
               if float(model.action_space.low[0]) == -1.0 else (lambda a: a))

    class Direct:
        name = "direct"

        def reset(self):
            pass

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            a, _ = model.predict(norm.normalize_obs(np.asarray(obs, np.float32).reshape(1, -1)), deterministic=True)
            return np.asarray(rescale(np.asarray(a).reshape(1)), np.float32), state

    sc = PAPER_TESTS[TEST]
    return metrics.charged_iae(rollout.run(Direct(), sc, preset, seed=0), sc.duration)


def _evaluate_json(tmp_path, capsys, *policies: str, suite: str = TEST) -> tuple[dict, str]:
    out = tmp_path / "ev.json"
    argv = ["--preset", "rig", "--suite", suite, "--no-plots", "--json", str(out)]
    for p in policies:
        argv += ["--policy", p]
    assert evaluate.main(argv) == 0
    return json.loads(out.read_text()), capsys.readouterr().out


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_zoo_round_trip(algo, request, tmp_path, capsys):
    from stable_baselines3 import PPO, SAC

    run = request.getfixturevalue(f"zoo_{algo}")
    model_zip, stats = run / f"{ENV}.zip", run / ENV / "vecnormalize.pkl"
    assert find_vecnormalize(model_zip) == stats
    d, out = _evaluate_json(tmp_path, capsys, str(model_zip), "pid")
    row = next(r for r in d["results"] if r["policy"] == f"{algo}:{ENV}")
    # evaluate.py found the zoo's statistics and applied SB3's own action map (in A)
    ref = _reference_iae(model_zip, stats, {"ppo": PPO, "sac": SAC}[algo])
    assert row["metrics"]["iae"] == pytest.approx(ref, rel=1e-9, abs=1e-9)
    # ... which matters: the same model on raw observations flies differently
    raw = SB3Policy.load(model_zip, None)
    sc = PAPER_TESTS[TEST]
    assert metrics.charged_iae(rollout.run(raw, sc, "rig", seed=0), sc.duration) != pytest.approx(ref, rel=1e-6)
    assert "Share of the achievable gain" in out
    summ = {s["policy"]: s for s in d["summary"]}
    assert isinstance(summ[f"{algo}:{ENV}"]["gain_share"], float) and summ["pid"]["gain_share"] == 0.0

    npz = tmp_path / f"{algo}.npz"
    assert export.main([str(model_zip), "--out", str(npz)]) == 0
    line = capsys.readouterr().out
    assert "parity" in line and line.rstrip().endswith("ok")
    exp = load_policy(npz)
    assert exp.output_map == {"ppo": "clip", "sac": "tanh"}[algo] and exp.metadata["algo"] == algo.upper()
    sb3 = SB3Policy.load(model_zip)
    obs = export.random_observations(5000, seed=3)
    assert export.parity(sb3, exp, obs) < 1e-5
    a, _ = exp.predict(obs)
    assert np.all((a >= 0.0) & (a <= 8.0))


def test_zoo_best_model_and_config(zoo_ppo):
    best = zoo_ppo / "best_model.zip"
    assert best.is_file() and find_vecnormalize(best) == zoo_ppo / ENV / "vecnormalize.pkl"
    pol = SB3Policy.load(best)
    # configs/zoo/ppo.yml acts through RescaleAction(-1, 1): read back from the run's config.yml
    assert pol.algo == "PPO" and pol.scaling == ActionScaling(0.0, 8.0) and pol.obs_norm is not None
    # the zoo's config says normalize: true: statistics that went missing are an error, not raw obs
    (zoo_ppo / ENV / "vecnormalize.pkl").rename(zoo_ppo / "moved.pkl")
    try:
        with pytest.raises(ValueError, match="normalize"):
            SB3Policy.load(best)
    finally:
        (zoo_ppo / "moved.pkl").rename(zoo_ppo / ENV / "vecnormalize.pkl")


def test_train_py_layout(tmp_path, capsys):
    """model.zip + vecnormalize.pkl, best_model.zip + best_vecnormalize.pkl, SB3 checkpoints: each zip
    pairs with its own statistics, and the [-1, 1] actor goes through agents.scaling."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.scaling import NormalizedActionVecEnv
    from agents.vec_env import make_sb3_vec_env

    torch.set_num_threads(1)
    env = VecNormalize(NormalizedActionVecEnv(make_sb3_vec_env(4, seed=2, preset="rig", scenario="random")))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=1, seed=2, device="cpu")
    model.learn(256)
    run = tmp_path / "ppo_rig-random_s2"
    (run / "checkpoints").mkdir(parents=True)
    model.save(run / "best_model.zip")
    env.save(str(run / "best_vecnormalize.pkl"))
    model.save(run / "checkpoints" / "ppo_256_steps.zip")
    env.save(str(run / "checkpoints" / "ppo_vecnormalize_256_steps.pkl"))
    model.learn(256)  # the final model's statistics differ from the best's
    model.save(run / "model.zip")
    env.save(str(run / "vecnormalize.pkl"))
    margin = ActionScaling(-0.4, 8.4)  # train.py's action_scaling.json: the map the run trained with
    margin.save_beside(run)
    pairs = {"model.zip": "vecnormalize.pkl", "best_model.zip": "best_vecnormalize.pkl",
             "checkpoints/ppo_256_steps.zip": "checkpoints/ppo_vecnormalize_256_steps.pkl"}
    for z, pkl in pairs.items():
        assert find_vecnormalize(run / z) == run / pkl
    best, final = load_vecnormalize(run / "best_vecnormalize.pkl"), load_vecnormalize(run / "vecnormalize.pkl")
    assert not np.allclose(best.obs_rms.mean, final.obs_rms.mean)

    pol = SB3Policy.load(run / "model.zip")
    assert pol.scaling == margin and np.array_equal(pol.obs_norm.obs_rms.mean, final.obs_rms.mean)
    assert SB3Policy.load(run / "checkpoints" / "ppo_256_steps.zip").scaling == margin
    obs = export.random_observations(500, seed=1)
    y, _ = pol.model.predict(final.normalize_obs(obs), deterministic=True)
    a, _ = pol.predict(obs)
    np.testing.assert_array_equal(a, margin.to_amps(y))
    d, _ = _evaluate_json(tmp_path, capsys, str(run / "best_model.zip"))
    assert d["results"][0]["policy"] == "ppo:best_model"
    npz = tmp_path / "t.npz"
    assert export.main([str(run / "best_model.zip"), "--out", str(npz)]) == 0
    exp = load_policy(npz)
    assert exp.output_map == "clip" and exp.scaling == margin


def test_malformed_and_foreign_zips_exit_2_with_one_line(tmp_path, capsys):
    import gymnasium as gym
    from stable_baselines3 import PPO

    text = tmp_path / "text.zip"
    text.write_text("not a zip")
    import zipfile

    nodata = tmp_path / "nodata.zip"
    with zipfile.ZipFile(nodata, "w") as z:
        z.writestr("policy.pth", b"\0" * 16)
    pendulum = tmp_path / "pendulum.zip"  # a real SB3 model, for another env's observations
    PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=8, batch_size=8, device="cpu").save(pendulum)
    trunc = tmp_path / "trunc.zip"
    trunc.write_bytes(pendulum.read_bytes()[:400])
    for bad, words in ((text, "not a zip"), (nodata, "no 'data'"), (pendulum, "observations"),
                       (trunc, "not a readable")):
        with pytest.raises(SystemExit) as ex:
            evaluate.main(["--policy", str(bad), "--suite", TEST, "--no-plots", "--no-bound"])
        err = capsys.readouterr().err.strip().splitlines()
        assert ex.value.code == 2 and len(err) == 1, err
        assert err[0].startswith("evaluate.py: error:") and bad.name in err[0] and words in err[0], err
        assert export.main([str(bad), "--out", str(tmp_path / "x.npz")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("python -m agents.export: error:"), err
    assert not (tmp_path / "x.npz").exists()
    # an --out that cannot be written is named before the model is read
    for out, words in ((tmp_path, "it is a directory"), (pendulum / "y.npz", "cannot write --out")):
        assert export.main([str(pendulum), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and "observations" not in err[0], err


def test_export_parity_failure_exits_1_and_removes_the_file(zoo_sac, tmp_path, capsys):
    out = tmp_path / "s.npz"
    # float32 tanh differs from torch's by ~1e-7 A: a 1e-12 A tolerance must fail
    assert export.main([str(zoo_sac / f"{ENV}.zip"), "--out", str(out), "--tolerance", "1e-12"]) == 1
    assert "FAILED" in capsys.readouterr().out and not out.exists()


def _constant_policy(tmp_path, amps: float) -> Path:
    """An exported policy whose output is a constant current (zero weights, bias → ``amps``)."""
    d = ob.OBS_DIM
    y = float(ActionScaling().from_amps(np.array([amps]))[0])
    pol = ExportedPolicy([(np.zeros((1, d)), np.array([y]))], "tanh", np.zeros(d), np.ones(d), 10.0, 1e-8,
                         ActionScaling(), {"name": "const"})
    return pol.save(tmp_path / f"const{amps:g}A.npz")


def test_stalled_episode_is_marked_and_charged(tmp_path, capsys):
    stall = _constant_policy(tmp_path, 8.0)  # full current stalls the wheel on the slow 300 rpm test
    sc = PAPER_TESTS["paper-10kg-300rpm"]
    d, out = _evaluate_json(tmp_path, capsys, str(stall), "pid", suite=sc.name)
    rows = {r["policy"]: r for r in d["results"]}
    r = rows[stall.stem]
    assert r["stalled"] is True and rows["pid"]["stalled"] is False
    tr = rollout.run(load_policy(stall), sc, "rig", seed=0)
    assert tr.terminated and tr.t[-1] < sc.duration - 1.0
    uncharged = float(np.sum(np.abs(tr.speed - tr.target)) * 0.01)
    assert r["metrics"]["iae"] == pytest.approx(metrics.charged_iae(tr, sc.duration), rel=1e-12)
    assert r["metrics"]["iae"] > uncharged + 100.0  # the final error paid for the seconds after the stall
    lines = out.splitlines()
    marked = [ln for ln in lines if stall.stem[:14] in ln and ln.rstrip().endswith(("*", "stalled)"))]
    assert len(marked) >= 5  # Tables 2/3, response metrics, mean, worst, gain share
    assert not any(ln.rstrip().endswith("*") for ln in lines if ln.startswith(sc.name) and " pid " in ln)
    assert sum(ln.startswith("  * stalled") for ln in lines) == 4  # a footnote under every table with a stall
    summ = {s["policy"]: s for s in d["summary"]}
    assert summ[stall.stem]["stalled"] == 1 and summ["pid"]["stalled"] == 0
    # the share is the metrics.gain_share of the charged IAEs and the bound sampled like the roll-outs
    bound = targets.bound_iae(sc, "rig")
    assert summ[stall.stem]["gain_share"] == pytest.approx(
        metrics.gain_share(r["metrics"]["iae"], rows["pid"]["metrics"]["iae"], bound), rel=1e-12)
    assert summ[stall.stem]["gain_share"] < 0


def test_gain_share_definition():
    assert metrics.gain_share(7.0, 10.0, 4.0) == pytest.approx(0.5)
    assert metrics.gain_share(4.0, 10.0, 4.0) == 1.0 and metrics.gain_share(10.0, 10.0, 4.0) == 0.0
    assert metrics.gain_share(5.0, 4.0, 4.0) is None  # the PID at the bound: no gain to share
    assert metrics.gain_share(5.0, 10.0, None) is None
    assert metrics.mean_gain_share([7.0, 1.0, 3.0], [10.0, 2.0, 4.0], [4.0, None, 2.0]) == pytest.approx(0.5)


@pytest.mark.parametrize("algo", ["PPO", "TD3", "TQC"])
def test_other_actors_load_and_export(algo, tmp_path, capsys):
    """PPO on the raw ampere box and the other squashed actors: algorithm read from the zip, zoo-layout
    statistics, parity (untrained networks with their final layer scaled up, so the actions span the
    box and the clip or the tanh is exercised)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.sb3_policy import algo_class

    try:
        cls = algo_class(algo)
    except ValueError:
        pytest.skip("sb3-contrib not installed")
    torch.set_num_threads(1)
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(ENV)]))
    rng = np.random.default_rng(5)
    venv.obs_rms.mean = rng.uniform(-0.5, 0.5, ob.OBS_DIM)
    venv.obs_rms.var = rng.uniform(0.01, 2.0, ob.OBS_DIM)
    model = cls("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 32]}, device="cpu", seed=5)
    last = {"PPO": lambda: model.policy.action_net, "TQC": lambda: model.actor.mu,
            "TD3": lambda: model.actor.mu[-2]}[algo]()
    with torch.no_grad():
        # PPO's action_net starts at gain 0.01.  ×10 makes the squashed actors span 0-8 A (ptp 7.98 A); at ×30
        # the pre-tanh sums grew so large that float32 rounding alone reached the 1e-5 A parity tolerance
        # on some CPUs (1.0014e-5 at 4.3 A on one, below it on another): the test measured the BLAS, not the export
        last.weight.mul_(3000.0 if algo == "PPO" else 10.0)
    run = tmp_path / algo.lower() / f"{ENV}_1"
    (run / ENV).mkdir(parents=True)
    model.save(run / f"{ENV}.zip")
    venv.save(str(run / ENV / "vecnormalize.pkl"))
    pol = SB3Policy.load(run / f"{ENV}.zip")
    assert pol.algo == algo and np.array_equal(pol.obs_norm.obs_rms.var, venv.obs_rms.var)
    npz = tmp_path / "x.npz"
    assert export.main([str(run / f"{ENV}.zip"), "--out", str(npz)]) == 0
    exp = load_policy(npz)
    obs = export.random_observations(5000, seed=4)
    a, _ = exp.predict(obs)
    assert exp.output_map == ("amps" if algo == "PPO" else "tanh") and pol.scaling is None
    assert export.parity(pol, exp, obs) < 1e-5 and np.ptp(a) > 4.0


def _zoo_run_dir(tmp_path, model, hyperparams: dict) -> Path:
    """A zoo run directory as ExperimentManager writes it (config.yml: yaml.dump of an OrderedDict)."""
    from collections import OrderedDict

    import yaml

    run = tmp_path / "ppo" / f"{ENV}_1"
    (run / ENV).mkdir(parents=True)
    model.save(run / f"{ENV}.zip")
    (run / ENV / "config.yml").write_text(yaml.dump(OrderedDict(sorted(hyperparams.items()))))
    return run


def test_zoo_rescale_action_wrapper_and_foreign_wrappers(tmp_path, capsys):
    """The zoo's ``env_wrapper: RescaleAction(-1, 1)`` (its advice for PPO) maps back onto [0, 8] A;
    a wrapper that changes the observation is refused in one line."""
    import gymnasium as gym
    import torch
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    model = PPO("MlpPolicy", RescaleAction(gym.make(ENV), np.float32(-1.0), np.float32(1.0)), n_steps=8, batch_size=8, device="cpu", seed=3)
    with torch.no_grad():
        model.policy.action_net.weight.mul_(300.0)  # actions across the whole box, both clips hit
    wrap = [{"gymnasium.wrappers.RescaleAction": {"min_action": -1.0, "max_action": 1.0}}]
    run = _zoo_run_dir(tmp_path, model, {"normalize": False, "env_wrapper": wrap, "n_timesteps": 1000.0})
    pol = SB3Policy.load(run / f"{ENV}.zip")  # normalize: false in config.yml: raw observations, no warning
    assert pol.obs_norm is None and pol.scaling == ActionScaling(0.0, 8.0)
    obs = export.random_observations(2000, seed=2)
    y, _ = model.predict(obs, deterministic=True)
    a, _ = pol.predict(obs)
    np.testing.assert_allclose(a, 4.0 * (np.clip(y, -1, 1) + 1.0), atol=1e-6)
    assert a.min() == 0.0 and a.max() == 8.0
    assert export.main([str(run / f"{ENV}.zip"), "--out", str(tmp_path / "r.npz")]) == 0
    capsys.readouterr()
    other = _zoo_run_dir(tmp_path / "b", model, {"normalize": False, "env_wrapper": ["rl_zoo3.wrappers.TimeFeatureWrapper"]})
    with pytest.raises(SystemExit):
        evaluate.main(["--policy", str(other / f"{ENV}.zip"), "--suite", TEST, "--no-plots", "--no-bound"])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "TimeFeatureWrapper" in err[0], err


def test_zoo_road_model_with_a_frame_stack_acts_as_sb3_runs_it(tmp_path, capsys):
    """A zoo PPO on MRBrakeRoad-v0 with the zoo's frame_stack and RescaleAction to [-1, 1]:
    evaluate.py --suite road scores it, acting step for step as SB3 does behind the zoo's own
    VecNormalize + VecFrameStack, through gymnasium's own action map."""
    import gymnasium as gym
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

    from baselines.abs import make_road_policy
    from mrb_gym.road_presets import get_road_preset

    road = "MRBrakeRoad-v0"
    conf = tmp_path / "road.yml"
    conf.write_text(f"{road}:\n  n_envs: 2\n  n_timesteps: 1024\n  policy: MlpPolicy\n  n_steps: 256\n"
                    "  batch_size: 128\n  n_epochs: 1\n  normalize: true\n  frame_stack: 2\n"
                    "  env_wrapper:\n    - gymnasium.wrappers.RescaleAction:\n        min_action: -1.0\n"
                    "        max_action: 1.0\n")
    run = _zoo_train("ppo", tmp_path / "zoo", "--eval-freq", "-1", env_id=road, conf=conf)
    model_zip = run / f"{road}.zip"
    label, pol = make_road_policy(str(model_zip), "vehicle")
    # the map onto the vehicle brake's driver limit, read from the registered id's preset
    i_max = float(np.max(get_road_preset("vehicle").brake.i_max))
    assert label == f"ppo:{road}" and pol.frame_stack == 2 and pol.scaling == ActionScaling(0.0, i_max)
    model = PPO.load(model_zip, device="cpu")
    make = lambda: RescaleAction(gym.make(road, surface="wet-asphalt", v0=20.0), np.float32(-1.0), np.float32(1.0))  # noqa: E731
    norm = VecNormalize.load(str(run / road / "vecnormalize.pkl"), DummyVecEnv([make]))
    norm.training = norm.norm_reward = False
    venv, rescale = VecFrameStack(norm, 2), make().action
    stacked, start, acts = venv.reset(), np.ones(1, dtype=bool), []
    for _ in range(60):
        y, _ = model.predict(stacked, deterministic=True)
        a, _ = pol.predict(norm.get_original_obs(), episode_start=start)
        acts.append(float(a[0, 0]))
        assert acts[-1] == pytest.approx(float(rescale(y[0])[0]), abs=1e-4)
        stacked, _, done, _ = venv.step(y)
        start = done
    assert np.ptp(acts) > 0.01 and 0.0 < np.mean(acts) < i_max  # a comparison off the box's edges
    # the whole suite runs through evaluate.py, labelled by algorithm and file
    out = tmp_path / "road.json"
    assert evaluate.main(["--suite", "road", "--policy", str(model_zip), "--no-plots", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert {r["policy"] for r in d["results"]} == {label}
    # a road model is no rig policy, and the rig's error says where it belongs
    with pytest.raises(ValueError, match="--suite road"):
        SB3Policy.load(model_zip)
    # agents.export writes it with its stack, parity checked over whole episodes against SB3
    capsys.readouterr()
    npz = tmp_path / "road.npz"
    assert export.main([str(model_zip), "--out", str(npz), "--samples", "500"]) == 0
    line = capsys.readouterr().out
    assert "10 random road episodes of 50 periods, a stack of 2" in line and line.rstrip().endswith("ok")
    back = load_policy(npz)
    assert back.frame_stack == 2 and back.scaling == pol.scaling
    obs = export.random_road_observations(20, 3, seed=1)
    for t in range(20):
        start = np.full(3, t == 0)
        np.testing.assert_array_equal(back.predict(obs[t], episode_start=start)[0],
                                      pol.predict(obs[t], episode_start=start)[0])


def test_rig_model_on_the_road_is_refused_in_one_line(zoo_ppo):
    from baselines.abs import make_road_policy

    with pytest.raises(ValueError, match=r"unreadable policy file: .*road observations have shape \(7,\)"):
        make_road_policy(str(zoo_ppo / f"{ENV}.zip"), "vehicle")


def test_the_zoo_road_entry_trains_and_scores_on_the_road(tmp_path, capsys):
    """configs/zoo/ppo.yml's MRBrakeRoad-v0 entry (shortened by the zoo's own -params): the zoo trains
    with its 5 s TimeLimit, RescaleAction and a 4-frame stack, and evaluate.py scores the model on named
    road stops, the TimeLimit passed over (it changes neither the observation nor the action map)."""
    road = "MRBrakeRoad-v0"
    run = _zoo_train("ppo", tmp_path / "zoo", "-n", "1024", "--eval-freq", "-1", "-params", "n_envs:2",
                     "n_steps:256", "batch_size:256", env_id=road)
    from baselines.abs import make_road_policy

    label, pol = make_road_policy(str(run / f"{road}.zip"), "vehicle")
    assert label == f"ppo:{road}" and pol.frame_stack == 4
    out = tmp_path / "r.json"
    assert evaluate.main(["--suite", "snow-14,dry-asphalt>ice-8", "--policy", str(run / f"{road}.zip"),
                          "--no-plots", "--json", str(out)]) == 0
    assert [r["scenario"] for r in json.loads(out.read_text())["results"]] == ["snow-14", "dry-asphalt>ice-8"]
