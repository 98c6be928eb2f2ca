"""The composition every env shares: plant step → sensors → reference → reward → termination.

``BatchSim`` runs n plants in lock-step.  With ``scalar=True`` the state is held in Python
floats (n = 1), which is what makes the single env fast; otherwise fields are arrays of
shape (n,).  The physics is ``mrb_gym.plant.dynamics.step`` in both cases.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Sequence

import numpy as np
from numba import njit

from .. import presets
from ..plant import dynamics
from ..plant.params import PlantParams, inertia_for_load
from ..plant.sensors import (
    NOISE_TABLES,
    Measurement,
    measure,
    measure_k,
    noise_words,
    normal_block,
    normals_from_words,
    normals_k,
    sensor_constants,
)
from ..scenarios import PAPER_TESTS, RandomScenarioSampler, Scenario, resolve
from ..validation import check_keys, check_period
from . import observation as ob


@dataclass(frozen=True)
class Randomization:
    """Relative half-widths of the uniform domain randomization around the preset (0: off).

    Each episode draws ``value = nominal * U(1 − r, 1 + r)`` per field from the env's RNG.
    The load is randomized by the ``random`` scenario sampler (5-20 kg), not here.
    """

    viscosity: float = 0.5  # μ_p, fluid viscosity
    tau_coil: float = 0.3  # coil lag
    tau_mag: float = 0.3  # magnetic lag
    dead_time: float = 0.3  # dead time
    tau_sat: float = 0.15  # brake gain (yield-stress scale)
    drive_torque: float = 0.15  # motor/belt characteristic: traction limit
    drive_slip_slope: float = 0.3  # motor/belt characteristic: slope
    inertia: float = 0.05  # inertia beyond the load's own effect

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and 0.0 <= v < 1.0):
                raise ValueError(f"Randomization.{f.name} must be in [0, 1), got {v!r}")

    def items(self):
        return [(f.name, getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) > 0]


REWARD_KINDS = ("iae", "saturated")


@dataclass(frozen=True)
class RewardConfig:
    """The per-step reward.  Default ``kind="iae"``: the episode return is minus the evaluation's
    charged IAE (``mrb_gym.metrics.charged_iae``) in units of ``iae_scale``, less a chattering term::

        r_k = −|ω_k − ω_d,k| dt / iae_scale − slew_weight |u_k − u_(k−1)| / i_max − current_weight (u_k/i_max)²
              − undershoot_weight max(0, (1 − undershoot_band) ω_d,k − ω_k) dt / iae_scale

    on the true speed after each step, and on a stall (the episode ends) once more
    ``−|ω − ω_d| (T − t) / iae_scale`` (and the undershoot term's final value for that time): the
    final error for the rest of the test's duration T, exactly as ``charged_iae`` charges it, so
    stalling never pays.  With the defaults the return is −IAE in rad, minus at most ~0.1 of
    chattering cost over a 20 s test.  ``undershoot_weight`` w (default 0) charges the error below
    (1 − undershoot_band) ω_d w more times (in both kinds): the return is then minus an IAE in which a
    dip below the target's band costs 1 + w times its area, a price on the undershoot target of the
    evaluation (configs/ppo.toml, docs/training.md round 8).

    ``kind="saturated"`` is the earlier shape: ``−min(|ω − ω_d| / error_scale, 1)`` per step plus
    the same slew and current terms, and ``−stall_penalty`` once on a stall.  Its return does not
    rank policies like the evaluation (it is flat at −1 far from the target, and a stall escapes
    the rest of the test's cost); kept for comparison.
    """

    kind: str = "iae"  # "iae" (default) or "saturated"
    iae_scale: float = 1.0  # rad; IAE per unit of return (kind "iae")
    error_scale: float = 10.0  # rad/s; error at which the penalty saturates at 1 (kind "saturated")
    current_weight: float = 0.0  # -, penalty on current (energy)
    slew_weight: float = 0.002  # -, penalty on command changes (chattering), per i_max of change
    stall_speed: float = 1.0  # rad/s; below it (with a target above 5 rad/s) the wheel is lost
    stall_penalty: float = 100.0  # -, one-off penalty on a stall (kind "saturated" only)
    # Potential-based shaping (Ng, Harada & Russell 1999), off by default: adds
    # shaping_gamma Φ(s') − Φ(s) with Φ = −(e²/(2 a) + τ_h |e|) / iae_scale, e = ω − ω_d in rad/s,
    # a = shaping_decel in rad/s² and τ_h = shaping_hold in s (Φ is minus the IAE still to come:
    # e²/(2a) of a steady deceleration a far from the target, τ_h |e| of an error that decays with
    # time constant τ_h near it), and Φ = 0 after a stall.  It leaves the optimal policy unchanged
    # for a learner that discounts with shaping_gamma, and with shaping_gamma = 1 it changes a
    # return only by Φ(s_T) − Φ(s_0).  What it buys: during a full-current braking the IAE reward
    # and the e² term nearly cancel, so the large braking-phase returns no longer drown the small
    # hold-phase advantages that decide whether a policy beats the PID; the |e| term credits a step
    # that shrinks a small hold error at once (τ_h |Δe|), where the IAE pays |e| dt a step and a
    # discount of 0.995 sees ~2 s of it (train.py uses both).
    shaping_decel: float = 0.0  # rad/s²; 0: no e² term
    shaping_hold: float = 0.0  # s; 0: no |e| term
    shaping_gamma: float = 1.0  # -, the learner's discount
    undershoot_weight: float = 0.0  # -, extra IAE weight of the speed below (1 − undershoot_band) ω_d; 0: off
    undershoot_band: float = 0.01  # -, fraction of the target below which the extra weight applies

    def __post_init__(self) -> None:
        if self.kind not in REWARD_KINDS:
            raise ValueError(f"RewardConfig.kind must be one of {REWARD_KINDS}, got {self.kind!r}")
        for f in fields(self):
            if f.name == "kind":
                continue
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RewardConfig.{f.name} must be a finite number >= 0, got {v!r}")
        if self.error_scale <= 0 or self.iae_scale <= 0:
            raise ValueError("RewardConfig.error_scale and iae_scale must be > 0")
        if self.shaping_gamma > 1:
            raise ValueError(f"RewardConfig.shaping_gamma must be in [0, 1], got {self.shaping_gamma!r}")
        if self.undershoot_band >= 1:
            raise ValueError(f"RewardConfig.undershoot_band must be in [0, 1), got {self.undershoot_band!r}")

    @property
    def shaped(self) -> bool:
        """True if the reward carries potential-based shaping."""
        return bool(self.shaping_decel or self.shaping_hold)

    def potential(self, err):
        """Φ of the shaping for error(s) ``err`` = ω − ω_d (rad/s); 0 when shaping is off."""
        phi = 0.0 * err
        if self.shaping_decel:
            phi = phi - err * err / (2.0 * self.shaping_decel)
        if self.shaping_hold:
            phi = phi - self.shaping_hold * abs(err)
        return phi / self.iae_scale


#: Keys of every env's info (single, vector and SB3 alike): true signals in SI units, the
#: target (rad/s), the command after the driver clip (A), time (s), measured speed (rad/s) and
#: torque (N·m), and the scenario's name.
INFO_KEYS = ("speed", "torque", "current", "temperature", "target", "command", "time", "speed_measured",
             "torque_measured", "scenario")


RESET_OPTIONS = ("scenario",)


def reset_options(options: dict | None, valid: Sequence[str] = RESET_OPTIONS) -> dict:
    """``reset(options=...)`` checked: a dict with keys from ``valid`` (unknown keys are an
    error naming them, never silently ignored)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
    bad = sorted(set(options) - set(valid))
    if bad:
        raise ValueError(f"unknown reset option(s) {bad}; valid: {list(valid)}")
    return options


def _from_dict(cls, value: Any, what: str):
    """``cls(**value)`` for a dict (an unknown field is a ValueError naming it), else ``value``."""
    if not isinstance(value, dict):
        return value
    check_keys(what, value, {f.name for f in fields(cls)})  # names the nearest valid field too
    return cls(**value)


def _numeric(a: Any) -> np.ndarray:
    """``a`` as float64, refusing text and objects (numpy would turn the string "3" into 3 A)."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"action must be numeric (coil current in A), got {type(a).__name__} of dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def check_scalar_action(a: Any) -> float:
    """One coil-current command in A from an action of shape (1,); NaN or inf is an error."""
    if type(a) is np.ndarray and a.shape == (1,) and a.dtype.kind == "f":
        v = float(a[0])
        if v - v == 0.0:  # finite (NaN and inf give NaN here)
            return v
    arr = _numeric(a)
    if arr.size != 1:
        raise ValueError(f"action must have shape (1,) (coil current in A), got shape {arr.shape}")
    v = float(arr.reshape(-1)[0])
    if not math.isfinite(v):
        raise ValueError(f"action is not a finite coil-current command: {v!r}")
    return v


def check_action(a: Any, shape: tuple) -> np.ndarray:
    """The action as a float64 array; a NaN or infinite command is an error, never a current."""
    arr = _numeric(a)
    if arr.size != math.prod(shape):  # math.prod: np.prod of a tuple cost ~3 µs a vector step
        raise ValueError(f"action must have shape {shape} (coil current in A), got shape {arr.shape}")
    if not _all_finite(arr.reshape(-1)):
        bad = np.flatnonzero(~np.isfinite(arr.reshape(-1)))
        raise ValueError(f"action contains NaN or infinite coil-current commands: {arr.reshape(-1)[bad[:8]]} "
                         f"at flat index {bad[:8].tolist()}")
    return arr.reshape(shape)


@njit(cache=True)
def _all_finite(x):
    """Whether every entry of the float array ``x`` (1-D) is finite: one compiled pass, no mask array
    (np.isfinite(x).all() took ~5 µs of a vector step at n = 4096, this ~1.5 µs)."""
    n, k = x.shape[0], 0
    a0 = a1 = a2 = a3 = 0.0  # x · 0 is NaN for a NaN or infinite entry, else 0; four sums run in parallel
    while k + 4 <= n:
        a0, a1, a2, a3 = a0 + x[k] * 0.0, a1 + x[k + 1] * 0.0, a2 + x[k + 2] * 0.0, a3 + x[k + 3] * 0.0
        k += 4
    while k < n:
        a0 += x[k] * 0.0
        k += 1
    return a0 + a1 + a2 + a3 == 0.0


#: Spawn-key word of the sensor-noise stream under an episode generator's seed sequence.
NOISE_STREAM = 0x6E6F697365  # "noise"
#: Readings per numpy draw of a single sim's noise stream.
NOISE_BLOCK = 256


def noise_generator(rng: np.random.Generator) -> np.random.Generator:
    """The sensor-noise generator belonging to the episode generator ``rng``: seeded by a child of
    ``rng``'s seed sequence (a fixed spawn key, so the same seed gives the same noise, and ``rng``'s
    own stream is untouched).  A generator without a seed sequence seeds it from one draw."""
    ss = getattr(rng.bit_generator, "seed_seq", None)
    if isinstance(ss, np.random.SeedSequence):
        child = np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + (NOISE_STREAM,),
                                       pool_size=ss.pool_size)
    else:
        child = np.random.SeedSequence(int(rng.integers(2**63)))
    return np.random.Generator(np.random.PCG64(child))


class _NoiseStream:
    """One sim's sensor-noise draws, taken NOISE_BLOCK readings at a time (the same numbers as one
    ``standard_normals(gen, 1)`` per reading)."""

    def __init__(self, gen: np.random.Generator) -> None:
        self.gen, self.block, self.k = gen, [], 0

    def next(self) -> list:
        """[z_speed, z_torque, z_current] for the next reading."""
        if self.k == len(self.block):
            self.block, self.k = normal_block(self.gen, NOISE_BLOCK), 0
        self.k += 1
        return self.block[self.k - 1]


#: Episodes a batch draws ahead for its partial resets (``BatchSim._reset_pooled``).
POOL = 256


class _EpisodePool:
    """POOL episodes drawn ahead for ``sim``'s partial resets: scenarios, per-env fields and what a
    restart writes (initial state, first target, horizon, name), each an array over the pool; the
    period constants are computed per cache key and delay window when first asked for."""

    def __init__(self, rng, scs: list, vals: dict, sim: "BatchSim") -> None:
        self.rng, self.scs, self.j, self.size = rng, scs, 0, len(scs)
        self.fields = np.array([vals[name] for name in sim._per_env])
        self.sub = sim.params._replace_unchecked(**dict(zip(sim._per_env, self.fields)))
        fresh = dynamics.initial_state(self.sub, np.array([sc.omega0 for sc in scs]), self.size, dt=sim.dt,
                                       max_dead_time=0.0)  # (the delay line stays the batch's)
        target0 = np.array([sc.targets[0] for sc in scs])
        # what _restart_n writes, as the rows of one array: the initial ω, θ and torque, the first target
        # and, as _set_target keeps them, its band half-width (rad/s), the next switch less 1e-9 s and live
        # (a braking target: 1.0 or 0.0), then the horizon in periods (exact as a float)
        self.start = np.array([fresh.omega, fresh.theta, fresh.torque, target0,
                               np.maximum(ob.BAND_REL * target0, ob.BAND_MIN),
                               np.array([sim._switch_after(sc, 0.0) for sc in scs]) - 1e-9,
                               target0 > 5.0, sim.horizons(scs)], dtype=float)
        self.names = np.array([sc.name for sc in scs], dtype=object)
        self.name = scs[0].name if all(sc.name == scs[0].name for sc in scs) else None  # their one name, if one
        self._rows: dict = {}
        self.last = (None, None)  # (a cache entry, what constants() gave for it): the common case, one entry

    def constants(self, key: tuple, j0: int, j1: int, pos: tuple) -> tuple:
        """(rows (k, POOL) of the per-sim period constants at positions ``pos`` of the batch's block for
        cache ``key`` = (dt, substeps) with the delay weights in window j0..j1, the first episode whose
        dead time falls outside that window (POOL if none))."""
        if (key, j0, j1) not in self._rows:
            new = dynamics._constants(self.sub, *key)
            per_sim_d = np.ndim(new[0]) == 1
            if per_sim_d:
                new = new[:14] + (dynamics._delay_weights(new[0], j0, j1),)
            fresh = dynamics._per_sim(new)
            rows = np.empty((len(pos), self.size))
            for r, j in enumerate(pos):
                rows[r] = fresh[j]  # (a float constant broadcasts)
            out = self.size
            if per_sim_d:  # floor(d) must lie in j0 .. j1 - 1 (the window's weights)
                lo = np.floor(new[0])
                bad = np.flatnonzero((lo < j0) | (lo + 1 > j1))
                out = int(bad[0]) if len(bad) else self.size
            self._rows[(key, j0, j1)] = (rows, out)
        return self._rows[(key, j0, j1)]


class BatchSim:
    """n MR-brake rigs under one preset, scenario source, randomization and noise setting."""

    def __init__(self, n: int = 1, *, preset: "str | PlantParams" = "paper", scenario: "str | Scenario" = "paper",
                 randomize: "bool | Randomization" = False, noise: bool | None = None, dt: float = 0.01,
                 reward: RewardConfig | None = None, substeps: int = 1, scalar: bool = False,
                 sampler: RandomScenarioSampler | None = None, params: "str | PlantParams | None" = None) -> None:
        check_period(dt)
        if not (isinstance(n, int) and n >= 1) or (scalar and n != 1):
            raise ValueError(f"n must be a positive int (1 when scalar), got {n!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps must be an int >= 1, got {substeps!r}")
        # plain dicts too, so config files (rl-baselines3-zoo's env_kwargs, TOML) can set them
        reward = _from_dict(RewardConfig, reward, "reward")
        randomize = _from_dict(Randomization, randomize, "randomize")
        if not isinstance(randomize, (bool, Randomization)):
            raise ValueError(f"randomize must be True, False, a Randomization or a dict of its fields, got {randomize!r}")
        if noise is not None and not isinstance(noise, bool):
            raise ValueError(f"noise must be True, False or None (the preset's sensors), got {noise!r}")
        if reward is not None and not isinstance(reward, RewardConfig):
            raise ValueError(f"reward must be a RewardConfig, a dict of its fields or None, got {reward!r}")
        if sampler is not None and not isinstance(sampler, RandomScenarioSampler):
            raise ValueError(f"sampler must be a RandomScenarioSampler or None, got {sampler!r}")
        self.n, self.dt, self.substeps, self.scalar = n, float(dt), substeps, scalar
        # ``params`` (a parameter file or PlantParams, e.g. an identified rig) overrides ``preset``
        self.nominal = presets.get_params(preset if params is None else params)
        self.i_max = float(np.max(self.nominal.i_max))
        self.fixed_scenario = resolve(scenario)
        self.scenario_mode = scenario if self.fixed_scenario is None else "fixed"
        if self.scenario_mode == "random":
            self.sampler = sampler or RandomScenarioSampler()
        elif self.scenario_mode == "multistep":
            self.sampler = sampler or RandomScenarioSampler(multistep_prob=1.0)
        else:
            self.sampler = sampler
        self.randomization = (Randomization() if randomize is True else randomize) or None
        if self.randomization is not None:  # (field names, their half-widths as a column)
            items = list(self.randomization.items())
            self._rand_fields = (tuple(k for k, _ in items), np.array([[v] for _, v in items]))
        sens = self.nominal.sensors
        self.noise = noise if noise is not None else True
        self.sensors = sens if self.noise else dataclasses.replace(
            sens, speed_noise=0.0, torque_noise=0.0, current_noise=0.0)
        self.has_noise = any(v > 0 for v in (self.sensors.speed_noise, self.sensors.torque_noise,
                                              self.sensors.current_noise))
        self.reward_cfg = reward or RewardConfig()
        self._neg_k_iae = -(self.dt / self.reward_cfg.iae_scale)  # reward per rad/s of error (kind "iae")
        self._under = 1.0 - self.reward_cfg.undershoot_band  # -, the undershoot term's edge, of the target
        self._slew = self.reward_cfg.slew_weight / self.i_max  # reward per A of command change
        cfg = self.reward_cfg  # reward_k's constants after the sim's own values
        self._reward_consts = (cfg.kind == "iae", self._neg_k_iae, 1.0 / cfg.error_scale, self._slew,
                               float(cfg.current_weight), self.i_max, float(cfg.undershoot_weight), self._under,
                               float(cfg.stall_speed), float(cfg.stall_penalty))
        max_dt = float(np.max(self.nominal.dead_time))
        if self.fixed_scenario is not None:  # a scenario may override the dead time: the delay line must hold it
            max_dt = max(max_dt, float(dict(self.fixed_scenario.overrides).get("dead_time", 0.0)))
        self.hist_len = self._delay_slots(max_dt)
        self.scenarios: list[Scenario] = [PAPER_TESTS["paper-10kg-300rpm"]] * n
        self._per_env: tuple[str, ...] = ()
        if scalar:
            self.params = self.nominal
        else:
            # the per-env fields are rows of one block (owned here, written in place at resets:
            # one indexed write for all fields of the sims that restart): the load's, the
            # randomized ones and those the fixed scenario overrides
            self._block = np.empty((0, n))
            self._add_per_env(("inertia", "load_mass", "drive_speed") + tuple(
                k for k, _ in (self.randomization.items() if self.randomization else ()) if k != "inertia"))
            self._widen(self.fixed_scenario)
        self.state: dynamics.PlantState | None = None
        self._noise_of = None  # the episode generator(s) the noise streams were derived from
        self._held = None  # (draws, sims): a step's draws held for the sims it restarts next
        self._pool: _EpisodePool | None = None  # episodes drawn ahead for partial resets (n > 1)
        self._name: str | None = None  # every array sim's scenario name, or None (not one, or not known)
        self._no_obs = np.zeros((0, ob.OBS_DIM), dtype=np.float32)  # and its observation when none is kept
        self._no_noise_n = (np.zeros(n),) * 3  # _after_step_n's normals when it draws them itself or has none
        self._no_words = np.zeros(1, dtype=np.uint64)
        self._no_rows = np.zeros((0, 1))  # _restart_n's period-constant block when none is cached
        # partial resets may come from a pool (with an int seed, ``_poolable``)
        self._pools = n > 1 and not (self.fixed_scenario is not None and self.fixed_scenario.overrides)
        self._sensor_consts = sensor_constants(self.sensors)  # (the sensors are fixed at construction)
        self._sat = (ob.SATURATED * self.i_max, (1.0 - ob.SATURATED) * self.i_max)  # A, integrate_error's lo, hi
        self._inv = ob.inv_scale(self.dt, self.i_max)  # the observation's scales
        self._obs: np.ndarray | None = None  # the array sims' observation, kept by step and the pooled restarts
        self._obs_out = False  # whether observe() has returned self._obs

    # -- episode start ------------------------------------------------------
    # ``rng`` is one numpy Generator for the whole batch (the fast path: one draw per step for
    # all n), or a sequence of n Generators, one per sim: then sim k draws exactly what a single
    # env (n = 1) seeded like rngs[k] draws, in the same order (``MRBrakeVectorEnv.reset(seed=[...])``).
    def _scenario(self, rng: np.random.Generator) -> Scenario:
        if self.fixed_scenario is not None:
            return self.fixed_scenario
        if self.scenario_mode == "paper":
            return list(PAPER_TESTS.values())[int(rng.integers(len(PAPER_TESTS)))]
        return self.sampler.sample(rng)

    def _scenarios(self, rng: np.random.Generator, m: int) -> list[Scenario]:
        """m episodes' scenarios drawn together (the pool's; not the numbers of m ``_scenario`` calls)."""
        if self.fixed_scenario is not None:
            return [self.fixed_scenario] * m
        if self.scenario_mode == "paper":
            tests = list(PAPER_TESTS.values())
            return [tests[j] for j in rng.integers(len(tests), size=m).tolist()]
        return self.sampler.sample_many(rng, m)

    def _draw(self, rng: np.random.Generator, sc: Scenario | None = None) -> tuple[Scenario, PlantParams]:
        """One episode's scenario (drawn unless given) and its randomized parameters."""
        sc = self._scenario(rng) if sc is None else sc
        p = self.nominal
        if self.randomization is not None:
            p = p.replace(**{k: getattr(p, k) * float(rng.uniform(1 - r, 1 + r))
                             for k, r in self.randomization.items()})
        return sc, presets.for_scenario(p, sc)

    def _dead_time_scale(self) -> float:
        """-, the widest randomized draw of a dead time relative to its nominal value."""
        return 1.0 + (self.randomization.dead_time if self.randomization is not None else 0.0)

    def _delay_slots(self, dead_time: float) -> int:
        """Length of the delay line a dead time (s) needs at its widest randomized draw."""
        return dynamics.history_length(dead_time * self._dead_time_scale(), self.dt)

    def _check_delay_line(self, sc: Scenario) -> None:
        """A reset-time scenario's dead-time override must fit the delay line built at construction."""
        dead = dict(sc.overrides).get("dead_time")
        if dead is not None and self._delay_slots(dead) > self.hist_len:
            scale = self._dead_time_scale()
            drawn = f" (up to {dead * scale:g} s randomized)" if scale > 1.0 else ""
            raise ValueError(f"scenario {sc.name!r}: its dead_time override {dead:g} s{drawn} does not fit this env's "
                             f"delay line of {self.hist_len - 2} periods of {self.dt:g} s; make the env with this "
                             "scenario instead of passing it at reset")

    def _widen(self, sc: Scenario | None) -> None:
        """Make the fields that scenario ``sc`` overrides per-sim arrays too (array sims only).

        The array sims keep only the fields that differ between sims as arrays (the load's, and the
        randomized ones); an override of any other field would be dropped by the vectorized write,
        so such a field gets its own row of the block, at the preset's value in the other sims."""
        if not self.scalar and sc is not None:
            self._add_per_env(tuple(k for k, _ in sc.overrides if k not in self._per_env))

    def _add_per_env(self, names: tuple[str, ...]) -> None:
        """Rows of the per-sim block for fields ``names``, at the preset's value in every sim."""
        if not names:
            return
        rows = np.array([np.full(self.n, float(np.max(getattr(self.nominal, k)))) for k in names])
        self._per_env = self._per_env + names
        self._block = np.vstack([self._block, rows])
        self._arrays = dict(zip(self._per_env, self._block))
        self.params = self.nominal.replace(**self._arrays)  # a fresh object: no stale period constants

    def _draw_batch(self, rng, ii: np.ndarray, scenario: Scenario | None = None) -> PlantParams:
        """Episode draws for envs ``ii`` written into the per-env arrays, vectorized: the same
        numbers as ``_draw`` for one env (same RNG order), without a PlantParams per env.
        Returns the parameters of envs ``ii`` alone."""
        per_env = not isinstance(rng, np.random.Generator)
        if per_env or (scenario is not None and scenario.overrides) or (
                scenario is None and self.fixed_scenario is not None and self.fixed_scenario.overrides):
            scs = None
        else:
            # n > 1: drawn together (n = 1 draws as the single env does)
            scs = [scenario] * len(ii) if scenario else (
                self._scenarios(rng, len(ii)) if self.n > 1 else [self._scenario(rng) for _ in ii])
        if scs is None or any(sc.overrides for sc in scs):  # per-env streams or overrides (any field)
            for j, k in enumerate(ii):
                g = rng[k] if per_env else rng
                sc, q = self._draw(g, scenario if scs is None else scs[j])
                self.scenarios[k] = sc
                for name in self._per_env:
                    self._arrays[name][k] = getattr(q, name)
            return self._constants_stale(ii, {k: self._arrays[k][ii] for k in self._per_env})
        for k, sc in zip(ii, scs):
            self.scenarios[k] = sc
        vals = self._episode_fields(rng, scs)
        self._block[:, ii] = np.array([vals[name] for name in self._per_env])
        return self._constants_stale(ii, vals)

    def _episode_fields(self, rng: np.random.Generator, scs: list) -> dict:
        """The per-env fields (name -> array (m,)) of m episodes of scenarios ``scs`` (no overrides),
        drawing their randomization from ``rng``: the same numbers as ``_draw`` for one env."""
        m = len(scs)
        nom = self.nominal
        # nominal × U(1 − r, 1 + r) per randomized field: one draw of (fields, m) factors, row by
        # row (the same numbers as one call per field; for one env, _draw's order)
        vals = {}
        if self.randomization is not None:
            names, r = self._rand_fields
            u = rng.uniform(1.0 - r, 1.0 + r, (len(names), m))
            vals = {f: float(getattr(nom, f)) * u[j] for j, f in enumerate(names)}
        mass = np.array([sc.load_mass for sc in scs])
        vals["inertia"] = vals.get("inertia", float(nom.inertia)) + (
            inertia_for_load(mass) - inertia_for_load(float(nom.load_mass)))
        vals["load_mass"] = mass
        vals["drive_speed"] = presets.drive_speed_for(np.array([sc.omega0 for sc in scs]),
                                                      nom._replace_unchecked(**vals))
        return vals

    # -- partial resets from episodes drawn ahead ---------------------------------------------
    # A next-step autoreset restarts a few of n sims on most steps; drawing, validating and
    # discretizing each restart's episode on its own cost ~400 µs a call at n = 4096, more than the
    # plant step.  With one stream for the batch (an int seed) and n > 1, partial resets take
    # their episodes from a pool of POOL drawn ahead on that stream, with their period constants,
    # first targets and initial torques computed for the whole pool at once.  The draws stay a
    # function of the seed alone (a full reset empties the pool); they come in another order than
    # one episode at a time, which only the per-sim streams (a seed list) and n = 1 promise.
    def _poolable(self, rng, ii: np.ndarray, scenario: Scenario | None) -> bool:
        return (self._pools and scenario is None and len(ii) <= POOL and isinstance(rng, np.random.Generator))

    def _reset_pooled(self, rng, ii: np.ndarray) -> None:
        """``reset`` of sims ``ii`` from the pool (see above): the same state as a direct draw of
        the same episodes gives."""
        pool = self._pool
        m = len(ii)
        if pool is None or pool.rng is not rng or pool.j + m > pool.size:
            scs = self._scenarios(rng, POOL)  # (what is left of the old pool is dropped)
            pool = self._pool = _EpisodePool(rng, scs, self._episode_fields(rng, scs), self)
        sel = slice(pool.j, pool.j + m)
        pool.j += m
        for k, sc in zip(ii.tolist(), pool.scs[sel]):
            self.scenarios[k] = sc
        # the cached period constants of these sims (update_period_constants): the block _restart_n
        # writes; with one cache entry (one dt and substeps), found as at the last restart
        cache = self.params._cache
        entry = next(iter(cache.values())) if len(cache) == 1 else None
        if entry is not None and pool.last[0] is entry:
            targets = pool.last[1]
        else:
            targets = []  # (cache key, its block, the pool's rows, the first episode outside its delay window)
            for key, old in cache.items():
                if old[15] is not None:
                    block, pos = old[15]
                    targets.append((key, block, *pool.constants(key, old[1], old[2], pos)))
            pool.last = (entry, targets)
        consts = (self._no_rows, self._no_rows)
        for key, block, rows, first_out in targets:
            if first_out < sel.stop:  # a dead time beyond the delay window: recompute everything once
                del cache[key]
            elif consts[0] is self._no_rows:
                consts = (block, rows)
            else:  # (a second cache key: another dt or substeps)
                block[:, ii] = rows[:, sel]
        # the restarted sims' arrays in one compiled pass; the target and previous speed are new
        # arrays (the last info's "target" and "speed_measured" keep their values)
        self.target, self.prev_speed = self.target.copy(), self.prev_speed.copy()
        if self._obs_out:  # the kept observation was returned: rows of a copy change (as target's)
            self._obs, self._obs_out = self._obs.copy(), False
        if self.has_noise:  # their first readings' words: held from this step's draw, or drawn now
            if rng is not self._noise_of:
                self._noise_streams(rng)
            words = self._start_words(ii)
        st, mt = self.state, self.meas
        quiet = _restart_n(ii, sel.start, self._block, pool.fields, *consts, pool.start, st.omega, st.i_coil, st.m_mag,
                           st.theta, st.torque, st.u_hist, self.t, self.last_cmd, self.steps, self.horizon,
                           self.integral, self.target, self._band, self._live, self._switch_at, self.prev_speed, mt.speed,
                           mt.torque, mt.force, mt.current, self.has_noise, words if self.has_noise else self._no_words,
                           *NOISE_TABLES, *self._sensor_consts, self._no_obs if self._obs is None else self._obs,
                           self._inv, ob.LOW, ob.HIGH)
        self._quiet = min(self._quiet, quiet / self.dt)
        # one sampler's tests share a name: then no sim's name changes (and none is compared)
        if (pool.name is None or pool.name != self._name) and (self.names[ii] != pool.names[sel]).any():
            self.names = self.names.copy()  # a new array: the last info's "scenario" keeps its names
            self.names[ii] = pool.names[sel]
            self._name = None

    def _constants_stale(self, ii: np.ndarray, vals: dict) -> PlantParams:
        """Envs ``ii``'s fields were rewritten (to ``vals``): update the plant's cached period
        constants of those envs; returns their parameters."""
        sub = self.params._replace_unchecked(**vals)
        if len(ii) == self.n:
            self.params._cache.clear()
        else:
            dynamics.update_period_constants(self.params, ii, sub)
        return sub

    def horizons(self, scs: Sequence[Scenario]) -> np.ndarray:
        """Control periods in each scenario of ``scs`` (int64 (m,)): its duration in s over dt, rounded
        half to even (the time limit in seconds)."""
        return np.maximum(np.rint(np.array([sc.duration for sc in scs]) / self.dt), 1.0).astype(np.int64)

    def reset(self, rng, mask: np.ndarray | None = None, scenario: "str | Scenario | None" = None) -> None:
        """Start new episodes (all, or where ``mask`` is True), drawing from ``rng``.

        ``scenario`` (a Scenario or a name ``scenarios.resolve`` knows) replaces the env's scenario
        source for these episodes only.
        """
        if scenario is not None:
            sc_opt = resolve(scenario)
            if sc_opt is None:
                raise ValueError(f"reset option scenario must name one test (a paper test, a Scenario or a "
                                 f".json file), not the sampler {scenario!r}")
            self._check_delay_line(sc_opt)
            self._widen(sc_opt)  # the fixed scenario's fields were made per-sim at construction
        else:
            sc_opt = None
        if self.scalar:
            g = rng if isinstance(rng, np.random.Generator) else rng[0]
            sc, p = self._draw(g, sc_opt)
            self.scenarios[0], self.params = sc, p
            self.state = dynamics.initial_state(p, sc.omega0, None, dt=self.dt,
                                                max_dead_time=(self.hist_len - 2) * self.dt)
            self.t = 0.0
            self._set_target(0, sc.targets[0], self._switch_after(sc, 0.0))
            self.last_cmd, self.steps, self.horizon = 0.0, 0, int(self.horizons([sc])[0])
            m = measure(self.state, self.sensors, self._noise(g))  # one draw, as a step's reading
            self.prev_speed, self.meas, self.integral = m.speed, m, 0.0
            return
        if mask is not None:
            return self.restart(rng, np.flatnonzero(mask), sc_opt)
        self._pool = None  # a new start: the episodes drawn ahead are dropped
        self._obs = None  # observe() builds it afresh
        ii = np.arange(self.n)
        self._draw_batch(rng, ii, sc_opt)
        self.t = np.zeros(self.n)
        self.target, self._band, self._live = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n, bool)
        self._switch_at, self._quiet = np.zeros(self.n), math.inf
        self._set_target(ii, [s.targets[0] for s in self.scenarios],
                         [self._switch_after(s, 0.0) for s in self.scenarios])
        self.last_cmd = np.zeros(self.n)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.horizon = self.horizons(self.scenarios)
        self.names = np.array([s.name for s in self.scenarios], dtype=object)
        self._name = self.names[0] if (self.names == self.names[0]).all() else None  # every sim's name, or None
        self.state = dynamics.initial_state(self.params, np.array([s.omega0 for s in self.scenarios]),
                                            self.n, dt=self.dt, max_dead_time=(self.hist_len - 2) * self.dt)
        m = measure(self.state, self.sensors, self._start_noise(rng, ii))
        self.prev_speed, self.meas, self.integral = m.speed, m, np.zeros(self.n)

    def restart(self, rng, ii: np.ndarray, scenario: Scenario | None = None) -> None:
        """``reset`` of the array sims ``ii`` (sorted indices) alone; ``scenario`` as ``reset``'s, resolved."""
        if self._poolable(rng, ii, scenario):
            return self._reset_pooled(rng, ii)
        self._obs = None  # observe() builds it afresh
        sub = self._draw_batch(rng, ii, scenario)
        fresh = dynamics.initial_state(sub, np.array([self.scenarios[k].omega0 for k in ii]), len(ii),
                                       dt=self.dt, max_dead_time=(self.hist_len - 2) * self.dt)
        st = self.state
        for arr, new in zip(st[:5], fresh[:5]):
            arr[ii] = new
        for arr in st.u_hist:
            arr[ii] = 0.0
        self.t[ii] = 0.0
        scs = [self.scenarios[k] for k in ii]
        self._set_target(ii, [sc.targets[0] for sc in scs], [self._switch_after(sc, 0.0) for sc in scs])
        self.last_cmd[ii] = 0.0
        self.steps[ii] = 0
        self.horizon[ii] = self.horizons(scs)
        self.names = self.names.copy()  # a new array: the last info's "scenario" keeps its names
        self.names[ii] = [sc.name for sc in scs]
        if any(sc.name != self._name for sc in scs):
            self._name = None
        m = measure(fresh, self.sensors, self._start_noise(rng, ii))
        self.prev_speed = self.prev_speed.copy()  # it is the last info's "speed_measured"
        self.prev_speed[ii] = m.speed
        self.integral[ii] = 0.0
        for arr, new in zip(self.meas, m):
            arr[ii] = new

    @staticmethod
    def _switch_after(sc: Scenario, t: float) -> float:
        if len(sc.times) == 1:  # one target (most tests): no switch
            return math.inf
        later = [s for s in sc.times if s > t + 1e-12]
        return later[0] if later else math.inf

    # -- sensor noise: a stream of its own, derived from the episode stream --------------------
    # The noise is drawn from a generator derived from the episode generator's seed
    # (``noise_generator``), not from the episode generator itself: reset(seed=s) still fixes
    # both, the episode draws (scenario, randomization) no longer depend on the noise, and a single
    # sim draws its noise in blocks (one numpy call per NOISE_BLOCK steps, not one per step).  Every
    # reading takes one draw, at a step or at an episode start; in the vector env's next-step
    # autoreset a restarting sim's first reading takes the draw of the step that discards its
    # action, so each sim takes one draw per step, as a single env does.
    def _noise_streams(self, rng) -> None:
        """(Re)derive the noise streams when the episode generator(s) ``rng`` are new ones."""
        if rng is self._noise_of:
            return
        self._noise_of, self._held = rng, None
        if isinstance(rng, np.random.Generator) and not self.scalar:
            self._noise_gen = noise_generator(rng)  # one stream for the batch (the fast path)
        else:  # one stream per sim, each as a single env seeded like its generator draws it
            self._streams = [_NoiseStream(noise_generator(g)) for g in ([rng] if self.scalar else rng)]

    def _noise(self, rng):
        """The scalar sim's standard-normal draws (speed, torque, current) for its reading after a
        step, or None without noise."""
        if not self.has_noise:
            return None
        if rng is not self._noise_of:
            self._noise_streams(rng)
        return self._streams[0].next()

    def _noise_n(self, rng, restart: np.ndarray | None = None) -> tuple:
        """The array sims' draws for their readings after a step, as ``_after_step_n`` takes them:
        (mode, words, z) with mode 0 (no noise), 1 (standard normals z, one row per channel, from
        the per-sim streams) or 2 (the batch stream's 64-bit words, one per sim: their normals
        are drawn in the kernel).  ``restart``: indices of the sims about to restart, whose step does
        not count; with one stream for the batch their words are held for that."""
        if not self.has_noise:
            return 0, self._no_words, self._no_noise_n
        if rng is not self._noise_of:
            self._noise_streams(rng)
        if isinstance(rng, np.random.Generator):
            words = noise_words(self._noise_gen, self.n)
            self._held = None if restart is None else (words, restart)
            return 2, words, self._no_noise_n
        z = np.zeros((3, self.n))
        skip = () if restart is None else set(restart.tolist())
        for k in range(self.n):
            if k not in skip:
                z[:, k] = self._streams[k].next()
        return 1, self._no_words, (z[0], z[1], z[2])

    def _start_words(self, ii: np.ndarray) -> np.ndarray:
        """The batch stream's words for the first readings of sims ``ii``: those held from this
        step's draw when ``ii`` are the sims it restarts (a next-step autoreset), else drawn now."""
        held, self._held = self._held, None
        if held is not None and (held[1] is ii or np.array_equal(held[1], ii)):
            return held[0][ii]
        return noise_words(self._noise_gen, len(ii))

    def _start_noise(self, rng, ii: np.ndarray):
        """Draws for the first readings of sims ``ii`` (an episode start), or None without noise."""
        if not self.has_noise:
            return None
        self._noise_streams(rng)
        if isinstance(rng, np.random.Generator):
            z = normals_from_words(self._start_words(ii))
        else:
            z = np.array([self._streams[k].next() for k in ii]).T
        return (z[0], z[1], z[2])

    # -- one control period ---------------------------------------------------
    def observe(self) -> np.ndarray:
        if self._obs is not None:  # the array sims' step (and the pooled restarts since) built it
            self._obs_out = True  # handed out: a later restart must not write into it
            return self._obs
        m = self.meas
        return ob.build_observation(m.speed, self.prev_speed, self.target, self.last_cmd, m.current,
                                    m.torque, self.integral, self.dt, self.i_max)

    def truncated(self):
        """True where the episode has run its scenario's duration (bool, or (n,) bool)."""
        return self.steps >= self.horizon

    def step(self, action, rng, restart: np.ndarray | None = None):
        """Apply coil-current commands (A, already checked finite); returns (reward, terminated).

        ``restart``: sorted indices of the sims whose step does not count (they restart next, with
        ``restart``, and take this step's noise draw for their first reading); default none.
        """
        cfg = self.reward_cfg
        phi0 = cfg.potential(self.state.omega - self.target) if cfg.shaped else 0.0
        r, stalled, u, err = self._step_one(action, rng) if self.scalar else self._step_batch(action, rng, restart)
        if cfg.shaped:
            r = r + cfg.shaping_gamma * cfg.potential(err) * (1 - stalled) - phi0
        self.last_cmd = u
        return r, stalled

    def _step_one(self, action: float, rng) -> tuple:
        """``step`` of the scalar sim: (reward, stalled, command A, true error rad/s); the readings
        and the error integral after it."""
        cfg = self.reward_cfg
        u = min(max(action, 0.0), self.i_max)
        self.state = dynamics.step(self.state, self.params, u, self.dt, self.substeps)
        self.t += self.dt
        self.steps += 1
        if self.t >= self._switch_at:
            sc = self.scenarios[0]
            self._set_target(0, sc.target_at(self.t + 1e-9), self._switch_after(sc, self.t + 1e-9))
        w = self.state.omega
        err = w - self.target
        ae = abs(err)
        iae = cfg.kind == "iae"
        r = ae * self._neg_k_iae if iae else -min(ae / cfg.error_scale, 1.0)
        stalled = w < cfg.stall_speed and self._live
        if cfg.slew_weight:
            r -= self._slew * abs(u - self.last_cmd)
        if cfg.current_weight:
            r -= cfg.current_weight * (u / self.i_max) ** 2
        if cfg.undershoot_weight:  # the weighted part of the IAE below the target's band
            below = cfg.undershoot_weight * max(0.0, self._under * self.target - w)
            r += below * self._neg_k_iae
            ae += below  # a stall charges it for the rest of the test as well
        if stalled:  # the episode ends: charge the final error for the rest of the test (charged_iae)
            r -= ae * -self._neg_k_iae * (self.horizon - self.steps) if iae else cfg.stall_penalty
        self.prev_speed = self.meas.speed
        self.meas = m = measure(self.state, self.sensors, self._noise(rng))
        self.integral = ob.integrate_error(self.integral, m.speed, self.target, u, self.i_max, self.dt,
                                           band=self._band)
        return r, stalled, u, err

    def _step_batch(self, action: np.ndarray, rng, restart: np.ndarray | None) -> tuple:
        """``step`` of the array sims: (rewards, stalled, commands A, true errors rad/s); the
        readings, the error integral and the observation after it, in one compiled pass."""
        mode, words, z = self._noise_n(rng, restart)  # (the noise stream's only draw of the step)
        st = self.state
        self.prev_speed = self.meas.speed
        self._quiet -= 1.0
        if self._quiet >= 2.0:  # no target switch within two steps: the whole step in one compiled call
            p, u, self.t, r, stalled, err, o, self._obs = _step_after_n(
                st.omega, st.i_coil, st.m_mag, st.theta, st.torque, action,
                *dynamics.batch_args(st, self.params, self.dt, self.substeps), self.t, self.target, self.last_cmd,
                self._live, self.horizon, self.steps, self._reward_consts, mode, words, *NOISE_TABLES, *z,
                *self._sensor_consts, self._band, self.integral, *self._sat, self.prev_speed, self._inv, ob.LOW,
                ob.HIGH)
            self.state = dynamics.state_from_rows(p, st.u_hist)
        else:  # a switch may be due: the plant and the clock, the switch, then the rest
            self.state = st = dynamics.step(st, self.params, action, self.dt, self.substeps)
            u = st.u_hist[0].copy()  # A, the command after the driver's clip (its own array: info's "command")
            # the clock: a new array of t + dt (the last info's "time" keeps its values); steps + 1 in place
            self.t = _tick_n(self.t, self.dt, self.steps)
            self._switch_targets()
            r, stalled, err, o, self._obs = _after_step_n(
                st.omega, st.torque, st.i_coil, self.target, u, self.last_cmd, self._live, self.horizon, self.steps,
                self._reward_consts, mode, words, *NOISE_TABLES, *z, *self._sensor_consts, self._band,
                self.integral, *self._sat, self.dt, self.prev_speed, self._inv, ob.LOW, ob.HIGH)
        self._obs_out = False
        self.meas, self.integral = Measurement(o[0], o[1], o[2], o[3]), o[4]
        return r, stalled, u, err

    # -- targets: the quantities that change only when a target does are kept with it ------
    def _set_target(self, k, target, next_switch) -> None:
        """Sim ``k``'s (an index, or indices; 0 for the scalar sim) target (rad/s) and next switch (s)."""
        band = np.maximum(ob.BAND_REL * np.asarray(target), ob.BAND_MIN)
        if self.scalar:
            self.target, self._live, self._band = target, target > 5.0, float(band)
            self._switch_at = next_switch - 1e-9
            return
        self.target = self.target.copy()  # not written in place: the last info's "target" keeps its values
        self.target[k], self._live[k], self._band[k] = target, np.asarray(target) > 5.0, band
        self._switch_at[k] = np.asarray(next_switch) - 1e-9
        gap = (self._switch_at[k] - self.t[k]).min() / self.dt  # steps until the earliest new switch
        self._quiet = min(self._quiet, float(gap))

    def _switch_targets(self) -> None:
        """Switch the targets of the sims whose next switch has come; re-arm the quiet count."""
        due = np.flatnonzero(self.t >= self._switch_at)
        if len(due):
            tt = self.t[due] + 1e-9
            self._set_target(due, [self.scenarios[k].target_at(t) for k, t in zip(due, tt)],
                             [self._switch_after(self.scenarios[k], t) for k, t in zip(due, tt)])
        self._quiet = float(np.min(self._switch_at - self.t)) / self.dt

    def info(self) -> dict:
        """True physical signals (SI), for logging and metrics; the policy never sees these.

        The same keys in the single env (floats), the vector env (arrays (n,)) and the SB3 VecEnv
        (one dict per sim): ``INFO_KEYS``.
        """
        s = self.state
        return {"speed": s.omega, "torque": s.torque, "current": s.i_coil, "temperature": s.theta,
                "target": self.target, "command": self.last_cmd, "time": self.t,
                "speed_measured": self.meas.speed, "torque_measured": self.meas.torque,
                "scenario": self.scenarios[0].name if self.scalar else self.names}  # never written in place


