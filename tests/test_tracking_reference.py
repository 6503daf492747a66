"""References as data (issue 15, item 4).

A planner result holds CasADi expressions (its robot), so an env that kept it
could not be pickled, sent to a subprocess or have its spec serialized. The
env converts it on the way in to plain arrays; these tests make an env with
``reference=solve(...)`` and show that it pickles (and goes on identically),
that its spec goes through JSON and rebuilds the same env, and that it runs
under SB3's ``SubprocVecEnv`` and Gymnasium's ``AsyncVectorEnv`` with the
observations of the env in this process.
"""

from __future__ import annotations

import json
import pickle
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_gym import robots
from trackleg_gym.envs.tracking import Reference, reference_data

ENV = "TrackLeg/TrackedEllipse-v0"


@pytest.fixture(scope="module")
def result():
    from planners import solve, tasks

    r = solve(tasks.get("tracked_ellipse"), nodes=41)
    assert r.success
    return r


def _roll(env, seed, n=15):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(n):
        obs, *_ = env.step(np.array([0.3 * np.sin(0.4 * k)], np.float32))
        out.append(obs)
    return np.array(out)


def test_an_env_made_from_a_result_pickles_and_goes_on_identically(result):
    env = gym.make(ENV, reference=result)
    _roll(env, 3, 5)
    twin = pickle.loads(pickle.dumps(env))
    a = np.array([0.2], np.float32)
    for _ in range(5):
        np.testing.assert_array_equal(env.step(a)[0], twin.step(a)[0])
    # the reference kept is plain data equal to the result's arrays
    ref = env.unwrapped.core.tables[0].reference
    assert isinstance(ref, Reference) and isinstance(ref.mode, str)
    np.testing.assert_array_equal(ref.q, np.asarray(result.q))
    kw = env.spec.kwargs["reference"]
    assert isinstance(kw, dict) and kw["q"] == np.asarray(result.q).tolist()


def test_the_spec_goes_through_json_and_rebuilds_the_same_env(result):
    env = gym.make(ENV, reference=result)
    text = env.spec.to_json()
    json.loads(text)
    spec = gym.envs.registration.EnvSpec.from_json(text)
    np.testing.assert_array_equal(_roll(gym.make(spec), 7), _roll(env, 7))


def test_subprocess_vector_envs_run_an_env_made_from_a_result(result):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = gym.make(ENV, reference=result)
    expect = _roll(gym.make(ENV, reference=result), 11, 4)
    venv = SubprocVecEnv([lambda: env, lambda: env])
    try:
        venv.seed(11)
        obs = [venv.reset()]
        for k in range(4):
            a = np.full((2, 1), 0.3 * np.sin(0.4 * k), np.float32)
            obs.append(venv.step(a)[0])
    finally:
        venv.close()
    np.testing.assert_allclose(np.array(obs)[:, 0], expect, rtol=0, atol=1e-6)

    avec = gym.make_vec(env.spec, num_envs=2, vectorization_mode="async")
    try:
        o, _ = avec.reset(seed=[11, 11])
        np.testing.assert_array_equal(o[0], expect[0])
        np.testing.assert_array_equal(o[1], expect[0])
        o, *_ = avec.step(np.zeros((2, 1), np.float32))
        assert np.isfinite(o).all()
    finally:
        avec.close()


def test_a_multiphase_result_keeps_the_new_phase_node_and_names_each_sample_mode():
    robot = robots.load("wheeled_bicycle")
    q0, v0 = robot.default_state()
    t = np.array([0.0, 0.5, 1.0, 1.0, 1.5, 2.0, 2.0, 2.5])
    phase = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    q = np.repeat(q0[None], t.size, 0) + 0.001 * np.arange(t.size)[:, None]
    fake = SimpleNamespace(t=t, q=q, v=np.repeat(v0[None], t.size, 0), u=np.zeros((t.size, robot.nu)),
                           phase=phase,
                           modes=("rear@seg0,front@seg0", "rear@seg0,front@seg1", "rear@seg1,front@seg1"))
    ref = Reference.coerce(fake, robot)
    np.testing.assert_array_equal(ref.t, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    np.testing.assert_array_equal(ref.q[2], q[3])  # the instant 1.0 keeps the second phase's node
    assert ref.modes == ("rear@seg0,front@seg0",) * 2 + ("rear@seg0,front@seg1",) * 2 + \
        ("rear@seg1,front@seg1",) * 2
    assert ref.mode == "rear@seg0,front@seg0"
    back = Reference.coerce(json.loads(json.dumps(reference_data(fake))), robot)
    for k in ("t", "q", "v", "u"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ref, k))
    assert back.modes == ref.modes
    bad = dict(reference_data(fake), modes=["rear@seg0,front@seg0"] * 3)
    with pytest.raises(ValueError, match="modes has 3 entries"):
        Reference.coerce(bad, robot)
