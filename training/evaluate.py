"""Held-out evaluation of a policy or a baseline in the tracking environment.

Episode ``i`` uses seed ``seed + i``: the env's ``reset(seed=...)`` draws the
goal and the perturbed start, the expert plans from that start to that goal,
and the controller tracks the plan in the tracking env (started at the same
perturbed state). Use seeds disjoint from the training seeds (the defaults:
demos from 0, evaluation from 100000) for held-out goals and perturbations.

Reported per episode and aggregated:

* ``success``: the env's ``info["is_success"]`` (goal reached and held at rest);
* ``final_error``: ``|goal - achieved|`` (the env's goal coordinates) at the end, m;
* ``tracking_rms``: RMS over the steps of the base-position error to the
  reference (the reference's final state after its end), m;
* ``effort``: ``sum_k |u_k|^2 dt`` in physical units (N^2 s or N^2 m^2 s);
* ``failure``: the env's failure reason, if any;
* ``plan_iterations``, ``plan_seconds``: the cold plan (IPOPT iterations, wall s).

``controller="expert"`` is the planner itself as a receding-horizon
controller (:class:`training.mpc.ExpertController`): it re-plans from the
env's state at every step. Its episodes also record the re-plans: how many,
how many failed and fell back to the last good plan, their IPOPT iterations
and wall times (``replan_ms``), and the failures' statuses with their most
violated constraint (phase, node); the report aggregates them (``expert``:
median and 95th percentile of the re-plan time, failures, fallbacks).

``noise``: Gaussian noise of this std (normalized action units, the DAgger
setting) added to every executed action, drawn from the episode's seed;
``noise_during="motion"`` adds it only while the reference runs, not in the
``reference_hold`` after its end (the noise then tests how the controller
copes with perturbed motion, and the at-rest part of success is judged
without noise; ``"episode"``, the default, adds it to every action).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .baselines import BASELINES, PlanSamples
from .demos import DEFAULT_LOOKAHEAD, plan_observations, reference_from_result, tracking_env_kwargs
from .experts import Expert, ExpertSettings
from .mpc import ExpertController, MPCSettings

__all__ = ["EpisodeStats", "EvalReport", "evaluate", "resolve_controller", "HELD_OUT_SEED", "EXPERT"]

#: the controller name of the planner as a receding-horizon controller
EXPERT = "expert"

HELD_OUT_SEED = 100_000


@dataclass(frozen=True)
class EpisodeStats:
    """One evaluation episode (see the module doc)."""

    seed: int
    planned: bool
    plan_status: str
    success: bool
    failure: str | None
    final_error: float
    tracking_rms: float
    effort: float
    steps: int
    goal: tuple[float, ...]
    plan_iterations: int = -1
    plan_seconds: float = float("nan")
    replans: int = 0
    replan_failures: int = 0
    fallbacks: int = 0
    replan_ms: tuple[float, ...] = ()
    replan_iterations: tuple[int, ...] = ()
    failures: tuple[str, ...] = ()
    arrived: bool = False


@dataclass(frozen=True)
class EvalReport:
    """Aggregate of an evaluation.

    Attributes:
        env_id, controller: what was evaluated.
        episodes, seed: the seeds ``seed .. seed + episodes - 1``.
        success_rate: successes / planned episodes.
        arrived_rate: planned episodes that ended in the task's goal
            condition (the goal within tolerance, and where the task says so
            rods upright or the base level: ``Core.at_goal``) and without a
            failure (fall, forbidden contact), at rest or not. Under action
            noise it tells a controller that reached the goal from one that
            did not: the rest condition of success (every link below
            ``rest_rate``) can be out of reach while the noise goes on (the
            wheeled bicycle's axles: 10 % success with noise throughout,
            10/10 with ``noise_during="motion"``), or the controller may not
            settle a disturbed robot in time (the double pendulum: 10 %
            either way).
        plan_failures: episodes whose plan failed (no reference to track).
        final_error_mean, final_error_median: m.
        tracking_rms_mean: m.
        effort_mean: N^2 s (physical units).
        seconds: wall time.
        per_episode: the :class:`EpisodeStats`.
        files: plot and GIF paths written.
        noise: action-noise std (normalized units).
        noise_during: ``"episode"`` (every action) or ``"motion"`` (while
            the reference runs; see the module doc).
        cold_plan: the cold plans: iterations and seconds (median, max).
        expert: the re-plans of ``controller="expert"`` (empty otherwise):
            count, failures, fallbacks, iterations (median, p95), wall ms
            (median, p95, max) and the most frequent failures.
    """

    env_id: str
    controller: str
    episodes: int
    seed: int
    success_rate: float
    plan_failures: int
    final_error_mean: float
    final_error_median: float
    tracking_rms_mean: float
    effort_mean: float
    seconds: float
    per_episode: tuple[EpisodeStats, ...] = ()
    files: dict = field(default_factory=dict)
    noise: float = 0.0
    cold_plan: dict = field(default_factory=dict)
    expert: dict = field(default_factory=dict)
    arrived_rate: float = 0.0
    noise_during: str = "episode"

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["per_episode"] = [dataclasses.asdict(e) for e in self.per_episode]
        return d

    def _noise_text(self) -> str:
        if not self.noise:
            return ""
        return f", action noise {self.noise:g}" + (" during the motion" if self.noise_during == "motion" else "")

    def summary(self) -> str:
        s = (f"{self.env_id} {self.controller}: success {100 * self.success_rate:.1f}% over "
             f"{self.episodes - self.plan_failures} planned episodes ({self.plan_failures} plan failures)"
             f"{self._noise_text()}; "
             f"arrived (goal condition, at rest or not) {100 * self.arrived_rate:.1f}%; "
             f"final error mean {self.final_error_mean:.3f} (median {self.final_error_median:.3f}); "
             f"tracking RMS {self.tracking_rms_mean:.3f} m; effort {self.effort_mean:.3g}")
        c = self.cold_plan
        if c:
            s += (f"\n  cold plans: iterations median {c['iterations_median']:g} (max {c['iterations_max']:g}), "
                  f"{c['seconds_median']:.2f} s median (max {c['seconds_max']:.2f} s)")
        e = self.expert
        if e:
            s += (f"\n  re-plans: {e['replans']}, failed {e['replan_failures']}, fallbacks {e['fallbacks']}; "
                  f"iterations median {e['iterations_median']:g} (p95 {e['iterations_p95']:g}); "
                  f"time median {e['ms_median']:.1f} ms, p95 {e['ms_p95']:.1f} ms, max {e['ms_max']:.1f} ms")
            for f_, n in e.get("top_failures", []):
                s += f"\n    {n} x {f_}"
        return s


def resolve_controller(controller):
    """A controller from a name ("expert", "open-loop", "tvlqr"), a policy path, or an object.

    Returns (controller, name, policy-or-None); for "expert" the controller
    is None (:func:`evaluate` makes the :class:`~training.mpc.ExpertController`)."""
    import sys

    if isinstance(controller, str):
        if controller == EXPERT:
            return None, EXPERT, None
        if controller in BASELINES:
            return BASELINES[controller](), controller, None
        p = Path(controller)
        if not p.is_file():
            raise ValueError(f"controller {controller!r}: not a policy file, nor one of "
                             f"{sorted(BASELINES) + [EXPERT]}")
        from .policy import load_policy  # (torch: only for a policy)

        pol = load_policy(p)
        return pol, p.name, pol
    policy_module = sys.modules.get(f"{__package__}.policy")  # a Policy object: its module is loaded
    if policy_module is not None and isinstance(controller, policy_module.Policy):
        return controller, "policy", controller
    if hasattr(controller, "act"):
        return controller, type(controller).__name__, None
    raise ValueError(f"controller {controller!r}: need a policy, a policy path, or one of {sorted(BASELINES)}")


def _achieved(core, q, v) -> np.ndarray:
    """The env's achieved goal coordinates at (q, v)."""
    return np.asarray(core.current(np.asarray(q, float), np.asarray(v, float)).ach, float).reshape(-1)


