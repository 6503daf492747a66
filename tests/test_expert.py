"""The expert as a receding-horizon controller (training.mpc), its warm start
(planners.warmstart), the implausible-posture guard (training.posture) and
the planner's iteration progress."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from training.experts import Expert
from training.mpc import ExpertController, MPCSettings
from training.posture import implausible_posture

ENV = "TrackLeg/RollingEllipse-v0"


def _start(env_id: str, seed: int):
    env = gym.make(env_id)
    env.reset(seed=seed)
    st = env.unwrapped.state
    return Expert(env_id, robot=env.unwrapped.robot), st


@pytest.fixture(scope="module")
def ellipse_plan():
    ex, st = _start(ENV, 10_000)
    res, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.summary()
    return ex, st, res


def test_shifted_warm_start_gives_the_reference_solvers_solution(ellipse_plan):
    """A re-plan warm-started from the previous one shifted by a period (primal
    and multipliers) converges to the solution IPOPT finds from the plan's
    remainder (the present warm start), to solver tolerance."""
    from planners.warmstart import shifted

    ex, st, ref = ellipse_plan
    dt = 0.05
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    ctrl.act(st["q"], st["v"], st["mode"], 0.0, dt)
    first = ctrl._last
    assert first is not None and first.success
    s = ref.interpolate(np.array([dt]))
    task, window = ctrl._task(s.q[0], s.v[0], st["mode"], dt)
    warm = shifted(first, task, dt)
    assert warm is not None and warm._raw["key"][0] == task.structure_key()
    fast = ex._solve(task, warm, max_iter=200)
    slow = ex._solve(task, window(), max_iter=500)
    assert fast.success and slow.success
    scale = ex.robot.effort_limits
    assert np.max(np.abs(fast.u - slow.u) / scale) < 1e-5
    assert np.max(np.abs(fast.q - slow.q)) < 1e-6
    assert abs(fast.objective - slow.objective) <= 1e-6 * max(1.0, abs(slow.objective))
    # the shifted point is a better start: fewer iterations than the primal-only one
    assert fast.iterations <= slow.iterations


def test_shifted_moves_columns_by_the_shift(ellipse_plan):
    """Shifting a one-phase solution by a node spacing moves every per-node
    block one node earlier (the last node held)."""
    from planners.nlp import _entry
    from planners.warmstart import shifted

    ex, st, ref = ellipse_plan
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    task, window = ctrl._task(st["q"], st["v"], st["mode"], 0.0)
    res = ex._solve(task, window())
    assert res.success
    h = float(task.horizon) / (task.phases[0].nodes - 1)
    nxt = dataclasses.replace(task, horizon=float(task.horizon))  # same structure and horizon
    w = shifted(res, nxt, h)
    tr = _entry(task, "trapezoid", "all", res._raw["key"][3])[0].tr
    q_old = tr.view(res._raw["x"], "q", 0)
    q_new = tr.view(w._raw["x"], "q", 0)
    assert np.allclose(q_new[:, :-1], q_old[:, 1:], atol=1e-12)
    assert np.allclose(q_new[:, -1], q_old[:, -1], atol=1e-12)
    with pytest.raises(ValueError, match="shift"):
        shifted(res, nxt, -1.0)


def test_expert_controller_reaches_the_goal_with_few_iterations():
    """``evaluate(..., "expert")``: the receding-horizon expert reaches the goal
    on a held-out seed, each re-plan warm-started (few iterations), and the
    report counts re-plans, failures and fallbacks."""
    from training.evaluate import evaluate

    rep = evaluate("TrackLeg/WheelRamp-v0", "expert", episodes=1, seed=10_000)
    assert rep.success_rate == 1.0 and rep.arrived_rate == 1.0
    e = rep.expert
    ep = rep.per_episode[0]
    assert e["replans"] == ep.steps == len(ep.replan_ms) > 10
    assert e["fallbacks"] == e["replan_failures"] == 0
    assert e["iterations_median"] <= 5
    assert rep.cold_plan["iterations_median"] >= 1
    noisy = evaluate("TrackLeg/WheelRamp-v0", "expert", episodes=1, seed=10_000, noise=0.05)
    assert noisy.noise == 0.05
    assert noisy.per_episode[0].effort != ep.effort  # the noise was executed
    assert "re-plans" in noisy.summary()


def test_arrived_counts_episodes_within_tolerance_that_did_not_come_to_rest():
    """``arrived_rate``: the task's goal condition at the end and no failure,
    at rest or not (success implies arrival); an unplanned episode is not
    counted. ``Core.at_goal`` is the goal condition without rest: the double
    pendulum's needs the rods upright besides the position."""
    from training.evaluate import EpisodeStats, _report

    def ep(seed, success, arrived, planned=True, failure=None):
        return EpisodeStats(seed, planned, "Solve_Succeeded", success, failure, 0.01, 0.0, 0.0, 10, (1.0,),
                            arrived=arrived)

    stats = [ep(0, True, True), ep(1, False, True), ep(2, False, False, failure="fall"),
             ep(3, False, False, planned=False)]
    rep = _report("TrackLeg/WheelRamp-v0", "policy", 4, 0, stats, 1.0, {}, 0.0)
    assert rep.success_rate == pytest.approx(1 / 3) and rep.arrived_rate == pytest.approx(2 / 3)
    assert "arrived (goal condition, at rest or not) 66.7%" in rep.summary()
    import gymnasium as gym

    env = gym.make("TrackLeg/TrackedDoublePendulum-v0")
    env.reset(seed=0)
    core, st = env.unwrapped.core, env.unwrapped.state
    q, v = st["q"], st["v"] + 1.0  # moving: not at rest, which at_goal does not ask
    goal = core.current(q, v).ach[0]
    assert core.at_goal(q, v, goal, [st["mode"]])[0]
    assert not core.at_goal(q, v, goal + 0.1, [st["mode"]])[0]  # tolerance 5 cm
    tilted = q.copy()
    tilted[env.unwrapped.robot.index("pivot1")] += 0.2  # a rod 11 deg off upright (5 accepted)
    assert not core.at_goal(tilted, v, core.current(tilted, v).ach[0], [st["mode"]])[0]


