"""Env throughput against gymnasium's Pendulum-v1, measured in the same run.

    python benchmarks/env_speed.py [--seconds 2]

Prints steps/s of every registered id (mrb_gym.ENV_IDS and MRBrakeRoad-v0) through gym.make
and of gym.make("Pendulum-v1") (all with their registered wrappers, all stepping through the same
kind of pre-drawn random actions, so the sampler's cost, about 18 µs a call, does not blur the
env cost; resets included), each id's ratio to Pendulum, and env-steps/s of the numpy vector env
at n = 1, 64, 1024, 4096 for the cheapest id (MRBrake-v0) and for what training uses
(MRBrakeRandomized-v0: noise and randomization on), and at n = 4096 their ratio to gymnasium's
numpy CartPole-v1 vector env in the same run.  It imports mrb_gym from this checkout.
``--best-of K`` adds each id's ratio of its best 1000-step chunk to Pendulum's over K interleaved
rounds, a figure that holds on a machine busy with other work (the medians do not).
Targets (2-core machine): every id's ratio >= 1; >= 12 M env-steps/s at n = 4096 with noise and
randomization on.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # time this checkout, not an installed copy
import mrb_gym  # noqa: E402  (registers the ids)

#: the vector envs' peer, timed in the same run: gymnasium's own numpy CartPole vector env (four
#: states, one Euler step: a floor for any numpy vector env's per-step overhead on this machine)
PEER_VECTOR = "CartPole-v1"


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


def best_chunk_ratios(ids: list[str], rounds: int) -> dict[str, float]:
    """Each id's best 1000-step rate over ``rounds`` interleaved chunks, over Pendulum-v1's: on a
    machine shared with other work the fastest chunk is the one least disturbed by it."""
    envs = {}
    for i in ids + ["Pendulum-v1"]:
        env = gym.make(i)
        env.reset(seed=0)
        env.action_space.seed(0)
        envs[i] = (env, [env.action_space.sample() for _ in range(1000)])
    best = dict.fromkeys(envs, 0.0)
    for _ in range(rounds):
        for i, (env, actions) in envs.items():
            t0 = time.perf_counter()
            for a in actions:
                _, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset()
            best[i] = max(best[i], len(actions) / (time.perf_counter() - t0))
    return {i: best[i] / best["Pendulum-v1"] for i in ids}


def render_ms(frames: int = 50, env_id: str = "MRBrake-v0", steps: int = 1999, **kwargs) -> float:
    """Median ms per ``render()`` frame after ``steps`` steps at 3 A (a full 20 s episode's trace by
    default: what a video records last)."""
    env = gym.make(env_id, render_mode="rgb_array", **(kwargs or {"scenario": "paper-10kg-300rpm"}))
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.array([3.0], np.float32))
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        env.render()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def vector_rate(env_id: str, n_envs: int, seconds: float) -> float:
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    if env_id == PEER_VECTOR:  # discrete: push left or right
        a = rng.integers(0, 2, n_envs)
    else:
        a = rng.uniform(0, 8, (n_envs, 1)).astype(np.float32)
    t0 = time.perf_counter()  # warm-up: half a second, so the first restarts' one-off costs (numba's
    while time.perf_counter() - t0 < 0.5:  # cache loads) fall outside the timed window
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
    ap.add_argument("--repeats", type=int, default=3, help="measurements per env (the median is printed)")
    ap.add_argument("--best-of", type=int, default=0, metavar="K",
                    help="also print each id's ratio of best 1000-step chunks over K interleaved rounds")
    a = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"numpy {np.__version__}, gymnasium {gym.__version__}; mrb_gym from {Path(mrb_gym.__file__).parent}")
    # interleave the measurements so machine load hits every env alike; the ratio of medians
    ids = list(mrb_gym.ENV_IDS) + list(mrb_gym.ROAD_ENV_IDS)
    rates: dict[str, list[float]] = {i: [] for i in ids + ["Pendulum-v1"]}
    for _ in range(a.repeats):
        for i in rates:
            rates[i].append(single_rate(i, a.seconds))
    p = float(np.median(rates["Pendulum-v1"]))
    print(f"single env  Pendulum-v1            {p:10.0f} steps/s")
    for i in ids:
        o = float(np.median(rates[i]))
        print(f"single env  {i:22s} {o:10.0f} steps/s   ratio {o / p:.2f} (target >= 1)")
    if a.best_of > 0:
        for i, r in best_chunk_ratios(ids, a.best_of).items():
            print(f"single env  {i:22s} best of {a.best_of} chunks: ratio {r:.2f} (target >= 1)")
    frame = render_ms()
    print(f"render      MRBrake-v0 rgb_array, 2000 samples drawn   {frame:8.2f} ms/frame (target <= 20 ms)")
    # the road stop: dry asphalt to ice from 14 m/s at 3 A, 1679 periods to the stop
    frame = render_ms(env_id="MRBrakeRoad-v0", steps=1678, surface="dry-asphalt>ice", v0=14.0, noise=False)
    print(f"render      MRBrakeRoad-v0 rgb_array, 1679 samples drawn {frame:6.2f} ms/frame")
    peer = float(np.median([vector_rate(PEER_VECTOR, 4096, a.seconds) for _ in range(a.repeats)]))
    print(f"vector env  {PEER_VECTOR:22s} n =  4096  {peer / 1e6:8.2f} M env-steps/s   (gymnasium's numpy vector env)")
    for env_id in ("MRBrake-v0", "MRBrakeRandomized-v0"):
        for n in (1, 64, 1024, 4096):
            r = float(np.median([vector_rate(env_id, n, a.seconds) for _ in range(a.repeats if n == 4096 else 1)]))
            extra = f"   {r / peer:.3f}x {PEER_VECTOR}; target >= 12 M: {r / 12e6:.2f}x" if n == 4096 else ""
            print(f"vector env  {env_id:22s} n = {n:5d}  {r / 1e6:8.2f} M env-steps/s{extra}")

if __name__ == "__main__":
    main()
