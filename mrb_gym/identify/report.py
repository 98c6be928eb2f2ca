"""The fit's report: a text table of the estimates and intervals, and a PNG of the re-simulated response."""
from __future__ import annotations

from pathlib import Path

from .fit import FitResult
from .quantities import NUISANCE
from .replay import OUTPUTS, UNITS


def format_report(res: FitResult) -> str:
    """Each estimate with its 95 % CI, and the residual RMS per output."""
    lines = [f"{'parameter':24s} {'value':>12s} {'95 % CI':>27s} {'±%':>6s}  unit"]
    for k, e in res.estimates.items():
        tag = "  (operating point)" if k in NUISANCE else ""
        lines.append(f"{k:24s} {e.value:12.5g} [{e.ci_low:12.5g}, {e.ci_high:12.5g}] "
                     f"{100 * e.rel_halfwidth:6.2f}  {e.unit}{tag}")
    lines.append("residual RMS: " + ", ".join(f"{o} {res.rms[o]:.4g} {UNITS[o]} (noise {res.noise[o]:.3g})"
                                              for o in OUTPUTS))
    return "\n".join(lines)


def plot_fit(res: FitResult, path: "str | Path") -> None:
    """PNG of measured against re-simulated speed, load-cell torque and coil current."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = res.replay
    t = rep.t - rep.t[0]
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for a, o in zip(ax, OUTPUTS):
        a.plot(t, rep.meas[o], lw=0.6, alpha=0.7, label="measured")
        a.plot(t, res.sim[o], lw=0.9, label="re-simulated (identified)")
        a.set_ylabel(f"{o} [{UNITS[o]}]")
        a.text(0.01, 0.92, f"RMS residual {res.rms[o]:.3g} {UNITS[o]}", transform=a.transAxes, fontsize=8, va="top")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[-1].set_xlabel("time [s]")
    ax[0].set_title(f"identification of {Path(res.log.path).name}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
