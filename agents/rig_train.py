"""Rig-task training: PPO (stable-baselines3) on the batched MR-brake sim, optionally after cloning
a teacher, judged on the paper's tests (and a validation suite) and exported torch-free.

``train.py`` is its command line (and dispatches road configs to ``agents.road_train`` and
``--sweep`` to ``sweep.py``); ``sweep.py`` runs these functions in its trials.  What a run writes:
``train.py``'s docstring and docs/training.md.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.schedules import schedule
from mrb_gym.fileio import read_toml

ROOT = Path(__file__).resolve().parents[1]  # the checkout
DEFAULT_CONFIG = ROOT / "configs" / "ppo.toml"
PAPER_CONFIG = ROOT / "configs" / "ppo_paper.toml"  # the default for the paper's actuator (default_config)


@dataclass
class Args:
    """Command-line arguments (everything else lives in the config file)."""

    config: str = field(default=str(DEFAULT_CONFIG), metadata={
        "help": "TOML file of hyperparameters (default: configs/ppo.toml, or configs/ppo_paper.toml when "
                "--preset names only actuators nearest the paper's)"})
    total_timesteps: int | None = field(default=None, metadata={"help": "env steps to train (config: train.total_timesteps)"})
    seed: int = field(default=0, metadata={"help": "seed of the envs, the network init and PPO's sampling"})
    n_envs: int | None = field(default=None, metadata={"help": "parallel sims (config: env.n_envs)"})
    preset: str | None = field(default=None, metadata={
        "help": "preset name or plant-parameter JSON (e.g. from mrb_gym.identify) for the sims and the "
                "evaluations; comma-separated for several (config: env.preset)"})
    out: str = field(default="runs", metadata={"help": "output directory; the run goes to OUT/<run_name>"})
    run_name: str | None = field(default=None, metadata={"help": "default: ppo_<env>_s<seed>"})
    warm_start: str | None = field(default=None, metadata={
        "help": "none (PPO from a random initialisation) or a teacher to behaviour-clone first: lead-pi or pid "
                "(config: train.warm_start, default none)"})
    init_from: str | None = field(default=None, metadata={
        "help": "go on training a PPO model instead of starting from a random one: a train.py run directory "
                "(its best_model.zip) or a model .zip with its VecNormalize beside it (config: train.init_from)"})
    progress_bar: bool = field(default=True, metadata={"help": "show a progress bar (tqdm/rich)"})
    tensorboard: bool = field(default=True, metadata={"help": "write TensorBoard logs to RUN/tb"})
    eval_freq: int | None = field(default=None, metadata={"help": "env steps between evaluations (config: train.eval_freq; 0: off)"})
    checkpoint_freq: int | None = field(default=None, metadata={"help": "env steps between checkpoints (config: train.checkpoint_freq; 0: off)"})
    validation_episodes: int | None = field(default=None, metadata={
        "help": "random scenarios of the validation suite judged at every evaluation (config: "
                "train.validation_episodes; 0: off)"})
    force: bool = field(default=False, metadata={
        "help": "replace an existing run directory OUT/<run_name> (its files are deleted first); "
                "without it an existing, non-empty run directory is an error"})
    sweep: str | None = field(default=None, metadata={"help": "run a Ray Tune study of this sweep file instead (sweep.py, docs/sweep.md)"})
    address: str | None = field(default=None, metadata={"help": "with --sweep: join this Ray cluster ('auto', ray://HOST:10001); default: Ray on this machine"})


def parse_args(argv: list[str] | None = None) -> Args:
    """Parse ``argv`` into ``Args`` (one flag per field, ``--no-<flag>`` for booleans)."""
    from mrb_gym.validation import OneLineParser

    p = OneLineParser(prog="train.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in (bool, "bool"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=f.metadata["help"])
        else:
            typ = int if "int" in str(f.type) else str
            p.add_argument(flag, type=typ, default=None if f.name == "config" else f.default, help=f.metadata["help"])
    args = Args(**vars(p.parse_args(argv)))
    if args.config is None:
        args.config = str(default_config(args.preset))
    return args


def default_config(preset: str | None) -> Path:
    """The config a run takes without ``--config``: ``configs/ppo_paper.toml`` when every preset of
    ``--preset`` has an actuator nearest the paper's (``presets.nearest_builtin``; the exploration
    and the hold's shaping there are tuned for its 0.015 s lag, docs/training.md round 7), else
    ``configs/ppo.toml``.  A preset that does not load leaves the default, for ``check`` to report."""
    from mrb_gym.presets import nearest_builtin

    names = [x.strip() for x in (preset or "").split(",") if x.strip()]
    try:
        if names and all(nearest_builtin(n) == "paper" for n in names):
            return PAPER_CONFIG
    except (ValueError, OSError):
        pass
    return DEFAULT_CONFIG


_SECTIONS = {"env", "reward", "ppo", "policy", "normalize", "bc", "train"}


def load_config(path: str | Path) -> dict[str, dict[str, Any]]:
    """The TOML config as nested dicts; unknown or missing sections are an error naming the file."""
    p = Path(path)
    cfg = read_toml(p, "config")
    if set(cfg) != _SECTIONS:
        from mrb_gym.validation import nearest

        odd = sorted(set(cfg) - _SECTIONS)
        hint = f" (unknown [{odd[0]}]{nearest(odd[0], _SECTIONS)})" if odd else ""
        raise ValueError(f"{p}: sections must be {sorted(_SECTIONS)}, got {sorted(cfg)}{hint}")
    for sec in _SECTIONS:
        if not isinstance(cfg[sec], dict):
            raise ValueError(f"{p}: {sec} must be a [{sec}] table, got {cfg[sec]!r}")
    return cfg


#: (section, key) -> (CLI flag or None, lowest, highest) for the counts and rates of the config.
RANGES: dict[tuple[str, str], tuple[str | None, int | float, int | float | None]] = {
    ("env", "n_envs"): ("--n-envs", 1, 4096),
    ("train", "total_timesteps"): ("--total-timesteps", 1, None),
    ("train", "eval_freq"): ("--eval-freq", 0, None),
    ("train", "checkpoint_freq"): ("--checkpoint-freq", 0, None),
    ("train", "validation_episodes"): ("--validation-episodes", 0, 1000),
    ("train", "validation_seed"): (None, 0, None),
    ("train", "select_max_dip"): (None, 0.0, 1.0),
    ("train", "policy_ema"): (None, 0.0, 0.9999),
    ("ppo", "n_steps"): (None, 1, None),
    ("ppo", "batch_size"): (None, 2, None),
    ("ppo", "n_epochs"): (None, 1, None),
    ("ppo", "gamma"): (None, 0.0, 1.0),
    ("ppo", "gae_lambda"): (None, 0.0, 1.0),
    ("ppo", "sde_sample_freq"): (None, -1, None),
    ("bc", "steps_per_env"): (None, 1, None),
    ("bc", "dagger_rounds"): (None, 0, 100),
    ("bc", "epochs"): (None, 1, None),
    ("bc", "round_epochs"): (None, 1, None),
    ("bc", "batch_size"): (None, 1, None),
    ("bc", "critic_warmup_steps"): (None, 0, None),
}


#: Keys of the default config that the code reads with a default of its own.
_OPTIONAL = {"dagger_rounds", "explore_std", "hold_weight", "round_epochs", "teacher_params",
             "freeze_obs_after_bc", "warm_start", "validation_episodes", "validation_seed", "select_on",
             "accel_filter", "load_distribution", "select_max_dip", "policy_ema", "init_from"}
#: ``train.select_on``: what picks the shipped checkpoint (``make_eval_callback``).
SELECT_ON = ("paper", "validation")
#: Keys that take a number or a ``"lin_<number>"`` schedule (``schedule``).
_SCHEDULES = {("ppo", "learning_rate"), ("ppo", "clip_range"), ("bc", "ppo_learning_rate")}


def _valid_keys(sec: str, default: dict) -> set[str]:
    """Keys a config section may hold: the default config's, plus the fields of what the section
    configures where that is a dataclass or PPO itself (so every PPO keyword is allowed)."""
    from dataclasses import fields

    from mrb_gym.envs.core import RewardConfig

    keys = set(default.get(sec, {}))
    if sec == "reward":
        keys |= {f.name for f in fields(RewardConfig)}
    elif sec == "ppo":
        import inspect

        from stable_baselines3 import PPO

        keys |= set(inspect.signature(PPO.__init__).parameters) - {
            "self", "policy", "env", "seed", "device", "verbose", "tensorboard_log", "policy_kwargs",
            "_init_setup_model"}
    elif sec == "train":
        keys.add("seed")
    return keys


def _check_entry(sec: str, k: str, v: Any, like: Any, source: str) -> None:
    """One config value: the special keys by their own rule, the rest by the default's type."""
    from dataclasses import fields

    from agents.config_checks import check_net_arch, check_schedule
    from agents.teacher import LeadPI
    from mrb_gym.envs.core import Randomization
    from mrb_gym.validation import check_keys, check_like, check_number, check_switch_or_fields

    name = f"{sec}.{k}"
    if (sec, k) == ("env", "preset"):
        if not (isinstance(v, str) or isinstance(v, list) and v and all(isinstance(x, str) for x in v)):
            raise ValueError(f"{name} must be a preset name or file, or a non-empty list of them, got {v!r}")
    elif (sec, k) == ("env", "randomize"):
        check_switch_or_fields(name, v, Randomization, source)
    elif (sec, k) == ("bc", "teacher_params"):
        check_keys(f"{source} [bc.teacher_params]", v, {f.name for f in fields(LeadPI)} - {"name", "i_max"})
    elif (sec, k) == ("policy", "net_arch"):
        check_net_arch(name, v)
    elif (sec, k) in _SCHEDULES:
        check_schedule(name, v)
    elif (sec, k) == ("train", "init_from"):
        if not isinstance(v, str):
            raise ValueError(f"{name} must be a path (a run directory or a model .zip; \"\": none), got {v!r}")
    elif like is not None:
        check_like(name, v, like)
    elif sec == "reward":
        check_number(name, v, 0.0)


