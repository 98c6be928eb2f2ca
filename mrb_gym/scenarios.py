"""Test scenarios: the paper's six sudden-braking tests, a seeded random sampler, multi-step profiles.

A scenario fixes the initial speed (which is also the motor drive's set speed), a
piecewise-constant target-speed profile, the steel load and the duration.  Every target lies
below the initial speed (the brake can only slow the wheel; the drive cannot push it past its
free-running speed), the duration is at most ``MAX_DURATION`` s, and ``overrides`` name
numeric ``PlantParams`` fields with valid values; a scenario file must state ``load_mass`` and
``duration`` (the dataclass defaults, 10 kg and 20 s, are for code).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import read_json
from .validation import check_file_name, check_int, check_keys, nearest

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
#: s, longest scenario: the rig's 1-hour soak; 360 000 steps at 100 Hz (traces are preallocated:
#: 29 MB), where 1e9 s would ask for 745 GiB.
MAX_DURATION = 3600.0
#: scenarios in one random suite
MAX_EPISODES = 10_000
#: PlantParams fields a scenario may not override: set from the scenario itself (load_mass,
#: drive_speed from omega0) or not numbers.
_NOT_OVERRIDABLE = ("load_mass", "drive_speed", "sensors", "field_model", "table_current", "table_torque")


def check_overrides(overrides: "tuple | dict", where: str = "scenario") -> tuple:
    """Sorted ``(field, value)`` pairs of PlantParams overrides, each a numeric field with a