def test_the_rolling_ellipse_expert_arrives_at_its_robots_min_horizon():
    """The shortest goal re-plan horizon is the robot's (``ExpertEntry.mpc_min_horizon``):
    the rolling ellipse's 0.3 s reaches the goal on a training seed; a 1 s
    one (the double pendulum's, which its rods need to come to rest) makes
    the minimum-effort window's end recede and the ellipse ends short of it."""
    from training.evaluate import evaluate
    from training.experts import GOAL_TASKS

    assert GOAL_TASKS[ENV].mpc_min_horizon == 0.3
    assert GOAL_TASKS["TrackLeg/TrackedDoublePendulum-v0"].mpc_min_horizon == 1.0
    own = evaluate(ENV, "expert", episodes=1, seed=10_001)
    assert own.success_rate == 1.0 and own.final_error_mean < 0.01
    long = evaluate(ENV, "expert", episodes=1, seed=10_001, mpc=MPCSettings(min_horizon=1.0))
    assert long.success_rate == 0.0 and long.final_error_mean > 2 * own.final_error_mean
    with pytest.raises(ValueError, match="min_horizon"):
        MPCSettings(min_horizon=0.0)


def test_a_replan_keeps_only_what_is_left_of_its_first_phases_minimum_duration(monkeypatch):
    """A phase's minimum duration counts from the phase's start: a re-plan
    made 0.15 s into the wheeled bicycle's middle mode keeps 0.05 s of its
    0.2 s, one made later 1 ms (the receding-horizon expert re-imposed the
    whole 0.2 s at every step and held the rear wheel in the ramp's corner);
    the later phases keep theirs. The controller measures the time in the
    env's mode from the step the mode changed."""
    from training.mpc import ExpertController

    ex, st = _start("TrackLeg/WheeledBicycle-v0", 100_000)
    mode = "rear@seg0,front@seg1"
    q, v = st["q"], st["v"]
    goal = st["goal"]
    mins = lambda task: [round(p.min_duration, 6) for p in task.phases]  # noqa: E731
    assert mins(ex.task(goal, q, v, mode, horizon=4.0)) == [0.2, 0.2]
    assert mins(ex.task(goal, q, v, mode, horizon=4.0, in_mode=0.15)) == [0.05, 0.2]
    assert mins(ex.task(goal, q, v, mode, horizon=4.0, in_mode=3.0)) == [0.001, 0.2]
    seen = []

    def task(*a, **kw):
        seen.append((a[3], kw["in_mode"]))
        raise ValueError("stop here")

    monkeypatch.setattr(ex, "task", task)
    c = ExpertController(ex)
    ref = SimpleNamespace(success=True, t=np.array([0.0, 10.0]))
    c.start(ref, goal)
    for t, m in ((0.0, "a"), (0.1, "a"), (0.2, "b"), (0.35, "b")):
        c._note_mode(m, t)  # what act() does first
        with pytest.raises(ValueError, match="stop here"):
            c._task(q, v, m, t, t)
    assert seen == [("a", 0.0), ("a", pytest.approx(0.1)), ("b", 0.0), ("b", pytest.approx(0.15))]


