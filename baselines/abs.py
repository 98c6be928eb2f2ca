"""Classical road-braking controllers behind the Policy protocol (observation of ``MRBrakeRoad-v0``).

* ``no-abs``   full current all the way (locks the wheel wherever the brake can)
* ``abs-rule`` a classic phase-based ABS on wheel-deceleration and slip thresholds
* ``slip-pi``  a slip PI designed with python-control on the linearised slip dynamics at dry
  asphalt's peak slip, gain-scheduled with the speed estimate
* ``abs-pid``  the paper's PID with its shifting rule, tracking the wheel-speed reference
  ω_ref = (1 − λ_ref) v̂ / r

All see only the observation (the speed *estimate*, never the surface) and are told the
preset's wheel radius and current limit, as an ECU is.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from baselines.pid import BatchedController, PaperPID, batch_observation
from mrb_gym.envs import observation as ob
from mrb_gym.envs.road import OBS_DIM, signals_from_observation
from mrb_gym.plant import dynamics as D
from mrb_gym.plant.road import SURFACES, normal_load
from mrb_gym.policy import ROAD_POLICY_NAMES
from mrb_gym.road_presets import RoadPreset, get_road_preset

REFERENCE_SURFACE = "dry-asphalt"  # what the fixed-slip designs are tuned for


class RoadController(BatchedController):
    """A :class:`~baselines.pid.BatchedController` on the road env's observation."""

    def rows(self, obs: NDArray) -> tuple[NDArray, bool]:
        o2, single = batch_observation(obs, self.who)
        if o2.shape[1] != OBS_DIM:
            raise ValueError(f"{self.who}: road observation must have shape ({OBS_DIM},) or (n, {OBS_DIM}), "
                             f"got {o2.shape}")
        return o2, single


class NoABS(RoadController):
    """Full current from the first period to the stop."""

    name = who = "no-abs"

    def __init__(self, i_max: float = 8.0) -> None:
        self.i_max = float(i_max)

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        return np.full(len(o2), self.i_max)


class CurrentSchedule(RoadController):
    """An open-loop current schedule per row: ``currents[j, k]`` A in period k of row j's stop, the last
    column held after it.  Blind to what it sees; the probe of ``benchmarks/road_oracle.py``'s search
    for stops shorter than full current, not a brake controller."""

    name = who = "schedule"

    def __init__(self, currents) -> None:
        c = np.asarray(currents, dtype=float)
        if c.ndim != 2 or c.shape[1] == 0 or not np.all(np.isfinite(c)) or np.any(c < 0):
            raise ValueError(f"CurrentSchedule: currents must be a finite, non-negative (rows, periods) array, "
                             f"got shape {c.shape}")
        self.currents = c

    def memory(self) -> dict[str, float]:
        return {"_k": 0.0}

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        if len(o2) != len(self.currents):
            raise ValueError(f"CurrentSchedule: {len(self.currents)} schedules for {len(o2)} observation rows")
        k = np.minimum(self._k.astype(int), self.currents.shape[1] - 1)
        self._k = self._k + 1.0
        return self.currents[np.arange(len(o2)), k]


APPLY, HOLD, RELEASE, HOLD_LOW, REAPPLY = range(5)

#: ABSRule parameters per road preset, from ``scripts/tune_road_abs.py --preset NAME`` (a (1+1)
#: random search on the road suite: mean stop distance / bound + longest lock-up in s), started
#: from a_th = 15 m/s² (1.3 μ*_dry g), λ_th = 0.2, ramps scaled by the actuator lag.
ABS_GAINS = {
    "vehicle": {"a_th": 4.16, "slip_th": 0.541, "t_apply": 0.0485, "t_reapply": 0.185, "release_frac": 0.195,
                "reapply_frac": 0.36},  # 41 samples: score 1.95 -> 1.57 (mean stop/bound 1.232 -> 1.236, lock 0.72 -> 0.33 s)
    "rig": {"a_th": 9.22, "slip_th": 0.293, "t_apply": 0.0719, "t_reapply": 0.284, "release_frac": 0.0942,
            "reapply_frac": 0.212},  # 30 samples: score 1.89 -> 1.49
}


