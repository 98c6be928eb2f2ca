"""Evaluate policies on a scenario suite: the paper's Tables 2/3, response metrics, Figures 5/6-style plots.

    python evaluate.py                                  # pid, pid-tuned, pretrained on the six paper tests
    python evaluate.py --policy pid --policy lead-pi --policy agents/pretrained/ppo_mrbrake_rig.npz --preset rig
    python evaluate.py --suite random --seed 3 --episodes 20 --preset rig --json out.json --plots plots/
    python evaluate.py --suite my_tests.json            # scenarios from a JSON file (see README)
    python evaluate.py --preset rig --policy logs/ppo/MRBrakeRig-v0_1/MRBrakeRig-v0.zip   # an SB3 / zoo model
    python evaluate.py --analysis                       # the tuned PI's crossover, phase and gain margins

Every policy is driven through ``mrb_gym.rollout.run_suite`` (the same env core and seeding rule
the training's evaluation uses) and sees only the observation.  The time-optimal reference (``mrb_gym.bounds``)
is reported beside the policies as a bound, not run as a policy; each policy's share of the gain
from the paper PID to that bound is printed.  A stalled episode is marked `` *`` in every table
and its IAE charged to the scenario's end.  Errors (unknown policy,
unreadable model file, malformed scenario or parameter file) print one line and exit with 2.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from baselines.tuned import analysis_rows, format_analysis
from mrb_gym import metrics, presets, rollout, targets
from mrb_gym import policy as policy_mod
from mrb_gym import scenarios as scenario_lookup
from mrb_gym.plant.params import PlantParams
from mrb_gym.road_presets import is_road_stops
from mrb_gym.scenarios import PAPER_TABLES, Scenario
from mrb_gym.validation import OneLineParser, check_inside, check_int, check_output_file, check_writable

ROOT = Path(__file__).resolve().parent
PRETRAINED_GLOB = "agents/pretrained/*.npz"
BUILTIN = ("pid", "pid-tuned")
DT = 0.01  # s, control period of every roll-out (the env's default)
EPISODES = 10  # scenarios of the random suite by default


class EvalError(Exception):
    """A user error: reported as one line on stderr, exit status 2."""


@dataclass
class Evaluation:
    """Everything one run produces (what the tables, plots and JSON are made from)."""

    preset: str
    suite: str
    column: str  # "sim" or "exp": the paper column the tables are compared with
    scenarios: list[Scenario]
    policies: list[str]
    results: list[dict] = field(default_factory=list)  # {"policy", "scenario", "metrics", "stalled"}
    traces: dict[tuple[str, str], rollout.Trace] = field(default_factory=dict)
    bounds: dict[str, Any] = field(default_factory=dict)  # scenario -> TimeOptimal or an error string
    gain: dict[str, float | None] = field(default_factory=dict)  # policy -> mean share of the achievable gain

    def summary(self) -> list[dict]:
        """Per policy: mean and worst case of each metric over the suite."""
        out = []
        target = {sc.name: sc.final_target for sc in self.scenarios}
        for pol in self.policies:
            rows = [r["metrics"] for r in self.results if r["policy"] == pol]
            dips = [metrics.dip(r["metrics"], target[r["scenario"]]) for r in self.results if r["policy"] == pol]
            out.append({"policy": pol, **metrics.suite_summary(rows), "gain_share": self.gain.get(pol),
                        "worst_dip": max(dips, default=None),
                        "dips_over_1pct": sum(d > metrics.DIP_LIMIT for d in dips),
                        "stalled": sum(r["stalled"] for r in self.results if r["policy"] == pol)})
        return out

    def to_json(self) -> dict:
        """``{"preset", "suite", "results": [{"policy", "scenario", "metrics"}], ...}`` (schema in README)."""
        return {"preset": self.preset, "suite": self.suite, "paper_column": self.column,
                "units": {k: u for k, (u, _, _) in metrics.METRICS.items()},
                "results": self.results, "summary": self.summary(),
                "bounds": [b.as_dict() for b in self.bounds.values() if not isinstance(b, str)]}


# -- inputs ------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="evaluate.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", metavar="NAME|PATH",
                    help="pid, pid-tuned, lead-pi, pretrained (the shipped policy for the preset's actuator), or "
                         "an exported policy .npz, or a stable-baselines3 model .zip (PPO, SAC, TD3, TQC; its VecNormalize "
                         "statistics found beside it, docs/clients.md) (repeatable); default: pid, pid-tuned and pretrained")
    ap.add_argument("--suite", default="paper", help="paper (the six tests), random, a paper test, a scenario JSON file, "
                                                      "road (docs/road.md) or road stops (snow-14,dry-asphalt>ice-14)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random suite and of the sensor noise")
    ap.add_argument("--episodes", type=int, default=None, help=f"scenarios in the random suite (default {EPISODES})")
    ap.add_argument("--preset", default=None,
                    help="paper, rig, or a plant parameter .json file (default paper); with --suite road: vehicle or "
                         "rig (default vehicle)")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON (its directory is created if missing)")
    ap.add_argument("--plots", metavar="DIR", default="plots", help="directory for the PNG plots (default plots/)")
    ap.add_argument("--no-plots", action="store_true", help="write no plots")
    ap.add_argument("--no-bound", action="store_true", help="skip the time-optimal bound")
    ap.add_argument("--analysis", action="store_true",
                    help="print the tuned PI's design figures (crossover, phase and gain margins) and exit")
    return ap


def resolve_suite(spec: str, seed: int, episodes: int) -> list[Scenario]:
    """The scenarios of ``--suite`` (``mrb_gym.scenarios.resolve_suite``)."""
    try:
        return scenario_lookup.resolve_suite(spec, seed, episodes)
    except ValueError as e:
        hint = ", road, or road stops (SURFACE-V0, e.g. snow-14)" if str(e).startswith("unknown suite") else ""
        raise EvalError(f"{e}{hint}") from None


def check_inputs(a: argparse.Namespace) -> None:
    """The flags that need no roll-out, checked before any: counts, seed, output paths; fills in the defaults
    that depend on the suite (``--preset``, ``--episodes``)."""
    try:
        check_int("--seed", a.seed, 0)
        if a.episodes is not None and a.suite != "random":  # silently ignored, a user would read the wrong suite
            raise ValueError(f"--episodes applies to --suite random only (this is --suite {a.suite})")
        if a.preset is None:
            a.preset = "vehicle" if is_road_stops(a.suite) else "paper"
        if a.episodes is None:
            a.episodes = EPISODES
        if a.json:
            check_output_file(a.json, "--json")
        if not a.no_plots:
            check_writable(a.plots, "--plots")
    except ValueError as e:
        raise EvalError(str(e)) from None


def check_scenarios(scenarios: list[Scenario], params: PlantParams) -> None:
    """Every scenario's overrides are valid on this preset (as the roll-out will apply them)."""
    for sc in scenarios:
        try:
            presets.for_scenario(params, sc)
        except (ValueError, TypeError) as e:
            raise EvalError(f"scenario {sc.name!r} on this preset: {str(e).splitlines()[0]}") from None


