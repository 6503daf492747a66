"""The whole learning pipeline on one environment, in one call.

``run(out, env_id)`` does, with the env's defaults (:data:`PIPELINES`): one
plan (its PNG), demonstrations, behaviour cloning, DAgger rounds with the
planner's plan plus its feedback as the expert, a held-out evaluation of the
learned policy against the open-loop and TVLQR baselines on the same plans, a
learning-curve plot, a trajectory plot and a GIF, and ``summary.json``.
``trackleg pipeline ENV_ID --out DIR`` is the same from the command line.

Seeds (disjoint ranges, so the evaluation is held out):

* demos: ``10_000 * seed ...``; DAgger rollouts: ``50_000 + 10_000 * seed ...``;
* learning-curve validation: ``90_000 ...`` (the same for every training seed);
* the final evaluation: :data:`training.evaluate.HELD_OUT_SEED` (100 000) on.

The training seed also seeds the networks' initialization and shuffling, so
three runs with ``--seed 0/1/2`` are three independent trainings evaluated on
the same held-out episodes.

The policy evaluated held out is the one of BC, the DAgger rounds and the
final fit that did best on the validation episodes (``select_best``), saved
as ``policy.pt`` (``bc.pt`` and ``dagger.pt`` are the BC and the final fit).

The learned policy acts from the tracking observation alone (the robot's state,
the reference ahead and the time left): no planner or feedback law runs at
run time, only the network.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .experts import GOAL_TASKS

__all__ = ["PipelineConfig", "PIPELINES", "run", "config_for"]

VALIDATION_SEED = 90_000


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of one pipeline run.

    Attributes:
        demos: planner demonstrations (episodes).
        bc_steps: gradient steps of behaviour cloning (and of each DAgger round's fit).
        hidden: hidden widths of the policy MLP.
        dagger_iterations: DAgger rounds.
        dagger_rollouts: learner rollouts per round.
        relabel: the expert's label ("tvlqr": the plan's control plus TVLQR
            feedback on the true state, no re-plan; "track"/"goal": planner
            re-plans, see :class:`training.dagger.DaggerConfig`).
        relabel_every: relabel every k-th visited state.
        noise: std of the action noise of the rollouts (normalized units).
        final_steps: gradient steps of the final fit on the whole aggregate.
        fresh_rounds: fit a new network each round.
        learner_first: the learner acts from round 1 (else round 1 rolls out the
            expert, then the expert acts with probability ``0.5 ** (i - 1)``).
        eval_episodes: held-out episodes of the final evaluation.
        val_episodes: validation episodes after each round (learning curves; 0 = none).
        select_best: the policy evaluated held out (and saved as ``policy.pt``)
            is the one of BC, the DAgger rounds and the final fit with the best
            validation (success rate, then tracking RMS; the later on a tie),
            instead of the final fit. The final fit is one draw of a network
            fit: on the UGV (training seed 1) round 3 validated at 100 %
            (RMS 4.4 mm) and the final fit after it at 60 % (69 mm), 61 % held
            out. Needs ``val_episodes`` > 0 (else the final policy).
        baselines: controllers evaluated beside the policy on the same plans.
    """

    demos: int = 100
    bc_steps: int = 10000
    hidden: tuple[int, ...] = (128, 128)
    dagger_iterations: int = 3
    dagger_rollouts: int = 12
    relabel: str = "tvlqr"
    relabel_every: int = 1
    noise: float = 0.02
    final_steps: int = 20000
    fresh_rounds: bool = False
    learner_first: bool = True
    eval_episodes: int = 100
    val_episodes: int = 10
    select_best: bool = True
    baselines: tuple[str, ...] = ("open-loop", "tvlqr")

    def __post_init__(self):
        for name in ("demos", "bc_steps", "dagger_rollouts", "relabel_every", "eval_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}={v!r}: need an integer >= 1")
        for name in ("dagger_iterations", "final_steps", "val_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name}={v!r}: need an integer >= 0")
        if not (self.noise >= 0 and self.noise < 1):
            raise ValueError(f"noise={self.noise!r}: accepted [0, 1)")
        known = ("open-loop", "tvlqr", "expert")
        bad = [b for b in self.baselines if b not in known]
        if bad:
            raise ValueError(f"baselines {bad}: accepted {', '.join(known)}")


