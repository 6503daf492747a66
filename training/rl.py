"""Reinforcement learning (stable-baselines3 PPO or SAC) on the batched tracking env.

The env is the native batched :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`
through its SB3 adapter (:func:`trackleg_gym.envs.sb3.make_sb3`), in tracking
mode, with two wrappers of ours:

* :class:`ReferencePool` — every episode that ends is restarted on a reference
  drawn at random from a pool (the demos' plans), so one run trains on many
  goals (the adapter alone would restart an env on its last reference);
* :class:`FixedNormalize` — observations standardized with a fixed mean and
  std (the BC policy's), so that BC weights carry over unchanged;
* optionally :class:`ResidualActions` — the executed action is
  ``clip(base(obs) + scale * a)``, the agent learning the residual ``a`` on a
  fixed base policy.

Initialization (``init``):

* ``"bc"`` — PPO: the actor is the BC MLP itself (same widths and activation;
  the BC action de-normalization folded into the last layer) with a small
  initial exploration std; SAC: the actor's mean is regressed onto the BC
  policy's actions on the demos' observations before training;
* ``"residual"`` — a residual on the BC policy, the residual's output layer
  zeroed (the run starts at the BC policy);
* ``"none"`` — SB3's default initialization.

The result is exported as a :class:`~training.policy.Policy` file (the
actor's mean, deterministic), so ``load_policy`` / ``evaluate`` treat it as
any other policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from .policy import MLPConfig, Policy

__all__ = ["RLConfig", "train_rl", "ReferencePool", "FixedNormalize", "ResidualActions", "make_tracking_vecenv",
           "export_sb3_policy"]

_ACT = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU}


@dataclass(frozen=True)
class RLConfig:
    """RL settings.

    Attributes:
        algo: "ppo" or "sac".
        timesteps: environment steps in all (over the batched envs).
        num_envs: batched envs.
        init: "bc", "residual" or "none".
        residual_scale: scale of the residual action.
        seed: seed of SB3, the pool and the envs.
        learning_rate: optimizer step size.
        n_steps: PPO rollout length per env.
        batch_size: minibatch size.
        log_std_init: initial log std of PPO's Gaussian (None: from the BC
            action spread for "bc", -2 otherwise).
        hidden: network widths when there is no BC policy.
        pretrain_steps: SAC actor regression steps for init "bc".
    """

    algo: str = "ppo"
    timesteps: int = 50_000
    num_envs: int = 16
    init: str = "bc"
    residual_scale: float = 0.2
    seed: int = 0
    learning_rate: float = 3e-4
    n_steps: int = 128
    batch_size: int = 256
    log_std_init: float | None = None
    hidden: tuple[int, ...] = (128, 128)
    pretrain_steps: int = 2000

    def __post_init__(self):
        if self.algo not in ("ppo", "sac"):
            raise ValueError(f"algo={self.algo!r}: accepted 'ppo', 'sac'")
        if self.init not in ("bc", "residual", "none"):
            raise ValueError(f"init={self.init!r}: accepted 'bc', 'residual', 'none'")
        if self.timesteps < 1 or self.num_envs < 1:
            raise ValueError(f"timesteps={self.timesteps}, num_envs={self.num_envs}: need >= 1")


# ------------------------------------------------------------------ wrappers
def _vec_wrapper_base():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    return VecEnvWrapper


class ReferencePool(_vec_wrapper_base()):
    """Restart every ended episode on a reference drawn from ``tables``."""

    def __init__(self, venv, tables: Sequence, seed: int = 0):
        super().__init__(venv)
        if not tables:
            raise ValueError("ReferencePool needs at least one reference")
        self.tables = list(tables)
        self.rng = np.random.default_rng(seed)
        self._seed: int | None = int(seed)

    def _vector(self):
        return self.venv.venv  # the TrackLegVectorEnv under the SB3 adapter

    def _opts(self, n: int) -> list[dict]:
        return [{"reference": self.tables[int(i)]} for i in self.rng.integers(0, len(self.tables), size=n)]

    def reset(self):
        vec = self._vector()
        obs, _ = vec.reset(seed=self._seed, options={"per_env": self._opts(self.num_envs)})
        self._seed = None  # seeded once; later resets continue the generators
        return obs

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        if dones.any():
            vec = self._vector()
            fresh, _ = vec.reset(options={"reset_mask": np.asarray(dones, bool), "per_env": self._opts(self.num_envs)})
            obs = np.array(obs, copy=True)
            obs[dones] = fresh[dones]
        return obs, rew, dones, infos


class FixedNormalize(_vec_wrapper_base()):
    """Observations standardized by a fixed mean and std."""

    def __init__(self, venv, mean, std):
        super().__init__(venv)
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        from gymnasium import spaces

        n = self.mean.size
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)

    def _norm(self, obs):
        return ((np.asarray(obs, np.float32) - self.mean) / self.std).astype(np.float32)

    def reset(self):
        return self._norm(self.venv.reset())

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            if "terminal_observation" in infos[i]:
                infos[i]["terminal_observation"] = self._norm(infos[i]["terminal_observation"])
        return self._norm(obs), rew, dones, infos


class ResidualActions(_vec_wrapper_base()):
    """Executed action ``clip(base(raw obs) + scale * a, -1, 1)``; sits below
    :class:`FixedNormalize` so it sees raw observations."""

    def __init__(self, venv, base: Policy, scale: float):
        super().__init__(venv)
        self.base = base
        self.scale = float(scale)
        self._obs = None

    def reset(self):
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions):
        a = np.clip(np.asarray(actions, np.float32), -1, 1)
        b = self.base.act(self._obs)
        self.venv.step_async(np.clip(b + self.scale * a, -1.0, 1.0).astype(np.float32))

    def step_wait(self):
        obs, rew, dones, infos = self.venv.step_wait()
        self._obs = obs
        return obs, rew, dones, infos


def make_tracking_vecenv(env_id: str, num_envs: int, references: Sequence, env_kwargs: dict | None = None,
                         seed: int = 0):
    """The SB3 VecEnv of the batched tracking env with a reference pool.

    ``references`` are :class:`~trackleg_gym.envs.tracking.Reference` s (or
    anything the env accepts); they are resampled once into tables.
    """
    from trackleg_gym.envs.sb3 import make_sb3
    from trackleg_gym.envs.tracking import Reference, ReferenceTable

    kw = dict(env_kwargs or {})
    kw["tracking"] = True
    kw.pop("reference", None)
    venv = make_sb3(env_id, num_envs, **kw)
    core = venv.venv.core
    tables = [r if isinstance(r, ReferenceTable) else ReferenceTable.build(core, Reference.coerce(r, core.robot))
              for r in references]
    return ReferencePool(venv, tables, seed=seed)


# ------------------------------------------------------------------ weights
def _linears(seq) -> list[nn.Linear]:
    return [m for m in seq.modules() if isinstance(m, nn.Linear)]


def _copy_bc_into_ppo(model, bc: Policy) -> None:
    pol = model.policy
    src = _linears(bc.net)
    dst = _linears(pol.mlp_extractor.policy_net) + [pol.action_net]
    if len(src) != len(dst) or any(a.weight.shape != b.weight.shape for a, b in zip(src, dst)):
        raise ValueError("the PPO actor's shape does not match the BC network")
    with torch.no_grad():
        for a, b in zip(src[:-1], dst[:-1]):
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)
        s, m = bc.act_std, bc.act_mean  # fold a = m + s * (W h + b)
        dst[-1].weight.copy_(s[:, None] * src[-1].weight)
        dst[-1].bias.copy_(s * src[-1].bias + m)


def export_sb3_policy(model, algo: str, obs_mean, obs_std, env_id: str, env_kwargs: dict,
                      activation: str, base: Policy | None = None, residual_scale: float = 1.0,
                      metadata: dict | None = None) -> Policy:
    """The deterministic actor of an SB3 PPO/SAC model as a :class:`Policy`."""
    if algo == "ppo":
        lin = _linears(model.policy.mlp_extractor.policy_net) + [model.policy.action_net]
        squash = "clip"
    else:
        lin = _linears(model.policy.actor.latent_pi) + [model.policy.actor.mu]
        squash = "tanh"
    hidden = tuple(l.out_features for l in lin[:-1])
    cfg = MLPConfig(lin[0].in_features, lin[-1].out_features, hidden, activation, squash)
    pol = Policy(cfg, env_id=env_id, env_kwargs=env_kwargs, obs_mean=obs_mean, obs_std=obs_std,
                 base=base, residual_scale=residual_scale, metadata=metadata)
    dst = _linears(pol.net)
    with torch.no_grad():
        for a, b in zip(lin, dst):
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)
    pol.eval()
    return pol


def _activation_name(fn) -> str:
    for k, v in _ACT.items():
        if fn is v:
            return k
    raise ValueError(f"activation {fn} not supported")


def train_rl(env_id: str, demos, config: RLConfig = RLConfig(), bc_policy=None,
             progress: bool = False) -> tuple[Policy, dict[str, Any]]:
    """PPO or SAC on the batched tracking env over the demos' references.

    Args:
        env_id: TrackLeg id (the demos' env).
        demos: a demos directory or Dataset (references; BC data for SAC init).
        config: settings.
        bc_policy: a Policy or a policy path (needed for init "bc"/"residual").
        progress: SB3's progress bar.

    Returns:
        (exported policy, {"timesteps", "episodes", "success_rate_last"}).
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from .dataset import Dataset, load_demos
    from .policy import load_policy

    ds = demos if isinstance(demos, Dataset) else load_demos(demos)
    if ds.meta.env_id != env_id:
        raise ValueError(f"demos are of {ds.meta.env_id}, not {env_id}")
    bc = load_policy(bc_policy) if isinstance(bc_policy, (str,)) or hasattr(bc_policy, "__fspath__") else bc_policy
    if config.init in ("bc", "residual") and bc is None:
        raise ValueError(f"init={config.init!r} needs a BC policy (--bc FILE)")
    if bc is not None and bc.env_id and bc.env_id != env_id:
        raise ValueError(f"the BC policy is of {bc.env_id}, not {env_id}")
    torch.set_num_threads(1)
    eps = list(ds.episodes())
    if not eps:
        raise ValueError(f"{ds.root}: no successful episodes")
    refs = [{"t": e.plan_t[_keep(e.plan_t)] - e.plan_t[0], "q": e.plan_q[_keep(e.plan_t)],
             "v": e.plan_v[_keep(e.plan_t)], "u": e.plan_u[_keep(e.plan_t)], "mode": str(e.plan_mode[0])}
            for e in eps]
    env_kwargs = dict(ds.meta.env_kwargs)
    venv = make_tracking_vecenv(env_id, config.num_envs, refs, env_kwargs, seed=config.seed)
    if bc is not None:
        mean, std = bc.obs_mean.numpy(), bc.obs_std.numpy()
        hidden, act = bc.config.hidden, bc.config.activation
    else:
        X, _ = ds.arrays()
        mean, std = X.mean(0), np.maximum(X.std(0), 1e-3)
        hidden, act = config.hidden, "tanh"
    if config.init == "residual":
        venv = ResidualActions(venv, bc, config.residual_scale)
    venv = FixedNormalize(venv, mean, std)
    act_fn = _ACT[act]
    if config.log_std_init is not None:
        log_std = config.log_std_init
    elif config.init == "bc":
        log_std = float(np.log(0.5 * float(bc.act_std.mean())))
    else:
        log_std = -2.0
    if config.algo == "ppo":
        model = PPO("MlpPolicy", venv, learning_rate=config.learning_rate, n_steps=config.n_steps,
                    batch_size=config.batch_size, seed=config.seed, verbose=0,
                    policy_kwargs=dict(net_arch=dict(pi=list(hidden), vf=list(hidden)), activation_fn=act_fn,
                                       log_std_init=log_std))
        if config.init == "bc":
            _copy_bc_into_ppo(model, bc)
        elif config.init == "residual":
            with torch.no_grad():
                model.policy.action_net.weight.zero_()
                model.policy.action_net.bias.zero_()
    else:
        model = SAC("MlpPolicy", venv, learning_rate=config.learning_rate, batch_size=config.batch_size,
                    seed=config.seed, verbose=0, learning_starts=min(1000, config.timesteps // 4),
                    policy_kwargs=dict(net_arch=list(hidden), activation_fn=act_fn))
        if config.init == "bc":
            _pretrain_sac_actor(model, bc, ds, mean, std, config.pretrain_steps)
        elif config.init == "residual":
            with torch.no_grad():
                model.policy.actor.mu.weight.zero_()
                model.policy.actor.mu.bias.zero_()

    class _Count(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes = 0
            self.successes: list[bool] = []

        def _on_step(self) -> bool:
            for d, info in zip(self.locals["dones"], self.locals["infos"]):
                if d:
                    self.episodes += 1
                    self.successes.append(bool(info.get("is_success", False)))
            return True

    cb = _Count()
    model.learn(total_timesteps=int(config.timesteps), callback=cb, progress_bar=progress)
    base = bc if config.init == "residual" else None
    meta = {"training": [{"algo": config.algo, "init": config.init, "timesteps": int(config.timesteps),
                          "num_envs": config.num_envs, "dataset": str(ds.root)}]}
    if bc is not None:
        meta["training"] = list(bc.metadata.get("training", [])) + meta["training"]
    pol = export_sb3_policy(model, config.algo, mean, std, env_id, env_kwargs, act, base=base,
                            residual_scale=config.residual_scale, metadata=meta)
    last = cb.successes[-50:]
    info = {"timesteps": int(model.num_timesteps), "episodes": cb.episodes,
            "success_rate_last": float(np.mean(last)) if last else float("nan")}
    venv.close()
    return pol, info


def _pretrain_sac_actor(model, bc: Policy, ds, mean, std, steps: int) -> None:
    """Regress SAC's deterministic action tanh(mu) onto the BC actions."""
    X, _ = ds.arrays()
    with torch.no_grad():
        target = torch.as_tensor(bc.act(X)).clamp(-0.999, 0.999)
    Xn = torch.as_tensor(((X - mean) / std).astype(np.float32))
    actor = model.policy.actor
    opt = torch.optim.Adam(list(actor.latent_pi.parameters()) + list(actor.mu.parameters()), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(int(steps)):
        b = torch.randint(0, Xn.shape[0], (256,), generator=g)
        a = torch.tanh(actor.mu(actor.latent_pi(Xn[b])))
        loss = torch.mean((a - target[b]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()


def _keep(t):
    t = np.asarray(t, float)
    keep = np.ones(t.size, bool)
    keep[:-1] = np.diff(t) > 1e-12
    return keep