def distinct_labels(specs: Sequence[str], labels: Sequence[str]) -> list[str]:
    """Labels with no two alike for different policies: a policy file whose label (its stem)
    another file shares is labelled with as many parent directories as it takes
    (``run_a/ppo_mrbrake``); the same file given twice keeps one label."""
    keys = [str(Path(s).resolve()) if Path(s).suffix else s for s in specs]
    out = list(labels)
    for depth in range(1, 64):
        clash = [k for k, lb in enumerate(out) if any(x == lb and keys[j] != keys[k] for j, x in enumerate(out))]
        if not clash:
            break
        for k in clash:
            if Path(specs[k]).suffix:  # a file: prefix parent directories
                out[k] = "/".join(Path(keys[k]).with_suffix("").parts[-depth - 1:])
    return out


def resolve_preset(spec: str) -> PlantParams:
    try:
        return presets.get_params(spec)
    except (ValueError, OSError, TypeError) as e:
        raise EvalError(f"bad --preset: {e}") from None


def default_policies() -> list[str]:
    """pid, pid-tuned, and ``pretrained`` if the exported-policy loader and policy files exist."""
    specs = list(BUILTIN)
    try:
        import agents.exported  # noqa: F401
    except ImportError:
        return specs
    return specs + (["pretrained"] if any(ROOT.glob(PRETRAINED_GLOB)) else [])


