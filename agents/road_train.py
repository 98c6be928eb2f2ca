"""PPO from scratch on ``MRBrakeRoad-v0`` with domain randomization (``python train.py --config configs/ppo_road.toml``).

The run keeps the policy that does best on the road suite (every surface × 3 speeds + the surface
changes, ``mrb_gym.road_eval``), judged as the exported numpy policy that ships: by issue 11's targets
(``select_on = "targets"``, the shipped config's) or by score = mean stop distance / bound + the longest
lock-up in s (``"score"``), over ``eval_draws`` noise draws of the suite.  A wall-clock budget stops
the run (the issue's 15 minutes on a 2-core machine).
"""
from __future__ import annotations

import functools
import json
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from mrb_gym.fileio import read_toml

ROAD_SECTIONS = {"task", "env", "reward", "ppo", "policy", "normalize", "train"}
#: The shipped road config: its keys are the valid ones, its values' types the expected ones.
DEFAULT_ROAD_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "ppo_road.toml"
#: (section, key) -> (lo, hi) for the counts and rates (ints where lo is an int).
ROAD_RANGES = {("env", "n_envs"): (1, 4096), ("env", "max_episode_steps"): (1, 360_000),
               ("env", "frame_stack"): (1, 64), ("env", "low_start_share"): (0.0, 1.0),
               ("env", "change_prob"): (0.0, 1.0),
               ("ppo", "n_steps"): (1, None), ("ppo", "batch_size"): (2, None),
               ("ppo", "n_epochs"): (1, None), ("ppo", "gamma"): (0.0, 1.0),
               ("ppo", "gae_lambda"): (0.0, 1.0), ("ppo", "sde_sample_freq"): (-1, None), ("train", "total_timesteps"): (1, None),
               ("train", "wall_budget_s"): (0.0, None), ("train", "eval_freq"): (1, None),
               ("train", "policy_ema"): (0.0, 0.9999), ("train", "eval_draws"): (1, 64)}
#: older road configs: one frame, no low starts, no weight average, absolute reward
_OPTIONAL = {("env", "frame_stack"), ("env", "low_start_share"), ("env", "change_prob"), ("train", "policy_ema"), ("train", "select_on"),
             ("train", "eval_draws"), ("train", "init_from"), ("reward", "relative"), ("ppo", "use_sde"), ("ppo", "sde_sample_freq")}
#: ``train.select_on``: what ranks the evaluations (the lowest ``score`` or ``target_score`` ships)
ROAD_SELECT_ON = ("score", "targets")


def is_road_config(path: "str | Path") -> bool:
    """Whether ``path`` is a road-training config (``task = "road"`` at its top)."""
    try:
        return tomllib.loads(Path(path).read_text()).get("task") == "road"
    except (OSError, tomllib.TOMLDecodeError):
        return False  # train.py's own loader reports the problem


def load_road_config(path: "str | Path") -> dict[str, Any]:
    p = Path(path)
    cfg = read_toml(p, "config")
    if set(cfg) != ROAD_SECTIONS:
        raise ValueError(f"{p}: a road config needs exactly {sorted(ROAD_SECTIONS)}, got {sorted(cfg)}")
    from mrb_gym.road_presets import get_road_preset

    check_road_config(cfg, str(p))
    get_road_preset(cfg["env"]["preset"])
    return cfg


#: keys that take a number or ``"lin_<number>"`` (``agents.schedules``; linear to 0 at the step limit or
#: the wall budget, whichever comes first)
_ROAD_SCHEDULES = {("ppo", "learning_rate"), ("ppo", "clip_range")}