def check_config(cfg: dict, source: str = "config") -> None:
    """Keys (unknown ones named, with the nearest valid key), types (those of the default
    config) and ranges (``RANGES``) of a resolved config; ValueError with one line."""
    from agents.config_checks import LOG_STD_RANGE, check_ppo_values
    from mrb_gym.scenarios import RandomScenarioSampler
    from mrb_gym.validation import check_int, check_keys, check_number

    default = load_config(DEFAULT_CONFIG)
    for sec in sorted(_SECTIONS):
        body = cfg[sec]
        check_keys(f"{source} [{sec}]", body, _valid_keys(sec, default))
        if sec not in ("reward", "ppo"):  # those two fall back to RewardConfig's and PPO's defaults
            missing = sorted(set(default[sec]) - set(body) - _OPTIONAL)
            if missing:
                raise ValueError(f"{source} [{sec}]: missing key {missing[0]!r}")
        for k, v in body.items():
            _check_entry(sec, k, v, default.get(sec, {}).get(k), source)
            if (sec, k) in RANGES:
                flag, lo, hi = RANGES[(sec, k)]
                label = f"{flag} ({sec}.{k})" if flag else f"{sec}.{k}"
                (check_int if isinstance(lo, int) else check_number)(label, v, lo, hi)
    env = cfg["env"]
    if "accel_filter" in env:
        check_number("env.accel_filter", env["accel_filter"], 0.0, 1.0, lo_open=True)
    dist = env.get("load_distribution", "uniform")
    try:  # the sampler's own check, named as the config's key
        RandomScenarioSampler(load_distribution=dist)
    except ValueError as e:
        raise ValueError(f"env.{e}") from None
    if dist != "uniform" and env["scenario"] != "random":
        raise ValueError(f"env.load_distribution = {dist!r} applies to scenario = 'random' only, "
                         f"not {env['scenario']!r}")
    tr = cfg["train"]
    if tr.get("select_on", "paper") not in SELECT_ON:
        raise ValueError(f"train.select_on must be one of {list(SELECT_ON)}, got {tr['select_on']!r}")
    if tr.get("select_on") == "validation" and not tr.get("validation_episodes"):
        raise ValueError("train.select_on = 'validation' needs train.validation_episodes >= 1 (or --validation-episodes)")
    check_ppo_values(cfg, int(cfg["env"]["n_envs"]))
    if "ppo_log_std_init" in cfg["bc"]:
        check_number("bc.ppo_log_std_init", cfg["bc"]["ppo_log_std_init"], *LOG_STD_RANGE)
    n, presets = cfg["env"]["n_envs"], train_presets(cfg)
    if n % len(presets):
        raise ValueError(f"--n-envs (env.n_envs) = {n} must be a multiple of the {len(presets)} presets {list(presets)}")