class ABSRule(RoadController):
    """Phase-based ABS (after the classic Bosch cycle with its pressure memory, on a current-commanded brake).

    Phases and their transitions, on the filtered wheel deceleration a_w (m/s², of ω r) and
    the slip estimate λ̂; u_peak is the command when the last release began::

        APPLY    (ramp up at i_max/t_apply)        → HOLD      when a_w < −a_th
        HOLD     (hold)                            → RELEASE   when λ̂ > λ_th;  → REAPPLY when a_w > −a_th
        RELEASE  (step to release_frac · u_peak)   → HOLD_LOW  when a_w > −a_th
        HOLD_LOW (hold)                            → REAPPLY   when a_w < +a_th (the re-acceleration peak is past)
        REAPPLY  (step to reapply_frac · u_peak, then ramp up at i_max/t_reapply)
                                                   → HOLD      when a_w < −a_th;  → RELEASE when λ̂ > λ_th

    Parameters
    ----------
    i_max : float
        A, current limit.
    a_th : float
        m/s², wheel-deceleration threshold (±).
    slip_th : float
        -, slip threshold.
    t_apply, t_reapply : float
        s, time for a full-range ramp in the first apply and in reapply.
    release_frac, reapply_frac : float
        -, share of u_peak that a release drops to and that a reapply starts from.
    accel_tau : float
        s, low-pass time constant on the wheel deceleration (the difference of a noisy speed).
    dt : float
        s, control period.
    """

    name = who = "abs-rule"

    def __init__(self, i_max: float = 8.0, a_th: float = 15.0, slip_th: float = 0.2, t_apply: float = 0.05,
                 t_reapply: float = 0.4, release_frac: float = 0.5, reapply_frac: float = 0.8,
                 accel_tau: float = 0.02, dt: float = 0.01) -> None:
        for nm, v in (("i_max", i_max), ("a_th", a_th), ("slip_th", slip_th), ("t_apply", t_apply),
                      ("t_reapply", t_reapply), ("release_frac", release_frac), ("reapply_frac", reapply_frac),
                      ("accel_tau", accel_tau), ("dt", dt)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ABSRule.{nm} must be > 0, got {v!r}")
        self.i_max, self.a_th, self.slip_th, self.dt = float(i_max), a_th, slip_th, dt
        self.up, self.slow = i_max * dt / t_apply, i_max * dt / t_reapply
        self.release_frac, self.reapply_frac = min(release_frac, 1.0), min(reapply_frac, 1.0)
        self._a = accel_tau / (accel_tau + dt)
        self.reset()

    @classmethod
    def for_preset(cls, preset: "str | RoadPreset", dt: float | None = None) -> "ABSRule":
        """The searched thresholds and ramps of ``ABS_GAINS`` for a built-in preset (else the vehicle's)."""
        p = get_road_preset(preset)
        return cls(i_max=p.i_max, dt=dt or p.dt, **ABS_GAINS.get(p.name, ABS_GAINS["vehicle"]))

    def memory(self) -> dict[str, float]:
        return {"_phase": APPLY, "_u": 0.0, "_aw": 0.0, "_peak": self.i_max}

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        s = signals_from_observation(o2)
        self._aw = self._a * self._aw + (1.0 - self._a) * s.wheel_accel
        aw, lam, ph = self._aw, s.slip_estimate, self._phase
        dec, acc, slip = aw < -self.a_th, aw > self.a_th, lam > self.slip_th
        new = ph.copy()
        new[(ph == APPLY) & dec] = HOLD
        new[(ph == HOLD) & slip] = RELEASE
        new[(ph == HOLD) & ~slip & ~dec] = REAPPLY
        new[(ph == RELEASE) & ~dec] = HOLD_LOW
        new[(ph == HOLD_LOW) & ~acc] = REAPPLY
        new[(ph == REAPPLY) & dec] = HOLD
        new[(ph == REAPPLY) & slip] = RELEASE
        u = self._u.copy()
        start_rel = (new == RELEASE) & (ph != RELEASE)
        self._peak = np.where(start_rel, u, self._peak)
        u = np.where(start_rel, self.release_frac * self._peak, u)
        start_reap = (new == REAPPLY) & (ph == HOLD_LOW)
        u = np.where(start_reap, np.maximum(u, self.reapply_frac * self._peak), u)
        u = u + np.where(new == APPLY, self.up, 0.0) + np.where((new == REAPPLY) & ~start_reap, self.slow, 0.0)
        self._u = np.clip(u, 0.0, self.i_max)
        self._phase = new
        return self._u


def linear_slip_plant(preset: "str | RoadPreset", slip: float, v: float, surface: str = REFERENCE_SURFACE):
    """python-control model from the coil command (A) to the kinematic slip (-), linearised at
    ``slip`` on ``surface`` at speed ``v`` m/s (v frozen: it changes slowly against the slip).

    States δω (rad/s), δλ_t; J δω' = μ'(λ) F_z r δλ_t − k_T δm, σ δλ_t' = −r δω − v δλ_t,
    δλ = −(r/v) δω; actuator e^(−τ_d s)/((τ_i s + 1)(τ_m s + 1)) (dead time as a 2nd-order Padé);
    k_T = ∂T_H/∂m at the magnetic state that holds the operating point.
    """
    import control

    p = get_road_preset(preset)
    veh, b = p.vehicle, p.brake
    srf = SURFACES[surface]
    mu = float(srf.mu(slip))
    fz = float(normal_load(mu, v, veh))
    r, J, sig = float(veh.wheel_radius), float(veh.wheel_inertia), float(veh.relaxation_length)
    t_need = mu * fz * r
    m0 = operating_current(b, t_need)
    dm = 1e-4
    k_t = (D.field_torque(m0 + dm, float(b.theta_ref), v / r, b) - D.field_torque(m0 - dm, float(b.theta_ref), v / r, b)) / (2 * dm)
    slope = float(srf.slope(slip))
    A = [[-float(b.viscous_gain) / J, slope * fz * r / J], [-r / sig, -v / sig]]
    B = [[-k_t / J], [0.0]]
    C = [[-r / v, 0.0]]
    wheel = control.ss(A, B, C, [[0.0]])
    act = control.tf([1.0], [float(b.tau_coil), 1.0]) * control.tf([1.0], [float(b.tau_mag), 1.0])
    if float(b.dead_time) > 0:
        num, den = control.pade(float(b.dead_time), 2)
        act = act * control.tf(num, den)
    return control.series(act, wheel), m0


def operating_current(brake, torque: float) -> float:
    """A, the magnetic state (steady current) whose field torque is ``torque`` N·m (at θ_ref)."""
    gain = float(brake.field_gain * brake.tau_sat)
    x = min(torque / gain, 0.999)
    return float(math.atanh(x) / float(brake.k_field * brake.alpha_i))


def design_slip_pi(preset: "str | RoadPreset", phase_margin: float = 45.0, ti_factor: float = 4.0):
    """(kp A per unit slip, ki A/s per unit slip, crossover rad/s, design speed m/s, λ_ref, i0 A):
    a PI on the linearised slip plant at dry asphalt's peak slip and the preset's middle speed,
    crossover where the loop's phase margin is ``phase_margin`` degrees with T_i = ti_factor/ω_c."""
    import control

    p = get_road_preset(preset)
    lam_ref, _ = SURFACES[REFERENCE_SURFACE].peak()
    v_d = p.speeds[len(p.speeds) // 2]
    G, m0 = linear_slip_plant(p, lam_ref, v_d)
    w = np.logspace(-1, 3.5, 4000)
    resp = control.frequency_response(G, w)
    mag, ph = np.abs(resp.complex).ravel(), np.unwrap(np.angle(resp.complex).ravel())
    pi_lag = np.arctan(1.0 / ti_factor)
    ok = np.flatnonzero(ph - pi_lag >= np.deg2rad(-180.0 + phase_margin))
    k = ok[-1] if len(ok) else 0
    wc = float(w[k])
    ti = ti_factor / wc
    kp = 1.0 / (mag[k] * math.hypot(1.0, 1.0 / (wc * ti)))
    return kp, kp / ti, wc, v_d, float(lam_ref), m0


class SlipPI(RoadController):
    """PI on the slip estimate: u = (v̂/v_d)(kp e + ki ∫e), e = λ_ref − λ̂, clipped to [0, i_max].

    The v̂/v_d factor undoes the plant's 1/v gain (δλ = −(r/v) δω); the integrator starts at the
    design operating current ``i0`` (dry asphalt's) and integrates only while unsaturated.
    """

    name = who = "slip-pi"

    def __init__(self, kp: float, ki: float, lam_ref: float, v_design: float, i0: float, i_max: float = 8.0,
                 dt: float = 0.01, v_min: float = 1.0) -> None:
        self.kp, self.ki, self.lam_ref, self.v_d, self.i0 = kp, ki, lam_ref, v_design, i0
        self.i_max, self.dt, self.v_min = float(i_max), dt, v_min
        self.reset()

    @classmethod
    def for_preset(cls, preset: "str | RoadPreset", dt: float | None = None) -> "SlipPI":
        p = get_road_preset(preset)
        kp, ki, _, v_d, lam, m0 = design_slip_pi(p)
        i_max = p.i_max
        # the rig's brake cannot hold dry asphalt's peak (31 N·m > 7.1): start saturated, at i_max
        return cls(kp, ki, lam, v_d, min(m0, i_max), i_max, dt or p.dt)

    def memory(self) -> dict[str, float]:
        return {"_z": self.i0}

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        s = signals_from_observation(o2)
        sched = np.maximum(s.speed_estimate, self.v_min) / self.v_d
        e = self.lam_ref - s.slip_estimate
        u_raw = self._z + sched * self.kp * e
        u = np.clip(u_raw, 0.0, self.i_max)
        live = (u_raw > 0.0) & (u_raw < self.i_max)
        self._z = np.where(live, self._z + sched * self.ki * e * self.dt, self._z)
        return u


class WheelSpeedPID(RoadController):
    """The paper's PID + shifting rule (``baselines.pid.PaperPID``, its gains) on the wheel speed,
    tracking ω_ref = (1 − λ_ref) v̂ / r with λ_ref = dry asphalt's peak slip."""

    name = who = "abs-pid"

    def __init__(self, wheel_radius: float, i_max: float = 8.0, dt: float = 0.01, lam_ref: float | None = None) -> None:
        self.r, self.i_max, self.dt = float(wheel_radius), float(i_max), dt
        self.lam_ref = SURFACES[REFERENCE_SURFACE].peak()[0] if lam_ref is None else lam_ref
        self.pid = PaperPID(dt=dt, i_max=i_max)
        self.reset()

    @classmethod
    def for_preset(cls, preset: "str | RoadPreset", dt: float | None = None) -> "WheelSpeedPID":
        p = get_road_preset(preset)
        return cls(float(p.vehicle.wheel_radius), p.i_max, dt or p.dt)

    def reset(self) -> None:
        self.pid.reset()

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        s = signals_from_observation(o2)
        w = s.wheel_speed / self.r
        prev = w - s.wheel_accel * self.dt / self.r
        target = (1.0 - self.lam_ref) * s.speed_estimate / self.r
        rig_obs = ob.build_observation(w, prev, target, s.last_cmd * self.i_max, s.current * self.i_max,
                                       np.zeros_like(w), np.zeros_like(w), self.dt, self.i_max)
        u, _ = self.pid.predict(rig_obs, episode_start=episode_start)
        return np.asarray(u).reshape(-1)


def make_road_policy(spec: str, preset: "str | RoadPreset" = "vehicle", dt: float | None = None):
    """(label, Policy) for a road controller name, ``pretrained``, an exported ``.npz`` or an SB3
    ``.zip`` trained on ``MRBrakeRoad-v0`` (``agents.sb3_policy.load_road``, labelled ``<algo>:<stem>``)."""
    p = get_road_preset(preset)
    if spec == "no-abs":
        return spec, NoABS(p.i_max)
    if spec == "abs-rule":
        return spec, ABSRule.for_preset(p, dt)
    if spec == "slip-pi":
        return spec, SlipPI.for_preset(p, dt)
    if spec == "abs-pid":
        return spec, WheelSpeedPID.for_preset(p, dt)
    from pathlib import Path

    from agents import exported

    path = exported.PRETRAINED_DIR / f"road_{p.name}.npz" if spec == "pretrained" else Path(spec)
    if spec != "pretrained" and not path.exists():
        if not path.suffix:
            raise ValueError(f"unknown road policy {spec!r}; expected one of {', '.join(ROAD_POLICY_NAMES)}, "
                             "pretrained or a policy file path")
        raise ValueError(f"unreadable policy file {spec}: no such file")
    try:
        if path.suffix == ".zip":  # an SB3 model (train.py's road run, the zoo's): scored as its export
            from agents.sb3_policy import load_road

            pol = load_road(path, p.i_max)
            return pol.label, pol
        pol = exported.load_policy(path)
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"unreadable policy file: {str(e).splitlines()[0]}") from None
    if pol.obs_dim != OBS_DIM:
        raise ValueError(f"{spec}: a policy of the MR-brake rig task (observations of {pol.obs_dim} entries), "
                         f"not of the road ({OBS_DIM}); road runs need a road policy (train.py --config "
                         "configs/ppo_road.toml)")
    return ("pretrained" if spec == "pretrained" else path.stem), pol
