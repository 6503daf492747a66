"""The whole learning pipeline on one environment, in one call.

``run(out)`` does, on local defaults: one plan (its PNG), demonstrations,
behaviour cloning, DAgger rounds with the planner as expert, a held-out
evaluation against the open-loop and TVLQR baselines, a trajectory plot and a
GIF, and writes ``summary.json``. ``trackleg pipeline ENV_ID --out DIR`` is
the same from the command line.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

__all__ = ["run"]


def run(out: str | Path, env_id: str = "TrackLeg/TrackedEllipse-v0", episodes: int = 100,
        workers: int = 2, bc_steps: int = 10000, dagger_iterations: int = 2, dagger_rollouts: int = 12,
        eval_episodes: int = 50, progress: bool = True, log=print) -> dict[str, Any]:
    """Plan, demos, BC, DAgger, evaluate, plot and GIF into ``out``.

    Returns the summary dict (also written to ``out/summary.json``).
    """

    from .bc import BCConfig, train_bc_on_demos
    from .dagger import DaggerConfig, train_dagger
    from .demos import generate, load_demos
    from .evaluate import HELD_OUT_SEED, evaluate, write_json
    from .experts import Expert

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"env_id": env_id, "steps": {}}
    t_all = time.perf_counter()

    def step(name, t0):
        dt = time.perf_counter() - t0
        summary["steps"][name] = round(dt, 1)
        log(f"[{name}] {dt:.1f} s")

    # 1. one plan, drawn
    t0 = time.perf_counter()
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    env = gym.make(env_id)
    env.reset(seed=0)
    st = env.unwrapped.state
    ex = Expert(env_id, robot=env.unwrapped.robot)
    res, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    log(res.summary())
    try:
        from trackleg_gym.render import plot_trajectory

        plot_trajectory(res.t, res.q, res.u, path=out / "plan.png", robot=res.robot,
                        title=f"{env_id}: plan for seed 0")
    except Exception as e:  # noqa: BLE001 - a plot is not worth failing the pipeline
        log(f"(plan plot skipped: {e})")
    summary["plan"] = {"status": res.status, "objective": res.objective, "solve_time": res.solve_time}
    step("plan", t0)

    # 2. demos
    t0 = time.perf_counter()
    rep = generate(env_id, episodes, out / "demos", seed=0, workers=workers, progress=progress)
    summary["demos"] = {"written": rep.written, "skipped": rep.skipped, "failed": len(rep.failed)}
    step("demos", t0)

    # 3. BC
    t0 = time.perf_counter()
    ds = load_demos(out / "demos")
    bc, hist = train_bc_on_demos(ds, BCConfig(steps=bc_steps), progress=progress)
    bc.save(out / "bc.pt")
    summary["bc"] = {"train_loss": [hist.train_loss[0], hist.train_loss[-1]], "val_loss": hist.val_loss[-1]}
    step("bc", t0)

    # 4. DAgger
    policy = bc
    if dagger_iterations > 0:
        t0 = time.perf_counter()
        # the settings measured on the tracked ellipse (goal re-plans at every
        # step, the learner from round 1, plain aggregation)
        cfg = DaggerConfig(iterations=dagger_iterations, rollouts=dagger_rollouts, workers=workers,
                           bc=BCConfig(steps=bc_steps), relabel="goal", relabel_every=1,
                           learner_first=True, onpolicy_weight=0.0, final_steps=0)
        policy, dh = train_dagger(ds, cfg, policy=bc.clone(), progress=progress)
        policy.save(out / "dagger.pt")
        summary["dagger"] = list(dh.rounds)
        step("dagger", t0)

    # 5. evaluate (held-out seeds), plot, GIF
    t0 = time.perf_counter()
    results = {}
    for name, ctrl in (("policy", policy), ("open-loop", "open-loop"), ("tvlqr", "tvlqr")):
        extra = dict(plot=out / "policy.png", gif=out / "policy.gif") if name == "policy" else {}
        r = evaluate(env_id, ctrl, episodes=eval_episodes, seed=HELD_OUT_SEED, progress=progress, **extra)
        write_json(r, out / f"eval_{name}.json")
        results[name] = {"success_rate": r.success_rate, "final_error_mean": r.final_error_mean,
                         "tracking_rms_mean": r.tracking_rms_mean, "effort_mean": r.effort_mean}
        log(r.summary())
    summary["evaluation"] = results
    step("evaluate", t0)
    summary["total_seconds"] = round(time.perf_counter() - t_all, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    log(f"pipeline done in {summary['total_seconds']} s: {out}")
    return summary
