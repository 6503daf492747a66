"""A learned policy in one file: network, normalization and env id.

A :class:`Policy` maps an environment observation to a normalized action in
[-1, 1] (the environments scale it by ``robot.effort_limits``). It holds

* an MLP (torch) with a fixed architecture record (:class:`MLPConfig`),
* the observation normalization ``(obs - obs_mean) / obs_std`` applied before
  the network, and the action de-normalization ``act_mean + act_std * y``
  applied after it (targets are standardized for training),
* the output squashing (``"clip"``: clip to [-1, 1]; ``"tanh"``: tanh),
* optionally a *base* policy: then the network is a residual on it,
  ``a = clip(base(obs) + residual_scale * squash(net(obs)), -1, 1)``,
* the env id and the keyword arguments of the tracking environment it was
  trained in, and free-form metadata (training command, dataset, figures).

``Policy.save(path)`` writes one file (a ``torch.save`` of plain tensors and
built-in types, loadable with ``weights_only=True``); :func:`load_policy`
reads it back. ``policy.act(obs)`` works on one observation or a batch;
``policy.predict(obs, deterministic=True)`` is the stable-baselines3
signature, so SB3 evaluation helpers accept it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "MLPConfig", "Policy", "load_policy", "build_mlp", "fit_normalization", "parse_hidden",
    "FORMAT", "FORMAT_VERSION",
]

FORMAT = "trackleg-policy"
FORMAT_VERSION = 1

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU}
_SQUASH = ("clip", "tanh")


@dataclass(frozen=True)
class MLPConfig:
    """Architecture of a policy network.

    Attributes:
        obs_dim: observation size.
        act_dim: action size.
        hidden: hidden layer widths.
        activation: hidden activation, one of "tanh", "relu", "elu", "gelu".
        squash: output map to [-1, 1]: "clip" (hard clip, as SB3 does for
            PPO's Gaussian mean) or "tanh" (as SAC's squashed Gaussian).
    """

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    squash: str = "clip"

    def __post_init__(self):
        if self.obs_dim < 1 or self.act_dim < 1:
            raise ValueError(f"obs_dim={self.obs_dim}, act_dim={self.act_dim}: both must be >= 1")
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"activation {self.activation!r}: accepted {sorted(_ACTIVATIONS)}")
        if self.squash not in _SQUASH:
            raise ValueError(f"squash {self.squash!r}: accepted {_SQUASH}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden={self.hidden}: widths must be >= 1")


def build_mlp(cfg: MLPConfig) -> nn.Sequential:
    """``Linear, act, ..., Linear`` with the widths of ``cfg`` (no output map)."""
    layers: list[nn.Module] = []
    d = cfg.obs_dim
    for h in cfg.hidden:
        layers += [nn.Linear(d, h), _ACTIVATIONS[cfg.activation]()]
        d = h
    layers.append(nn.Linear(d, cfg.act_dim))
    return nn.Sequential(*layers)


def _vec(x, n: int, name: str, default: float) -> torch.Tensor:
    if x is None:
        return torch.full((n,), float(default), dtype=torch.float32)
    a = torch.as_tensor(np.asarray(x, dtype=np.float32).reshape(-1))
    if a.numel() != n:
        raise ValueError(f"{name} has {a.numel()} entries; expected {n}")
    if not torch.all(torch.isfinite(a)):
        raise ValueError(f"{name} is not finite: {a}")
    return a


class Policy(nn.Module):
    """An MLP policy with its normalization and the env it acts in.

    Args:
        config: network architecture.
        env_id: Gymnasium id of the environment (e.g. "TrackLeg/TrackedEllipse-v0").
        env_kwargs: keyword arguments of ``gym.make`` other than the reference
            (look-ahead, etc.); plain JSON-like values.
        obs_mean, obs_std: observation normalization (obs_dim,); std > 0
            (:func:`fit_normalization` floors it).
        act_mean, act_std: action de-normalization (act_dim,).
        base: a policy this one is a residual on (same obs_dim/act_dim).
        residual_scale: factor on the residual network's output.
        metadata: free-form JSON-like record (training settings, figures).
    """

    def __init__(
        self,
        config: MLPConfig,
        env_id: str = "",
        env_kwargs: Mapping[str, Any] | None = None,
        obs_mean=None,
        obs_std=None,
        act_mean=None,
        act_std=None,
        base: Policy | None = None,
        residual_scale: float = 1.0,
        metadata: Mapping[str, Any] | None = None,
    ):
        super().__init__()
        if not isinstance(config, MLPConfig):
            raise TypeError(f"config must be an MLPConfig, not {type(config).__name__}")
        self.config = config
        self.env_id = str(env_id)
        self.env_kwargs = dict(env_kwargs or {})
        self.metadata = dict(metadata or {})
        self.net = build_mlp(config)
        n, m = config.obs_dim, config.act_dim
        obs_std_t = _vec(obs_std, n, "obs_std", 1.0)
        act_std_t = _vec(act_std, m, "act_std", 1.0)
        if torch.any(obs_std_t <= 0) or torch.any(act_std_t <= 0):
            raise ValueError("obs_std and act_std entries must be > 0")
        self.register_buffer("obs_mean", _vec(obs_mean, n, "obs_mean", 0.0))
        self.register_buffer("obs_std", obs_std_t)
        self.register_buffer("act_mean", _vec(act_mean, m, "act_mean", 0.0))
        self.register_buffer("act_std", act_std_t)
        if base is not None:
            if base.config.obs_dim != n or base.config.act_dim != m:
                raise ValueError(
                    f"base policy has obs/act dims {base.config.obs_dim}/{base.config.act_dim}; "
                    f"this one {n}/{m}"
                )
            for p in base.parameters():
                p.requires_grad_(False)
        self.base = base
        self.residual_scale = float(residual_scale)

    # ------------------------------------------------------------------ torch
    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def raw(self, obs: torch.Tensor) -> torch.Tensor:
        """This network's de-normalized output for raw observations (before
        the squash and any base policy; differentiable)."""
        return self.act_mean + self.act_std * self.net(self.normalize_obs(obs))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1] for a batch of raw observations.

        Without a base: ``squash(raw)``. With a base (residual):
        ``clip(base(obs) + residual_scale * squash(raw), -1, 1)``.
        """
        y = self.raw(obs)
        own = torch.tanh(y) if self.config.squash == "tanh" else torch.clamp(y, -1.0, 1.0)
        if self.base is not None:
            return torch.clamp(self.base(obs) + self.residual_scale * own, -1.0, 1.0)
        return own

    # ------------------------------------------------------------------ numpy
    def _obs(self, obs) -> tuple[torch.Tensor, bool]:
        a = np.asarray(obs, dtype=np.float32)
        single = a.ndim == 1
        a = a.reshape(1, -1) if single else a
        if a.ndim != 2 or a.shape[1] != self.config.obs_dim:
            raise ValueError(
                f"observation of shape {np.shape(obs)}; this policy takes ({self.config.obs_dim},) "
                f"or (batch, {self.config.obs_dim})"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("observation contains NaN or inf")
        return torch.from_numpy(a), single

    def act(self, obs) -> np.ndarray:
        """Normalized action in [-1, 1] (float32) for one observation or a batch."""
        t, single = self._obs(obs)
        with torch.no_grad():
            a = self.forward(t).numpy()
        return a[0] if single else a

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Stable-baselines3 signature: returns ``(action, state)`` (state is None)."""
        return self.act(observation), None

    def reset(self) -> None:
        """Start of an episode (a feed-forward policy keeps no state)."""

    # ------------------------------------------------------------- save / load
    def to_payload(self) -> dict:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": dataclasses.asdict(self.config),
            "env_id": self.env_id,
            "env_kwargs": _plain(self.env_kwargs),
            "metadata": _plain(self.metadata),
            "residual_scale": self.residual_scale,
            "state_dict": {k: v.detach().clone() for k, v in self.state_dict().items()
                           if not k.startswith("base.")},
            "base": self.base.to_payload() if self.base is not None else None,
        }

    def save(self, path: str | Path) -> Path:
        """Write the policy to one file (atomically); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.to_payload(), tmp)
        tmp.replace(path)
        return path

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any]) -> Policy:
        if payload.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file (format={payload.get('format')!r})")
        if int(payload.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(f"policy format version {payload['version']} is newer than {FORMAT_VERSION}")
        cfg = dict(payload["config"])
        cfg["hidden"] = tuple(cfg["hidden"])
        base = cls.from_payload(payload["base"]) if payload.get("base") else None
        pol = cls(
            MLPConfig(**cfg),
            env_id=payload.get("env_id", ""),
            env_kwargs=payload.get("env_kwargs"),
            base=base,
            residual_scale=payload.get("residual_scale", 1.0),
            metadata=payload.get("metadata"),
        )
        sd = dict(payload["state_dict"])
        missing, unexpected = pol.load_state_dict(sd, strict=False)
        missing = [k for k in missing if not k.startswith("base.")]
        if missing or unexpected:
            raise ValueError(f"policy file does not match its config: missing {missing}, unexpected {unexpected}")
        pol.eval()
        return pol

    def clone(self) -> Policy:
        return Policy.from_payload(self.to_payload())

    def make_env(self, reference=None, **kwargs):
        """``gym.make(self.env_id, reference=reference, **env_kwargs, **kwargs)``."""
        import gymnasium as gym

        import trackleg_gym  # noqa: F401  (registers the ids)

        kw = {**self.env_kwargs, **kwargs}
        if reference is not None:
            kw["reference"] = reference
        return gym.make(self.env_id, **kw)

    def __repr__(self) -> str:
        c = self.config
        res = f", residual on {self.base.config.hidden}" if self.base is not None else ""
        return (f"Policy({self.env_id!r}, obs {c.obs_dim} -> {c.hidden} ({c.activation}) -> "
                f"act {c.act_dim} ({c.squash}){res})")


def _plain(x):
    """JSON-like copy (numpy scalars/arrays to Python) for weights_only loading."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


def load_policy(path: str | Path) -> Policy:
    """Load a policy written by :meth:`Policy.save`.

    Raises:
        ValueError: the file is not a trackleg policy.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # not a torch file, or foreign pickled objects
        # torch's own message advises weights_only=False, which would run the
        # file's pickled code: name the cause, never that advice
        text = str(e)
        if "GLOBAL" in text:
            import re

            g = re.search(r"GLOBAL ([\w.]+)", text)
            kind = (f"it holds pickled objects ({g.group(1) if g else 'code'}) other than a policy's "
                    f"numbers and arrays; such a file is not loaded")
        else:
            kind = f"it is not a torch file of a policy (damaged or another format; {type(e).__name__})"
        raise ValueError(f"{path} is not a trackleg policy file: {kind}") from None
    if not isinstance(payload, Mapping):
        raise ValueError(f"{path} is not a trackleg policy file")
    return Policy.from_payload(payload)


def fit_normalization(x: np.ndarray, min_std: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (floored at ``min_std``) of the rows of ``x``."""
    x = np.asarray(x, dtype=np.float64)
    return x.mean(axis=0), np.maximum(x.std(axis=0), min_std)


def parse_hidden(hidden: Sequence[int] | str) -> tuple[int, ...]:
    """Parse "256,256" or a sequence into a width tuple."""
    if isinstance(hidden, str):
        try:
            return tuple(int(h) for h in hidden.split(",") if h.strip())
        except ValueError:
            raise ValueError(f"hidden={hidden!r}: expected comma-separated widths like '256,256'") from None
    return tuple(int(h) for h in hidden)