# Every env, the same defaults: demonstrations recorded with TVLQR acting on
# the plan (training.demos.DemoConfig.actor), DAgger with TVLQR labels (no
# re-plan per label). With demos replayed open loop, DAgger reached 74 %
# (double pendulum) and 0 % (tracked bicycle): open loop drifts off those
# plans, and BC learned to ignore the reference. An env that needs its own
# settings gets its own entry here.
PIPELINES: dict[str, PipelineConfig] = {env_id: PipelineConfig() for env_id in GOAL_TASKS}
"""Per-env defaults of ``trackleg pipeline ENV_ID``."""

# The UGV: every DAgger round fits a new network (and normalization) to the
# aggregate. Its demos' actions are small (std 0.05-0.09, normalized) and the
# TVLQR labels of the rounds' falling rollouts wide (the aggregate's std
# 0.20-0.23, seed 2): fitted on in the demos' units, the rounds' policies got
# worse round on round (validation 80 -> 40 -> 10 %, seed 1), the later rounds
# labelled states of falling policies, and the final fit ended at 92, 90, 84 %
# on 50 validation episodes (seeds 90000-90049; training seeds 0, 1, 2); with
# fresh rounds 100, 98, 100 %.
PIPELINES["TrackLeg/ArticulatedUGV-v0"] = PipelineConfig(fresh_rounds=True)


