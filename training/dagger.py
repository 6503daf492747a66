"""DAgger with the planner as expert (and DART noise injection).

Each iteration rolls out episodes in the tracking env, on the references of
the demos dataset (its training seeds, the start re-drawn by the env's
``start_noise``), and relabels every ``relabel_every``-th visited state with
the expert's action there: a re-plan from that exact state to the episode's
goal over the rest of the reference's horizon (at least
``min_replan_horizon``), warm-started from the reference's remaining part
(:meth:`training.experts.Expert.replan`); the label is the re-plan's mean
control over the first control period. The labelled states join the
aggregate dataset and the policy is trained further on all of it.

Who acts during a rollout:

* ``mode="dagger"`` (default): the learner, except with probability
  ``beta0 ** (i - 1)`` in iteration ``i`` (i >= 1; the first round is the
  expert's) the expert's label is executed;
* ``mode="dart"``: the expert (its label), as in DART: the data stays on
  the expert's distribution, widened by the noise.

Either way Gaussian noise of std ``noise`` (in normalized action units) can be
added to the executed action (DART's noise injection); labels are clean.

The label (``relabel``):

* ``"track"``: a short-horizon tracking re-plan back onto the reference
  (:meth:`training.experts.Expert.track`);
* ``"goal"``: a re-plan to the goal over the rest of the reference
  (:meth:`training.experts.Expert.replan`);
* ``"tvlqr"``: the plan plus time-varying LQR feedback around it
  (:class:`training.baselines.TVLQR` on the reference, bound once per
  rollout): the planner's plan stays the expert, a label is a
  matrix-vector product instead of a re-plan, and the learner distills at
  least the TVLQR tracker.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .baselines import TVLQR, PlanSamples, TVLQRWeights
from .bc import BCConfig, train_bc
from .dataset import Dataset, load_demos
from .experts import Expert, ExpertSettings, holding_control, mean_controls

if TYPE_CHECKING:  # torch (under .policy) is imported where it is used: the CLI reads the defaults without it
    from .policy import Policy

__all__ = ["DaggerConfig", "DaggerHistory", "train_dagger", "collect_rollout", "tvlqr_label", "RELABELS"]

#: the accepted label kinds (see the module doc)
RELABELS = ("track", "goal", "tvlqr")


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger settings.

    Attributes:
        iterations: aggregation rounds.
        rollouts: episodes per round.
        relabel_every: relabel every k-th visited state.
        beta0: expert-execution probability base (dagger mode): ``beta0 ** (i - 1)``
            in round i, so round 1 rolls out the expert (as in Ross et al.).
        noise: std of Gaussian noise on executed actions (normalized units).
        mode: "dagger" or "dart".
        bc: the initial behaviour cloning (on the demos).
        retrain_steps: gradient steps per round (continuing from the current
            policy; None = ``bc.steps // 2``).
        rollout_seed: first env seed of the rollouts (kept apart from
            evaluation seeds).
        workers: processes for the rollouts (re-planning dominates).
        expert: planner settings for the re-plans.
        learner_first: ``beta0 ** i`` in round i instead (the learner acts
            from round 1; the session-2 schedule).
        onpolicy_weight: the rolled-out (relabelled) samples are repeated
            so that they make up at least this fraction of the training set
            (the demos are many more).
        relabel: "track" (a short-horizon re-plan back onto the reference,
            :meth:`~training.experts.Expert.track`), "goal" (a re-plan to the
            goal over the rest of the reference, :meth:`~training.experts.Expert.replan`)
            or "tvlqr" (the reference's control plus TVLQR feedback, see the module doc).
        final_steps: gradient steps of a last fit of a new network on the
            whole aggregate after the last round (0 = none: the last round's
            policy is returned).
        tvlqr: the TVLQR weights of the ``"tvlqr"`` label.
        fresh_rounds: each round fits a new network (and normalization) to
            the aggregate instead of continuing the previous one (for labels
            much wider than the demos' actions, e.g. TVLQR's).
        save_samples: write the relabelled samples (``obs``, ``labels``,
            ``round``) to this .npz after every round (None = do not).
    """

    iterations: int = 4
    rollouts: int = 16
    relabel_every: int = 2
    beta0: float = 0.5
    noise: float = 0.0
    mode: str = "dagger"
    bc: BCConfig = BCConfig()
    retrain_steps: int | None = None
    rollout_seed: int = 50_000
    workers: int = 1
    expert: ExpertSettings = ExpertSettings()
    relabel: str = "track"
    onpolicy_weight: float = 0.5
    learner_first: bool = False
    final_steps: int = 20000
    tvlqr: TVLQRWeights = TVLQRWeights()
    fresh_rounds: bool = False
    save_samples: str | None = None

    def __post_init__(self):
        if not 0 <= self.onpolicy_weight < 1:
            raise ValueError(f"onpolicy_weight={self.onpolicy_weight} must be in [0, 1)")
        if self.relabel not in RELABELS:
            raise ValueError(f"relabel={self.relabel!r}: accepted {', '.join(map(repr, RELABELS))}")
        if self.final_steps < 0:
            raise ValueError(f"final_steps={self.final_steps} must be >= 0")
        if self.mode not in ("dagger", "dart"):
            raise ValueError(f"mode={self.mode!r}: accepted 'dagger', 'dart'")
        if self.iterations < 0 or self.rollouts < 1 or self.relabel_every < 1:
            raise ValueError(f"iterations={self.iterations}, rollouts={self.rollouts}, relabel_every="
                             f"{self.relabel_every}: need >= 0, >= 1, >= 1")
        if not 0 <= self.beta0 <= 1 or self.noise < 0:
            raise ValueError(f"beta0={self.beta0} must be in [0, 1] and noise={self.noise} >= 0")


