"""Seed and hyperparameter sweeps of train.py on Ray Tune: ``python train.py --sweep FILE``.

    python train.py --sweep configs/sweep.toml                    # local: Ray on this machine, one trial per core
    python train.py --sweep configs/sweep_seeds.toml              # the default config over 5 seeds
    python train.py --sweep configs/sweep.toml --address auto     # on the head node of a running cluster
    python train.py --sweep configs/sweep.toml --address ray://HOST:10001   # through Ray Client

Each trial is one ordinary ``train.train`` run (``python train.py --config TRIAL/config.toml --seed S``)
whose run directory is ``TRIAL/run``; it reports the paper-test IAE (rad) at each evaluation, so ASHA
can stop poor trials early.  Seeds are a grid; continuous hyperparameters are sampled by Optuna
(``ray.tune.search.optuna.OptunaSearch``), each proposal run once per seed (``ray.tune.search.Repeater``).
The sweep file's format is documented in configs/sweep.toml and docs/sweep.md.

Results go to ``STORAGE/NAME``: Ray Tune's experiment (one directory per trial), ``results.json``
and ``best_config.toml`` (a config ``python train.py --config`` accepts).  Running the same command
again resumes a killed study (``Tuner.restore``) or, if it finished, prints its results again.
"""
from __future__ import annotations

import contextlib
import dataclasses
import faulthandler
import io
import json
import math
import os
import shutil
import socket
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents import rig_train as train  # the rig task's training (train.py is its command line)
from mrb_gym.fileio import read_toml
from mrb_gym.validation import check_keys

ROOT = Path(__file__).resolve().parent
#: the objective every trial reports: mean paper-test IAE (rad) of its best evaluation so far, i.e.
#: of the policy its run ships as ppo_mrbrake.npz (train.py picks "best" with stalls counted first)
METRIC = "best_iae"
KINDS = ("uniform", "loguniform", "randint", "choice", "grid")
SEED = ("train", "seed")  # passed to train.py as --seed, not written into the trial's config file
_SWEEP_KEYS = {"name", "base", "storage", "samples", "cpus_per_trial", "max_concurrent", "train_args",
               "sampler_seed"}
_SCHED_KEYS = {"kind", "grace_period", "reduction_factor"}


class SweepError(ValueError):
    """A bad sweep file or study directory (one line, naming the file and key)."""


@dataclass(frozen=True)
class Study:
    """A parsed sweep file (see configs/sweep.toml for what each field means)."""

    path: Path                      # the sweep file
    name: str                       # study name: results go to storage / name
    base: Path                      # the train.py config every trial starts from
    storage: Path                   # absolute directory of Ray Tune's experiments
    fixed: dict[tuple[str, ...], Any]          # config key path → value, for every trial
    space: dict[tuple[str, ...], tuple[str, Any]]  # config key path → (kind, arguments)
    samples: int = 1                # Optuna proposals (each run once per seed)
    cpus_per_trial: float = 1.0     # Ray CPUs reserved per trial (torch runs 1 thread)
    max_concurrent: int = 0         # 0: as many as the cluster's CPUs allow
    train_args: tuple[str, ...] = ()  # extra train.py flags for every trial
    sampler_seed: int = 0           # seed of Optuna's TPE sampler
    scheduler: dict[str, Any] = field(default_factory=lambda: {"kind": "fifo"})

    @property
    def dir(self) -> Path:
        """The study's directory (Ray Tune's experiment plus results.json and best_config.toml)."""
        return self.storage / self.name

    @property
    def seeds(self) -> list[int]:
        """The seed grid (one run of every configuration per seed)."""
        if SEED in self.space:
            return [int(s) for s in self.space[SEED][1]]
        return [int(self.fixed.get(SEED, 0))]

    @property
    def sampled(self) -> dict[tuple[str, ...], tuple[str, Any]]:
        """The searched keys other than the seed."""
        return {k: v for k, v in self.space.items() if k != SEED}

    @property
    def uses_optuna(self) -> bool:
        return any(kind != "grid" for kind, _ in self.sampled.values())

    def base_config(self) -> dict[str, dict[str, Any]]:
        """The base config with the fixed values applied (what every trial starts from)."""
        cfg = train.load_config(self.base)
        for k, v in self.fixed.items():
            if k != SEED:
                _set(cfg, k, v)
        return cfg

    def n_trials(self) -> int:
        n = self.samples if self.uses_optuna else 1
        for kind, vals in self.space.values():
            if kind == "grid":
                n *= len(vals)
        return n


