"""Plant parameters of the MR-brake test rig, in SI units.

Every field may be a Python float (one plant) or a numpy array of shape (n,)
(a batch of plants, e.g. under domain randomization); the step function
broadcasts either way.  Defaults are the paper's Table 1 wherever those values
are physically usable; each departure is listed in ``DEPARTURES`` and in the README.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Union

import numpy as np
from numpy.typing import NDArray

Scalar = Union[float, NDArray[np.float64]]

# Geometry of Table 1 used by the field and viscous torque terms.
GRAVITY = 9.81  # m/s^2

# Fig. 4 of the paper: one torque characteristic per speed band, 200..1200 rpm, 200 rpm steps.
TABLE_BANDS_RPM = (200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0)


def _positive(name: str, value: Any, allow_zero: bool = False) -> None:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} must be a number, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"parameter {name} must be finite, got {value!r}")
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"parameter {name} must be {rel}, got {value!r}")


@dataclass(frozen=True)
class SensorParams:
    """What the rig's sensors add to the true signals (all zero: ideal sensors)."""

    speed_quant: float = 0.0  # rad/s, speed sensor resolution (0: none)
    speed_noise: float = 0.0  # rad/s, std of additive speed noise
    torque_arm: float = 0.238  # m, load-cell lever arm (paper: 238 mm)
    torque_clearance: float = 0.0  # N·m, dead band of the load-cell joint clearance
    torque_noise: float = 0.0  # N·m, std of load-cell noise (referred to torque)
    torque_offset: float = 0.0  # N·m, load-cell zero offset
    current_noise: float = 0.0  # A, std of coil-current sensor noise

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "torque_offset":
                _finite("SensorParams.torque_offset", self.torque_offset)
            else:
                _positive(f.name, getattr(self, f.name), allow_zero=f.name != "torque_arm")


def _finite(name: str, value: Any) -> None:
    if not np.all(np.isfinite(np.asarray(value, dtype=float))):
        raise ValueError(f"{name} must be finite, got {value!r}")


