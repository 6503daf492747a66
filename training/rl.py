"""Reinforcement learning (stable-baselines3 PPO or SAC) on the batched env.

The env is the native batched :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`
through its SB3 adapter (:func:`trackleg_gym.envs.sb3.make_sb3`), under SB3's
``VecMonitor`` (episode return, length and success reach SB3's logger and
TensorBoard). Without demos it is the plain env (the task's own goals and
reward; training from scratch); with demos it is the tracking env, with
wrappers of ours:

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
any other policy; the SB3 model itself is saved too (``save_sb3``: a zip that
``PPO.load`` / ``SAC.load`` read, and that ``resume`` continues from). The
zip's policy sees standardized observations: ``model.trackleg["obs_mean"]``
and ``["obs_std"]`` hold the statistics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .policy import MLPConfig, Policy

__all__ = ["RLConfig", "train_rl", "ReferencePool", "FixedNormalize", "ResidualActions", "make_tracking_vecenv",
           "export_sb3_policy", "progress_bar_available", "sb3_path"]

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
        anchor: PPO only: weight of the behaviour-cloning anchor to the
            initial policy (:mod:`training.anchor`, a KL trust region around
            the starting actor; 0 = none). For fine-tuning a precise policy.
        target_kl: PPO only: SB3's early stop of an update's epochs when the
            approximate KL to the rollout policy exceeds 1.5x this (None = off).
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
    anchor: float = 0.0
    target_kl: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.anchor) and self.anchor >= 0):
            raise ValueError(f"anchor={self.anchor!r}: need a finite number >= 0")
        if self.target_kl is not None and not (np.isfinite(self.target_kl) and self.target_kl > 0):
            raise ValueError(f"target_kl={self.target_kl!r}: need a finite number > 0 (or None)")
        if self.algo != "ppo" and (self.anchor > 0 or self.target_kl is not None):
            raise ValueError(f"anchor / target_kl are PPO settings; algo={self.algo!r}")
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
    venv = make_sb3(env_id, num_envs, monitor=False, **kw)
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


def progress_bar_available() -> bool:
    """Whether SB3's progress bar can be shown (it needs ``tqdm`` and ``rich``)."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("tqdm", "rich"))


def sb3_path(policy_path) -> Path:
    """The SB3 model file written beside a policy file: ``<stem>.zip``."""
    p = Path(policy_path)
    return p.with_suffix(".zip") if p.suffix != ".zip" else p.with_name(p.name + ".sb3.zip")