# -- the run -----------------------------------------------------------------
def evaluate(policy_specs: Sequence[str] | None, scenarios: list[Scenario], preset: str, suite_label: str,
             seed: int = 0, bound: bool = True, progress: bool = True) -> Evaluation:
    """Roll out every policy on every scenario and compute the metrics (and the bounds)."""
    params = resolve_preset(preset)
    check_scenarios(scenarios, params)
    explicit = policy_specs is not None
    made: list[tuple[str, str, Any]] = []
    for spec in (policy_specs if explicit else default_policies()):
        try:
            label, pol = policy_mod.make_policy(spec, params, dt=DT)
        except ValueError as err:
            e = EvalError(str(err).splitlines()[0])
            if explicit:
                raise e from None
            print(f"evaluate.py: skipping {spec}: {e}", file=sys.stderr)  # a found file, not one asked for
            continue
        made.append((spec, label, pol))
    pols: dict[str, Any] = {}
    for lbl, (_, _, pol) in zip(distinct_labels([m[0] for m in made], [m[1] for m in made]), made):
        pols.setdefault(lbl, pol)  # the same name or file given twice is evaluated once
    column = "exp" if preset == "rig" else "sim"
    ev = Evaluation(preset, suite_label, column, scenarios, list(pols))
    from tqdm import tqdm
    for lbl in tqdm(pols, desc="policies", unit="policy", disable=not progress, file=sys.stderr):
        # the one suite runner: scenario k runs with seed + k
        for sc, tr in zip(scenarios, rollout.run_suite(pols[lbl], scenarios, params, seed=seed, dt=DT)):
            ref = PAPER_TABLES[sc.name][column] if sc.name in PAPER_TABLES else None
            ev.traces[(lbl, sc.name)] = tr
            # a stalled episode's IAE is charged its final error for the rest of the scenario
            ev.results.append({"policy": lbl, "scenario": sc.name, "stalled": bool(tr.terminated),
                               "metrics": metrics.trace_metrics(tr, ref, duration=sc.duration)})
    if bound:
        ev.bounds = targets.suite_bounds(tqdm(scenarios, desc="bounds", unit="sc", disable=not progress,
                                              file=sys.stderr), params)
        iae = {lbl: {r["scenario"]: r["metrics"]["iae"] for r in ev.results if r["policy"] == lbl} for lbl in pols}
        ev.gain = targets.suite_gain_shares(iae, scenarios, params, ev.bounds, seed=seed, dt=DT)
    return ev


# -- outputs -----------------------------------------------------------------
def _f(v: float | None, fmt: str = "8.3f") -> str:
    width = int(fmt.split(".")[0])
    return f"{'—':>{width}s}" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


STALL = " *"  # marks a stalled episode's row (footnote under every table)


def _stall_note(ev: Evaluation) -> list[str]:
    """The footnote of the stall marker, if any episode stalled."""
    stalls = [f"{r['policy']} on {r['scenario']} at t = {ev.traces[(r['policy'], r['scenario'])].t[-1]:.2f} s"
              for r in ev.results if r["stalled"]]
    if not stalls:
        return []
    return [f"  * stalled (the episode ended early): {'; '.join(stalls)}. IAE charged the final error for the "
            "rest of the scenario (metrics.charged_iae); the other metrics stop at the stall."]