def run_dir_for(args: Args, cfg: dict) -> Path:
    """``OUT/<run_name>``: the run name defaults to ``ppo_<presets>-<scenario>[-dr][-ft]_s<seed>`` (``-ft``: it
    goes on from ``train.init_from``, so it does not take the name of the run it starts from)."""
    env_id = "+".join(Path(p).stem for p in train_presets(cfg)) + f"-{Path(str(cfg['env']['scenario'])).stem}" + (
        "-dr" if cfg["env"]["randomize"] else "") + ("-ft" if cfg["train"].get("init_from") else "")
    return Path(args.out) / (args.run_name or f"ppo_{env_id}_s{args.seed}")


def resolve_config(args: Args) -> dict[str, dict[str, Any]]:
    """Config file with the CLI overrides applied (this is what gets written beside the model)."""
    cfg = load_config(args.config)
    for sec, key, val in (("train", "total_timesteps", args.total_timesteps), ("env", "n_envs", args.n_envs),
                          ("train", "warm_start", args.warm_start), ("train", "init_from", args.init_from),
                          ("train", "eval_freq", args.eval_freq), ("train", "checkpoint_freq", args.checkpoint_freq),
                          ("train", "validation_episodes", args.validation_episodes)):
        if val is not None:
            cfg[sec][key] = val
    if args.preset:
        parts = [x.strip() for x in args.preset.split(",") if x.strip()]
        cfg["env"]["preset"] = parts[0] if len(parts) == 1 else parts
    cfg["train"]["seed"] = args.seed
    ws = cfg["train"].get("warm_start", "none")
    if ws not in WARM_STARTS:
        raise ValueError(f"warm start must be one of {list(WARM_STARTS)}, got {ws!r}")
    cfg["train"]["warm_start"] = ws
    return cfg


#: Seed of the validation suite: not one of the suites the docs report (0-3), so selecting on it
#: does not tune on a reported figure.
VALIDATION_SEED = 100

#: ``--warm-start`` values: none (PPO from scratch, the default) or a teacher to clone first.
WARM_STARTS = ("none", "lead-pi", "pid")


def warm_start_teacher(cfg: dict) -> str | None:
    """The teacher the run clones before PPO (None: PPO from a random initialisation)."""
    ws = cfg["train"]["warm_start"]
    return None if ws == "none" else ws


def init_model_path(cfg: dict) -> Path | None:
    """The SB3 zip ``train.init_from`` names (None: a random initialisation): a run directory's
    ``best_model.zip`` (``model.zip`` if it has none), or the file itself."""
    src = cfg["train"].get("init_from", "")
    if not src:
        return None
    p = Path(src)
    if p.is_dir():
        for name in ("best_model.zip", "model.zip"):
            if (p / name).is_file():
                return p / name
        raise ValueError(f"train.init_from: {p} holds neither best_model.zip nor model.zip")
    if not p.is_file():
        raise ValueError(f"train.init_from: no such run directory or model file: {p}")
    return p


def load_init(cfg: dict, scaling) -> Any:
    """The model a run goes on training from (``agents.sb3_policy.SB3Policy``: weights, observation
    statistics, scaling and deceleration filter), checked against what this run builds: ValueError
    with one line if it is not a PPO model of the config's network acting through ``scaling``."""
    from agents.sb3_policy import SB3Policy

    mp = init_model_path(cfg)
    where = f"train.init_from ({mp})"
    if warm_start_teacher(cfg):
        raise ValueError(f"{where}: a run goes on from a model or clones a teacher, not both "
                         f"(warm start {warm_start_teacher(cfg)!r})")
    src = SB3Policy.load(mp, name=str(mp))
    check_start_acts(where, src.algo, src.scaling, scaling)
    if src.accel_filter != accel_filter(cfg):
        raise ValueError(f"{where}: trained behind env.accel_filter = {src.accel_filter:g}; "
                         f"this config has {accel_filter(cfg):g}")
    check_start_network(where, src.model, src.obs_norm, cfg)
    return src


