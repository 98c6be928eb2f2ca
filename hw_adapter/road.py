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
  ends the run at the preset's stop speed, and keeps the readings for the run's road metrics
  (stopping distance, stop time, lock time: ``mrb_gym.road_eval.road_metrics``, as the suite).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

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
        self.i_max = self.sim.i_max  # A
        self.torque_arm = float(self.preset.brake.sensors.torque_arm)  # m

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


def road_limits(preset, scenario, i_max: float, period: float, **override):
    """The supervisor's limits for a road stop on ``preset``: the rig defaults scaled to the vehicle.

    * ``max_speed``: 1.2 v0/r + 5 rad/s (braking only: the wheel never outruns the vehicle);
    * ``max_accel``: 1.5 (T_max + μ_max F_z r)/J rad/s², the fastest the wheel can lock or spin up
      again (T_max the full-current torque, cold, at the initial speed; μ_max the highest peak
      friction of the six surfaces; F_z with load transfer at μ_max);
    * ``max_abs_torque``: 1.5 T_max N·m;
    * ``slew_rate``: i_max per control period, A/s: the road policies are trained (and evaluated)
      without a slew limit, so the supervisor must not add one the env does not have.

    ``override``: the user's ``Limits`` fields (None values ignored).
    """
    from mrb_gym.plant import dynamics as D
    from mrb_gym.plant.road import SURFACES, normal_load

    from .supervisor import Limits

    b, veh = preset.brake, preset.vehicle
    if scenario.mass is not None:
        veh = replace(veh, mass=scenario.mass)
    r, inertia = float(veh.wheel_radius), float(veh.wheel_inertia)
    w0 = scenario.v0 / r  # rad/s
    t_max = float(D.brake_torque(w0, float(np.max(b.i_max)), float(b.theta_ambient), b))  # N·m
    mu_max = max(s.peak()[1] for s in SURFACES.values())
    tyre = float(mu_max * normal_load(mu_max, scenario.v0, veh) * r)  # N·m
    kw = {"i_max": float(i_max), "max_speed": 1.2 * w0 + 5.0, "max_accel": 1.5 * (t_max + tyre) / inertia,
          "max_abs_torque": 1.5 * t_max, "slew_rate": float(i_max) / period}
    kw.update({k: v for k, v in override.items() if v is not None})
    return Limits(**kw)


@dataclass
class RoadRecord:
    """The readings of a road run, one per control tick observed (SI units)."""

    t: list = field(default_factory=list)  # s, since the first reading
    wheel_speed: list = field(default_factory=list)  # rad/s
    vehicle_speed: list = field(default_factory=list)  # m/s
    distance: list = field(default_factory=list)  # m (NaN where the rig has no distance signal)
    torque: list = field(default_factory=list)  # N·m
    current: list = field(default_factory=list)  # A
    command: list = field(default_factory=list)  # A, the command sent after the reading (0 at the stop)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}


class RoadObserver:
    """The loop's observer for a road policy on a road-load rig.

    Call it once per control tick with the tick's reading; it returns the observation
    ``MRBrakeRoad-v0`` would give for those measurements (``RoadObservationTracker``), and
    :meth:`stopped` says when the run is over (the vehicle speed at or below ``v_stop``).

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

        self.preset, self.period, self.i_max = preset, float(period), float(i_max)
        self.radius = float(preset.vehicle.wheel_radius)
        self.v_stop = float(preset.v_stop)
        self.tracker = RoadObservationTracker(period, i_max, self.radius)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self.record = RoadRecord()
        self._prev_v: float | None = None

    def __call__(self, r, t: float, last_cmd: float):
        """Observation (7,) for reading ``r`` (a ``Reading``) at loop time ``t`` s; ``last_cmd`` A."""
        v = r.vehicle_speed
        if math.isfinite(r.accel):
            acc = r.accel
        else:  # a rig without an acceleration signal: the vehicle speed's change over the period
            acc = 0.0 if self._prev_v is None else (v - self._prev_v) / self.period
        self._prev_v = v
        current = last_cmd if math.isnan(r.current) else r.current  # no current signal: the command
        rec = self.record
        rec.t.append(t)
        rec.wheel_speed.append(r.speed)
        rec.vehicle_speed.append(v)
        rec.distance.append(r.distance)
        rec.torque.append(r.torque)
        rec.current.append(current)
        return self.tracker(r.speed, acc, last_cmd, current, max(v, 0.0))

    def commanded(self, u: float) -> None:
        """The command (A) sent for the last observed tick."""
        self.record.command.append(float(u))

    def stopped(self, r) -> str | None:
        """The run's end reason once the vehicle speed is at or below the stop speed, else None."""
        if not r.vehicle_speed <= self.v_stop:
            return None
        return f"stopped: vehicle speed {r.vehicle_speed:.3f} m/s <= {self.v_stop:g} m/s"