def check_road_config(cfg: dict, source: str) -> None:
    """Keys (an unknown one named with the nearest valid key), missing keys, the types of the
    shipped config's values and the ranges in ``ROAD_RANGES``: ValueError with one line."""
    from agents.config_checks import check_ppo_values, check_schedule
    from mrb_gym.envs.road import RoadReward
    from mrb_gym.validation import check_int, check_keys, check_like, check_number, check_switch_or_fields

    default = read_toml(DEFAULT_ROAD_CONFIG, "config")
    for sec in sorted(ROAD_SECTIONS - {"task"}):
        body, ref = cfg[sec], default[sec]
        if not isinstance(body, dict):
            raise ValueError(f"{source}: [{sec}] must be a table")
        check_keys(f"{source} [{sec}]", body, ref)
        missing = sorted(k for k in set(ref) - set(body) if (sec, k) not in _OPTIONAL)
        if missing:
            raise ValueError(f"{source} [{sec}]: missing key {missing[0]!r}")
        for k, v in body.items():
            if (sec, k) == ("env", "randomize"):  # true/false, or a table of RoadRandomization's fields
                from mrb_gym.envs.road import RoadRandomization

                check_switch_or_fields("env.randomize", v, RoadRandomization, source)
            elif (sec, k) in _ROAD_SCHEDULES:  # a number > 0 or "lin_<v>": linear to 0 at the run's end
                check_schedule(f"{sec}.{k}", v)
                continue
            else:
                check_like(f"{sec}.{k}", v, ref[k])
            if (sec, k) in ROAD_RANGES:
                lo, hi = ROAD_RANGES[(sec, k)]
                (check_int if isinstance(lo, int) else check_number)(f"{sec}.{k}", v, lo, hi)
    check_ppo_values(cfg, int(cfg["env"]["n_envs"]))
    try:  # the reward's own check (ranges, lock_ratio below 1), named as the config's section
        RoadReward(**cfg["reward"])
    except ValueError as e:
        raise ValueError(f"{source}: [reward] {str(e).removeprefix('RoadReward.')}") from None
    sel = cfg["train"].get("select_on", "score")
    if sel not in ROAD_SELECT_ON:
        raise ValueError(f"{source}: train.select_on must be one of {list(ROAD_SELECT_ON)}, got {sel!r}")


def load_road_init(cfg: dict, scaling: Any) -> tuple[Any, Any, Path] | None:
    """(SB3 PPO model, VecNormalize or None, its zip) that ``train.init_from`` names, a road run to go
    on training (None: a random initialisation), checked against what this config builds: ValueError
    with one line unless it is a road PPO model of the config's frame stack, network and action map."""
    from agents.rig_train import check_start_acts, check_start_network, init_model_path  # as the rig path
    from agents.sb3_policy import road_parts

    mp = init_model_path(cfg)
    if mp is None:
        return None
    where = f"train.init_from ({mp})"
    try:
        model, algo, norm, got, k = road_parts(mp, scaling.high)
    except ValueError as e:
        raise ValueError(f"train.init_from: {str(e).splitlines()[0]}") from None
    check_start_acts(where, algo, got, scaling)
    want_k = int(cfg["env"].get("frame_stack", 1))
    if k != want_k:
        raise ValueError(f"{where}: the model sees a stack of {k} observations; this config's env.frame_stack is {want_k}")
    check_start_network(where, model, norm, cfg)
    return model, norm, mp


def start_stage(model_zip: "Path | None") -> int:
    """The training stage of a run that starts from ``model_zip``: 1 from scratch, else one more than
    the run that wrote it (its ``config.json``'s ``stage``; without one, 2 if that run had an
    ``init_from`` itself, else 1; without a ``config.json``, a model from elsewhere: 1)."""
    if model_zip is None:
        return 1
    try:
        meta = json.loads((Path(model_zip).parent / "config.json").read_text())
        return 1 + int(meta.get("stage", 2 if meta.get("init_from") else 1))
    except (OSError, ValueError, TypeError, AttributeError):
        return 2


def road_model(cfg: dict, env: Any, seed: int, tensorboard_log: str | None) -> tuple[Any, dict]:
    """(a fresh SB3 PPO on ``env`` as ``[ppo]`` and ``[policy]`` say, its PPO arguments with the
    schedules built: ``agents.schedules``, linear ones ending at the wall budget)."""
    import torch
    from stable_baselines3 import PPO

    from agents.schedules import schedule

    pol, pc = cfg["policy"], dict(cfg["ppo"])
    for key in _ROAD_SCHEDULES:
        pc[key[1]] = schedule(pc[key[1]], float(cfg["train"]["wall_budget_s"]))
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pol["activation"]]
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, tensorboard_log=tensorboard_log,
                policy_kwargs=dict(net_arch=dict(pi=list(pol["net_arch"]), vf=list(pol["net_arch"])),
                                   activation_fn=act, log_std_init=float(pol["log_std_init"])), **pc)
    return model, pc


