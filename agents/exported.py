"""Torch-free policy file: export an SB3 actor (PPO, SAC, TD3, TQC) to ``.npz`` and run it with numpy.

File format (numpy ``.npz``, no pickles; ``FORMAT_VERSION`` = 3, or 4 for a file that needs
``mean_clip``, or 5 for one that needs ``accel_filter``; version-1 and -2 files still load):

=====================  =========================================================
``format_version``     int, 3 (4: with ``mean_clip``; 5: with ``accel_filter``; 2: without ``frame_stack``;
                       1: also without ``output_map``)
``activation``         str, ``tanh`` or ``relu`` (hidden layers; the output layer is linear)
``n_layers``           int L, number of Linear layers including the output layer
``W{k}``, ``b{k}``     float32 (out, in) and (out,), k = 0 … L−1, y = W x + b
``obs_mean``           float64 (8,) (rig) or (7,) (road), VecNormalize running mean of the raw observation
``obs_var``            float64, same shape, running variance
``obs_clip``           float, normalized observations are clipped to ±obs_clip
``obs_epsilon``        float, x_n = clip((x − mean) / sqrt(var + epsilon), ±clip)
``action_low_A``       float, A: the low end of the output map (below)
``action_high_A``      float, A: the high end of the output map
``output_map``         str (version 2), how the network output y becomes a current i in A:
                       ``clip``: i = low + (clip(y, −1, 1) + 1)/2 · (high − low)  (version 1's
                       only map: train.py's PPO through ``agents.scaling.ActionScaling``);
                       ``tanh``: i = low + (tanh(y) + 1)/2 · (high − low)  (SAC, TD3, TQC: SB3's
                       squashed actors, rescaled onto the action box);
                       ``amps``: i = clip(y, low, high)  (PPO trained on the env's ampere box,
                       e.g. by rl-baselines3-zoo: SB3 clips the Gaussian mean to the box)
``frame_stack``        int k ≥ 1 (version 3; older files: 1), observations the network sees at once:
                       the last k normalized observations, oldest first (SB3's ``VecFrameStack`` over
                       ``VecNormalize``); at an episode start the older slots hold the mean (0 once
                       normalized), so ``W0`` has k × (observation size) inputs
``mean_clip``          float c > 0 (version 4 only): the ``tanh`` map takes tanh(clip(y, −c, c)) (SB3's
                       gSDE SAC and TQC clip their mean with a Hardtanh, ``clip_mean``); written
                       only when set, so a loader that does not know it refuses the file
``accel_filter``       float β in (0, 1) (version 5 only; may come with ``mean_clip``): the raw deceleration
                       entry of a rig observation is filtered, a_f ← a_f + β (a − a_f) from a_f = a at an
                       episode's first observation (``mrb_gym.envs.observation.DecelFilter``, train.py's
                       ``env.accel_filter``), before the normalization; written only when set
``metadata``           str, JSON: training config, package versions, run name, algorithm
=====================  =========================================================

A policy with ``frame_stack`` > 1 keeps the last k observations of each row between ``predict``
calls and clears a row on its ``episode_start`` (or all rows on ``reset``); one with an
``accel_filter`` keeps each row's filtered deceleration the same way.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrb_gym.envs import observation as ob
from mrb_gym.envs.road import OBS_DIM as ROAD_OBS_DIM

from .scaling import ActionScaling, is_normalized_box

FORMAT_VERSION = 3
#: s, the control period of every training run here (the rig envs' default dt, the road presets' dt)
TRAINING_PERIOD = 0.01
MEAN_CLIP_VERSION = 4  # the version of a file with a finite mean_clip
ACCEL_FILTER_VERSION = 5  # the version of a file with an accel_filter below 1
READABLE_VERSIONS = (1, 2, 3, 4, 5)
OUTPUT_MAPS = ("clip", "tanh", "amps")
_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class ExportedPolicy:
    """Numpy inference of an exported MLP actor; implements ``mrb_gym.policy.Policy`` (A out).

    Parameters
    ----------
    weights : list of (W, b)
        Linear layers, W of shape (out, in).
    activation : str
        Hidden activation, ``tanh`` or ``relu``.
    obs_mean, obs_var : ndarray (8,)
        Observation normalization statistics.
    obs_clip, obs_epsilon : float
        Normalization clip and epsilon (VecNormalize's ``clip_obs`` and ``epsilon``).
    scaling : ActionScaling
        The ends (A) of the output map.
    metadata : dict
        Free-form (config, versions).
    output_map : str
        ``clip``, ``tanh`` or ``amps``: network output to A (module docstring).
    frame_stack : int
        How many consecutive observations the network sees (module docstring); 1: stateless.
    mean_clip : float
        c of the ``tanh`` map's tanh(clip(y, −c, c)) (gSDE SAC/TQC's ``clip_mean``); inf: no clip.
    accel_filter : float
        β of the deceleration filter in (0, 1] (module docstring); 1: the raw entry.  Rig policies only.
    """

    def __init__(self, weights: list[tuple[NDArray, NDArray]], activation: str, obs_mean: NDArray,
                 obs_var: NDArray, obs_clip: float, obs_epsilon: float, scaling: ActionScaling,
                 metadata: dict | None = None, name: str = "ppo", output_map: str = "clip",
                 frame_stack: int = 1, mean_clip: float = np.inf, accel_filter: float = 1.0) -> None:
        if output_map not in OUTPUT_MAPS:
            raise ValueError(f"unknown output_map {output_map!r}; expected one of {', '.join(OUTPUT_MAPS)}")
        self.output_map = output_map
        if not (isinstance(mean_clip, (int, float, np.floating)) and mean_clip > 0):  # NaN fails too
            raise ValueError(f"mean_clip must be a number > 0 (inf: none), got {mean_clip!r}")
        if np.isfinite(mean_clip) and output_map != "tanh":
            raise ValueError(f"mean_clip applies to the tanh output map only, not {output_map!r}")
        self.mean_clip = float(mean_clip)
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, (int, np.integer)) or frame_stack < 1:
            raise ValueError(f"frame_stack must be an integer >= 1, got {frame_stack!r}")
        self.frame_stack = int(frame_stack)
        self._frames: NDArray | None = None  # (n, k·d) raw observations, oldest first
        if activation not in _ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; expected one of {sorted(_ACTIVATIONS)}")
        self.weights = [(np.asarray(W, np.float32), np.asarray(b, np.float32)) for W, b in weights]
        # torch computes the actor in float32; so do we, which keeps parity with SB3 ~1e-7
        self._layers = [(np.ascontiguousarray(W.T), b) for W, b in self.weights]
        self.activation = activation
        self._act = _ACTIVATIONS[activation]
        self.obs_mean = np.asarray(obs_mean, np.float64)
        self.obs_var = np.asarray(obs_var, np.float64)
        self.obs_clip, self.obs_epsilon = float(obs_clip), float(obs_epsilon)
        # every frame is normalized with the same statistics (VecNormalize runs before the stacking)
        self._mean_k = np.tile(self.obs_mean, self.frame_stack)
        self._inv_std = np.tile(1.0 / np.sqrt(self.obs_var + self.obs_epsilon), self.frame_stack)
        self.scaling, self.metadata, self.name = scaling, metadata or {}, name
        self._filter = ob.DecelFilter(accel_filter)  # raises naming a bad β
        if self.accel_filter < 1.0 and self.obs_mean.size != ob.OBS_DIM:
            raise ValueError(f"accel_filter applies to the rig's {ob.OBS_DIM}-entry observation, "
                             f"not to {self.obs_mean.size} entries")

    @property
    def control_period(self) -> float | None:
        """s, the period the policy was trained to act at: ``metadata["control_period_s"]``, else 0.01 s for a
        file from this project's training (its ``config``: every rig and road training runs at 0.01 s);
        None where the file does not say (an export of an outside SB3 or zoo model)."""
        if "control_period_s" in self.metadata:
            return float(self.metadata["control_period_s"])
        return TRAINING_PERIOD if isinstance(self.metadata.get("config"), dict) else None

    @property
    def obs_dim(self) -> int:
        """Entries of one observation it reads: 8 (the rig task) or 7 (the road task)."""
        return len(self.obs_mean)

    @property
    def accel_filter(self) -> float:
        """β of the deceleration filter (1: the raw entry)."""
        return self._filter.beta

    def reset(self) -> None:
        """Forget the stacked observations and the filtered deceleration (a stateless policy has none)."""
        self._frames = None
        self._filter.reset()

    def _stack(self, o2: NDArray, episode_start: NDArray | None) -> NDArray:
        """Push this period's observations (n, d) into each row's last k; returns (n, k·d)."""
        n, d = o2.shape
        if self._frames is None or self._frames.shape[0] != n:
            self._frames = np.tile(self._mean_k, (n, 1))
        elif episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if start.shape != (n,):
                raise ValueError(f"{self.name}: episode_start must have shape ({n},), got {np.shape(episode_start)}")
            self._frames[start] = self._mean_k  # a mean frame is 0 once normalized: SB3's zero padding
        self._frames = np.concatenate([self._frames[:, d:], np.asarray(o2, np.float64)], axis=1)
        return self._frames

    def net_action(self, obs: NDArray) -> NDArray[np.float32]:
        """The network's deterministic output (before clip and scaling), shape (n, 1), for raw
        observations (n, k·d): the last k of each row, oldest first."""
        x = np.clip((np.asarray(obs, np.float64) - self._mean_k) * self._inv_std, -self.obs_clip, self.obs_clip)
        x = x.astype(np.float32)
        last = len(self._layers) - 1
        for k, (Wt, b) in enumerate(self._layers):
            x = x @ Wt + b
            if k < last:
                x = self._act(x)
        return x

    def predict(self, obs: NDArray, state: Any = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Coil current in A, shape (1,) for obs (8,), (n, 1) for obs (n, 8).  Always deterministic."""
        o = np.asarray(obs)
        single = o.ndim == 1
        o2 = o.reshape(1, -1) if single else o
        d = self.obs_dim
        if o2.ndim != 2 or o2.shape[1] != d:
            raise ValueError(f"{self.name}: observation must have shape ({d},) or (n, {d}), got {o.shape}")
        if self.accel_filter < 1.0:
            o2 = self._filter(o2, episode_start)
        if self.frame_stack > 1:
            o2 = self._stack(o2, episode_start)
        a = self.to_amps(self.net_action(o2))
        return (a.reshape(1) if single else a), state

    def to_amps(self, y: NDArray) -> NDArray[np.float32]:
        """A from the network output ``y`` through ``output_map`` (float32, as SB3 computes it)."""
        if self.output_map == "amps":
            return np.clip(y, np.float32(self.scaling.low), np.float32(self.scaling.high)).astype(np.float32)
        if self.output_map == "tanh":
            c = np.float32(self.mean_clip)
            return self.scaling.to_amps(np.tanh(np.clip(y, -c, c) if np.isfinite(c) else y))
        return self.scaling.to_amps(y)

    def save(self, path: str | Path) -> Path:
        """Write the policy file (see module docstring); returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {f"W{k}": W for k, (W, _) in enumerate(self.weights)}
        arrays.update({f"b{k}": b for k, (_, b) in enumerate(self.weights)})
        if np.isfinite(self.mean_clip):
            arrays["mean_clip"] = np.float64(self.mean_clip)
        if self.accel_filter < 1.0:
            arrays["accel_filter"] = np.float64(self.accel_filter)
        version = (ACCEL_FILTER_VERSION if "accel_filter" in arrays else
                   MEAN_CLIP_VERSION if "mean_clip" in arrays else FORMAT_VERSION)
        with open(p, "wb") as f:  # a file object: np.savez would otherwise append ".npz"
            np.savez_compressed(
                f, format_version=np.int64(version), activation=np.str_(self.activation),
                n_layers=np.int64(len(self.weights)), obs_mean=self.obs_mean, obs_var=self.obs_var,
                obs_clip=np.float64(self.obs_clip), obs_epsilon=np.float64(self.obs_epsilon),
                action_low_A=np.float64(self.scaling.low), action_high_A=np.float64(self.scaling.high),
                output_map=np.str_(self.output_map), frame_stack=np.int64(self.frame_stack),
                metadata=np.str_(json.dumps(self.metadata, sort_keys=True, default=str)), **arrays)
        return p


def _mlp_layers(modules: Any, where: str) -> tuple[list[tuple[NDArray, NDArray]], str | None, bool]:
    """(Linear layers, the one hidden activation, whether the stack ends in Tanh) of an nn.Sequential."""
    import torch.nn as nn

    layers: list[tuple[NDArray, NDArray]] = []
    acts: list[str] = []
    for m in modules:
        if isinstance(m, nn.Linear):
            layers.append((m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy()))
        elif isinstance(m, (nn.Tanh, nn.ReLU)):
            acts.append("tanh" if isinstance(m, nn.Tanh) else "relu")
        else:
            raise ValueError(f"from_sb3: unsupported layer {type(m).__name__} in the {where}")
    mods = list(modules)
    final_tanh = bool(mods) and isinstance(mods[-1], nn.Tanh) and len(acts) == len(layers)
    hidden = acts[:-1] if final_tanh else acts
    if len(set(hidden)) > 1:
        raise ValueError("from_sb3: mixed activations are not supported")
    return layers, (hidden[0] if hidden else None), final_tanh


def from_sb3(model: Any, obs_norm: Any = None, scaling: ActionScaling | None = None,
             metadata: dict | None = None, frame_stack: int = 1, accel_filter: float = 1.0) -> ExportedPolicy:
    """Extract the deterministic actor of an SB3 PPO, SAC, TD3 or TQC ``MlpPolicy``.

    Parameters
    ----------
    model : stable_baselines3 PPO, SAC, TD3 or sb3_contrib TQC
        On (normalized) 8-entry observations, acting in Box(-1, 1, (1,)) (train.py's
        ``NormalizedActionVecEnv``) or in the env's ampere box Box(low, high, (1,)).
    obs_norm : VecNormalize, optional
        Source of the observation statistics; None exports an identity normalization.
    scaling : ActionScaling, optional
        The [-1, 1] -> A map of a Box(-1, 1) model (default [0, 8] A); for an ampere-box model it
        is the box itself and must not be given.
    frame_stack, accel_filter : int, float
        The observation preprocessing the model was trained behind (``ExportedPolicy``).
    """
    import torch.nn as nn
    from stable_baselines3.common.torch_layers import FlattenExtractor

    pol, space = model.policy, model.action_space
    mean_clip = np.inf
    if getattr(space, "shape", None) != (1,):
        raise ValueError(f"from_sb3: expected a (1,) Box action space (coil current), got {space}")
    normalized = is_normalized_box(space)
    if normalized:
        scaling = scaling or ActionScaling()
    elif scaling is not None:
        raise ValueError(f"from_sb3: the model acts in amperes ({space}); a [-1, 1] scaling does not apply")
    else:
        scaling = ActionScaling(float(space.low[0]), float(space.high[0]))
    actor = getattr(pol, "actor", None)
    if actor is None:  # PPO's ActorCriticPolicy: Gaussian mean = action_net(policy_net(x))
        if not isinstance(pol.pi_features_extractor, FlattenExtractor):
            raise ValueError("from_sb3: only the default flatten features extractor is supported")
        if getattr(pol, "squash_output", False):
            raise ValueError("from_sb3: squashed (gSDE) outputs are not supported")
        layers, act_name, _ = _mlp_layers(list(pol.mlp_extractor.policy_net) + [pol.action_net], "policy network")
        output_map = "clip" if normalized else "amps"  # SB3 clips the mean to the box before any scaling
    else:
        if not isinstance(actor.features_extractor, FlattenExtractor):
            raise ValueError("from_sb3: only the default flatten features extractor is supported")
        if hasattr(actor, "latent_pi"):  # SAC, TQC: tanh(mu(latent_pi(x)))
            mu = actor.mu
            if getattr(actor, "use_sde", False) and isinstance(mu, nn.Sequential):
                # gSDE: mu = Sequential(Linear, Hardtanh(−clip_mean, clip_mean)); its mean is clipped
                # before the tanh (SB3's TanhBijector of the Gaussian's mean)
                clip = mu[-1] if len(mu) == 2 else None
                if not (isinstance(clip, nn.Hardtanh) and clip.min_val == -clip.max_val > -np.inf):
                    raise ValueError(f"from_sb3: a gSDE actor's mean must be Linear + symmetric Hardtanh, got {mu}")
                mu, mean_clip = mu[0], float(clip.max_val)
            layers, act_name, _ = _mlp_layers(list(actor.latent_pi) + [mu], "actor")
        else:  # TD3: mu(x) ends in Tanh
            layers, act_name, final_tanh = _mlp_layers(actor.mu, "actor")
            if not final_tanh:
                raise ValueError("from_sb3: a TD3 actor must end in Tanh")
        output_map = "tanh"  # SB3's squashed actors: rescaled from [-1, 1] onto the box
    width = int(np.prod(pol.observation_space.shape))
    if width % frame_stack:
        raise ValueError(f"from_sb3: the model's {width} inputs are not {frame_stack} stacked observations")
    if obs_norm is not None and getattr(obs_norm, "norm_obs", True):
        rms = obs_norm.obs_rms
        mean, var, clip, eps = rms.mean, rms.var, obs_norm.clip_obs, obs_norm.epsilon
        if np.size(mean) * frame_stack != width:
            raise ValueError(f"from_sb3: {frame_stack} × {np.size(mean)} normalized entries do not fill the model's "
                             f"{width} inputs")
    else:  # identity normalization: (x − 0)/sqrt(1 − 0) and a clip that never binds
        d = width // frame_stack
        mean, var, clip, eps = np.zeros(d), np.ones(d), np.inf, 0.0
    meta = {"algo": type(model).__name__, **(metadata or {})}
    return ExportedPolicy(layers, act_name or "tanh", mean, var, clip, eps, scaling, meta,
                          name=meta.get("name", "ppo"), output_map=output_map, frame_stack=frame_stack,
                          mean_clip=mean_clip, accel_filter=accel_filter)


def _check_layers(p: Path, weights: list, obs_dim: int) -> None:
    """The layers chain from ``obs_dim`` inputs to one output, with finite weights (else ValueError)."""
    width = obs_dim
    for k, (W, b) in enumerate(weights):
        if W.ndim != 2 or W.shape[1] != width or b.shape != (W.shape[0],):
            raise ValueError(f"{p}: layer {k} has shapes W{W.shape}, b{b.shape}; expected W(out, {width}), b(out,)")
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
            raise ValueError(f"{p}: layer {k} holds NaN or inf weights")
        width = W.shape[0]
    if width != 1:
        raise ValueError(f"{p}: the output layer has {width} outputs; expected 1 (coil current)")


def _versioned_fields(p: Path, d: dict) -> tuple[str, int, float, float]:
    """(output_map, frame_stack, mean_clip, accel_filter) of a file, with the defaults of the
    versions before each field; a file of a version that needs a field but lacks it is refused
    (ValueError naming it).  ``mean_clip`` is required in version 4 and optional in 5."""
    version = int(d["format_version"])
    if version not in READABLE_VERSIONS:
        raise ValueError(f"{p}: format_version {version}, this loader reads {READABLE_VERSIONS}")
    values = []
    for key, since, needed, default in (("output_map", 2, True, "clip"), ("frame_stack", 3, True, 1),
                                        ("mean_clip", MEAN_CLIP_VERSION, version == MEAN_CLIP_VERSION, np.inf),
                                        ("accel_filter", ACCEL_FILTER_VERSION, True, 1.0)):
        if version >= since and needed and key not in d:
            raise ValueError(f"{p}: a format_version {version} file needs {key}")
        values.append(d[key].item() if version >= since and key in d else default)
    output_map, frame_stack, mean_clip, beta = str(values[0]), int(values[1]), float(values[2]), float(values[3])
    if not mean_clip > 0:
        raise ValueError(f"{p}: mean_clip must be > 0, got {mean_clip}")
    if not 0.0 < beta <= 1.0:
        raise ValueError(f"{p}: accel_filter must be in (0, 1], got {beta}")
    return output_map, frame_stack, mean_clip, beta


def load_policy(path: str | Path) -> ExportedPolicy:
    """Load an exported policy file; a missing, truncated or malformed file raises ValueError naming it."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"policy file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError, zipfile.LargeZipFile) as e:
        raise ValueError(f"{p}: not a readable policy file (truncated or not an .npz export): {e}") from None
    need = ("format_version", "activation", "n_layers", "obs_mean", "obs_var", "obs_clip", "obs_epsilon",
            "action_low_A", "action_high_A")
    missing = [k for k in need if k not in d]
    if missing:
        raise ValueError(f"{p}: not a policy export, missing {missing}")
    output_map, frame_stack, mean_clip, accel_filter = _versioned_fields(p, d)
    if frame_stack < 1:
        raise ValueError(f"{p}: frame_stack must be >= 1, got {frame_stack}")
    if output_map not in OUTPUT_MAPS:
        raise ValueError(f"{p}: unknown output_map {output_map!r}; expected one of {', '.join(OUTPUT_MAPS)}")
    n = int(d["n_layers"])
    try:
        weights = [(d[f"W{k}"], d[f"b{k}"]) for k in range(n)]
    except KeyError as e:
        raise ValueError(f"{p}: missing layer array {e}") from None
    obs_dim = int(d["obs_mean"].size)  # the rig's observation (8) or the road's (7)
    if obs_dim not in (ob.OBS_DIM, ROAD_OBS_DIM):
        raise ValueError(f"{p}: obs_mean has {obs_dim} entries; expected {ob.OBS_DIM} (rig) or {ROAD_OBS_DIM} (road)")
    _check_layers(p, weights, obs_dim * frame_stack)
    for k in ("obs_mean", "obs_var"):
        if d[k].shape != (obs_dim,) or not np.all(np.isfinite(d[k])):
            raise ValueError(f"{p}: {k} must be {obs_dim} finite numbers, got shape {d[k].shape}")
    if np.any(d["obs_var"] < 0):
        raise ValueError(f"{p}: obs_var has negative entries")
    meta = json.loads(str(d["metadata"])) if "metadata" in d else {}
    try:
        scaling = ActionScaling(float(d["action_low_A"]), float(d["action_high_A"]))
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None
    try:
        return ExportedPolicy(weights, str(d["activation"]), d["obs_mean"], d["obs_var"], float(d["obs_clip"]),
                              float(d["obs_epsilon"]), scaling, meta, name=meta.get("name", "ppo"),
                              output_map=output_map, frame_stack=frame_stack, mean_clip=mean_clip,
                              accel_filter=accel_filter)
    except ValueError as e:  # a field that contradicts another (a road file with an accel_filter)
        raise ValueError(f"{p}: {e}") from None


