"""``MRBrake-v0``: wheel-speed control of the MR-brake quarter-vehicle test rig."""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from . import observation as ob
from .core import BatchSim, Randomization, RewardConfig, check_scalar_action, reset_options


class MRBrakeEnv(gym.Env):
    """MR-brake wheel-speed tracking.

    Description
    -----------
    A motor drives a shaft and a steel load through a V-belt; an MR brake on the shaft
    slows it.  The agent sets the brake's coil current to make the wheel speed follow a
    target (the paper's sudden-braking tests: 127.5 rad/s down to 31.42, 52.37 or
    73.31 rad/s at 10 or 15 kg).  The plant is ``mrb_gym.plant.dynamics.step``: drive,
    bearings, Bingham brake torque from a yield-stress curve plus the viscous Eq. 7 term,
    driver clip → dead time → coil lag → magnetic lag, fluid temperature with derating.

    Action Space
    ------------
    ``Box(0, i_max, (1,), float32)``: coil-current command in A (i_max = 8 A by default).
    Values outside are saturated as the driver would; NaN or inf raises ``ValueError``.

    Observation Space
    -----------------
    ``Box(LOW, HIGH, (8,), float32)``, measured signals only (see ``observation.py``):
    ``[ω/150, ω_d/150, (ω − ω_d)/10, (Δω/dt)/50, u_prev/i_max, i_meas/i_max, T_meas/10, z/2]``
    with speeds in rad/s, torque in N·m (load cell × 238 mm arm), currents in A, and z (rad) the
    integral of ω − ω_d while within max(10 % of ω_d, 2 rad/s) of the target with an
    unsaturated last command (0 otherwise: anti-windup).

    Rewards
    -------
    By default (``RewardConfig(kind="iae")``) the episode return is minus the evaluation's charged
    IAE in rad (``mrb_gym.metrics.charged_iae``), less a small chattering term::

        r = −|ω − ω_d| dt / 1 rad − 0.002 |Δu| / i_max           (true speed, after each step)

    and on a stall, once, −|ω − ω_d| (T − t) / 1 rad: the final error charged for the rest of the
    test's duration T, so stalling never pays.  Returns therefore rank policies exactly as the
    evaluation's IAE does.  ``RewardConfig`` documents the options (energy weight, the earlier
    saturated shape).

    Starting State
    --------------
    Free running at the scenario's initial speed (the drive's set speed), zero current,
    ambient temperature; the target steps at t = 0.

    Episode End
    -----------
    Terminated when the wheel stalls (ω < 1 rad/s with a target above 5 rad/s).
    Truncated when the scenario's duration has run (20 s for the paper's tests, whatever ``dt``):
    the time limit is in seconds and set by the env itself, not by a step-count TimeLimit.

    Arguments
    ---------
    preset : "paper" | "rig" | path to a parameter JSON | PlantParams
    params : a parameter JSON path or PlantParams (e.g. from ``mrb_gym.identify``); overrides preset
    scenario : a paper test name (e.g. "paper-10kg-300rpm"), "paper" (one of the six at
        random), "random" (seeded sampler), "multistep", a Scenario or a scenario .json
    randomize : bool or Randomization, domain randomization drawn from the env's RNG
    noise : bool or None, sensor noise of the preset (None: as the preset says)
    dt : control period, s; reward : RewardConfig; render_mode : None | "rgb_array"
    ``reset(options={"scenario": S})`` runs scenario S (a name, Scenario or .json) for that
    episode only; any other option key is a ValueError naming it.

    Info
    ----
    ``core.INFO_KEYS``, the same in the single, vector and SB3 envs: true ``speed`` (rad/s),
    ``torque`` (N·m), ``current`` (A), ``temperature`` (°C), ``target`` (rad/s), ``command`` (A,
    after the driver clip), ``time`` (s), measured ``speed_measured`` and ``torque_measured``, and
    the ``scenario`` name.

    Version History
    ---------------
    v0: initial release.  Since 0.2: the return is minus the charged IAE (was a saturated
    error penalty with a one-off stall penalty); the time limit is the scenario's duration in
    seconds (was 2000 steps whatever dt); ``reset(options=...)`` takes a scenario.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}  # one frame per control period

    def __init__(self, preset: Any = "paper", scenario: Any = "paper", randomize: bool | Randomization = False,
                 noise: bool | None = None, dt: float = 0.01, reward: RewardConfig | None = None,
                 substeps: int = 1, render_mode: str | None = None, params: Any = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.sim = BatchSim(1, preset=preset, scenario=scenario, randomize=randomize, noise=noise, dt=dt,
                            reward=reward, substeps=substeps, scalar=True, params=params)
        self.render_mode = render_mode
        self.i_max = self.sim.i_max
        self.action_space = spaces.Box(0.0, self.i_max, (1,), np.float32)
        self.observation_space = spaces.Box(ob.LOW, ob.HIGH, dtype=np.float32)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.sim.dt))}
        self._trace: list[tuple] = []
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.reset(self.np_random, scenario=reset_options(options).get("scenario"))
        self._started = True
        self._trace = []
        self._record()
        return self.sim.observe(), self.sim.info()

    def step(self, action):
        if not self._started:
            raise ResetNeeded("MRBrakeEnv: call reset() before step()")
        sim = self.sim
        r, stalled = sim.step(check_scalar_action(action), self._np_random)  # set by reset (the property checks)
        if self.render_mode is not None:
            self._record()
        trunc = not stalled and sim.steps >= sim.horizon  # sim.truncated(), inlined (the hot path)
        return sim.observe(), float(r), bool(stalled), trunc, sim.info()

    def _record(self) -> None:
        if self.render_mode is not None:
            s = self.sim
            self._trace.append((s.t, s.state.omega, s.target, s.state.torque, s.state.i_coil))

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise ResetNeeded("MRBrakeEnv: call reset() before render()")
        from ..plotting import trace_frame_rgb

        sc = self.sim.scenarios[0]
        return trace_frame_rgb(np.array(self._trace, dtype=float), self.i_max, sc.duration,
                               speed_max=max(150.0, 1.1 * sc.omega0))