def _dotted(key: tuple[str, ...]) -> str:
    return ".".join(key)


def _set(cfg: dict, key: tuple[str, ...], value: Any) -> None:
    for k in key[:-1]:
        cfg = cfg.setdefault(k, {})
    cfg[key[-1]] = value


def _is_dist(v: Any) -> bool:
    return isinstance(v, dict) and len(v) == 1 and next(iter(v)) in KINDS


def _leaves(table: dict, base: dict, where: str, prefix: tuple[str, ...] = (), dists: bool = False):
    """(key path, value) of a [fixed] or [space] table, each key checked against the base config.

    A section and its keys must exist in the base config (a typo is an error, not a silent no-op);
    below that (e.g. ``bc.teacher_params``) new keys are allowed.
    """
    for k, v in table.items():
        key = prefix + (k,)
        if key == SEED:
            yield key, v
            continue
        if k not in base and len(prefix) < 2:
            raise SweepError(f"{where}: {_dotted(key)} is not a key of the base config")
        sub = base.get(k, {})
        if isinstance(v, dict) and isinstance(sub, dict) and not (dists and _is_dist(v)):
            yield from _leaves(v, sub, where, key, dists)
        else:
            yield key, v


def _check_dist(where: str, key: tuple[str, ...], kind: str, arg: Any) -> None:
    name = f"{where}: space.{_dotted(key)}"
    if kind in ("choice", "grid"):
        if not isinstance(arg, list) or not arg:
            raise SweepError(f"{name}: {kind} takes a non-empty list of values, got {arg!r}")
        if key == SEED and (kind != "grid" or not all(isinstance(s, int) for s in arg)):
            raise SweepError(f"{name}: seeds are a grid of integers, e.g. {{ grid = [0, 1, 2] }}")
        return
    if not (isinstance(arg, list) and len(arg) == 2 and all(isinstance(x, int | float) for x in arg)
            and arg[0] < arg[1]):
        raise SweepError(f"{name}: {kind} takes [low, high] with low < high, got {arg!r}")
    if kind == "loguniform" and arg[0] <= 0:
        raise SweepError(f"{name}: loguniform needs low > 0, got {arg[0]}")
    if kind == "randint" and not all(isinstance(x, int) for x in arg):
        raise SweepError(f"{name}: randint takes integers [low, high] (high excluded), got {arg!r}")


def _read(p: Path) -> dict[str, Any]:
    """The sweep file's tables, with its sections and the keys of [sweep] and [scheduler] checked."""
    try:
        raw = read_toml(p, "sweep")
    except ValueError as e:
        raise SweepError(str(e)) from None
    if set(raw) - {"sweep", "scheduler", "fixed", "space"} or "sweep" not in raw:
        raise SweepError(f"{p}: sections must be [sweep], [scheduler], [fixed], [space]; got {sorted(raw)}")
    raw.setdefault("scheduler", {"kind": "fifo"})
    for where, keys in (("sweep", _SWEEP_KEYS), ("scheduler", _SCHED_KEYS)):
        try:
            check_keys(f"{p}: [{where}]", raw[where], keys)
        except ValueError as e:
            raise SweepError(str(e)) from None
    if raw["scheduler"].get("kind", "fifo") not in ("fifo", "asha"):
        raise SweepError(f"{p}: scheduler.kind must be 'fifo' or 'asha', got {raw['scheduler'].get('kind')!r}")
    if "name" not in raw["sweep"] or "base" not in raw["sweep"]:
        raise SweepError(f"{p}: [sweep] needs name and base")
    if "://" in str(raw["sweep"].get("storage", "")):
        raise SweepError(f"{p}: sweep.storage must be a directory (on a cluster, one every node mounts)")
    return raw


def _space(table: dict, base_cfg: dict, p: Path) -> dict[tuple[str, ...], tuple[str, Any]]:
    space = {}
    for key, v in _leaves(table, base_cfg, str(p), dists=True):
        if not _is_dist(v):
            raise SweepError(f"{p}: space.{_dotted(key)} must be one of {{ {' | '.join(KINDS)} = ... }}, got {v!r}")
        kind, arg = next(iter(v.items()))
        _check_dist(str(p), key, kind, arg)
        space[key] = (kind, arg)
    return space