def check_start_acts(where: str, algo: str, got, scaling) -> None:
    """A model to go on training (``train.init_from``, rig and road paths): PPO, acting through the action
    scaling ``got`` (None: in amperes) equal to this run's ``scaling``; else ValueError naming ``where``."""
    if algo != "PPO":
        raise ValueError(f"{where}: a {algo} model; train.py goes on training PPO models only")
    if got is None or (got.low, got.high) != (scaling.low, scaling.high):
        span = "amperes" if got is None else f"[{got.low:g}, {got.high:g}] A"
        raise ValueError(f"{where}: the model acts over {span}; this run's action spans "
                         f"[{scaling.low:g}, {scaling.high:g}] A")


def check_start_network(where: str, model: Any, norm: Any, cfg: dict) -> None:
    """The same model's network is the config's (``net_arch``, ``activation``, ``use_sde``), and its
    VecNormalize statistics ``norm`` are there if ``normalize.norm_obs`` is on; else ValueError."""
    pol, want = model.policy, cfg["policy"]
    have = (list(pol.net_arch["pi"]), type(pol.activation_fn()).__name__.lower(), bool(model.use_sde))
    asked = (list(want["net_arch"]), want["activation"], bool(cfg["ppo"].get("use_sde", False)))
    if have != asked:
        raise ValueError(f"{where}: a policy of net_arch {have[0]}, {have[1]}, use_sde {have[2]}; "
                         f"this config asks for {asked[0]}, {asked[1]}, use_sde {asked[2]}")
    if norm is None and cfg["normalize"]["norm_obs"]:
        raise ValueError(f"{where}: no VecNormalize statistics beside the model, and normalize.norm_obs is on")


def accel_filter(cfg: dict) -> float:
    """β of the policy's deceleration filter (``env.accel_filter``; 1: the raw entry)."""
    return float(cfg["env"].get("accel_filter", 1.0))


def train_presets(cfg: dict) -> tuple[str, ...]:
    """The presets (names or parameter files) the sims run on, which are also the ones judged."""
    pr = cfg["env"]["preset"]
    return (pr,) if isinstance(pr, str) else tuple(pr)


def versions() -> dict[str, str]:
    """Versions of everything that shapes the result (written to versions.json)."""
    import gymnasium
    import stable_baselines3
    import torch

    import mrb_gym

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=ROOT, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {"python": sys.version.split()[0], "numpy": np.__version__, "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "mrb_gym": mrb_gym.__version__, "git_commit": commit or "unknown",
            "platform": platform.platform(), "processor": platform.processor() or platform.machine()}


