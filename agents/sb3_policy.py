"""A ``Policy`` around a stable-baselines3 model: algorithm, VecNormalize statistics and action map found.

``SB3Policy.load("x.zip")`` scores any PPO, SAC, TD3 or TQC (sb3-contrib) model trained on an
MR-brake env, whichever tool wrote it:

* the algorithm is read from the zip's ``data`` entry (the policy class's module), so no loader
  is tried blindly and a foreign or malformed file is reported in one line;
* the VecNormalize statistics are found beside the model in train.py's layout and in
  rl-baselines3-zoo's (:func:`find_vecnormalize`);
* the action map is the one the model was trained with, read from its action space: a model acting
  in Box(-1, 1) (train.py's ``NormalizedActionVecEnv``, or the zoo's ``env_wrapper:
  gymnasium.wrappers.RescaleAction`` to [-1, 1]) goes through ``agents.scaling`` onto [0, i_max];
  a model trained on the env's own Box(0, i_max) acts in amperes already (SB3's ``predict`` clips
  PPO's Gaussian mean to the box and rescales the tanh-squashed SAC/TD3/TQC actors onto it).
"""
from __future__ import annotations

import json
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrb_gym.envs import observation as ob

from .scaling import ActionScaling, is_normalized_box

#: Policy-class module (as recorded in the zip's ``data``) -> algorithm.  PPO's MlpPolicy is SB3's
#: generic ActorCriticPolicy, which A2C shares; A2C is told apart by its missing PPO fields.
_POLICY_MODULES = {
    "stable_baselines3.common.policies": "PPO",
    "stable_baselines3.ppo.policies": "PPO",
    "stable_baselines3.sac.policies": "SAC",
    "stable_baselines3.td3.policies": "TD3",
    "sb3_contrib.tqc.policies": "TQC",
}
SUPPORTED = ("PPO", "SAC", "TD3", "TQC")


def read_zip_data(path: str | Path) -> dict:
    """The JSON ``data`` entry of an SB3 model zip (hyperparameters, spaces, policy class).

    Raises
    ------
    ValueError
        One line: not a file, not a zip, or a zip without SB3's ``data`` entry.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"SB3 model file not found: {p}")
    try:
        with zipfile.ZipFile(p) as z:
            if "data" not in z.namelist():
                raise ValueError(f"{p}: not a readable stable-baselines3 model (the zip has no 'data' entry)")
            raw = z.read("data")
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ValueError(f"{p}: not a readable stable-baselines3 model (not a zip file: {e})") from None
    try:
        data = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{p}: not a readable stable-baselines3 model (malformed 'data' entry: {e})") from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise ValueError(f"{p}: not a readable stable-baselines3 model ('data' has no policy_class)")
    return data


def detect_algo(data: dict, path: str | Path = "model") -> str:
    """``"PPO"``, ``"SAC"``, ``"TD3"`` or ``"TQC"`` from a zip's ``data`` (:func:`read_zip_data`)."""
    pc = data.get("policy_class")
    module = pc.get("__module__") if isinstance(pc, dict) else None
    algo = _POLICY_MODULES.get(module or "")
    if algo == "PPO" and not {"clip_range", "n_epochs"} <= set(data):
        algo = None  # A2C (same policy class): not among the supported algorithms
    if algo is None:
        raise ValueError(f"{path}: policy class from {module!r} is not one of the supported algorithms "
                         f"({', '.join(SUPPORTED)})")
    return algo


def algo_class(algo: str):
    """The SB3 (or sb3-contrib) class for an algorithm name."""
    if algo == "TQC":
        try:
            from sb3_contrib import TQC
        except ImportError:
            raise ValueError("a TQC model needs sb3-contrib: pip install sb3-contrib") from None
        return TQC
    import stable_baselines3 as sb3

    return getattr(sb3, algo)


