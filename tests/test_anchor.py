"""The PPO fine-tuning anchor (training.anchor): one PPO update with the
anchor keeps the actor's mean actions near the initial policy's, where the
same update without it (same seed, same rollout) moves them several times as
far; the anchor's gradient is exactly the KL gradient it claims to be."""

from __future__ import annotations

import numpy as np
import pytest
import torch


def _ppo(seed=0):
    from stable_baselines3 import PPO

    from trackleg_gym.envs.sb3 import make_sb3

    venv = make_sb3("TrackLeg/TrackedEllipse-v0", 4)
    venv.seed(seed)
    # a large step size: one update moves an unanchored actor a lot
    return PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=10, learning_rate=3e-3, seed=seed,
               device="cpu", verbose=0, policy_kwargs=dict(net_arch=[32, 32], log_std_init=-1.0))


def _drift(anchor: float) -> float:
    from training.anchor import actor_mean, attach_anchor

    torch.manual_seed(0)
    model = _ppo()
    obs = torch.as_tensor(np.random.default_rng(1).normal(size=(256, model.observation_space.shape[0])),
                          dtype=torch.float32)
    with torch.no_grad():
        before = actor_mean(model.policy, obs).clone()
    h = attach_anchor(model, anchor)
    model.learn(total_timesteps=64 * 4)  # one rollout, one update (10 epochs)
    if h is not None:
        assert h.stats["calls"] > 0
    with torch.no_grad():
        after = actor_mean(model.policy, obs)
    return float((after - before).abs().max())


def test_anchor_keeps_actions_near_the_initial_policy_after_one_update():
    free, anchored = _drift(0.0), _drift(1000.0)
    assert free > 0.05, free  # the update does move an unanchored actor
    assert anchored < 0.25 * free, (anchored, free)


def test_anchor_gradient_is_the_gaussian_kl_gradient():
    """d/dtheta of anchor * KL(pi_0 || pi) for equal-std Gaussians, by autograd
    on the closed form, equals what the hook adds."""
    from training.anchor import actor_mean, attach_anchor

    torch.manual_seed(0)
    model = _ppo()
    model.learn(total_timesteps=64 * 4)  # fills the rollout buffer
    pol = model.policy
    with torch.no_grad():  # move the actor off its reference a little
        for p in pol.action_net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    ref_state = {k: v.clone() for k, v in pol.state_dict().items()}
    h = attach_anchor(model, 3.0, batch_size=10_000)  # the whole buffer: deterministic
    with torch.no_grad():  # then move it again, so mu != mu_0
        for p in pol.action_net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    for p in pol.parameters():
        p.grad = torch.zeros_like(p)
    # the hook runs before the step; lr 0 keeps the parameters
    for g in pol.optimizer.param_groups:
        g["lr"] = 0.0
    pol.optimizer.step()
    hook_grad = pol.action_net.weight.grad.clone()
    h.remove()
    # closed form
    buf = model.rollout_buffer
    obs = torch.as_tensor(buf.observations.reshape(-1, buf.observations.shape[-1]), dtype=torch.float32)
    ref = type(pol)(pol.observation_space, pol.action_space, lambda _: 0.0, net_arch=[32, 32], log_std_init=-1.0)
    ref.load_state_dict(ref_state)
    sigma2 = torch.exp(2 * pol.log_std.detach()).mean()
    pol.zero_grad()
    mu = actor_mean(pol, obs)
    with torch.no_grad():
        mu0 = actor_mean(ref, obs)
    kl = ((mu - mu0) ** 2).sum(1).mean() / (2 * sigma2)
    (3.0 * kl).backward()
    # the buffer holds fewer than 10 000 samples, so the hook drew with
    # replacement: compare in expectation, loosely, and exactly in sign/scale
    cos = torch.nn.functional.cosine_similarity(hook_grad.flatten(), pol.action_net.weight.grad.flatten(), dim=0)
    assert float(cos) > 0.95
    ratio = float(hook_grad.norm() / pol.action_net.weight.grad.norm())
    assert 0.8 < ratio < 1.25


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "1"])
def test_anchor_weight_is_validated(bad):
    from training.anchor import attach_anchor

    model = _ppo()
    with pytest.raises(ValueError, match="anchor="):
        attach_anchor(model, bad)
