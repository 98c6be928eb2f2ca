"""Road presets (a brake on a vehicle's wheel) and road scenarios (surface, initial speed, mass).

Two presets (derivations in docs/road.md):

* ``vehicle``: a four-disc (eight-surface) scale-up of the paper's Table 1 brake, 420 N·m at
  8 A and 25 °C, on one wheel of a light two-wheeler (100 kg per wheel, r = 0.25 m); it locks
  the wheel on every surface (dry asphalt needs 287 N·m).
* ``rig``: the paper's own brake with the rig's measured actuator chain (``presets.get_params('rig')``,
  7.1 N·m at 8 A) on a rig-scale wheel (30 kg, r = 0.09 m = the paper's r_L): only snow and ice lock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import presets
from .plant.params import PlantParams, _positive
from .plant.road import SURFACE_NAMES, VehicleParams, surface
from .validation import check_number, check_period

ROAD_PRESET_NAMES = ("vehicle", "rig")


@dataclass(frozen=True)
class RoadSensors:
    """What a car measures, and how well (standard deviations; 0: ideal)."""

    wheel_speed_noise: float = 0.05  # rad/s, wheel-speed sensor (toothed ring) noise per sample
    accel_noise: float = 0.05  # m/s², longitudinal accelerometer noise per sample
    accel_bias: float = 0.05  # m/s², accelerometer bias, drawn once per episode (std)
    speed_scale_error: float = 0.03  # -, vehicle-speed estimate: scale error U(−e, e) per episode
    speed_noise: float = 0.1  # m/s, vehicle-speed estimate: white noise per sample

    def __post_init__(self) -> None:
        for f in ("wheel_speed_noise", "accel_noise", "accel_bias", "speed_scale_error", "speed_noise"):
            _positive(f"RoadSensors.{f}", getattr(self, f), allow_zero=True)


@dataclass(frozen=True)
class RoadPreset:
    """A brake on a wheel: the parameters, the suite's speeds and the sampler's ranges."""

    name: str
    brake: PlantParams  # the MR brake and its actuator chain
    vehicle: VehicleParams
    speeds: tuple[float, ...]  # m/s, initial speeds of the road suite
    speed_range: tuple[float, float]  # m/s, the random sampler's initial speeds
    mass_range: tuple[float, float]  # kg, the random sampler's vehicle mass share
    sensors: RoadSensors = field(default_factory=RoadSensors)
    v_stop: float = 0.5  # m/s, a stop ends here (ABS hands over to standstill below a few m/s)
    dt: float = 0.01  # s, control period
    substeps: int = 10  # -, Heun substeps per period (1 ms)

    def __post_init__(self) -> None:
        for nm in ("v_stop", "dt"):
            _positive(f"RoadPreset.{nm}", getattr(self, nm))
        if not self.speeds or min(self.speeds) <= self.v_stop:
            raise ValueError(f"RoadPreset.speeds must be above v_stop = {self.v_stop} m/s")
        for nm in ("speed_range", "mass_range"):
            lo, hi = getattr(self, nm)
            if not 0 < lo <= hi:
                raise ValueError(f"RoadPreset.{nm} must be 0 < low <= high, got {(lo, hi)}")

    @property
    def i_max(self) -> float:
        """A, the brake driver's current limit (the largest, if the brake's parameters are a batch)."""
        return float(np.max(self.brake.i_max))

    def with_mass(self, mass: float) -> "RoadPreset":
        return replace(self, vehicle=replace(self.vehicle, mass=mass))

    def with_period(self, dt: float) -> "RoadPreset":
        """This preset controlled every ``dt`` s (in (0, 0.1]), its internal step kept at or below
        the preset's (1 ms as shipped): the slip dynamics are stiff at low speed."""
        dt = check_period(dt)
        h = self.dt / self.substeps
        return replace(self, dt=dt, substeps=max(1, math.ceil(dt / h - 1e-9)))


