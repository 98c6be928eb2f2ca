"""``MRBrakeRoad-v0``: stopping a vehicle with the MR brake on a road surface it is not told."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numba import njit
from numpy.typing import NDArray

from .. import road_bound
from ..plant import road as R
from ..road_presets import RoadPreset, RoadSampler, RoadScenario, get_road_preset, resolve_road_scenario, road_scenario
from .core import _from_dict, check_action, check_scalar_action, reset_options
from .vector import _check_cap, seeded_rngs

# Observation entries and their scales: only what a car with ABS measures (docs/road.md).
WHEEL_SPEED, WHEEL_ACCEL, ACCEL, LAST_CMD, CURRENT, SPEED_EST, SLIP_EST = range(7)
OBS_NAMES = ("wheel_speed", "wheel_accel", "accel", "last_cmd", "current", "speed_estimate", "slip_estimate")
OBS_DIM = 7
SPEED_SCALE = 30.0  # m/s (wheel circumferential speed ω r and the vehicle-speed estimate)
ACCEL_SCALE = 10.0  # m/s²
SLIP_SPEED_FLOOR = 0.1  # m/s, floor of the slip estimate's denominator
LOW = np.array([0.0, -50.0, -5.0, 0.0, -1.0, 0.0, -1.0], dtype=np.float32)
HIGH = np.array([2.0, 50.0, 5.0, 1.0, 2.0, 2.0, 1.0], dtype=np.float32)
MAX_STOP_TIME = 60.0  # s, a stop's time limit, whatever the period (the longest suite stop, ice from 20 m/s, takes 24 s)
N_SEGMENTS = 2  # surfaces per road (one change)
# rows of RoadSim's per-row float block: time s, last command A, ideal stop position m, stop
# position m (NaN until stopped), speed-estimate scale error, accelerometer bias m/s², wheel radius
# m, position of the next surface change m, the reward's distance scale m (``RoadReward``), then the
# five readings (ω_m, previous ω_m, a_m, v̂, i_m)
_T, _CMD, _POT, _STOP, _SCALE, _BIAS, _RADIUS, _NEXT, _DSCALE, _MEAS = range(10)
_MEM_ROWS = _MEAS + 5


def build_road_observation(wheel_speed, prev_wheel_speed, accel, last_cmd, current, speed_estimate,
                           wheel_radius, dt: float, i_max: float) -> NDArray[np.float32]:
    """The road observation from measured signals (the env's and the rig loop's, alike).

    Parameters
    ----------
    wheel_speed, prev_wheel_speed : ndarray (n,)
        Measured wheel speed ω_m now and one control period ago, rad/s.
    accel : ndarray (n,)
        Longitudinal acceleration a_m, m/s² (dv/dt: negative while braking).
    last_cmd : ndarray (n,)
        Coil-current command of the last period, A.
    current : ndarray (n,)
        Measured coil current, A.
    speed_estimate : ndarray (n,)
        Vehicle-speed estimate v̂, m/s.
    wheel_radius : float or ndarray (n,)
        r, m.
    dt : float
        Control period, s.
    i_max : float
        Current scale, A.

    Returns
    -------
    ndarray, float32, shape (n, 7)
        ``[ω_m r/30, (Δω_m/dt) r/10, a_m/10, u_prev/i_max, i_m/i_max, v̂/30, λ̂]`` clipped to [LOW, HIGH],
        λ̂ = (v̂ − ω_m r)/max(v̂, ω_m r, 0.1 m/s).
    """
    cols = [np.asarray(x, dtype=float) for x in (wheel_speed, prev_wheel_speed, accel, last_cmd, current,
                                                 speed_estimate, wheel_radius)]
    shape = np.broadcast_shapes(*(c.shape for c in cols))
    out = np.empty(shape + (OBS_DIM,), dtype=np.float32)
    # writable, C-ordered (n,) arrays: numba's dispatch is fast for those alone
    _observe_n(out.reshape(-1, OBS_DIM), *((c if c.shape == shape else np.broadcast_to(c, shape).copy()).reshape(-1)
                                           for c in cols), float(dt), float(i_max))
    return out


@njit(cache=True, error_model="numpy")
def _observe_row(o, k, ws, prev_ws, acc, last_cmd, cur, vh, r, dt, i_max):
    """Row ``k`` of the observation (float32, clipped to [LOW, HIGH]) from one wheel's readings."""
    wr = ws * r
    slip = (vh - wr) / max(max(vh, wr), SLIP_SPEED_FLOOR)
    vals = (wr / SPEED_SCALE, (ws - prev_ws) * r / (dt * ACCEL_SCALE), acc / ACCEL_SCALE, last_cmd / i_max,
            cur / i_max, vh / SPEED_SCALE, slip)
    for j in range(OBS_DIM):
        o[k, j] = min(max(np.float32(vals[j]), LOW[j]), HIGH[j])


@njit(cache=True, error_model="numpy")
def _observe_n(o, ws, prev_ws, acc, last_cmd, cur, vh, r, dt, i_max):
    for k in range(o.shape[0]):
        _observe_row(o, k, ws[k], prev_ws[k], acc[k], last_cmd[k], cur[k], vh[k], r[k], dt, i_max)


