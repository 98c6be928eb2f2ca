"""The one Policy protocol every controller implements (PID, PPO, exported, rig fallbacks)."""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


@runtime_checkable
class Policy(Protocol):
    """stable-baselines3's ``predict`` signature, with the action in amperes.

    ``obs`` has shape (8,) or (n, 8) (see ``mrb_gym.envs.observation``); the action has
    shape (1,) or (n, 1), coil current in A.  ``episode_start`` (n,) bool marks rows whose
    episode just began, so a stateful controller clears their memory.
    """

    name: str

    def reset(self) -> None: ...

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]: ...


#: Controller names every front end (evaluate.py, the rig loop) understands.
POLICY_NAMES = ("pid", "pid-tuned", "lead-pi", "pretrained", "excite")
#: The road task's controllers (``baselines.abs``); with a RoadPreset, ``pretrained`` is the road policy.
ROAD_POLICY_NAMES = ("no-abs", "abs-rule", "slip-pi", "abs-pid")


def make_policy(spec: str, preset: Any = "paper", dt: float = 0.01) -> tuple[str, Policy]:
    """(label, Policy) for a controller name or an exported-policy file.

    Parameters
    ----------
    spec : str
        ``pid`` (the paper's PID + shifting rule), ``pid-tuned`` (the python-control design,
        made for ``preset``), ``lead-pi`` (train.py's behaviour-cloning teacher, with the gains for
        ``preset``'s actuator), ``pretrained`` (the committed PPO export for ``preset``'s actuator,
        ``agents.exported.load_pretrained``), ``excite`` (the
        open-loop identification excitation of ``mrb_gym.excitation``, 60 s) or a path to an
        exported policy ``.npz``.
    preset : str or PlantParams
        The plant the model-based designs are made for (a preset name or parameter file).
    dt : float
        Control period, s.

    Raises
    ------
    ValueError
        One line naming the problem: an unknown name, a missing or unreadable file.
    """
    from pathlib import Path

    from . import presets
    from .road_presets import RoadPreset

    if spec in ROAD_POLICY_NAMES or isinstance(preset, RoadPreset):
        from baselines.abs import make_road_policy

        return make_road_policy(spec, preset if isinstance(preset, RoadPreset) else "vehicle", dt)
    params = presets.get_params(preset)
    if spec == "pid":
        from baselines.pid import PaperPID

        return "pid", PaperPID(dt=dt, i_max=float(np.max(params.i_max)))
    if spec == "pid-tuned":
        from baselines.tuned import TunedPI

        return "pid-tuned", TunedPI(params, dt=dt)
    if spec == "lead-pi":
        from agents.teacher import LeadPI

        return "lead-pi", LeadPI.for_preset(params, i_max=float(np.max(params.i_max)))
    if spec == "excite":
        from .excitation import make_policy as excitation

        return "excite", excitation(dt=dt, i_max=float(np.max(params.i_max)))
    if spec == "time-optimal":
        raise ValueError("time-optimal is a bound, not a policy: evaluate.py reports it for every "
                         "single-step scenario")
    path = Path(spec)
    if spec != "pretrained" and not path.exists():
        if not path.suffix:
            raise ValueError(f"unknown policy {spec!r}; expected one of {', '.join(POLICY_NAMES)} "
                             "or a policy file path")
        raise ValueError(f"unreadable policy file {spec}: no such file")
    from agents import exported

    try:
        pol = exported.load_pretrained(params) if spec == "pretrained" else exported.load_policy(path)
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"unreadable policy file: {str(e).splitlines()[0]}") from None
    return ("pretrained" if spec == "pretrained" else path.stem), pol