def _base_pos(core, Q, V) -> np.ndarray:
    robot = core.robot
    base = robot.spec.base
    return np.array([robot.link_poses(q)[base][0] for q in np.asarray(Q, float)])


def evaluate(
    env_id: str,
    controller,
    episodes: int = 100,
    seed: int = HELD_OUT_SEED,
    expert: ExpertSettings = ExpertSettings(),
    env_kwargs: dict | None = None,
    plot: str | Path | None = None,
    gif: str | Path | None = None,
    plot_episodes: int = 5,
    progress: bool = False,
    workers: int = 1,
    plans: dict | None = None,
    noise: float = 0.0,
    mpc: MPCSettings = MPCSettings(),
    noise_during: str = "episode",
) -> EvalReport:
    """Run held-out episodes (see the module doc).

    Args:
        env_id: TrackLeg id.
        controller: a :class:`~training.policy.Policy`, a policy file,
            "expert" (the planner re-planning at every step, see the module
            doc), "open-loop" or "tvlqr".
        episodes: number of episodes.
        seed: first seed.
        expert: planner settings of the references.
        env_kwargs: tracking env kwargs (default: the policy's, else the demos default).
        plot: PNG of the first ``plot_episodes`` trajectories against their references.
        gif: GIF of the first episode (reference as a ghost).
        progress: a tqdm bar.
        plans: a cache ``{seed: planner Result}`` of the references: a seed
            found there is not planned again, a seed planned here is added
            (several controllers on the same seeds then track the same plans).
            Only with ``workers == 1``.
        workers: processes; the seeds are split into that many consecutive
            blocks (the first, with the plot and GIF, runs here). Each
            block's expert warm-starts from its own solved goals, so plans
            (and figures) can differ slightly from a one-process run.
        noise: action-noise std (normalized units; see the module doc).
        mpc: settings of ``controller="expert"``.
        noise_during: ``"episode"`` (every action, the default) or
            ``"motion"`` (while the reference runs; see the module doc).

    Raises:
        ValueError: bad arguments (unknown controller, a policy of another env, ...).
    """

    import trackleg_gym  # noqa: F401

    _check_evaluate_args(episodes, workers, noise, mpc, noise_during)
    if int(workers) > 1 and int(episodes) > 1:
        if plans is not None:
            raise ValueError("evaluate: a plans cache needs workers=1")
        return _evaluate_parallel(env_id, controller, int(episodes), int(seed), expert, env_kwargs, plot, gif,
                                  plot_episodes, progress, min(int(workers), int(episodes)), noise, mpc,
                                  noise_during)
    ctrl, name, pol = resolve_controller(controller)
    if pol is not None and pol.env_id and pol.env_id != env_id:
        raise ValueError(f"the policy was trained on {pol.env_id!r}, not {env_id!r}")
    env, tenv, kw = _eval_envs(env_id, pol, env_kwargs)
    core = tenv.unwrapped.core
    robot = core.robot
    dt = core.dt
    hold = int(round(kw.get("reference_hold", 1.0) / dt))
    ex = Expert(env_id, expert, robot=env.unwrapped.robot)
    if name == EXPERT:
        ctrl = ExpertController(ex, mpc)
    stats: list[EpisodeStats] = []
    traces = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(episodes), desc=f"evaluate {name}", unit="ep")
    for i in range(int(episodes)):
        s = int(seed) + i
        env.reset(seed=s)
        st = env.unwrapped.state
        q0, v0, mode, goal = st["q"], st["v"], st["mode"], st["goal"]
        res, p_it, tp = _reference_plan(ex, plans, s, goal, q0, v0, mode,
                                        _plan_progress(bar, i) if bar is not None else None)
        if not res.success:
            stats.append(_failed_plan(s, res, goal, p_it, tp))
            if bar is not None:
                bar.update(1)
            continue
        episode, trace = _tracked_episode(tenv, ctrl, name == EXPERT, res, s, (q0, v0, mode), goal, hold,
                                          noise, (p_it, tp), noise_during)
        stats.append(episode)
        if len(traces) < max(plot_episodes, 1 if gif else 0):
            traces.append(trace)
        if bar is not None:
            _bar_step(bar, stats, name == EXPERT)
    if bar is not None:
        bar.close()
    files = {}
    if plot and traces:
        files["plot"] = str(_plot(traces[:plot_episodes], Path(plot), env_id, name, robot))
    if gif and traces:
        files["gif"] = str(_gif(traces[0], Path(gif), core, dt))
    return _report(env_id, name, int(episodes), int(seed), stats, time.perf_counter() - t0, files, noise,
                   noise_during)