class RoadObservationTracker:
    """The road observation's memory (the previous wheel speed) for a loop that reads one sample
    at a time (the rig loop): the same observation as ``RoadSim.observe`` for the same readings."""

    def __init__(self, dt: float, i_max: float, wheel_radius: float) -> None:
        self.dt, self.i_max, self.wheel_radius = float(dt), float(i_max), float(wheel_radius)
        # load the compiled observation kernel now: its first call in a process takes 0.4-1 s, which
        # a real-time loop's first tick must not pay
        self.reset()
        self(0.0, 0.0, 0.0, 0.0, 0.0)
        self.reset()

    def reset(self) -> None:
        self.prev_wheel_speed: float | None = None

    def __call__(self, wheel_speed: float, accel: float, last_cmd: float, current: float,
                 speed_estimate: float, interval: float | None = None) -> NDArray[np.float32]:
        """Observation (7,) from this period's readings (rad/s, m/s², A, A, m/s); call once per period.

        ``interval``: s between this wheel-speed sample and the previous one, where a rig's clock
        says (None: one period, as in the env): the wheel acceleration is their difference over it.
        """
        # first sample: no difference yet (as at an env reset, where prev_w = meas_w)
        prev = wheel_speed if self.prev_wheel_speed is None else self.prev_wheel_speed
        self.prev_wheel_speed = wheel_speed
        row = [np.array([float(x)]) for x in (wheel_speed, prev, accel, last_cmd, current, speed_estimate)]
        return build_road_observation(*row, self.wheel_radius, interval or self.dt, self.i_max)[0]


@dataclass(frozen=True)
class RoadReward:
    """r = −ΔX / D − lock_weight · dt · [ω r < lock_ratio · v] per period, D = distance_scale (m),
    or with ``relative`` D = distance_scale · d_ideal / (1 m), d_ideal the stop's ideal distance.

    X is the ideal stopping position from the current (v, x) (``road_bound.stop_position``):
    the return telescopes to −(stop distance − ideal distance)/D minus the lock penalty, so it
    ranks policies by stopping distance exactly (potential-based shaping).  ``relative`` makes it
    −(d/d_ideal − 1)/distance_scale: every stop weighs by its share of excess distance, as the
    suite's figures (d/bound, the gap share) weigh it, not by its metres (with D = 1 m an ice stop
    of 120 m outweighs a 3 m stop on dry cobblestone forty times); ``lock_weight`` then counts in
    ideal stops per second of lock-up.
    """

    distance_scale: float = 1.0  # m (with ``relative``: a number, the stop's ideal distance in m times it)
    lock_weight: float = 2.0  # m/s: metres of stopping distance one second of lock-up is worth
    lock_ratio: float = 0.05  # -, locked while the wheel's speed ω r is below this share of v
    relative: bool = False  # divide each stop's distance term by its ideal distance as well

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "relative":
                if not isinstance(v, bool):
                    raise ValueError(f"RoadReward.relative must be true or false, got {v!r}")
            elif isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RoadReward.{f.name} must be a finite number >= 0, got {v!r}")
        if self.distance_scale <= 0:
            raise ValueError("RoadReward.distance_scale must be > 0")
        if not 0 < self.lock_ratio < 1:  # a share of v: at 1 every slipping wheel would count as locked
            raise ValueError(f"RoadReward.lock_ratio must be between 0 and 1 (excluded), got {self.lock_ratio!r}")


@dataclass(frozen=True)
class RoadRandomization:
    """Relative half-widths of the uniform domain randomization per episode (0: off)."""

    tau_sat: float = 0.15  # brake gain
    tau_coil: float = 0.3  # coil lag
    tau_mag: float = 0.3  # magnetic lag
    dead_time: float = 0.3  # dead time
    wheel_inertia: float = 0.1
    relaxation_length: float = 0.3
    rolling_resistance: float = 0.3
    drag_area: float = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise ValueError(f"RoadRandomization.{f.name} must be in [0, 1), got {v!r}")


_BRAKE_FIELDS = ("tau_sat", "tau_coil", "tau_mag", "dead_time")


