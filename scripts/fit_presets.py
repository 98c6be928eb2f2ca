"""Fit the ``paper`` and ``rig`` presets to the paper's Tables 2 and 3 (rerunnable).

The paper PID runs the six sudden-braking tests on each preset; scipy's least_squares
adjusts the drive/belt characteristic (and, for the rig, the load-cell clearance) so
that the RMS speed and torque over the stated window match the simulation (``paper``)
or experiment (``rig``) columns.  Writes ``mrb_gym/data/{paper,rig}.json`` and
``docs/calibration.md``.

    python scripts/fit_presets.py            # both presets
    python scripts/fit_presets.py --check    # only print the table for the committed presets

Beside the in-sample fit it refits each preset on one load's three tests and predicts the
other load's (both ways; ``mrb_gym/data/holdout.json`` keeps those parameters for
``tests/test_calibration.py``) and writes both to ``docs/calibration.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from baselines import PaperPID
from mrb_gym import metrics, presets, rollout
from mrb_gym.plant.params import PlantParams
from mrb_gym.scenarios import PAPER_TABLES, PAPER_TESTS

ROOT = Path(__file__).resolve().parents[1]
COL = {"paper": "sim", "rig": "exp"}
X0 = {"drive_torque": 1.5, "drive_torque_per_kg": 0.02, "drive_slip_slope": 0.017,
      "drive_slip_slope_per_kg": 0.0005, "sensors.torque_clearance": 0.15}
BOUNDS = {"drive_torque": (0.0, 5.0), "drive_torque_per_kg": (0.0, 0.2), "drive_slip_slope": (0.0, 0.1),
          "drive_slip_slope_per_kg": (0.0, 0.005), "sensors.torque_clearance": (0.0, 0.6)}


def apply(base: PlantParams, names, x) -> PlantParams:
    kw, sens = {}, {}
    for n, v in zip(names, x):
        if n.startswith("sensors."):
            sens[n.split(".", 1)[1]] = float(v)
        else:
            kw[n] = float(v)
    if sens:
        kw["sensors"] = dataclasses.replace(base.sensors, **sens)
    return base.replace(**kw)


def table(p: PlantParams, column: str, tests: tuple[str, ...] | None = None) -> list[tuple]:
    """Rows (test, quantity, paper, ours, deviation %) with the paper PID, measured signals,
    for ``tests`` (default: the six)."""
    rows = []
    for name, sc in PAPER_TESTS.items():
        if tests is not None and name not in tests:
            continue
        tr = rollout.run(PaperPID(i_max=float(p.i_max)), sc, p, seed=0)
        ours = metrics.paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target)
        ref = PAPER_TABLES[name][column]
        for q, a, b in zip(("RMS speed [rad/s]", "RMS torque [N·m]"), ref, ours):
            rows.append((name, q, a, b, 100.0 * (b - a) / a))
    return rows


def fit(preset: str, tests: tuple[str, ...] | None = None, names: tuple[str, ...] | None = None) -> PlantParams:
    """The preset's base with ``names`` (default: ``presets.FITTED``) fitted to ``tests``' cells."""
    base = presets.BASES[preset]
    names = presets.FITTED[preset] if names is None else names
    col = COL[preset]

    def resid(x):
        r = np.array([row[4] for row in table(apply(base, names, x), col, tests)]) / 100.0
        return np.nan_to_num(r, nan=1.0)

    x0 = [X0[n] for n in names]
    lo, hi = zip(*(BOUNDS[n] for n in names))
    # on/off control makes the map piecewise smooth: finite differences with a coarse step
    sol = least_squares(resid, x0, bounds=(lo, hi), diff_step=0.05, x_scale="jac", max_nfev=60)
    return apply(base, names, sol.x)


LOADS = {10.0: tuple(n for n, sc in PAPER_TESTS.items() if sc.load_mass == 10.0),
         15.0: tuple(n for n, sc in PAPER_TESTS.items() if sc.load_mass == 15.0)}
HOLDOUT_FILE = ROOT / "mrb_gym" / "data" / "holdout.json"
HOLDOUT_ONLY = False  # set by --holdout-only (the in-sample tables are then the committed presets')


def holdout_names(preset: str) -> tuple[str, ...]:
    """What a one-load fit adjusts: the fitted names less the per-kg slopes, which one load
    cannot separate from the load-free terms (T_c + c_m m is one number at one m); those stay
    at the unfitted base's values, so nothing fitted on the held-out load leaks in."""
    return tuple(n for n in presets.FITTED[preset] if not n.endswith("_per_kg"))