def _eval_envs(env_id: str, pol, env_kwargs):
    """(plain env for the starts and goals, tracking env, its kwargs): the
    given kwargs, else the policy's, else the demos' default."""
    import gymnasium as gym

    kw = dict(env_kwargs) if env_kwargs is not None else (
        dict(pol.env_kwargs) if pol is not None and pol.env_kwargs else tracking_env_kwargs(DEFAULT_LOOKAHEAD))
    kw["tracking"] = True
    base_kw = {k: kw[k] for k in ("start_noise", "robot_kwargs") if k in kw}
    env = gym.make(env_id, **base_kw)
    tenv = gym.make(env_id, **kw)
    if pol is not None and tenv.observation_space.shape[0] != pol.config.obs_dim:
        raise ValueError(f"the policy takes {pol.config.obs_dim} observations; {env_id} with {kw} gives "
                         f"{tenv.observation_space.shape[0]}")
    return env, tenv, kw


def _reference_plan(ex, plans: dict | None, seed: int, goal, q0, v0, mode, progress):
    """(plan, IPOPT iterations or -1 if cached, seconds or nan) of one
    episode's reference: from the ``plans`` cache, else planned (and cached)."""
    res = plans.get(seed) if plans is not None else None
    if res is not None:
        return res, -1, float("nan")
    tp = time.perf_counter()
    res, att = ex.plan(goal, q0, v0, mode, progress=progress)
    tp = time.perf_counter() - tp
    if plans is not None:
        plans[seed] = res
    return res, int(sum(max(a["iterations"], 0) for a in att)), tp