# Vehicle-scale brake: Table 1's fluid, gap and field per ampere, radii 40 → 100 mm (r_i 10 →
# 40 mm, room for the hub), four discs = eight sheared surfaces: T_H(8 A) = 420 N·m, saturating
# at 751 N·m.  Actuator: a current-mode driver on a larger coil, dead time 5 ms (ECU + bus), lags
# 30 ms and 10 ms (assumed; docs/road.md).  Heat: 5 kg of steel (2.3 kJ/K), finned (0.2 K/W).
VEHICLE_BRAKE = PlantParams(n_surfaces=8, r_outer=0.10, r_inner=0.04, dead_time=0.005, tau_coil=0.03,
                            tau_mag=0.01, heat_capacity=2300.0, thermal_resistance=0.2)
VEHICLE = RoadPreset(
    name="vehicle", brake=VEHICLE_BRAKE,
    # light two-wheeler, 200 kg with rider, half of it on the braked wheel, 12-inch-class wheel
    vehicle=VehicleParams(mass=100.0, wheel_radius=0.25, wheel_inertia=0.30, relaxation_length=0.15,
                          rolling_resistance=0.015, drag_area=0.30, air_density=1.2),
    speeds=(8.0, 14.0, 20.0), speed_range=(6.0, 22.0), mass_range=(80.0, 120.0))

# Rig scale: the paper's brake (7.1 N·m at 8 A) with the rig's actuator and current sensor on a
# small wheel of r_L = 0.09 m (the paper's load radius): a 3 kg solid wheel (½ m r² = 0.012 kg·m²)
# plus the brake rotor and shaft (0.003 kg·m²).  Not the rig's 0.142 kg·m² shaft: with it the
# wheel's own deceleration would take 2.9 N·m and the brake could not reach peak slip even on
# snow.  10 m/s is 111 rad/s, below the rig's 127.5 rad/s.
_RIG_BRAKE = presets.get_params("rig")
RIG = RoadPreset(
    name="rig", brake=_RIG_BRAKE,
    vehicle=VehicleParams(mass=30.0, wheel_radius=0.09, wheel_inertia=0.015,
                          relaxation_length=0.05, rolling_resistance=0.015, drag_area=0.0),
    speeds=(4.0, 7.0, 10.0), speed_range=(3.0, 11.0), mass_range=(20.0, 40.0))

ROAD_PRESETS = {"vehicle": VEHICLE, "rig": RIG}


def get_road_preset(spec: "str | RoadPreset" = "vehicle") -> RoadPreset:
    """The named road preset (or ``spec`` itself); an unknown name is a one-line ValueError."""
    if isinstance(spec, RoadPreset):
        return spec
    try:
        return ROAD_PRESETS[spec]
    except (KeyError, TypeError):
        raise ValueError(f"unknown road preset {spec!r}; expected one of {', '.join(ROAD_PRESET_NAMES)}") from None


# -- scenarios ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoadScenario:
    """One stop: initial speed, the surfaces along the road and where they change, the mass."""

    name: str
    v0: float  # m/s, initial speed (free rolling, brake off)
    surfaces: tuple[str, ...]  # surface names along the road, from x = 0
    changes: tuple[float, ...] = ()  # m, positions where the next surface begins (increasing)
    mass: float | None = None  # kg, vehicle mass share (None: the preset's)

    def __post_init__(self) -> None:
        check_v0(self.v0)
        if not self.surfaces:
            raise ValueError(f"road scenario {self.name!r}: needs at least one surface")
        for s in self.surfaces:
            surface(s)
        if len(self.changes) != len(self.surfaces) - 1 or any(c <= 0 for c in self.changes) or any(
                b <= a for a, b in zip(self.changes, self.changes[1:])):
            raise ValueError(f"road scenario {self.name!r}: changes must be {len(self.surfaces) - 1} "
                             "increasing positions > 0 m")
        if self.mass is not None and not (math.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"road scenario {self.name!r}: mass must be > 0 kg, got {self.mass!r}")

    def surface_index(self, x: float) -> int:
        """Index into ``surfaces`` of the surface at position ``x`` m."""
        return int(np.searchsorted(self.changes, x, side="right"))

    def segments(self) -> list[tuple[float, str]]:
        """[(start position m, surface name)] along the road."""
        return list(zip((0.0,) + tuple(self.changes), self.surfaces))