def test_failed_replan_falls_back_and_is_counted(ellipse_plan):
    """A re-plan that fails (here: an iteration limit of 1 from a perturbed
    state, no retries) falls back to the last good plan's control at that
    time, is counted, and is not kept as the next warm start."""
    ex, st, ref = ellipse_plan
    ctrl = ExpertController(ex, MPCSettings(max_iter=1, retry=False))
    ctrl.start(ref, st["goal"])
    dt = 0.05
    ctrl.act(st["q"], st["v"], st["mode"], 0.0, dt)
    good = ctrl._last
    q = np.array(st["q"], float)
    v = np.array(st["v"], float) + 0.5
    fails = 0
    for k in range(1, 4):
        u = ctrl.act(q, v, st["mode"], k * dt, dt)
        r = ctrl.records[-1]
        if not r.success:
            fails += 1
            assert ctrl._last is good or ctrl._last.success
            assert r.status != "Solve_Succeeded" and r.worst
            assert np.all(np.isfinite(u))
    assert fails >= 1


def test_posture_guard_on_constructed_plans():
    """The guard fires on a constructed plan with the ellipses on their tips,
    one with the base on the ground and one with a joint at its bound the whole
    horizon; it passes the default posture."""
    from trackleg_gym import robots

    r = robots.load("tracked_bicycle")
    q0, _ = r.default_state()
    good = SimpleNamespace(q=np.repeat(q0[None], 11, 0))
    assert implausible_posture(r, good, {"rear_ellipse_joint": (-1.25, 1.25)}) == []
    tips = good.q.copy()
    # the ellipse joints turned so that each major axis is vertical
    for name, link in (("rear_ellipse_joint", "rear_ellipse"), ("front_ellipse_joint", "front_ellipse")):
        i = r.index(name)
        for j in range(len(tips)):
            ang = r.link_poses(tips[j])[link][1]
            tips[j, i] += math.pi / 2 - ang
    why = implausible_posture(r, SimpleNamespace(q=tips))
    assert any("rear on its tips" in w for w in why) and any("front on its tips" in w for w in why)
    low = good.q.copy()
    low[:, r.index("y")] = 0.0
    assert any("base on the ground" in w for w in implausible_posture(r, SimpleNamespace(q=low)))
    pinned = good.q.copy()
    pinned[:, r.index("rear_ellipse_joint")] = 1.25
    why = implausible_posture(r, SimpleNamespace(q=pinned), {"rear_ellipse_joint": (-1.25, 1.25)})
    assert why == ["rear_ellipse_joint against the task's upper bound 1.25 at 11 of 11 nodes",
                   "rear_ellipse_joint at its upper bound 1.25 at every node"]
    # a task bound (narrower than the robot's, there to exclude a branch)
    # touched at one node is enough; inside the band it is not
    touch = good.q.copy()
    touch[5, r.index("front_ellipse_joint")] = -1.25
    why = implausible_posture(r, SimpleNamespace(q=touch), {"front_ellipse_joint": (-1.25, 1.25)})
    assert why == ["front_ellipse_joint against the task's lower bound -1.25 at 1 of 11 nodes"]
    touch[5, r.index("front_ellipse_joint")] = -1.2
    assert implausible_posture(r, SimpleNamespace(q=touch), {"front_ellipse_joint": (-1.25, 1.25)}) == []
    with pytest.raises(ValueError, match="shape"):
        implausible_posture(r, SimpleNamespace(q=np.zeros((3, 2))))