@dataclass(frozen=True)
class DaggerHistory:
    """Per round: samples aggregated, relabel failures, rollout successes, losses."""

    rounds: tuple[dict, ...]

    def as_dict(self) -> dict:
        return {"rounds": list(self.rounds)}


_WORKER: dict = {}
_LOG = logging.getLogger(__name__)


def _rollout_state(env_id: str, env_kwargs: dict, expert: ExpertSettings):
    key = (env_id, repr(sorted(env_kwargs.items())), expert)
    st = _WORKER.get(key)
    if st is None:
        import gymnasium as gym

        import trackleg_gym  # noqa: F401

        env = gym.make(env_id, **env_kwargs)
        st = (env, Expert(env_id, expert, robot=env.unwrapped.robot))
        _WORKER.clear()
        _WORKER[key] = st
    return st


def _plan_result_from_episode(ep, robot):
    """A planner-Result-like object of a stored plan (for warm starts and the
    reference length): only the attributes ``result_tail``/``interpolate`` use."""
    from planners.result import Result

    t = np.asarray(ep.plan_t, float)
    modes, phase = [], []
    for m in ep.plan_mode:
        m = str(m)
        if not modes or modes[-1] != m:
            modes.append(m)
        phase.append(len(modes) - 1)
    phase = np.array(phase)
    ptimes = tuple((float(t[phase == k][0]), float(t[phase == k][-1])) for k in range(len(modes)))
    # accelerations and multipliers from the forward dynamics at the stored
    # nodes (a consistent primal guess for the re-plans)
    q, v, u = np.asarray(ep.plan_q), np.asarray(ep.plan_v), np.asarray(ep.plan_u)
    a = np.zeros_like(q)
    lam_phases = []
    for k in range(len(modes)):
        dyn = robot.dynamics(modes[k])
        idx = np.flatnonzero(phase == k)
        L = np.zeros((idx.size, dyn.nc))
        for j, i in enumerate(idx):
            a[i], L[j] = dyn.forward(q[i], v[i], u[i])
        lam_phases.append(L)
    lam_phases = tuple(lam_phases)
    ncmax = max(l.shape[1] for l in lam_phases)
    lam = np.vstack([np.hstack([l, np.full((l.shape[0], ncmax - l.shape[1]), np.nan)]) for l in lam_phases])
    return Result(task="stored", success=True, status="stored", objective=float(ep.objective), iterations=0,
                  solve_time=0.0, setup_time=0.0, cache_hit=False, transcription="trapezoid",
                  constraint_level="all", t=t, q=q, v=v, a=a, u=u, lam=lam, lam_phases=lam_phases,
                  phase=phase, modes=tuple(modes), phase_times=ptimes, coordinates=tuple(robot.coordinates),
                  actuators=tuple(robot.actuators), violations=(), max_violation=0.0, robot=robot)


