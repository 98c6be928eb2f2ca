"""The issue-4 per-test figures of a policy on the paper's six tests: IAE against the paper PID and
the tuned PI, settling against the time-optimal bound, undershoot.

One place for ``benchmarks/learned_targets.py`` and ``scripts/tune_teacher.py``.  Metrics are the
shared ones (``mrb_gym.metrics``): IAE charged over the full 20 s (a stall pays its final error),
settling in the 2 % band, excursion below the target after first reaching it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .bounds import time_optimal
from .metrics import charged_iae, dip, gain_share, trace_metrics
from .rollout import run_suite
from .scenarios import PAPER_TESTS

SETTLE_RATIO = 1.15  # -, settling time over the time-optimal bound's
UNDERSHOOT = 0.01  # -, of the target


@dataclass(frozen=True)
class TestRow:
    """One paper test under one preset (SI: rad, s; ``undershoot`` a fraction of the target)."""

    preset: str
    test: str
    iae: float
    iae_pid: float
    iae_tuned: float
    t_settle: float | None
    t_bound: float | None
    ratio: float  # t_settle / t_bound (inf if it never settles)
    undershoot: float  # inf if it never came within 1 % of the target
    iae_bound: float
    stalled: bool

    @property
    def ok(self) -> bool:
        """IAE below the paper PID's, settling within 1.15x the bound, undershoot <= 1 %, no stall."""
        return (self.iae < self.iae_pid and self.ratio <= SETTLE_RATIO and self.undershoot <= UNDERSHOOT
                and not self.stalled)

    @property
    def gain(self) -> float | None:
        """Share of the achievable gain over the paper PID (``metrics.gain_share``; 1 at the bound)."""
        return gain_share(self.iae, self.iae_pid, self.iae_bound)


def bound_iae(sc, preset, dt: float = 0.01) -> float:
    """rad; IAE of the time-optimal bang-hold trajectory (``mrb_gym.bounds.time_optimal``), sampled at
    the control period ``dt`` s as the roll-outs are (``trajectory_iae``).

    Raises ValueError for a target full current cannot hold (no bound)."""
    return trajectory_iae(time_optimal(sc, preset), sc.final_target, dt)


def trajectory_iae(to, target: float, dt: float = 0.01) -> float:
    """rad; IAE of a ``TimeOptimal`` trajectory about ``target`` rad/s, by the roll-outs' rule.

    A roll-out's IAE is a rectangle sum over the samples taken after each control period ``dt``
    (``metrics.episode_metrics``); on a falling speed that is ~e0·dt/2 below the integral (0.5 rad
    for a 96 rad/s step at 10 ms).  The bound is sampled the same way (every ``dt`` on its finer
    grid), so a policy is never "better than the bound" by the quadrature alone.
    """
    h = float(to.t[1] - to.t[0])
    m = int(round(dt / h))
    if m < 1 or abs(m * h - dt) > 1e-9:
        raise ValueError(f"trajectory_iae: dt = {dt!r} s is not a multiple of the bound's step {h!r} s")
    return float(np.abs(to.speed[m - 1::m] - target).sum() * dt)


@lru_cache(maxsize=None)
def _references(preset: str) -> tuple[tuple[float, float, float | None, float], ...]:
    """Per paper test: (IAE paper PID, IAE tuned PI, bound settling time, bound IAE) under ``preset``."""
    from .policy import make_policy

    pid, tuned = make_policy("pid", preset)[1], make_policy("pid-tuned", preset)[1]
    tests = list(PAPER_TESTS.values())
    out = []
    for sc, tp, tt in zip(tests, run_suite(pid, tests, preset=preset), run_suite(tuned, tests, preset=preset)):
        to = time_optimal(sc, preset)
        out.append((charged_iae(tp, sc.duration), charged_iae(tt, sc.duration), to.t_settle,
                    trajectory_iae(to, sc.final_target)))
    return tuple(out)


def paper_test_rows(policy, preset: str) -> list[TestRow]:
    """The six paper tests of ``policy`` under ``preset`` (a built-in preset name), rolled out by the
    one suite runner (``rollout.run_suite``, test k with seed k) as the baselines' are."""
    rows = []
    traces = run_suite(policy, list(PAPER_TESTS.values()), preset=preset)
    for (name, sc), (i_pid, i_tuned, t_bound, i_bound), tr in zip(PAPER_TESTS.items(), _references(preset), traces):
        m = trace_metrics(tr)
        ts = m["t_settle"]
        ratio = ts / t_bound if (ts is not None and t_bound) else float("inf")
        under = dip(m, sc.final_target) if m["t_reach"] is not None else float("inf")
        rows.append(TestRow(preset, name, charged_iae(tr, sc.duration), i_pid, i_tuned, ts, t_bound, ratio,
                            under, i_bound, bool(tr.terminated)))
    return rows


def suite_bounds(scenarios, preset) -> dict:
    """scenario name -> its ``mrb_gym.bounds.time_optimal`` result, or the error string where there
    is no bound (full current cannot hold the target, a multi-step profile): what
    ``suite_gain_shares`` takes as ``bounds``."""
    out: dict = {}
    for sc in scenarios:
        try:
            out[sc.name] = time_optimal(sc, preset)
        except ValueError as e:
            out[sc.name] = str(e)
    return out


def suite_gain_shares(iae: dict[str, dict[str, float]], scenarios, preset, bounds: dict, seed: int = 0,
                      dt: float = 0.01) -> dict[str, float | None]:
    """Per policy, the share of the achievable gain averaged over a suite (``metrics.mean_gain_share``).

    Parameters
    ----------
    iae : dict
        policy label -> scenario name -> charged IAE, rad.  A ``"pid"`` entry is used as the
        reference; otherwise the paper PID is rolled out on the suite (``rollout.run_suite``: the
        same ``seed`` rule and ``dt`` as evaluate.py's roll-outs).
    scenarios : sequence of Scenario
    preset : str or PlantParams
        The plant of the roll-outs.
    bounds : dict
        scenario name -> ``mrb_gym.bounds.time_optimal`` result (or an error string: no bound there).
    seed : int
        Seed of the suite's first scenario in the reference roll-outs.
    dt : float
        Control period, s.
    """
    from .metrics import mean_gain_share
    from .policy import make_policy

    pid = iae.get("pid")
    if pid is None:
        ref = make_policy("pid", preset, dt=dt)[1]
        pid = {sc.name: charged_iae(tr, sc.duration)  # the one suite runner: scenario k with seed + k
               for sc, tr in zip(scenarios, run_suite(ref, list(scenarios), preset=preset, seed=seed, dt=dt))}
    names = [sc.name for sc in scenarios]
    targets = {sc.name: sc.final_target for sc in scenarios}
    bound = [None if isinstance(bounds.get(n), (str, type(None))) else trajectory_iae(bounds[n], targets[n])
             for n in names]
    return {pol: mean_gain_share([rows[n] for n in names], [pid[n] for n in names], bound)
            for pol, rows in iae.items()}
