"""A Robot pickles as its spec and default pose (the receiver derives the
model again): the same dynamics on the other side, and what holds a robot
(a planner Result, an env made from it, a closure over it in AsyncVectorEnv)
crosses process boundaries."""

from __future__ import annotations

import pickle

import numpy as np


def test_robot_pickles_to_the_same_dynamics():
    from trackleg_gym import robots

    for name, kw in (("tracked_ellipse", {"drive_limit": 7.0}), ("wheeled_bicycle", {})):
        r = robots.load(name, **kw)
        r2 = pickle.loads(pickle.dumps(r))
        assert r2.coordinates == r.coordinates and r2.parameters == r.parameters
        np.testing.assert_array_equal(r2.effort_limits, r.effort_limits)
        q, v = r.default_state()
        u = np.ones(r.nu)
        for a, b in zip(r.dynamics().forward(q, v, u), r2.dynamics().forward(q, v, u)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_result_and_a_closure_over_it_cross_processes():
    import gymnasium as gym

    import trackleg_gym  # noqa: F401
    from planners import solve, tasks

    res = solve(tasks.get("tracked_ellipse"), nodes=21)
    assert res.success
    back = pickle.loads(pickle.dumps(res))
    np.testing.assert_array_equal(back.q, res.q)
    env_id = "TrackLeg/TrackedEllipse-v0"
    venv = gym.vector.AsyncVectorEnv([lambda: gym.make(env_id, reference=res)] * 2)
    try:
        obs, _ = venv.reset(seed=0)
        local = gym.make(env_id, reference=res)
        o1, _ = local.reset(seed=0)
        np.testing.assert_allclose(obs[0], o1, rtol=0, atol=1e-12)
    finally:
        venv.close()
