"""The bound on any controller's success under action noise (training/noise_bound.py):
the run probability against enumeration of every outcome sequence, the Wilson
interval against its published value, and the one-step rest probability on a
real env (all at rest for tiny noise, fewer when the mean action is off the
holding control, as the bound's argument says)."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from training.experts import Expert, holding_control
from training.noise_bound import run_probability, step_rest_probability, wilson_upper


def _enumerated(n: int, m: int, p: float) -> float:
    total = 0.0
    for seq in itertools.product((0, 1), repeat=n):
        run = best = 0
        for s in seq:
            run = run + 1 if s else 0
            best = max(best, run)
        if best >= m:
            k = sum(seq)
            total += p**k * (1 - p) ** (n - k)
    return total


@pytest.mark.parametrize("n,m", [(1, 1), (5, 2), (8, 4), (10, 3), (12, 4)])
@pytest.mark.parametrize("p", [0.1, 0.39, 0.8])
def test_run_probability_equals_enumeration(n, m, p):
    assert run_probability(n, m, p) == pytest.approx(_enumerated(n, m, p), abs=1e-13)


def test_run_probability_edges_and_errors():
    assert run_probability(3, 4, 0.9) == 0.0  # shorter than the run
    assert run_probability(4, 4, 1.0) == 1.0
    assert run_probability(20, 4, 0.0) == 0.0
    assert run_probability(20, 1, 0.5) == pytest.approx(1 - 0.5**20)
    with pytest.raises(ValueError, match="p=1.5"):
        run_probability(3, 2, 1.5)
    with pytest.raises(ValueError, match="m=0"):
        run_probability(3, 0, 0.5)


def test_wilson_upper_published_values():
    # 0 of 10: the 95 % Wilson interval is [0, 0.2775]; 5 of 10: [0.2366, 0.7634]
    assert wilson_upper(0, 10) == pytest.approx(0.2775, abs=5e-5)
    assert wilson_upper(5, 10) == pytest.approx(0.7634, abs=5e-5)
    with pytest.raises(ValueError, match="n=0"):
        wilson_upper(0, 0)


@pytest.fixture(scope="module")
def ramp_rest():
    env_id = "TrackLeg/WheelRamp-v0"
    env = gym.make(env_id).unwrapped
    env.reset(seed=100_000)
    st = env.state
    robot = env.core.robot
    res, _ = Expert(env_id, robot=robot).plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.summary()
    q = np.asarray(res.q[-1], float)
    mode = robot.mode(res.modes[-1])
    return env, q, np.zeros(robot.nq), mode, holding_control(robot, mode, q)


def test_one_noisy_step_from_rest(ramp_rest):
    env, q, v, mode, u = ramp_rest
    rng = np.random.default_rng(0)
    k, n, clean = step_rest_probability(env, q, v, mode, u, 1e-6, 20, rng)
    assert clean and k == n == 20  # the holding control keeps it at rest; tiny noise changes nothing
    k_big, _, _ = step_rest_probability(env, q, v, mode, u, 0.5, 40, rng)
    assert k_big < 40  # large noise throws it out of rest
    # the argument of the bound: a mean action off the holding control is at rest less often
    # (the same noise draws for both)
    lim = env.core.robot.effort_limits
    k_c, _, _ = step_rest_probability(env, q, v, mode, u, 0.05, 200, np.random.default_rng(1))
    k_off, _, _ = step_rest_probability(env, q, v, mode, u + 0.1 * lim, 0.05, 200, np.random.default_rng(1))
    assert 0 < k_c < 200 and k_off < k_c