def _zoo_env_name(run_dir: Path) -> str:
    """The env id of a zoo run directory ``<ENV_ID>_<N>`` (``_<uuid>`` appended with --uuid)."""
    return re.sub(r"_\d+(_[0-9a-f]{8}-[0-9a-f-]{27})?$", "", run_dir.name)


def find_vecnormalize(model_path: str | Path) -> Path | None:
    """The VecNormalize statistics saved beside an SB3 model, or None if it was trained without.

    Layouts searched, in this order:

    * train.py: ``model.zip`` + ``vecnormalize.pkl``, ``best_model.zip`` + ``best_vecnormalize.pkl``,
      checkpoints ``<prefix>_<N>_steps.zip`` + ``<prefix>_vecnormalize_<N>_steps.pkl`` (SB3's
      ``CheckpointCallback``);
    * rl-baselines3-zoo: ``logs/<algo>/<ENV_ID>_<exp>/`` holding ``<ENV_ID>.zip``, ``best_model.zip``
      and ``rl_model_<N>_steps.zip``, all with ``<ENV_ID>/vecnormalize.pkl`` (the zoo's own enjoy.py
      reads that one file for every model of the run).

    Raises
    ------
    ValueError
        Several candidate statistics and none named by the layout.
    """
    mp = Path(model_path)
    d, stem = mp.parent, mp.stem
    candidates = []
    if stem == "model":
        candidates.append(d / "vecnormalize.pkl")
    elif stem == "best_model":
        candidates.append(d / "best_vecnormalize.pkl")
    ck = re.fullmatch(r"(.+)_(\d+)_steps", stem)
    if ck:
        candidates.append(d / f"{ck[1]}_vecnormalize_{ck[2]}_steps.pkl")
    candidates += [d / stem / "vecnormalize.pkl", d / _zoo_env_name(d) / "vecnormalize.pkl"]
    for c in candidates:
        if c.is_file():
            return c
    zoo = sorted(d.glob("*/vecnormalize.pkl"))
    if len(zoo) > 1:
        raise ValueError(f"{mp}: several VecNormalize files beside the model ({', '.join(map(str, zoo))}); "
                         "which one belongs to it is not given by the zoo's or train.py's layout")
    return zoo[0] if zoo else None


def _zoo_config(model_path: Path) -> dict | None:
    """The zoo's saved hyperparameters (``<ENV_ID>/config.yml`` beside the model), or None."""
    d = model_path.parent
    for c in (d / model_path.stem / "config.yml", d / _zoo_env_name(d) / "config.yml"):
        if c.is_file():
            import yaml

            class _Loader(yaml.SafeLoader):
                """The zoo dumps an OrderedDict: read it as a list of pairs, run nothing."""

            _Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict",
                                    lambda ld, node: dict(ld.construct_sequence(node.value[0], deep=True)))
            try:
                return dict(yaml.load(c.read_text(), Loader=_Loader) or {})
            except (yaml.YAMLError, TypeError, ValueError, IndexError) as e:
                raise ValueError(f"{c}: unreadable zoo config ({str(e).splitlines()[0]})") from None
    return None


#: Zoo env wrappers that leave the observation alone: RescaleAction onto [-1, 1] (the zoo's advice for
#: PPO; its inverse is ``ActionScaling`` onto the env's box) and ClipAction (SB3's actions are in the box).
_RESCALE, _CLIP = "gymnasium.wrappers.RescaleAction", "gymnasium.wrappers.ClipAction"
#: zoo env wrappers that change neither what the network sees nor its action map (a training-time
#: episode cap: the road entry of configs/zoo/ppo.yml cuts its stops at 5 s)
_PASS_THROUGH = (_CLIP, "gymnasium.wrappers.TimeLimit")


