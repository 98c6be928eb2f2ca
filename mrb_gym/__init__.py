"""mrb-gym: learned control of magnetorheological brakes.

``import mrb_gym`` registers the Gymnasium ids:

* ``MRBrake-v0``            paper preset, the paper's six tests, nominal plant, ideal sensors
* ``MRBrakeRig-v0``         rig preset: hardware lags, load-cell clearance and noise, quantized speed
* ``MRBrakeRandomized-v0``  rig preset, random scenarios (5-20 kg), domain randomization (training)
* ``MRBrakeRoad-v0``        the brake on a vehicle's wheel, stopping on a road surface (docs/road.md)
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_IDS = {
    "MRBrake-v0": dict(preset="paper", scenario="paper"),
    "MRBrakeRig-v0": dict(preset="rig", scenario="paper"),
    "MRBrakeRandomized-v0": dict(preset="rig", scenario="random", randomize=True),
}
for _id, _kw in _IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="mrb_gym.envs.mrbrake:MRBrakeEnv",
                 vector_entry_point="mrb_gym.envs.vector:MRBrakeVectorEnv",
                 kwargs=_kw)  # no step-count TimeLimit: episodes end at the scenario's duration in s

ENV_IDS = tuple(_IDS)

if "MRBrakeRoad-v0" not in registry:
    register(id="MRBrakeRoad-v0", entry_point="mrb_gym.envs.road:MRBrakeRoadEnv",
             vector_entry_point="mrb_gym.envs.road:MRBrakeRoadVectorEnv",
             kwargs=dict(preset="vehicle", surface="random"))  # no step-count TimeLimit: 60 s of stopping, any dt
ROAD_ENV_IDS = ("MRBrakeRoad-v0",)