def _check(study: Study, p: Path) -> None:
    """What the parts of a study must agree on, and what train.py itself rejects, before Ray starts."""
    grids = [_dotted(k) for k, (kind, _) in study.sampled.items() if kind == "grid"]
    if study.uses_optuna and grids:
        raise SweepError(f"{p}: space.{grids[0]}: a grid other than the seeds cannot be combined with Optuna's "
                         "sampler; use {{ choice = [...] }}")
    if not study.uses_optuna and study.samples != 1:
        raise SweepError(f"{p}: sweep.samples = {study.samples} needs a sampled key in [space] (a grid runs once)")
    if study.samples < 1 or study.cpus_per_trial <= 0 or study.max_concurrent < 0:
        raise SweepError(f"{p}: sweep.samples must be >= 1, sweep.cpus_per_trial > 0 and sweep.max_concurrent >= 0")
    if study.scheduler["grace_period"] < 0 or study.scheduler["reduction_factor"] <= 1:
        raise SweepError(f"{p}: scheduler.grace_period must be >= 0 env steps and scheduler.reduction_factor > 1")
    if int(study.base_config()["train"]["eval_freq"]) <= 0:
        raise SweepError(f"{p}: train.eval_freq must be > 0: trials report at the paper-test evaluations")
    if study.scheduler["kind"] == "asha" and any(k[-1] == "total_timesteps" for k in study.sampled):
        raise SweepError(f"{p}: space.train.total_timesteps cannot be swept with ASHA (it is ASHA's max_t)")
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            train.parse_args(list(study.train_args))
    except SystemExit:
        raise SweepError(f"{p}: sweep.train_args: not valid train.py flags: {list(study.train_args)}") from None
    # a preset file that is not there, a teacher train.py does not know, ...
    with tempfile.TemporaryDirectory() as td:
        f = Path(td) / "config.toml"
        f.write_text(config_text(study, {}))
        try:
            train.check(train.parse_args(["--config", str(f), "--out", td, *study.train_args]))
        except ValueError as e:
            raise SweepError(f"{p}: {str(e).splitlines()[0]}") from None


def load_study(path: str | Path) -> Study:
    """Parse and check a sweep file; every error is one line naming the file and the key."""
    p = Path(path)
    raw = _read(p)
    sw, sched = raw["sweep"], raw["scheduler"]
    base = (p.parent / sw["base"]).resolve()
    try:
        base_cfg = train.load_config(base)
    except ValueError as e:
        raise SweepError(f"{p}: sweep.base: {e}") from None
    try:
        study = Study(path=p.resolve(), name=str(sw["name"]), base=base,
                      storage=Path(sw.get("storage", "runs/sweeps")).resolve(),
                      fixed=dict(_leaves(raw.get("fixed", {}), base_cfg, str(p))),
                      space=_space(raw.get("space", {}), base_cfg, p), samples=int(sw.get("samples", 1)),
                      cpus_per_trial=float(sw.get("cpus_per_trial", 1)), max_concurrent=int(sw.get("max_concurrent", 0)),
                      train_args=tuple(str(a) for a in sw.get("train_args", ())),
                      sampler_seed=int(sw.get("sampler_seed", 0)),
                      scheduler={"kind": "fifo", **sched, "grace_period": int(sched.get("grace_period", 0)),
                                 "reduction_factor": float(sched.get("reduction_factor", 2))})
    except (TypeError, ValueError) as e:
        if isinstance(e, SweepError):
            raise
        raise SweepError(f"{p}: a [sweep] or [scheduler] value has the wrong type ({e})") from None
    _check(study, p)
    return study


# --------------------------------------------------------------------------- trial configs


def _plain(v: Any) -> Any:
    """numpy scalars (from the samplers) as Python values, for TOML and JSON."""
    return v.item() if isinstance(v, np.generic) else v


