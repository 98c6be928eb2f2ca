"""The quantities the fit identifies: names, units, scales, stages, and how they map onto PlantParams."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..plant.params import PlantParams


@dataclass(frozen=True)
class Param:
    """One fitted quantity: name, unit, log-space or linear, and how it enters PlantParams."""

    name: str
    unit: str
    log: bool = True
    ci_abs: float = 0.0  # refusal threshold on the CI half-width in the unit (linear parameters)
    #: a log may leave it open without anything being wrong with the log: its torque is below the
    #: load cell's noise and clearance (viscous drag, the cell's offset and dead band), so the CLI
    #: then keeps the base's value and says so, instead of refusing
    holdable: bool = False


PARAMS = (
    Param("inertia", "kg·m²"),
    Param("drive_torque_total", "N·m"),
    Param("drive_slip_slope_total", "N·m/(rad/s)"),
    Param("drive_stiffness", "N·m/(rad/s)"),
    Param("drive_speed", "rad/s"),
    Param("tau_sat", "Pa"),
    Param("k_field", "m/A"),
    Param("viscosity", "Pa·s", holdable=True),
    Param("dead_time", "s"),
    Param("tau_coil", "s"),
    Param("tau_mag", "s"),
    Param("torque_offset", "N·m", log=False, ci_abs=0.05, holdable=True),
    Param("torque_clearance", "N·m", log=False, ci_abs=0.05, holdable=True),
)
BY_NAME = {p.name: p for p in PARAMS}
#: Stages: (parameters, outputs compared).  The joint polish fits all of them on all outputs.
STAGES = (
    (("dead_time", "tau_coil"), ("current",)),
    (("tau_mag", "tau_sat", "k_field", "viscosity", "torque_offset", "torque_clearance"), ("torque",)),
    (("inertia", "drive_torque_total", "drive_slip_slope_total", "drive_stiffness", "drive_speed"), ("speed",)),
)
NUISANCE = ("drive_speed",)  # fitted, reported, not a property of the rig


def values_of(p: PlantParams) -> dict[str, float]:
    """The fitted quantities of ``p`` (totals for the drive, sensor offset and clearance)."""
    m = float(p.load_mass)
    return {"inertia": float(p.inertia),
            "drive_torque_total": float(p.drive_torque + p.drive_torque_per_kg * m),
            "drive_slip_slope_total": float(p.drive_slip_slope + p.drive_slip_slope_per_kg * m),
            "drive_stiffness": float(p.drive_stiffness), "drive_speed": float(p.drive_speed),
            "tau_sat": float(p.tau_sat), "k_field": float(p.k_field), "viscosity": float(p.viscosity),
            "dead_time": float(p.dead_time), "tau_coil": float(p.tau_coil), "tau_mag": float(p.tau_mag),
            "torque_offset": float(p.sensors.torque_offset),
            "torque_clearance": float(p.sensors.torque_clearance)}


def sim_params(base: PlantParams, vals: dict) -> dict:
    """PlantParams fields of the simulation (drive totals carried with zero per-kg parts)."""
    # the simulation carries the drive totals with zero per-kg parts (one load: same torque)
    kw = {k: vals[k] for k in ("inertia", "drive_stiffness", "drive_speed", "tau_sat", "k_field", "viscosity",
                               "dead_time", "tau_coil", "tau_mag")}
    kw.update(drive_torque=vals["drive_torque_total"], drive_torque_per_kg=0.0,
              drive_slip_slope=vals["drive_slip_slope_total"], drive_slip_slope_per_kg=0.0)
    return kw


def with_values(base: PlantParams, vals: dict) -> PlantParams:
    """``base`` carrying the fitted quantities ``vals``, the drive totals split with base's per-kg parts."""
    m = float(base.load_mass)
    kw = sim_params(base, vals)
    tc, bs = vals["drive_torque_total"], vals["drive_slip_slope_total"]
    cm, bm = float(base.drive_torque_per_kg), float(base.drive_slip_slope_per_kg)
    # keep the base's per-kg parts unless the total is smaller than they alone give
    cm = cm if tc >= cm * m else tc / m
    bm = bm if bs >= bm * m else bs / m
    kw.update(drive_torque=tc - cm * m, drive_torque_per_kg=cm, drive_slip_slope=bs - bm * m,
              drive_slip_slope_per_kg=bm)
    sens = dataclasses.replace(base.sensors, torque_offset=vals["torque_offset"],
                               torque_clearance=max(vals["torque_clearance"], 0.0))
    return base.replace(sensors=sens, **kw)