valid value (checked on the default parameters); ValueError naming the field otherwise."""
    if not overrides:  # the common case (every sampled scenario): nothing to check, nothing imported
        return ()
    from dataclasses import fields

    from .plant.params import PlantParams

    pairs = dict(overrides)
    valid = sorted(f.name for f in fields(PlantParams) if f.name not in _NOT_OVERRIDABLE)
    out = []
    for k, v in pairs.items():
        if k in _NOT_OVERRIDABLE:
            raise ValueError(f"{where}: override {k!r} is not allowed (set 'load_mass' and 'omega0' in the "
                             "scenario, sensors and field model in a parameter file)")
        if k not in valid:
            raise ValueError(f"{where}: unknown override {k!r}{nearest(str(k), valid)}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: override {k!r} must be a finite number, got {v!r}")
        out.append((str(k), float(v)))
    out.sort()
    try:
        PlantParams(**dict(out))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: override {str(e).splitlines()[0]}") from None
    return tuple(out)


@dataclass(frozen=True)
class Scenario:
    """One test.  ``targets[j]`` (rad/s) holds from ``times[j]`` (s) until the next time."""

    name: str
    omega0: float  # rad/s, initial wheel speed = motor drive set speed
    times: tuple[float, ...]  # s, switching instants of the target profile, times[0] = 0
    targets: tuple[float, ...]  # rad/s, target speed after each switching instant
    load_mass: float = 10.0  # kg
    duration: float = 20.0  # s
    overrides: tuple = ()  # (name, value) pairs of PlantParams overrides

    def __post_init__(self) -> None:
        where = f"scenario {self.name!r}"
        check_file_name(self.name, "scenario name")  # it names the scenario's plot file
        if len(self.times) != len(self.targets) or not self.times:
            raise ValueError(f"{where}: times and targets must be non-empty and of equal length")
        if self.times[0] != 0.0 or any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"{where}: times must start at 0 and increase")
        vals = (self.omega0, self.load_mass, self.duration, *self.targets)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            raise ValueError(f"{where}: speeds, load and duration must be finite numbers")
        if self.omega0 <= 0 or any(t < 0 for t in self.targets):
            raise ValueError(f"{where}: omega0 must be > 0 and targets >= 0 rad/s")
        if self.load_mass < 0 or self.duration <= 0:
            raise ValueError(f"{where}: load_mass must be >= 0 kg and duration > 0 s")
        if self.duration > MAX_DURATION:
            raise ValueError(f"{where}: duration must be in (0, {MAX_DURATION:g}] s, got {self.duration:g} s")
        if self.times[-1] >= self.duration:
            raise ValueError(f"{where}: the last target switch at {self.times[-1]:g} s is not before "
                             f"the end ({self.duration:g} s)")
        high = [w for w in self.targets if w >= self.omega0]
        if high:
            raise ValueError(f"{where}: targets must be below omega0 = {self.omega0:g} rad/s (a braking "
                             f"test; the drive cannot exceed its free-running speed), got {high[0]:g} rad/s")
        object.__setattr__(self, "overrides", check_overrides(self.overrides, where))

    @classmethod
    def _checked_by_sampler(cls, name: str, omega0: float, times: tuple, targets: tuple, load_mass: float,
                            duration: float) -> "Scenario":
        """A test ``RandomScenarioSampler.sample_many`` drew, built without ``__post_init__``: the
        sampler's checked ranges make it valid (the checks took ~8 µs a test)."""
        sc = object.__new__(cls)
        sc.__dict__.update(name=name, omega0=omega0, times=times, targets=targets, load_mass=load_mass,
                           duration=duration, overrides=())  # (frozen: the fields are set past __setattr__)
        return sc

    def target_at(self, t: float) -> float:
        """rad/s, the target at time ``t`` s."""
        j = int(np.searchsorted(self.times, t, side="right")) - 1
        return self.targets[max(j, 0)]

    @property
    def final_target(self) -> float:
        return self.targets[-1]

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"name": self.name, "omega0": self.omega0, "load_mass": self.load_mass,
                             "duration": self.duration}
        if len(self.targets) == 1:
            d["target"] = self.targets[0]
        else:
            d["profile"] = [[t, w] for t, w in zip(self.times, self.targets)]
        if self.overrides:
            d["overrides"] = dict(self.overrides)
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "scenario") -> "Scenario":
        if not isinstance(d, dict):
            raise ValueError(f"{where}: a scenario must be a JSON object")
        known = {"name", "omega0", "target", "profile", "load_mass", "duration", "overrides"}
        check_keys(where, d, known)
        for k in ("omega0", "target", "load_mass", "duration"):
            v = d.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{where}: {k!r} must be a number, got {v!r}")
        if not isinstance(d["name"], str):
            raise ValueError(f"{where}: 'name' must be a string, got {d['name']!r}")
        need = "a scenario file states name, omega0 rad/s, a target or profile, load_mass kg and duration s"
        for k in ("name", "omega0"):
            if k not in d:
                raise ValueError(f"{where}: missing key {k!r} ({need})")
        if ("target" in d) == ("profile" in d):
            raise ValueError(f"{where}: give exactly one of 'target' (rad/s) or 'profile' ([[t s, rad/s], ...])")
        for k in ("load_mass", "duration"):
            if k not in d:
                raise ValueError(f"{where}: missing key {k!r} ({need})")
        try:
            if "target" in d:
                times, targets = (0.0,), (float(d["target"]),)
            else:
                prof = d["profile"]
                times = tuple(float(p[0]) for p in prof)
                targets = tuple(float(p[1]) for p in prof)
            ov = d.get("overrides", {})
            if not isinstance(ov, dict):
                raise ValueError("'overrides' must be an object")
            return cls(d["name"], float(d["omega0"]), times, targets, float(d["load_mass"]),
                       float(d["duration"]), check_overrides(ov, where))
        except (TypeError, IndexError, KeyError) as e:
            raise ValueError(f"{where}: malformed value ({e})") from None


# The paper's printed targets (rad/s) for 300, 500 and 700 rpm, kept as printed.
_PAPER_TARGETS = {300: 31.42, 500: 52.37, 700: 73.31}


def _paper(load: float, rpm: int) -> Scenario:
    return Scenario(f"paper-{load:g}kg-{rpm}rpm", 127.5, (0.0,), (_PAPER_TARGETS[rpm],), load, 20.0)


#: The paper's six sudden-braking tests: 127.5 rad/s to 31.42 / 52.37 / 73.31 rad/s at 10 / 15 kg.
PAPER_TESTS: dict[str, Scenario] = {s.name: s for s in
                                    (_paper(m, r) for m in (10.0, 15.0) for r in (300, 500, 700))}

#: Paper's Tables 2 and 3: (RMS speed rad/s, RMS torque N·m), simulation and experiment columns.
PAPER_TABLES = {
    "paper-10kg-300rpm": {"sim": (31.57, 3.386), "exp": (31.93, 3.184)},
    "paper-10kg-500rpm": {"sim": (52.52, 2.903), "exp": (52.31, 3.071)},
    "paper-10kg-700rpm": {"sim": (73.48, 2.668), "exp": (70.05, 2.829)},
    "paper-15kg-300rpm": {"sim": (30.56, 3.738), "exp": (29.67, 3.896)},
    "paper-15kg-500rpm": {"sim": (52.54, 3.452), "exp": (53.68, 3.567)},
    "paper-15kg-700rpm": {"sim": (73.46, 3.070), "exp": (72.92, 2.955)},
}