def _table_of(p: "PlantParams") -> tuple:
    """Fig. 4's table of ``p`` as float arrays (current A, torque N·m per speed band), or (None, None)
    without the table model: converted once, not at every step (shared: read, never written; writable
    arrays, as numba dispatches those ~0.3 µs faster than read-only ones)."""
    if p.field_model != "table":
        return (None, None)
    return np.array(p.table_current, dtype=float), np.array(p.table_torque, dtype=float)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of one rig (or, with array fields, a batch of rigs).

    Symbols follow the paper where it has one.  Units are in the comments.
    """

    # --- mechanics -------------------------------------------------------
    inertia: Scalar = 0.35  # kg·m², J_all (paper: 0.35 at 10 kg, 0.454 at 15 kg)
    load_mass: Scalar = 10.0  # kg, steel load on the shaft (enters the belt traction)
    bearing_viscous: Scalar = 2.0e-4  # N·m·s/rad per bearing, c (paper's 0.08 is unusable, see notes)
    n_bearings: int = 4  # -, pillow bearings (T_c = 4 c ω)
    bearing_coulomb: Scalar = 0.02  # N·m, total bearing Coulomb friction
    # --- drive: motor through the V-belt ----------------------------------
    # T_drive = sign(x) min(k_s |x|, T_c + c_m m + (b_c + b_m m) |x|),  x = ω_nl − ω
    # (belt traction: friction grows with slip and with the normal force the load's weight adds)
    drive_speed: Scalar = 127.5  # rad/s, ω_nl, no-load shaft speed set on the motor drive (1200 rpm)
    drive_stiffness: Scalar = 2.0  # N·m/(rad/s), k_s, motor slope near no-load speed
    drive_torque: Scalar = 1.5  # N·m, T_c, traction limit at zero slip (no load mass)
    drive_torque_per_kg: Scalar = 0.02  # N·m/kg, c_m, traction added by the load's weight
    drive_slip_slope: Scalar = 0.017  # N·m/(rad/s), b_c, traction rise with belt slip
    drive_slip_slope_per_kg: Scalar = 0.0  # N·m/(rad/s)/kg, b_m, slip slope added per kg of load
    # --- MR brake: Table 1 geometry ----------------------------------------
    n_surfaces: int = 2  # -, N
    gap: Scalar = 0.0025  # m, h
    alpha_i: Scalar = 12500.0  # 1/m, α_i: field strength per ampere, H = α_i i
    r_outer: Scalar = 0.04  # m, r_o
    r_inner: Scalar = 0.01  # m, r_i
    r_load: Scalar = 0.09  # m, r_L (kept for reference; the load adds inertia, not torque)
    viscosity: Scalar = 0.1  # Pa·s, μ_p (Table 1: 0.1-1; MRF-132 off-state ~0.1)
    # yield stress τ_y = tau_sat tanh(k_H α_i m) (Carlson's MRF-132DG fit)
    tau_sat: Scalar = 47880.0  # Pa, saturation yield stress (271700 φ^1.5239, φ = 0.32)
    k_field: Scalar = 6.33e-6  # m/A, k_H, tanh argument per unit H
    # --- actuator chain: command -> driver -> dead time -> coil -> magnetics
    i_max: Scalar = 8.0  # A, driver limit (our assumption; the paper gives none); commands clip to [0, i_max]
    dead_time: Scalar = 0.0  # s, τ_d, transport/computation delay
    tau_coil: Scalar = 0.01  # s, τ_i, coil current lag (L/R with the driver)
    tau_mag: Scalar = 0.005  # s, τ_m, magnetic (eddy current) lag
    # --- thermal ---------------------------------------------------------
    heat_capacity: Scalar = 800.0  # J/K, brake body + fluid
    thermal_resistance: Scalar = 0.5  # K/W, to ambient
    theta_ambient: Scalar = 25.0  # °C
    theta_ref: Scalar = 25.0  # °C, temperature at which tau_sat holds
    derate_per_k: Scalar = 0.002  # 1/K, yield-stress loss per kelvin above theta_ref
    # --- field model -----------------------------------------------------
    # "yield": tau_y from the tanh curve; "table": Fig. 4 per-speed-band torque tables
    field_model: str = "yield"
    table_current: tuple = ()  # A, current grid of the Fig. 4 tables
    table_torque: tuple = ()  # N·m, one row per TABLE_BANDS_RPM band
    sensors: SensorParams = field(default_factory=SensorParams)

    def __post_init__(self) -> None:
        for name in ("inertia", "gap", "alpha_i", "r_outer", "r_inner", "tau_sat", "k_field",
                     "i_max", "tau_coil", "tau_mag", "heat_capacity", "thermal_resistance",
                     "drive_stiffness"):
            _positive(name, getattr(self, name))
        for name in ("load_mass", "bearing_viscous", "bearing_coulomb", "drive_torque",
                     "drive_torque_per_kg", "drive_slip_slope", "drive_slip_slope_per_kg", "viscosity", "dead_time",
                     "derate_per_k", "r_load", "drive_speed"):
            _positive(name, getattr(self, name), allow_zero=True)
        for name in ("theta_ambient", "theta_ref"):
            _finite(f"PlantParams.{name}", getattr(self, name))
        if int(self.n_surfaces) < 1 or int(self.n_bearings) < 0:
            raise ValueError("PlantParams.n_surfaces must be >= 1 and n_bearings >= 0")
        if np.any(np.asarray(self.r_inner) >= np.asarray(self.r_outer)):
            raise ValueError("PlantParams.r_inner must be smaller than r_outer")
        if self.field_model not in ("yield", "table"):
            raise ValueError(f"PlantParams.field_model must be 'yield' or 'table', got {self.field_model!r}")
        table = _table_of(self)  # the step reads these every period
        if self.field_model == "table":
            cur, tab = table
            if cur.ndim != 1 or cur.size < 2 or np.any(np.diff(cur) <= 0):
                raise ValueError("PlantParams.table_current must be an increasing grid of >= 2 currents")
            if tab.shape != (len(TABLE_BANDS_RPM), cur.size) or not np.all(np.isfinite(tab)):
                raise ValueError(f"PlantParams.table_torque must have shape ({len(TABLE_BANDS_RPM)}, {cur.size})")
        if not isinstance(self.sensors, SensorParams):
            raise ValueError("PlantParams.sensors must be a SensorParams")
        # all-float parameters are immutable, so the step function may cache derived constants
        scalar = not any(isinstance(getattr(self, f.name), np.ndarray) for f in fields(self))
        object.__setattr__(self, "_scalar", scalar)
        object.__setattr__(self, "_cache", {})
        object.__setattr__(self, "_table", table)

    # -- derived geometry (pure functions of the fields) -------------------
    @property
    def field_gain(self) -> Scalar:
        """N·m/Pa: T_H = field_gain · τ_y, the Bingham disc integral (2π/3) N (r_o³ − r_i³)."""
        return (2.0 * math.pi / 3.0) * self.n_surfaces * (self.r_outer**3 - self.r_inner**3)

    @property
    def viscous_gain(self) -> Scalar:
        """N·m·s/rad: T_μ = viscous_gain · ω (Eq. 7)."""
        return math.pi / (2.0 * self.gap) * self.n_surfaces * self.viscosity * (self.r_outer**4 - self.r_inner**4)

    def replace(self, **changes: Any) -> "PlantParams":
        return dataclasses.replace(self, **changes)

    def _replace_unchecked(self, **changes: Any) -> "PlantParams":
        """``replace`` without validation, for batches built inside the envs from values that
        are validated already (nominal parameters times randomization factors in (0, 2))."""
        q = object.__new__(PlantParams)
        q.__dict__.update(self.__dict__)
        q.__dict__.update(changes)
        q.__dict__["_scalar"] = not any(isinstance(v, np.ndarray) for v in q.__dict__.values())
        q.__dict__["_cache"] = {}
        if changes.keys() & {"field_model", "table_current", "table_torque"}:
            q.__dict__["_table"] = _table_of(q)
        return q

    # -- (de)serialisation: a parameter file loads wherever a preset does ---
    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "sensors":
                v = {g.name: float(getattr(v, g.name)) for g in fields(v)}
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = [list(r) if isinstance(r, (tuple, list)) else r for r in v]
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str = "parameters") -> "PlantParams":
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a JSON object of plant parameters")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names - {"_meta"})
        if unknown:
            raise ValueError(f"{source}: unknown plant parameter(s) {unknown}")
        kw = {k: v for k, v in data.items() if k in names}
        if "sensors" in kw:
            s = kw["sensors"]
            snames = {f.name for f in fields(SensorParams)}
            if not isinstance(s, dict) or set(s) - snames:
                raise ValueError(f"{source}: 'sensors' must be an object with fields {sorted(snames)}")
            kw["sensors"] = SensorParams(**{k: float(v) for k, v in s.items()})
        for k in ("table_current",):
            if k in kw:
                kw[k] = tuple(float(x) for x in kw[k])
        if "table_torque" in kw:
            kw["table_torque"] = tuple(tuple(float(x) for x in row) for row in kw["table_torque"])
        for k, v in list(kw.items()):
            if k in ("sensors", "field_model", "table_current", "table_torque"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{source}: parameter {k!r} must be a number, got {v!r}")
        return cls(**kw)

    def save(self, path: str | Path, meta: dict | None = None) -> None:
        d = self.to_dict()
        if meta:
            d["_meta"] = meta
        Path(path).write_text(json.dumps(d, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "PlantParams":
        from ..fileio import read_json

        return cls.from_dict(read_json(path, "parameter"), source=str(path))


def inertia_for_load(mass: Scalar) -> Scalar:
    """kg·m²: J_all as a line through the paper's (10 kg, 0.35) and (15 kg, 0.454)."""
    m = mass if isinstance(mass, np.ndarray) else float(mass)
    return 0.35 + (0.454 - 0.35) / 5.0 * (m - 10.0)


def stack_params(plist: list[PlantParams]) -> PlantParams:
    """One PlantParams whose numeric fields are arrays of shape (n,), for a batch of plants."""
    base = plist[0]
    kw = {}
    for f in fields(PlantParams):
        vals = [getattr(p, f.name) for p in plist]
        if f.name in ("field_model", "table_current", "table_torque", "sensors", "n_surfaces", "n_bearings"):
            if any(v != vals[0] for v in vals[1:]):
                raise ValueError(f"stack_params: field {f.name} must be equal across the batch")
            kw[f.name] = vals[0]
        else:
            arr = np.asarray(vals, dtype=float)
            kw[f.name] = arr if np.any(arr != arr[0]) else float(arr[0])
    return dataclasses.replace(base, **kw)
