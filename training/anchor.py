"""A behaviour-cloning anchor for PPO fine-tuning: stay near the initial policy.

Fine-tuning a precise DAgger policy with PPO drifts its precision: the
advantage estimates are noisy at the scale of a centimetre of final error,
and every update moves the actor's mean on the states it visits. The anchor
adds, at every PPO gradient step, the gradient of

    anchor * 0.5 * mean_o || mu(o) - mu_0(o) ||^2 / sigma_0^2

to the actor's parameters, where ``mu_0`` is the actor's mean at the start of
fine-tuning (frozen), ``o`` a minibatch of the observations of the current
rollout (the states the policy now visits) and ``sigma_0`` the initial
exploration std. For Gaussian policies of equal std this is the KL divergence
from the initial policy, ``KL(pi_0 || pi) = ||mu - mu_0||^2 / (2 sigma^2)``, so
``anchor`` weighs a KL trust region around the starting policy against the PPO
objective (as in KL-regularized fine-tuning from demonstrations, e.g. DAPG's
and BC-regularized policy gradients' auxiliary BC term).

It is attached to the optimizer as a pre-step hook (``torch.optim.Optimizer
.register_step_pre_hook``): SB3's PPO training loop is not copied, and the
anchor's gradient is added after PPO's own backward pass and its gradient-norm
clip, right before the step.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

__all__ = ["attach_anchor", "actor_mean"]


def actor_mean(policy, obs: torch.Tensor) -> torch.Tensor:
    """The mean action of an SB3 ``ActorCriticPolicy`` (PPO) at ``obs`` (already
    in the policy's observation units), differentiable."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent)


def attach_anchor(model, anchor: float, batch_size: int = 256, seed: int = 0):
    """Anchor a PPO model's actor to its current self (see the module doc).

    Args:
        model: an SB3 PPO model (its policy as the anchor's reference, frozen now).
        anchor: the weight (>= 0; 0 attaches nothing).
        batch_size: observations per anchor term, drawn from the rollout buffer.
        seed: the minibatch draws.

    Returns:
        The hook handle (``.remove()`` detaches it), or None for ``anchor == 0``.

    Raises:
        ValueError: a negative or non-finite weight, or a model that is not PPO-like.
    """
    if not (isinstance(anchor, (int, float)) and np.isfinite(anchor) and anchor >= 0):
        raise ValueError(f"anchor={anchor!r}: need a finite number >= 0")
    if anchor == 0:
        return None
    policy = model.policy
    for attr in ("mlp_extractor", "action_net", "optimizer", "log_std"):
        if not hasattr(policy, attr):
            raise ValueError(f"attach_anchor: {type(policy).__name__} has no {attr!r} (a PPO "
                             "ActorCriticPolicy with a Gaussian actor is needed)")
    # a new instance with the same weights (a deepcopy would also copy the
    # last action distribution SB3 keeps, whose tensors are not graph leaves)
    ref = type(policy)(**policy._get_constructor_parameters())
    ref.load_state_dict(copy.deepcopy(policy.state_dict()))
    ref.set_training_mode(False)
    for p in ref.parameters():
        p.requires_grad_(False)
    sigma2 = float(torch.exp(2 * policy.log_std.detach()).mean())
    rng = np.random.default_rng(seed)
    buf = model.rollout_buffer
    params = [p for p in policy.parameters() if p.requires_grad]
    stats = {"calls": 0, "last": float("nan")}

    def hook(optimizer, args, kwargs):
        obs = buf.observations.reshape(-1, buf.observations.shape[-1]) if buf.full else None
        if obs is None or len(obs) == 0:
            return
        idx = rng.integers(0, len(obs), size=min(batch_size, len(obs)))
        o = torch.as_tensor(obs[idx], dtype=torch.float32)
        with torch.enable_grad():
            with torch.no_grad():
                mu0 = actor_mean(ref, o)
            mu = actor_mean(policy, o)
            loss = anchor * 0.5 * ((mu - mu0) ** 2).sum(dim=1).mean() / sigma2
            grads = torch.autograd.grad(loss, params, allow_unused=True)
        for p, g in zip(params, grads):
            if g is None:
                continue
            p.grad = g if p.grad is None else p.grad + g
        stats["calls"] += 1
        stats["last"] = float(loss.detach())

    handle = policy.optimizer.register_step_pre_hook(hook)
    handle.stats = stats
    return handle
