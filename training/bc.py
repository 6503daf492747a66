"""Behaviour cloning: an MLP regressed on the expert's normalized actions.

The loss is the mean squared error between the network's output and the
standardized expert action ``(a - act_mean) / act_std`` (before the output
clip), over observations standardized by their dataset mean and std. The
optimizer is Adam; the budget is a number of gradient steps (so the cost does
not grow with the dataset), with a held-out fraction of the episodes for a
validation loss.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # torch is imported where it is used: the CLI reads BCConfig's defaults without it
    import torch

    from .policy import Policy

__all__ = ["BCConfig", "BCHistory", "train_bc", "train_bc_on_demos", "bc_loss"]


@dataclass(frozen=True)
class BCConfig:
    """Behaviour-cloning settings.

    Attributes:
        hidden: hidden widths of the MLP.
        activation: hidden activation ("tanh", "relu", "elu", "gelu").
        steps: gradient steps.
        batch_size: samples per step.
        lr: Adam learning rate (cosine-decayed to lr / 10).
        weight_decay: AdamW weight decay.
        val_fraction: fraction of samples held out for validation (0 = none).
        log_every: steps between loss records.
        seed: torch and shuffling seed.
        min_std: floor of the observation normalization std.
        min_act_std: floor of the action normalization std (normalized
            action units): demos of small actions must not make the
            corrections DAgger adds look enormous.
        threads: torch CPU threads (small MLPs gain nothing from more, and
            lose a lot when the cores are shared).
    """

    hidden: tuple[int, ...] = (128, 128)
    activation: str = "tanh"
    steps: int = 10000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    log_every: int = 500
    seed: int = 0
    min_std: float = 1e-3
    min_act_std: float = 0.05
    threads: int = 1

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1 or self.log_every < 1:
            raise ValueError(f"steps={self.steps}, batch_size={self.batch_size}, log_every="
                             f"{self.log_every}: each must be >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction={self.val_fraction}: accepted [0, 1)")
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr} must be > 0")


@dataclass(frozen=True)
class BCHistory:
    """Loss records of one training run.

    Attributes:
        steps: gradient step of each record (0 = before training).
        train_loss: MSE on (a sample of) the training set at each record.
        val_loss: MSE on the held-out set (NaN when there is none).
        samples: training and validation sample counts.
    """

    steps: tuple[int, ...]
    train_loss: tuple[float, ...]
    val_loss: tuple[float, ...]
    samples: tuple[int, int]

    def as_dict(self) -> dict[str, Any]:
        return {"steps": list(self.steps), "train_loss": list(self.train_loss),
                "val_loss": list(self.val_loss), "samples": list(self.samples)}


def bc_loss(policy: Policy, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """MSE between the network output and the standardized target actions."""
    import torch

    y = policy.net(policy.normalize_obs(obs))
    target = (act - policy.act_mean) / policy.act_std
    return torch.mean((y - target) ** 2)


def _check_arrays(obs, actions) -> tuple[np.ndarray, np.ndarray]:
    obs = np.asarray(obs, np.float32)
    actions = np.asarray(actions, np.float32)
    if obs.ndim != 2 or actions.ndim != 2 or obs.shape[0] != actions.shape[0]:
        raise ValueError(f"obs {obs.shape} and actions {actions.shape}: expected (n, O) and (n, A)")
    if obs.shape[0] < 2:
        raise ValueError(f"{obs.shape[0]} samples: need at least 2 to train")
    if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(actions))):
        raise ValueError("obs or actions contain NaN or inf")
    return obs, actions


def _policy_to_train(policy: Policy | None, obs, actions, tr_idx, config: BCConfig, env_id: str, env_kwargs,
                     metadata) -> Policy:
    from .policy import MLPConfig, Policy, fit_normalization

    """``policy`` checked against the data's sizes (its normalization kept), or
    a new network normalized to the training rows ``tr_idx`` of ``obs``, ``actions``."""
    if policy is None:
        om, os_ = fit_normalization(obs[tr_idx], config.min_std)
        am, as_ = fit_normalization(actions[tr_idx], config.min_act_std)
        return Policy(
            MLPConfig(obs.shape[1], actions.shape[1], config.hidden, config.activation, "clip"),
            env_id=env_id, env_kwargs=env_kwargs, obs_mean=om, obs_std=os_, act_mean=am,
            act_std=as_, metadata=metadata,
        )
    if policy.config.obs_dim != obs.shape[1] or policy.config.act_dim != actions.shape[1]:
        raise ValueError(f"policy takes {policy.config.obs_dim} -> {policy.config.act_dim}; data is "
                         f"{obs.shape[1]} -> {actions.shape[1]}")
    if metadata:
        policy.metadata.update(metadata)
    return policy


def train_bc(
    obs,
    actions,
    env_id: str = "",
    env_kwargs: Mapping[str, Any] | None = None,
    config: BCConfig = BCConfig(),
    policy: Policy | None = None,
    progress: bool = False,
    metadata: Mapping[str, Any] | None = None,
) -> tuple[Policy, BCHistory]:
    """Fit a policy to (obs, actions) pairs.

    Args:
        obs: (n, obs_dim) observations.
        actions: (n, act_dim) normalized expert actions in [-1, 1].
        env_id, env_kwargs: stored in the policy.
        config: training settings.
        policy: continue training this policy (DAgger); its normalization is
            kept. None: a new network, normalization fitted to ``obs``/``actions``.
        progress: show a tqdm bar.
        metadata: stored in the policy (merged with the training record).

    Returns:
        (policy, history).
    """
    import torch

    obs, actions = _check_arrays(obs, actions)
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    g = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    n = obs.shape[0]
    idx = rng.permutation(n)
    n_val = int(round(config.val_fraction * n)) if config.val_fraction > 0 else 0
    n_val = min(n_val, n - 1)
    val_idx, tr_idx = idx[:n_val], idx[n_val:]
    policy = _policy_to_train(policy, obs, actions, tr_idx, config, env_id, env_kwargs, metadata)
    X = torch.from_numpy(obs)
    Y = torch.from_numpy(actions)
    Xtr, Ytr = X[tr_idx], Y[tr_idx]
    Xva, Yva = X[val_idx], Y[val_idx]
    eval_idx = torch.from_numpy(rng.choice(len(tr_idx), size=min(len(tr_idx), 20000), replace=False))
    params = [p for p in policy.net.parameters()]
    opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(s, config.steps) / config.steps)))
    steps, tr_l, va_l = [], [], []

    def record(step: int) -> None:
        policy.eval()
        with torch.no_grad():
            tr = float(bc_loss(policy, Xtr[eval_idx], Ytr[eval_idx]))
            va = float(bc_loss(policy, Xva, Yva)) if n_val else float("nan")
        policy.train()
        steps.append(step)
        tr_l.append(tr)
        va_l.append(va)

    record(0)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=config.steps, desc="bc", unit="step")
    policy.train()
    ntr = len(tr_idx)
    bs = min(config.batch_size, ntr)
    perm = torch.randperm(ntr, generator=g)
    pos = 0
    for step in range(1, config.steps + 1):
        if pos + bs > ntr:
            perm = torch.randperm(ntr, generator=g)
            pos = 0
        b = perm[pos:pos + bs]
        pos += bs
        loss = bc_loss(policy, Xtr[b], Ytr[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % config.log_every == 0 or step == config.steps:
            record(step)
            if bar is not None:
                bar.set_postfix(train=f"{tr_l[-1]:.2e}", val=f"{va_l[-1]:.2e}")
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    policy.eval()
    hist = BCHistory(tuple(steps), tuple(tr_l), tuple(va_l), (len(tr_idx), n_val))
    policy.metadata.setdefault("training", []).append(
        {"algo": "bc", "steps": config.steps, "samples": len(tr_idx) + n_val,
         "final_train_loss": tr_l[-1], "final_val_loss": va_l[-1]})
    return policy, hist


def train_bc_on_demos(
    demos,
    config: BCConfig = BCConfig(),
    progress: bool = False,
    seeds=None,
) -> tuple[Policy, BCHistory]:
    """Behaviour cloning on a demos dataset (a directory or a
    :class:`~training.dataset.Dataset`); the policy records the env id and
    kwargs of the dataset."""
    from .dataset import Dataset, load_demos

    ds = demos if isinstance(demos, Dataset) else load_demos(demos)
    obs, act = ds.arrays(seeds)
    if obs.shape[0] < 2:
        raise ValueError(f"{ds.root}: no successful episodes to learn from ({ds.summary()})")
    meta = {"dataset": str(ds.root), "episodes": ds.summary()["successful"]}
    return train_bc(obs, act, ds.meta.env_id, ds.meta.env_kwargs, config, progress=progress,
                    metadata=meta)