def stop_figures(rec: RoadRecord, v_stop: float) -> tuple[float, float, np.ndarray]:
    """(stop distance m, stop time s, distance per sample m) of a recorded stop.

    The distance is the rig's (the road-load model's, from the first reading on) where it has one,
    else the trapezoidal integral of the vehicle speed; both are interpolated to the crossing of
    ``v_stop`` as the env does (NaN if the vehicle never got there).
    """
    a = rec.arrays()
    t, v, x = a["t"], a["vehicle_speed"], a["distance"]
    if not np.all(np.isfinite(x)):
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))]) if len(v) else v
    elif len(x):
        # from the first control tick, where the env's stop starts: the rig's road-load model ran from
        # the enable, a few ms earlier (the enable handshake and the loop's first period)
        x = x - x[0]
    hit = np.flatnonzero(v <= v_stop)
    if not len(hit) or hit[0] == 0:
        return math.nan, math.nan, x
    k = hit[0]
    frac = float(np.clip((v[k - 1] - v_stop) / max(v[k - 1] - v[k], 1e-12), 0.0, 1.0))
    return float(x[k - 1] + frac * (x[k] - x[k - 1])), float(t[k - 1] + frac * (t[k] - t[k - 1])), x


def rig_trace(rec: RoadRecord, scenario, v_stop: float, radius: float):
    """The recorded stop as a ``road_eval.RoadTrace`` (tyre slip and μ are not measured: NaN)."""
    from mrb_gym.plant.road import VehicleParams
    from mrb_gym.road_eval import RoadTrace

    a = rec.arrays()
    d, ts, x = stop_figures(rec, v_stop)
    n = len(a["t"])
    keep = np.arange(n) if not math.isfinite(ts) else np.flatnonzero(a["t"] <= ts + 1e-12)
    keep = keep[keep > 0] if len(keep) > 1 else keep  # the env's trace starts after its first step
    v, w = a["vehicle_speed"][keep], a["wheel_speed"][keep]
    slip = np.asarray(_kinematic_slip(v, w, VehicleParams(wheel_radius=radius)))
    nan = np.full(len(keep), np.nan)
    cmd = np.asarray(a["command"], dtype=float)
    cmd = np.concatenate([cmd, np.zeros(max(n - len(cmd), 0))])[keep]
    return RoadTrace(scenario.name, a["t"][keep], v, w * radius, slip, nan, nan, x[keep], a["current"][keep], cmd,
                     [], d, ts, brake_work(rec))


def _kinematic_slip(v, w, vehicle):
    from mrb_gym.plant.road import kinematic_slip

    return kinematic_slip(np.maximum(v, 0.0), w, vehicle)


def road_report(rec: RoadRecord, scenario, preset, policy, seed: int, noise: bool = True) -> dict:
    """Road metrics of the rig run and of the simulated reference (the env, same policy, preset and
    period), with the stop's bound: ``{"scenario", "preset", "rig", "sim", "bound_distance", "units"}``."""
    from mrb_gym import road_bound
    from mrb_gym.road_eval import UNITS, road_metrics, run_batch

    bound, ideal = road_bound.brake_bound(scenario, preset), road_bound.ideal_stop(scenario, preset)
    rig = road_metrics(rig_trace(rec, scenario, preset.v_stop, float(preset.vehicle.wheel_radius)), bound, ideal,
                       scenario.v0, preset.dt)
    sim_tr = run_batch(policy, [scenario], preset, seed=seed, noise=noise)[0]
    sim = road_metrics(sim_tr, bound, ideal, scenario.v0, preset.dt)
    return {"scenario": scenario.name, "preset": preset.name, "rig": rig, "sim": sim,
            "bound_distance": bound.distance, "ideal_distance": ideal.distance, "units": UNITS}


def brake_work(rec: RoadRecord) -> float:
    """J, ∫ T ω dt over the recorded stop (the brake's work from the rig's torque and wheel speed)."""
    a = rec.arrays()
    return float(np.trapezoid(a["torque"] * a["wheel_speed"], a["t"])) if len(a["t"]) > 1 else 0.0


def format_report(rep: dict) -> str:
    """The rig-versus-simulation road figures as a small text table."""
    rows = (("stop_distance", "stop distance m"), ("stop_time", "stop time s"), ("lock_time", "lock time s"),
            ("longest_lock", "longest lock s"), ("peak_slip", "peak slip -"))
    out = [f"{'road stop':24s} {'quantity':16s} {'simulation':>10s} {'rig':>10s} {'dev %':>7s}"]
    for k, (key, label) in enumerate(rows):
        s, r = rep["sim"].get(key), rep["rig"].get(key)
        dev = 100.0 * (r - s) / s if (s and r is not None and s is not None) else math.nan
        name = rep["scenario"] if k == 0 else (f"(preset {rep['preset']})" if k == 1 else "")
        out.append(f"{name:24s} {label:16s} {_num(s):>10s} {_num(r):>10s} {dev:7.2f}")
    out.append(f"{'':24s} {'bound m':16s} {rep['bound_distance']:10.3f}")
    return "\n".join(out)


def _num(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"
