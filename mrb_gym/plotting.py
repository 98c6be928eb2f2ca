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


# -- the env's rgb_array frame: drawn in numpy (a matplotlib figure per frame costs 0.3-0.9 s) --
_BG, _GRID, _AXIS = (255, 255, 255), (225, 225, 225), (90, 90, 90)
_BLUE, _BLACK, _RED, _GREEN = (31, 119, 180), (0, 0, 0), (214, 39, 40), (44, 160, 44)


def _polyline(img: np.ndarray, x: np.ndarray, y: np.ndarray, color: tuple) -> None:
    """Draw the samples (x, y) in pixels (ints) as a connected line: at each sample's column a
    vertical span from the previous sample's row to its own."""
    if x.size == 0:
        return
    prev = np.concatenate(([y[0]], y[:-1]))
    lo, hi = np.minimum(prev, y), np.maximum(prev, y)
    # the spans' pixels listed one by one (a few per sample), not a (rows, samples) mask
    n = hi - lo + 1
    first = np.cumsum(n) - n  # each span's first entry in the list
    r = np.arange(int(n.sum())) + np.repeat(lo - first, n)
    img[r, np.repeat(x, n)] = color


def trace_frame_rgb(trace: np.ndarray, i_max: float, duration: float, speed_max: float,
                    torque_max: float = 10.0, width: int = 480, height: int = 360) -> np.ndarray:
    """RGB frame (height, width, 3) uint8 of the episode so far, for ``render()`` and video.

    Three panels over the scenario's ``duration`` s (fixed axes, so a video's frames line up):
    speed (blue) and target (black), 0..``speed_max`` rad/s; brake torque (red),
    0..``torque_max`` N·m; coil current (green), 0..``i_max`` A.  Grid lines at quarters.
    ``trace`` columns: time s, speed rad/s, target rad/s, torque N·m, current A.
    """
    return panels_frame_rgb(trace, duration, ((speed_max, ((1, _BLUE), (2, _BLACK))), (torque_max, ((3, _RED),)),
                                              (i_max, ((4, _GREEN),))), width, height)


def panels_frame_rgb(trace: np.ndarray, duration: float, panels, width: int = 480, height: int = 360) -> np.ndarray:
    """RGB frame (height, width, 3) uint8: panels stacked over 0..``duration`` s of ``trace``'s
    column 0 (time, s), each ``(top, ((column, colour), ...))`` drawing those columns from 0 to
    ``top`` (their unit), with grid lines at quarters.  No matplotlib: a few ms a frame."""
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[...] = _BG
    m = 8  # margin, px
    ph = (height - (len(panels) + 1) * m) // len(panels)  # panel height, px
    x0, x1 = m, width - m
    t = trace[:, 0] if len(trace) else np.zeros(0)
    xs = np.clip(np.rint(x0 + (x1 - x0) * t / max(duration, 1e-9)).astype(int), x0, x1)
    for j, (top, series) in enumerate(panels):
        y0 = m + j * (ph + m)
        for q in (0.25, 0.5, 0.75):
            img[y0 + int(round((1 - q) * ph)), x0:x1 + 1] = _GRID
            img[y0:y0 + ph + 1, x0 + int(round(q * (x1 - x0)))] = _GRID
        img[y0, x0:x1 + 1] = img[y0 + ph, x0:x1 + 1] = _AXIS
        img[y0:y0 + ph + 1, x0] = img[y0:y0 + ph + 1, x1] = _AXIS
        for col, color in series:
            v = trace[:, col] if len(trace) else np.zeros(0)
            ys = np.clip(np.rint(y0 + ph * (1 - v / max(top, 1e-9))).astype(int), y0, y0 + ph)
            _polyline(img[:, :], xs, ys, color)
    return img