def config_text(study: Study, params: dict[tuple[str, ...], Any], note: str | None = None) -> str:
    """The base config file's text (its comments kept) with the fixed values and ``params`` set.

    With ``note``, each swept value gets it as its comment (the base value stays readable there).
    """
    import tomlkit

    doc = tomlkit.parse(study.base.read_text())
    for key, val in [*study.fixed.items(), *params.items()]:
        if key == SEED:
            continue
        tab = doc
        for k in key[:-1]:
            tab = tab.setdefault(k, tomlkit.table())
        old = tab.get(key[-1])
        item = tomlkit.item(_plain(val))
        if note is not None:
            was = "unset" if old is None else tomlkit.item(_plain(old.unwrap() if hasattr(old, "unwrap") else old)).as_string()
            item.comment(f"{note if key in params else 'the sweep file [fixed]'} (base: {was})")
        tab[key[-1]] = item
    return tomlkit.dumps(doc)


def trial_params(study: Study, config: dict[str, Any]) -> tuple[dict[tuple[str, ...], Any], int]:
    """A Ray trial config → (config key path → value without the seed, the seed)."""
    from ray.tune.search.repeater import TRIAL_INDEX

    params = {k: config[_dotted(k)] for k in study.sampled}
    if SEED in study.space and TRIAL_INDEX in config:
        seed = study.seeds[int(config[TRIAL_INDEX])]
    else:
        seed = int(config.get(_dotted(SEED), study.seeds[0]))
    return params, seed


class _Reporter:
    """train.train's per-evaluation hook: reports each evaluation and the run's best so far to Ray Tune.

    The evaluations at the end of training (``timesteps >= total``) are held back and the last one is
    reported by ``finish`` once ``train.train`` has returned: a scheduler's stop decision on that report
    (ASHA stops every trial at its ``max_t``) must not cut off the run's final files.
    """

    def __init__(self, report: Callable[[dict], None], total: int) -> None:
        self.report, self.total = report, total
        self.best_iae, self.best_stalls = math.inf, math.nan
        self.pending: dict | None = None

    def __call__(self, res: dict, improved: bool) -> None:
        if improved:
            self.best_iae, self.best_stalls = float(res["mean_iae"]), float(res["stalls"])
        m = {"timesteps": int(res["timesteps"]), "iae": float(res["mean_iae"]), "stalls": float(res["stalls"]),
             METRIC: self.best_iae, "best_stalls": self.best_stalls, "finished": False}
        if m["timesteps"] >= self.total:
            self.pending = m
        else:
            self.report(m)

    def finish(self) -> None:
        if self.pending is not None:
            self.report(self.pending | {"finished": True})


def run_trial(config: dict[str, Any], study: Study) -> None:
    """One Ray Tune trial: write TRIAL/config.toml and run train.py's training into TRIAL/run."""
    from ray import tune

    params, seed = trial_params(study, config)
    here = Path.cwd()  # Ray Tune's trial working directory (synced to the study directory)
    cfg_path = here / "config.toml"
    cfg_path.write_text(config_text(study, params))
    # --force: a trial restarted after a crash or a resumed study replaces its own unfinished run
    argv = ["--config", str(cfg_path), "--seed", str(seed), "--out", str(here), "--run-name", "run",
            "--no-progress-bar", "--force", *study.train_args]
    args = train.parse_args(argv)
    train.check(args)
    reporter = _Reporter(tune.report, int(train.resolve_config(args)["train"]["total_timesteps"]))
    train.train(args, on_eval=reporter)
    reporter.finish()


# --------------------------------------------------------------------------- the study


def param_space(study: Study) -> dict[str, Any]:
    """Ray Tune's search space: tune.uniform/loguniform/randint/choice, grid_search for a pure grid."""
    from ray import tune

    make = {"uniform": lambda a: tune.uniform(*a), "loguniform": lambda a: tune.loguniform(*a),
            "randint": lambda a: tune.randint(*a), "choice": tune.choice, "grid": tune.grid_search}
    space = {_dotted(k): make[kind](arg) for k, (kind, arg) in study.space.items()}
    if study.uses_optuna:
        space.pop(_dotted(SEED), None)  # the seeds come from the Repeater's trial index
    return space