def make_env(cfg: dict, seed: int):
    """The training VecEnv: batched sim(s) → [-1, 1] action rescale → VecNormalize.

    ``env.preset`` may be a list of presets: the ``n_envs`` sims are then split evenly among
    them (one ``BatchSim`` per preset, side by side in ``agents.mixed.ConcatVecEnv``).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.mixed import ConcatVecEnv
    from agents.scaling import ActionScaling, NormalizedActionVecEnv
    from agents.vec_env import DecelFilterVecEnv, make_sb3_vec_env
    from mrb_gym.envs.core import Randomization, RewardConfig
    from mrb_gym.scenarios import RandomScenarioSampler

    e = cfg["env"]
    presets = [e["preset"]] if isinstance(e["preset"], str) else list(e["preset"])
    n = int(e["n_envs"])
    if n < len(presets) or n % len(presets):
        raise ValueError(f"env.n_envs = {n} must be a positive multiple of the {len(presets)} presets {presets}")
    rnd = e["randomize"]
    rnd = Randomization(**rnd) if isinstance(rnd, dict) else bool(rnd)
    reward = RewardConfig(**cfg["reward"])
    dist = e.get("load_distribution", "uniform")
    sampler = None if dist == "uniform" else RandomScenarioSampler(load_distribution=dist)
    subs = [make_sb3_vec_env(n // len(presets), seed=seed + 1000 * k, preset=pr, scenario=e["scenario"], randomize=rnd,
                             noise=bool(e["noise"]), reward=reward, sampler=sampler)
            for k, pr in enumerate(presets)]
    venv = subs[0] if len(subs) == 1 else ConcatVecEnv(subs)
    beta = accel_filter(cfg)
    if beta < 1.0:  # the policy's preprocessing, exported with it (agents.exported)
        venv = DecelFilterVecEnv(venv, beta)
    # the network's [-1, 1] spans the driver's 0..i_max plus a margin at each end, which the
    # driver clips: full braking (and off) are then whole regions of the action, not one edge
    # that the Gaussian's deterministic mean must reach exactly (without it the mean braked at 6.5-7.8 A)
    box = venv.action_space
    m = float(e.get("action_margin", 0.0))
    venv = NormalizedActionVecEnv(venv, ActionScaling(float(box.low[0]) - m, float(box.high[0]) + m))
    nz = cfg["normalize"]
    return VecNormalize(venv, norm_obs=nz["norm_obs"], norm_reward=nz["norm_reward"], clip_obs=nz["clip_obs"],
                        clip_reward=nz["clip_reward"], gamma=cfg["ppo"]["gamma"])


def evaluate_paper_tests(policy, presets: tuple[str, ...] = ("paper", "rig"), seed: int = 0) -> dict[str, float]:
    """Charged IAE (rad, ∫|ω − ω_d| dt, a stall charged to the end) of ``policy`` on the paper's six
    tests under each preset (``mrb_gym.rollout.run_suite``'s seeding), plus the number of stalls.
    ``policy`` may be a ``make_policy`` name (``"pid"``): it is then designed for each preset, as
    evaluate.py designs it (the paper PID at that preset's i_max)."""
    from mrb_gym.policy import make_policy
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import PAPER_TESTS

    out: dict[str, float] = {}
    stalls = 0
    for preset in presets:
        pol = make_policy(policy, preset)[1] if isinstance(policy, str) else policy
        for tr in run_suite(pol, list(PAPER_TESTS.values()), preset=preset, seed=seed):
            out[f"{preset}/{tr.scenario}"] = tr.charged_iae
            stalls += int(tr.stalled)
    out["mean_iae"] = float(np.mean([v for k, v in out.items() if "/" in k]))
    out["stalls"] = float(stalls)
    return out


def validation_references(presets: tuple[str, ...], seed: int, episodes: int) -> dict[str, dict]:
    """Per preset: the validation suite (``episodes`` random scenarios of suite ``seed``: the training
    sampler's distribution, loads 5-20 kg included), the paper PID's charged IAE on each (rad) and
    the time-optimal bound of each (an error string where full current cannot hold the target), in
    the form ``targets.suite_gain_shares`` takes, so the share is evaluate.py's."""
    from mrb_gym.policy import make_policy
    from mrb_gym.rollout import run_suite
    from mrb_gym.scenarios import resolve_suite
    from mrb_gym.targets import suite_bounds

    scs = resolve_suite("random", seed=seed, episodes=episodes)
    refs = {}
    for preset in presets:
        pid = make_policy("pid", preset)[1]  # the reference evaluate.py's share uses
        refs[preset] = {"scenarios": scs, "bounds": suite_bounds(scs, preset),
                        "pid": {sc.name: tr.charged_iae for sc, tr in zip(scs, run_suite(pid, scs, preset=preset, seed=seed))}}
    return refs


def evaluate_validation(policy, refs: dict[str, dict], seed: int) -> dict[str, float]:
    """``policy`` on the validation suite of ``validation_references``: ``val_share`` (the share of
    the achievable gain over the paper PID, ``targets.suite_gain_shares``, mean over the presets),
    ``val_mean_iae`` (rad, charged), ``val_worst_dip`` (the largest fall below the target after
    first reaching it, a fraction of the target) and ``val_dips_over_1pct`` (scenarios above 1 %)."""
    from mrb_gym.metrics import DIP_LIMIT, dip, trace_metrics
    from mrb_gym.rollout import run_suite
    from mrb_gym.targets import suite_gain_shares

    shares, iae, dips = [], [], []
    for preset, r in refs.items():
        scs = r["scenarios"]
        trs = run_suite(policy, scs, preset=preset, seed=seed)
        got = {sc.name: tr.charged_iae for sc, tr in zip(scs, trs)}
        shares.append(suite_gain_shares({"policy": got, "pid": r["pid"]}, scs, preset, r["bounds"], seed=seed)["policy"])
        iae += got.values()
        dips += [dip(trace_metrics(tr), sc.final_target) for sc, tr in zip(scs, trs)]
    known = [g for g in shares if g is not None]
    return {"val_share": float(np.mean(known)) if known else float("nan"), "val_mean_iae": float(np.mean(iae)),
            "val_worst_dip": float(max(dips)), "val_dips_over_1pct": float(sum(d > DIP_LIMIT for d in dips))}


def make_teacher(name: str, bc: dict, i_max: float, presets: tuple[str, ...] = ("rig",)):
    """The behaviour-cloning teacher ``name`` (``--warm-start``): ``pid`` (the paper PID, stateful)
    or ``lead-pi`` (``agents.teacher.LeadPI``, stateless, with the gains for the training
    presets' actuator and ``[bc.teacher_params]`` on top)."""
    if name == "pid":
        from mrb_gym.policy import load_entry_point

        # by name, as the core finds controllers: agents and baselines are peers, neither imports the other's code
        return load_entry_point("baselines.pid:PaperPID")(i_max=i_max)
    if name == "lead-pi":
        from agents.teacher import LeadPI
        from mrb_gym.presets import nearest_builtin

        kinds = sorted({nearest_builtin(p) for p in presets})
        if len(kinds) > 1:
            raise ValueError(f"warm start lead-pi: presets {list(presets)} have different actuators ({kinds}); "
                             "its switch-off lead fits one, so train one policy per preset")
        return LeadPI.for_preset(kinds[0], i_max=i_max, **bc.get("teacher_params", {}))
    raise ValueError(f"warm start teacher must be 'pid' or 'lead-pi', got {name!r}")


def _actor_mean(pol, x):
    feat = pol.extract_features(x, pol.pi_features_extractor)
    return pol.action_net(pol.mlp_extractor.forward_actor(feat))


def warm_start(model, env, cfg: dict, seed: int) -> dict[str, float]:
    """Behaviour-clone a teacher controller into the actor before PPO (the ``[bc]`` config section).

    PPO from scratch spends minutes discovering "brake hard while too fast, let go at the
    target"; on 2 cores and 10 minutes that is most of the budget (an unwarmed 600k-step run
    still stalled 8 of 12 paper tests).  Cloning a controller gives a start that already brakes
    and holds; PPO then improves on it.  Rolling through ``env`` (a VecNormalize) also fills in
    the observation statistics the clone is trained on.

    Round 0 rolls the teacher out (with Gaussian exploration noise of ``explore_std`` A on the
    executed command, so the data also holds states just off its trajectory).  A stateless
    teacher (``lead-pi``) labels any state, so ``dagger_rounds`` further rounds roll out the
    *clone* (plus noise), label what it visits with the teacher and refit on everything (DAgger):
    the clone learns to recover from its own mistakes.  ``hold_weight`` up-weights samples near
    the target (|e| < 5 % of it), where a small fit error is a steady-state error.
    """
    import torch

    from mrb_gym.envs.observation import speeds_from_observation

    bc = cfg["bc"]
    venv = env.venv  # the [-1, 1] action wrapper; its scaling is the one exported
    scaling = venv.scaling
    teacher = make_teacher(warm_start_teacher(cfg), bc, scaling.high, train_presets(cfg))
    stateless = not hasattr(teacher, "_integ")
    rounds = 1 + (int(bc.get("dagger_rounds", 0)) if stateless else 0)
    rng = np.random.default_rng(seed)
    explore = float(bc.get("explore_std", 0.0))
    pol = model.policy
    params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
    opt = torch.optim.Adam(params, lr=float(bc["learning_rate"]))
    gen = torch.Generator().manual_seed(seed)
    bs = int(bc["batch_size"])
    obs_raw: list[np.ndarray] = []
    targets: list[np.ndarray] = []
    loss = torch.tensor(0.0)
    for rnd in range(rounds):
        raw = venv.reset()
        env.obs_rms.update(raw)
        teacher.reset()
        start = np.ones(venv.num_envs, dtype=bool)
        for _ in range(int(bc["steps_per_env"])):
            u, _ = teacher.predict(raw, episode_start=start)
            u = np.asarray(u, dtype=np.float64).reshape(-1, 1)
            y = scaling.from_amps(u)
            # saturated commands are pushed past ±1 so the clipped clone saturates exactly there too
            y = np.where(u >= scaling.high - 1e-6, 1.0 + bc["saturation_margin"], y)
            y = np.where(u <= scaling.low + 1e-6, -1.0 - bc["saturation_margin"], y)
            obs_raw.append(raw.copy())
            targets.append(y)
            if rnd == 0:
                act = u
            else:
                with torch.no_grad():
                    x = torch.as_tensor(env.normalize_obs(raw).astype(np.float32))
                    act = scaling.to_amps(np.clip(_actor_mean(pol, x).numpy(), -1.0, 1.0)).astype(np.float64)
            if explore > 0:
                # noise on a random half of the steps only, so clean trajectories stay in the data too
                act = act + explore * rng.standard_normal(act.shape) * (rng.random(act.shape) < 0.5)
            act = np.clip(act, scaling.low, scaling.high)
            raw, _, start, _ = venv.step(scaling.from_amps(act))
            env.obs_rms.update(raw)
        raw_all = np.concatenate(obs_raw)
        X = env.normalize_obs(raw_all).astype(np.float32)
        Y = np.concatenate(targets).astype(np.float32)
        _, wd, e = speeds_from_observation(raw_all)
        e_rel = np.abs(e) / np.maximum(wd, 1.0)
        W = np.where(e_rel < 0.05, float(bc.get("hold_weight", 1.0)), 1.0).astype(np.float32)
        Xt, Yt, Wt = torch.as_tensor(X), torch.as_tensor(Y), torch.as_tensor(W)
        epochs = int(bc["epochs"]) if rnd == rounds - 1 else int(bc.get("round_epochs", bc["epochs"]))
        for g in opt.param_groups:
            g["lr"] = float(bc["learning_rate"])
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs * ((len(Xt) + bs - 1) // bs)))
        for _ in range(epochs):
            perm = torch.randperm(len(Xt), generator=gen)
            for k in range(0, len(Xt), bs):
                idx = perm[k:k + bs]
                loss = torch.mean(Wt[idx, None] * (_actor_mean(pol, Xt[idx]) - Yt[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
    # PPO continues from fresh episodes; the VecNormalize reset also clears its return tracker
    env.reset()
    return {"bc_samples": float(len(X)), "bc_final_mse": float(loss.detach()), "bc_rounds": float(rounds)}


def selection_score(res: dict, select_on: str = "paper", max_dip: float = 1.0) -> float:
    """The evaluation ``res`` as a score to minimise when picking the shipped checkpoint.

    ``"paper"``: the paper-test mean IAE (rad), a stall counted as 10⁴ rad.  ``"validation"``: minus
    the validation gain share (a NaN share never wins); an evaluation that beats the PID (share > 0)
    with its worst validation dip within ``max_dip`` (fraction of the target) ranks above every other
    one.  (Without the share > 0 a run's first evaluations, which brake too little to dip, would win.)
    """
    if select_on == "paper":
        return res["mean_iae"] + 1e4 * res["stalls"]
    if not np.isfinite(res["val_share"]):
        return np.inf
    feasible = res["val_worst_dip"] <= max_dip and res["val_share"] > 0.0
    return -res["val_share"] + (0.0 if feasible else 1e6)  # shares are far below 1e6


def make_eval_callback(run_dir: Path, train_env, eval_freq: int, metadata: dict, on_eval=None, average=None):
    """Every ``eval_freq`` env steps: export the actor, run the paper tests (and, with
    ``train.validation_episodes``, the validation suite), keep the best: the lowest paper-test mean
    IAE, or with ``train.select_on = "validation"`` the highest validation gain share (among the
    evaluations whose worst validation dip is within ``train.select_max_dip``, if any are).

    ``on_eval(result, improved)``, if given, is called after each evaluation's files are written
    (the sweep reports to Ray Tune through it).  ``average`` (an ``agents.averaging.PolicyAverage``):
    the averaged weights are judged and, if kept, saved and exported instead of the raw ones."""
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.averaging import averaged
    from agents.exported import from_sb3

    class PaperTestEval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.best = np.inf
            self.best_res: dict = {}  # the evaluation of the kept checkpoint
            self.history: list[dict] = []
            self._next = eval_freq
            # the bar to clear: the paper PID on the same tests, presets and seeds
            self.pid = evaluate_paper_tests("pid", train_presets(metadata["config"]))
            tr = metadata["config"]["train"]
            self.val_seed, self.select_on = int(tr.get("validation_seed", VALIDATION_SEED)), tr.get("select_on", "paper")
            self.max_dip = float(tr.get("select_max_dip", 1.0))  # fraction of the target
            n_val = int(tr.get("validation_episodes", 0))
            self.val = validation_references(train_presets(metadata["config"]), self.val_seed, n_val) if n_val else None

        def _on_step(self) -> bool:
            if self.num_timesteps >= self._next:
                self._next += eval_freq
                self.evaluate()
            return True

        def evaluate(self) -> None:
            with averaged(average, self.model.policy):
                self._evaluate()

        def _evaluate(self) -> None:
            # the exported numpy policy is what ships, so it is what gets judged (and it is faster)
            pol = from_sb3(self.model, train_env, train_env.venv.scaling, metadata, accel_filter=accel_filter(metadata["config"]))
            res = evaluate_paper_tests(pol, train_presets(metadata["config"]))
            res["timesteps"] = self.num_timesteps
            res["tests_below_pid"] = float(sum(res[k] < v for k, v in self.pid.items() if "/" in k))
            if self.val is not None:
                res.update(evaluate_validation(pol, self.val, self.val_seed))
                self.logger.record("eval/val_share", res["val_share"])
                self.logger.record("eval/val_worst_dip_pct", 100.0 * res["val_worst_dip"])
            score = selection_score(res, self.select_on, self.max_dip)
            self.history.append(res)
            self.logger.record("eval/mean_iae", res["mean_iae"])
            self.logger.record("eval/pid_mean_iae", self.pid["mean_iae"])
            self.logger.record("eval/tests_below_pid", res["tests_below_pid"])
            self.logger.record("eval/stalls", res["stalls"])
            improved = score < self.best
            if improved:
                self.best, self.best_res = score, res
                self.model.save(run_dir / "best_model.zip")
                train_env.save(str(run_dir / "best_vecnormalize.pkl"))
                pol.save(run_dir / "ppo_mrbrake.npz")
            (run_dir / "evaluations.json").write_text(json.dumps(self.history, indent=1))
            plot_learning_curve({"policy (deterministic)": self.history}, self.pid, run_dir / "learning_curve.png")
            if on_eval is not None:
                on_eval(res, improved)

    return PaperTestEval()


def plot_learning_curve(curves: dict[str, list[dict]], pid: dict, path: Path, ymax: float | None = None) -> None:
    """PNG of the paper-test mean IAE (rad) against env steps, one line per ``{label: evaluations}``
    (a run's own, or several runs': ``scripts/plot_learning_curves.py``), with the paper PID's as a line;
    ``ymax`` (rad): the axis' top, default 1.6x the PID's."""
    from mrb_gym.plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    for label, h in curves.items():
        ax.plot([e["timesteps"] for e in h], [e["mean_iae"] for e in h], "o-", ms=3, label=label)
    ax.axhline(pid["mean_iae"], color="k", ls="--", label=f"paper PID {pid['mean_iae']:.1f} rad")
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean IAE, six paper tests [rad]")
    lowest = min(e["mean_iae"] for h in curves.values() for e in h)
    low = min(lowest, pid["mean_iae"])
    if ymax is None:
        ax.set_ylim(low * 0.97, pid["mean_iae"] * 1.6)
    else:  # a tenth of the span below the lowest point
        ax.set_ylim(low - 0.1 * (ymax - lowest), ymax)
    ax.legend(fontsize=7 if len(curves) > 2 else None)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def train(args: Args, on_eval=None) -> Path:
    """Run one training; returns the run directory (``on_eval``: see ``make_eval_callback``)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.utils import set_random_seed

    from agents.averaging import PolicyAverage, average_callback, averaged
    from agents.exported import from_sb3

    torch.set_num_threads(1)  # 2 shared cores; also part of run-to-run reproducibility
    set_random_seed(args.seed)
    from mrb_gym.validation import fresh_dir, prepare_dir

    cfg = resolve_config(args)
    run_dir = run_dir_for(args, cfg)
    run_name = run_dir.name
    prepare_dir(fresh_dir(run_dir, "run directory", force=args.force))  # no earlier run's files stay
    vers = versions()
    init = init_model_path(cfg)
    (run_dir / "config.json").write_text(json.dumps({"args": dataclasses.asdict(args), "config": cfg,
                                                     "warm_start": warm_start_teacher(cfg),
                                                     "init_from": None if init is None else str(init)}, indent=1))
    (run_dir / "versions.json").write_text(json.dumps(vers, indent=1))
    from agents.exported import TRAINING_PERIOD

    # the period the policy is trained to act at (the envs' default dt): hw_adapter refuses another --rate
    metadata = {"name": "ppo", "run_name": run_name, "config": cfg, "versions": vers,
                "control_period_s": TRAINING_PERIOD}

    env = make_env(cfg, args.seed)
    env.venv.scaling.save_beside(run_dir)
    pc, pol = dict(cfg["ppo"]), dict(cfg["policy"])
    if warm_start_teacher(cfg):
        # PPO after a clone refines it: a small step and little exploration (larger ones erased it)
        pc["learning_rate"] = cfg["bc"]["ppo_learning_rate"]
        pc["target_kl"] = cfg["bc"]["ppo_target_kl"]
        pol["log_std_init"] = cfg["bc"]["ppo_log_std_init"]
        pc["use_sde"] = False  # the clone's refinement was tuned with the plain Gaussian at that std
    for key in ("learning_rate", "clip_range"):
        pc[key] = schedule(pc[key])
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pol["activation"]]
    model = PPO("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0,
                tensorboard_log=str(run_dir / "tb") if args.tensorboard else None,
                policy_kwargs=dict(net_arch=dict(pi=list(pol["net_arch"]), vf=list(pol["net_arch"])),
                                   activation_fn=act, log_std_init=float(pol["log_std_init"])),
                **pc)
    n_envs = int(cfg["env"]["n_envs"])
    if init is not None:
        # go on from a trained model: its actor, critic, exploration std and statistics (the
        # return statistics too, so the critic's targets keep their scale)
        src = load_init(cfg, env.venv.scaling)
        try:
            model.policy.load_state_dict(src.model.policy.state_dict())
        except RuntimeError as e:  # a policy option load_init does not compare (torch lists every tensor)
            raise ValueError(f"train.init_from ({init}): its policy does not fit this config's: "
                             f"{str(e).splitlines()[-1].strip()}") from None
        if src.obs_norm is not None:
            env.obs_rms, env.ret_rms = copy.deepcopy(src.obs_norm.obs_rms), copy.deepcopy(src.obs_norm.ret_rms)
    t0 = time.perf_counter()
    teacher = warm_start_teacher(cfg)
    bc_info = warm_start(model, env, cfg, args.seed) if teacher else {}
    if teacher and cfg["normalize"].get("freeze_obs_after_bc", False):
        from agents.mixed import frozen_running_mean_std

        env.obs_rms = frozen_running_mean_std(env.obs_rms)
    callbacks = []
    average = None
    if float(cfg["train"].get("policy_ema", 0.0)) > 0:
        average = PolicyAverage(model.policy, float(cfg["train"]["policy_ema"]))
        callbacks.append(average_callback(average))
    evalcb = None
    if int(cfg["train"]["eval_freq"]) > 0:
        evalcb = make_eval_callback(run_dir, env, int(cfg["train"]["eval_freq"]), metadata, on_eval, average)
        callbacks.append(evalcb)
    if int(cfg["train"]["checkpoint_freq"]) > 0:
        callbacks.append(CheckpointCallback(max(int(cfg["train"]["checkpoint_freq"]) // n_envs, 1),
                                            str(run_dir / "checkpoints"), name_prefix="ppo",
                                            save_vecnormalize=True))
    total = int(cfg["train"]["total_timesteps"])
    warm = min(int(cfg["bc"]["critic_warmup_steps"]), total) if teacher else 0
    if warm:
        # a random critic's advantages would drag the cloned actor off; let the critic learn the
        # clone's values first (frozen actor tensors get no gradient, so Adam leaves them alone)
        actor = [*model.policy.mlp_extractor.policy_net.parameters(), *model.policy.action_net.parameters(),
                 model.policy.log_std]
        for prm in actor:
            prm.requires_grad_(False)
        model.learn(warm, callback=CallbackList(callbacks), progress_bar=args.progress_bar, tb_log_name="ppo")
        for prm in actor:
            prm.requires_grad_(True)
    model.learn(total - warm, callback=CallbackList(callbacks), progress_bar=args.progress_bar,
                tb_log_name="ppo", reset_num_timesteps=not warm)
    wall = time.perf_counter() - t0
    model.save(run_dir / "model.zip")  # the raw weights (the ones that learn on, if training goes on)
    env.save(str(run_dir / "vecnormalize.pkl"))
    if average is not None:
        average.sync(model)  # the last update came after the last rollout
    if evalcb is not None:
        evalcb.evaluate()  # the final model competes for "best" too
    else:
        with averaged(average, model.policy):
            from_sb3(model, env, env.venv.scaling, metadata, accel_filter=accel_filter(cfg)).save(run_dir / "ppo_mrbrake.npz")
    summary = {"wall_time_s": wall, "total_timesteps": int(model.num_timesteps),
               "steps_per_s": model.num_timesteps / wall,
               "best_mean_iae": None if evalcb is None else evalcb.best_res.get("mean_iae"),
               "best_val_share": None if evalcb is None else evalcb.best_res.get("val_share"),
               "selected_on": None if evalcb is None else evalcb.select_on,
               "pid_mean_iae": None if evalcb is None else evalcb.pid["mean_iae"], **bc_info}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"trained {model.num_timesteps} steps in {wall:.1f} s ({summary['steps_per_s']:.0f} steps/s); "
          f"run dir {run_dir}; best paper-test mean IAE {summary['best_mean_iae']}"
          + ("" if summary["best_val_share"] is None else f", its validation gain share {summary['best_val_share']:.3f}"))
    return run_dir


def check(args: Args) -> None:
    """Reject bad input before anything is built or written (ValueError, one line): the config
    (keys, types, ranges, with the CLI overrides), the presets, the teacher, the scenario, and
    the run directory (inside --out, writable, new unless --force)."""
    from mrb_gym import presets
    from mrb_gym.envs.core import RewardConfig
    from mrb_gym.scenarios import resolve
    from mrb_gym.validation import check_inside, check_int, fresh_dir

    check_int("--seed", args.seed, 0)  # numpy's seeding refuses negative seeds
    cfg = resolve_config(args)
    check_config(cfg, args.config)
    for pr in train_presets(cfg):
        presets.get_params(pr)
    resolve(cfg["env"]["scenario"])
    RewardConfig(**cfg["reward"])
    if warm_start_teacher(cfg):
        make_teacher(warm_start_teacher(cfg), cfg["bc"], 8.0, train_presets(cfg))
    init = init_model_path(cfg)
    if init is not None:
        load_init(cfg, make_env(cfg, args.seed).venv.scaling)  # the sims are cheap to build; the check needs their box
    run_dir = run_dir_for(args, cfg)
    check_inside(run_dir, args.out, f"--run-name {run_dir.name if args.run_name is None else args.run_name!r}")
    if init is not None and init.resolve().is_relative_to(run_dir.resolve()):
        raise ValueError(f"train.init_from ({init}) lies in this run's own directory {run_dir}, which the run "
                         "starts by emptying; choose another --run-name")
    fresh_dir(run_dir, "run directory", force=args.force)