def test_expert_plan_rejects_an_implausible_solution(monkeypatch, ellipse_plan):
    """Expert.plan: a solved plan in an implausible posture is re-planned from
    the default guess, reported as failed, and never stored as a warm start."""
    ex0, st, ref = ellipse_plan
    ex = Expert(ENV, robot=ex0.robot)
    ex._solved.append((np.asarray(st["goal"]), ref))  # a neighbour to warm-start from
    calls = []

    def bad_solve(task, warm, max_iter=None, progress=None, **kw):
        calls.append(warm)
        return dataclasses.replace(ref, success=True)

    import training.posture as posture

    monkeypatch.setattr(ex, "_solve", bad_solve)
    monkeypatch.setattr(posture, "implausible_posture", lambda robot, res, bounds=None: ["constructed"])
    res, attempts = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    assert not res.success and res.status.startswith("implausible posture")
    assert [a["warm_start"] for a in attempts] == ["neighbour", "default"]
    assert len(ex._solved) == 1  # nothing new stored
    assert calls[1] is None  # the second attempt was cold


def test_plan_progress_reports_ipopt_iterations(ellipse_plan):
    ex, st, _ = ellipse_plan
    seen = []
    fresh = Expert(ENV, robot=ex.robot)
    res, att = fresh.plan(st["goal"], st["q"], st["v"], st["mode"], progress=seen.append)
    assert res.success
    its = [d["iteration"] for d in seen]
    # one call per iterate (IPOPT may report the final point once more)
    assert its == list(range(len(its))) and res.iterations + 1 <= len(its) <= res.iterations + 2
    assert seen[-1]["infeasibility"] < 1e-6 < seen[0]["infeasibility"]
    assert all(math.isfinite(d["objective"]) for d in seen)


def test_bad_settings():
    with pytest.raises(ValueError, match="kind"):
        MPCSettings(kind="nope")
    with pytest.raises(ValueError, match="warm"):
        MPCSettings(warm="cold")
    with pytest.raises(ValueError, match="max_iter"):
        MPCSettings(max_iter=0)
    from training.evaluate import evaluate

    with pytest.raises(ValueError, match="noise"):
        evaluate(ENV, "expert", episodes=1, noise=-1.0)
    with pytest.raises(RuntimeError, match="start"):
        ExpertController(Expert(ENV)).act(np.zeros(3), np.zeros(3), None, 0.0, 0.05)


def test_plan_library_round_trip(tmp_path, ellipse_plan):
    """A plan kept in the library comes back as the nearest one, with its NLP
    point and multipliers for a task of the same structure (a primal-dual warm
    start that converges at once), and through a shipped file too."""
    from training.library import PlanLibrary

    ex, st, ref = ellipse_plan
    lib = PlanLibrary(ENV, ex.robot, shipped=None, cache=tmp_path / "learned")
    assert len(lib) == 0 and lib.nearest(st["goal"], st["q"], ref.modes) is None
    path = lib.add(st["goal"], st["q"], ref)
    assert path is not None and path.is_file()
    task = ex.task(st["goal"], st["q"], st["v"], st["mode"])
    again = PlanLibrary(ENV, ex.robot, shipped=None, cache=tmp_path / "learned")
    near = again.nearest(np.asarray(st["goal"]) + 0.1, st["q"], ref.modes, task)
    assert near is not None and np.allclose(near.q, ref.q)
    assert near._raw["key"] == ref._raw["key"]
    res = ex._solve(task, near)
    assert res.success and res.iterations <= 2
    shipped = again.save_shipped(tmp_path / "lib.npz")
    only = PlanLibrary(ENV, ex.robot, shipped=shipped, cache=None)
    assert len(only) == 1 and only.nearest(st["goal"], st["q"], ("other@mode",)) is None
    with pytest.raises(ValueError, match="solved"):
        lib.add(st["goal"], st["q"], dataclasses.replace(ref, success=False))


def test_noise_during_the_motion_stops_at_the_reference_end():
    """``noise_during="motion"``: the noise is added to the first ``noisy_steps``
    actions only (the reference's steps), every action after is the
    controller's own; with None every action is noisy. Bad values are refused
    by name."""
    from types import SimpleNamespace

    from training.evaluate import _run_episode, evaluate

    class Env:  # a stand-in: 12 steps, state and limits as the tracking env has them
        def __init__(self):
            self.k = 0
            core = SimpleNamespace(robot=SimpleNamespace(effort_limits=np.array([2.0, 4.0])), dt=0.05)
            self.unwrapped = SimpleNamespace(core=core, state={"q": np.zeros(2), "v": np.zeros(2)})

        def step(self, a):
            self.k += 1
            return None, 0.0, self.k >= 12, False, {"is_success": False}

    class Zero:
        def act(self, obs):
            return np.zeros(2)

    _, _, U, *_ = _run_episode(Env(), Zero(), False, None, np.zeros(2), np.zeros(2), 0.1,
                               np.random.default_rng(0), 5)
    assert U.shape == (12, 2)
    assert np.all(U[:5] != 0.0) and np.all(U[5:] == 0.0)
    _, _, U, *_ = _run_episode(Env(), Zero(), False, None, np.zeros(2), np.zeros(2), 0.1,
                               np.random.default_rng(0), None)
    assert np.all(U != 0.0)
    with pytest.raises(ValueError, match="noise_during='always'.*episode, motion"):
        evaluate(ENV, "expert", episodes=1, noise=0.02, noise_during="always")


