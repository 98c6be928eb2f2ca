"""Road braking on the rig path: the vehicle a road-load dynamometer emulates, and a road policy's run.

Two halves (docs/road.md "On the rig", docs/regmap.md "Road-load signals"):

* the rig side, :class:`RoadPlant`: what ``python -m hw_adapter.emulator --road`` simulates.  It is
  ``mrb_gym.envs.road.RoadSim`` (n = 1): the env's quarter car, stepped by the env's plant step
  ``mrb_gym.plant.road.step``, with its surfaces, surface changes and sensor models, at the
  emulator's plant step (default 2 ms; the mechanics' Heun substep stays the preset's 1 ms).  It
  serves the wheel speed, the brake torque (as the reaction force at the torque arm), the measured
  coil current and temperature, and what the dyno's road-load model computes: the vehicle speed,
  its longitudinal acceleration and the distance travelled.
* the controller side, :class:`RoadObserver`: the loop's observer for a road policy.  It builds the
  observation exactly as ``MRBrakeRoad-v0`` does (``mrb_gym.envs.road.RoadObservationTracker``),
  and ends the run at the preset's stop speed.  From the tick log, :func:`road_report` gives the
  run's road metrics (stopping distance, stop time, lock time: ``mrb_gym.road_eval.road_metrics``,
  as for the suite) beside the simulated run's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


def road_preset(spec, dt: float | None = None):
    """The road preset ``spec`` (``vehicle``, ``rig``) stepped every ``dt`` s (None: its own 10 ms),
    with as many Heun substeps as keep the mechanics' substep at the preset's (1 ms)."""
    from mrb_gym.road_presets import get_road_preset

    p = get_road_preset(spec)
    if dt is None or dt == p.dt:
        return p
    h = p.dt / p.substeps
    return replace(p, dt=float(dt), substeps=max(1, int(round(dt / h))))


def road_scenario(spec: str | None, preset):
    """The road scenario named ``spec`` (``SURFACE-V0`` or ``FIRST>SECOND-V0``; None: dry asphalt at the
    preset's middle speed); a bad name is a one-line ValueError."""
    from mrb_gym.road_presets import road_scenario as by_name

    if spec is None:
        spec = f"dry-asphalt-{preset.speeds[len(preset.speeds) // 2]:g}"
    return by_name(spec, preset)


class RoadPlant:
    """The quarter car of a road-load dynamometer, for the emulator (``RigEmulator(road=...)``).

    Parameters
    ----------
    preset : str or RoadPreset
        Road preset (``vehicle`` or ``rig``).
    scenario : str or RoadScenario or None
        The stop (``mrb_gym.road_presets.road_scenario`` names; None: dry asphalt, middle speed).
    dt : float
        Plant step, s (the emulator's ``--dt``).
    noise : bool
        The env's sensor models (``RoadSensors``: wheel-speed and accelerometer noise, the
        vehicle-speed estimate's scale error and noise, the coil-current sensor) on; off: exact signals.
    """

    def __init__(self, preset="vehicle", scenario=None, dt: float = 0.002, noise: bool = True) -> None:
        from mrb_gym.envs.road import RoadSim
        from mrb_gym.road_presets import RoadScenario

        self.preset = road_preset(preset, dt)
        self.scenario = scenario if isinstance(scenario, RoadScenario) else road_scenario(scenario, self.preset)
        self.sim = RoadSim(1, preset=self.preset, surface=self.scenario, noise=noise, scalar=True)
        # one step now loads the compiled plant kernels (0.4-1 s at their first call in a process),
        # so the emulator's first served tick is on time; reset() starts the stop afresh
        self.sim.reset(np.random.default_rng(0))
        self.sim.step(np.zeros(1), np.random.default_rng(0))
        self.i_max = self.sim.i_max  # A
        self.params = self.preset.brake  # the brake's PlantParams (its sensors' torque arm, i_max)
        self.torque_arm = float(self.params.sensors.torque_arm)  # m

    def reset(self, rng: np.random.Generator) -> None:
        """Back to the scenario's initial state (free rolling at v0, brake cold and off)."""
        self.sim.reset(rng)

    def step(self, i_cmd: float, rng: np.random.Generator) -> None:
        """One plant step with the driver's set-point ``i_cmd`` A held."""
        self.sim.step(np.array([float(i_cmd)]), rng)

    def signals(self) -> dict[str, float]:
        """The rig's read signals in SI units (regmap names): measured as the env measures them."""
        s, st = self.sim, self.sim.state
        return {"speed": float(s.meas_w[0]),  # rad/s
                "force": float(st.torque) / self.torque_arm,  # N at the torque arm (torque: N·m)
                "current": float(s.meas_i[0]),  # A
                "temperature": float(st.theta),  # °C
                "vehicle_speed": float(s.meas_v[0]),  # m/s (with noise: the env's estimate v̂)
                "accel": float(s.meas_a[0]),  # m/s², dv/dt over the plant step
                "distance": float(st.x)}  # m


def road_limit_defaults(preset, scenario, i_max: float, period: float) -> dict:
    """The supervisor's limits (``Limits`` fields) for a road stop on ``preset``: the rig's defaults
    scaled to the vehicle.

    * ``max_speed``: 1.2 v0/r + 5 rad/s (braking only: the wheel never outruns the vehicle);
    * ``max_accel``: 1.5 (T_max + μ_max F_z r)/J rad/s², the fastest the wheel can lock or spin up
      again (T_max the full-current torque, cold, at the initial speed; μ_max the highest peak
      friction of the six surfaces; F_z with load transfer at μ_max);
    * ``max_abs_torque``: 1.5 T_max N·m;
    * ``slew_rate``: i_max per control period, A/s: the road policies are trained (and evaluated)
      without a slew limit, so the supervisor must not add one the env does not have.
    """
    from mrb_gym.plant import dynamics as D
    from mrb_gym.plant.road import SURFACES, normal_load

    b, veh = preset.brake, preset.vehicle
    if scenario.mass is not None:
        veh = replace(veh, mass=scenario.mass)
    r, inertia = float(veh.wheel_radius), float(veh.wheel_inertia)
    w0 = scenario.v0 / r  # rad/s
    t_max = float(D.brake_torque(w0, float(np.max(b.i_max)), float(b.theta_ambient), b))  # N·m
    mu_max = max(s.peak()[1] for s in SURFACES.values())
    tyre = float(mu_max * normal_load(mu_max, scenario.v0, veh) * r)  # N·m
    return {"i_max": float(i_max), "max_speed": 1.2 * w0 + 5.0, "max_accel": 1.5 * (t_max + tyre) / inertia,
            "max_abs_torque": 1.5 * t_max, "slew_rate": float(i_max) / period}


class RoadObserver:
    """The loop's observer for a road policy on a road-load rig.

    Called once per control tick with the tick's reading, it returns the observation
    ``MRBrakeRoad-v0`` would give for those measurements (``RoadObservationTracker``);
    :meth:`stopped` says when the run is over (the vehicle speed at or below the preset's ``v_stop``).

    Parameters
    ----------
    preset : RoadPreset
        Road preset (wheel radius, stop speed).
    period : float
        Control period, s.
    i_max : float
        Current scale, A.
    """

    def __init__(self, preset, period: float, i_max: float) -> None:
        from mrb_gym.envs.road import RoadObservationTracker

        self.period, self.v_stop = float(period), float(preset.v_stop)
        self.tracker = RoadObservationTracker(period, i_max, float(preset.vehicle.wheel_radius))
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self._prev_v: float | None = None
        self._prev_us: int | None = None  # µs, the previous sample's rig clock

    def __call__(self, r, target: float, last_cmd: float):
        """Observation (7,) for reading ``r`` (a ``Reading``); ``target`` is unused (a stop has none);
        ``last_cmd``: the command of the last period, A.  At the stop speed: ``loop.RunComplete``."""
        from .loop import RunComplete

        reason = self.stopped(r)
        if reason:
            raise RunComplete(reason)
        v = r.vehicle_speed
        dt = self._interval(r.time_us)
        if math.isfinite(r.accel):
            acc = r.accel
        else:  # a rig without an acceleration signal: the vehicle speed's change over the interval
            acc = 0.0 if self._prev_v is None else (v - self._prev_v) / dt
        self._prev_v = v
        current = last_cmd if math.isnan(r.current) else r.current  # no current signal: the command
        return self.tracker(r.speed, acc, last_cmd, current, max(v, 0.0), dt)

    def _interval(self, time_us: int) -> float:
        """s since the previous sample by the rig's clock (µs, wraps at 2³²), else one period.

        The env's samples are exactly one period apart; a rig's are not (the loop reads the last
        sample the rig took, its plant step apart from the tick): the difference of two wheel
        speeds over the nominal period would be off by the jitter (±20 % at a 2 ms rig step).
        """
        prev, self._prev_us = self._prev_us, time_us
        if prev is None or time_us <= 0:
            return self.period
        dt = ((time_us - prev) & 0xFFFFFFFF) * 1e-6
        return dt if 0.25 * self.period <= dt <= 4.0 * self.period else self.period

    def stopped(self, r) -> str | None:
        """The run's end reason once the vehicle speed is at or below the stop speed, else None."""
        if not r.vehicle_speed <= self.v_stop:
            return None
        return f"stopped: vehicle speed {r.vehicle_speed:.3f} m/s <= {self.v_stop:g} m/s"


def stop_figures(t, v, x, v_stop: float) -> tuple[float, float, np.ndarray, int]:
    """(stop distance m, stop time s, distance per sample m, index of the stopping sample) of a stop
    sampled at times ``t`` s with vehicle speeds ``v`` m/s and distances ``x`` m (NaN: the rig has no
    distance signal).

    The distance counts from the first sample, where the env's stop starts (the emulator holds
    the vehicle at v0 until the first brake command, but a dyno that starts its model at the
    enable has moved by then); without a distance signal it is the trapezoidal integral of the
    vehicle speed.  Both are interpolated to the crossing of ``v_stop`` as the env
    does (NaN, and the last index, if the vehicle never got there).
    """
    t, v, x = (np.asarray(a, dtype=float) for a in (t, v, x))
    if not len(v):
        return math.nan, math.nan, x, -1
    if np.all(np.isfinite(x)):
        x = x - x[0]
    else:
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    hit = np.flatnonzero(v <= v_stop)
    if not len(hit) or hit[0] == 0:
        return math.nan, math.nan, x, len(v) - 1
    k = int(hit[0])
    frac = float(np.clip((v[k - 1] - v_stop) / max(v[k - 1] - v[k], 1e-12), 0.0, 1.0))
    return float(x[k - 1] + frac * (x[k] - x[k - 1])), float(t[k - 1] + frac * (t[k] - t[k - 1])), x, k


#: The columns a recorded road stop needs (the tick log's names): s, rad/s, m/s, m, N·m, A, A.
STOP_COLUMNS = ("t", "speed", "vehicle_speed", "distance", "torque", "current", "command")


def rig_trace(cols: dict, scenario, preset):
    """The recorded stop (``STOP_COLUMNS`` arrays of the control ticks) as a ``road_eval.RoadTrace``;
    tyre slip and μ are not measured: NaN."""
    from mrb_gym.plant.road import kinematic_slip
    from mrb_gym.road_eval import RoadTrace

    t, w, v = (np.asarray(cols[k], dtype=float) for k in ("t", "speed", "vehicle_speed"))
    d, ts, x, k = stop_figures(t, v, cols["distance"], preset.v_stop)
    # the env's trace holds the states after each step up to the stopping one: not the initial sample
    keep = np.arange(1, k + 1) if k >= 1 else np.arange(len(t))
    veh = preset.vehicle
    r = float(veh.wheel_radius)
    slip = np.asarray(kinematic_slip(np.maximum(v[keep], 0.0), w[keep], veh), dtype=float)
    nan = np.full(len(keep), np.nan)
    cmd, cur = (np.nan_to_num(np.asarray(cols[k], dtype=float)[keep]) for k in ("command", "current"))
    trq = np.asarray(cols["torque"], dtype=float)
    work = float(np.trapezoid(trq * w, t)) if len(t) > 1 else 0.0  # J, ∫ T ω dt from the rig's torque and speed
    return RoadTrace(scenario.name, t[keep], v[keep], w[keep] * r, slip, nan, nan, x[keep], cur, cmd, [], d, ts, work)


def road_report(cols: dict, scenario, preset, policy=None, seed: int = 0, noise: bool = True) -> dict:
    """Road metrics (``road_eval.road_metrics``) of the rig run and, given the ``policy``, of the
    simulated reference (the env's batch runner, same policy, preset and period), with the stop's
    bound: ``{"scenario", "preset", "rig", "sim" (None without a policy), "bound_distance",
    "ideal_distance", "units"}``."""
    from mrb_gym import road_bound
    from mrb_gym.road_eval import UNITS, road_metrics, run_batch

    bound, ideal = road_bound.brake_bound(scenario, preset), road_bound.ideal_stop(scenario, preset)
    rig = road_metrics(rig_trace(cols, scenario, preset), bound, ideal, scenario.v0, preset.dt)
    sim = None if policy is None else road_metrics(run_batch(policy, [scenario], preset, seed=seed, noise=noise)[0],
                                                   bound, ideal, scenario.v0, preset.dt)
    return {"scenario": scenario.name, "preset": preset.name, "rig": rig, "sim": sim,
            "bound_distance": bound.distance, "ideal_distance": ideal.distance, "units": UNITS}


def format_report(rep: dict) -> str:
    """The rig-versus-simulation road figures as a small text table."""
    rows = (("stop_distance", "stop distance m"), ("stop_time", "stop time s"), ("lock_time", "lock time s"),
            ("longest_lock", "longest lock s"), ("peak_slip", "peak slip -"))
    out = [f"{'road stop':24s} {'quantity':16s} {'simulation':>10s} {'rig':>10s} {'dev %':>7s}"]
    for k, (key, label) in enumerate(rows):
        s, r = (rep["sim"] or {}).get(key), rep["rig"].get(key)
        dev = 100.0 * (r - s) / s if (s and r is not None) else math.nan  # none when the sim's is 0
        name = rep["scenario"] if k == 0 else (f"(preset {rep['preset']})" if k == 1 else "")
        out.append(f"{name:24s} {label:16s} {_num(s):>10s} {_num(r):>10s} {_num(dev, 2):>7s}")
    out.append(f"{'':24s} {'bound m':16s} {rep['bound_distance']:10.3f}")
    return "\n".join(out)


def _num(x, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


# -- `python -m hw_adapter run --road` ----------------------------------------------------------
EMULATOR_DT = 0.002  # s, the emulator's plant step (its --dt default)


@dataclass(frozen=True)
class LoopStop:
    """A road stop as ``run_loop``'s scenario: it has no target speed (the log's target column is NaN)."""

    stop: object  # RoadScenario

    @property
    def name(self) -> str:
        return self.stop.name

    def target_at(self, t: float) -> float:
        return math.nan


@dataclass
class RoadRun:
    """What ``run --road`` resolved from its options before touching a rig (all checked)."""

    preset: object  # RoadPreset, stepped at the loop's period (the simulated reference runs at it)
    scenario: object  # RoadScenario
    i_max: float  # A, the driver's limit and the observation's current scale
    policy: object  # the road Policy
    limit_defaults: dict  # supervisor Limits fields for this stop (``road_limits``), the user's options win

    def observer(self, period: float, i_scale: float) -> "RoadObserver":
        """``run_loop``'s observer factory: the road observation, the run's end at the stop speed."""
        return RoadObserver(self.preset, period, i_scale)

    def plant(self, noise: bool = True, dt: float = EMULATOR_DT) -> RoadPlant:
        """The emulated quarter car of this stop (for ``--rig sim``), stepped every ``dt`` s."""
        return RoadPlant(self.preset.name, self.scenario, dt, noise)

    @property
    def time_limit(self) -> float:
        """s, the env's time limit of a stop."""
        from mrb_gym.envs.road import MAX_STOP_TIME

        return MAX_STOP_TIME


def resolve_road_run(preset_spec: str | None, scenario_spec: str | None, policy_spec: str, period: float) -> RoadRun:
    """The road run of ``run --road`` (preset default ``vehicle``, scenario default dry asphalt at the
    preset's middle speed); a bad preset, scenario or policy is a ValueError naming the option."""
    from mrb_gym.policy import make_policy

    try:
        p = road_preset(preset_spec or "vehicle", period)
    except ValueError as e:
        raise ValueError(f"--road --preset: {e}") from None
    try:
        sc = road_scenario(scenario_spec, p)
    except ValueError as e:
        raise ValueError(f"--road --scenario: {e}") from None
    try:
        _, pol = make_policy(policy_spec, p, dt=period)
    except ValueError as e:
        raise ValueError(f"--road --policy: {str(e).splitlines()[0]}") from None
    i_max = p.i_max
    return RoadRun(p, sc, i_max, pol, road_limit_defaults(p, sc, i_max, period))


def road_summary(cols: dict, rr: RoadRun, seed: int = 0, compare: bool = True, noise: bool = True) -> dict:
    """The road part of ``run --road``'s summary (``road_report`` of the tick log's control rows),
    printed; ``compare``: with the simulated reference beside the rig run."""
    from . import log as lg

    ok = lg.control_rows(cols) & np.isfinite(cols["speed"])
    stop = {k: np.asarray(cols[k])[ok] for k in STOP_COLUMNS}
    rep = road_report(stop, rr.scenario, rr.preset, rr.policy if compare else None, seed=seed, noise=noise)
    print(format_report(rep))
    return rep
