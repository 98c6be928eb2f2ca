"""Opening a rig by its URL: the one place that knows the backends (``hw_adapter.modbus`` today),
so the protocol (``hw_adapter.rigio``) and each backend import only downward."""
from __future__ import annotations

from .modbus import ModbusRig, parse_url
from .rigio import RigIO


def open_rig(url: str, torque_arm: float = 0.238, timeout: float = 0.05, regmap=None) -> RigIO:
    """A :class:`RigIO` for ``url`` (``modbus-tcp://HOST:PORT``, ``modbus-rtu:///dev/X?baud=&unit=``).

    Parameters
    ----------
    url : str
        Rig address.
    torque_arm : float
        Load-cell lever arm, m.
    timeout : float
        Per-request answer timeout, s.
    regmap : hw_adapter.regmap.RegisterMap or None
        Register layout (None: the shipped default map).
    """
    return ModbusRig(parse_url(url), torque_arm=torque_arm, timeout=timeout, regmap=regmap)
