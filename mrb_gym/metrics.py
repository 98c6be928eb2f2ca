"""Response metrics.  The paper's RMS values (Tables 2, 3) use the window defined here."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: The RMS window: it opens when the speed first comes within REACH_BAND of the target
#: (the paper's speed RMS values sit within 0.5 % of the target, so the window cannot hold
#: the deceleration) and lasts RMS_WINDOW seconds.
REACH_BAND = 0.01  # fraction of the target
RMS_WINDOW = 5.0  # s


def reach_index(speed: NDArray, target: NDArray, band: float = REACH_BAND) -> int | None:
    """First sample at which |ω − ω_d| ≤ band·ω_d (or ω ≤ ω_d), None if never."""
    hit = (np.abs(speed - target) <= band * np.abs(target)) | (speed <= target)
    k = np.flatnonzero(hit)
    return int(k[0]) if k.size else None


def paper_rms(t: NDArray, speed: NDArray, torque: NDArray, target: NDArray,
              window: float = RMS_WINDOW, band: float = REACH_BAND) -> tuple[float, float]:
    """(RMS speed rad/s, RMS torque N·m) over the paper-table window; NaN if never reached."""
    k = reach_index(speed, target, band)
    if k is None:
        return float("nan"), float("nan")
    sel = (t >= t[k]) & (t < t[k] + window - 1e-9)
    return float(np.sqrt(np.mean(speed[sel] ** 2))), float(np.sqrt(np.mean(torque[sel] ** 2)))
