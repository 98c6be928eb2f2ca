"""Named parameter sets.  ``paper`` reproduces the paper's simulation columns (Tables 2, 3),
``rig`` the experiment columns: the hardware's slower torque rise, load-cell clearance and
noise, speed-sensor quantization.  The drive/belt values in ``data/*.json`` come from
``scripts/fit_presets.py`` (rerunnable); everything else is set here with its reason.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .plant.dynamics import bearing_torque
from .plant.params import PlantParams, SensorParams, inertia_for_load
from .scenarios import Scenario

DATA = Path(__file__).parent / "data"
PRESET_NAMES = ("paper", "rig")

# The paper's Simulink model: near-ideal actuator (torque follows current within ~15 ms), ideal sensors.
PAPER_BASE = PlantParams(dead_time=0.0, tau_coil=0.01, tau_mag=0.005)
# The hardware: 0.04 s + 0.15 s + 0.05 s chain, 63 % torque about 0.25 s after the command
# (the paper's "0.25 s slower"); load cell 0.6 % of its range at 3 N·m, so clearance and noise
# matter; speed sensor resolution 1 rpm.
RIG_BASE = PlantParams(
    dead_time=0.04, tau_coil=0.15, tau_mag=0.05,
    sensors=SensorParams(speed_quant=0.1047, speed_noise=0.05, torque_clearance=0.15,
                         torque_noise=0.08, torque_offset=0.0, current_noise=0.01))

# What scripts/fit_presets.py fits per preset (the rest is set above, with its reason).
_DRIVE = ("drive_torque", "drive_torque_per_kg", "drive_slip_slope", "drive_slip_slope_per_kg")
FITTED = {"paper": _DRIVE, "rig": _DRIVE + ("sensors.torque_clearance",)}
BASES = {"paper": PAPER_BASE, "rig": RIG_BASE}


def preset_file(name: str) -> Path:
    return DATA / f"{name}.json"


def get_params(spec: "str | Path | PlantParams" = "paper") -> PlantParams:
    """Parameters for a preset name, a parameter-file path (JSON), or a PlantParams (returned as is)."""
    if isinstance(spec, PlantParams):
        return spec
    s = str(spec)
    if s in BASES:
        # the committed fit; the unfitted base only if the data file was removed
        return PlantParams.load(preset_file(s)) if preset_file(s).exists() else BASES[s]
    if s.endswith(".json") or Path(s).exists():
        return PlantParams.load(s)
    raise ValueError(f"unknown preset {s!r}; expected one of {PRESET_NAMES} or a parameter .json file")


def actuator_lag(p: PlantParams) -> float:
    """s; dead time plus coil and magnetic lags: how long a command takes to become torque."""
    return float(np.max(p.dead_time) + np.max(p.tau_coil) + np.max(p.tau_mag))


def nearest_builtin(spec: "str | Path | PlantParams") -> str:
    """The built-in preset (``paper`` or ``rig``) whose actuator lag is nearest to ``spec``'s.

    What a policy or a teacher tuned for one preset needs to match most is the actuator: the
    switch-off lead of a bang-hold brake is about the lag (0.015 s vs 0.24 s here).
    """
    if isinstance(spec, str) and spec in BASES:
        return spec
    lag = actuator_lag(get_params(spec))
    return min(PRESET_NAMES, key=lambda n: abs(actuator_lag(get_params(n)) - lag))


def with_load(p: PlantParams, mass: float) -> PlantParams:
    """Same rig carrying ``mass`` kg: inertia moves along the paper's 0.104 kg·m² per 5 kg."""
    return p.replace(load_mass=mass, inertia=p.inertia + (inertia_for_load(mass) - inertia_for_load(p.load_mass)))


def drive_speed_for(omega0, p: PlantParams):
    """rad/s, motor set speed whose free-running equilibrium (brake off) is ``omega0`` (float or (n,))."""
    resist = bearing_torque(omega0, p) + p.viscous_gain * omega0
    out = omega0 + resist / p.drive_stiffness
    return out if isinstance(out, np.ndarray) else float(out)


def for_scenario(p: PlantParams, sc: Scenario) -> PlantParams:
    """Parameters for one scenario: its load, its drive set speed, its overrides."""
    q = with_load(p, sc.load_mass)
    if sc.overrides:
        q = q.replace(**dict(sc.overrides))
    return q.replace(drive_speed=drive_speed_for(sc.omega0, q))
