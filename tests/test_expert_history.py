"""An expert's plan depends on the goal, the start and the shipped plan
library, not on what the same expert planned before.

The tracked bicycle's step climb has two branches of similar cost. From the
default guess, validation seed 90000's plan takes the one whose base rises
about 2.05 m (objective 81.3); warm-started from a neighbour, the same goal
gives the 1.73 m branch (77.9). Before the library came first, a fresh
process and a process that had planned other seeds handed the learner
different references for the same seed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import trackleg_gym  # noqa: F401
from training.experts import Expert
from training.library import PlanLibrary

ENV = "TrackLeg/TrackedBicycle-v0"


def _plan(ex, env, seed):
    env.reset(seed=seed)
    st = env.unwrapped.state
    res, attempts = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.summary()
    return res, attempts


def test_a_plan_is_the_same_fresh_and_after_other_plans():
    env = gym.make(ENV)
    robot = env.unwrapped.robot
    assert len(PlanLibrary(ENV, robot, cache=None)) >= 8, "the tracked bicycle ships a plan library"

    fresh, attempts = _plan(Expert(ENV, robot=robot), env, 90_000)
    assert attempts[0]["warm_start"] == "library"

    seasoned = Expert(ENV, robot=robot)
    for s in (3, 90_004):
        _plan(seasoned, env, s)
    again, attempts = _plan(seasoned, env, 90_000)
    assert attempts[0]["warm_start"] == "library"

    assert again.objective == fresh.objective
    np.testing.assert_array_equal(again.q, fresh.q)
    np.testing.assert_array_equal(again.u, fresh.u)
    # the short branch (the neighbours' and the library's), not the cold plan's 2.05 m
    assert float(np.max(fresh.q[:, 1])) < 1.8