def _failed_plan(seed: int, res, goal, p_it: int, tp: float) -> EpisodeStats:
    """The record of an episode whose reference plan failed (not run)."""
    why = res.status + (f"; worst {res.violations[0]}" if res.violations else "")
    return EpisodeStats(seed, False, res.status, False, "plan failed", float("nan"), float("nan"), float("nan"), 0,
                        tuple(float(g) for g in goal), p_it, tp, failures=(why,))


NOISE_DURING = ("episode", "motion")


def _check_evaluate_args(episodes, workers, noise, mpc, noise_during="episode") -> None:
    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    if int(workers) < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise={noise!r} must be finite and >= 0 (normalized action units)")
    if not isinstance(mpc, MPCSettings):
        raise TypeError(f"mpc must be an MPCSettings, not {type(mpc).__name__}")
    if noise_during not in NOISE_DURING:
        raise ValueError(f"noise_during={noise_during!r} is not accepted: one of {', '.join(NOISE_DURING)}")


def _tracked_episode(tenv, ctrl, is_expert: bool, res, seed: int, start, goal, hold: int, noise: float,
                     plan_cost: tuple[int, float], noise_during: str = "episode"
                     ) -> tuple[EpisodeStats, dict[str, Any]]:
    """One episode of ``ctrl`` tracking the plan ``res`` from ``start`` = (q0,
    v0, mode): its :class:`EpisodeStats` and its trace for the figures."""
    core = tenv.unwrapped.core
    dt = core.dt
    q0, v0, mode = start
    ref = reference_from_result(res)
    conv = plan_observations(core, res, ref, dt, hold)
    plan = PlanSamples.from_observations(dt, conv)
    obs, info = tenv.reset(seed=seed, options={"reference": ref, "state": (q0, v0, mode)})
    if hasattr(ctrl, "reset"):
        ctrl.reset()
    if hasattr(ctrl, "bind"):
        ctrl.bind(tenv, plan)
    if is_expert:
        ctrl.start(res, goal)
    Q, V, U, success, failure, info = _run_episode(tenv, ctrl, is_expert, obs, q0, v0, noise,
                                                   np.random.default_rng(seed),
                                                   plan.steps - hold if noise_during == "motion" else None)
    P = _base_pos(core, Q, V)
    R = _base_pos(core, plan.q[np.minimum(np.arange(len(Q)), plan.steps)],
                  plan.v[np.minimum(np.arange(len(Q)), plan.steps)])
    rms = float(np.sqrt(np.mean(np.sum((P - R) ** 2, axis=1))))
    err = float(np.linalg.norm(np.asarray(info["goal"]) - _achieved(core, Q[-1], V[-1])))
    effort = float(np.sum(U ** 2) * dt)
    extra = _replan_stats(ctrl.records) if is_expert else {}
    x = tenv.unwrapped.state
    arrived = bool(success or (failure is None and core.at_goal(x["q"], x["v"], x["goal"], [x["mode"]])[0]))
    episode = EpisodeStats(seed, True, res.status, success, failure, err, rms, effort, len(U),
                           tuple(float(g) for g in goal), *plan_cost, **extra, arrived=arrived)
    trace = {"seed": seed, "t": np.arange(len(Q)) * dt, "Q": Q, "P": P, "R": R, "U": U,
             "ref_q": plan.q, "goal": np.asarray(info["goal"]), "success": success}
    return episode, trace