def _random_obs_stats(venv, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Observation mean and std over ``steps`` random-action steps of ``venv``."""
    rng = np.random.default_rng(seed)
    obs = [venv.reset()]
    low, high = venv.action_space.low, venv.action_space.high
    for _ in range(int(steps)):
        a = rng.uniform(low, high, size=(venv.num_envs,) + venv.action_space.shape).astype(np.float32)
        o, _, _, _ = venv.step(a)
        obs.append(o)
    X = np.concatenate(obs, axis=0).astype(np.float64)
    return X.mean(0), np.maximum(X.std(0), 1e-3)


def _report_callback(log_every: int, echo):
    """An SB3 callback that prints, every ``log_every`` steps, the mean
    return, length and success of the last (up to 100) episodes."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Report(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes = 0
            self.successes: list[bool] = []
            self._next = int(log_every)

        def _on_step(self) -> bool:
            for d, info in zip(self.locals["dones"], self.locals["infos"]):
                if d:
                    self.episodes += 1
                    self.successes.append(bool(info.get("is_success", False)))
            if log_every > 0 and self.num_timesteps >= self._next:
                self._next += int(log_every) * max(1, (self.num_timesteps - self._next) // int(log_every) + 1)
                echo(self.line())
            return True

        def line(self) -> str:
            buf = list(self.model.ep_info_buffer or [])
            if not buf:
                return f"{self.num_timesteps:>9d} steps  {self.episodes} episodes ended"
            r = float(np.mean([e["r"] for e in buf]))
            ln = float(np.mean([e["l"] for e in buf]))
            last = self.successes[-len(buf):]
            return (f"{self.num_timesteps:>9d} steps  {self.episodes:>6d} episodes  return {r:8.4g}  "
                    f"length {ln:6.1f}  success {np.mean(last):.2f}  (last {len(buf)})")

    return _Report()


def _bc_of(env_id: str, config: RLConfig, bc_policy, tensorboard: str | None) -> Policy | None:
    """The BC policy (loaded from a path), checked against the settings."""
    from .policy import load_policy

    bc = load_policy(bc_policy) if isinstance(bc_policy, (str,)) or hasattr(bc_policy, "__fspath__") else bc_policy
    if config.init in ("bc", "residual") and bc is None:
        raise ValueError(f"init={config.init!r} needs a BC policy (--bc FILE)")
    if bc is not None and bc.env_id and bc.env_id != env_id:
        raise ValueError(f"the BC policy is of {bc.env_id}, not {env_id}")
    if tensorboard is not None:
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise ValueError(f"tensorboard={tensorboard!r} needs the tensorboard package: "
                             "pip install 'trackleg-gym[training]'")
    return bc


def _resumed(resume, algo_cls, config: RLConfig, env_id: str):
    """The SB3 model of an earlier ``trackleg train`` run on ``env_id``, or None."""
    if resume is None:
        return None
    rp = Path(resume)
    if not rp.is_file():
        raise ValueError(f"resume={str(rp)!r} is not a file (need an SB3 zip written by trackleg train)")
    try:
        loaded = algo_cls.load(rp, device="cpu")
    except Exception as e:  # noqa: BLE001 - SB3 raises many kinds for a foreign file
        raise ValueError(f"resume={str(rp)!r} is not a {config.algo.upper()} model: {e}") from e
    meta = getattr(loaded, "trackleg", None)
    if not isinstance(meta, dict) or meta.get("env_id") != env_id:
        raise ValueError(f"resume={str(rp)!r} was not trained on {env_id} by trackleg train "
                         f"(its record: {meta!r:.200})")
    if meta.get("init") == "residual":
        raise ValueError(f"resume={str(rp)!r}: resuming a residual run is not supported")
    return loaded


def _demo_dataset(demos, env_id: str, config: RLConfig, resuming: bool):
    """The demos as a Dataset of ``env_id``, or None (the plain env)."""
    from .dataset import Dataset, load_demos

    if demos is not None:
        ds = demos if isinstance(demos, Dataset) else load_demos(demos)
        if ds.meta.env_id != env_id:
            raise ValueError(f"demos are of {ds.meta.env_id}, not {env_id}")
        return ds
    if config.init != "none" and not resuming:
        raise ValueError(f"init={config.init!r} needs demos (the references to track); "
                         "without demos use init 'none'")
    return None


def _training_vecenv(env_id: str, ds, config: RLConfig, env_kwargs: dict | None):
    """The SB3 VecEnv to train on: (venv, its env keyword arguments) — the
    tracking env over the demos' plans, or the plain env."""
    if ds is not None:
        eps = list(ds.episodes())
        if not eps:
            raise ValueError(f"{ds.root}: no successful episodes")
        refs = [{"t": e.plan_t[_keep(e.plan_t)] - e.plan_t[0], "q": e.plan_q[_keep(e.plan_t)],
                 "v": e.plan_v[_keep(e.plan_t)], "u": e.plan_u[_keep(e.plan_t)], "mode": str(e.plan_mode[0])}
                for e in eps]
        kw = dict(ds.meta.env_kwargs)
        return make_tracking_vecenv(env_id, config.num_envs, refs, kw, seed=config.seed), kw
    from trackleg_gym.envs.sb3 import make_sb3

    kw = dict(env_kwargs or {})
    venv = make_sb3(env_id, config.num_envs, monitor=False, **kw)
    venv.seed(config.seed)
    return venv, kw


def _normalization_and_net(loaded, bc: Policy | None, ds, config: RLConfig, venv):
    """Observation mean and std, hidden widths and activation: the resumed
    run's, the BC policy's, the demos' statistics, or a random-action rollout's."""
    if loaded is not None:
        mean, std = np.asarray(loaded.trackleg["obs_mean"]), np.asarray(loaded.trackleg["obs_std"])
        return mean, std, tuple(loaded.trackleg["hidden"]), loaded.trackleg["activation"]
    if bc is not None:
        return bc.obs_mean.numpy(), bc.obs_std.numpy(), bc.config.hidden, bc.config.activation
    if ds is not None:
        X, _ = ds.arrays()
        return X.mean(0), np.maximum(X.std(0), 1e-3), config.hidden, "tanh"
    mean, std = _random_obs_stats(venv, 32, config.seed)
    venv.seed(config.seed)
    return mean, std, config.hidden, "tanh"


def _initial_log_std(config: RLConfig, bc: Policy | None, tracking: bool) -> float:
    if config.log_std_init is not None:
        return config.log_std_init
    if config.init == "bc":
        return float(np.log(0.5 * float(bc.act_std.mean())))
    return -2.0 if tracking else 0.0


def _new_model(config: RLConfig, venv, hidden, act: str, log_std: float, bc: Policy | None, ds, mean, std,
               tensorboard: str | None):
    """A fresh PPO or SAC model, initialized as ``config.init`` says (module doc)."""
    from stable_baselines3 import PPO, SAC

    act_fn = _ACT[act]
    if config.algo == "ppo":
        model = PPO("MlpPolicy", venv, learning_rate=config.learning_rate, n_steps=config.n_steps,
                    batch_size=config.batch_size, seed=config.seed, verbose=0, tensorboard_log=tensorboard,
                    device="cpu", target_kl=config.target_kl,
                    policy_kwargs=dict(net_arch=dict(pi=list(hidden), vf=list(hidden)), activation_fn=act_fn,
                                       log_std_init=log_std))
        if config.init == "bc":
            _copy_bc_into_ppo(model, bc)
        elif config.init == "residual":
            with torch.no_grad():
                model.policy.action_net.weight.zero_()
                model.policy.action_net.bias.zero_()
        return model
    model = SAC("MlpPolicy", venv, learning_rate=config.learning_rate, batch_size=config.batch_size,
                seed=config.seed, verbose=0, learning_starts=min(1000, config.timesteps // 4),
                tensorboard_log=tensorboard, device="cpu",
                policy_kwargs=dict(net_arch=list(hidden), activation_fn=act_fn))
    if config.init == "bc":
        _pretrain_sac_actor(model, bc, ds, mean, std, config.pretrain_steps)
    elif config.init == "residual":
        with torch.no_grad():
            model.policy.actor.mu.weight.zero_()
            model.policy.actor.mu.bias.zero_()
    return model


def _run_info(model, cb) -> dict[str, Any]:
    """The run's figures: steps, episodes, and success, return and length of the last episodes."""
    last = cb.successes[-50:]
    buf = list(model.ep_info_buffer or [])
    return {"timesteps": int(model.num_timesteps), "episodes": cb.episodes,
            "success_rate_last": float(np.mean(last)) if last else float("nan"),
            "return_mean_last": float(np.mean([e["r"] for e in buf])) if buf else float("nan"),
            "length_mean_last": float(np.mean([e["l"] for e in buf])) if buf else float("nan")}


def train_rl(env_id: str, demos=None, config: RLConfig = RLConfig(), bc_policy=None,
             progress: bool = False, *, save_sb3=None, resume=None, tensorboard: str | None = None,
             log_every: int | None = None, echo=print, env_kwargs: dict | None = None) -> tuple[Policy, dict[str, Any]]:
    """PPO or SAC on the batched env, from scratch or from a BC policy.

    Without ``demos`` the agent trains on the plain env (its own goals and
    rewards, no reference), observations standardized by statistics of a
    short random-action rollout. With ``demos`` it trains on the tracking
    env over the demos' references (see the module doc).

    Args:
        env_id: TrackLeg id (the demos' env when demos are given).
        demos: a demos directory or Dataset, or None (plain env, init "none").
        config: settings.
        bc_policy: a Policy or a policy path (needed for init "bc"/"residual").
        progress: SB3's progress bar (shown only when ``tqdm`` and ``rich`` are
            installed; see :func:`progress_bar_available`).
        save_sb3: write the SB3 model here (``PPO.load`` / ``SAC.load``); the
            observation normalization is stored in it as ``model.trackleg``.
        resume: an SB3 zip written by an earlier run (``save_sb3``): training
            goes on from its weights, optimizer and step count.
        tensorboard: TensorBoard log directory (SB3's ``tensorboard_log``).
        log_every: print a progress line every this many steps (0: only at the end;
            None: none).
        echo: where progress lines go.
        env_kwargs: extra environment arguments (plain env only).

    Returns:
        (exported policy, {"timesteps", "episodes", "success_rate_last", "return_mean_last",
        "length_mean_last"}).

    Raises:
        ValueError: inconsistent settings (a BC init without a policy, demos
            of another env, a resume file of another algorithm or env).
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import VecMonitor

    algo_cls = PPO if config.algo == "ppo" else SAC
    torch.set_num_threads(1)
    bc = _bc_of(env_id, config, bc_policy, tensorboard)
    loaded = _resumed(resume, algo_cls, config, env_id)
    ds = _demo_dataset(demos, env_id, config, loaded is not None)
    venv, kw = _training_vecenv(env_id, ds, config, env_kwargs)
    mean, std, hidden, act = _normalization_and_net(loaded, bc, ds, config, venv)
    if config.init == "residual":
        venv = ResidualActions(venv, bc, config.residual_scale)
    venv = VecMonitor(FixedNormalize(venv, mean, std))
    if loaded is not None:
        model = loaded
        model.set_env(venv)
        if tensorboard is not None:
            model.tensorboard_log = tensorboard
    else:
        model = _new_model(config, venv, hidden, act, _initial_log_std(config, bc, ds is not None), bc, ds,
                           mean, std, tensorboard)
    if config.algo == "ppo" and config.anchor > 0:
        from .anchor import attach_anchor

        attach_anchor(model, config.anchor, batch_size=config.batch_size, seed=config.seed)
    init = loaded.trackleg["init"] if loaded is not None else config.init
    model.trackleg = {"env_id": env_id, "env_kwargs": _plain_kwargs(kw), "tracking": ds is not None,
                      "obs_mean": np.asarray(mean, float).tolist(), "obs_std": np.asarray(std, float).tolist(),
                      "hidden": list(hidden), "activation": act, "init": init, "algo": config.algo}

    cb = _report_callback(log_every or 0, echo)
    show_bar = bool(progress) and progress_bar_available()
    model.learn(total_timesteps=int(config.timesteps), callback=cb, progress_bar=show_bar,
                reset_num_timesteps=loaded is None, tb_log_name=config.algo.upper())
    if log_every is not None:
        echo(cb.line())
    if save_sb3 is not None:
        Path(save_sb3).parent.mkdir(parents=True, exist_ok=True)
        model.save(save_sb3)
    meta = {"training": [{"algo": config.algo, "init": init, "timesteps": int(model.num_timesteps),
                          "num_envs": config.num_envs, "tracking": ds is not None,
                          "dataset": str(ds.root) if ds is not None else None,
                          "sb3": str(save_sb3) if save_sb3 is not None else None}]}
    if bc is not None:
        meta["training"] = list(bc.metadata.get("training", [])) + meta["training"]
    pol = export_sb3_policy(model, config.algo, mean, std, env_id, kw, act,
                            base=bc if config.init == "residual" else None,
                            residual_scale=config.residual_scale, metadata=meta)
    info = _run_info(model, cb)
    venv.close()
    return pol, info


def _plain_kwargs(kw: dict) -> dict:
    out = {}
    for k, v in kw.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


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
