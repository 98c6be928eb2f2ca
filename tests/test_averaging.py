"""agents.averaging: the weight average that ``[train] policy_ema`` judges and ships."""
from __future__ import annotations

import re

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import train  # noqa: E402
from agents.averaging import PolicyAverage, average_callback  # noqa: E402
from agents.exported import load_policy  # noqa: E402
from agents.sb3_policy import SB3Policy  # noqa: E402


def _weights(module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in module.state_dict().items() if v.is_floating_point()}


def test_the_average_follows_the_ramped_recursion_and_is_swapped_in_and_out():
    net = torch.nn.Linear(3, 2)
    values = [1.0, 2.0, -4.0, 0.5, 3.0]
    with torch.no_grad():
        net.weight.fill_(values[0])
        net.bias.fill_(-values[0])
    avg = PolicyAverage(net, decay=0.6)
    want = values[0]
    for t, c in enumerate(values[1:]):
        with torch.no_grad():
            net.weight.fill_(c)
            net.bias.fill_(-c)
        d = min(0.6, (1 + t) / (10 + t))  # ramps up: 0.1, 2/11, 3/12, 0.6 caps it from t = 5 on
        assert avg.rate() == pytest.approx(d)
        avg.update(net)
        want = d * want + (1 - d) * c
    np.testing.assert_allclose(avg.avg["weight"].numpy(), want, rtol=1e-6)
    np.testing.assert_allclose(avg.avg["bias"].numpy(), -want, rtol=1e-6)
    with avg.applied(net):
        np.testing.assert_allclose(net.weight.detach().numpy(), want, rtol=1e-6)
    np.testing.assert_array_equal(net.weight.detach().numpy(), values[-1])  # its own weights are back
    with pytest.raises(ValueError, match="policy_ema must be in"):
        PolicyAverage(net, 1.0)


def test_the_callback_averages_once_per_ppo_update(tmp_path):
    """In SB3's loop the average takes one step per PPO update, of the weights that update left."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    cfg = train.load_config(train.DEFAULT_CONFIG)
    env = train.make_env(cfg | {"env": cfg["env"] | {"n_envs": 2}}, seed=0)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    avg = PolicyAverage(model.policy, decay=0.5)
    seen = []

    class Record(BaseCallback):
        def _on_rollout_start(self) -> None:
            seen.append(_weights(self.model.policy))

        def _on_step(self) -> bool:
            return True

    model.learn(3 * 64, callback=[average_callback(avg), Record()])
    assert avg.updates == 2  # the third update ran after the last rollout: ``sync`` takes it in
    avg.sync(model)
    avg.sync(model)  # nothing new: no step
    assert avg.updates == 3
    after = seen[1:] + [_weights(model.policy)]  # the weights after updates 1, 2 and 3
    for k, got in avg.avg.items():
        want = seen[0][k]
        for t, w in enumerate(after):
            d = min(0.5, (1 + t) / (10 + t))
            want = d * want + (1 - d) * w[k]
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-7)
    assert not np.allclose(avg.avg["action_net.weight"].numpy(), after[-1]["action_net.weight"])


def test_a_run_with_policy_ema_ships_the_average(tmp_path):
    """train.py with policy_ema: the exported file is the averaged actor (not the raw final one), and the
    best zip holds the same weights (evaluate.py scores it alike); model.zip keeps the raw weights."""
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import PAPER_TESTS

    text = train.DEFAULT_CONFIG.read_text()
    text, n = re.subn(r"^policy_ema = [^#\n]*", "policy_ema = 0.9 ", text, count=1, flags=re.M)
    assert n == 1
    cfg_path = tmp_path / "ema.toml"
    cfg_path.write_text(text)
    def args(config, out):
        return ["--config", str(config), "--total-timesteps", "6144", "--n-envs", "8", "--eval-freq", "0",
                "--checkpoint-freq", "0", "--validation-episodes", "0", "--no-tensorboard", "--no-progress-bar",
                "--out", str(out), "--seed", "1"]

    run = train.train(train.parse_args(args(cfg_path, tmp_path)))
    exp = load_policy(run / "ppo_mrbrake.npz")
    raw = SB3Policy.load(run / "model.zip")
    raw_w = raw.model.policy.action_net.weight.detach().numpy()  # (1, 64), as the export stores it
    assert exp.weights[-1][0].shape == raw_w.shape and not np.allclose(exp.weights[-1][0], raw_w)
    # without the average the same run ships the raw weights, which are the averaged run's model.zip
    text0 = text.replace("policy_ema = 0.9 ", "policy_ema = 0.0 ")
    (tmp_path / "plain.toml").write_text(text0)
    plain = train.train(train.parse_args(args(tmp_path / "plain.toml", tmp_path / "plain")))
    test = [PAPER_TESTS["paper-10kg-300rpm"]]
    a = run_suite(load_policy(plain / "ppo_mrbrake.npz"), test, preset="rig", seed=0)[0]
    b = run_suite(raw, test, preset="rig", seed=0)[0]
    np.testing.assert_allclose(a.command, b.command, atol=1e-4)  # training itself is unchanged by the average


def test_a_road_run_with_policy_ema_ships_the_average(tmp_path):
    """configs/ppo_road.toml takes the same key: the road export is the averaged actor, model.zip the raw one."""
    from stable_baselines3 import PPO

    text = (train.DEFAULT_CONFIG.parent / "ppo_road.toml").read_text()
    for key, val in (("n_envs", "4"), ("n_steps", "64"), ("batch_size", "128"), ("eval_freq", "100000"),
                     ("policy_ema", "0.9")):
        text, n = re.subn(rf"^{key} = [^#\n]*", f"{key} = {val} ", text, count=1, flags=re.M)
        assert n == 1, key
    cfg = tmp_path / "road.toml"
    cfg.write_text(text)
    train.main(["--config", str(cfg), "--total-timesteps", "768", "--out", str(tmp_path), "--seed", "2",
                "--no-progress-bar"])
    run = tmp_path / "ppo_road-vehicle_s2"
    pol = load_policy(run / "road_vehicle.npz")  # only the final evaluation: 3 updates averaged
    raw = PPO.load(run / "model.zip", device="cpu").policy.action_net.weight.detach().numpy()
    best = PPO.load(run / "best_model.zip", device="cpu").policy.action_net.weight.detach().numpy()
    assert pol.weights[-1][0].shape == raw.shape and not np.allclose(pol.weights[-1][0], raw)
    np.testing.assert_allclose(pol.weights[-1][0], best, rtol=1e-6)  # the best zip holds the same average
    bad = text.replace("policy_ema = 0.9 ", "policy_ema = 1.5 ")
    cfg.write_text(bad)
    with pytest.raises(SystemExit):
        train.main(["--config", str(cfg), "--out", str(tmp_path / "bad"), "--no-progress-bar"])
