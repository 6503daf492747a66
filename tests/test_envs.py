"""Every registered TrackLeg environment against the Gymnasium and SB3 APIs.

Shown for each of the seven ids:

* registration: string entry points (native vector entry point too), a
  registered time limit, specs that pickle, idempotent re-registration;
* Gymnasium's ``check_env`` and stable-baselines3's ``check_env`` pass
  without warnings;
* same seed and actions give identical rollouts, and a pickled env continues
  exactly like the original;
* ``rgb_array`` frames are H x W x 3 uint8 pictures that change as the robot
  moves, ``human`` mode runs headless (frames kept), ``render_fps = 1/dt``;
* 1000 random-action steps (with resets) give finite observations inside the
  observation space, finite rewards whose ``reward_*`` terms add up, and every
  episode end carries its reason;
* the env's docstring is a Gymnasium-style manual whose observation table
  lists every observation entry (name, unit, bounds) in order.
"""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import trackleg_gym
from trackleg_gym.envs import ENV_IDS, TASKS, register_envs
from trackleg_gym.robots.registry import ROBOTS

SECTIONS = ("Action Space", "Observation Space", "Rewards", "Starting State", "Episode End",
            "Arguments", "Version History")


def _rollout(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs, [0.0, 0.0, 0.0]]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out += [obs, [r, term, trunc]]
        if term or trunc:
            out.append(env.reset()[0])
    return np.concatenate([np.ravel(x) for x in out])


def test_registration_is_idempotent_and_serializable():
    before = {i: gym.spec(i) for i in ENV_IDS}
    register_envs()
    register_envs()
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec is before[env_id]
        assert isinstance(spec.entry_point, str) and spec.entry_point.startswith("trackleg_gym.envs.")
        assert isinstance(spec.vector_entry_point, str)
        name = env_id.split("/")[1][:-3]
        entry = next(e for e in ROBOTS.values() if e.env is not None and e.env.name == name)
        # one number: the record's time limit is the registered one and the task's
        assert spec.max_episode_steps == entry.env.max_episode_steps == TASKS[name].max_episode_steps
        assert spec.kwargs == {"task": name}
        assert pickle.loads(pickle.dumps(spec)).id == env_id
        assert gym.spec(spec.to_json() and env_id).id == env_id
    assert len(ENV_IDS) == 7 and len(set(ENV_IDS)) == 7


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_checkers_determinism_pickling_render(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        env = gym.make(env_id)
        check_env(env.unwrapped)
        sb3_check_env(gym.make(env_id), warn=True)

    # the control period, as MuJoCo envs expose it
    u = env.unwrapped
    assert u.dt == pytest.approx(0.05) and u.metadata["render_fps"] == pytest.approx(1 / u.dt)
    assert gym.make(env_id, dt=0.02).unwrapped.metadata["render_fps"] == pytest.approx(50.0)

    # determinism: two envs, same seed and actions
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1.3, 1.3, (30,) + env.action_space.shape).astype(np.float32)
    a = _rollout(gym.make(env_id), actions, seed=3)
    b = _rollout(gym.make(env_id), actions, seed=3)
    np.testing.assert_array_equal(a, b)
    c = _rollout(gym.make(env_id), actions, seed=4)
    assert not np.array_equal(a[0], c[0]), "a different seed must draw a different start/goal"

    # pickling mid-episode: the copy continues identically
    e1 = gym.make(env_id)
    e1.reset(seed=11)
    for act in actions[:5]:
        _, _, term, trunc, _ = e1.step(act)
        if term or trunc:
            e1.reset()
    e2 = pickle.loads(pickle.dumps(e1))
    for act in actions[5:15]:
        o1, r1, t1, tr1, i1 = e1.step(act)
        o2, r2, t2, tr2, i2 = e2.step(act)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, tr1, i1["mode"]) == (r2, t2, tr2, i2["mode"])
        if t1 or tr1:
            np.testing.assert_array_equal(e1.reset()[0], e2.reset()[0])

    # rgb_array: a picture of the robot that changes as it moves
    er = gym.make(env_id, render_mode="rgb_array", width=320, height=180)
    er.reset(seed=0)
    f0 = er.render()
    assert f0.shape == (180, 320, 3) and f0.dtype == np.uint8
    assert len(np.unique(f0.reshape(-1, 3), axis=0)) > 10
    for act in actions[:8]:
        _, _, term, trunc, _ = er.step(act)
        if term or trunc:
            break
    assert np.any(er.render() != f0)
    # human: headless here, frames are kept instead of a window
    eh = gym.make(env_id, render_mode="human", width=160, height=90)
    eh.reset(seed=0)
    eh.step(actions[0])
    assert len(eh.unwrapped.frames) == 2 and eh.unwrapped.frames[-1].shape == (90, 160, 3)
    eh.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns before our ValueError
        with pytest.raises(ValueError, match="render_mode"):
            gym.make(env_id, render_mode="video")


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_thousand_random_steps(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    space = env.observation_space
    ends = 0
    for _ in range(1000):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and np.all(np.isfinite(obs)) and obs in space
        assert np.isfinite(r)
        terms = sum(v for k, v in info.items() if k.startswith("reward_"))
        assert r == pytest.approx(terms, abs=1e-12)
        assert isinstance(info["mode"], str) and isinstance(info["events"], list)
        assert set(info["contact_forces"]) <= set(env.unwrapped.robot.contacts)
        if term:
            # every termination says why: success, or the failure reason
            assert info["is_success"] or isinstance(info["failure"], str)
        if term or trunc:
            ends += 1
            obs, info = env.reset()
            assert obs in space
    assert ends >= 1 or env_id.endswith(("WheelRamp-v0", "RollingEllipse-v0", "TrackedEllipse-v0"))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_docstring_is_a_manual(env_id):
    from trackleg_gym.envs.manual import manual

    env = gym.make(env_id).unwrapped
    doc = env.__doc__
    assert doc == manual(env_id)
    for s in SECTIONS:
        assert f"## {s}" in doc, s
    for i, (act, lim) in enumerate(zip(env.robot.actuators, env.robot.effort_limits)):
        assert f"| {i} | {act} | {float(lim):g} N" in doc
    # the observation table is the core's entries, row by row
    for i, e in enumerate(env.core.entries):
        assert f"| {i} | {e.name} | {e.unit} | {e.low:g} .. {e.high:g} | {e.doc} |" in doc, e.name
    assert f"``max_episode_steps`` = {env.task.max_episode_steps}," in " ".join(doc.split())
    assert env.observation_space.shape == (len(env.core.obs_names),)
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert "## Observation Space" not in type(env).__doc__  # the class's own text is the generic one


def test_import_registers_without_building_anything():
    import subprocess
    import sys

    code = ("import sys, trackleg_gym, gymnasium as gym; "
            "assert 'TrackLeg/TrackedEllipse-v0' in gym.registry; "
            "print([m for m in ('trackleg_gym.envs.base', 'trackleg_gym.envs.tasks', "
            "'trackleg_gym.sim', 'stable_baselines3') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    assert trackleg_gym.envs.ENV_IDS == ENV_IDS