def expert_label(expert: Expert, env, reference_result, goal, dt: float, relabel: str = "track",
                 previous=None):
    """The expert's normalized action at the env's current state, or None if
    the re-plan failed. Returns (action or None, plan result).

    ``relabel="track"``: a short-horizon tracking re-plan
    (:meth:`~training.experts.Expert.track`; where its window spans a mode
    switch, the goal re-plan); ``"goal"``: a re-plan to the goal over the rest
    of the reference (:meth:`~training.experts.Expert.replan`). ``previous``:
    the tracking re-plan of an earlier label of the same rollout, a warm
    start (:meth:`~training.experts.Expert.track`)."""
    st = env.unwrapped.state
    res = None
    if relabel == "track":
        try:
            res = expert.track(st["q"], st["v"], st["mode"], st["t"], reference_result, previous=previous)
        except ValueError:
            res = None
    if res is None:
        res = expert.replan(st["q"], st["v"], st["mode"], st["t"], goal, reference_result)
    if not res.success:
        return None, res
    robot = env.unwrapped.robot
    hold = holding_control(robot, res.modes[-1], res.q[-1])
    u = mean_controls(res, np.array([float(res.t[0])]), dt, after=hold)[0]
    return np.clip(u / robot.effort_limits, -1.0, 1.0).astype(np.float32), res


def tvlqr_label(controller: TVLQR) -> np.ndarray:
    """The TVLQR label at the bound env's current state: the reference's
    control plus the feedback ``-K_k (x - x_ref_k)``, normalized and clipped
    (:meth:`training.baselines.TVLQR.act`; the observation is not used)."""
    return controller.act(None)


def _tvlqr_for(env, ep, dt: float, weights: TVLQRWeights = TVLQRWeights()) -> TVLQR:
    """A TVLQR bound to ``env`` on the episode's reference, cached per worker
    by episode seed and weights (the gains depend on the reference only)."""
    cache = _WORKER.setdefault("tvlqr", {})
    key = (int(ep.seed), id(env), weights)
    ctrl = cache.get(key)
    if ctrl is None:
        if len(cache) > 64:
            cache.clear()
        ctrl = TVLQR(weights).bind(env, PlanSamples.from_episode(ep, dt))
        cache[key] = ctrl
    return ctrl


def collect_rollout(args) -> dict[str, Any]:
    """One rollout (module-level, for worker processes).

    ``args = (env_id, env_kwargs, expert_settings, policy_payload or None,
    episode (dataset Episode), seed, beta, noise, mode, relabel_every[, relabel[,
    tvlqr weights]])``.
    Returns {"obs", "labels", "relabel_failures", "success", "steps", "label_seconds"}.
    """
    (env_id, env_kwargs, expert_settings, payload, ep, seed, beta, noise, mode, every, *rest) = args
    relabel = rest[0] if rest else "track"
    weights = rest[1] if len(rest) > 1 else TVLQRWeights()
    env, expert = _rollout_state(env_id, env_kwargs, expert_settings)
    import torch

    from .policy import Policy

    torch.set_num_threads(1)
    policy = Policy.from_payload(payload) if payload is not None else None
    robot = env.unwrapped.robot
    dt = env.unwrapped.dt
    ref_res = _plan_result_from_episode(ep, robot)
    from .demos import reference_from_result

    ref = reference_from_result(ref_res)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=int(seed), options={"reference": ref})
    goal = np.asarray(info["goal"], float)
    lqr = _tvlqr_for(env, ep, dt, weights) if relabel == "tvlqr" else None
    warm_previous = rest[2] if len(rest) > 2 else True
    previous = None
    O, L = [], []
    fails = 0
    k = 0
    t_label = 0.0
    success = False
    while True:
        label = None
        expert_acts = mode == "dart" or policy is None or rng.uniform() < beta
        if k % every == 0 or expert_acts:
            t1 = time.perf_counter()
            if lqr is not None:
                label = tvlqr_label(lqr)
            else:
                label, res = expert_label(expert, env, ref_res, goal, dt, relabel,
                                          previous=previous if warm_previous else None)
                previous = res if res is not None and res.success else None
            t_label += time.perf_counter() - t1
            if label is None:
                fails += 1
            else:  # every label made is kept (also those made only for the expert to act)
                O.append(obs.copy())
                L.append(label)
        if expert_acts and label is not None:
            a = label
        else:
            a = policy.act(obs) if policy is not None else np.zeros(robot.nu)
        a = np.asarray(a, np.float32)
        if noise > 0:
            a = np.clip(a + rng.normal(0.0, noise, a.shape), -1.0, 1.0).astype(np.float32)
        obs, _, term, trunc, info = env.step(a)
        k += 1
        if term or trunc:
            success = bool(info["is_success"])
            break
    return {"obs": np.array(O, np.float32).reshape(-1, env.observation_space.shape[0]),
            "labels": np.array(L, np.float32).reshape(-1, robot.nu), "relabel_failures": fails,
            "success": success, "steps": k, "label_seconds": t_label}


