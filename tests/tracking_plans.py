"""A held-out start, its expert plan and the tracking env it is followed in
(shared by the TVLQR tests)."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym

import trackleg_gym  # noqa: F401


def planned_tracking(env_id: str, seed: int, hold_steps: int = 20) -> SimpleNamespace:
    """The env's start for ``seed``, the expert's plan from it (asserted
    solved), the tracking env reset onto that plan, and the plan on the env's
    control grid (``PlanSamples``). Fields: env, tenv, core, start, result,
    reference, plan."""
    from training.baselines import PlanSamples
    from training.evaluate import DEFAULT_LOOKAHEAD, plan_observations, reference_from_result, tracking_env_kwargs
    from training.experts import Expert

    kw = tracking_env_kwargs(DEFAULT_LOOKAHEAD)
    kw["tracking"] = True
    env, tenv = gym.make(env_id), gym.make(env_id, **kw)
    core = tenv.unwrapped.core
    env.reset(seed=seed)
    st = env.unwrapped.state
    res, _ = Expert(env_id, robot=env.unwrapped.robot).plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.status
    ref = reference_from_result(res)
    plan = PlanSamples.from_observations(core.dt, plan_observations(core, res, ref, core.dt, hold_steps))
    tenv.reset(seed=seed, options={"reference": ref, "state": (st["q"], st["v"], st["mode"])})
    return SimpleNamespace(env=env, tenv=tenv, core=core, start=st, result=res, reference=ref, plan=plan)
