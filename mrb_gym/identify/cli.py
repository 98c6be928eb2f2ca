"""``python -m mrb_gym.identify``: identify a rig's parameters from a tick log (see the package docstring).

Every input is checked before the fit (which takes tens of seconds): the base parameters, the
plant step, the parameters to hold, the log, and that ``--out`` and ``--plot`` can be written
(``mrb_gym.validation``; a missing directory is created).
A parameter the log leaves open is kept from ``--base`` and said so in one line when a log
cannot be expected to pin it (``Param.holdable``: viscosity, the load cell's offset and dead
band); any other is refused (exit 2) with what to do.  The parameter file is written before the
plot, so a plot that fails loses nothing.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import presets
from ..validation import check_output_file
from . import __doc__ as PACKAGE_DOC
from .fit import MAX_REL_CI, fit_holding
from .quantities import BY_NAME
from .replay import PLANT_DT, read_log
from .report import format_report, plot_fit

PROG = "python -m mrb_gym.identify"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=PROG, description=PACKAGE_DOC.split("\n\n")[0])
    ap.add_argument("log", help="tick log CSV of `python -m hw_adapter run` (ideally --policy excite)")
    ap.add_argument("--out", required=True, help="identified PlantParams JSON (loads wherever a preset does)")
    ap.add_argument("--force", action="store_true", help="overwrite an existing --out")
    ap.add_argument("--base", default="rig", help="start point and source of unfitted parameters: rig, paper or .json")
    ap.add_argument("--plot", default=None, help="PNG of measured vs re-simulated response")
    ap.add_argument("--dt", type=float, default=PLANT_DT, help="plant step of the rig, s (emulator: 0.002)")
    ap.add_argument("--hold", default="", help="comma-separated parameters to keep from --base")
    ap.add_argument("--strict", action="store_true",
                    help="refuse, rather than hold, a parameter the log leaves open (viscosity, load-cell offset "
                         "and clearance included)")
    ap.add_argument("--no-stages", action="store_true", help="joint fit only (skip the staged start)")
    ap.add_argument("--max-rel-ci", type=float, default=MAX_REL_CI,
                    help=f"refuse if a parameter's 95 %% CI half-width exceeds this fraction (default {MAX_REL_CI:g})")
    ap.add_argument("--max-nfev", type=int, default=40, help="evaluations per least-squares call")
    return ap


def check_inputs(a: argparse.Namespace) -> list[str]:
    """The parameters to hold, after every check that needs no fit (ValueError, one line)."""
    if not (math.isfinite(a.dt) and 0 < a.dt <= 0.1):
        raise ValueError(f"--dt must be in (0, 0.1] s, got {a.dt!r}")
    if not a.max_rel_ci > 0:
        raise ValueError(f"--max-rel-ci must be > 0, got {a.max_rel_ci!r}")
    if a.max_nfev < 1:
        raise ValueError(f"--max-nfev must be >= 1, got {a.max_nfev}")
    hold = [h.strip() for h in a.hold.split(",") if h.strip()]
    unknown = sorted(set(hold) - set(BY_NAME))
    if unknown:
        raise ValueError(f"--hold: unknown parameter(s) {unknown}; expected some of {sorted(BY_NAME)}")
    if check_output_file(a.out, "--out").exists() and not a.force:
        raise ValueError(f"--out {a.out} exists; choose another path or pass --force to overwrite it")
    if a.plot:
        check_output_file(a.plot, "--plot")
    return hold


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    say = (lambda s: print(f"{PROG}: {s}", file=sys.stderr, flush=True))
    try:
        hold = check_inputs(a)
        base = presets.get_params(a.base)
        log = read_log(a.log)
        res = fit_holding(log, base, hold=hold, max_rel_ci=a.max_rel_ci,
                          say=say, staged=not a.no_stages, max_nfev=a.max_nfev,
                          progress=lambda s: print(s, file=sys.stderr, flush=True), dt=a.dt,
                          auto_hold=not a.strict)
    except (ValueError, OSError) as e:
        print(f"{PROG}: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    print(format_report(res))
    try:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        res.params.save(a.out, meta=res.meta(a.base))
    except OSError as e:
        print(f"{PROG}: error: cannot write --out {a.out}: {e.strerror}", file=sys.stderr)
        return 2
    print(f"parameters {a.out}")
    if a.plot:
        try:
            Path(a.plot).parent.mkdir(parents=True, exist_ok=True)
            plot_fit(res, a.plot)
        except (OSError, ValueError) as e:
            print(f"{PROG}: error: cannot write --plot {a.plot}: {e}; the parameters are in {a.out}", file=sys.stderr)
            return 2
        print(f"plot {a.plot}")
    return 0
