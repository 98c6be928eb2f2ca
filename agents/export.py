"""Export a stable-baselines3 model to the torch-free policy file, with parity checked.

    python -m agents.export logs/ppo/MRBrakeRig-v0_1/MRBrakeRig-v0.zip --out policy.npz
    python -m agents.export runs/ppo_rig-random-dr_s0/best_model.zip --out policy.npz
    python -m agents.export model.zip --vecnormalize stats.pkl --out policy.npz

PPO, SAC, TD3 and TQC (sb3-contrib) ``MlpPolicy`` models, from train.py, rl-baselines3-zoo or any
SB3 ``save``: the VecNormalize statistics are found beside the model as ``evaluate.py --policy``
finds them (``agents.sb3_policy.find_vecnormalize``) and the action map is the one the model was
trained with.  The written file is loaded back and compared with SB3's
``predict(deterministic=True)`` on random observations drawn over the observation box; the
largest deviation in A is printed, and above ``--tolerance`` the file is removed and the exit
status is 1.  Bad input (unreadable or foreign model, bad statistics) prints one line, exit 2.

A model trained on ``MRBrakeRoad-v0`` (7·k observation entries: a stack of k) is exported with its
stack (``agents.sb3_policy.load_road``), and the parity check runs episodes of random observations
through both: SB3's side normalizes each and stacks the last k as ``VecFrameStack`` does (zeros
before the first), the export keeps its own stack.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mrb_gym.envs import observation as ob

PROG = "python -m agents.export"
TOLERANCE = 1e-5  # A: float32 inference differs from torch's by ~1e-7 A; anything larger is a bug


def _over_box(low: np.ndarray, high: np.ndarray, shape: tuple, seed: int) -> np.ndarray:
    """float32 draws of ``shape`` (…, len(low)) uniform over [low − 1, high + 1]: the box, 1 beyond
    each end (the normalization clip is exercised too)."""
    return np.random.default_rng(seed).uniform(low - 1.0, high + 1.0, shape).astype(np.float32)


def random_observations(n: int, seed: int = 0) -> np.ndarray:
    """(n, 8) float32 observations over the observation box, 1 beyond each end."""
    return _over_box(ob.LOW, ob.HIGH, (n, ob.OBS_DIM), seed)


def parity(reference, exported, obs: np.ndarray) -> float:
    """A, the largest |exported − reference| action over ``obs`` (both ``Policy`` objects)."""
    a_ref, _ = reference.predict(obs, deterministic=True)
    a_exp, _ = exported.predict(obs, deterministic=True)
    return float(np.max(np.abs(np.asarray(a_exp, np.float64) - np.asarray(a_ref, np.float64))))


def random_road_observations(steps: int, rows: int, seed: int = 0) -> np.ndarray:
    """(steps, rows, 7) float32 road observations over the road observation box, 1 beyond each
    end: ``rows`` episodes of ``steps`` periods."""
    from mrb_gym.envs.road import HIGH, LOW

    return _over_box(LOW, HIGH, (steps, rows, LOW.size), seed)


def road_parity(model, norm, scaling, exported, obs: np.ndarray, k: int) -> float:
    """A, the largest |exported − SB3| action over episodes ``obs`` (steps, rows, 7) of a road model
    that sees a stack of k observations: SB3 gets each period's normalized observations stacked as
    ``VecFrameStack(VecNormalize(env), k)`` gives them (zeros before the episode's first)."""
    steps, rows, d = obs.shape
    stack = np.zeros((rows, k * d), np.float32)
    worst = 0.0
    for t in range(steps):
        x = norm.normalize_obs(obs[t]) if norm is not None else obs[t]
        stack = np.concatenate([stack[:, d:], x], axis=1)
        y, _ = model.predict(stack, deterministic=True)
        ref = scaling.to_amps(y) if scaling is not None else np.asarray(y, np.float32)
        a, _ = exported.predict(obs[t], episode_start=np.full(rows, t == 0))
        worst = max(worst, float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(ref, np.float64).reshape(-1, 1)))))
    return worst


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="SB3 model .zip (PPO, SAC, TD3, TQC)")
    ap.add_argument("--out", required=True, help="policy file to write (.npz)")
    ap.add_argument("--vecnormalize", default="auto", metavar="PKL|auto|none",
                    help="VecNormalize statistics: auto (found beside the model, default), none, or a .pkl path")
    ap.add_argument("--samples", type=int, default=10_000, help="random observations of the parity check")
    ap.add_argument("--seed", type=int, default=0, help="seed of the parity observations")
    ap.add_argument("--tolerance", type=float, default=TOLERANCE, help="A, largest allowed parity deviation")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    import torch

    from mrb_gym.validation import check_output_file

    from . import exported
    from .sb3_policy import SB3Policy, is_road_model, load_model, road_parts

    torch.set_num_threads(1)
    try:
        if a.samples < 1:
            raise ValueError(f"--samples must be >= 1, got {a.samples}")
        if not (a.tolerance > 0):
            raise ValueError(f"--tolerance must be > 0 A, got {a.tolerance}")
        check_output_file(a.out, "--out")  # before the model is read: a bad path costs nothing
        vn = None if a.vecnormalize == "none" else a.vecnormalize
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            loaded = load_model(Path(a.model))  # read once: its observation size says which task
            if is_road_model(loaded[0]):
                from mrb_gym.road_presets import get_road_preset

                # the default map of a bare Box(-1, 1) zip: the registered road id's preset's driver
                i_max = get_road_preset("vehicle").i_max
                model, algo, norm, scaling, k = road_parts(a.model, i_max, vn, loaded=loaded)
                ref = None
            else:
                ref = SB3Policy.load(a.model, vn, loaded=loaded)
                model, algo, norm, scaling, k = ref.model, ref.algo, ref.obs_norm, ref.scaling, 1
        for w in caught:
            print(f"{PROG}: warning: {w.message}", file=sys.stderr)
        meta = {"name": algo.lower() if ref is None else ref.name.split(":")[0], "source": str(a.model),
                "algo": algo, "versions": _versions()}
        pol = exported.from_sb3(model, norm, scaling, meta, frame_stack=k,
                                accel_filter=1.0 if ref is None else ref.accel_filter)
        out = pol.save(a.out)
    except (ValueError, OSError) as e:
        print(f"{PROG}: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    back = exported.load_policy(out)
    if ref is None:  # a road model: episodes of 50 periods, as many as --samples fills
        rows = max(1, a.samples // 50)
        delta = road_parity(model, norm, scaling, back, random_road_observations(50, rows, a.seed), k)
        what = f"{rows} random road episodes of 50 periods, a stack of {k}"
    else:
        delta = parity(ref, back, random_observations(a.samples, a.seed))
        what = f"{a.samples} random observations"
    verdict = "ok" if delta <= a.tolerance else "FAILED"
    print(f"{algo} {a.model} -> {out} (output map {back.output_map}, "
          f"{'normalized obs' if norm is not None else 'raw obs'}): parity over {what} "
          f"max |delta| = {delta:.3g} A (tolerance {a.tolerance:g} A) {verdict}")
    if delta > a.tolerance:
        Path(out).unlink(missing_ok=True)
        return 1
    return 0


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    return {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "numpy": np.__version__}


if __name__ == "__main__":
    sys.exit(main())
