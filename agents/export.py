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


def random_observations(n: int, seed: int = 0) -> np.ndarray:
    """(n, 8) float32 observations uniform over the observation box, 1 beyond each end (the
    normalization clip is exercised too)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(ob.LOW - 1.0, ob.HIGH + 1.0, (n, ob.OBS_DIM)).astype(np.float32)


def parity(reference, exported, obs: np.ndarray) -> float:
    """A, the largest |exported − reference| action over ``obs`` (both ``Policy`` objects)."""
    a_ref, _ = reference.predict(obs, deterministic=True)
    a_exp, _ = exported.predict(obs, deterministic=True)
    return float(np.max(np.abs(np.asarray(a_exp, np.float64) - np.asarray(a_ref, np.float64))))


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

    from . import exported
    from .sb3_policy import SB3Policy

    torch.set_num_threads(1)
    try:
        if a.samples < 1:
            raise ValueError(f"--samples must be >= 1, got {a.samples}")
        if not (a.tolerance > 0):
            raise ValueError(f"--tolerance must be > 0 A, got {a.tolerance}")
        vn = None if a.vecnormalize == "none" else a.vecnormalize
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            ref = SB3Policy.load(a.model, vn)
        for w in caught:
            print(f"{PROG}: warning: {w.message}", file=sys.stderr)
        meta = {"name": ref.name.split(":")[0], "source": str(a.model), "algo": ref.algo,
                "versions": _versions()}
        pol = exported.from_sb3(ref.model, ref.obs_norm, ref.scaling, meta)
        out = pol.save(a.out)
    except (ValueError, OSError) as e:
        print(f"{PROG}: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    back = exported.load_policy(out)
    delta = parity(ref, back, random_observations(a.samples, a.seed))
    verdict = "ok" if delta <= a.tolerance else "FAILED"
    print(f"{ref.algo} {a.model} -> {out} (output map {back.output_map}, "
          f"{'normalized obs' if ref.obs_norm is not None else 'raw obs'}): parity over {a.samples} random "
          f"observations max |delta| = {delta:.3g} A (tolerance {a.tolerance:g} A) {verdict}")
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
