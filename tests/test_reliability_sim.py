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
    """A UGV run that visits more contact modes than the bound: the one cache
    (mode_step's per robot, which the simulator's switches use) holds at most
    the bound, no more mode steps than that (and the last one used) stay alive,
    and the run goes on (a dropped mode step is made again)."""
    monkeypatch.setattr(modestep, "MODE_STEP_CACHE_SIZE", 3)
    # a fresh per-robot cache: an earlier test's run may have made this
    # robot's cache already, at the default bound
    import weakref

    monkeypatch.setattr(modestep, "_STEP_CACHE", weakref.WeakKeyDictionary())
    # and a robot of its own (envs share a cached robot per robot_kwargs): the
    # mode steps the real cache holds for the shared robot, made by earlier
    # tests, are alive by design and would be counted below (16 of them in a
    # full run)
    env = gym.make("TrackLeg/ArticulatedUGV-v0", robot_kwargs={"axle_limit": 9.5})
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
    import gc

    gc.collect()
    alive = [o for o in gc.get_objects() if type(o) is modestep.ModeStep and o.dyn.robot is core.robot]
    assert len(alive) <= 3 + 2  # (+ the last one used, which the simulator and its switches hold)


def _fast_ugv_state(coord: str, rate: float):
    from trackleg_gym import robots
    from trackleg_gym.sim import project_state

    r = robots.load("articulated_ugv")
    q0, v0 = r.default_state()
    v = v0.copy()
    v[r.index(coord)] = rate
    q, v = project_state(r, q0, v)
    return r, q, v


@pytest.mark.parametrize("coord", ["hip", "theta"])
def test_no_silent_energy_gain_at_1e3_rad_per_s(coord):
    """A consistent UGV state at 1e3 rad/s, zero input: the unchecked step
    gains energy (many orders of magnitude for these two) and reports
    nothing; the checked step either ends with at most the energy it started
    with (plastic impacts only remove energy) or names the integration error."""
    from trackleg_gym.sim import Simulator

    r, q, v = _fast_ugv_state(coord, 1e3)
    s = Simulator(r, dt=0.02)
    st = s.initial_state(q, v)
    e0 = r.dynamics(st.mode).energy(st.q, st.v)
    u = np.zeros(r.nu)
    raw, raw_info = s._step_once(st, u)
    e_raw = r.dynamics(raw.mode).energy(raw.q, raw.v)
    assert not (e_raw <= e0 * 1.4) or raw_info.failure  # the defect this check is for
    st1, info = s.step(st, u)
    e1 = r.dynamics(st1.mode).energy(st1.q, st1.v)
    assert np.isfinite(st1.q).all() and np.isfinite(st1.v).all()
    if info.failure is None:
        assert e1 <= e0 * (1 + 1e-3) + 1e-3
        assert st1.t == pytest.approx(st.t + s.dt)
    else:
        assert info.failure.startswith(("numerical failure",)), info.failure
        assert e1 <= e0 * (1 + 1e-3) + 1e-3


def test_the_batch_checks_every_row_like_the_single_step():
    from trackleg_gym.sim import Simulator

    r, q, v = _fast_ugv_state("hip", 1e3)
    s = Simulator(r, dt=0.02)
    st = s.initial_state(q, v)
    u = np.zeros(r.nu)
    st1, info = s.step(st, u)
    Q2, V2, modes2, binfo = s.step_batch(np.tile(st.q, (3, 1)), np.tile(st.v, (3, 1)), np.zeros((3, r.nu)),
                                         st.mode)
    for i in range(3):
        assert binfo.failure[i] == info.failure
        assert str(modes2[i]) == str(st1.mode)
        np.testing.assert_allclose(Q2[i], st1.q, rtol=0, atol=1e-9)
        np.testing.assert_allclose(V2[i], st1.v, rtol=0, atol=1e-7 * (1 + np.abs(st1.v).max()))


def test_a_step_that_cannot_be_refined_enough_is_a_named_failure(monkeypatch):
    """With no halvings allowed and a tolerance no step can meet, the step
    ends at its start state with the integration-error failure."""
    from trackleg_gym.sim import Simulator, energy

    r, q, v = _fast_ugv_state("hip", 1e3)
    s = Simulator(r, dt=0.02)
    st = s.initial_state(q, v)
    s.step(st, np.zeros(r.nu))  # builds the check
    s._energy_check.max_halvings = 1
    s._energy_check.rtol = -1.0  # every gain, even a loss, is "too much"
    st1, info = s.step(st, np.zeros(r.nu))
    assert info.failure.startswith(energy.INTEGRATION_ERROR)
    assert "pieces" in info.failure and "J beyond the input's work" in info.failure
    np.testing.assert_array_equal(st1.q, st.q)
