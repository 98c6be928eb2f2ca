"""Learning-rate and clip-range schedules from a config value: a number, or rl-baselines3-zoo's
``"lin_<v>"`` (linear from v to 0 over the run)."""
from __future__ import annotations

import time


class Linear:
    """v0 × the share of the run left, as SB3 calls a schedule (``progress_remaining``, 1 → 0).

    With ``budget_s`` the run also ends on the wall clock (road training stops at its budget):
    the share left is then the smaller of SB3's step progress and the budget's, counted from
    ``start()``, so the step reaches 0 at whichever end comes first.  A class, not a closure,
    so a saved model pickles it.
    """

    def __init__(self, v0: float, budget_s: float | None = None) -> None:
        self.v0, self.budget_s, self.t0 = float(v0), budget_s, None

    def start(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, progress_remaining: float) -> float:
        left = progress_remaining
        if self.budget_s and self.t0 is not None:
            left = min(left, 1.0 - (time.perf_counter() - self.t0) / self.budget_s)
        return self.v0 * max(left, 0.0)


def schedule(v: "float | str", budget_s: float | None = None) -> "float | Linear":
    """A constant, or ``"lin_<v>"``: linear from v to 0 over the run (``Linear``; ``budget_s`` as there)."""
    if isinstance(v, str):
        if not v.startswith("lin_"):
            raise ValueError(f"a schedule must be a number or 'lin_<number>', got {v!r}")
        try:
            v0 = float(v[4:])
        except ValueError:
            raise ValueError(f"a schedule must be a number or 'lin_<number>', got {v!r}") from None
        return Linear(v0, budget_s)
    return float(v)
