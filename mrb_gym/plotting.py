"""Plots shared by the env's rgb_array render and evaluate.py (matplotlib, Agg backend)."""
from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def trace_figure_rgb(trace: np.ndarray, i_max: float) -> np.ndarray:
    """RGB array (H, W, 3) of speed, target, torque and current against time.

    ``trace`` columns: time s, speed rad/s, target rad/s, torque N·m, current A.
    """
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(6, 5), sharex=True, dpi=80)
    t = trace[:, 0]
    ax[0].plot(t, trace[:, 1], label="speed")
    ax[0].plot(t, trace[:, 2], "k--", label="target")
    ax[0].set_ylabel("ω [rad/s]")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, trace[:, 3], color="tab:red")
    ax[1].set_ylabel("T_brake [N·m]")
    ax[2].plot(t, trace[:, 4], color="tab:green")
    ax[2].set_ylim(-0.05 * i_max, 1.05 * i_max)
    ax[2].set_ylabel("i [A]")
    ax[2].set_xlabel("t [s]")
    fig.tight_layout()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img