@njit(cache=True, error_model="numpy")
def _tick_n(t, dt, steps):
    """t + dt (s, a new array) and steps + 1 in place, for n sims (as numpy passes: ~4 µs at n = 4096)."""
    out = np.empty(t.shape[0])
    for k in range(t.shape[0]):
        out[k] = t[k] + dt
        steps[k] += 1
    return out


@njit(cache=True, error_model="numpy")
def _step_after_n(w, i, m, th, torque, i_cmd, i_max, u_hist, wts, j0, K, h, substeps, cur, tab, dt, t, target, last_cmd,
                  live, horizon, steps, rw, mode, words, radius, cos, sin, z0, z1, z2, sn, cn, tn, q, clr, off, arm, band,
                  integral, lo, hi, prev, inv, low, high):
    """A vector step in one compiled call (one numba dispatch instead of three): the plant
    (``dynamics.plant_n``), the clock (``_tick_n``) and ``_after_step_n``.  Returns (the plant's rows (6, n),
    the command A (its own array), t + dt s, then ``_after_step_n``'s results)."""
    p = dynamics.plant_n(w, i, m, th, torque, i_cmd, i_max, u_hist, wts, j0, K, h, substeps, cur, tab, dt)
    u = p[0].copy()
    t1 = _tick_n(t, dt, steps)
    r, stalled, err, out, obs = _after_step_n(p[1], p[5], p[2], target, u, last_cmd, live, horizon, steps, rw, mode,
                                              words, radius, cos, sin, z0, z1, z2, sn, cn, tn, q, clr, off, arm, band,
                                              integral, lo, hi, dt, prev, inv, low, high)
    return p, u, t1, r, stalled, err, out, obs