def holdout(preset: str) -> dict:
    """Fit on each load's three tests, predict the other's: {fit load: (params, rows of the other)}."""
    out = {}
    for fit_load, other in ((10.0, 15.0), (15.0, 10.0)):
        p = fit(preset, LOADS[fit_load], holdout_names(preset))
        out[fit_load] = (p, table(p, COL[preset], LOADS[other]))
    return out


def target_rows(column: str) -> list[float]:
    """Speed-cell deviation % of a controller whose speed sits exactly on the target."""
    return [100.0 * (sc.final_target - PAPER_TABLES[n][column][0]) / PAPER_TABLES[n][column][0]
            for n, sc in PAPER_TESTS.items()]


def markdown(results: dict, held: dict | None = None) -> str:
    how = "python scripts/fit_presets.py" + (" --holdout-only" if held and HOLDOUT_ONLY else "")
    out = ["# Calibration against the paper's Tables 2 and 3", "",
           f"Generated by `{how}` on {datetime.date.today()}.", "",
           f"RMS window: from the first sample within {metrics.REACH_BAND:.0%} of the target (or below it) "
           f"for {metrics.RMS_WINDOW:g} s; signals as measured (load cell × 238 mm arm, speed sensor); "
           "controller: the paper's PID + shifting rule (`baselines.PaperPID`), dt = 0.01 s, seed 0.", ""]
    for preset, (p, rows) in results.items():
        fitted = ", ".join(f"{n} = {getattr(p.sensors, n[8:]) if n.startswith('sensors.') else getattr(p, n):.4g}"
                           for n in presets.FITTED[preset])
        worst = max(abs(r[4]) for r in rows)
        out += [f"## `{preset}` preset vs the paper's {'simulation' if preset == 'paper' else 'experiment'} column",
                "", f"Fitted: {fitted}.  Worst cell: {worst:.2f} %.", "",
                "| test | quantity | paper | mrb-gym | deviation % |", "|---|---|---|---|---|"]
        out += [f"| {a} | {b} | {c:.3f} | {d:.3f} | {e:+.2f} |" for a, b, c, d, e in rows]
        out.append("")
    if held:
        out += holdout_markdown(results, held)
    return "\n".join(out)


