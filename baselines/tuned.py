"""A PI speed controller designed with python-control from the plant linearized at the target.

Design model (one operating point per target speed ω_d, SI units)::

    L(s) = C(s) · P(s),   C(s) = k_p (1 + 1/(T_i s))                       [A/(rad/s)]
    P(s) = K_H · e^(−τ s) / ((τ_i s + 1)(τ_m s + 1)) · 1/(J s + b_eff)      [(rad/s)/A]

* ``K_H = dT_H/dm`` (N·m/A): slope of the field torque at the holding current i_hold, the
  current whose brake torque balances the drive at ω_d (``mrb_gym.plant.dynamics``).
* ``b_eff = −d(T_drive − T_μ − T_bearing)/dω`` (N·m·s/rad) at ω_d: the drive's droop plus
  viscous and bearing damping.
* ``τ = τ_d + dt/2`` (s): the dead time plus the zero-order hold's half period, as a
  3rd-order Padé approximant (``control.pade``); τ_i, τ_m the coil and magnetic lags.

The loop sign: more current brakes harder, so on the error e = ω − ω_d the controller
u = i_hold + C(s) e closes a negative-feedback loop with the positive-gain L(s) above.

Tuning rule: the crossover ω_c is the frequency at which the plant's phase is
−180° + PM + φ_PI, where PM is the requested phase margin (default 60°) and φ_PI (default
15°) is the phase lag the PI zero may add at ω_c; then T_i = 1/(ω_c tan φ_PI) and k_p sets
|L(jω_c)| = 1.  The margins are then computed back with ``control.margin``.

The controller runs on the observation alone: ω and ω_d come from the observation, and the
gains and i_hold are scheduled on ω_d (linear interpolation over a grid of designs made
for a nominal rig: the preset at ``load_mass`` kg, motor set to ``omega0`` rad/s).
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from typing import Sequence

import control
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from mrb_gym import presets
from mrb_gym.bounds import holding_current
from mrb_gym.envs.observation import speeds_from_observation
from mrb_gym.plant import dynamics
from mrb_gym.plant.params import PlantParams
from mrb_gym.scenarios import PAPER_TESTS, Scenario

from .pid import BatchedController

PADE_ORDER = 3
_DW = 1e-3  # rad/s, step of the central differences for b_eff
_DM = 1e-4  # A, step of the central differences for K_H


@dataclass(frozen=True)
class OperatingPoint:
    """The plant linearized at one target speed (SI units)."""

    target: float  # rad/s, ω_d
    i_hold: float  # A, current whose steady brake torque holds ω_d (clipped to [0, i_max])
    k_field: float  # N·m/A, K_H = dT_H/dm at i_hold
    b_eff: float  # N·m·s/rad, −d(T_drive − T_μ − T_bearing)/dω at ω_d
    inertia: float  # kg·m², J
    delay: float  # s, τ_d + dt/2
    tau_coil: float  # s, τ_i
    tau_mag: float  # s, τ_m
    reachable: bool  # False if even i_max cannot hold ω_d (i_hold is then i_max)

    def plant(self) -> control.TransferFunction:
        """P(s) from coil-current command (A) to speed reduction (rad/s), Padé for the delay."""
        return self.factors()[0] * self.factors()[1] * self.factors()[2] * self.factors()[3]

    def factors(self) -> tuple[control.TransferFunction, ...]:
        """(field gain and mechanics, coil lag, magnetic lag, Padé delay) as separate transfer functions."""
        num, den = control.pade(self.delay, PADE_ORDER)
        return (control.tf([self.k_field], [self.inertia, self.b_eff]),
                control.tf([1.0], [self.tau_coil, 1.0]),
                control.tf([1.0], [self.tau_mag, 1.0]),
                control.tf(num, den))


def operating_point(params: PlantParams, target: float, dt: float) -> OperatingPoint:
    """Linearize the plant ``params`` (scalar fields) at the target speed ``target`` rad/s.

    Parameters
    ----------
    params : PlantParams
        One rig (float fields), already set for the scenario (``presets.for_scenario``).
    target : float
        Target speed ω_d, rad/s (> 0).
    dt : float
        Control period, s; half of it is added to the dead time for the zero-order hold.
    """
    if not (math.isfinite(target) and target > 0):
        raise ValueError(f"operating_point: target must be > 0 rad/s, got {target!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"operating_point: dt must be > 0 s, got {dt!r}")
    p, th = params, float(params.theta_ambient)
    i_hold, ok = holding_current(p, target, th)

    def free(w: float) -> float:  # N·m, the speed-dependent torques without the field term
        return dynamics.drive_torque(w, p) - p.viscous_gain * w - dynamics.bearing_torque(w, p)

    b_eff = -(free(target + _DW) - free(target - _DW)) / (2 * _DW)
    lo, hi = max(i_hold - _DM, 0.0), i_hold + _DM
    k_h = (dynamics.field_torque(hi, th, target, p) - dynamics.field_torque(lo, th, target, p)) / (hi - lo)
    return OperatingPoint(float(target), i_hold, float(k_h), float(b_eff), float(p.inertia),
                          float(p.dead_time) + 0.5 * dt, float(p.tau_coil), float(p.tau_mag), ok)


@dataclass(frozen=True)
class Design:
    """A PI design at one operating point and its margins from ``control.margin``."""

    op: OperatingPoint
    kp: float  # A/(rad/s)
    ki: float  # A/(rad/s·s) = A/rad
    wc_design: float  # rad/s, crossover chosen by the tuning rule
    gain_margin: float  # -, absolute (inf if the phase never reaches −180°)
    phase_margin: float  # deg
    w_phase_cross: float  # rad/s, where the gain margin is read
    w_gain_cross: float  # rad/s, crossover |L| = 1
    loop: control.TransferFunction = field(repr=False, compare=False)

    @property
    def ti(self) -> float:
        """s, integral time k_p / k_i."""
        return self.kp / self.ki


def pi_controller(kp: float, ki: float) -> control.TransferFunction:
    """C(s) = k_p + k_i / s."""
    return control.tf([kp, ki], [1.0, 0.0])


def design_pi(op: OperatingPoint, phase_margin: float = 60.0, pi_phase: float = 15.0) -> Design:
    """PI for the phase margin ``phase_margin`` deg, the PI zero taking ``pi_phase`` deg at ω_c.

    Raises
    ------
    ValueError
        If the angles leave no crossover (the plant's phase lag must reach 180 − PM − φ_PI).
    """
    if not 0.0 < phase_margin < 90.0:
        raise ValueError(f"design_pi: phase_margin must be in (0, 90) deg, got {phase_margin!r}")
    if not 0.0 < pi_phase < 90.0 - 1e-6 or phase_margin + pi_phase >= 90.0:
        raise ValueError(f"design_pi: pi_phase must be in (0, 90 − phase_margin) deg, got {pi_phase!r}")
    facs = op.factors()

    def phase(w: float) -> float:  # deg; summed per factor, so no unwrapping is needed
        return float(sum(np.degrees(np.angle(f(1j * w))) for f in facs))

    goal = -180.0 + phase_margin + pi_phase
    lo, hi = 1e-4, 1.0 / op.delay  # below π/2 of delay phase the per-factor sum stays unwrapped
    if phase(hi) > goal:
        raise ValueError(f"design_pi: no crossover below {hi:.3g} rad/s for phase_margin={phase_margin}")
    wc = float(brentq(lambda w: phase(w) - goal, lo, hi, xtol=1e-10))
    ti = 1.0 / (wc * math.tan(math.radians(pi_phase)))
    kp = 1.0 / abs(op.plant()(1j * wc) * (1.0 + 1.0 / (1j * wc * ti)))
    ki = kp / ti
    loop = pi_controller(kp, ki) * op.plant()
    gm, pm, wpc, wgc = control.margin(loop)
    return Design(op, float(kp), float(ki), wc, float(gm), float(pm), float(wpc), float(wgc), loop)


def nominal_params(preset: "str | PlantParams" = "paper", omega0: float = 127.5,
                   load_mass: float = 10.0) -> PlantParams:
    """The rig a schedule is designed for: the preset at ``load_mass`` kg with the motor set to ``omega0`` rad/s."""
    sc = Scenario("design", float(omega0), (0.0,), (0.5 * float(omega0),), float(load_mass))
    return presets.for_scenario(presets.get_params(preset), sc)


class TunedPI(BatchedController):
    """Gain-scheduled PI with holding-current feedforward, shifting gate and anti-windup.

    u = clip(i_hold(ω_d) + k_p(ω_d) e + I, 0, i_max),  e = ω_a − ω_d,  I ← I + k_i(ω_d) e dt.

    * Shifting gate: brake off (0 A, integrator frozen) when ω_a ≤ (1 − ``gate``) ω_d, i.e.
      when the wheel is clearly slower than desired (the paper's Eq. 8 with a 5 % margin so
      the PI, not the gate, regulates at the target).
    * Anti-windup: conditional integration (no integration while the output is saturated
      in the direction of the error), and I clamped to [−i_max, i_max] A.

    Parameters
    ----------
    preset : str or PlantParams
        Design model (``presets.get_params``).
    dt : float
        Control period, s.
    phase_margin, pi_phase : float
        Tuning rule, deg (see ``design_pi``).
    omega0, load_mass : float
        Nominal rig of the design: initial/motor speed rad/s, load kg.
    targets : sequence of float, optional
        Grid of target speeds (rad/s) of the schedule; default 24 points over 0.08-0.98 ω0.
    gate : float
        Fraction of ω_d below which the gate switches the brake off (-).
    """

    name, who = "pid-tuned", "TunedPI"

    def __init__(self, preset: "str | PlantParams" = "paper", dt: float = 0.01, phase_margin: float = 60.0,
                 pi_phase: float = 15.0, omega0: float = 127.5, load_mass: float = 10.0,
                 targets: Sequence[float] | None = None, gate: float = 0.05) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"TunedPI.dt must be > 0 s, got {dt!r}")
        if not 0.0 <= gate < 1.0:
            raise ValueError(f"TunedPI.gate must be in [0, 1), got {gate!r}")
        self.params = nominal_params(preset, omega0, load_mass)
        self.dt, self.gate, self.i_max = float(dt), float(gate), float(self.params.i_max)
        grid = np.linspace(0.08, 0.98, 24) * omega0 if targets is None else np.sort(np.asarray(targets, float))
        if grid.ndim != 1 or grid.size < 1 or np.any(grid <= 0):
            raise ValueError(f"TunedPI.targets must be target speeds > 0 rad/s, got {targets!r}")
        self.designs = [design_pi(operating_point(self.params, float(w), dt), phase_margin, pi_phase)
                        for w in grid]
        self._grid = grid
        self._kp = np.array([d.kp for d in self.designs])
        self._ki = np.array([d.ki for d in self.designs])
        self._ih = np.array([d.op.i_hold for d in self.designs])
        self.reset()

    def schedule(self, target: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """(k_p A/(rad/s), k_i A/rad, i_hold A) at target speeds ``target`` rad/s (held at the grid ends)."""
        return (np.interp(target, self._grid, self._kp), np.interp(target, self._grid, self._ki),
                np.interp(target, self._grid, self._ih))

    def memory(self) -> dict[str, float]:
        return {"_integ": 0.0}

    def act(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        w, wd, e = speeds_from_observation(o2)
        kp, ki, ih = self.schedule(wd)
        on = w > (1.0 - self.gate) * wd
        u_raw = ih + kp * e + self._integ
        u = np.clip(u_raw, 0.0, self.i_max)
        # integrate unless saturated and the error would push further into the limit
        wind = ((u_raw >= self.i_max) & (e > 0)) | ((u_raw <= 0.0) & (e < 0))
        self._integ = np.where(on & ~wind, self._integ + ki * e * self.dt, self._integ)
        np.clip(self._integ, -self.i_max, self.i_max, out=self._integ)
        return np.where(on, u, 0.0)


def analysis_rows(preset: "str | PlantParams" = "paper", dt: float = 0.01, phase_margin: float = 60.0,
                  pi_phase: float = 15.0) -> list[dict]:
    """Design figures at the six paper tests: the scheduled design (nominal 10 kg rig) and
    the margins of the same gains on each test's own linearization (e.g. 15 kg)."""
    rows = []
    designs: dict[float, Design] = {}
    for name, sc in PAPER_TESTS.items():
        wd = sc.final_target
        if wd not in designs:
            designs[wd] = design_pi(operating_point(nominal_params(preset, sc.omega0), wd, dt), phase_margin, pi_phase)
        d = designs[wd]
        op_t = operating_point(presets.for_scenario(presets.get_params(preset), sc), wd, dt)
        gm_t, pm_t, _, wgc_t = control.margin(pi_controller(d.kp, d.ki) * op_t.plant())
        rows.append({"scenario": name, "target": wd, "i_hold": d.op.i_hold, "k_field": d.op.k_field,
                     "b_eff": d.op.b_eff, "kp": d.kp, "ki": d.ki, "ti": d.ti, "wc": d.w_gain_cross,
                     "pm": d.phase_margin, "gm": d.gain_margin, "w_pc": d.w_phase_cross,
                     "pm_test": float(pm_t), "gm_test": float(gm_t), "wc_test": float(wgc_t)})
    return rows


def format_analysis(rows: list[dict], preset: str = "paper", phase_margin: float = 60.0) -> str:
    """Plain-text table of ``analysis_rows``."""
    db = lambda g: 20 * math.log10(g) if math.isfinite(g) and g > 0 else float("inf")  # noqa: E731
    out = [f"Tuned PI (python-control {control.__version__}), preset {preset!r}: design PM {phase_margin:g} deg; "
           "nominal rig 10 kg; margins by control.margin on C(s)P(s) with a Padé(3) delay",
           f"{'scenario':18s} {'w_d':>6s} {'i_hold':>6s} {'K_H':>6s} {'b_eff':>7s} {'kp':>7s} {'ki':>7s} "
           f"{'w_c':>6s} {'PM':>5s} {'GM':>6s} {'w_pc':>6s} | {'PM@test':>7s} {'GM@test':>7s}",
           f"{'':18s} {'rad/s':>6s} {'A':>6s} {'N·m/A':>6s} {'N·m·s':>7s} {'A·s/rad':>7s} {'A/rad':>7s} "
           f"{'rad/s':>6s} {'deg':>5s} {'dB':>6s} {'rad/s':>6s} | {'deg':>7s} {'dB':>7s}"]
    for r in rows:
        out.append(f"{r['scenario']:18s} {r['target']:6.2f} {r['i_hold']:6.3f} {r['k_field']:6.3f} "
                   f"{r['b_eff']:7.4f} {r['kp']:7.3f} {r['ki']:7.3f} {r['wc']:6.2f} {r['pm']:5.1f} "
                   f"{db(r['gm']):6.1f} {r['w_pc']:6.1f} | {r['pm_test']:7.1f} {db(r['gm_test']):7.1f}")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Design figures of the tuned PI baseline")
    ap.add_argument("--analysis", action="store_true", help="print crossover, phase and gain margins (default)")
    ap.add_argument("--preset", default="paper", help="paper, rig or a parameter .json file")
    ap.add_argument("--phase-margin", type=float, default=60.0, help="design phase margin, deg")
    a = ap.parse_args(argv)
    try:
        print(format_analysis(analysis_rows(a.preset, phase_margin=a.phase_margin), a.preset, a.phase_margin))
    except ValueError as e:
        ap.exit(2, f"{ap.prog}: error: {e}\n")


if __name__ == "__main__":
    main()
