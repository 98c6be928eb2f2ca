"""The values PPO, its policy network and VecNormalize take, checked alike for the rig and the road
configs (``agents.rig_train.check_config``, ``agents.road_train.check_road_config``).

Each of these, unchecked, either trained silently on something else (a learning rate of 0, a
negative gradient clip or value weight, an observation clip of 0, which feeds
the network zeros) or failed after the run had started (a NaN ``log_std_init``). The task-specific
keys (env, reward, train) stay with their task.
"""

from __future__ import annotations

from typing import Any

#: SB3 PPO's n_steps, for a rig config that leaves it out (its [ppo] falls back to PPO's own)
_SB3_N_STEPS = 2048
#: policy.activation values (the exporter writes both)
ACTIVATIONS = ("tanh", "relu")
#: log std of the initial exploration noise: exp(-20) is no noise, exp(5) ≈ 150 action ranges
LOG_STD_RANGE = (-20.0, 5.0)


def check_net_arch(name: str, v: Any) -> None:
    """A non-empty list of layer widths >= 1."""
    if not (isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in v)):
        raise ValueError(f"{name} must be a non-empty list of layer widths >= 1, got {v!r}")


def check_schedule(name: str, v: Any) -> None:
    """A learning rate or clip range: a number > 0 or ``"lin_<number>"`` (``agents.schedules``)."""
    from agents.schedules import schedule
    from mrb_gym.validation import check_number

    if not isinstance(v, str):
        check_number(name, v, 0.0, lo_open=True)
    try:
        schedule(v)
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None


def check_ppo_values(cfg: dict[str, dict[str, Any]], n_envs: int) -> None:
    """[ppo], [policy] and [normalize] of a config whose types are already checked (and its schedules,
    by ``check_schedule``): ValueError, one line."""
    from mrb_gym.validation import check_number

    ppo, pol, nz = cfg["ppo"], cfg["policy"], cfg["normalize"]
    for k in ("ent_coef", "vf_coef"):
        if k in ppo:
            check_number(f"ppo.{k}", ppo[k], 0.0)
    if "max_grad_norm" in ppo:
        check_number("ppo.max_grad_norm", ppo["max_grad_norm"], 0.0, lo_open=True)
    if ppo.get("target_kl") is not None:
        check_number("ppo.target_kl", ppo["target_kl"], 0.0, lo_open=True)
    n_steps = ppo.get("n_steps", _SB3_N_STEPS)
    if n_steps * n_envs < 2:  # PPO's advantage normalization needs two samples (SB3 asserts it mid-setup)
        raise ValueError(f"ppo.n_steps × env.n_envs = {n_steps} × {n_envs} must be at least 2 samples per update")
    # a batch_size above the rollout is SB3's warned case (one minibatch of the whole rollout), left to it:
    # refusing it would refuse every quick run with a few envs
    check_net_arch("policy.net_arch", pol["net_arch"])
    if pol["activation"] not in ACTIVATIONS:
        raise ValueError(f"policy.activation must be 'tanh' or 'relu', got {pol['activation']!r}")
    check_number("policy.log_std_init", pol["log_std_init"], *LOG_STD_RANGE)
    for k in ("clip_obs", "clip_reward"):
        if k in nz:
            check_number(f"normalize.{k}", nz[k], 0.0, lo_open=True)
