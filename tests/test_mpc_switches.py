"""The receding-horizon expert (training.mpc) late at a mode switch: a wheel
wedged in the ramp's corner is re-planned in the next mode and the first
controls take it out of the wedge; the arrival is postponed at most
``max_extension``; the hold window from a lagging reference clock ends on
the reference's final state."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_gym.sim.switches import project_state
from training.experts import Expert
from training.mpc import ExpertController, MPCSettings


def _planned(env_id: str, seed: int):
    env = gym.make(env_id)
    env.reset(seed=seed)
    st = env.unwrapped.state
    ex = Expert(env_id, robot=env.unwrapped.robot)
    ref, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    assert ref.success, ref.summary()
    return env, ex, ref, st


@pytest.fixture(scope="module")
def ramp():
    return _planned("TrackLeg/WheelRamp-v0", 10_001)


def test_a_wedged_wheel_is_replanned_in_the_next_mode_and_leaves_the_wedge():
    """The wheeled bicycle's front wheel at rest in the ramp's corner, its
    reference's first switch passed, the simulator still in the first mode
    (the wedge, trackleg_gym.sim.wedge): the re-plan is the next mode's, and
    its controls take the simulator out of the wedge onto the ramp within
    5 control periods (4 on this seed), every re-plan converged. Planned in the wedge's mode (the previous code) the
    plan switched "now" at rest and its gentle first control left the wheel
    in the corner for 0.5-1.8 s (tuning seeds 90001, 90007)."""
    env, ex, ref, st = _planned("TrackLeg/WheeledBicycle-v0", 90_007)
    first, second = (str(m) for m in ref.modes[:2])
    assert (first, second) == ("rear@seg0,front@seg0", "rear@seg0,front@seg1")
    t_sw = float(ref.phase_times[0][1])
    # the reference's state at the switch (the wheel on both features),
    # at rest in the first mode
    s = ref.interpolate(np.array([t_sw + 1e-6]))
    q, v = project_state(ex.robot, s.q[0], np.zeros(ex.robot.nq), first)
    env.reset(seed=90_007, options={"state": (q, v, first)})
    x = env.unwrapped.state
    assert str(x["mode"]) == first
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    dt = env.unwrapped.core.dt
    t = t_sw + 0.2
    for k in range(5):  # planned in the wedge's mode: 7 periods, one re-plan failed
        u = ctrl.act(x["q"], x["v"], x["mode"], t + k * dt, dt)
        assert ctrl.records[-1].success, ctrl.records[-1]
        assert str(ctrl._last.modes[0]) == second
        env.step(np.clip(u / ex.robot.effort_limits, -1, 1).astype(np.float32))
        x = env.unwrapped.state
        if str(x["mode"]) == second:
            break
    assert str(x["mode"]) == second, f"still wedged after {k + 1} control periods"
    # a wheel short of the ramp is not wedged
    early = ref.interpolate(np.array([t_sw - 0.5])).q[0]
    assert str(ctrl._past_wedge(early, first)[0]) == first
    with pytest.raises(ValueError, match="wedge_gap"):
        MPCSettings(wedge_gap=-1.0)


def test_failed_replans_postpone_the_arrival_at_most_max_extension(ramp, monkeypatch):
    """Every re-plan failing (a solver made to fail): the controller falls
    back at each step and the arrival moves at most ``max_extension`` past
    the reference's end (it grew by 0.5-1 s per failed step, to 1-3 s past
    the episode's end on the wheeled bicycle)."""
    _, ex, ref, st = ramp
    T = float(ref.t[-1])
    failed = SimpleNamespace(success=False, iterations=3, status="Maximum_Iterations_Exceeded", violations=())
    monkeypatch.setattr(ex, "_solve", lambda *a, **kw: failed)
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    dt = 0.05
    for k in range(4):
        s = ref.interpolate(np.array([k * dt]))
        u = ctrl.act(s.q[0], s.v[0], st["mode"], k * dt, dt)
        assert np.all(np.isfinite(u)) and not ctrl.records[-1].success
    assert T < ctrl._t_end <= T + 0.5 + 1e-9, ctrl._t_end - T  # 0.5: the default max_extension
    assert MPCSettings().max_extension == 0.5
    none = ExpertController(ex, MPCSettings(max_extension=0.0))
    none.start(ref, st["goal"])
    none.act(st["q"], st["v"], st["mode"], 0.0, dt)
    assert none._t_end == T
    with pytest.raises(ValueError, match="max_extension"):
        MPCSettings(max_extension=-1.0)


def test_the_hold_from_a_lagging_clock_ends_on_the_references_final_state(ramp):
    """A robot that reached its last mode late tracks a reference clock
    behind the episode's: its hold window (the last ``min_horizon`` before the
    arrival) still ends on the reference's final state, not on the
    reference's state ``min_horizon`` after the lagging clock (which pulled
    an arrived robot back)."""
    _, ex, ref, st = ramp
    T = float(ref.t[-1])
    tau = T - 1.0  # the clock 1 s behind
    s = ref.interpolate(np.array([T]))
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    task, warm = ctrl._task(s.q[0], s.v[0], st["mode"], tau, T - 0.1)
    assert task.name.endswith("-track") and task.final
    for c, val in task.final.items():
        assert val == pytest.approx(ref.q[-1][ex.robot.index(c)], abs=1e-9)
    r = ex._solve(task, warm(), max_iter=100)
    assert r.success and np.allclose(r.v[-1], 0.0, atol=1e-6)


def test_the_first_replan_in_a_new_mode_starts_from_the_last_plans_next_phase():
    """The UGV's FW1 touches the step: the first re-plan in the new mode is
    warm-started from the last good plan's phase of that mode (the robot's
    own timing), not from the reference's window at the reference clock
    (which lags the robot where it reached the switch late: on held-out seed
    100003, 0.19 s behind, every re-plan from that window ended
    Infeasible_Problem_Detected and the robot fell). It converges."""
    env, ex, ref, st = _planned("TrackLeg/ArticulatedUGV-v0", 90_003)
    first, second = (str(m) for m in ref.modes[:2])
    t_sw = float(ref.phase_times[0][1])
    ctrl = ExpertController(ex, MPCSettings())
    ctrl.start(ref, st["goal"])
    dt = env.unwrapped.core.dt
    t0 = round((t_sw - 0.1) / dt) * dt
    s0 = ref.interpolate(np.array([t0]))
    ctrl.act(s0.q[0], s0.v[0], first, t0, dt)
    assert ctrl.records[-1].success, ctrl.records[-1]
    assert tuple(str(m) for m in ctrl._last.modes[:2]) == (first, second)
    # a step later than the last plan's switch, in the next mode
    t1 = float(ctrl._last.phase_times[0][1]) + t0 + dt
    s1 = ctrl._last.interpolate(np.array([t1 - t0]))
    q1, v1 = project_state(ex.robot, s1.q[0], s1.v[0], second)
    ctrl.act(q1, v1, second, t1, dt)
    rec = ctrl.records[-1]
    assert rec.warm == "previous next phase", rec
    assert rec.success, rec
    assert str(ctrl._last.modes[0]) == second