@njit(cache=True, error_model="numpy")
def _after_step_n(omega, torque, i_coil, target, u, last_cmd, live, horizon, steps, rw, mode, words, radius, cos, sin, z0,
                  z1, z2, sn, cn, tn, q, clr, off, arm, band, integral, lo, hi, dt, prev, inv, low, high):
    """What n sims give after their plant step, in one compiled call: the reward, stall flag and true error
    (``reward_k``, constants ``rw``), the readings (``measure``), the error integral they give
    (``integrate_error``) and the observation (``build_observation``; ``prev`` the last speed
    readings).  Returns (rewards, stalled, errors, rows speed/torque/force/current/integral (5, n),
    observations (n, 8)).  The noise (``BatchSim._noise_n``): none (mode 0), normals z0-z2 (1) or
    one word per sim (2)."""
    n = omega.shape[0]
    r, stalled, err = np.empty(n), np.empty(n, dtype=np.bool_), np.empty(n)
    out = np.empty((5, n))
    obs = np.empty((n, ob.OBS_DIM), dtype=np.float32)
    if mode == 2:  # the normals first, in a pass of their own: its table look-ups overlap (~10 µs less)
        zw = np.empty((3, n))
        for k in range(n):
            zw[0, k], zw[1, k], zw[2, k] = normals_k(words[k], radius, cos, sin)
        z0, z1, z2 = zw[0], zw[1], zw[2]
    for k in range(n):  # (the reward in a pass of its own: ~5 µs less than inside the next)
        r[k], stalled[k], err[k] = reward_k(omega[k], target[k], u[k], last_cmd[k], live[k], horizon[k], steps[k], rw[0],
                                            rw[1], rw[2], rw[3], rw[4], rw[5], rw[6], rw[7], rw[8], rw[9])
    for k in range(n):
        w, t, f, c = measure_k(omega[k], torque[k], i_coil[k], z0[k], z1[k], z2[k], mode > 0, sn, cn, tn, q, clr, off, arm)
        out[0, k], out[1, k], out[2, k], out[3, k] = w, t, f, c
        out[4, k] = ob.integrate_k(integral[k], w - target[k], band[k], u[k], lo, hi, dt)
        ob.store_k(obs, k, ob.observe_k(w, prev[k], target[k], u[k], c, t, out[4, k], inv, low, high))
    return r, stalled, err, out, obs