def test_noise_during_the_motion_covers_the_reference_steps(monkeypatch):
    """In an evaluation, "motion" makes the reference's own steps noisy (its
    duration over dt), not the hold after it."""
    import training.evaluate as ev

    seen = []
    run = ev._run_episode

    def spy(*args):
        seen.append(args[-1])
        return run(*args)

    monkeypatch.setattr(ev, "_run_episode", spy)
    plans: dict = {}
    ev.evaluate("TrackLeg/WheelRamp-v0", "open-loop", episodes=1, seed=10_000, noise=0.05, noise_during="motion",
                plans=plans)
    res = plans[10_000]
    dt = 0.05
    assert seen == [int(round((res.t[-1] - res.t[0]) / dt))]
    ev.evaluate("TrackLeg/WheelRamp-v0", "open-loop", episodes=1, seed=10_000, noise=0.05, plans=plans)
    assert seen[-1] is None


def test_a_hold_window_with_a_speed_weight_damps_the_motion(ellipse_plan):
    """``Expert.window(speed_weight=w)``: the objective adds w times the
    squared rates (the hold of ``MPCSettings.hold_speed_weight``); from a
    state pushed off the reference the weighted window moves slower over its
    first half than the effort-only one, both ending on the reference."""
    from training.experts import EffortAndSpeed

    ex, st, ref = ellipse_plan
    t_end = float(ref.t[-1])
    s = ref.interpolate([t_end - 1.0])
    q, v = np.array(s.q[0]), np.array(s.v[0]) + 0.3 * np.sign(np.array(s.v[0]) + 1e-9)
    tasks = [ex.window(q, v, ref.modes[-1], t_end - 1.0, ref, 1.0, 21, multiphase=False, speed_weight=w)
             for w in (0.0, 3.0)]
    assert tasks[0][0].objective == "effort"
    assert isinstance(tasks[1][0].objective, EffortAndSpeed) and tasks[1][0].objective.speed_weight == 3.0
    res = [ex._solve(task, warm) for task, warm in tasks]
    assert all(r.success for r in res), [r.status for r in res]
    half = [np.mean(np.sum(np.asarray(r.v)[: len(r.t) // 2] ** 2, axis=1)) for r in res]
    assert half[1] < half[0]
    with pytest.raises(ValueError, match="hold_speed_weight"):
        MPCSettings(hold_speed_weight=-1.0)


def test_the_dual_mode_hold_acts_with_the_references_lqr(monkeypatch):
    """``hold_controller="lqr"``: from the hold on (``min_horizon`` before
    the arrival, in the last mode) the reference's TVLQR acts and nothing is
    re-planned; before it every step re-plans. The evaluation binds it; a
    controller started without a bind re-plans its hold."""
    import training.baselines as bl
    from training.evaluate import evaluate

    calls = []
    act_state = bl.TVLQR.act_state

    def spy(self, q, v, mode, k):
        calls.append(k)
        return act_state(self, q, v, mode, k)

    monkeypatch.setattr(bl.TVLQR, "act_state", spy)
    rep = evaluate(ENV, "expert", episodes=1, seed=10_000, mpc=MPCSettings(hold_controller="lqr"))
    ep = rep.per_episode[0]
    assert ep.success and calls and ep.replans + len(calls) == ep.steps
    assert calls == list(range(calls[0], calls[0] + len(calls)))  # the last steps, one each
    ctrl = ExpertController(Expert(ENV), MPCSettings(hold_controller="lqr"))
    ctrl.start(*_reference(ctrl.expert))
    assert ctrl._lqr is None  # no bind before start: the hold re-plans
    with pytest.raises(ValueError, match="hold_controller='pid'.*'replan', 'lqr'"):
        MPCSettings(hold_controller="pid")


def _reference(ex):
    _, st = _start(ENV, 10_000)
    res, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    return res, st["goal"]