def _run_episode(tenv, ctrl, is_expert: bool, obs, q0, v0, noise: float, rng, noisy_steps: int | None = None):
    """One tracking episode from its reset observation ``obs`` to its end:
    ``(Q, V, U, success, failure, last info)``, U in physical units. The
    expert acts on the state, the others on the observation; ``noise`` (std,
    normalized units) is added to every action, or to the first
    ``noisy_steps`` ones only."""
    robot = tenv.unwrapped.core.robot
    dt = tenv.unwrapped.core.dt
    Q, V, U = [q0.copy()], [v0.copy()], []
    while True:
        if is_expert:
            x = tenv.unwrapped.state
            u = ctrl.act(x["q"], x["v"], x["mode"], x["t"], dt)
            a = np.clip(u / robot.effort_limits, -1.0, 1.0)
        else:
            a = ctrl.act(obs)
        if noise > 0 and (noisy_steps is None or len(U) < noisy_steps):
            a = np.clip(np.asarray(a, float) + rng.normal(0.0, noise, np.shape(a)), -1.0, 1.0)
        a = np.asarray(a, np.float32)
        obs, _, term, trunc, info = tenv.step(a)
        x = tenv.unwrapped.state
        Q.append(x["q"])
        V.append(x["v"])
        U.append(np.clip(np.asarray(a, float), -1, 1) * robot.effort_limits)
        if term or trunc:
            return np.array(Q), np.array(V), np.array(U), bool(info["is_success"]), info.get("failure"), info


def _replan_stats(recs) -> dict[str, Any]:
    """The expert controller's re-plans of one episode, as EpisodeStats fields."""
    fails = [f"{r.status}; worst {r.worst}" if r.worst else r.status for r in recs if not r.success]
    return dict(replans=len(recs), replan_failures=sum(1 for r in recs if not r.success),
                fallbacks=sum(1 for r in recs if not r.success),
                replan_ms=tuple(round(1e3 * r.seconds, 3) for r in recs),
                replan_iterations=tuple(int(r.iterations) for r in recs),
                failures=tuple(fails[:5]))


def _bar_step(bar, stats: list[EpisodeStats], is_expert: bool) -> None:
    bar.update(1)
    post = {"success": sum(e.success for e in stats)}
    if is_expert and stats[-1].replan_ms:
        post["replan_ms"] = f"{np.median(stats[-1].replan_ms):.0f}"
        post["fallbacks"] = sum(e.fallbacks for e in stats)
    if stats[-1].failures:
        post["last_failure"] = stats[-1].failures[-1][:60]
    bar.set_postfix(post)


def _plan_progress(bar, i: int):
    """A progress sink of the cold plan's IPOPT iterations: the bar's postfix
    shows iteration, objective and infeasibility (refreshed every 5 iterations)."""
    def sink(d):
        if d["iteration"] % 5 == 0:
            bar.set_postfix_str(f"episode {i}: plan it {d['iteration']} obj {d['objective']:.3g} "
                                f"inf {d['infeasibility']:.1e}", refresh=True)
    return sink


def _report(env_id, name, episodes, seed, stats, seconds, files, noise, noise_during="episode") -> EvalReport:
    planned = [e for e in stats if e.planned]
    fe = np.array([e.final_error for e in planned]) if planned else np.array([np.nan])
    it = np.array([e.plan_iterations for e in stats if e.plan_iterations >= 0], float)
    sec = np.array([e.plan_seconds for e in stats if np.isfinite(e.plan_seconds)], float)
    cold = {}
    if it.size:
        cold = {"iterations_median": float(np.median(it)), "iterations_max": float(np.max(it)),
                "seconds_median": float(np.median(sec)), "seconds_max": float(np.max(sec))}
    expert = {}
    if name == EXPERT:
        ms = np.array([m for e in planned for m in e.replan_ms], float)
        its = np.array([m for e in planned for m in e.replan_iterations], float)
        from collections import Counter

        top = Counter(f for e in stats for f in e.failures).most_common(5)
        expert = {"replans": int(sum(e.replans for e in planned)),
                  "replan_failures": int(sum(e.replan_failures for e in planned)),
                  "fallbacks": int(sum(e.fallbacks for e in planned)),
                  "iterations_median": float(np.median(its)) if its.size else float("nan"),
                  "iterations_p95": float(np.percentile(its, 95)) if its.size else float("nan"),
                  "ms_median": float(np.median(ms)) if ms.size else float("nan"),
                  "ms_p95": float(np.percentile(ms, 95)) if ms.size else float("nan"),
                  "ms_max": float(np.max(ms)) if ms.size else float("nan"),
                  "top_failures": [[f, n] for f, n in top]}
    return EvalReport(
        env_id=env_id, controller=name, episodes=int(episodes), seed=int(seed),
        success_rate=float(np.mean([e.success for e in planned])) if planned else 0.0,
        plan_failures=len(stats) - len(planned),
        final_error_mean=float(np.mean(fe)), final_error_median=float(np.median(fe)),
        tracking_rms_mean=float(np.mean([e.tracking_rms for e in planned])) if planned else float("nan"),
        effort_mean=float(np.mean([e.effort for e in planned])) if planned else float("nan"),
        seconds=float(seconds), per_episode=tuple(stats), files=files, noise=float(noise),
        cold_plan=cold, expert=expert,
        arrived_rate=float(np.mean([e.arrived for e in planned])) if planned else 0.0,
        noise_during=str(noise_during),
    )


