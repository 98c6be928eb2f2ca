"""Do the identification's 95 % intervals hold?  Coverage over seeded recordings of a known rig.

``python benchmarks/identify_coverage.py [--seeds 20] [--duration 20] [--out runs/identify/coverage.jsonl]``

The rig is ``identify_targets.truth_params()`` (the rig preset with every quantity moved 10-30 %,
the bearing too, which no log can separate from the drive: a model error the fit must absorb).
Each seed k records ``--duration`` s of the excitation (schedule seed k, sensor-noise seed k) on
the emulator's plant in process (``mrb_gym.identify.synthesize_log``) and identifies it as
``python -m mrb_gym.identify`` does (``fit_holding``: what the log leaves open is held; the
viscosity, which these logs always leave open, is held from the start to save a fit).  For each
parameter it counts the recordings whose interval contains the truth, for the intervals the fit
reports (HAC plus the held parameters' share, ``consider_covariance``), for HAC alone
(``hac_covariance``) and for the white-residual ones (``inv(JᵀJ)·s²``).
A 95 % interval should contain the truth in about 19 of 20 (binomial: 17 or fewer is a miss at the
5 % level).  One JSON line per recording goes to ``--out`` as it finishes (a long run loses nothing).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from identify_targets import SCENARIO, record_adapter, truth_params

from mrb_gym import identify as idf
from mrb_gym import presets
from mrb_gym.excitation import ExcitationPolicy

HOLD = ("viscosity",)


def one(seed: int, duration: float, workdir: Path, quick: bool = True, mode: str = "inprocess") -> dict:
    """Record, identify and score one seed: per parameter the error and whether each interval holds it.

    ``mode`` ``inprocess``: ``synthesize_log`` (excitation and sensor noise seeded ``seed``);
    ``adapter``: the adapter's spawned emulator process, loop and log over Modbus TCP
    (``identify_targets.record_adapter`` under SCHED_FIFO; excitation seeded ``seed``, real timing)."""
    truth = truth_params()
    log = workdir / f"excite-{mode}-{seed}.csv"
    if mode == "adapter":
        truth_file = workdir / "truth.json"
        if not truth_file.exists():
            truth.save(truth_file)
        log.unlink(missing_ok=True)
        record_adapter(truth_file, log, duration, seed, realtime=True)
    else:
        idf.synthesize_log(log, truth, ExcitationPolicy(dt=0.01, seed=seed, duration=duration),
                           scenario=SCENARIO, duration=duration, seed=seed)
    # viscosity held from the start (what fit_holding ends on for these logs, one fit cheaper); the
    # search starts at the truth's fitted quantities and runs joint only (the optimum is the same as
    # from the rig preset, fewer evaluations); unfitted parameters stay the rig preset's, as in use
    base = presets.get_params("rig")
    start = idf.with_values(base, {**idf.values_of(truth), "viscosity": base.viscosity})
    res = idf.fit_holding(idf.read_log(log), start, hold=HOLD, staged=not quick)
    tv = idf.values_of(truth)
    tv["drive_speed"] = presets.drive_speed_for(127.5, truth)  # the scenario sets it
    rows = {}
    for k, e in res.estimates.items():
        rows[k] = {"value": e.value, "truth": tv[k]}
        for kind, est in (("reported", e), ("hac", res.estimates_hac[k]), ("iid", res.estimates_iid[k])):
            rows[k][kind] = [est.ci_low, est.ci_high]
            rows[k][f"in_{kind}"] = est.ci_low <= tv[k] <= est.ci_high
    return {"seed": seed, "mode": mode, "duration_s": duration, "hac_lags": res.hac_lags, "held": res.held, "parameters": rows}


KINDS = ("reported", "hac", "iid")


def _half(r: dict, kind: str) -> float:
    lo, hi = r[kind]
    return 50.0 * (hi - lo) / abs(r["value"]) if r["value"] and math.isfinite(hi - lo) else math.inf


def summarize(records: list[dict]) -> str:
    """Per parameter: recordings whose interval holds the truth, and mean half-widths, per kind."""
    out = [f"{'parameter':24s} {'in 95 % interval: reported   HAC  white':>42s} | "
           f"{'mean ±%: reported    HAC  white':>32s} | mean |err| %"]
    for k in records[0]["parameters"]:
        rs = [r["parameters"][k] for r in records if k in r["parameters"]]
        n = len(rs)
        hits = " ".join(f"{sum(r[f'in_{kind}'] for r in rs):3d}/{n:<3d}" for kind in KINDS)
        widths = " ".join(f"{sum(_half(r, kind) for r in rs) / n:7.2f}" for kind in KINDS)
        err = sum(abs(r["value"] / r["truth"] - 1) * 100 if r["truth"] else 0.0 for r in rs) / n
        out.append(f"{k:24s} {hits:>42s} | {widths:>32s} | {err:8.2f}")
    held = sorted({k for r in records for k in r["held"]})
    out.append(f"{len(records)} recordings; held: {', '.join(held) or 'none'}; "
               f"HAC lags {min(r['hac_lags'] for r in records)}-{max(r['hac_lags'] for r in records)} samples")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="recordings (seeds 0..N-1)")
    ap.add_argument("--duration", type=float, default=20.0, help="s of excitation per recording")
    ap.add_argument("--out", default="runs/identify/coverage.jsonl", help="one JSON line per recording")
    ap.add_argument("--summarize", action="store_true", help="only print the table of an existing --out")
    ap.add_argument("--mode", choices=("inprocess", "adapter"), default="inprocess",
                    help="inprocess: synthesize_log; adapter: the spawned emulator over Modbus TCP (real timing)")
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--step", type=int, default=1, help="seed stride (run several processes: --start k --step m)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if not a.summarize:
        out.parent.mkdir(parents=True, exist_ok=True)
        done = {json.loads(ln)["seed"] for ln in out.read_text().splitlines()} if out.exists() else set()
        for seed in range(a.start, a.seeds, a.step):
            if seed in done:
                continue
            t0 = time.perf_counter()
            try:
                rec = one(seed, a.duration, out.parent, mode=a.mode)
            except SystemExit as e:  # a recording the loaded machine's stalls tripped: say so, go on
                print(f"seed {seed}: recording failed ({e}); skipped", flush=True)
                continue
            with out.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            miss = [k for k, r in rec["parameters"].items() if not r["in_reported"]]
            print(f"seed {seed}: {time.perf_counter() - t0:.0f} s, misses {miss or 'none'}", flush=True)
    records = [json.loads(ln) for ln in out.read_text().splitlines()]
    print(summarize(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
