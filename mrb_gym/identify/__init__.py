"""Identify the plant's parameters from a rig log (sim-to-real).

``python -m mrb_gym.identify LOG --out params.json [--base rig] [--plot fit.png]``

The logged coil-current commands are replayed through the one plant step
(``mrb_gym.plant.dynamics.step``) on the rig's plant grid (the emulator's 2 ms), and the
simulated speed, load-cell torque and coil current are compared with the measured ones, each
residual divided by that sensor's noise level.  ``scipy.optimize.least_squares`` fits, in
log-space for the positive parameters, in stages (current chain from the measured current;
magnetic lag and brake gain from the torque; mechanics from the speed) and then jointly.

Timing: a log of ``python -m hw_adapter run`` carries the rig's sample counter (``seq``, one
count per plant step) and clock (``rig_time_us``), the loop's wake, read and write latencies.
The sample of each tick is placed on the plant step it was taken at, and each command on the
first plant step after its write; the loop's own latency is thus not part of the identified
dead time.  A log without those columns is replayed with samples at ``t`` and commands applied
one plant step after ``t``.

What one log cannot separate (kept from ``--base`` and said so in the output's ``_meta``):

* ``drive_torque_per_kg`` and ``drive_slip_slope_per_kg``: one log has one load; the totals
  ``drive_torque + drive_torque_per_kg·m`` and ``drive_slip_slope + drive_slip_slope_per_kg·m``
  are fitted and the per-kg parts kept from the base;
* ``bearing_viscous`` and ``bearing_coulomb``: the drive cannot be disengaged, so a bearing torque
  ``c ω + T_c`` is indistinguishable from a change of the drive line's slope and intercept
  (and of its no-load speed); the drive totals absorb any difference;
* thermal parameters, geometry, ``i_max``, speed-sensor resolution and noise levels.

``drive_speed`` (the motor set speed) is fitted as an operating-point nuisance: the scenarios
recompute it (``presets.for_scenario``).

The package, one job a file (the identification layer: above the core and the rig adapter, below
the command lines; see CONTRIBUTING.md):

* ``replay``      read a tick log (``hw_adapter.log``'s format), place it on the plant grid, re-simulate
* ``quantities``  what is fitted: names, units, stages, the mapping onto ``PlantParams``
* ``fit``         the staged least-squares fit, the 95 % intervals, the refusal of what is left open
* ``report``      the text report and the PNG of measured against re-simulated outputs
* ``recording``   an in-process emulator recording (tests and benchmarks)
* ``cli``         ``python -m mrb_gym.identify``
"""
from __future__ import annotations

from .fit import (
                  MAX_REL_CI,
                  Z95,
                  Estimate,
                  FitResult,
                  check_excitation,
                  check_identified,
                  fit,
                  fit_holding,
                  hac_covariance,
                  noise_levels,
                  unidentified,
)
from .quantities import BY_NAME, NUISANCE, PARAMS, STAGES, Param, values_of, with_values
from .recording import synthesize_log
from .replay import (
                  MAX_DEAD_TIME,
                  OUTPUTS,
                  PLANT_DT,
                  REQUIRED,
                  TIMING,
                  UNITS,
                  Replay,
                  RigLog,
                  build_replay,
                  read_log,
                  simulate,
)
from .report import format_report, plot_fit

__all__ = ["MAX_REL_CI", "Z95", "Estimate", "FitResult", "check_excitation", "check_identified", "fit", "fit_holding",
           "hac_covariance",
           "noise_levels", "unidentified", "BY_NAME", "NUISANCE", "PARAMS", "STAGES", "Param", "values_of",
           "with_values", "synthesize_log", "MAX_DEAD_TIME", "OUTPUTS", "PLANT_DT", "REQUIRED", "TIMING",
           "UNITS", "Replay", "RigLog", "build_replay", "read_log", "simulate", "format_report", "plot_fit"]

