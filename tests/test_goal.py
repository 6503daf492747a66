"""Goal-conditioned observations (issue 15, item 3).

What is proved: ``gym.make(id, goal_conditioned=True)`` passes Gymnasium's
and SB3's env checkers on every id (SB3's checks that the step reward is
``compute_reward`` of the observation's goals and that the batched call
agrees); along a random rollout and a goal-reaching one (with the success
bonus) the step reward equals the flat env's; a relabelled goal (an achieved
goal of a later step, as HER draws it) gets from ``compute_reward`` exactly
the rewards the flat env gives when that goal is the episode's own; the env
pickles; SAC with ``HerReplayBuffer`` trains a few hundred steps.
"""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_gym.envs import ENV_IDS
from trackleg_gym.envs.controllers import GoalPD

TE = "TrackLeg/TrackedEllipse-v0"


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")  # a wrapper, by design
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_both_checkers_pass_and_the_reward_is_the_flat_envs(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from trackleg_gym.envs.goal import GoalConditioned

    env = gym.make(env_id, goal_conditioned=True)
    inner = env
    while not isinstance(inner, GoalConditioned):  # the checkers want the env below gym.make's wrappers
        inner = inner.env
    check_env(inner, skip_render_check=True)
    sb3_check_env(env, warn=False)
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    flat = gym.make(env_id)
    o, _ = env.reset(seed=4)
    of, _ = flat.reset(seed=4)
    goal_entries = [i for i, n in enumerate(flat.unwrapped.core.entries) if n.name.startswith("goal_")]
    assert o["observation"].size == of.size - len(goal_entries)
    np.testing.assert_array_equal(o["desired_goal"], flat.unwrapped.state["goal"])
    rng = np.random.default_rng(1)
    for _ in range(60):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        o, r, te, tr, info = env.step(a)
        of, rf, tef, trf, _ = flat.step(a)
        assert r == pytest.approx(rf, rel=1e-9, abs=1e-12)
        assert (te, tr) == (tef, trf)
        assert env.get_wrapper_attr("compute_reward")(o["achieved_goal"], o["desired_goal"], info) == r
        if te or tr:
            break
    assert pickle.loads(pickle.dumps(env)).observation_space == env.observation_space


def _goal_rollout(goal, seed=0, steps=200):
    """The GoalPD rollout of the goal-conditioned TrackedEllipse to ``goal``."""
    env = gym.make(TE, goal_conditioned=True)
    flat = gym.make(TE)
    ctrl = GoalPD(flat)
    o, _ = env.reset(seed=seed, options={"goal": goal})
    of, _ = flat.reset(seed=seed, options={"goal": goal})
    rows = []
    for _ in range(steps):
        a = ctrl(of)
        o, r, te, tr, info = env.step(a)
        of, rf, tef, trf, _ = flat.step(a)
        rows.append((a, o, r, rf, te, info))
        if te or tr:
            break
    return rows


def test_a_goal_reaching_rollout_is_paid_the_success_bonus_by_compute_reward():
    rows = _goal_rollout(np.array([0.6]))
    a, o, r, rf, te, info = rows[-1]
    assert te and info["is_success"], "GoalPD reaches the goal"
    assert r == pytest.approx(rf, rel=1e-9) and r > 0.9  # the bonus (1.0) is in it
    for _, _o, r, rf, _, _info in rows:
        assert r == pytest.approx(rf, rel=1e-9, abs=1e-12)


def test_relabelled_goals_get_the_rewards_of_the_flat_env_with_that_goal():
    rows = _goal_rollout(np.array([0.6]))
    env = gym.make(TE, goal_conditioned=True)
    cr = env.get_wrapper_attr("compute_reward")
    for k in (10, len(rows) - 30, len(rows) - 1):
        g = rows[k][1]["achieved_goal"].copy()  # HER's "future" goal
        flat = gym.make(TE)
        flat.reset(seed=0, options={"goal": g})
        A = np.stack([row[1]["achieved_goal"] for row in rows])
        infos = np.array([row[5] for row in rows], dtype=object)
        batch = cr(A, np.repeat(g[None], len(rows), 0), infos)
        assert batch.shape == (len(rows),)
        for j, row in enumerate(rows):
            _, rf, te, tr, info = flat.step(row[0])
            assert batch[j] == pytest.approx(rf, rel=1e-9, abs=1e-12), (k, j)
            if te or tr:
                assert info["is_success"] and batch[j] > 0.9
                break


def test_compute_reward_without_infos_says_how_to_get_them():
    env = gym.make(TE, goal_conditioned=True)
    o, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        env.get_wrapper_attr("compute_reward")(o["achieved_goal"][None], o["desired_goal"][None], [{}])


def test_goal_conditioned_tracking_is_refused():
    from planners import solve, tasks

    r = solve(tasks.get("tracked_ellipse"), nodes=21)
    with pytest.raises(ValueError, match="goal_conditioned=True is not accepted for a tracking env"):
        gym.make(TE, goal_conditioned=True, reference=r)


def test_sac_with_her_trains_a_few_hundred_steps():
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    venv = DummyVecEnv([lambda: gym.make(TE, goal_conditioned=True, max_episode_steps=40)])
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                          copy_info_dict=True),
                learning_starts=100, batch_size=32, policy_kwargs=dict(net_arch=[16, 16]), seed=0,
                device="cpu")
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300 and model.replay_buffer.size() > 0
    obs = venv.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (1, 1) and np.all(np.abs(act) <= 1)