@njit(cache=True, error_model="numpy")
def _restart_n(ii, j, block, fields, cblock, crows, start, omega, i_coil, m_mag, theta, torque, u_hist, t, last_cmd, steps, horizon, integral, target, band, live, switch_at, prev_speed,
               speed_m, torque_m, force_m, current_m, noisy, words, radius, cos, sin, sn, cn, tn, q, clr, off, arm, obs, inv,
               low, high):
    """Sims ``ii`` restart on the pool's episodes j, j + 1, ...: their per-sim parameters (columns of
    ``block`` from ``fields``) and period constants (of ``cblock`` from ``crows``), from ``start`` (the
    pool's rows, ``_EpisodePool``) their state at rest
    electrically, an empty delay line, time and integral 0, the episode's first target, their first reading
    (``noisy``: its normals from the restart's word, as ``_after_step_n`` draws them) and, if
    ``obs`` has n rows, its observation row; returns the earliest new target switch, s (``_set_target``)."""
    quiet = np.inf
    for r in range(ii.shape[0]):
        k, p = ii[r], j + r
        for row in range(block.shape[0]):
            block[row, k] = fields[row, p]
        for row in range(cblock.shape[0]):
            cblock[row, k] = crows[row, p]
        w0, tq0, tg0 = start[0, p], start[2, p], start[3, p]
        omega[k], i_coil[k], m_mag[k], theta[k], torque[k] = w0, 0.0, 0.0, start[1, p], tq0
        for h in u_hist:
            h[k] = 0.0
        t[k], last_cmd[k], steps[k], horizon[k], integral[k] = 0.0, 0.0, 0, np.int64(start[7, p]), 0.0
        target[k], band[k], switch_at[k], live[k] = tg0, start[4, p], start[5, p], start[6, p] > 0.5
        quiet = min(quiet, start[5, p])
        z0, z1, z2 = normals_k(words[r], radius, cos, sin) if noisy else (0.0, 0.0, 0.0)
        w, tq, f, c = measure_k(w0, tq0, 0.0, z0, z1, z2, noisy, sn, cn, tn, q, clr, off, arm)
        prev_speed[k] = w
        speed_m[k], torque_m[k], force_m[k], current_m[k] = w, tq, f, c
        if obs.shape[0] == omega.shape[0]:
            ob.store_k(obs, k, ob.observe_k(w, w, tg0, 0.0, c, tq, 0.0, inv, low, high))
    return quiet


@njit(cache=True, error_model="numpy", inline="always")
def reward_k(w, target, u, last_cmd, live, horizon, steps, iae, neg_k_iae, inv_err_scale, slew, current_weight, i_max,
             undershoot_weight, under, stall_speed, stall_penalty):
    """``BatchSim._step_one``'s reward, stall flag and error (rad/s) for one sim after its step
    (compiled: as numpy passes they took ~80 µs of a step at n = 4096); the same float operations
    in the same order as the scalar path."""
    e = w - target
    ae = abs(e)
    rk = ae * neg_k_iae if iae else -min(ae * inv_err_scale, 1.0)
    st = w < stall_speed and live
    if slew:
        rk -= slew * abs(u - last_cmd)
    if current_weight:
        x = u / i_max
        rk -= current_weight * (x * x)
    if undershoot_weight:  # the weighted part of the IAE below the target's band
        below = undershoot_weight * max(0.0, under * target - w)
        rk = rk + below * neg_k_iae
        ae = ae + below  # a stall charges it for the rest of the test as well
    if st:  # the episode ends: charge the final error for the rest of the test (charged_iae)
        rk -= ae * -neg_k_iae * (horizon - steps) if iae else stall_penalty
    return rk, st, e