def config_for(env_id: str, **overrides) -> PipelineConfig:
    """The env's default :class:`PipelineConfig`, with ``overrides`` (None values ignored).

    Raises:
        ValueError: an env id without defaults, or a bad override.
    """
    if env_id not in PIPELINES:
        raise ValueError(f"no pipeline defaults for {env_id!r}; available: {sorted(PIPELINES)}")
    fields = {f.name for f in dataclasses.fields(PipelineConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ValueError(f"unknown pipeline settings {sorted(bad)}; accepted: {sorted(fields)}")
    return dataclasses.replace(PIPELINES[env_id], **{k: v for k, v in overrides.items() if v is not None})


def _git_commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _brief(r) -> dict[str, Any]:
    return {"success_rate": r.success_rate, "episodes": r.episodes - r.plan_failures,
            "plan_failures": r.plan_failures, "final_error_mean": r.final_error_mean,
            "final_error_median": r.final_error_median, "tracking_rms_mean": r.tracking_rms_mean,
            "effort_mean": r.effort_mean, "seed": r.seed}


@contextlib.contextmanager
def _timed(summary: dict[str, Any], name: str, log):
    """Time the block into ``summary["steps"][name]`` (s) and log it (not on an error)."""
    t0 = time.perf_counter()
    yield
    dt = time.perf_counter() - t0
    summary["steps"][name] = round(dt, 1)
    log(f"[{name}] {dt:.1f} s")


class _Validation:
    """The learning curve: validation episodes (seeds from :data:`VALIDATION_SEED`)
    after BC and each DAgger round, on plans shared by every call, and the
    training wall time without them.

    Attributes:
        curve: one point per call.
        n_demo_samples: the demos' sample count (a point's ``labels`` are the samples beyond them).
    """

    def __init__(self, env_id: str, episodes: int, log):
        self.env_id, self.episodes, self.log = env_id, episodes, log
        self.plans: dict = {}
        self.curve: list[dict[str, Any]] = []
        self.n_demo_samples = 0
        self.best = None  # (policy clone, its curve point) of the best validation so far
        self._t_train = time.perf_counter()
        self._t_eval = 0.0

    def train_seconds(self) -> float:
        """Wall seconds since training began, validation left out."""
        return round(time.perf_counter() - self._t_train - self._t_eval, 1)

    def __call__(self, policy, record) -> None:
        from .evaluate import evaluate

        if not self.episodes:
            return
        t1 = time.perf_counter()
        r = evaluate(self.env_id, policy, episodes=self.episodes, seed=VALIDATION_SEED, plans=self.plans)
        self._t_eval += time.perf_counter() - t1
        point = {"round": record.get("round"), "labels": int(record.get("samples", 0)) - self.n_demo_samples,
                 "train_seconds": self.train_seconds(),
                 "val_success": r.success_rate, "val_tracking_rms": r.tracking_rms_mean,
                 "val_final_error": r.final_error_mean}
        record.update({k: point[k] for k in ("val_success", "val_tracking_rms")})
        self.curve.append(point)
        key = (r.success_rate, -r.tracking_rms_mean)
        if self.best is None or key >= (self.best[1]["val_success"], -self.best[1]["val_tracking_rms"]):
            self.best = (policy.clone(), point)
        self.log(f"  validation after round {point['round']}: success {100 * r.success_rate:.0f}% "
                 f"({self.episodes} episodes), tracking RMS {r.tracking_rms_mean:.4f} m")


def _plan_one(env_id: str, seed: int, out: Path, log) -> dict[str, Any]:
    """Step 1: one plan from the env's start for the demo seed, drawn to ``plan.png``."""
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    from .experts import Expert

    env = gym.make(env_id)
    env.reset(seed=10_000 * seed)
    st = env.unwrapped.state
    ex = Expert(env_id, robot=env.unwrapped.robot)
    res, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    log(res.summary())
    try:
        from trackleg_gym.render import plot_trajectory

        plot_trajectory(res.t, res.q, res.u, path=out / "plan.png", robot=res.robot,
                        title=f"{env_id}: plan for seed {10_000 * seed}")
    except ImportError as e:  # the render extra is optional
        log(f"(plan plot skipped: {e})")
    return {"status": res.status, "objective": res.objective, "solve_time": res.solve_time,
            "iterations": res.iterations}


def _behaviour_cloning(ds, out: Path, cfg: PipelineConfig, seed: int, progress: bool):
    """Step 3: BC on the demos, saved to ``bc.pt``: (policy, its BCConfig, summary entry)."""
    from .bc import BCConfig, train_bc_on_demos

    bc_cfg = BCConfig(steps=cfg.bc_steps, hidden=tuple(cfg.hidden), seed=seed)
    bc, hist = train_bc_on_demos(ds, bc_cfg, progress=progress)
    bc.save(out / "bc.pt")
    return bc, bc_cfg, {"train_loss": [hist.train_loss[0], hist.train_loss[-1]], "val_loss": hist.val_loss[-1]}


def _dagger(ds, bc, bc_cfg, cfg: PipelineConfig, seed: int, workers: int, progress: bool, validate,
            out: Path):
    """Step 4: DAgger rounds from the BC policy, saved to ``dagger.pt``: (policy, the rounds' records)."""
    from .dagger import DaggerConfig, train_dagger

    dcfg = DaggerConfig(iterations=cfg.dagger_iterations, rollouts=cfg.dagger_rollouts, workers=workers,
                        bc=bc_cfg, relabel=cfg.relabel, relabel_every=cfg.relabel_every,
                        noise=cfg.noise, learner_first=cfg.learner_first, final_steps=cfg.final_steps,
                        fresh_rounds=cfg.fresh_rounds, rollout_seed=50_000 + 10_000 * seed)
    policy, dh = train_dagger(ds, dcfg, policy=bc.clone(), progress=progress, callback=validate)
    policy.save(out / "dagger.pt")
    return policy, list(dh.rounds)


def _held_out(env_id: str, policy, cfg: PipelineConfig, out: Path, progress: bool, log) -> dict[str, Any]:
    """Step 5: the policy and the baselines on the same held-out plans
    (``eval_<name>.json``; the policy's plot and GIF): name -> brief report."""
    from .evaluate import HELD_OUT_SEED, evaluate, write_json

    plans: dict = {}
    results = {}
    for name, ctrl in (("policy", policy),) + tuple((b, b) for b in cfg.baselines):
        extra = dict(plot=out / "policy.png", gif=out / "policy.gif") if name == "policy" else {}
        r = evaluate(env_id, ctrl, episodes=cfg.eval_episodes, seed=HELD_OUT_SEED, progress=progress,
                     plans=plans, **extra)
        write_json(r, out / f"eval_{name}.json")
        results[name] = _brief(r)
        log(r.summary())
    return results


def run(out: str | Path, env_id: str = "TrackLeg/TrackedEllipse-v0", config: PipelineConfig | None = None,
        seed: int = 0, workers: int = 2, progress: bool = True, log=print,
        command: str | None = None) -> dict[str, Any]:
    """Plan, demos, BC, DAgger, evaluate, plot and GIF into ``out``.

    Args:
        out: output directory (created).
        env_id: TrackLeg id with pipeline defaults (:data:`PIPELINES`).
        config: settings (None = the env's defaults).
        seed: training seed (demo and rollout seed ranges, network seeds; see
            the module doc). The evaluation seeds do not depend on it.
        workers: processes for demos and rollouts.
        progress: tqdm bars.
        log: where progress lines go.
        command: the command line to record in the summary (default: ``sys.argv``).

    Returns:
        The summary dict (also written to ``out/summary.json``).
    """
    from .demos import generate, load_demos

    cfg = config if config is not None else config_for(env_id)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 4:
        raise ValueError(f"seed={seed!r}: accepted 0, 1, 2 or 3 (the seed ranges of the module doc)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "env_id": env_id, "seed": seed, "config": dataclasses.asdict(cfg), "steps": {},
        "command": command if command is not None else " ".join(["trackleg"] + sys.argv[1:]),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _git_commit(), "cpu_count": os.cpu_count(),
    }
    t_all = time.perf_counter()
    with _timed(summary, "plan", log):
        summary["plan"] = _plan_one(env_id, seed, out, log)
    with _timed(summary, "demos", log):
        rep = generate(env_id, cfg.demos, out / "demos", seed=10_000 * seed, workers=workers, progress=progress)
        summary["demos"] = {"written": rep.written, "skipped": rep.skipped, "failed": len(rep.failed)}
    validate = _Validation(env_id, cfg.val_episodes, log)
    with _timed(summary, "bc", log):
        ds = load_demos(out / "demos")
        X, _ = ds.arrays()
        validate.n_demo_samples = int(len(X))
        bc, bc_cfg, summary["bc"] = _behaviour_cloning(ds, out, cfg, seed, progress)
    validate(bc, {"round": 0, "samples": validate.n_demo_samples})
    policy = bc
    if cfg.dagger_iterations > 0:
        with _timed(summary, "dagger", log):
            policy, summary["dagger"] = _dagger(ds, bc, bc_cfg, cfg, seed, workers, progress, validate, out)
    if cfg.select_best and validate.best is not None:
        policy, point = validate.best
        summary["selected"] = {"round": point["round"], "val_success": point["val_success"],
                               "val_tracking_rms": point["val_tracking_rms"]}
        log(f"[select] the policy of round {point['round']} (validation success "
            f"{100 * point['val_success']:.0f}%, tracking RMS {point['val_tracking_rms']:.4f} m)")
    else:
        summary["selected"] = {"round": "last"}  # the final fit (or BC without DAgger rounds)
    policy.save(out / "policy.pt")
    summary["train_seconds"] = validate.train_seconds()
    summary["curve"] = validate.curve
    with _timed(summary, "evaluate", log):
        summary["evaluation"] = _held_out(env_id, policy, cfg, out, progress, log)
    if validate.curve:
        try:
            plot_learning_curves(summary, out / "learning_curves.png")
            summary["files"] = {"learning_curves": "learning_curves.png"}
        except ImportError as e:
            log(f"(learning curves skipped: {e})")
    summary["total_seconds"] = round(time.perf_counter() - t_all, 1)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, default=str))
    tmp.replace(out / "summary.json")
    log(f"pipeline done in {summary['total_seconds']} s: {out}")
    return summary


