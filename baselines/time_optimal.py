"""Re-export: the time-optimal reference is a property of the model and lives in ``mrb_gym.bounds``."""
from mrb_gym.bounds import BOUND_DT, TimeOptimal, holding_current, time_optimal

__all__ = ["BOUND_DT", "TimeOptimal", "holding_current", "time_optimal"]
