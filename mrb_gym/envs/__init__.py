"""Gymnasium environments of the MR-brake rig."""
from .core import BatchSim, Randomization, RewardConfig
from .mrbrake import MRBrakeEnv
from .vector import MRBrakeVectorEnv

__all__ = ["BatchSim", "Randomization", "RewardConfig", "MRBrakeEnv", "MRBrakeVectorEnv"]