def plot_learning_curves(summary: dict, path: str | Path) -> Path:
    """Validation success and tracking error against DAgger round, labels and
    training wall time (one PNG, three panels), with the held-out baselines as
    horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = summary["curve"]
    xs = {"DAgger round": [c["round"] if c["round"] != "final" else len(curve) - 1 for c in curve],
          "expert labels": [c["labels"] for c in curve],
          "training wall time (s)": [c["train_seconds"] for c in curve]}
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    succ = [100 * c["val_success"] for c in curve]
    rms = [c["val_tracking_rms"] for c in curve]
    for ax, (label, x) in zip(axes, xs.items()):
        ax.plot(x, succ, "o-", color="tab:blue", label="policy success (validation)")
        ax.set_xlabel(label)
        ax.set_ylabel("success (%)", color="tab:blue")
        ax.set_ylim(-5, 105)
        ev = summary.get("evaluation", {})
        for name, style in (("open-loop", ":"), ("tvlqr", "--")):
            if name in ev:
                ax.axhline(100 * ev[name]["success_rate"], color="gray", ls=style, lw=1,
                           label=f"{name} (held-out)")
        ax2 = ax.twinx()
        ax2.plot(x, rms, "s-", color="tab:red", label="tracking RMS")
        ax2.set_ylabel("tracking RMS (m)", color="tab:red")
        ax2.set_yscale("log")
        if label == "DAgger round":
            ticks = [c["round"] for c in curve]
            ax.set_xticks(range(len(ticks)))
            ax.set_xticklabels([str(t) if t != 0 else "BC" for t in ticks])
            ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(f"{summary['env_id']} (training seed {summary['seed']}): learning curves")
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
