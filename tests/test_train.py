"""train.py: a short smoke run that saves, reloads and evaluates; config handling; determinism."""
from __future__ import annotations

import json

import numpy as np
import pytest

import train
from agents.exported import load_policy
from agents.sb3_policy import SB3Policy

SMOKE = ["--total-timesteps", "4096", "--n-envs", "8", "--eval-freq", "2048", "--checkpoint-freq", "2048",
         "--no-progress-bar"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return train.train(train.parse_args(SMOKE + ["--out", str(out), "--seed", "5"]))


def test_smoke_run_writes_everything(run_dir):
    for f in ("model.zip", "vecnormalize.pkl", "best_model.zip", "best_vecnormalize.pkl", "ppo_mrbrake.npz",
              "config.json", "versions.json", "evaluations.json", "summary.json"):
        assert (run_dir / f).is_file(), f
    assert list((run_dir / "checkpoints").glob("ppo_*_steps.zip"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["config"]["train"]["total_timesteps"] == 4096 and cfg["config"]["env"]["n_envs"] == 8
    assert cfg["config"]["env"]["randomize"] is True and cfg["config"]["env"]["noise"] is True
    v = json.loads((run_dir / "versions.json").read_text())
    assert {"torch", "stable_baselines3", "gymnasium", "numpy", "mrb_gym"} <= set(v)
    evals = json.loads((run_dir / "evaluations.json").read_text())
    assert len(evals) >= 2 and all(np.isfinite(e["mean_iae"]) for e in evals)


def test_reload_and_evaluate(run_dir):
    sb3 = SB3Policy.load(run_dir / "best_model.zip", run_dir / "best_vecnormalize.pkl")
    exp = load_policy(run_dir / "ppo_mrbrake.npz")
    obs = np.random.default_rng(0).uniform(0, 1, (256, 7)).astype(np.float32)
    assert np.max(np.abs(sb3.predict(obs)[0] - exp.predict(obs)[0])) < 1e-5
    res = train.evaluate_paper_tests(exp, presets=("rig",))
    assert np.isfinite(res["mean_iae"]) and res["mean_iae"] > 0


def test_same_seed_same_result(run_dir, tmp_path):
    again = train.train(train.parse_args(SMOKE + ["--out", str(tmp_path), "--seed", "5", "--no-tensorboard"]))
    a, b = load_policy(run_dir / "ppo_mrbrake.npz"), load_policy(again / "ppo_mrbrake.npz")
    for (Wa, ba), (Wb, bb) in zip(a.weights, b.weights):
        np.testing.assert_array_equal(Wa, Wb)
        np.testing.assert_array_equal(ba, bb)
    other = train.train(train.parse_args(SMOKE + ["--out", str(tmp_path), "--seed", "6", "--no-tensorboard"]))
    c = load_policy(other / "ppo_mrbrake.npz")
    assert not np.array_equal(a.weights[0][0], c.weights[0][0])


def test_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[env]\nn_envs = 2\n")
    with pytest.raises(ValueError, match="bad.toml"):
        train.load_config(bad)
    with pytest.raises(ValueError, match="not found"):
        train.load_config(tmp_path / "nope.toml")