def check_v0(v0: Any) -> float:
    """m/s, a valid initial speed (finite, 1..60 m/s); anything else is a one-line ValueError."""
    try:
        if isinstance(v0, bool):  # float(True) is 1.0: a flag is no speed
            raise TypeError
        v = float(v0)
    except (TypeError, ValueError):
        raise ValueError(f"v0 must be an initial speed in m/s, got {v0!r}") from None
    if not (math.isfinite(v) and 1.0 <= v <= 60.0):
        raise ValueError(f"v0 must be between 1 and 60 m/s, got {v0!r}")
    return v


#: Surface changes of the road suite: (first, second), the change at CHANGE_AT of the first
#: surface's ideal stopping distance, so every controller meets it mid-stop.
SURFACE_CHANGES = (("dry-asphalt", "ice"), ("wet-asphalt", "snow"), ("ice", "dry-asphalt"))
CHANGE_AT = 0.4


def change_scenario(first: str, second: str, v0: float, preset: RoadPreset, at: float = CHANGE_AT,
                    mass: float | None = None) -> RoadScenario:
    """``first`` changing to ``second`` at ``at`` × the ideal stopping distance on ``first``."""
    from .road_bound import ideal_stop

    d = ideal_stop(RoadScenario("tmp", v0, (first,), (), mass), preset).distance
    return RoadScenario(f"{first}>{second}-{v0:g}", v0, (first, second), (at * d,), mass)