def train_dagger(demos, config: DaggerConfig = DaggerConfig(), policy: Policy | None = None,
                 progress: bool = False, callback=None) -> tuple[Policy, DaggerHistory]:
    """DAgger (or DART) on a demos dataset; returns the final policy and history.

    Args:
        demos: a dataset directory or :class:`~training.dataset.Dataset`.
        config: settings.
        policy: start from this policy (else behaviour cloning on the demos).
        progress: tqdm bars.
        callback: ``callback(policy, record)`` after each round (and after the
            final fit), with that round's history record (a dict it may add
            keys to, e.g. a validation success rate for learning curves).
    """
    from . import executors

    ds = demos if isinstance(demos, Dataset) else load_demos(demos)
    eps = list(ds.episodes())
    if not eps:
        raise ValueError(f"{ds.root}: no successful episodes ({ds.summary()})")
    X, Y = ds.arrays()
    if policy is None:
        policy, h = train_bc(X, Y, ds.meta.env_id, ds.meta.env_kwargs, config.bc, progress=progress,
                             metadata={"dataset": str(ds.root)})
        rounds = [{"round": 0, "samples": int(len(X)), "train_loss": h.train_loss[-1]}]
    else:
        rounds = []
    steps = config.retrain_steps if config.retrain_steps is not None else max(1, config.bc.steps // 2)
    aggO, aggL = [X], [Y]
    rng = np.random.default_rng(config.bc.seed)
    seed = config.rollout_seed
    with executors.WorkerPool(config.workers) as pool:
        for it in range(1, config.iterations + 1):
            policy, seed = _round(it, config, ds, eps, policy, pool, rng, seed, steps, aggO, aggL, rounds,
                                  progress)
            if callback is not None:
                callback(policy, rounds[-1])
            if config.save_samples:
                _save_samples(config.save_samples, aggO[1:], aggL[1:])
    if config.final_steps and len(aggO) > 1:
        # a fresh network (and normalization) fitted to the whole aggregate:
        # the rounds' continued fits (a restarted learning-rate schedule each
        # round) end at a several times higher loss
        t0 = time.perf_counter()
        trainO, trainL = _training_set(aggO, aggL, config.onpolicy_weight)
        cfg = dataclasses.replace(config.bc, steps=config.final_steps)
        meta = {k: v for k, v in policy.metadata.items() if k != "training"}
        previous = list(policy.metadata.get("training", []))
        policy, h = train_bc(trainO, trainL, ds.meta.env_id, ds.meta.env_kwargs, cfg, progress=progress,
                             metadata=meta)
        policy.metadata["training"] = previous + policy.metadata.get("training", [])
        rounds.append({"round": "final", "samples": int(sum(len(o) for o in aggO)), "train_loss": h.train_loss[-1],
                       "seconds": time.perf_counter() - t0})
        if callback is not None:
            callback(policy, rounds[-1])
    policy.metadata.setdefault("training", []).append({"algo": config.mode, "rounds": rounds})
    return policy, DaggerHistory(tuple(rounds))


def in_job_order(jobs, done) -> list:
    """The results of ``done`` = [(job, result), ...] (as a pool finished
    them) in the order of ``jobs``. The aggregate, and with it the fit's
    minibatches, must not depend on which worker finished first: in
    completion order two runs of one ``trackleg pipeline`` command gave
    different rounds (UGV seed 0, validation 90/80/100 % against 100/100/80 %)."""
    pos = {id(j): k for k, j in enumerate(jobs)}
    if len(done) != len(jobs) or sorted(pos.get(id(j), -1) for j, _ in done) != list(range(len(jobs))):
        raise RuntimeError(f"{len(done)} results for {len(jobs)} jobs: a result without its job")
    out = [None] * len(jobs)
    for j, r in done:
        out[pos[id(j)]] = r
    return out


def _training_set(aggO, aggL, weight: float):
    """The demos (``aggO[0]``) and the relabelled samples (the rest): the
    on-policy samples are few beside the demos, so they are repeated to make
    up at least ``weight`` of the training set."""
    nd, nn_ = len(aggO[0]), sum(len(o) for o in aggO[1:])
    rep = 1
    if nn_ and weight > 0:
        rep = max(1, int(np.ceil(weight / (1 - weight) * nd / nn_)))
    return np.concatenate([aggO[0]] + aggO[1:] * rep), np.concatenate([aggL[0]] + aggL[1:] * rep)


def _save_samples(path, obs_rounds, label_rounds) -> None:
    """The relabelled samples so far, atomically (temporary name, then rename)."""
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    rnd = np.concatenate([np.full(len(o), i + 1, np.int32) for i, o in enumerate(obs_rounds)])
    np.savez(tmp, obs=np.concatenate(obs_rounds), labels=np.concatenate(label_rounds), round=rnd)
    tmp.replace(path)


def _round(it, config, ds, eps, policy, pool, rng, seed, steps, aggO, aggL, rounds, progress):
    """One DAgger round: roll out, relabel, aggregate, retrain. Returns (policy, next seed)."""
    t0 = time.perf_counter()
    beta = (config.beta0 ** (it if config.learner_first else it - 1)) if config.mode == "dagger" else 1.0
    payload = policy.to_payload()
    picks = rng.integers(0, len(eps), size=config.rollouts)
    jobs = []
    for j in picks:
        jobs.append((ds.meta.env_id, dict(ds.meta.env_kwargs), config.expert, payload, eps[int(j)],
                     seed, beta, config.noise, config.mode, config.relabel_every, config.relabel, config.tvlqr))
        seed += 1
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc=f"dagger round {it}", unit="rollout")
    done = []
    for job, out in pool.run(collect_rollout, jobs):
        done.append((job, out))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    outs = in_job_order(jobs, done)
    newO = np.concatenate([o["obs"] for o in outs])
    newL = np.concatenate([o["labels"] for o in outs])
    aggO.append(newO)
    aggL.append(newL)
    cfg = dataclasses.replace(config.bc, steps=steps, seed=config.bc.seed + it)
    trainO, trainL = _training_set(aggO, aggL, config.onpolicy_weight)
    if config.fresh_rounds:
        # a new network and normalization each round: labels far wider than
        # the demos' actions (TVLQR's) are fitted badly in the demos' action units
        meta = {k: v for k, v in policy.metadata.items() if k != "training"}
        previous = list(policy.metadata.get("training", []))
        policy, h = train_bc(trainO, trainL, ds.meta.env_id, ds.meta.env_kwargs, cfg, progress=progress,
                             metadata=meta)
        policy.metadata["training"] = previous + policy.metadata.get("training", [])
    else:
        policy, h = train_bc(trainO, trainL, config=cfg, policy=policy, progress=progress)
    rounds.append({"round": it, "beta": beta, "new_samples": int(len(newO)),
                   "samples": int(sum(len(o) for o in aggO)),
                   "relabel_failures": int(sum(o["relabel_failures"] for o in outs)),
                   "rollout_success": float(np.mean([o["success"] for o in outs])),
                   "rollout_steps": int(sum(o["steps"] for o in outs)),
                   "label_seconds": float(sum(o.get("label_seconds", 0.0) for o in outs)),
                   "train_loss": h.train_loss[-1], "seconds": time.perf_counter() - t0})
    _LOG.info("dagger round %d: %s", it, ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                  for k, v in rounds[-1].items()))
    return policy, seed