class RoadSim:
    """n stops in lock-step (``scalar=True``: one, in Python floats); the physics is ``plant.road.step``."""

    def __init__(self, n: int = 1, *, preset: "str | RoadPreset" = "vehicle", surface: Any = "random",
                 v0: Any = None, randomize: "bool | RoadRandomization" = False, noise: bool = True,
                 reward: RoadReward | None = None, scalar: bool = False, sampler: RoadSampler | None = None,
                 dt: float | None = None) -> None:
        if not (isinstance(n, int) and n >= 1) or (scalar and n != 1):
            raise ValueError(f"n must be a positive int (1 when scalar), got {n!r}")
        # plain dicts too, as MRBrake-v0 takes them (rl-baselines3-zoo's env_kwargs, TOML)
        reward = _from_dict(RoadReward, reward, "reward")
        randomize = _from_dict(RoadRandomization, randomize, "randomize")
        if not isinstance(randomize, (bool, RoadRandomization)):
            raise ValueError(f"randomize must be True, False, a RoadRandomization or a dict of its fields, "
                             f"got {randomize!r}")
        if not isinstance(noise, bool):
            raise ValueError(f"noise must be True or False, got {noise!r}")
        if reward is not None and not isinstance(reward, RoadReward):
            raise ValueError(f"reward must be a RoadReward, a dict of its fields or None, got {reward!r}")
        if sampler is not None and not isinstance(sampler, RoadSampler):
            raise ValueError(f"sampler must be a RoadSampler or None, got {sampler!r}")
        self.preset = get_road_preset(preset)
        if dt is not None:  # a control period other than the preset's (None: the preset's, 0.01 s as shipped)
            self.preset = self.preset.with_period(dt)
        # a list of RoadScenarios: one fixed scenario per row (the suite runner's batch)
        self.rows = list(surface) if isinstance(surface, (list, tuple)) else None
        if self.rows is not None and (len(self.rows) != n or not all(isinstance(x, RoadScenario) for x in self.rows)):
            raise ValueError(f"surface as a list must hold {n} RoadScenarios (one per row)")
        self.fixed = None if self.rows is not None else resolve_road_scenario(surface, v0, self.preset)
        self.fixed_v0 = None if (self.fixed is not None or v0 is None) else float(v0)
        self.sampler = sampler or RoadSampler()
        self.randomization = (RoadRandomization() if randomize is True else randomize) or None
        self.n, self.scalar, self.noise = n, scalar, bool(noise)
        self.reward_cfg = reward or RoadReward()
        p = self.preset
        self.dt, self.substeps, self.v_stop = p.dt, p.substeps, p.v_stop
        self.horizon = int(round(MAX_STOP_TIME / self.dt))  # periods in a stop's time limit
        self.i_max = p.i_max
        max_dead = float(np.max(p.brake.dead_time)) * (1.0 + (self.randomization.dead_time if self.randomization else 0))
        self.max_dead = max_dead
        self.scenarios: list[RoadScenario] = [None] * n  # type: ignore[list-item]
        self.scenario_names = np.full(n, "", dtype=object)  # the info's names (``_set_names``)
        self.surface_names = np.full(n, "", dtype=object)
        self.state: R.RoadState | None = None
        sens, cfg = p.sensors, self.reward_cfg
        self._account_constants = (float(self.v_stop), float(self.dt), float(cfg.lock_ratio), float(cfg.lock_weight),
                                   float(sens.wheel_speed_noise), float(sens.accel_noise),
                                   float(sens.speed_noise), float(p.brake.sensors.current_noise))

    # -- episode start ----------------------------------------------------------------------------
    def _scenario(self, rng: np.random.Generator, k: int = 0) -> RoadScenario:
        if self.rows is not None:
            return self.rows[k]
        if self.fixed is not None:
            return self.fixed
        sc = self.sampler.sample(rng, self.preset)
        if self.fixed_v0 is not None:
            sc = replace(sc, v0=self.fixed_v0, name=sc.name)
        return sc

    def _factors(self, rng: np.random.Generator, m: int) -> dict[str, np.ndarray]:
        if self.randomization is None:
            return {}
        return {f.name: rng.uniform(1 - getattr(self.randomization, f.name), 1 + getattr(self.randomization, f.name), m)
                for f in fields(self.randomization) if getattr(self.randomization, f.name) > 0}

    def _draw(self, rng: "np.random.Generator | Sequence[np.random.Generator]", ii: np.ndarray,
              scenario: RoadScenario | None):
        """The episode draws of rows ``ii``: scenarios, randomization factors, speed-estimate scale
        errors and accelerometer biases.  ``rng``: one Generator for the rows, or one per row
        (row k then draws what a single stop reset from ``rng[k]`` draws)."""
        if not isinstance(rng, np.random.Generator):
            per = [self._draw(rng[k], np.array([k]), scenario) for k in ii]
            fac = {name: np.concatenate([d[1][name] for d in per]) for name in (per[0][1] if per else {})}
            return ([d[0][0] for d in per], fac, np.concatenate([d[2] for d in per]),
                    np.concatenate([d[3] for d in per]))
        scs = [self._scenario(rng, k) if scenario is None else scenario for k in ii]
        fac = self._factors(rng, len(ii))
        sens = self.preset.sensors
        scale_err = rng.uniform(-1.0, 1.0, len(ii)) * sens.speed_scale_error if self.noise else np.zeros(len(ii))
        bias = rng.standard_normal(len(ii)) * sens.accel_bias if self.noise else np.zeros(len(ii))
        return scs, fac, scale_err, bias

    def reset(self, rng: "np.random.Generator | Sequence[np.random.Generator]", mask: np.ndarray | None = None,
              scenario: RoadScenario | None = None) -> None:
        """Start new episodes (all, or where ``mask`` is True), drawing from ``rng`` (one Generator,
        or one per row); ``scenario``: this stop for these episodes instead of the env's own."""
        ii = np.arange(self.n) if mask is None else np.flatnonzero(mask)
        scs, fac, scale_err, bias = self._draw(rng, ii, scenario)
        p = self.preset
        mass = np.array([p.vehicle.mass if sc.mass is None else sc.mass for sc in scs], dtype=float)
        vfields = {"mass": mass}
        bfields = {}
        for k, f in fac.items():
            if k in _BRAKE_FIELDS:
                bfields[k] = float(getattr(p.brake, k)) * f
            else:
                vfields[k] = float(getattr(p.vehicle, k)) * f
        v0 = np.array([sc.v0 for sc in scs])
        if mask is None:
            self._alloc(scs, vfields, bfields, v0, scale_err, bias)
            return
        # partial reset (vector envs): write the fresh rows into the running arrays
        for j, k in enumerate(ii):
            self.scenarios[k] = scs[j]
        for name, val in vfields.items():
            self._varr[name][ii] = val
        for name, val in bfields.items():
            self._barr[name][ii] = val
        # self.vehicle holds the arrays of self._varr, rewritten in place above
        self.brake = self.preset.brake._replace_unchecked(**self._barr)
        fresh = R.initial_state(self.preset.brake, self.preset.vehicle, v0, len(ii), dt=self.dt,
                                max_dead_time=self.max_dead)
        st = self.state
        for name in R.RoadState._fields:
            if name == "u_hist":
                for arr in st.u_hist:
                    arr[ii] = 0.0
            else:
                getattr(st, name)[ii] = getattr(fresh, name)
        self._start_rows(ii, scs, scale_err, bias)

    def _alloc(self, scs, vfields, bfields, v0, scale_err, bias) -> None:
        n = self.n
        self.scenarios = list(scs)
        if self.scalar:
            self.vehicle = replace(self.preset.vehicle, **{k: float(v[0]) for k, v in vfields.items()})
            self.brake = self.preset.brake.replace(**{k: float(v[0]) for k, v in bfields.items()}) if bfields \
                else self.preset.brake
            self.state = R.initial_state(self.brake, self.vehicle, float(v0[0]), None, dt=self.dt,
                                         max_dead_time=self.max_dead)
        else:
            self._varr = {k: np.array(v, dtype=float) for k, v in vfields.items()}
            self._barr = {k: np.array(v, dtype=float) for k, v in bfields.items()}
            self.vehicle = replace(self.preset.vehicle, **self._varr)
            self.brake = self.preset.brake._replace_unchecked(**self._barr) if bfields else self.preset.brake
            self.state = R.initial_state(self.brake, self.vehicle, v0, n, dt=self.dt, max_dead_time=self.max_dead)
        z = np.zeros(n)
        # the per-row floats in one block (the single stop's compiled step writes them in place;
        # the vector env's step replaces t, last_cmd, stop_distance and the readings by new arrays)
        self._mem = m = np.zeros((_MEM_ROWS, n))
        m[_STOP], m[_NEXT] = np.nan, np.inf
        self.t, self.last_cmd, self.potential, self.stop_distance = m[_T], m[_CMD], m[_POT], m[_STOP]
        self.scale_err, self.bias, self._radius, self.next_change = m[_SCALE], m[_BIAS], m[_RADIUS], m[_NEXT]
        self._dscale = m[_DSCALE]
        self._meas = m[_MEAS:_MEAS + 5]  # rows: ω_m, previous ω_m, a_m, v̂, i_m (``_account1``)
        self.steps = np.zeros(n, dtype=np.int64)
        self.seg_start, self.seg_a, self.seg_b = (np.zeros((N_SEGMENTS, n)) for _ in range(3))
        self.c = np.zeros((3, n))  # Burckhardt c1, c2, c3 per row
        self.road = None  # built from the rows of self.c by _sync_surface
        self.seg_idx = np.zeros(n, dtype=np.int64)
        self.x0_ideal = z.copy()
        self.locked = np.zeros(n, dtype=bool)
        self.meas_w, self.prev_w, self.meas_a, self.meas_v, self.meas_i = self._meas
        self._no_noise = np.zeros((4, n))
        self._start_rows(np.arange(n), scs, scale_err, bias)

    def _row(self, name: str, k: int) -> float:
        v = getattr(self.vehicle, name)
        return float(v[k]) if isinstance(v, np.ndarray) else float(v)

    def _start_rows(self, ii, scs, scale_err, bias) -> None:
        veh_rows = replace(self.vehicle, **{f: getattr(self.vehicle, f)[ii] for f in ("mass", *self._vec_fields())
                                            if isinstance(getattr(self.vehicle, f), np.ndarray)})
        st_, a_, b_ = road_bound.segment_coefficients(scs, veh_rows, N_SEGMENTS)
        self.seg_start[:, ii], self.seg_a[:, ii], self.seg_b[:, ii] = st_, a_, b_
        for j, k in enumerate(ii):
            sc = scs[j]
            s = R.surface(sc.surfaces[0])
            self.c[:, k] = (s.c1, s.c2, s.c3)
            self.next_change[k] = sc.changes[0] if sc.changes else np.inf
        self.seg_idx[ii] = 0
        self._set_names(ii, [sc.name for sc in scs], [sc.surfaces[0] for sc in scs])
        self.t[ii] = 0.0
        self.last_cmd[ii] = 0.0
        self.steps[ii] = 0
        self.scale_err[ii], self.bias[ii] = scale_err, bias
        v0 = np.array([sc.v0 for sc in scs])
        x0 = road_bound.stop_position(v0, np.zeros(len(ii)), st_, a_, b_, self.v_stop)
        self.potential[ii], self.x0_ideal[ii] = x0, x0
        cfg = self.reward_cfg
        self._dscale[ii] = cfg.distance_scale * (np.maximum(x0, 1e-3) if cfg.relative else 1.0)  # m
        self.stop_distance[ii] = np.nan
        self._sync_surface()
        w = self._field("omega")[ii]
        self.meas_w[ii] = w
        self.prev_w[ii] = w
        self.meas_a[ii] = bias
        self.meas_v[ii] = v0 * (1.0 + scale_err)
        self.meas_i[ii] = 0.0

    def _vec_fields(self) -> tuple:
        return tuple(f.name for f in fields(R.VehicleParams) if f.name != "mass")

    def _field(self, name: str) -> np.ndarray:
        v = getattr(self.state, name)
        return np.atleast_1d(np.asarray(v, dtype=float))

    def _sync_surface(self) -> None:
        """After new parameters or a new surface: the step's constants are computed again."""
        self._constants = None
        self._radius[:] = self.vehicle.wheel_radius  # m
        if self.scalar:
            self.road = R.Burckhardt(float(self.c[0, 0]), float(self.c[1, 0]), float(self.c[2, 0]))
        elif self.road is None:  # once: its fields are the rows of self.c, rewritten in place
            self.road = R.Burckhardt(self.c[0], self.c[1], self.c[2])

    # -- one control period -----------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        o = np.empty((self.n, OBS_DIM), dtype=np.float32)
        _observe_n(o, self.meas_w, self.prev_w, self.meas_a, self.last_cmd, self.meas_i, self.meas_v, self._radius,
                   self.dt, self.i_max)
        return o[0] if self.scalar else o

    def _normals(self, rng, active: np.ndarray | None) -> np.ndarray:
        """The readings' standard normals (4, n) of one period: from one Generator for the batch
        (rows interleave) or one per row; rows not ``active`` draw none (they restart instead)."""
        n = self.n
        if not self.noise:
            return self._no_noise
        if isinstance(rng, np.random.Generator):
            if active is None:
                return rng.standard_normal((4, n))
            z = np.zeros((4, n))
            z[:, active] = rng.standard_normal((4, int(np.count_nonzero(active))))
            return z
        z = np.zeros((4, n))
        for k in (range(n) if active is None else np.flatnonzero(active)):
            z[:, k] = rng[k].standard_normal(4)  # a single stop's (4, 1) draw
        return z

    def step(self, action, rng, active: np.ndarray | None = None):
        """Apply coil-current commands (A, checked finite); returns (reward, terminated), arrays (n,).
        ``rng``: one Generator or one per row; ``active`` (bool (n,)): the rows that draw sensor
        noise this period (None: all; the others are about to restart, and their outputs are void)."""
        if self.scalar:
            r, d = self.step1(float(np.asarray(action, dtype=float).reshape(-1)[0]), rng)
            return np.array([r]), np.array([d])
        n = self.n
        st0 = self.state
        u = np.clip(np.asarray(action, dtype=float).reshape(n), 0.0, self.i_max)
        st = self._plant_step(u)
        self.t = self.t + self.dt  # new arrays: the last info's keep their values
        self.steps = self.steps + 1
        z = self._normals(rng, active)
        rew, done, locked, meas, stop = np.empty(n), np.empty(n, dtype=bool), np.empty(n, dtype=bool), \
            np.empty((5, n)), self.stop_distance.copy()
        _account_n(st0.v, st.v, st0.x, st.x, st.omega, st.i_coil, self._radius, self.seg_start, self.seg_a,
                   self.seg_b, self.potential, stop, locked, self._meas, meas, self.scale_err, self.bias, self._dscale,
                   z, rew, done,
                   *self._account_constants)
        self.stop_distance, self.locked, self.last_cmd = stop, locked, u
        self._meas = meas
        self.meas_w, self.prev_w, self.meas_a, self.meas_v, self.meas_i = meas
        crossed = st.x >= self.next_change
        if crossed.any():
            self._cross(np.flatnonzero(crossed))
        return rew, done

    def step1(self, cmd: float, rng: np.random.Generator) -> tuple[float, bool]:
        """``step`` for the single stop (``scalar=True``) in Python floats: (reward, terminated).
        One compiled call: the plant step (``plant.road.step``'s own kernel, after its delay line)
        and then the reward and readings (``_account1``), written into the row block in place."""
        u = min(max(cmd, 0.0), self.i_max)
        s = self.state
        if self._constants is None:
            self._constants = R.step_constants(self.brake, self.vehicle, self.road, self.dt, self.substeps)
        c, P, tail = self._constants
        hist, u_d = R.D.delayed_command(s.u_hist, self.brake, u, self.dt, c, R.D._ScalarOps)
        z = rng.standard_normal((4, 1)) if self.noise else self._no_noise
        v, x, lam, w, i, m, th, torque, wb, wt, wr, rew, done, locked, crossed = _step_and_account1(
            s.v, s.x, s.slip, s.omega, s.i_coil, s.m_mag, s.theta, s.torque, s.w_brake, s.w_tyre, s.w_resist, u_d,
            P, *tail, u, self._mem, self.seg_start, self.seg_a, self.seg_b, z, *self._account_constants)
        self.state = R.RoadState(v, x, lam, w, i, m, th, torque, hist, wb, wt, wr)
        self.steps[0] += 1
        self.locked[0] = locked
        if crossed:
            self._cross((0,))
        return rew, done

    def _plant_step(self, u) -> R.RoadState:
        """The batch's plant step (the single stop steps in ``step1``)."""
        if self._constants is None:  # new parameters or a new surface since the last step
            self._constants = R.step_constants(self.brake, self.vehicle, self.road, self.dt, self.substeps, self.n)
        self.state = R.step(self.state, self.brake, self.vehicle, self.road, u, self.dt, self.substeps,
                            self._constants)
        return self.state

    def _cross(self, rows) -> None:
        """Rows whose tyre has crossed onto the next surface (at most one change per period: a
        period covers < 0.3 m)."""
        for k in rows:
            sc = self.scenarios[k]
            self.seg_idx[k] += 1
            srf = R.surface(sc.surfaces[self.seg_idx[k]])
            self.c[:, k] = (srf.c1, srf.c2, srf.c3)
            j = self.seg_idx[k]
            self.next_change[k] = sc.changes[j] if j < len(sc.changes) else np.inf
        self._set_names(rows, None, [self.scenarios[k].surfaces[self.seg_idx[k]] for k in rows])
        self._sync_surface()

    def _set_names(self, rows, scenario_names, surface_names) -> None:
        """The info's scenario and current-surface names of ``rows``: new object arrays, so an info
        returned before keeps its names."""
        if scenario_names is not None:
            self.scenario_names = self.scenario_names.copy()
            for k, name in zip(rows, scenario_names):  # one by one: an object array would take a list as one item
                self.scenario_names[k] = name
        self.surface_names = self.surface_names.copy()
        for k, name in zip(rows, surface_names):
            self.surface_names[k] = name

    def info(self) -> dict:
        """True physical signals (SI) for logging and metrics; the policy never sees these."""
        st = self.state
        if self.scalar:  # Python floats (the single env's info, every step)
            rd, r = self.road, float(self._radius[0])
            wr, a = st.omega * r, abs(st.slip)
            mu = rd.c1 * (1.0 - math.exp(-rd.c2 * a)) - rd.c3 * a
            d = {"vehicle_speed": st.v, "wheel_speed": st.omega,
                 "slip": (st.v - wr) / max(st.v, wr, float(self.vehicle.slip_eps)), "distance": st.x,
                 "mu": -mu if st.slip < 0.0 else mu, "tyre_slip": st.slip, "time": float(self.t[0]),
                 "current": st.i_coil, "command": float(self.last_cmd[0]), "torque": st.torque,
                 "temperature": st.theta, "ideal_distance": float(self.x0_ideal[0])}
            if not math.isnan(self.stop_distance[0]):  # only once stopped (NaN would break equality checks)
                d["stop_distance"] = float(self.stop_distance[0])
            d["surface"] = self.surface_names[0]
            d["scenario"] = self.scenarios[0].name
            return d
        stopped = ~np.isnan(self.stop_distance)
        return {"vehicle_speed": st.v, "wheel_speed": st.omega, "slip": R.kinematic_slip(st.v, st.omega, self.vehicle),
                "distance": st.x, "mu": R._mu(st.slip, self.road, np), "tyre_slip": st.slip, "time": self.t,
                "current": st.i_coil, "command": self.last_cmd, "torque": st.torque, "temperature": st.theta,
                "ideal_distance": self.x0_ideal, "surface": self.surface_names, "scenario": self.scenario_names,
                # gymnasium's mask for a key that only some sub-envs have (the single env's only once stopped)
                "stop_distance": self.stop_distance, "_stop_distance": stopped}