def format_tables(ev: Evaluation) -> str:
    """Plain-text Table 2/3 comparison, per-scenario metrics, suite mean/worst, gain share, bounds.

    A stalled episode's rows end in `` *``, explained in a footnote under each table."""
    col = {"sim": "simulation", "exp": "experiment"}[ev.column]
    pw = max([14] + [len(p) for p in ev.policies])  # policy column: labels are never cut (they are distinct)
    out = []
    note = _stall_note(ev)
    paper = [r for r in ev.results if r["metrics"]["paper_rms_speed"] is not None]
    if paper:
        out += [f"Tables 2 and 3: preset {ev.preset!r} vs the paper's {col} column "
                f"(RMS over {metrics.RMS_WINDOW:g} s from first reaching within {metrics.REACH_BAND:.0%}; measured signals)",
                f"{'scenario':18s} {'policy':{pw}s} | {'T2 paper':>8s} {'ours':>8s} {'dev %':>7s} | "
                f"{'T3 paper':>8s} {'ours':>8s} {'dev %':>7s}",
                f"{'':18s} {'':{pw}s} | {'rad/s':>8s} {'rad/s':>8s} {'':>7s} | {'N·m':>8s} {'N·m':>8s} {'':>7s}"]
        for r in sorted(paper, key=lambda r: (r["scenario"], ev.policies.index(r["policy"]))):
            m = r["metrics"]
            out.append(f"{r['scenario']:18s} {r['policy']:{pw}s} | {_f(m['paper_rms_speed'])} {_f(m['rms_speed'])} "
                       f"{_f(m['dev_rms_speed'], '+7.2f')} | {_f(m['paper_rms_torque'])} {_f(m['rms_torque'])} "
                       f"{_f(m['dev_rms_torque'], '+7.2f')}" + (STALL if r["stalled"] else ""))
        out += [*(note if any(r["stalled"] for r in paper) else []), ""]
    cols = ("iae", "itae", "t_reach", "t_settle", "excursion_below", "excursion_above", "ss_error",
            "rms_current", "peak_current", "energy", "current_tv")
    short = ("IAE", "ITAE", "t_reach", "t_settle", "exc_below", "exc_above", "ss_err", "i_rms", "i_peak",
             "energy", "TV(i)")
    head = f"{'scenario':18s} {'policy':{pw}s} " + " ".join(f"{s:>9s}" for s in short)
    units = f"{'':18s} {'':{pw}s} " + " ".join(f"{metrics.METRICS[c][0]:>9s}" for c in cols)
    out += ["Response metrics (true signals; settling band 2 %, energy with R = "
            f"{metrics.COIL_RESISTANCE:g} Ω)", head, units]
    for r in ev.results:
        out.append(f"{r['scenario'][:18]:18s} {r['policy']:{pw}s} "
                   + " ".join(_f(r["metrics"][c], "9.3f") for c in cols) + (STALL if r["stalled"] else ""))
    out += [*note, "", "Suite mean and worst case", head, units]
    summary = ev.summary()
    for s in summary:
        mark = f"{STALL} ({s['stalled']} stalled)" if s["stalled"] else ""
        for kind in ("mean", "worst"):
            out.append(f"{kind:18s} {s['policy']:{pw}s} " + " ".join(_f(s[kind][c], "9.3f") for c in cols)
                       + mark)
    out += note
    if ev.gain:
        out += ["", "Share of the achievable gain: (IAE_pid - IAE) / (IAE_pid - IAE_bound), mean over the suite",
                "(1 = the time-optimal bound, 0 = the paper PID, < 0 worse than the PID; charged IAE),",
                "and the worst dip below the target after first reaching it (% of the target; 1 % allowed)",
                f"{'policy':{max(pw, 18)}s} {'share':>9s} {'worst dip':>10s} {'dips > 1 %':>11s}",
                f"{'':{max(pw, 18)}s} {'':>9s} {'%':>10s} {'tests':>11s}"]
        for s in summary:
            out.append(f"{s['policy']:{max(pw, 18)}s} {_f(s['gain_share'], '9.3f')}"
                       f" {_f(None if s['worst_dip'] is None else 100 * s['worst_dip'], '10.2f')} {s['dips_over_1pct']:11d}"
                       + (f"{STALL} ({s['stalled']} stalled)" if s["stalled"] else ""))
        out += note
    if ev.bounds:
        out += ["", "Time-optimal reference (a bound, not a policy): full current, then the holding current",
                f"{'scenario':18s} {'t_reach >=':>10s} {'t_settle >=':>11s} {'bang-hold':>10s} {'t_switch':>9s}",
                f"{'':18s} {'s':>10s} {'s':>11s} {'s':>10s} {'s':>9s}"]
        for name, b in ev.bounds.items():
            if isinstance(b, str):
                out.append(f"{name[:18]:18s} (no bound: {b})")
            else:
                out.append(f"{name[:18]:18s} {_f(b.t_reach, '10.3f')} {_f(b.t_settle, '11.3f')} "
                           f"{_f(b.t_settle_bang_hold, '10.3f')} {_f(b.t_switch, '9.3f')}")
    return "\n".join(out)


