"""Closed-loop roll-outs of a Policy on the simulated rig (the loop evaluate.py and the fits use)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .envs.core import BatchSim, check_action
from .plant.params import PlantParams
from .scenarios import Scenario


@dataclass
class Trace:
    """One episode, sampled at the control period after each step (SI units)."""

    scenario: str
    t: NDArray  # s
    speed: NDArray  # rad/s, true
    speed_measured: NDArray  # rad/s
    target: NDArray  # rad/s
    torque: NDArray  # N·m, true brake torque
    torque_measured: NDArray  # N·m, load cell × arm
    current: NDArray  # A, true coil current
    command: NDArray  # A, command after the driver clip
    temperature: NDArray  # °C
    reward: NDArray  # -
    terminated: bool  # True if the episode ended early (the wheel stalled)
    duration: float = 20.0  # s, the scenario's duration (a stalled trace is shorter)

    @property
    def stalled(self) -> bool:
        return self.terminated

    @property
    def charged_iae(self) -> float:
        """rad, IAE over the scenario's duration, a stall charged its final error for the rest
        (``metrics.charged_iae``); equal to minus the env's default return less its slew term."""
        from .metrics import charged_iae

        return charged_iae(self, self.duration)


def run(policy, scenario: Scenario, preset: "str | PlantParams" = "paper", seed: int = 0,
        noise: bool | None = None, dt: float = 0.01, substeps: int = 1, randomize=False) -> Trace:
    """Run ``policy`` through ``scenario`` for its full duration."""
    sim = BatchSim(1, preset=preset, scenario=scenario, noise=noise, dt=dt, substeps=substeps, scalar=True,
                   randomize=randomize)
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    policy.reset()
    steps = int(round(scenario.duration / dt))
    cols = {k: np.empty(steps) for k in ("t", "speed", "speed_measured", "target", "torque", "torque_measured",
                                          "current", "command", "temperature", "reward")}
    obs = sim.observe()
    start = np.array([True])
    term = False
    k = 0
    for k in range(steps):
        a, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start = np.array([False])
        u = float(check_action(a, (1,))[0])
        r, term = sim.step(u, rng)
        obs = sim.observe()
        info = sim.info()
        for name in cols:
            cols[name][k] = r if name == "reward" else info["time" if name == "t" else name]
        if term:
            break
    n = k + 1
    return Trace(scenario.name, *(cols[c][:n] for c in ("t", "speed", "speed_measured", "target", "torque",
                                                        "torque_measured", "current", "command",
                                                        "temperature", "reward")), bool(term), scenario.duration)


def run_suite(policy, scenarios: Sequence[Scenario], preset: "str | PlantParams" = "paper", seed: int = 0,
              noise: bool | None = None, dt: float = 0.01, substeps: int = 1, randomize=False) -> list[Trace]:
    """Roll ``policy`` over ``scenarios``: the one suite runner (evaluate.py, train.py's evaluation,
    the acceptance figures and the teacher search all call it).

    The seeding rule: scenario k (0-based) runs with ``seed + k``, so a suite's sensor noise and
    randomization are fixed by ``seed`` and each episode differs from the next.
    """
    return [run(policy, sc, preset=preset, seed=seed + k, noise=noise, dt=dt, substeps=substeps,
                randomize=randomize) for k, sc in enumerate(scenarios)]
