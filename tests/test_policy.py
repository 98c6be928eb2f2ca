"""The shared policy resolver used by evaluate.py, the rig loop and the benchmarks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mrb_gym.envs import MRBrakeEnv
from mrb_gym.policy import POLICY_NAMES, Policy, make_policy

ROAD_EXPORT = Path(__file__).resolve().parents[1] / "agents" / "pretrained" / "road_vehicle.npz"


@pytest.mark.parametrize("name", POLICY_NAMES)
def test_every_name_resolves_to_a_policy_that_acts_in_amperes(name):
    label, pol = make_policy(name, "rig", dt=0.01)
    assert label == name and isinstance(pol, Policy)
    env = MRBrakeEnv(preset="rig", scenario="paper-10kg-500rpm")
    obs, _ = env.reset(seed=0)
    pol.reset()
    for _ in range(50):
        a, _ = pol.predict(obs, episode_start=np.array([False]))
        a = np.asarray(a, dtype=float).reshape(-1)
        assert a.shape == (1,) and 0.0 <= a[0] <= 8.0
        obs, *_ = env.step(a.astype(np.float32))


@pytest.mark.parametrize("spec,msg", [("bogus", "unknown policy"), ("missing.npz", "no such file"),
                                      ("time-optimal", "a bound, not a policy"),
                                      ("slip-pi", "slip-pi is a road controller"),
                                      (str(ROAD_EXPORT), "a policy of the road task")])
def test_bad_names_and_files_are_one_line_errors(spec, msg):
    with pytest.raises(ValueError, match=msg) as e:
        make_policy(spec)
    assert "\n" not in str(e.value)


def test_truncated_policy_file_is_an_error(tmp_path):
    f = tmp_path / "cut.npz"
    f.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="unreadable policy file"):
        make_policy(str(f))


def test_a_learned_policy_runs_only_at_the_period_it_was_trained_at(tmp_path):
    """The shipped policies (rig and road) are refused at another period, in one line naming both
    rates; designed controllers are built for any period; a file that does not state its period
    (an outside model's export) is not held to one."""
    from agents.exported import TRAINING_PERIOD, load_policy
    from mrb_gym.road_presets import get_road_preset

    for spec, preset in (("pretrained", "rig"), ("agents/pretrained/ppo_mrbrake_rig_dr.npz", "rig"),
                         ("pretrained", get_road_preset("vehicle"))):
        spec = spec if spec == "pretrained" else str(Path(__file__).resolve().parents[1] / spec)
        assert make_policy(spec, preset, dt=TRAINING_PERIOD)[1].control_period == TRAINING_PERIOD
        with pytest.raises(ValueError, match=r"trained to act every 0.01 s \(100 Hz\), asked to act every "
                                             r"0.02 s \(50 Hz\)") as e:
            make_policy(spec, preset, dt=0.02)
        assert "\n" not in str(e.value)
    for name, preset in (("pid", "rig"), ("slip-pi", get_road_preset("vehicle"))):
        make_policy(name, preset, dt=0.02)
    pol = load_policy(ROAD_EXPORT)
    pol.metadata = {"algo": "PPO"}  # as agents.export writes for a zoo model: no project config
    assert pol.control_period is None
    pol.metadata = {"control_period_s": 0.005}
    assert pol.control_period == 0.005