@njit(cache=True, error_model="numpy")
def _account1(k, v0, v, x0, x, w, i, radius, seg_start, seg_a, seg_b, pot0, meas_w0, scale_err, bias, distance_scale,
              z, v_stop, dt, lock_ratio, lock_weight, sw, sa, sv, si):
    """Row ``k`` after its plant step from (v0 m/s, x0 m) to (v, x, ω rad/s, i A): (reward,
    stopped, locked, ideal stop position m, stop position m or NaN, and the sensor readings ω_m,
    previous ω_m, a_m, v̂, i_m from the standard normals ``z[:, k]``).  The reward is the ideal
    stop position's change (potential-based: the return telescopes to the stop's excess distance)
    and the lock penalty."""
    d = v <= v_stop
    x_stop = np.nan
    if d:  # the stop position, interpolated within the period
        x_stop = x0 + min(max((v0 - v_stop) / max(v0 - v, 1e-12), 0.0), 1.0) * (x - x0)
        pot = x_stop
    else:
        pot = road_bound.stop_row(v, x, seg_start, seg_a, seg_b, k, v_stop)
    lk = (w * radius < lock_ratio * v) and (v > v_stop)
    rew = -(pot - pot0) / distance_scale - lock_weight * dt * lk
    return (rew, d, lk, pot, x_stop, w + sw * z[0, k], meas_w0, (v - v0) / dt + bias + sa * z[1, k],
            max(v * (1.0 + scale_err) + sv * z[2, k], 0.0), i + si * z[3, k])