def _zoo_action_scaling(model_path: Path, cfg: dict, frame_stack_ok: bool = False) -> ActionScaling | None:
    """The [-1, 1] -> A map of a zoo run with ``env_wrapper: RescaleAction(-1, 1)``; None without one.

    Raises ValueError for a wrapper that changes what the network sees (frame stacks unless
    ``frame_stack_ok``, observation wrappers, VecEnv wrappers): such a model cannot be run on the
    bare observation.
    """
    for key in ("vec_env_wrapper",) + (() if frame_stack_ok else ("frame_stack",)):
        if cfg.get(key):
            raise ValueError(f"{model_path}: trained with the zoo's {key} {cfg[key]!r}; only models on the "
                             "bare env (plus VecNormalize, RescaleAction, ClipAction, TimeLimit) can be scored")
    wrappers = cfg.get("env_wrapper") or []
    scaling = None
    for w in wrappers if isinstance(wrappers, list) else [wrappers]:
        name, kw = (next(iter(w.items())) if isinstance(w, dict) and len(w) == 1 else (w, {}))
        kw = kw or {}
        if name in _PASS_THROUGH:
            continue
        lo, hi = (np.asarray(kw.get(k, np.nan), dtype=float) for k in ("min_action", "max_action"))
        if name != _RESCALE or not (np.all(lo == -1.0) and np.all(hi == 1.0)):
            raise ValueError(f"{model_path}: trained with the zoo's env_wrapper {w!r}; only models on the bare "
                             "env (plus VecNormalize, RescaleAction to [-1, 1], ClipAction, TimeLimit) can be scored")
        scaling = ActionScaling(0.0, _zoo_i_max(model_path, cfg))
    return scaling


def _zoo_i_max(model_path: Path, cfg: dict) -> float:
    """A, the top of the env's action box in a zoo run: the preset's (or ``params``') driver limit,
    from the registered id's kwargs updated by the run's ``env_kwargs``."""
    import gymnasium as gym

    import mrb_gym  # registers the ids; ROAD_ENV_IDS
    from mrb_gym.presets import get_params

    env_id = _zoo_env_name(model_path.parent)
    kwargs = dict(gym.spec(env_id).kwargs) if env_id in gym.registry else {}
    kwargs.update(cfg.get("env_kwargs") or {})
    if env_id in mrb_gym.ROAD_ENV_IDS:
        from mrb_gym.road_presets import get_road_preset

        return get_road_preset(kwargs.get("preset", "vehicle")).i_max
    return float(np.max(get_params(kwargs.get("params") or kwargs.get("preset", "paper")).i_max))


def load_vecnormalize(path: str | Path, obs_dim: int = ob.OBS_DIM, task: str = "MR-brake") -> Any:
    """A frozen VecNormalize (statistics only, no env) from a ``.pkl`` written by ``VecNormalize.save``,
    for observations of ``obs_dim`` entries (``task`` names them in the error)."""
    import pickle

    vp = Path(path)
    try:
        with open(vp, "rb") as f:
            norm = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as e:
        raise ValueError(f"{vp}: not a readable VecNormalize file ({type(e).__name__}: {e})") from None
    if not hasattr(norm, "normalize_obs") or not hasattr(norm, "obs_rms"):
        raise ValueError(f"{vp}: not a VecNormalize file (holds a {type(norm).__name__})")
    norm.training = False
    if getattr(norm, "norm_obs", True) and np.shape(norm.obs_rms.mean) != (obs_dim,):
        raise ValueError(f"{vp}: observation statistics of shape {np.shape(norm.obs_rms.mean)}; "
                         f"{task} observations have shape ({obs_dim},)")
    return norm


