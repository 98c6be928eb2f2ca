"""Env throughput against gymnasium's Pendulum-v1, measured in the same run.

    python benchmarks/env_speed.py [--seconds 2]

Prints steps/s of gym.make("MRBrake-v0") and gym.make("Pendulum-v1") (both with their
registered wrappers, both stepping through the same kind of pre-drawn random actions, so
the sampler's cost, about 18 µs a call, does not blur the env cost; resets included), their ratio, and
env-steps/s of the numpy vector env at n = 1, 64, 1024, 4096.
Targets (2-core machine): ratio >= 1; >= 10 M env-steps/s at n = 4096.
"""
from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np

import mrb_gym  # noqa: F401  (registers the ids)


def single_rate(env_id: str, seconds: float) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]
    for a in actions[:200]:  # warm-up
        env.step(a)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        n += 1000
    return n / (time.perf_counter() - t0)


def vector_rate(n_envs: int, seconds: float) -> float:
    venv = gym.make_vec("MRBrake-v0", num_envs=n_envs, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 8, (n_envs, 1)).astype(np.float32)
    for _ in range(20):
        venv.step(a)
    k, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(20):
            venv.step(a)
        k += 20
    return k * n_envs / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=2.0, help="time per measurement, s")
    a = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"numpy {np.__version__}, gymnasium {gym.__version__}")
    # interleave the two single-env measurements so machine load hits both alike
    ours, pend = [], []
    for _ in range(3):
        ours.append(single_rate("MRBrake-v0", a.seconds))
        pend.append(single_rate("Pendulum-v1", a.seconds))
    o, p = float(np.median(ours)), float(np.median(pend))
    print(f"single env  MRBrake-v0 {o:10.0f} steps/s   Pendulum-v1 {p:10.0f} steps/s   ratio {o / p:.2f} (target >= 1)")
    for n in (1, 64, 1024, 4096):
        r = vector_rate(n, a.seconds)
        extra = f"   (target >= 10 M at n = 4096: {r / 1e7:.2f}x)" if n == 4096 else ""
        print(f"vector env  n = {n:5d}  {r / 1e6:8.2f} M env-steps/s{extra}")


if __name__ == "__main__":
    main()