def go_on_from(cfg: dict, model: Any, norm: Any) -> tuple[Any, Any, Path] | None:
    """Load ``train.init_from``'s road model (``load_road_init``) into a fresh PPO ``model`` and its
    VecNormalize ``norm``: actor, critic, exploration std and both statistics (the return's too, so
    the critic's targets keep their scale); None (nothing changed) without one."""
    import copy

    init = load_road_init(cfg, norm.venv.scaling)
    if init is not None:
        model.policy.load_state_dict(init[0].policy.state_dict())
        if init[1] is not None:
            norm.obs_rms, norm.ret_rms = copy.deepcopy(init[1].obs_rms), copy.deepcopy(init[1].ret_rms)
    return init


def make_road_env(cfg: dict, seed: int):
    """Batched road sims → [-1, 1] action rescale → VecNormalize."""
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.scaling import NormalizedActionVecEnv
    from agents.vec_env import make_road_sb3_vec_env
    from mrb_gym.envs.road import RoadRandomization, RoadReward
    from mrb_gym.road_presets import RoadSampler

    e = cfg["env"]
    rnd = e["randomize"]
    rnd = RoadRandomization(**rnd) if isinstance(rnd, dict) else bool(rnd)
    venv = make_road_sb3_vec_env(int(e["n_envs"]), seed=seed, max_episode_steps=int(e["max_episode_steps"]),
                                 preset=e["preset"], surface="random", randomize=rnd, noise=bool(e["noise"]),
                                 reward=RoadReward(**cfg["reward"]),
                                 sampler=RoadSampler(low_start_share=float(e.get("low_start_share", 0.0)),
                                                     change_prob=float(e.get("change_prob", RoadSampler.change_prob))))
    venv = NormalizedActionVecEnv(venv)
    nz = cfg["normalize"]
    return VecNormalize(venv, norm_obs=nz["norm_obs"], norm_reward=nz["norm_reward"], clip_obs=nz["clip_obs"],
                        clip_reward=nz["clip_reward"], gamma=cfg["ppo"]["gamma"])


@functools.lru_cache(maxsize=8)
def _suite_rows(preset: str, draws: int) -> tuple[Any, tuple, tuple]:
    """(preset, the suite's scenarios ``draws`` times over, one (brake bound, ideal stop) per scenario).
    Cached: the bounds take 0.1-0.4 s, and a training evaluates the same suite every ``eval_freq`` steps
    inside its wall budget."""
    from mrb_gym import road_bound
    from mrb_gym.road_presets import get_road_preset, road_suite

    p = get_road_preset(preset)
    scs = tuple(road_suite(p))
    return p, scs * draws, tuple((road_bound.brake_bound(sc, p), road_bound.ideal_stop(sc, p)) for sc in scs)


def suite_score(policy, preset: str, seed: int = 0, classical: dict | None = None, draws: int = 1) -> dict[str, float]:
    """Mean and worst stop distance / bound over the road suite, the longest lock-up (s), the score
    (mean ratio + longest lock-up).  With ``classical`` (``classical_distances`` of the same ``draws``):
    also the gap share, the worst stop over the better of abs-rule and slip-pi, and ``target_score``,
    which ranks by the issue's targets: 1 − gap share, plus 10 per unit of excess over the 1.10 (bound)
    and 1.02 (classical) limits and over 0.1 s of lock-up.

    ``draws`` > 1 runs the suite that many times over in one batch, each copy with its own sensor noise
    and speed-estimate error: means are over every stop, worsts over every stop, so a policy whose
    figures hold only at one noise draw ranks as it would at the others.  ``draws`` = 1 is the suite at
    ``seed`` exactly as ``evaluate.py --suite road --seed`` runs it."""
    from mrb_gym import road_eval

    p, rows, bounds = _suite_rows(preset, draws)
    ratios, locks, dists = [], [], []
    for j, tr in enumerate(road_eval.run_batch(policy, rows, p, seed=seed)):
        sc, (b, i) = rows[j], bounds[j % len(bounds)]
        m = road_eval.road_metrics(tr, b, i, sc.v0, p.dt)
        ratios.append(m["distance_ratio"] if m["stopped"] else 10.0)
        locks.append(m["longest_lock"])
        dists.append(m["stop_distance"] if m["stopped"] else 10.0 * m["bound_distance"])
    out = {"mean_ratio": float(np.mean(ratios)), "worst_ratio": float(np.max(ratios)),
           "longest_lock": float(np.max(locks)), "score": float(np.mean(ratios) + np.max(locks))}
    if classical is not None:
        d, best, rule_pi, bound = (np.array(x) for x in (dists, classical["best"], classical["rule_pi"],
                                                          classical["bound"]))
        if best.shape != d.shape:
            raise ValueError(f"suite_score: classical distances for {best.size} stops, the policy ran {d.size} "
                             "(classical_distances needs the same draws)")
        gap = best - bound
        share = float(np.mean(np.where(gap > 1e-9, (best - d) / np.where(gap > 1e-9, gap, 1.0), 0.0)))
        vs = float(np.max(d / rule_pi))
        out.update(gap_share=share, vs_classical=vs,
                   target_score=target_score(share, out["worst_ratio"], vs, out["longest_lock"]))
    return out