@njit(cache=True, error_model="numpy")
def _step_and_account1(v, x, lam, w, i, m, th, torque, wb, wt, wr, u_d, P, h, substeps, transfer, cur, tab,
                       dt, u, mem, seg_start, seg_a, seg_b, z, *consts):
    """The single stop's period: ``plant.road.step1`` and ``_account1``, the row block ``mem``
    (``_MEM_ROWS``) updated in place; returns the new state's floats, reward, stopped, locked and
    whether the tyre crossed onto the next surface."""
    o = R.step1(v, x, lam, w, i, m, th, torque, wb, wt, wr, u_d, P, 0, h, substeps, transfer, cur, tab, dt)
    rew, d, lk, pot, x_stop, m0, m1, m2, m3, m4 = _account1(
        0, v, o[0], x, o[1], o[3], o[4], mem[_RADIUS, 0], seg_start, seg_a, seg_b, mem[_POT, 0], mem[_MEAS, 0],
        mem[_SCALE, 0], mem[_BIAS, 0], mem[_DSCALE, 0], z, *consts)
    mem[_T, 0] += dt
    mem[_CMD, 0] = u
    mem[_POT, 0] = pot
    if d:
        mem[_STOP, 0] = x_stop
    mem[_MEAS, 0], mem[_MEAS + 1, 0], mem[_MEAS + 2, 0], mem[_MEAS + 3, 0], mem[_MEAS + 4, 0] = m0, m1, m2, m3, m4
    return o + (rew, d, lk, o[1] >= mem[_NEXT, 0])