def tune_config(study: Study, concurrent: int | None = None):
    """Ray Tune's TuneConfig. ``concurrent``: trials the cluster runs at once (``sweep.max_concurrent`` wins).

    Optuna studies always run behind a ``ConcurrencyLimiter``: Optuna then proposes only as many
    configurations as run at once, each after the results so far, and a resumed study can tell which
    trials the searcher has heard the end of (``reconcile``)."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

    sc = study.scheduler
    if sc["kind"] == "asha":
        total = int(study.base_config()["train"]["total_timesteps"])
        scheduler = ASHAScheduler(time_attr="timesteps", max_t=total,
                                  grace_period=sc["grace_period"] or max(1, total // 4),
                                  reduction_factor=sc["reduction_factor"])
    else:
        scheduler = FIFOScheduler()
    search_alg, n = None, 1
    if study.uses_optuna:
        import optuna
        from ray.tune.search import Repeater
        from ray.tune.search.optuna import OptunaSearch

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        search_alg = OptunaSearch(sampler=optuna.samplers.TPESampler(seed=study.sampler_seed))
        n = study.samples
        if len(study.seeds) > 1:
            # each proposal runs once per seed; Optuna is told the mean over the seeds
            search_alg = Repeater(search_alg, repeat=len(study.seeds), set_index=True)
            n *= len(study.seeds)
    # reuse_actors: a trial's worker process runs the next trial, so each trial does not pay Python's start
    # and the torch/SB3 imports again (train.train seeds everything it uses, so runs stay reproducible)
    return tune.TuneConfig(metric=METRIC, mode="min", search_alg=search_alg, scheduler=scheduler, num_samples=n,
                           max_concurrent_trials=study.max_concurrent or concurrent or None, reuse_actors=True)


def reconcile(study: Study) -> list[str]:
    """Make a killed study's saved searcher state agree with its saved trial list, before ``Tuner.restore``.

    Ray Tune writes the trial list (``experiment_state-*.json``) and then the search algorithm's state,
    and copies both to the storage; a driver killed between those writes leaves them one save apart.
    Restored as they are, a searcher that missed a trial's end keeps it "live" (a study with
    ``max_concurrent = 1`` then waits forever), and one that missed a trial's start proposes it
    again beside the restored one (or, restored without its search space, raises).  This tells the
    searcher of every end it missed, through its own ``on_trial_complete``, and drops from the trial
    list the trials it never proposed: those started after its last save, so they are unfinished and
    would start again from scratch anyway; the searcher proposes them again (same configuration, same
    seed).  Returns a line per repair; nothing to do for grid studies (no searcher state) or a
    consistent pair.
    """
    from ray.tune.experiment.trial import Trial
    from ray.tune.search import ConcurrencyLimiter, SearchGenerator

    states = sorted(study.dir.glob("experiment_state-*.json"))  # names carry the session's start: newest last
    gens = sorted(study.dir.glob(SearchGenerator.CKPT_FILE_TMPL.format("*")))
    if not study.uses_optuna or not states or not gens:
        return []
    exp = json.loads(states[-1].read_text())
    trials = []
    for js, meta in exp["trial_data"]:
        t = Trial.from_json_state(js, stub=True)
        t.restore_run_metadata(meta)
        trials.append(t)
    alg = SearchGenerator(ConcurrencyLimiter(tune_config(study, 1).search_alg, max_concurrent=1))
    try:
        alg.restore_from_dir(str(study.dir))  # every wrapper's state, then the Optuna searcher's
    except RuntimeError:
        return []  # no Optuna state saved yet: Ray's own restore says so
    limiter = alg.searcher
    if not isinstance(limiter, ConcurrencyLimiter) or not hasattr(limiter, "live_trials"):
        return []  # a study started before studies had a limiter: restore it as Ray saved it
    proposed = alg.get_state()["counter"]  # trials are saved in the order they were proposed
    ended = (Trial.TERMINATED, Trial.ERROR)
    notes = []
    for t in trials[:proposed]:
        if t.status in ended and t.trial_id in limiter.live_trials:
            alg.on_trial_complete(t.trial_id, result=dict(t.last_result) or None, error=t.status == Trial.ERROR)
            notes.append(f"trial {t.trial_id} ended after the searcher's last save: told it now")
    lost = sorted(limiter.live_trials - {t.trial_id for t in trials})
    for tid in lost:  # proposed, but the trial list was saved before it was: it never ran
        alg.on_trial_complete(tid, result=None, error=True)
        notes.append(f"trial {tid} was proposed but never saved (killed between two writes): it is missing "
                     "from the study")
    extra = trials[proposed:]
    if any(t.status in ended for t in extra):
        raise SweepError(f"{study.dir}: the trial list holds finished trials the searcher never proposed; "
                         "this study cannot be resumed (start a new one with another [sweep].name)")
    if not notes and not extra:
        return []
    for t in extra:
        notes.append(f"trial {t.trial_id} started after the searcher's last save: it starts again")
        for d in study.dir.glob(f"*_{t.trial_id}_*"):  # its unfinished trial directory
            if d.is_dir():
                shutil.rmtree(d)
    exp["trial_data"] = exp["trial_data"][:proposed]
    tmp = states[-1].with_suffix(".tmp")
    tmp.write_text(json.dumps(exp))
    tmp.replace(states[-1])
    session = gens[-1].name.removeprefix("search_gen_state-").removesuffix(".json")
    alg.save_to_dir(str(study.dir), session_str=session)  # overwrites the files restore_from_dir read
    return notes


def make_tuner(study: Study, concurrent: int | None = None):
    """A fresh ``Tuner``, or the killed/finished study restored from ``study.dir`` (``Tuner.restore``)."""
    from ray import tune

    trainable = tune.with_resources(tune.with_parameters(run_trial, study=study), {"cpu": study.cpus_per_trial})
    stamp = study.dir / "sweep.toml"
    if tune.Tuner.can_restore(str(study.dir)):
        if stamp.is_file() and stamp.read_text() != study.path.read_text():
            raise SweepError(f"{study.dir} holds a study started from a different {study.path.name}; "
                             "change [sweep].name to start a new one, or restore the file")
        print(f"sweep: resuming the study in {study.dir}")
        for note in reconcile(study):
            print(f"sweep: {note}")
        # unfinished trials start again from scratch; errored ones stay errored (rerun them as a new study)
        return tune.Tuner.restore(str(study.dir), trainable, resume_unfinished=True, resume_errored=False,
                                  restart_errored=False)
    study.dir.mkdir(parents=True, exist_ok=True)
    stamp.write_text(study.path.read_text())
    run = tune.RunConfig(name=study.name, storage_path=str(study.storage),
                         failure_config=tune.FailureConfig(max_failures=0, fail_fast=False),
                         sync_config=tune.SyncConfig(sync_artifacts=True), verbose=1)
    return tune.Tuner(trainable, param_space=param_space(study), tune_config=tune_config(study, concurrent),
                      run_config=run)


@dataclass
class TrialRow:
    """One trial's outcome (``results.json`` and the table)."""

    trial: str
    status: str                     # done | stopped (early, by ASHA) | error
    seed: int
    params: dict[str, Any]          # swept keys (dotted) → values, without the seed
    best_iae: float | None          # rad, mean paper-test IAE of the run's best evaluation
    best_stalls: float | None
    timesteps: int | None           # env steps trained when last reported
    evaluations: int
    run_dir: str
    error: str | None = None