class SB3Policy:
    """Amperes out of an SB3 actor on VecNormalize-normalized observations.

    Parameters
    ----------
    model : stable_baselines3 BaseAlgorithm
        PPO, SAC, TD3 or TQC with a (1,) Box action space: Box(-1, 1) (train.py, through
        ``scaling``) or the env's Box(0, i_max) in A (rl-baselines3-zoo; SB3 maps onto it).
    obs_norm : VecNormalize or None
        Its frozen observation statistics are applied before the network (None: raw obs).
    scaling : ActionScaling, optional
        The [-1, 1] -> A map of a Box(-1, 1) model (default ``ActionScaling()`` = [0, 8] A);
        must be None for a model acting in amperes.
    name : str
        Shown by evaluate.py.
    accel_filter : float
        β of the deceleration filter the model was trained behind (train.py's ``env.accel_filter``,
        ``mrb_gym.envs.observation.DecelFilter``); 1: the raw entry.
    """

    def __init__(self, model: Any, obs_norm: Any = None, scaling: ActionScaling | None = None,
                 name: str = "ppo-sb3", accel_filter: float = 1.0) -> None:
        space = model.action_space
        self.check_spaces(model, name)
        self.normalized = is_normalized_box(space)
        if not self.normalized and scaling is not None:
            raise ValueError(f"{name}: the model acts in amperes ({space}); a [-1, 1] scaling does not apply")
        self.model, self.obs_norm, self.name = model, obs_norm, name
        self.label = name  # evaluate.py's column (mrb_gym.policy.make_policy)
        self.scaling = (scaling or ActionScaling()) if self.normalized else None
        self.algo = type(model).__name__
        self._filter = ob.DecelFilter(accel_filter)

    @staticmethod
    def check_spaces(model: Any, where: str) -> None:
        """ValueError unless ``model`` acts in a (1,) Box on the 8-entry MR-brake observation."""
        _check_action_space(model, where)
        shape = getattr(model.observation_space, "shape", None)
        if shape != (ob.OBS_DIM,):
            hint = "; a road model scores with --suite road" if is_road_model(model) else ""
            raise ValueError(f"{where}: trained on observations of shape {shape}; "
                             f"MR-brake observations have shape ({ob.OBS_DIM},){hint}")

    @property
    def accel_filter(self) -> float:
        """β of the deceleration filter the model was trained behind (1: the raw entry)."""
        return self._filter.beta

    def reset(self) -> None:
        """Forget the filtered deceleration (an MLP is otherwise stateless)."""
        self._filter.reset()

    def normalize(self, obs: NDArray) -> NDArray[np.float32]:
        """Observation (n, 8) as the network sees it."""
        o = np.asarray(obs, dtype=np.float32)
        return self.obs_norm.normalize_obs(o) if self.obs_norm is not None else o

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Coil current in A, shape (1,) for obs (8,), (n, 1) for obs (n, 8)."""
        o = np.asarray(obs, dtype=np.float32)
        single = o.ndim == 1
        o2 = o.reshape(1, -1) if single else o
        if o2.shape[1:] != (ob.OBS_DIM,):
            raise ValueError(f"{self.name}: observation must have shape (8,) or (n, 8), got {o.shape}")
        if self.accel_filter < 1.0:
            o2 = self._filter(o2, episode_start)
        y, _ = self.model.predict(self.normalize(o2), deterministic=deterministic)
        y = np.asarray(y, dtype=np.float32).reshape(-1, 1)
        a = self.scaling.to_amps(y) if self.scaling is not None else y  # else SB3 mapped it onto the box
        return (a.reshape(1) if single else a), state

    @classmethod
    def load(cls, model_path: str | Path, vecnormalize_path: str | Path | None = "auto",
             scaling: ActionScaling | None = None, name: str | None = None,
             loaded: tuple[Any, str] | None = None) -> SB3Policy:
        """Load an SB3 model zip and its VecNormalize statistics.

        Parameters
        ----------
        model_path : path
            A PPO, SAC, TD3 or TQC ``.zip`` (train.py's, rl-baselines3-zoo's or any SB3 ``save``).
        vecnormalize_path : path, None or "auto"
            ``"auto"`` (default): :func:`find_vecnormalize`, warning if a model has none and no zoo
            config says it was trained without; None: raw observations.
        scaling : ActionScaling, optional
            For a Box(-1, 1) model; default: the zoo's RescaleAction onto the env's box, or train.py's
            ``action_scaling.json`` beside the model (``ActionScaling.beside``), or [0, 8] A.
        name : str, optional
            Label; default ``<algo>:<file stem>``.
        loaded : (model, algorithm), optional
            The model already read from ``model_path`` (``load_model``), so it is not read twice.

        Raises
        ------
        ValueError
            One line naming the file: not an SB3 zip, an unsupported algorithm, unreadable statistics,
            a model for other observation or action spaces.
        """
        mp = Path(model_path)
        model, algo = loaded or load_model(mp)
        cls.check_spaces(model, str(mp))
        norm, scaling, _ = _found_beside(mp, model, vecnormalize_path, scaling)
        return cls(model, norm, scaling, name or f"{algo.lower()}:{mp.stem}", accel_filter=train_py_accel_filter(mp))


def train_py_accel_filter(mp: Path) -> float:
    """β of ``env.accel_filter`` in the ``config.json`` of the train.py run that holds the model at
    ``mp`` (its run directory, or the ``checkpoints/`` in it); 1.0 with no such file or key."""
    run = mp.parent.parent if mp.parent.name == "checkpoints" else mp.parent
    p = run / "config.json"
    if not p.is_file():
        return 1.0
    try:
        cfg = json.loads(p.read_text())
        beta = cfg["config"]["env"].get("accel_filter", 1.0) if isinstance(cfg.get("config"), dict) else 1.0
    except (ValueError, KeyError, AttributeError, TypeError) as e:
        raise ValueError(f"{p}: not a readable train.py run config ({type(e).__name__}: {e})") from None
    try:
        return ob.DecelFilter(beta).beta
    except ValueError as e:
        raise ValueError(f"{p}: env.{e}") from None


def load_model(mp: Path) -> tuple[Any, str]:
    """(model, algorithm name) of an SB3 zip; ValueError naming the file if it is not one we read."""
    algo = detect_algo(read_zip_data(mp), mp)
    cls_ = algo_class(algo)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SB3's "could not deserialize" notes for lr schedules etc.
            return cls_.load(mp, device="cpu"), algo
    except Exception as e:  # noqa: BLE001  zipfile/pickle/torch errors: report the file, not the internals
        msg = str(e).splitlines()[0] if str(e) else ""
        raise ValueError(f"{mp}: not a readable stable-baselines3 {algo} model ({type(e).__name__}: {msg})") from None


def _found_beside(mp: Path, model: Any, vecnormalize_path: "str | Path | None", scaling: ActionScaling | None,
                  obs_dim: int = ob.OBS_DIM, task: str = "MR-brake", default_scaling: ActionScaling | None = None,
                  ) -> tuple[Any, ActionScaling | None, dict | None]:
    """(VecNormalize or None, action scaling, zoo config or None) for the model at ``mp``, as the
    tool that trained it left them beside it (``SB3Policy.load``'s parameters; ``default_scaling``
    for a Box(-1, 1) model with no saved scaling, else [0, 8] A)."""
    norm = None
    cfg = _zoo_config(mp)
    if cfg is not None:
        zoo_scaling = _zoo_action_scaling(mp, cfg, frame_stack_ok=obs_dim != ob.OBS_DIM)
        if scaling is None and zoo_scaling is not None:
            scaling = zoo_scaling
    if vecnormalize_path == "auto":
        found = find_vecnormalize(mp)
        if found is not None:
            norm = load_vecnormalize(found, obs_dim, task)
        elif cfg is not None and cfg.get("normalize"):
            raise ValueError(f"{mp}: the zoo config says normalize: {cfg['normalize']!r} but no "
                             "vecnormalize.pkl is beside the model")
        elif cfg is None:
            warnings.warn(f"{mp}: no VecNormalize statistics found beside the model; using raw "
                          "observations", UserWarning, stacklevel=3)
    elif vecnormalize_path is not None:
        norm = load_vecnormalize(vecnormalize_path, obs_dim, task)
    if scaling is None and is_normalized_box(model.action_space):
        # train.py's action_scaling.json (beside the run's zips; checkpoints/ sits one level down)
        beside = mp.parent.parent if mp.parent.name == "checkpoints" else mp.parent
        if (beside / ActionScaling.FILE).is_file() or default_scaling is None:
            scaling = ActionScaling.beside(beside / mp.name)
        else:
            scaling = default_scaling
    return norm, scaling, cfg


def _check_action_space(model: Any, where: str) -> None:
    """ValueError unless ``model`` acts in a (1,) Box: one coil current."""
    space = model.action_space
    if getattr(space, "shape", None) != (1,) or not hasattr(space, "low"):
        raise ValueError(f"{where}: expected a model acting in a (1,) Box (coil current), got {space}")


def road_parts(model_path: str | Path, i_max: float, vecnormalize_path: "str | Path | None" = "auto",
               loaded: tuple[Any, str] | None = None) -> tuple[Any, str, Any, ActionScaling | None, int]:
    """(model, algorithm, VecNormalize or None, action scaling or None, frame stack k) of an SB3 model
    trained on ``MRBrakeRoad-v0``: what :func:`load_road` exports (see there); ``loaded`` as for
    :meth:`SB3Policy.load`."""
    from mrb_gym.envs.road import OBS_DIM as ROAD_DIM

    mp = Path(model_path)
    model, algo = loaded or load_model(mp)
    _check_action_space(model, str(mp))
    space, shape = model.action_space, getattr(model.observation_space, "shape", None)
    if shape is None or len(shape) != 1 or shape[0] % ROAD_DIM:
        raise ValueError(f"{mp}: trained on observations of shape {shape}; road observations have "
                         f"shape ({ROAD_DIM},), or ({ROAD_DIM}·k,) for a stack of k")
    k = shape[0] // ROAD_DIM
    norm, scaling, cfg = _found_beside(mp, model, vecnormalize_path, None, ROAD_DIM, "road",
                                       ActionScaling(0.0, float(i_max)))
    if cfg is not None and int(cfg.get("frame_stack") or 1) != k:
        raise ValueError(f"{mp}: the zoo config says frame_stack: {cfg.get('frame_stack')!r} but the model "
                         f"sees {k} road observations at once")
    return model, algo, norm, (scaling if is_normalized_box(space) else None), k


def is_road_model(model: Any) -> bool:
    """Whether an SB3 model was trained on road observations (7·k entries) rather than the rig's 8."""
    from mrb_gym.envs.road import OBS_DIM as ROAD_DIM

    shape = getattr(model.observation_space, "shape", None) or ()
    return len(shape) == 1 and shape[0] != ob.OBS_DIM and shape[0] % ROAD_DIM == 0