#: The pretrained policies shipped in the repo, one per built-in preset (``python train.py
#: --preset NAME``): a stateless policy cannot serve both actuators (see ``agents.teacher``).
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
PRETRAINED = {name: PRETRAINED_DIR / f"ppo_mrbrake_{name}.npz" for name in ("paper", "rig")}


#: Relative actuator-lag mismatch beyond which ``load_pretrained`` warns (the policies' switch-off
#: lead is tuned to their preset's lag).
LAG_MISMATCH = 0.3


def load_pretrained(preset: Any = "rig") -> ExportedPolicy:
    """The committed pretrained policy for ``preset`` (a name, parameter file or PlantParams):
    the one trained on the built-in preset whose actuator lag is nearest (``presets.nearest_builtin``).

    Warns (``UserWarning``) if the plant's lag is more than ``LAG_MISMATCH`` away from that
    preset's: such a rig needs a policy trained on its own twin (``train.py --preset FILE``).
    """
    import warnings

    from mrb_gym.presets import actuator_lag, get_params, nearest_builtin

    name = nearest_builtin(preset)
    lag, trained = actuator_lag(get_params(preset)), actuator_lag(get_params(name))
    if abs(lag / trained - 1.0) > LAG_MISMATCH:
        lags = ", ".join(f"{n} {actuator_lag(get_params(n)):.3g} s" for n in PRETRAINED)
        warnings.warn(f"the pretrained policies were trained for actuator lags of {lags}; this plant's is "
                      f"{lag:.3g} s (nearest: {name}). Train one on its twin: "
                      f"python train.py --preset <its parameter file>", UserWarning, stacklevel=2)
    return load_policy(PRETRAINED[name])
