"""The one Policy protocol every controller implements, and the registry that finds them by name.

Controllers live above the core (``baselines``, ``agents``); the core names them by
``"module:attr"`` strings, as Gymnasium's registration names env classes, so resolving a name
imports only the module that provides it (``pid`` needs neither torch nor python-control).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from .envs.observation import OBS_DIM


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


@dataclass(frozen=True)
class PolicySpec:
    """A registered controller.

    ``entry_point`` is ``"module:attr"`` (``attr`` may be dotted, e.g. a classmethod); the
    callable is called as ``factory(params)`` or, if ``periodic``, ``factory(params, dt=dt)``,
    with ``params`` a ``PlantParams`` and ``dt`` the control period in s.
    """

    name: str
    entry_point: str
    doc: str = ""
    periodic: bool = True


#: Registered controllers by name (``register_policy``).
registry: dict[str, PolicySpec] = {}
#: Loaders of policy files by suffix: ``"module:attr"`` called as ``loader(path)``.
file_loaders: dict[str, str] = {".npz": "agents.exported:load_policy", ".zip": "agents.sb3_policy:SB3Policy.load"}
DEFAULT_FILE_LOADER = ".npz"  # a policy file of another suffix is tried as an exported policy


def register_policy(name: str, entry_point: str, doc: str = "", periodic: bool = True) -> None:
    """Register a controller under ``name`` (see ``PolicySpec``); a name registered twice is an error."""
    if name in registry:
        raise ValueError(f"policy {name!r} is already registered ({registry[name].entry_point})")
    if ":" not in entry_point:
        raise ValueError(f"entry point {entry_point!r}: expected 'module:attr'")
    registry[name] = PolicySpec(name, entry_point, doc, periodic)


def load_entry_point(entry_point: str) -> Callable[..., Any]:
    """The object ``"module:attr.sub"`` names (imports the module)."""
    mod, _, attr = entry_point.partition(":")
    obj: Any = importlib.import_module(mod)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


register_policy("pid", "baselines.pid:PaperPID.for_plant", "the paper's PID + shifting rule")
register_policy("pid-tuned", "baselines.tuned:TunedPI", "the python-control design, made for the preset")
register_policy("lead-pi", "agents.teacher:LeadPI.for_plant",
                "train.py's behaviour-cloning teacher, gains for the preset's actuator")
register_policy("pretrained", "agents.exported:load_pretrained",
                "the committed PPO export for the preset's actuator", periodic=False)
register_policy("excite", "mrb_gym.excitation:ExcitationPolicy.for_plant",
                "the open-loop identification excitation (60 s)")

#: Controller names every front end (evaluate.py, the rig loop) understands.
POLICY_NAMES = tuple(registry)
#: The road task's controllers (``baselines.abs``, for a ``RoadPreset``: they read the road's
#: observation, so they are not in the rig's ``registry``); with a RoadPreset, ``pretrained`` is
#: the shipped road policy.
ROAD_POLICY_NAMES = ("no-abs", "abs-rule", "slip-pi", "abs-pid")


def make_policy(spec: str, preset: Any = "paper", dt: float = 0.01) -> tuple[str, Policy]:
    """(label, Policy) for a registered controller name or an exported-policy file.

    A learned policy acts at the period it was trained at (its ``control_period``, s, where it
    states one): a ``dt`` other than that is refused, since its frames, lead and gains are timed
    in periods.  Designed controllers (``pid``, ``slip-pi``, ...) are built for ``dt``.

    Parameters
    ----------
    spec : str
        A name in ``registry`` (``pid``, ``pid-tuned``, ``lead-pi``, ``pretrained``, ``excite``)
        or a path to a policy file (``file_loaders`` by suffix): ``.npz`` exported policies, ``.zip``
        stable-baselines3 models (PPO, SAC, TD3, TQC; VecNormalize statistics and action map found
        beside them: ``agents.sb3_policy``).
    preset : str or PlantParams
        The plant the model-based designs are made for (a preset name or parameter file).
    dt : float
        Control period, s.

    Returns
    -------
    (str, Policy)
        The name (or the file's stem) and the controller.

    Raises
    ------
    ValueError
        One line naming the problem: an unknown name, a missing or unreadable file.
    """
    label, pol = _make_policy(spec, preset, dt)
    period = getattr(pol, "control_period", None)
    if period is not None and abs(float(dt) / period - 1.0) > 1e-6:
        raise ValueError(f"{spec}: a policy trained to act every {period:g} s ({1.0 / period:g} Hz), asked to act "
                         f"every {float(dt):g} s ({1.0 / float(dt):g} Hz); run it at its own rate (a new rate "
                         "needs a policy trained at it)")
    return label, pol


def _make_policy(spec: str, preset: Any, dt: float) -> tuple[str, Policy]:
    from . import presets
    from .road_presets import RoadPreset

    if isinstance(preset, RoadPreset):
        make_road_policy = load_entry_point("baselines.abs:make_road_policy")  # by name: no upward import
        return make_road_policy(spec, preset, dt)
    if spec in ROAD_POLICY_NAMES:  # it would read the rig's observation as the road's
        raise ValueError(f"{spec} is a road controller (it reads MRBrakeRoad-v0's observation), not one for the "
                         "MR-brake rig: evaluate it with --suite road, run it with hw_adapter run --road")
    params = presets.get_params(preset)
    if spec in registry:
        s = registry[spec]
        factory = load_entry_point(s.entry_point)
        try:
            return spec, (factory(params, dt=dt) if s.periodic else factory(params))
        except (OSError, KeyError) as e:  # e.g. a shipped policy file missing from the install
            raise ValueError(f"policy {spec!r}: {str(e).splitlines()[0]}") from None
    if spec == "time-optimal":
        raise ValueError("time-optimal is a bound, not a policy: evaluate.py reports it for every "
                         "single-step scenario")
    path = Path(spec)
    if not path.exists():
        if not path.suffix:
            raise ValueError(f"unknown policy {spec!r}; expected one of {', '.join(registry)} "
                             "or a policy file path")
        raise ValueError(f"unreadable policy file {spec}: no such file")
    loader = load_entry_point(file_loaders.get(path.suffix, file_loaders[DEFAULT_FILE_LOADER]))
    try:
        pol = loader(path)
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"unreadable policy file: {str(e).splitlines()[0]}") from None
    if getattr(pol, "obs_dim", OBS_DIM) != OBS_DIM:  # an exported road policy (SB3 zips are checked on load)
        raise ValueError(f"{spec}: a policy of the road task (observations of {pol.obs_dim} entries), not of the "
                         f"MR-brake rig ({OBS_DIM}); it scores with --suite road")
    # a loader may label its policy (an SB3 zip: "<algo>:<stem>", so a zoo run's PPO and SAC
    # models, both <ENV_ID>.zip, do not collide)
    return getattr(pol, "label", path.stem), pol