def target_score(gap_share: float, worst_ratio: float, vs_classical: float, longest_lock: float) -> float:
    """Lower is better: 1 − gap share, plus 10 per unit over issue 11's limits (worst stop 1.10 × the
    bound, 1.02 × the better of abs-rule and slip-pi, 0.1 s of lock-up), so a run inside the limits
    ranks by the gap it takes and one outside them pays for the excess (0.01 over costs 0.1 of share)."""
    return 1.0 - gap_share + 10.0 * (max(worst_ratio - 1.10, 0.0) + max(vs_classical - 1.02, 0.0)
                                     + max(longest_lock - 0.1, 0.0))


def classical_distances(preset: str, seed: int = 0, draws: int = 1) -> dict[str, list[float]]:
    """Per stop of the road suite run ``draws`` times over (m, as ``suite_score`` runs it): the shortest
    classical stop (``road_eval.CLASSICAL``: the gap share's reference), the shorter of abs-rule's and
    slip-pi's (the 2 % target's), and the bound.  Each classical controller sees the same noise draws."""
    from mrb_gym import road_eval
    from mrb_gym.policy import make_policy

    p, rows, bounds = _suite_rows(preset, draws)
    dist = {}
    for spec in road_eval.CLASSICAL:
        _, pol = make_policy(spec, p, dt=p.dt)
        dist[spec] = [road_eval.road_metrics(tr, *bounds[j % len(bounds)], rows[j].v0, p.dt)["stop_distance"]
                      for j, tr in enumerate(road_eval.run_batch(pol, rows, p, seed=seed))]
    return {"best": [min(dist[c][j] for c in road_eval.CLASSICAL) for j in range(len(rows))],
            "rule_pi": [min(dist["abs-rule"][j], dist["slip-pi"][j]) for j in range(len(rows))],
            "bound": [bounds[j % len(bounds)][0].distance for j in range(len(rows))]}


