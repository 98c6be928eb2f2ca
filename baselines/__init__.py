"""Classical controllers behind the Policy protocol (the time-optimal bound re-exported from ``mrb_gym.bounds``)."""
from mrb_gym.bounds import TimeOptimal, time_optimal

from .pid import PaperPID
from .tuned import TunedPI

__all__ = ["PaperPID", "TunedPI", "TimeOptimal", "time_optimal"]
