"""Classical controllers behind the Policy protocol."""
from .pid import PaperPID

__all__ = ["PaperPID"]
