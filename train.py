"""Train PPO on the batched MR-brake sim and export a torch-free policy.

    python train.py                                   # PPO from scratch (rig preset), no teacher
    python train.py --total-timesteps 200000 --seed 3 --out runs
    python train.py --preset paper                    # the paper's near-ideal actuator (one policy per actuator)
    python train.py --warm-start lead-pi              # behaviour-clone the LeadPI teacher first (DAgger), then PPO
    python train.py --config configs/ppo.toml --n-envs 32

Writes ``OUT/<run_name>/``: ``model.zip`` + ``vecnormalize.pkl`` (final), ``best_model.zip`` +
``best_vecnormalize.pkl`` (lowest IAE on the paper's six tests, or with ``train.select_on =
"validation"`` the highest gain share on the validation suite), ``ppo_mrbrake.npz`` (the best model,
exported: ``agents.exported.load_policy``), ``checkpoints/``, ``tb/`` (TensorBoard), ``config.json``,
``versions.json``, ``evaluations.json`` (paper-test IAE per evaluation, with the paper PID's, and the
validation suite's gain share and worst dip) and
``learning_curve.png`` (that IAE against env steps) and ``action_scaling.json`` (the policy's
[-1, 1] -> A map, which ``SB3Policy.load`` applies to the run's ``.zip`` models).
"""
from __future__ import annotations

# the rig task's training lives in agents.rig_train (sweep.py runs it too); these names are this
# command's public surface
from agents.rig_train import (  # noqa: F401
    DEFAULT_CONFIG,
    VALIDATION_SEED,
    Args,
    check,
    check_config,
    evaluate_paper_tests,
    load_config,
    make_env,
    make_teacher,
    parse_args,
    plot_learning_curve,
    resolve_config,
    schedule,
    selection_score,
    train,
    train_presets,
    versions,
)


def main(argv: list[str] | None = None) -> None:
    from mrb_gym.validation import fail

    args = parse_args(argv)
    if args.sweep or args.address:
        from sweep import main as sweep_main

        raise SystemExit(sweep_main(args))
    from agents.road_train import is_road_config, run_from_cli

    if is_road_config(args.config):  # the road task (configs/ppo_road.toml): agents.road_train
        run_from_cli(args, versions)
        return
    try:
        check(args)
    except ValueError as e:
        fail("train.py", e)
    train(args)


if __name__ == "__main__":
    main()
