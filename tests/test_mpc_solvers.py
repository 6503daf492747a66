"""The expert's re-plan NLP under the planner's alternative solvers
(planners.nlp SOLVERS) and the receding-horizon expert's hold of the
reference's final state (training.mpc, MPCSettings.hold)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from training.experts import Expert
from training.mpc import ExpertController, MPCSettings

ENV = "TrackLeg/WheelRamp-v0"


def _first_replan_window(env_id: str, seed: int, dt: float):
    """A robot's first re-plan after one control period: its task, the
    previous re-plan shifted by that period (primal and multipliers, the
    controller's warm start), the expert, the reference and the env's state."""
    from planners.warmstart import shifted

    env = gym.make(env_id)
    env.reset(seed=seed)
    st = env.unwrapped.state
    ex = Expert(env_id, robot=env.unwrapped.robot)
    ref, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    assert ref.success, ref.summary()
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    ctrl.act(st["q"], st["v"], st["mode"], 0.0, dt)
    s = ref.interpolate(np.array([dt]))
    v = s.v[0] * 1.05  # off the reference: the re-plan has work to do
    task, _ = ctrl._task(s.q[0], v, st["mode"], dt)
    warm = shifted(ctrl._last, task, dt)
    assert warm is not None and warm._raw["key"][0] == task.structure_key()
    return ex, task, warm, ref, st


@pytest.fixture(scope="module")
def window():
    """A small robot's first re-plan window (:func:`_first_replan_window`)."""
    return _first_replan_window(ENV, 10_001, 0.05)


NOSCALE = {"mu_strategy": "monotone", "mumps_scaling": 0, "mumps_permuting_scaling": 0}


@pytest.mark.parametrize("solver", ["sqp-osqp", "sqp-qrqp", "ipopt-monotone", "ipopt-noscale"])
def test_fast_replans_give_ipopts_solution_on_a_replan_window(window, solver):
    """sqpmethod (exact Hessian, OSQP or qrqp) and IPOPT with the monotone
    barrier, with and without MUMPS's scaling (the controller's warm re-plans:
    ``MPCSettings.warm_mumps_scaling`` off) from the controller's warm start
    converge to the solution IPOPT with its default options (the reference)
    finds on the same window, to solver tolerance."""
    ex, task, warm, _, _ = window
    ref = ex._solve(task, warm, max_iter=100)
    kw = {"ipopt-monotone": {"ipopt_options": {"mu_strategy": "monotone"}},
          "ipopt-noscale": {"ipopt_options": NOSCALE}}.get(solver, {"solver": solver})
    alt = ex._solve(task, warm, max_iter=100, **kw)
    assert ref.success and alt.success, (ref.status, alt.status)
    assert np.max(np.abs(alt.q - ref.q)) < 1e-6
    assert np.max(np.abs(alt.u - ref.u) / ex.robot.effort_limits) < 1e-5
    assert abs(alt.objective - ref.objective) <= 1e-7 * max(1.0, abs(ref.objective))


def test_warm_replans_run_mumps_without_scaling_unless_asked(window, monkeypatch):
    """The controller's primal-dual warm re-plans pass the monotone barrier and
    MUMPS's scaling off to the solver; ``warm_mumps_scaling=True`` leaves the
    scaling to IPOPT's default. None is the robot's: off (WheelRamp), on for
    the UGV, whose warm re-plans failed without it."""
    from training.experts import GOAL_TASKS

    assert MPCSettings().warm_mumps_scaling is None
    assert not GOAL_TASKS[ENV].mpc_mumps_scaling
    assert GOAL_TASKS["TrackLeg/ArticulatedUGV-v0"].mpc_mumps_scaling
    ex, _, _, ref, st = window
    seen = _options_seen(ex, monkeypatch)
    for scaling in (None, False, True):
        seen.clear()
        ctrl = ExpertController(ex, MPCSettings(warm_mumps_scaling=scaling))
        warm = _warm_options(ctrl, ref, st, seen)
        for o in warm:
            assert o["mu_strategy"] == "monotone"
            assert ("mumps_scaling" in o) is (scaling is not True)
            if not scaling:
                assert o["mumps_scaling"] == 0 and o["mumps_permuting_scaling"] == 0


def test_warm_replans_take_the_robots_barrier_strategy_unless_asked(window, monkeypatch):
    """``MPCSettings.warm_mu_strategy`` None is the robot's
    (``ExpertEntry.mpc_warm_mu_strategy``): monotone on WheelRamp, adaptive
    on the UGV (2.6x faster on its windows); a setting given wins."""
    from training.experts import GOAL_TASKS

    assert MPCSettings().warm_mu_strategy is None
    assert GOAL_TASKS[ENV].mpc_warm_mu_strategy == "monotone"
    assert GOAL_TASKS["TrackLeg/ArticulatedUGV-v0"].mpc_warm_mu_strategy == "adaptive"
    ex, _, _, ref, st = window
    seen = _options_seen(ex, monkeypatch)
    for given, want in ((None, "monotone"), ("adaptive", "adaptive"), ("monotone", "monotone")):
        seen.clear()
        ctrl = ExpertController(ex, MPCSettings(warm_mu_strategy=given))
        warm = _warm_options(ctrl, ref, st, seen)
        assert all(o["mu_strategy"] == want for o in warm), (given, warm)


@pytest.fixture(scope="module")
def tdp_window():
    """The double pendulum's first re-plan window, the robot whose warm
    re-plans run at a looser tolerance (``ExpertEntry.mpc_warm_tol``)."""
    return _first_replan_window("TrackLeg/TrackedDoublePendulum-v0", 10_002, 0.02)


def test_a_looser_warm_tolerance_gives_the_reference_solution_to_that_tolerance(monkeypatch):
    """At the double pendulum's warm tolerance (1e-6 on IPOPT's tol and
    constr_viol_tol) its warm re-plans of one episode, re-solved from the same
    warm starts, meet every constraint to the planner's SUCCESS_TOL and land
    on the 1e-8 solutions within that tolerance's reach (the first control,
    what the controller acts on, and the whole trajectory); on some of them
    IPOPT stops an iteration earlier (else the tolerance would not be in use)."""
    from planners.nlp import SUCCESS_TOL
    from training.evaluate import evaluate
    from training.experts import GOAL_TASKS

    env_id = "TrackLeg/TrackedDoublePendulum-v0"
    tol = GOAL_TASKS[env_id].mpc_warm_tol
    assert tol == 1e-6
    windows = []
    solve = Expert._solve

    def spy(self, task, warm, max_iter=None, progress=None, **kw):
        if kw.get("tol") == tol and len(windows) < 200:
            windows.append((self, task, warm, max_iter, dict(kw.get("ipopt_options") or {})))
        return solve(self, task, warm, max_iter, progress, **kw)

    monkeypatch.setattr(Expert, "_solve", spy)
    rep = evaluate(env_id, "expert", episodes=1, seed=10_003, progress=False)
    monkeypatch.undo()
    assert rep.success_rate == 1.0 and len(windows) >= 20, (rep.summary(), len(windows))
    earlier = 0
    for ex, task, warm, max_iter, opts in windows[::max(1, len(windows) // 12)]:
        ref = solve(ex, task, warm, max_iter, ipopt_options=opts)
        fast = solve(ex, task, warm, max_iter, ipopt_options=opts, tol=tol)
        assert ref.success and fast.success, (ref.status, fast.status)
        assert fast.max_violation <= SUCCESS_TOL
        earlier += fast.iterations < ref.iterations
        lim = ex.robot.effort_limits
        # within the looser tolerance (seen: at most 4e-9 on the first control, 7e-9 m or rad)
        assert np.max(np.abs(fast.u[0] - ref.u[0]) / lim) < tol
        assert np.max(np.abs(fast.u - ref.u) / lim) < 10 * tol
        assert np.max(np.abs(fast.q - ref.q)) < tol
        assert abs(fast.objective - ref.objective) <= tol * max(1.0, abs(ref.objective))
    assert earlier >= 1


def test_warm_replans_take_the_robots_tolerance_unless_asked(window, tdp_window, monkeypatch):
    """``MPCSettings.warm_tol`` None is the robot's (``ExpertEntry.mpc_warm_tol``):
    1e-6 on the double pendulum's primal-dual warm re-plans, the expert's 1e-8
    on WheelRamp's (as IPOPT receives them); a setting given wins; a bad one is refused."""
    for win, given, want in ((tdp_window, None, 1e-6), (tdp_window, 1e-8, 1e-8), (window, None, None),
                             (window, 1e-7, 1e-7)):
        ex, _, _, ref, st = win
        want = ex.settings.tol if want is None else want
        seen = _ipopt_seen(monkeypatch)
        ctrl = ExpertController(ex, MPCSettings(warm_tol=given))
        warm = _warm_options(ctrl, ref, st, seen)
        for o in warm:
            assert o.get("ipopt.tol") == want and o.get("ipopt.constr_viol_tol") == want, (given, o)
        monkeypatch.undo()
    with pytest.raises(ValueError, match=r"warm_tol=0\.0 must be in \(0, 1e-3\]"):
        MPCSettings(warm_tol=0.0)
    from trackleg_gym.robots.registry import ExpertEntry

    with pytest.raises(ValueError, match=r"mpc_warm_tol=-1\.0 must be in"):
        ExpertEntry("_build_double_pendulum", "_x_distance", 3.0, 51, mpc_warm_tol=-1.0)


def test_bad_solver_names_raise(window):
    ex, task, warm, _, _ = window
    with pytest.raises(ValueError, match="solver 'fatrop' is not one of"):
        ex._solve(task, warm, solver="fatrop")
    with pytest.raises(ValueError, match="IPOPT's"):
        ex._solve(task, warm, solver="sqp-osqp", ipopt_options={"mu_strategy": "monotone"})


def test_the_last_replans_hold_the_references_final_state(window):
    """From ``min_horizon`` before the arrival, in the reference's last mode,
    the controller re-plans a window that ends on the reference's final
    state (its pinned coordinates and zero velocities), not the goal task
    (whose free end posture drifted); with ``hold=False`` it is the goal
    task to the end; before that time it is the goal task either way."""
    ex, _, _, ref, st = window
    T = float(ref.t[-1])
    late = T - 0.1
    s = ref.interpolate(np.array([late]))
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    task, warm = ctrl._task(s.q[0], s.v[0], st["mode"], late, late)
    assert task.name.endswith("-track") and task.phases[0].nodes == MPCSettings().hold_nodes
    assert task.final, "the hold pins the end"
    for c, val in task.final.items():
        assert val == pytest.approx(ref.q[-1][ex.robot.index(c)], abs=1e-9)
    end_v = [c for c in task.constraints if c.name.startswith("end on the reference")]
    assert end_v and np.allclose(end_v[0].lower, 0.0, atol=1e-9)
    assert warm() is not None
    r = ex._solve(task, warm(), max_iter=100)
    assert r.success and np.allclose(r.v[-1], 0.0, atol=1e-6)
    early, _ = ctrl._task(st["q"], st["v"], st["mode"], 0.0, 0.0)
    assert early.name.endswith("-goal")
    free = ExpertController(ex, MPCSettings(hold=False))
    free.start(ref, st["goal"])
    assert free._task(s.q[0], s.v[0], st["mode"], late, late)[0].name.endswith("-goal")
    with pytest.raises(ValueError, match="hold_nodes"):
        MPCSettings(hold_nodes=3)
    with pytest.raises(ValueError, match="warm_mu_strategy"):
        MPCSettings(warm_mu_strategy="probing")


def _options_seen(ex, monkeypatch) -> list:
    """The IPOPT options of each of ``ex``'s solves from here on (a spy on ``ex._solve``)."""
    seen: list = []
    solve = ex._solve

    def spy(task, warm, max_iter=None, ipopt_options=None, **kw):
        seen.append(dict(ipopt_options or {}))
        return solve(task, warm, max_iter=max_iter, ipopt_options=ipopt_options, **kw)

    monkeypatch.setattr(ex, "_solve", spy)
    return seen


def _ipopt_seen(monkeypatch) -> list:
    """The IPOPT options each solve from here on runs with, as ``planners.solve``
    builds them (a spy on ``planners.nlp._ipopt_options``)."""
    import planners.nlp as nlp

    seen: list = []
    make = nlp._ipopt_options

    def spy(*a, **k):
        seen.append(make(*a, **k))
        return seen[-1]

    monkeypatch.setattr(nlp, "_ipopt_options", spy)
    return seen


def _warm_options(ctrl, ref, st, seen) -> list:
    """Three control steps of ``ctrl`` on the reference's states: the IPOPT
    options of its primal-dual warm re-plans (at least one)."""
    ctrl.start(ref, st["goal"])
    for k in range(3):
        s = ref.interpolate(np.array([0.05 * k]))
        ctrl.act(s.q[0], s.v[0], st["mode"], 0.05 * k, 0.05)
    warm = [o for o, r in zip(seen, ctrl.records) if r.warm == "shift"]
    assert warm, [r.warm for r in ctrl.records]
    return warm