def collect(study: Study, results) -> list[TrialRow]:
    """Rows from a ResultGrid, sorted by the objective (errors last)."""
    rows = []
    for r in results:
        params, seed = trial_params(study, r.config)
        m = r.metrics or {}
        err = None
        if r.error is not None:
            lines = [ln for ln in str(r.error).splitlines() if ln.strip()]
            err = lines[-1] if lines else type(r.error).__name__
        ts = m.get("timesteps")
        status = "error" if err else ("done" if m.get("finished") else "stopped")
        best = m.get(METRIC)
        rows.append(TrialRow(trial=str(m.get("trial_id") or Path(r.path or "?").name), status=status, seed=seed,
                             params={_dotted(k): _plain(v) for k, v in params.items()},
                             best_iae=None if best is None or not np.isfinite(best) else float(best),
                             best_stalls=m.get("best_stalls"), timesteps=ts,
                             evaluations=int(m.get("training_iteration", 0)),
                             run_dir=str(Path(r.path) / "run") if r.path else "", error=err))
    return sorted(rows, key=lambda t: (t.best_iae is None, t.best_iae if t.best_iae is not None else 0.0, t.trial))


def config_stats(rows: list[TrialRow]) -> list[dict[str, Any]]:
    """Per configuration (the swept values without the seed), the objective over its seeds, best first.

    ``std`` is the sample standard deviation (ddof = 1; 0 for one seed); ``worst`` the largest IAE.
    """
    groups: dict[str, list[TrialRow]] = {}
    for t in rows:
        if t.best_iae is not None:
            groups.setdefault(json.dumps(t.params, sort_keys=True), []).append(t)
    out = []
    for key, ts in groups.items():
        v = np.array([t.best_iae for t in ts])
        out.append({"params": json.loads(key), "n_seeds": len(v), "mean": float(v.mean()),
                    "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "worst": float(v.max()),
                    "per_seed": {t.seed: t.best_iae for t in sorted(ts, key=lambda t: t.seed)},
                    "stopped": sum(t.status == "stopped" for t in ts)})
    return sorted(out, key=lambda c: c["mean"])


