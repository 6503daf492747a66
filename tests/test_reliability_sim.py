"""Silent degradations of the simulator (issue 16, item 6 of "What to build"):
a bounded (LRU) cache of compiled mode steps, and an integration-error check
per step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_gym.sim import modestep
from trackleg_gym.sim.modestep import LRU


def test_lru_drops_the_least_recently_used():
    d = LRU(2)
    d["a"], d["b"] = 1, 2
    assert d.get("a") == 1  # a is now the most recent
    d["c"] = 3
    assert list(d) == ["a", "c"] and d.get("b") is None
    d["a"] = 4
    d["d"] = 5
    assert list(d) == ["a", "d"] and len(d) == 2


def test_mode_step_caches_stay_bounded_over_a_run(monkeypatch):
    """A UGV run that visits more contact modes than the bound: both caches
    (mode_step's per robot, the switches' per simulator) hold at most the
    bound, and the run goes on (a dropped mode step is made again)."""
    monkeypatch.setattr(modestep, "MODE_STEP_CACHE_SIZE", 3)
    env = gym.make("TrackLeg/ArticulatedUGV-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    seen = set()
    core = env.unwrapped.core
    for k in range(250):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs))
        seen.add(str(env.unwrapped._state.sim_states[0].mode))
        if term or trunc:
            env.reset(seed=k + 1)
    assert len(seen) > 3  # the run needed more modes than the bound
    assert len(modestep._STEP_CACHE[core.robot]) <= 3
    assert len(core.sim._sw._ms_cache) <= 3
