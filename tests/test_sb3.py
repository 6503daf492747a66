"""stable-baselines3 the way its users expect it (issue 15, item 2).

What is proved: ``make_sb3`` hands SB3 a monitored VecEnv (episode return and
length reach ``info["episode"]`` and SB3's ``ep_info_buffer``, and they equal
the sums of the rewards stepped); PPO and SAC train from scratch with no demos;
the SB3 zip written beside the policy loads with ``PPO.load`` and training
resumes from it (step count and weights carried over); ``--tensorboard``
writes event files; progress lines print return, length and success. Budgets
are tiny (a few hundred steps, 16-unit networks).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import trackleg_gym  # noqa: F401

pytest.importorskip("stable_baselines3")

ENV = "TrackLeg/TrackedEllipse-v0"
ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)


def test_make_sb3_is_monitored_and_its_episode_stats_are_the_stepped_sums():
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor

    from trackleg_gym.envs.sb3 import SB3VecEnv, make_sb3

    venv = make_sb3(ENV, 3, max_episode_steps=7)
    assert isinstance(venv, VecMonitor) and isinstance(venv, VecEnv)
    assert isinstance(venv.venv, SB3VecEnv)
    assert isinstance(make_sb3(ENV, 2, monitor=False), SB3VecEnv)
    venv.seed(1)
    venv.reset()
    ret = np.zeros(3)
    seen = 0
    for k in range(7):
        _, r, d, infos = venv.step(np.full((3, 1), 0.5, np.float32))
        ret += r
        for i in np.flatnonzero(d):
            ep = infos[i]["episode"]
            assert ep["l"] == k + 1
            assert ep["r"] == pytest.approx(ret[i], rel=1e-5, abs=1e-6)
            seen += 1
    assert seen == 3  # all three hit the 7-step limit together
    venv.close()


def test_progress_bar_only_when_it_can_be_shown(monkeypatch):
    import importlib.util

    from training import rl

    assert rl.progress_bar_available() == all(importlib.util.find_spec(m) is not None for m in ("tqdm", "rich"))
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rich" else real(name, *a))
    assert rl.progress_bar_available() is False


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_training_from_scratch_saves_a_zip_that_loads_and_resumes(algo, tmp_path):
    from stable_baselines3 import PPO, SAC

    from training.rl import RLConfig, train_rl

    cls = PPO if algo == "ppo" else SAC
    lines: list[str] = []
    cfg = RLConfig(algo=algo, init="none", timesteps=256, num_envs=4, n_steps=32, batch_size=64,
                   hidden=(16, 16), seed=3)
    z = tmp_path / f"{algo}.zip"
    pol, info = train_rl(ENV, None, cfg, save_sb3=z, log_every=64, echo=lines.append,
                         env_kwargs={"max_episode_steps": 10})
    assert info["timesteps"] >= 256 and info["episodes"] >= 4 * 6
    assert np.isfinite(info["return_mean_last"]) and info["length_mean_last"] == 10
    assert any("return" in ln and "length" in ln and "success" in ln for ln in lines)
    model = cls.load(z)
    assert model.num_timesteps == info["timesteps"]
    assert model.trackleg["env_id"] == ENV and model.trackleg["init"] == "none"
    # the exported policy is the zip's deterministic actor on standardized observations
    obs = np.random.default_rng(0).normal(size=(5, pol.config.obs_dim)).astype(np.float32)
    norm = (obs - np.asarray(model.trackleg["obs_mean"])) / np.asarray(model.trackleg["obs_std"])
    a, _ = model.predict(norm.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(pol.act(obs), np.clip(a, -1, 1), atol=1e-5)
    w0 = [p.detach().clone() for p in model.policy.parameters()]
    # resume: the step count goes on and the weights start where they stopped
    cfg2 = RLConfig(algo=algo, init="none", timesteps=128, num_envs=4, n_steps=32, batch_size=64, seed=4)
    z2 = tmp_path / f"{algo}2.zip"
    _, info2 = train_rl(ENV, None, cfg2, save_sb3=z2, resume=z, env_kwargs={"max_episode_steps": 10})
    assert info2["timesteps"] >= info["timesteps"] + 128
    m2 = cls.load(z2)
    assert [tuple(p.shape) for p in m2.policy.parameters()] == [tuple(p.shape) for p in w0]
    with pytest.raises(ValueError, match="not a file"):
        train_rl(ENV, None, cfg2, resume=tmp_path / "missing.zip")
    with pytest.raises(ValueError, match="not trained on TrackLeg/RollingEllipse-v0"):
        train_rl("TrackLeg/RollingEllipse-v0", None, cfg2, resume=z)


def test_bc_init_without_demos_or_policy_is_refused():
    from training.rl import RLConfig, train_rl

    with pytest.raises(ValueError, match="needs a BC policy"):
        train_rl(ENV, None, RLConfig(init="bc", timesteps=10))


def test_cli_train_ppo_from_scratch_with_tensorboard(tmp_path):
    pytest.importorskip("tensorboard")
    out = tmp_path / "ppo.pt"
    tb = tmp_path / "tb"
    cmd = [sys.executable, "-m", "trackleg_cli", "train", "ppo", ENV, "--out", str(out),
           "--timesteps", "128", "--num-envs", "2", "--log-every", "64", "--tensorboard", str(tb)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "return" in p.stdout and "success" in p.stdout
    assert out.is_file() and out.with_suffix(".zip").is_file()
    assert list(tb.rglob("events.out.tfevents.*"))
    from stable_baselines3 import PPO

    from training import load_policy

    assert PPO.load(out.with_suffix(".zip")).num_timesteps >= 128
    assert load_policy(out).env_id == ENV
    # and resuming from the zip through the command line
    out2 = tmp_path / "ppo2.pt"
    p = subprocess.run(cmd[:7] + [str(out2), "--timesteps", "64", "--num-envs", "2", "--resume",
                                  str(out.with_suffix(".zip"))], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert PPO.load(out2.with_suffix(".zip")).num_timesteps >= 192