def train_road(cfg: dict, seed: int, run_dir: Path, versions: dict, progress_bar: bool = False,
               tensorboard: bool = False) -> Path:
    """Run one road training into the empty ``run_dir`` (``cfg`` checked by ``check_road_config``:
    ``run_from_cli`` does both); returns ``run_dir`` (``road_<preset>.npz`` is the best export).
    Each suite evaluation goes to ``evaluations.json``, ``learning_curve.png`` and, with
    ``tensorboard``, to TensorBoard under ``run_dir/tb`` (``road/*`` beside SB3's own curves)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import set_random_seed

    from agents.averaging import PolicyAverage, average_callback, averaged
    from agents.exported import from_sb3
    from agents.schedules import Linear

    torch.set_num_threads(1)
    set_random_seed(seed)
    preset = cfg["env"]["preset"]
    run_name = run_dir.name
    from agents.rig_train import init_model_path

    start = init_model_path(cfg)  # None: PPO from scratch
    (run_dir / "config.json").write_text(json.dumps({"seed": seed, "config": cfg, "warm_start": None,
                                                     "init_from": start and str(start),
                                                     "stage": start_stage(start)}, indent=1))
    (run_dir / "versions.json").write_text(json.dumps(versions, indent=1))
    norm = make_road_env(cfg, seed)
    metadata = {"name": "ppo-road", "run_name": run_name, "config": cfg, "versions": versions,
                "control_period_s": norm.venv.venv.sim.dt}  # the period it trains at: hw_adapter runs it there
    norm.venv.scaling.save_beside(run_dir)  # so evaluate.py can score the run's .zip models as trained
    k = int(cfg["env"].get("frame_stack", 1))
    if k > 1:  # the policy sees its last k observations: memory enough to tell how the surface answers
        from stable_baselines3.common.vec_env import VecFrameStack

        env = VecFrameStack(norm, k)
    else:
        env = norm
    tr = cfg["train"]
    budget = float(tr["wall_budget_s"])
    model, pc = road_model(cfg, env, seed, str(run_dir / "tb") if tensorboard else None)
    init = go_on_from(cfg, model, norm)
    callbacks, average = [], None
    if float(tr.get("policy_ema", 0.0)) > 0:  # judge and ship an average of the weights (agents/averaging.py)
        average = PolicyAverage(model.policy, float(tr["policy_ema"]))
        callbacks.append(average_callback(average))
    key = "target_score" if tr.get("select_on", "score") == "targets" else "score"
    draws = int(tr.get("eval_draws", 1))
    classical = classical_distances(preset, draws=draws) if key == "target_score" else None
    for f in pc.values():
        if isinstance(f, Linear):
            f.start()  # the wall budget's share counts from here, as the budget itself does
    t0 = time.perf_counter()

    class SuiteEval(BaseCallback):
        """Every ``eval_freq`` steps: export, score on the road suite, keep the best; stop at the budget."""

        def __init__(self) -> None:
            super().__init__()
            self.best, self.history, self._next = np.inf, [], int(tr["eval_freq"])

        def _on_step(self) -> bool:
            if self.num_timesteps >= self._next:
                self._next += int(tr["eval_freq"])
                record_road_figures(self.logger, self.evaluate(), self.num_timesteps)
            return time.perf_counter() - t0 < budget

        def evaluate(self) -> dict:
            with averaged(average, self.model.policy):
                return self._evaluate()

        def _evaluate(self) -> dict:
            exp = from_sb3(self.model, norm, norm.venv.scaling, metadata, frame_stack=k)
            res = suite_score(exp, preset, classical=classical, draws=draws)
            res.update(timesteps=int(self.num_timesteps), wall_s=time.perf_counter() - t0)
            self.history.append(res)
            print(f"[road] {res}", flush=True)
            plot_road_curve(self.history, run_dir / "learning_curve.png")
            if res[key] < self.best:
                self.best = res[key]
                exp.save(run_dir / f"road_{preset}.npz")
                self.model.save(run_dir / "best_model.zip")
                norm.save(str(run_dir / "best_vecnormalize.pkl"))
            (run_dir / "evaluations.json").write_text(json.dumps(self.history, indent=1))
            return res

    cb = SuiteEval()
    if init is not None:  # the model it goes on from competes for "best" too, at 0 steps and its own statistics
        cb.model = model  # (learn()'s first reset moves them; SB3's logger, for TensorBoard, comes with learn())
        cb.evaluate()
    model.learn(int(tr["total_timesteps"]), callback=[*callbacks, cb], progress_bar=progress_bar, tb_log_name="ppo")
    wall = time.perf_counter() - t0
    if average is not None:
        average.sync(model)  # an update after the last rollout
    record_road_figures(model.logger, cb.evaluate(), cb.num_timesteps)  # the final model competes for "best" too
    model.save(run_dir / "model.zip")
    norm.save(str(run_dir / "vecnormalize.pkl"))
    summary = {"wall_time_s": wall, "total_timesteps": int(model.num_timesteps),
               "steps_per_s": model.num_timesteps / wall, "best_score": float(cb.best)}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"trained {model.num_timesteps} steps in {wall:.1f} s; run dir {run_dir}; best road score {cb.best:.4f}")
    return run_dir


#: the suite evaluation's figures written to TensorBoard (``road/<name>``)
CURVE_KEYS = ("mean_ratio", "worst_ratio", "longest_lock", "gap_share", "vs_classical", "score", "target_score")


def record_road_figures(logger: Any, res: dict, step: int) -> None:
    """One suite evaluation's ``CURVE_KEYS`` to SB3's logger (TensorBoard's ``road/<name>``) at ``step``."""
    for name in CURVE_KEYS:
        if name in res:
            logger.record(f"road/{name}", float(res[name]))
    logger.dump(step)


def plot_road_curve(history: list[dict], path: Path) -> None:
    """The road suite's mean and worst stop over the bound, and the longest lock-up, against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["timesteps"] for h in history]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    ax.plot(steps, [h["mean_ratio"] for h in history], "o-", ms=3, label="mean stop / bound")
    ax.plot(steps, [h["worst_ratio"] for h in history], "s-", ms=3, label="worst stop / bound")
    ax.axhline(1.10, color="k", lw=0.8, ls="--", label="1.10 target")
    lo = min(min(h["mean_ratio"] for h in history), 1.0)
    ax.set_ylim(lo - 0.01, min(max(h["worst_ratio"] for h in history), 1.6) + 0.02)
    ax.set_ylabel("stop distance / bound")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    bx.plot(steps, [h["longest_lock"] for h in history], "o-", ms=3, color="C3")
    bx.axhline(0.1, color="k", lw=0.8, ls="--")
    bx.set_ylim(0, min(max(h["longest_lock"] for h in history), 2.0) + 0.05)
    bx.set_ylabel("longest lock-up, s")
    bx.set_xlabel("env steps")
    bx.grid(alpha=0.3)
    fig.suptitle("road suite of the deterministic policy at each evaluation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_from_cli(args: Any, versions) -> Path:
    """train.py's road path: config + ``--preset``/``--total-timesteps`` overrides; a bad config or
    preset is one line on stderr and exit 2, checked before anything is built."""
    import sys

    from mrb_gym.road_presets import get_road_preset
    from mrb_gym.validation import check_inside, check_int, fresh_dir, prepare_dir

    try:
        check_int("--seed", args.seed, 0)
        # the rig path's flags that have no road meaning: refused, not ignored
        if getattr(args, "warm_start", None) not in (None, "none"):
            raise ValueError(f"--warm-start {args.warm_start} applies to the rig task; the road config trains PPO "
                             "from scratch (there is no road teacher to clone)")
        for flag, val in (("--checkpoint-freq", getattr(args, "checkpoint_freq", None)),
                          ("--validation-episodes", getattr(args, "validation_episodes", None))):
            if val is not None:
                raise ValueError(f"{flag} applies to the rig task; road training judges every train.eval_freq "
                                 "steps on the road suite and keeps the best export")
        cfg = load_road_config(args.config)
        if args.preset:
            cfg["env"]["preset"] = get_road_preset(args.preset).name
        for sec, key, val in (("env", "n_envs", args.n_envs), ("train", "total_timesteps", args.total_timesteps),
                              ("train", "eval_freq", args.eval_freq)):
            if val is not None:
                cfg[sec][key] = val
        if getattr(args, "init_from", None):
            cfg["train"]["init_from"] = args.init_from
        check_road_config(cfg, args.config)
        init = None if not cfg["train"].get("init_from") else \
            load_road_init(cfg, make_road_env(dict(cfg, env=dict(cfg["env"], n_envs=1)), 0).venv.scaling)
        stage = start_stage(init and init[2])
        # a run that goes on from another does not take its name: -ft for stage 2, -ft2 for stage 3, ...
        ft = "" if stage == 1 else "-ft" if stage == 2 else f"-ft{stage - 1}"
        run_name = args.run_name or f"ppo_road-{cfg['env']['preset']}{ft}_s{args.seed}"
        run_dir = check_inside(Path(args.out) / run_name, args.out, f"--run-name {run_name!r}")
        if init is not None and init[2].resolve().is_relative_to(run_dir.resolve()):
            raise ValueError(f"train.init_from ({init[2]}) lies in this run's own directory {run_dir}, which the "
                             "run starts by emptying; choose another --run-name")
        fresh_dir(run_dir, "run directory", force=args.force)
    except ValueError as e:
        print(f"train.py: error: {str(e).splitlines()[0]}", file=sys.stderr)
        raise SystemExit(2) from None
    prepare_dir(run_dir)  # empty: no earlier run's best model beside this one's
    return train_road(cfg, args.seed, run_dir, versions(), args.progress_bar, getattr(args, "tensorboard", True))