def holdout_markdown(results: dict, held: dict) -> list[str]:
    """The out-of-sample section: torque cells predicted from a fit on the other load."""
    out = ["## Out of sample: fit on one load, predict the other", "",
           "The fits above use all twelve cells with 4-5 free parameters, so their deviations are "
           "in-sample.  Here each preset is refitted on one load's three tests (six cells) with the "
           "load-free parameters only (" + ", ".join(f"`{n}`" for n in holdout_names("rig")) + "; the per-kg "
           "slopes stay at the unfitted base values, since one load cannot separate them) and then "
           "predicts the other load's cells.  The torque cells are what this tests: the speed cells "
           "are close to the target by construction (next section).", ""]
    for preset, by_load in held.items():
        w_out = max(abs(r[4]) for _, rows in by_load.values() for r in rows if r[1].startswith("RMS torque"))
        w_in = max(abs(r[4]) for r in results[preset][1] if r[1].startswith("RMS torque"))
        out.append(f"- `{preset}`: worst torque cell {w_out:.1f} % out of sample, {w_in:.1f} % in sample.")
    out.append("")
    for preset, by_load in held.items():
        in_rows = {(r[0], r[1]): r[4] for r in results[preset][1]}
        out += [f"### `{preset}` preset ({'simulation' if preset == 'paper' else 'experiment'} column)", ""]
        for fit_load, (p, rows) in by_load.items():
            fitted = ", ".join(f"{n} = {getattr(p.sensors, n[8:]) if n.startswith('sensors.') else getattr(p, n):.4g}"
                               for n in holdout_names(preset))
            tq = [r for r in rows if r[1].startswith("RMS torque")]
            out += [f"Fitted on {fit_load:g} kg ({fitted}); worst predicted torque cell "
                    f"{max(abs(r[4]) for r in tq):.2f} %.", "",
                    "| held-out test | quantity | paper | predicted | out-of-sample dev. % | in-sample dev. % |",
                    "|---|---|---|---|---|---|"]
            out += [f"| {a} | {b} | {c:.3f} | {d:.3f} | {e:+.2f} | {in_rows[(a, b)]:+.2f} |" for a, b, c, d, e in rows]
            out.append("")
    out += ["## What the speed cells can and cannot show", "",
            f"The RMS window opens when the speed first comes within {metrics.REACH_BAND:.0%} of the target "
            f"and lasts {metrics.RMS_WINDOW:g} s, so it holds the hold phase only.  A controller whose speed "
            "sat exactly on the target would score these speed-cell deviations:", "",
            "| test | target [rad/s] | paper sim | dev. % | paper exp | dev. % |", "|---|---|---|---|---|---|"]
    for (n, sc), ds, de in zip(PAPER_TESTS.items(), target_rows("sim"), target_rows("exp")):
        out.append(f"| {n} | {sc.final_target:.2f} | {PAPER_TABLES[n]['sim'][0]:.2f} | {ds:+.2f} | "
                   f"{PAPER_TABLES[n]['exp'][0]:.2f} | {de:+.2f} |")
    ws, we = max(abs(x) for x in target_rows("sim")), max(abs(x) for x in target_rows("exp"))
    out += ["", f"All six simulation cells are within {ws:.1f} % and all six experiment cells within {we:.1f} % "
            "for a controller that never left the target: a speed cell inside 5 % says the controller holds "
            "near the target, which any working controller does.  It cannot show the transient (the "
            "deceleration is outside the window), the actuator lags, or the drive characteristic, and "
            "it barely separates two presets.  What the speed cells can show: a steady-state offset or "
            "a limit cycle larger than the target's own distance from the printed value (e.g. the "
            "experiment's 70.05 rad/s at the 73.31 rad/s target, -4.4 %).  The torque cells carry the "
            "model information (the hold torque balances the drive at the target speed), and the "
            "out-of-sample table above is the fair figure for them.", ""]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="print the table for the committed presets, fit nothing")
    ap.add_argument("--preset", choices=("paper", "rig"), action="append")
    ap.add_argument("--no-holdout", action="store_true", help="skip the out-of-sample fits (one load -> the other)")
    ap.add_argument("--holdout-only", action="store_true",
                    help="keep the committed presets; run the out-of-sample fits and rewrite docs/calibration.md")
    a = ap.parse_args()
    results = {}
    held = {}
    global HOLDOUT_ONLY
    HOLDOUT_ONLY = a.holdout_only
    for preset in a.preset or ("paper", "rig"):
        p = presets.get_params(preset) if a.check or a.holdout_only else fit(preset)
        rows = table(p, COL[preset])
        results[preset] = (p, rows)
        for r in rows:
            print(f"{preset:5s} {r[0]:18s} {r[1]:18s} paper {r[2]:7.3f} ours {r[3]:7.3f} {r[4]:+6.2f} %")
        if not (a.check or a.holdout_only):
            p.save(presets.preset_file(preset), meta={"fitted_by": "scripts/fit_presets.py",
                                                      "fitted": list(presets.FITTED[preset]),
                                                      "column": COL[preset]})
        if not (a.no_holdout or a.check):
            held[preset] = holdout(preset)
            for fit_load, (_, rows) in held[preset].items():
                for r in rows:
                    print(f"{preset:5s} fit {fit_load:g} kg -> {r[0]:18s} {r[1]:18s} paper {r[2]:7.3f} "
                          f"ours {r[3]:7.3f} {r[4]:+6.2f} %")
    if held:
        HOLDOUT_FILE.write_text(json.dumps(
            {pr: {f"{k:g}": {n: (getattr(p.sensors, n[8:]) if n.startswith("sensors.") else getattr(p, n))
                             for n in holdout_names(pr)} for k, (p, _) in by.items()}
             for pr, by in held.items()}, indent=1) + "\n")
    if not a.check:
        (ROOT / "docs").mkdir(exist_ok=True)
        (ROOT / "docs" / "calibration.md").write_text(markdown(results, held))


if __name__ == "__main__":
    main()
