"""``python -m mrb_gym.identify``: identify a rig's parameters from a tick log (see the package docstring)."""
from __future__ import annotations

import argparse
import sys

from .. import presets
from . import __doc__ as PACKAGE_DOC
from .fit import MAX_REL_CI, fit
from .replay import PLANT_DT, read_log
from .report import format_report, plot_fit


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mrb_gym.identify", description=PACKAGE_DOC.split("\n\n")[0])
    ap.add_argument("log", help="tick log CSV of `python -m hw_adapter run` (ideally --policy excite)")
    ap.add_argument("--out", required=True, help="identified PlantParams JSON (loads wherever a preset does)")
    ap.add_argument("--base", default="rig", help="start point and source of unfitted parameters: rig, paper or .json")
    ap.add_argument("--plot", default=None, help="PNG of measured vs re-simulated response")
    ap.add_argument("--dt", type=float, default=PLANT_DT, help="plant step of the rig, s (emulator: 0.002)")
    ap.add_argument("--hold", default="", help="comma-separated parameters to keep from --base")
    ap.add_argument("--no-stages", action="store_true", help="joint fit only (skip the staged start)")
    ap.add_argument("--max-rel-ci", type=float, default=MAX_REL_CI,
                    help=f"refuse if a parameter's 95 %% CI half-width exceeds this fraction (default {MAX_REL_CI:g})")
    ap.add_argument("--max-nfev", type=int, default=40, help="evaluations per least-squares call")
    a = ap.parse_args(argv)
    try:
        base = presets.get_params(a.base)
        if not (0 < a.dt <= 0.1):
            raise ValueError(f"--dt must be in (0, 0.1] s, got {a.dt!r}")
        log = read_log(a.log)
        hold = [h.strip() for h in a.hold.split(",") if h.strip()]
        res = fit(log, base, dt=a.dt, hold=hold, staged=not a.no_stages, max_rel_ci=a.max_rel_ci,
                  max_nfev=a.max_nfev, progress=lambda s: print(s, file=sys.stderr, flush=True))
    except ValueError as e:
        print(f"identify: {e}", file=sys.stderr)
        return 2
    print(format_report(res))
    res.params.save(a.out, meta=res.meta(a.base))
    print(f"parameters {a.out}")
    if a.plot:
        plot_fit(res, a.plot)
        print(f"plot {a.plot}")
    return 0