def load_road(model_path: str | Path, i_max: float, vecnormalize_path: "str | Path | None" = "auto") -> Any:
    """An SB3 model trained on ``MRBrakeRoad-v0`` as its exported numpy policy (``agents.exported``).

    The road task's policies may see a stack of their last k observations (train.py's road config
    ``frame_stack``, the zoo's ``frame_stack``): k is the model's observation size over the road
    observation's 7 entries, and the export keeps the stack between calls as SB3's ``VecFrameStack``
    over ``VecNormalize`` did.  The statistics and the action map are found as for
    :meth:`SB3Policy.load`; a Box(-1, 1) model with no saved map goes onto [0, ``i_max``] A.
    ``python -m agents.export`` checks the same conversion against SB3's own ``predict``.

    Raises
    ------
    ValueError
        One line naming the file: not an SB3 zip, an unsupported algorithm, a model for other spaces
        (a rig model among them), unreadable statistics, a zoo frame stack that disagrees with it.
    """
    from .exported import from_sb3

    mp = Path(model_path)
    model, algo, norm, scaling, k = road_parts(mp, i_max, vecnormalize_path)
    label = f"{algo.lower()}:{mp.stem}"
    exp = from_sb3(model, norm, scaling, {"name": label, "source": str(mp)}, frame_stack=k)
    exp.label = label
    return exp
