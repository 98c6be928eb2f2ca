"""Classical controllers behind the Policy protocol, and the time-optimal reference bound."""
from .pid import PaperPID
from .time_optimal import TimeOptimal, time_optimal
from .tuned import TunedPI

__all__ = ["PaperPID", "TunedPI", "TimeOptimal", "time_optimal"]
