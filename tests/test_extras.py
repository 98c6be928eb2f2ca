"""The core install needs no training stack: with torch, stable-baselines3 and TensorBoard made
unimportable, evaluate.py runs the shipped .npz policy and the rig adapter and identification import."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: A meta-path finder that refuses the [train] extra's packages, as an install without them would.
BLOCK = """
import sys
class _NoTraining:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"torch", "stable_baselines3", "sb3_contrib", "tensorboard"}:
            raise ImportError(f"{name} is not installed (blocked by the test)")
sys.meta_path.insert(0, _NoTraining())
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_the_block_works():
    p = _run("import torch")
    assert p.returncode != 0 and "blocked by the test" in p.stderr


def test_evaluate_runs_an_exported_policy_without_torch():
    p = _run("import runpy; sys.argv = ['evaluate.py', '--suite', 'paper-10kg-700rpm', '--policy', 'pid', "
             "'--policy', 'pretrained', '--policy', 'agents/pretrained/ppo_mrbrake_rig.npz', '--no-plots', "
             "'--no-bound']; runpy.run_path('evaluate.py', run_name='__main__')")
    assert p.returncode == 0, p.stderr
    assert "pretrained" in p.stdout and "ppo_mrbrake_rig" in p.stdout


def test_core_rig_adapter_and_identification_import_without_torch():
    p = _run("import mrb_gym, mrb_gym.envs, mrb_gym.bounds, mrb_gym.rollout, baselines, agents.exported, "
             "agents.teacher, hw_adapter.loop, hw_adapter.emulator, mrb_gym.identify, mrb_gym.identify.cli; "
             "from mrb_gym.policy import POLICY_NAMES, make_policy; "
             "[make_policy(n, 'rig') for n in POLICY_NAMES]; print('ok')")
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