def road_suite(preset: "str | RoadPreset" = "vehicle") -> list[RoadScenario]:
    """Every surface at the preset's three speeds, then the three surface changes at the middle speed."""
    p = get_road_preset(preset)
    out = [RoadScenario(f"{s}-{v:g}", v, (s,)) for s in SURFACE_NAMES for v in p.speeds]
    mid = p.speeds[len(p.speeds) // 2]
    return out + [change_scenario(a, b, mid, p) for a, b in SURFACE_CHANGES]


def is_road_stops(spec: str) -> bool:
    """Whether ``--suite spec`` asks for road stops: ``road``, or road-stop names (``snow-14``,
    ``dry-asphalt>ice-14``, comma-separated), each judged by its surface part alone, so a bad speed
    still reaches ``road_scenario``'s error."""
    if spec == "road":
        return True
    for name in str(spec).split(","):
        name = name.strip()
        head = name.rpartition("-")[0]
        if not _surfaces_only(head) and not _surfaces_only(name):  # a bare surface: road_scenario names the missing v0
            return False
    return True


def _surfaces_only(text: str) -> bool:
    """``text`` is one surface name or ``FIRST>SECOND``."""
    return bool(text) and all(part in SURFACE_NAMES for part in text.split(">"))


def road_stops(spec: str, preset: "str | RoadPreset" = "vehicle") -> list[RoadScenario]:
    """The stops of ``--suite spec`` (``is_road_stops``): the whole suite for ``road``, else the named ones."""
    if spec == "road":
        return road_suite(preset)
    return [road_scenario(name.strip(), preset) for name in spec.split(",")]


@dataclass(frozen=True)
class RoadSampler:
    """Random stops: a surface (uniform over the six), with probability ``change_prob`` a second
    one starting at U(0.1, 0.7) of the first's ideal distance; v0 and mass uniform in the preset's ranges.

    With probability ``low_start_share`` a stop starts instead at v0 ~ U(``low_start_v``, the
    preset's lowest speed): the end of a stop, which training stops cut after a few seconds never
    reach on a low-friction surface (an ice stop from 6 m/s loses ~2.5 m/s in 5 s), so the policy
    sees the last metres of such stops too.  0 (the default) draws exactly as before.
    """

    change_prob: float = 0.3  # -, share of stops with a surface change
    low_start_share: float = 0.0  # -, share of stops that start below the preset's speed range
    low_start_v: float = 1.5  # m/s, the lowest such start

    def __post_init__(self) -> None:
        for name in ("change_prob", "low_start_share"):
            check_number(f"RoadSampler.{name}", getattr(self, name), 0.0, 1.0)
        check_number("RoadSampler.low_start_v", self.low_start_v, 0.0, lo_open=True, unit="m/s")

    def sample(self, rng: np.random.Generator, preset: RoadPreset) -> RoadScenario:
        v0 = float(rng.uniform(*preset.speed_range))
        if self.low_start_share and rng.random() < self.low_start_share:
            if not self.low_start_v < preset.speed_range[0]:
                raise ValueError(f"RoadSampler.low_start_v = {self.low_start_v} m/s must be below the preset's "
                                 f"lowest speed {preset.speed_range[0]} m/s")
            v0 = float(rng.uniform(self.low_start_v, preset.speed_range[0]))
        mass = float(rng.uniform(*preset.mass_range))
        a = SURFACE_NAMES[int(rng.integers(len(SURFACE_NAMES)))]
        if rng.random() < self.change_prob:
            b = SURFACE_NAMES[int(rng.integers(len(SURFACE_NAMES)))]
            at = float(rng.uniform(0.1, 0.7))
            sc = change_scenario(a, b, v0, preset, at, mass) if b != a else RoadScenario("", v0, (a,), (), mass)
        else:
            sc = RoadScenario("", v0, (a,), (), mass)
        return replace(sc, name=f"random:{'>'.join(sc.surfaces)}-{v0:.1f}-{mass:.0f}kg")


def resolve_road_scenario(surface_spec: Any, v0: Any, preset: RoadPreset) -> "RoadScenario | None":
    """The fixed scenario for env kwargs ``surface``/``v0`` (None: ``random``, drawn per episode);
    ``surface`` may name a change, ``FIRST>SECOND``, placed as in the suite (``road_scenario``)."""
    if isinstance(surface_spec, RoadScenario):
        return surface_spec
    if surface_spec == "random":
        if v0 is not None:
            check_v0(v0)
        return None
    v = preset.speeds[len(preset.speeds) // 2] if v0 is None else check_v0(v0)
    if isinstance(surface_spec, str) and ">" in surface_spec:  # FIRST>SECOND: the change of the suite's stops
        return road_scenario(f"{surface_spec}-{v:g}", preset)
    surface(surface_spec)
    return RoadScenario(f"{surface_spec}-{v:g}", v, (surface_spec,))


def road_scenario(name: str, preset: "str | RoadPreset" = "vehicle") -> RoadScenario:
    """The road scenario named like the suite's stops: ``SURFACE-V0`` (``snow-14``: snow from 14 m/s)
    or ``FIRST>SECOND-V0`` (the change at ``CHANGE_AT`` of the first surface's ideal distance).

    Any surface and any v0 in 1..60 m/s, not only the suite's; a bad name is a one-line ValueError.
    """
    p = get_road_preset(preset)
    if _surfaces_only(str(name)):
        raise ValueError(f"road scenario {name!r}: no initial speed; name it {name}-{p.speeds[1]:g} "
                         "(v0 in m/s)")
    head, sep, tail = str(name).rpartition("-")
    if not sep or not head:
        raise ValueError(f"road scenario {name!r}: expected SURFACE-V0 or FIRST>SECOND-V0 "
                         f"(e.g. dry-asphalt-{p.speeds[1]:g}, wet-asphalt>snow-{p.speeds[1]:g}), v0 in m/s")
    try:
        v0 = float(tail)
    except ValueError:
        raise ValueError(f"road scenario {name!r}: the initial speed {tail!r} after the last '-' is not a number "
                         "(expected SURFACE-V0, v0 in m/s)") from None
    names = head.split(">")
    if len(names) > 2:
        raise ValueError(f"road scenario {name!r}: at most one surface change (FIRST>SECOND-V0)")
    try:
        check_v0(v0)
        for s in names:
            surface(s)
    except ValueError as e:
        raise ValueError(f"road scenario {name!r}: {str(e).split(' (or ')[0]}") from None
    if len(names) == 2:
        if names[0] == names[1]:  # no change: the one-surface stop is what was meant, or a typo
            raise ValueError(f"road scenario {name!r}: a change needs two different surfaces "
                             f"(for one surface: {names[0]}-{v0:g})")
        return change_scenario(names[0], names[1], v0, p)
    return RoadScenario(f"{head}-{v0:g}", v0, (head,))