def pid_reference(study: Study) -> float:
    """Mean paper-test IAE (rad) of the paper PID under the study's presets (same tests, same metric)."""
    return train.evaluate_paper_tests("pid", train.train_presets(study.base_config()))["mean_iae"]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def render(study: Study, rows: list[TrialRow], configs: list[dict], pid: float) -> None:
    """The rich tables: trials sorted by the objective, then the best configuration's per-seed statistics."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console(width=max(120, Console().width))
    keys = [_dotted(k) for k in study.sampled]
    tab = Table(title=escape(f"study {study.name}: {len(rows)} trials, objective = mean paper-test IAE of each run's "
                             f"best evaluation [rad] (paper PID: {pid:.1f})"))
    for col in ("#", "trial", "status", "seed", *keys, "IAE [rad]", "stalls", "env steps", "evals"):
        tab.add_column(escape(col), justify="left" if col in ("trial", "status") else "right")
    for i, t in enumerate(rows, 1):
        tab.add_row(str(i), t.trial, t.status if not t.error else escape(f"error: {t.error[:60]}"), str(t.seed),
                    *[_fmt(t.params[k]) for k in keys], "-" if t.best_iae is None else f"{t.best_iae:.2f}",
                    "-" if t.best_stalls is None else f"{t.best_stalls:.0f}",
                    "-" if t.timesteps is None else str(t.timesteps), str(t.evaluations))
    con.print(tab)
    if not configs:
        return
    best = configs[0]
    st = Table(title=escape("configurations over their seeds, best first (IAE [rad]; std with ddof = 1)"))
    for col in ("config", "seeds", "mean", "std", "worst", "per seed", "vs paper PID"):
        st.add_column(col, justify="left" if col in ("config", "per seed") else "right")
    for c in configs[:5]:
        st.add_row(escape(", ".join(f"{k}={_fmt(v)}" for k, v in c["params"].items()) or "(base config)"),
                   str(c["n_seeds"]) + (f" ({c['stopped']} stopped)" if c["stopped"] else ""),
                   f"{c['mean']:.2f}", f"{c['std']:.2f}", f"{c['worst']:.2f}",
                   " ".join(f"s{s}:{v:.1f}" for s, v in c["per_seed"].items()), f"{c['mean'] / pid - 1:+.1%}")
    con.print(st)
    con.print(f"best: mean {best['mean']:.2f} ± {best['std']:.2f} rad, worst {best['worst']:.2f} rad over "
              f"{best['n_seeds']} seed(s); paper PID {pid:.2f} rad")


def write_results(study: Study, rows: list[TrialRow], configs: list[dict], pid: float) -> Path | None:
    """results.json and (if any trial reported) best_config.toml in the study directory."""
    out = None
    if configs:
        best = configs[0]
        params = {tuple(k.split(".")): v for k, v in best["params"].items()}
        note = f"sweep {study.name}: best of {len(configs)} configuration(s) (IAE {best['mean']:.2f} ± {best['std']:.2f} rad)"
        out = study.dir / "best_config.toml"
        out.write_text(f"# Best configuration of the sweep {study.path.name} (study {study.dir}):\n"
                       f"# mean paper-test IAE {best['mean']:.3f} rad ± {best['std']:.3f} (worst {best['worst']:.3f}) "
                       f"over seeds {list(best['per_seed'])}; paper PID {pid:.3f} rad.\n"
                       f"# Train it: python train.py --config {out} --seed S"
                       + "".join(f" {a}" for a in study.train_args) + "\n\n"
                       + config_text(study, params, note=note))
    study.dir.mkdir(parents=True, exist_ok=True)
    (study.dir / "results.json").write_text(json.dumps(
        {"study": study.name, "sweep_file": str(study.path), "metric": METRIC, "paper_pid_iae": pid,
         "trials": [t.__dict__ for t in rows], "configs": configs,
         "best_config": None if out is None else str(out)}, indent=1))
    return out


def connect(address: str | None, study: Study) -> int:
    """Start Ray on this machine (no address: one CPU per core) or join the cluster at ``address``.

    Returns how many trials the cluster runs at once."""
    import ray

    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    if address not in (None, "auto"):
        # Ray retries an unreachable address for minutes, printing warnings: look first
        host, _, port = address.removeprefix("ray://").rpartition(":")
        if not host or not port.isdigit():
            raise SweepError(f"--address {address}: expected auto, HOST:PORT or ray://HOST:PORT")
        try:
            socket.create_connection((host, int(port)), timeout=10).close()
        except OSError as e:
            raise SweepError(f"cannot reach the Ray cluster at {address} ({e})") from None
    try:
        if address is None:
            # Ray's "local only" mode: it listens on the loopback address, not on the machine's network
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
            ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, runtime_env=env,
                     logging_level="WARNING")
        else:
            # ship this checkout so the cluster runs the driver's code (dependencies: installed on every node)
            env |= {"working_dir": str(ROOT), "excludes": [".git", "runs", ".venv", "*.zip", "*.pkl", "tb"]}
            ray.init(address=address, runtime_env=env, logging_level="WARNING")
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise SweepError(f"cannot {'start Ray' if address is None else f'join the Ray cluster at {address}'}: "
                         f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    cpus = ray.cluster_resources().get("CPU", 0)
    if cpus < study.cpus_per_trial:
        raise SweepError(f"the cluster has {cpus:g} CPUs, fewer than sweep.cpus_per_trial = {study.cpus_per_trial:g}")
    concurrent = int(cpus // study.cpus_per_trial)
    print(f"sweep: Ray {ray.__version__} with {cpus:g} CPUs: up to {concurrent} concurrent "
          f"trials of {study.cpus_per_trial:g} CPU; {study.n_trials()} trials; results in {study.dir}")
    return concurrent


def run(study: Study, address: str | None = None) -> int:
    """Run (or resume) the study, print the tables and write the results; 0 if any trial reported."""
    import ray

    # a crash in native code (Ray's gRPC threads) prints every thread's Python stack, not just "-11"
    with contextlib.suppress(io.UnsupportedOperation, ValueError):  # a stderr with no file descriptor
        faulthandler.enable()
    concurrent = connect(address, study)
    try:
        results = make_tuner(study, concurrent).fit()
        rows = collect(study, results)
        configs = config_stats(rows)
        pid = pid_reference(study)
        render(study, rows, configs, pid)
        best = write_results(study, rows, configs, pid)
        print(f"sweep: results {study.dir / 'results.json'}" + (f"; best config {best}" if best else ""))
        sys.stdout.flush()
    finally:
        # the results are on disk and printed first: Ray's own teardown has been seen to crash the
        # driver (SIGSEGV after "Driver shutdown complete", once in three loaded suite runs)
        ray.shutdown()
    if best is None:
        print(f"train.py: error: no trial of {len(rows)} reported a result "
              f"(first error: {next((t.error for t in rows if t.error), 'none')})", file=sys.stderr)
        return 1
    return 0


def main(args: train.Args) -> int:
    """``train.py --sweep FILE [--address A]``; other train.py flags belong in the sweep file."""
    defaults = train.Args()
    extra = [f.name.replace("_", "-") for f in dataclasses.fields(train.Args)
             if f.name not in ("sweep", "address") and getattr(args, f.name) != getattr(defaults, f.name)]
    try:
        if not args.sweep:
            raise SweepError("--address needs --sweep FILE")
        if extra:
            raise SweepError(f"--sweep takes everything from the sweep file: drop --{extra[0]} "
                             "(set it in [fixed] or sweep.train_args)")
        study = load_study(args.sweep)
        rc = run(study, args.address)
    except SweepError as e:
        print(f"train.py: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    exit_without_teardown(rc)


def exit_without_teardown(rc: int) -> None:
    """Exit with ``rc`` once Ray is disconnected, skipping the interpreter's finalization.

    Once Ray has logged "Driver shutdown complete", its native code has been seen to crash the
    driver (SIGSEGV, exit -11, once in three suite runs under load; ray-project/ray#34508), in
    ``ray.shutdown()`` or in the interpreter's teardown after it (faulthandler tells which).  The
    results are written and printed by then and nothing of the driver's own needs finalizing, so
    it flushes and leaves with ``os._exit``: that removes a crash in the teardown.
    """
    import logging

    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
