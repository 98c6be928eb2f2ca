"""Per-call inference time at batch 1: exported numpy policy vs the SB3 ``predict`` it came from.

    python benchmarks/policy_inference.py                       # pretrained file + an SB3 model of the same shape
    python benchmarks/policy_inference.py --run runs/ppo_rig-random-dr_s0   # the run's best model and its export
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np


def median_us(fn, obs: np.ndarray, repeats: int) -> float:
    """Median wall time of ``fn(obs[k])`` in µs over ``repeats`` calls (after a warm-up)."""
    for k in range(100):
        fn(obs[k % len(obs)])
    t = np.empty(repeats)
    for k in range(repeats):
        o = obs[k % len(obs)]
        t0 = time.perf_counter()
        fn(o)
        t[k] = time.perf_counter() - t0
    return float(np.median(t) * 1e6)


def main(argv: list[str] | None = None) -> None:
    import torch

    from agents.exported import PRETRAINED, from_sb3, load_policy
    from agents.sb3_policy import SB3Policy
    from mrb_gym.envs import observation as ob

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, help="train.py run dir (best_model.zip, best_vecnormalize.pkl)")
    ap.add_argument("--repeats", type=int, default=5000)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    obs = np.random.default_rng(0).uniform(ob.LOW, ob.HIGH, (1000, ob.OBS_DIM)).astype(np.float32)
    if a.run:
        sb3 = SB3Policy.load(a.run / "best_model.zip", a.run / "best_vecnormalize.pkl")
        exp = from_sb3(sb3.model, sb3.obs_norm, sb3.scaling)
    else:
        # no run at hand: an untrained SB3 PPO with the pretrained file's architecture times the same
        from stable_baselines3 import PPO

        from agents.scaling import NormalizedActionVecEnv
        from agents.vec_env import make_sb3_vec_env

        exp = load_policy(PRETRAINED["rig"])
        width = [W.shape[0] for W, _ in exp.weights[:-1]]
        act = torch.nn.Tanh if exp.activation == "tanh" else torch.nn.ReLU
        model = PPO("MlpPolicy", NormalizedActionVecEnv(make_sb3_vec_env(1, seed=0)), device="cpu",
                    policy_kwargs=dict(net_arch=dict(pi=width, vf=width), activation_fn=act))
        sb3 = SB3Policy(model)
    t_np = median_us(lambda o: exp.predict(o), obs, a.repeats)
    t_sb3 = median_us(lambda o: sb3.predict(o), obs, a.repeats)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}, torch threads 1")
    print(f"exported numpy policy  median {t_np:8.1f} us/call (batch 1)  target < 50 us: "
          f"{'met' if t_np < 50 else 'NOT met'}")
    print(f"SB3 predict (adapter)  median {t_sb3:8.1f} us/call (batch 1)  ratio {t_sb3 / t_np:.1f}x")


if __name__ == "__main__":
    main()