#: ``RandomScenarioSampler.load_distribution`` values.
LOAD_DISTRIBUTIONS = ("uniform", "log-uniform")


@dataclass(frozen=True)
class RandomScenarioSampler:
    """Seeded sampler of sudden-braking tests beyond the paper's six (for training and suites)."""

    omega0_range: tuple[float, float] = (80.0, 140.0)  # rad/s
    target_frac_range: tuple[float, float] = (0.2, 0.7)  # target as a fraction of omega0
    load_range: tuple[float, float] = (5.0, 20.0)  # kg
    duration: float = 20.0  # s
    multistep_prob: float = 0.0  # chance of a multi-step profile instead of a single step
    max_steps: int = 3
    # "uniform" in load_range, or "log-uniform" (uniform in log m: as many 5-10 kg draws as 10-20
    # kg ones, where uniform gives a third; the light loads dip most, docs/training.md round 9)
    load_distribution: str = "uniform"

    def __post_init__(self) -> None:
        if self.load_distribution not in LOAD_DISTRIBUTIONS:
            raise ValueError(f"load_distribution must be one of {list(LOAD_DISTRIBUTIONS)}, "
                             f"got {self.load_distribution!r}")
        lo, hi = self.load_range
        if not 0.0 < lo <= hi:
            raise ValueError(f"load_range must be 0 < low <= high (kg), got {self.load_range!r}")
        # the ranges make every draw a valid Scenario (sample_many builds its tests unchecked)
        lo, hi = self.omega0_range
        if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0.0 < lo <= hi < math.inf):
            raise ValueError(f"omega0_range must be 0 < low <= high (rad/s), got {self.omega0_range!r}")
        lo, hi = self.target_frac_range
        if not 0.0 <= lo <= hi < 1.0:
            raise ValueError(f"target_frac_range must be 0 <= low <= high < 1 (of omega0), got {self.target_frac_range!r}")
        if not 0.0 < self.duration <= MAX_DURATION:
            raise ValueError(f"duration must be in (0, {MAX_DURATION:g}] s, got {self.duration!r}")
        if not (0.0 <= self.multistep_prob <= 1.0 and isinstance(self.max_steps, int) and self.max_steps >= 2):
            raise ValueError(f"multistep_prob must be in [0, 1] and max_steps an int >= 2, got "
                             f"{self.multistep_prob!r}, {self.max_steps!r}")
        if self.multistep_prob > 0 and self.duration <= 8.0:
            raise ValueError(f"a multi-step profile switches in (4, duration - 4) s: duration must be > 8 s, "
                             f"got {self.duration!r}")

    def sample(self, rng: np.random.Generator, name: str = "random") -> Scenario:
        w0 = float(rng.uniform(*self.omega0_range))
        if self.load_distribution == "log-uniform":
            load = float(np.exp(rng.uniform(*np.log(self.load_range))))
        else:
            load = float(rng.uniform(*self.load_range))
        if rng.uniform() < self.multistep_prob:
            k = int(rng.integers(2, self.max_steps + 1))
            times = (0.0,) + tuple(sorted(float(t) for t in rng.uniform(4.0, self.duration - 4.0, k - 1)))
            fr = np.sort(rng.uniform(*self.target_frac_range, k))[::-1]  # braking: descending steps
            targets = tuple(float(round(f * w0, 3)) for f in fr)
        else:
            times, targets = (0.0,), (float(round(rng.uniform(*self.target_frac_range) * w0, 3)),)
        return Scenario(name, round(w0, 3), times, targets, round(load, 3), self.duration)

    def sample_many(self, rng: np.random.Generator, m: int, name: str = "random") -> list[Scenario]:
        """``m`` tests from the distribution ``sample`` draws from, each quantity drawn for all m at
        once (a batch's episodes drawn ahead: one at a time a test took ~21 µs, mostly the
        generator's per-call cost).  Not the numbers of m ``sample`` calls: the draws come in another order."""
        w0 = rng.uniform(*self.omega0_range, m)
        if self.load_distribution == "log-uniform":
            load = np.exp(rng.uniform(*np.log(self.load_range), m))
        else:
            load = rng.uniform(*self.load_range, m)
        multi = (rng.uniform(size=m) < self.multistep_prob).tolist()
        k = rng.integers(2, self.max_steps + 1, m).tolist()
        cuts = rng.uniform(4.0, self.duration - 4.0, (m, self.max_steps - 1)).tolist()
        fr = rng.uniform(*self.target_frac_range, (m, self.max_steps))
        single = np.round(fr[:, 0] * w0, 3).tolist()  # (rounded as arrays: numpy's rounding, not round()'s)
        fr, w0r, load, w0 = fr.tolist(), np.round(w0, 3).tolist(), np.round(load, 3).tolist(), w0.tolist()
        out = []
        for j in range(m):
            if multi[j]:  # a k-step test: its own k − 1 switch times, sorted, and k fractions, descending
                times = (0.0,) + tuple(sorted(cuts[j][:k[j] - 1]))
                if len(set(times)) < len(times):  # two equal switch times (a ~2^-52 chance): one more draw
                    out.append(self.sample(rng, name))
                    continue
                targets = tuple(round(f * w0[j], 3) for f in sorted(fr[j][:k[j]], reverse=True))
            else:
                times, targets = (0.0,), (single[j],)
            if targets[0] < w0r[j]:  # what the ranges leave to chance (a fraction within 5e-4 rad/s of 1)
                out.append(Scenario._checked_by_sampler(name, w0r[j], times, targets, load[j], self.duration))
            else:
                out.append(Scenario(name, w0r[j], times, targets, load[j], self.duration))  # raises, naming it
        return out