@njit(cache=True, error_model="numpy")
def _account_n(v0, v, x0, x, w, i, radius, seg_start, seg_a, seg_b, potential, stop, locked, meas0, meas, scale_err,
               bias, dscale, z, rew, done, *consts):
    """``_account1`` for every row, into the arrays (n,) and the readings' rows ``meas`` (5, n)."""
    for k in range(v.shape[0]):
        o = _account1(k, v0[k], v[k], x0[k], x[k], w[k], i[k], radius[k], seg_start, seg_a, seg_b, potential[k],
                      meas0[0, k], scale_err[k], bias[k], dscale[k], z, *consts)
        rew[k], done[k], locked[k], potential[k] = o[0], o[1], o[2], o[3]
        if o[1]:
            stop[k] = o[4]
        meas[0, k], meas[1, k], meas[2, k], meas[3, k], meas[4, k] = o[5], o[6], o[7], o[8], o[9]


class MRBrakeRoadEnv(gym.Env):
    """Stopping a vehicle with the MR brake, on a road surface the policy is not told.

    Description
    -----------
    One wheel of a vehicle (the mass share it carries, its inertia and radius, a tyre whose
    slip relaxes over σ) brakes from ``v0`` on a Burckhardt surface (dry or wet asphalt, dry
    or wet cobblestone, snow, ice), possibly changing during the stop.  The brake is the MR
    brake of ``MRBrake-v0`` with its whole actuator chain (``mrb_gym.plant.road.step``).
    Locking the wheel loses friction past the peak slip on every surface but ice.

    Action Space
    ------------
    ``Box(0, i_max, (1,), float32)``: coil-current command in A; the driver saturates it;
    NaN or inf raises ``ValueError``.

    Observation Space
    -----------------
    ``Box(LOW, HIGH, (7,), float32)``, signals a car with ABS has (docs/road.md):
    ``[ω_m r/30, (Δω_m/dt) r/10, a_m/10, u_prev/i_max, i_m/i_max, v̂/30, λ̂]`` with wheel
    speed ω_m (rad/s, sensor noise), longitudinal accelerometer a_m (m/s², bias and noise),
    the vehicle-speed estimate v̂ = v (1 + ε) + n (m/s; ε ~ U(±3 %) per episode, n 0.1 m/s),
    λ̂ = (v̂ − ω_m r)/max(v̂, ω_m r, 0.1).  Never the surface.

    Rewards
    -------
    Minus the increase of the ideal stopping position per period, minus a lock-up penalty
    (``RoadReward``): the return is −(stop distance − ideal distance)/1 m − 2 m/s · lock time.

    Starting State
    --------------
    Free rolling at ``v0``, brake off, ambient temperature.

    Episode End
    -----------
    Terminated when the vehicle speed falls to the preset's ``v_stop`` (0.5 m/s); truncated at
    ``MAX_STOP_TIME`` = 60 s of stopping, in seconds whatever the preset's period (no step-count TimeLimit).

    Info
    ----
    The truth (SI), never observed: ``vehicle_speed`` (m/s), ``wheel_speed`` (rad/s), ``slip``,
    ``tyre_slip``, ``distance`` (m), ``mu``, ``time`` (s), ``current`` and ``command`` (A),
    ``torque`` (N·m), ``temperature`` (°C), ``ideal_distance`` (m), ``surface`` (under the tyre
    now), ``scenario``, and ``stop_distance`` (m) once stopped.

    Reset options
    -------------
    ``{"scenario": s}``: this stop for this episode only, ``s`` a RoadScenario or a name such as
    ``snow-14`` or ``dry-asphalt>ice-14`` (``road_presets.road_scenario``); other keys raise.

    Arguments
    ---------
    surface : a surface name, ``random`` (the sampler: surfaces, changes, speeds, masses) or a RoadScenario
    v0 : initial speed, m/s (1..60; None: the preset's middle speed, or the sampler's with ``random``)
    preset : ``vehicle`` or ``rig`` (``mrb_gym.road_presets``) or a RoadPreset
    randomize : bool or RoadRandomization; noise : bool; reward : RoadReward;
    render_mode : None or "rgb_array" (``render()``: speeds, slip and current of the stop so far)
    dt : control period, s, in (0, 0.1] (None: the preset's, 0.01); the internal step stays ≤ 1 ms

    Version History
    ---------------
    v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}  # one frame per control period

    def __init__(self, surface: Any = "random", v0: Any = None, preset: Any = "vehicle",
                 randomize: "bool | RoadRandomization" = False, noise: bool = True,
                 reward: RoadReward | None = None, render_mode: str | None = None, dt: float | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.sim = RoadSim(1, preset=preset, surface=surface, v0=v0, randomize=randomize, noise=noise,
                           reward=reward, scalar=True, dt=dt)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.sim.dt))}
        self.i_max = self.sim.i_max
        self.action_space = spaces.Box(0.0, self.i_max, (1,), np.float32)
        self.observation_space = spaces.Box(LOW, HIGH, dtype=np.float32)
        self._started = False
        self._trace: list[tuple] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        sc = road_reset_scenario(options, self.sim.preset)
        super().reset(seed=seed)
        self.sim.reset(self.np_random, scenario=sc)
        self._started = True
        self._trace = []
        info = self.sim.info()
        if self.render_mode is not None:
            # the frame's time axis: 1.5 ideal stops (it grows if the stop takes longer)
            self._axis_s = 1.5 * road_bound.ideal_stop(self.sim.scenarios[0], self.sim.preset).time
            self._record(info)
        return self.sim.observe(), info

    def step(self, action):
        if not self._started:
            raise ResetNeeded("MRBrakeRoadEnv: call reset() before step()")
        sim = self.sim
        r, done = sim.step1(check_scalar_action(action), self.np_random)
        info = sim.info()
        if self.render_mode is not None:
            self._record(info)
        trunc = not done and int(sim.steps[0]) >= sim.horizon  # the time limit in s (MAX_STOP_TIME)
        return sim.observe(), r, done, trunc, info

    def _record(self, info: dict) -> None:
        """One row of the render's trace from the step's info: time s, v m/s, ω r m/s, slip, current A."""
        self._trace.append((info["time"], info["vehicle_speed"], info["wheel_speed"] * float(self.sim._radius[0]),
                            info["slip"], info["current"]))

    def render(self):
        """RGB frame (360, 480, 3) of the stop so far: vehicle speed (blue) and wheel speed ω r
        (black), 0..1.1 v0 m/s; slip (red), 0..1; coil current (green), 0..i_max A."""
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise ResetNeeded("MRBrakeRoadEnv: call reset() before render()")
        from ..plotting import _BLACK, _BLUE, _GREEN, _RED, panels_frame_rgb

        tr = np.array(self._trace, dtype=float)
        v0 = self.sim.scenarios[0].v0
        return panels_frame_rgb(tr, max(self._axis_s, float(tr[-1, 0])),
                                ((1.1 * v0, ((1, _BLUE), (2, _BLACK))), (1.0, ((3, _RED),)), (self.i_max, ((4, _GREEN),))))


class MRBrakeRoadVectorEnv(VectorEnv):
    """``num_envs`` road stops stepped together in numpy (the ``vector_entry_point``).

    Same arguments as ``MRBrakeRoadEnv`` plus ``num_envs`` and ``max_episode_steps`` (an optional
    cap in steps on top of the stop's 60 s time limit, which ends every episode, as in the single env).  The conventions of
    ``MRBrakeVectorEnv``: NEXT_STEP autoreset (the step after a sub-env ends resets it, ignores its
    action and returns reward 0); ``reset(seed=s)`` with an int seeds one stream for the batch (with
    ``num_envs=1`` the single env's stream, across autoresets), ``seed=[s_0, ..., s_(n-1)]`` gives
    sub-env i the stream of a single env reset with ``s_i``; ``options={"scenario": ...}`` as in the
    single env.  Infos hold the single env's keys as arrays (n,); ``stop_distance`` is NaN where a
    sub-env has not stopped, with gymnasium's mask ``_stop_distance``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        kwargs.pop("render_mode", None)
        self.sim = RoadSim(num_envs, **kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = min(_check_cap(max_episode_steps), self.sim.horizon)
        self.single_action_space = spaces.Box(0.0, self.sim.i_max, (1,), np.float32)
        self.single_observation_space = spaces.Box(LOW, HIGH, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._rng, _ = seeding.np_random(None)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        sc = road_reset_scenario(options, self.sim.preset)
        rng = seeded_rngs(seed, self.num_envs)
        if rng is not None:
            self._rng = rng
        self.sim.reset(self._rng, scenario=sc)
        self._autoreset[:] = False
        self._started = True
        return self.sim.observe(), self.sim.info()

    def step(self, actions):
        if not self._started:
            raise ResetNeeded("MRBrakeRoadVectorEnv: call reset() before step()")
        a = check_action(actions, (self.num_envs, 1))[:, 0]
        ar = self._autoreset
        if ar.any():
            # these rows restart: their step draws no noise (so each keeps a single env's stream)
            r, term = self.sim.step(a, self._rng, active=~ar)
            self.sim.reset(self._rng, ar)
            r = np.where(ar, 0.0, r)
            term = term & ~ar
        else:
            r, term = self.sim.step(a, self._rng)
        trunc = (self.sim.steps >= self.max_episode_steps) & ~term & ~ar
        self._autoreset = term | trunc
        return self.sim.observe(), r.astype(np.float64), term, trunc, self.sim.info()


#: the info keys of the single and vector road envs (``RoadSim.info``), plus ``stop_distance`` (m) once
#: stopped (the vector env's NaN until then, with gymnasium's mask ``_stop_distance``)
ROAD_INFO_KEYS = ("vehicle_speed", "wheel_speed", "slip", "distance", "mu", "tyre_slip", "time", "current",
                  "command", "torque", "temperature", "ideal_distance", "surface", "scenario")
ROAD_RESET_OPTIONS = ("scenario",)


def road_reset_scenario(options: dict | None, preset: RoadPreset) -> RoadScenario | None:
    """The stop that ``reset(options={"scenario": ...})`` asks for (None: the env's own): a
    RoadScenario or a name as ``road_presets.road_scenario`` reads it (``snow-14``,
    ``dry-asphalt>ice-14``); unknown keys and bad values are a ValueError naming them."""
    sc = reset_options(options, ROAD_RESET_OPTIONS).get("scenario")
    if sc is None or isinstance(sc, RoadScenario):
        return sc
    if not isinstance(sc, str):
        raise ValueError(f"reset option 'scenario' must be a RoadScenario or a name such as 'snow-14', got {sc!r}")
    return road_scenario(sc, preset)


class RoadSignals(NamedTuple):
    """The road observation decoded into SI units (arrays of shape (n,))."""

    wheel_speed: NDArray  # m/s, measured wheel circumferential speed ω_m r
    wheel_accel: NDArray  # m/s², its rate of change over the last period
    accel: NDArray  # m/s², longitudinal accelerometer
    last_cmd: NDArray  # -, last command / i_max
    current: NDArray  # -, measured current / i_max
    speed_estimate: NDArray  # m/s, vehicle-speed estimate v̂
    slip_estimate: NDArray  # -, λ̂


def signals_from_observation(obs: NDArray) -> RoadSignals:
    """Decode road observations of shape (7,) or (n, 7) (rows kept 2-D: (n, 7) -> fields (n,))."""
    o = np.asarray(obs, dtype=np.float64).reshape(-1, OBS_DIM)
    return RoadSignals(o[:, WHEEL_SPEED] * SPEED_SCALE, o[:, WHEEL_ACCEL] * ACCEL_SCALE, o[:, ACCEL] * ACCEL_SCALE,
                       o[:, LAST_CMD], o[:, CURRENT], o[:, SPEED_EST] * SPEED_SCALE, o[:, SLIP_EST])
