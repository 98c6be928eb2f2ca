"""The presets reproduce the paper's Tables 2 and 3 (RMS window: see mrb_gym.metrics)."""
from __future__ import annotations

import pytest

from baselines import PaperPID
from mrb_gym import metrics, presets, rollout
from mrb_gym.scenarios import PAPER_TABLES, PAPER_TESTS


def _cells(preset, column):
    """(test, "speed"|"torque") -> deviation % of the paper PID on ``preset`` from the paper column."""
    p = presets.get_params(preset)
    out = {}
    for name, sc in PAPER_TESTS.items():
        tr = rollout.run(PaperPID(), sc, p, seed=0)
        ours = metrics.paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target)
        for q, ref, val in zip(("speed", "torque"), PAPER_TABLES[name][column], ours):
            out[(name, q)] = 100.0 * (val - ref) / ref
    return out


def test_paper_preset_matches_simulation_columns_within_5_percent():
    dev = _cells("paper", "sim")
    bad = {k: round(v, 2) for k, v in dev.items() if abs(v) > 5.0}
    assert not bad, f"cells beyond 5 %: {bad}"


def test_rig_preset_matches_experiment_columns_within_documented_tolerance():
    # docs/model.md "Calibration": four rig cells miss 5 % (worst 6.7 %); we claim 8 of 12 within 5 %, all
    # within 7.5 %.  The count depends on the noise realization: seeds 0-5 give 7-9 cells within 5 %
    # (with the sensor-noise stream before 2026-12-15 as with today's), seed 0 gives 8.
    dev = _cells("rig", "exp")
    bad = {k: round(v, 2) for k, v in dev.items() if abs(v) > 7.5}
    assert not bad, f"cells beyond 7.5 %: {bad}"
    assert sum(abs(v) <= 5.0 for v in dev.values()) >= 8


def test_rms_window_opens_at_reach():
    import numpy as np
    t = np.arange(0, 10, 0.01)
    w = np.where(t < 2, 100 - 40 * t, 20.0)
    target = np.full_like(t, 20.0)
    rs, rt = metrics.paper_rms(t, w, np.full_like(t, 3.0), target)
    assert rs == pytest.approx(20.0, rel=1e-3) and rt == pytest.approx(3.0)
    assert np.isnan(metrics.paper_rms(t, w + 100, w, target)[0])


#: %, documented out-of-sample limits (docs/calibration.md, "Out of sample"): the worst held-out
#: torque cell of a one-load fit, with ~1 point of margin over the figure there.
HOLDOUT_TORQUE_LIMIT = {"paper": 15.0, "rig": 18.5}


@pytest.mark.parametrize("preset", ["paper", "rig"])
def test_torque_cells_out_of_sample(preset):
    """The one-load fits of scripts/fit_presets.py (parameters in mrb_gym/data/holdout.json)
    predict the other load's torque cells within the documented limit, and worse than in-sample:
    the per-kg drive slopes carry real information the one-load fit does not have."""
    import dataclasses
    import json

    held = json.loads((presets.DATA / "holdout.json").read_text())[preset]
    base = presets.BASES[preset]
    worst_in = max(abs(v) for (n, q), v in _cells(preset, {"paper": "sim", "rig": "exp"}[preset]).items()
                   if q == "torque")
    for fit_load, other in (("10", 15.0), ("15", 10.0)):
        vals = held[fit_load]
        kw = {k: v for k, v in vals.items() if not k.startswith("sensors.")}
        sens = {k[8:]: v for k, v in vals.items() if k.startswith("sensors.")}
        p = base.replace(**kw, **({"sensors": dataclasses.replace(base.sensors, **sens)} if sens else {}))
        devs = []
        for name, sc in PAPER_TESTS.items():
            if sc.load_mass != other:
                continue
            tr = rollout.run(PaperPID(), sc, p, seed=0)
            rt = metrics.paper_rms(tr.t, tr.speed_measured, tr.torque_measured, tr.target)[1]
            ref = PAPER_TABLES[name]["sim" if preset == "paper" else "exp"][1]
            devs.append(100.0 * (rt - ref) / ref)
        worst = max(abs(d) for d in devs)
        assert worst <= HOLDOUT_TORQUE_LIMIT[preset], (fit_load, devs)
        assert worst > worst_in  # held-out cells are the harder test