def _evaluate_block(args) -> EvalReport:
    env_id, controller, episodes, seed, expert, env_kwargs, noise, mpc, noise_during = args
    import torch

    torch.set_num_threads(1)
    return evaluate(env_id, controller, episodes=episodes, seed=seed, expert=expert, env_kwargs=env_kwargs,
                    noise=noise, mpc=mpc, noise_during=noise_during)


def _evaluate_parallel(env_id, controller, episodes, seed, expert, env_kwargs, plot, gif, plot_episodes,
                       progress, workers, noise=0.0, mpc=MPCSettings(), noise_during="episode") -> EvalReport:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from .executors import die_with_parent
    from .policy import Policy

    if isinstance(controller, Policy):
        raise ValueError("evaluate with workers > 1 takes a policy file or a baseline name, not a Policy object")
    t0 = time.perf_counter()
    sizes = [episodes // workers + (1 if i < episodes % workers else 0) for i in range(workers)]
    starts = [seed + sum(sizes[:i]) for i in range(workers)]
    with ProcessPoolExecutor(workers - 1, mp_context=mp.get_context("spawn"),
                             initializer=die_with_parent) as ex:
        futs = [ex.submit(_evaluate_block, (env_id, controller, n, s, expert, env_kwargs, noise, mpc,
                                            noise_during))
                for n, s in zip(sizes[1:], starts[1:])]
        first = evaluate(env_id, controller, episodes=sizes[0], seed=starts[0], expert=expert,
                         env_kwargs=env_kwargs, plot=plot, gif=gif, plot_episodes=plot_episodes,
                         progress=progress, noise=noise, mpc=mpc, noise_during=noise_during)
        reps = [first] + [f.result() for f in futs]
    stats = [e for r in reps for e in r.per_episode]
    return _report(env_id, first.controller, episodes, seed, stats, time.perf_counter() - t0, first.files, noise,
                   noise_during)


def _plot(traces, path: Path, env_id: str, name: str, robot) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for k, tr in enumerate(traces):
        c = f"C{k}"
        t = tr["t"]
        axes[0].plot(t, tr["P"][:, 0], color=c, label=f"seed {tr['seed']}" + (" ok" if tr["success"] else " fail"))
        axes[0].plot(t, tr["R"][:, 0], color=c, ls="--", lw=1)
        axes[1].plot(t, np.linalg.norm(tr["P"] - tr["R"], axis=1), color=c)
        for j in range(tr["U"].shape[1]):
            axes[2].step(t[:-1], tr["U"][:, j], where="post", color=c, lw=1, alpha=0.8 if j == 0 else 0.4)
    axes[0].set_ylabel("base x (m); reference dashed")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("base position error (m)")
    axes[2].set_ylabel(f"controls ({', '.join(robot.actuators)})")
    axes[2].set_xlabel("t (s)")
    fig.suptitle(f"{env_id}: {name}")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path


def _gif(tr, path: Path, core, dt: float) -> Path:
    from trackleg_gym.render import save_gif

    path.parent.mkdir(parents=True, exist_ok=True)
    Q = tr["Q"]
    ghost = tr["ref_q"][np.minimum(np.arange(len(Q)), len(tr["ref_q"]) - 1)]
    step = max(1, int(round(len(Q) / 150)))  # at most ~150 frames
    goal = core.task.goal_marker(core, tr["goal"])
    return save_gif(core.robot, Q[::step], path, fps=min(1.0 / (dt * step), 30.0), ghost_qs=ghost[::step],
                    goal=goal, times=tr["t"][::step])


def write_json(report: EvalReport, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(report.as_dict(), indent=2, default=str))
    tmp.replace(path)
    return path