def suite(rng_seed: int, episodes: int, sampler: RandomScenarioSampler | None = None) -> list[Scenario]:
    """A fixed, seeded suite of random scenarios."""
    rng = np.random.default_rng(rng_seed)
    s = sampler or RandomScenarioSampler()
    return [s.sample(rng, name=f"random-{rng_seed}-{k:03d}") for k in range(episodes)]


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Scenarios from a JSON file: one object or a list of objects (see README)."""
    p = Path(path)
    data = read_json(p, "scenario")
    items = data if isinstance(data, list) else [data]
    if not items:
        raise ValueError(f"{p}: no scenarios in file")
    return [Scenario.from_dict(d, where=f"{p}[{k}]") for k, d in enumerate(items)]


#: Suite names besides the paper-test names and scenario files: the sampler names of the env.
SUITES = ("paper", "random")


def resolve_suite(spec: str, seed: int = 0, episodes: int = 10, what: str = "suite") -> list[Scenario]:
    """The one scenario lookup: ``paper`` (the six tests), ``random`` (``episodes`` seeded draws,
    ``suite(seed, episodes)``), a paper-test name, or a scenario JSON file; ``what`` names the
    thing looked up in the error.

    Raises
    ------
    ValueError
        One line: an unknown name, a bad episode count, a missing or malformed file.
    """
    if spec == "paper":
        return list(PAPER_TESTS.values())
    if spec == "random":
        check_int("--episodes", episodes, 1, MAX_EPISODES)
        check_int("--seed", seed, 0)  # numpy's seeding refuses negative seeds
        return suite(seed, episodes)
    if spec in PAPER_TESTS:
        return [PAPER_TESTS[spec]]
    if not spec.endswith(".json") and not Path(spec).exists():
        names = "" if what == "scenario" else "paper, random, "
        raise ValueError(f"unknown {what} {spec!r}; expected {names}one of {sorted(PAPER_TESTS)} or a .json file")
    try:
        return load_scenarios(spec)
    except OSError as e:
        raise ValueError(f"{spec}: cannot read the scenario file ({e.strerror})") from None
    except ValueError as e:
        raise ValueError(f"malformed scenario file: {e}") from None


def resolve_one(spec: str, who: str = "the rig") -> Scenario:
    """One scenario (a paper-test name or a one-scenario file) for ``who``, through ``resolve_suite``."""
    if spec in SUITES:
        raise ValueError(f"{who} runs one scenario; {spec!r} is a suite (name one of {sorted(PAPER_TESTS)})")
    sc = resolve_suite(spec, what="scenario")
    if len(sc) != 1:
        raise ValueError(f"{spec}: {who} runs one scenario; the file holds {len(sc)}")
    return sc[0]


def resolve(spec: "str | Scenario") -> Scenario | None:
    """A named paper test, a Scenario, or None for the sampler names ('paper', 'random', 'multistep')."""
    if isinstance(spec, Scenario):
        return spec
    if spec in SUITES + ("multistep",):
        return None
    if not isinstance(spec, str):
        raise ValueError(f"unknown scenario {spec!r}; expected a name, a .json file or a Scenario")
    return resolve_one(spec, "an env")