def write_plots(ev: Evaluation, directory: Path) -> list[Path]:
    """One PNG per scenario: speed and brake torque against time, policies overlaid, target dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    files = []
    for sc in ev.scenarios:
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, dpi=100)
        for pol in ev.policies:
            tr = ev.traces[(pol, sc.name)]
            a0.plot(tr.t, tr.speed_measured, lw=1.2, label=pol)
            a1.plot(tr.t, tr.torque_measured, lw=1.0, label=pol)
        b = ev.bounds.get(sc.name)
        if b is not None and not isinstance(b, str):
            a0.plot(b.t, b.speed, ":", color="0.4", lw=1.2, label="time-optimal bound")
            a1.plot(b.t, b.torque, ":", color="0.4", lw=1.0)
        tr = ev.traces[(ev.policies[0], sc.name)] if ev.policies else None
        if tr is not None:
            a0.plot(tr.t, tr.target, "k--", lw=1.0, label="target")
        a0.set_ylabel("shaft speed ω [rad/s]")
        a0.set_title(f"{sc.name} (preset {ev.preset})")
        a0.legend(loc="upper right", fontsize=8)
        a1.set_ylabel("brake torque [N·m]")
        a1.set_xlabel("time [s]")
        fig.tight_layout()
        f = check_inside(directory / f"{sc.name}.png", directory, f"plot of scenario {sc.name!r}")
        fig.savefig(f)
        plt.close(fig)
        files.append(f)
    return files


# -- entry point ---------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        check_inputs(a)
        if a.analysis:
            resolve_preset(a.preset)
            try:
                print(format_analysis(analysis_rows(a.preset, dt=DT), a.preset))
            except ValueError as e:
                raise EvalError(str(e)) from None
            return 0
        if is_road_stops(a.suite):  # the brake on a vehicle's wheel (docs/road.md): mrb_gym.road_eval
            from mrb_gym import road_eval
            if road_eval.main(a.policy, a.preset, a.seed, a.json, None if a.no_plots else a.plots, a.suite):
                raise SystemExit(2)
            return 0
        scenarios = resolve_suite(a.suite, a.seed, a.episodes)
        label = a.suite if a.suite in ("paper", "random") else str(a.suite)
        if a.suite == "random":
            label = f"random(seed={a.seed}, episodes={a.episodes})"
        ev = evaluate(a.policy, scenarios, a.preset, label, seed=a.seed, bound=not a.no_bound)
        if not ev.policies:
            raise EvalError("no policy to evaluate")
        print(format_tables(ev))
        if a.json:
            try:
                Path(a.json).parent.mkdir(parents=True, exist_ok=True)
                Path(a.json).write_text(json.dumps(ev.to_json(), indent=2, allow_nan=False) + "\n")
            except OSError as e:
                raise EvalError(f"cannot write --json {a.json}: {e}") from None
            print(f"wrote {a.json}")
        if not a.no_plots:
            try:
                files = write_plots(ev, Path(a.plots))
            except (OSError, ValueError) as e:
                raise EvalError(f"cannot write plots to {a.plots}: {e}") from None
            print(f"wrote {len(files)} plot(s) to {a.plots}/")
    except EvalError as e:
        print(f"evaluate.py: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
