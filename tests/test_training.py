"""The learning layer (issue 6): demos, datasets, BC, DAgger, RL, baselines, policies.

Truth used here: the simulator (an independent integration of the same
model) must follow a converged plan; finite differences of the KKT forward
dynamics check the TVLQR linearization; a dataset written, interrupted and
resumed must hold each seed exactly once with the bytes of the first run;
a deterministic planner gives the same episode on Ray and locally.
Budgets are small (4 demo episodes, tiny networks, a few thousand RL steps).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import trackleg_gym  # noqa: F401
from training import demos, load_policy
from training.bc import BCConfig, train_bc, train_bc_on_demos
from training.dataset import episode_path, write_episode
from training.experts import ExpertSettings

ENV = "TrackLeg/TrackedEllipse-v0"
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "te"
    rep = demos.generate(ENV, 4, out, seed=0, workers=1, progress=False)
    assert rep.written == 4 and not rep.failed
    return demos.load_demos(out)


@pytest.fixture(scope="module")
def bc_policy(dataset):
    pol, hist = train_bc_on_demos(dataset, BCConfig(hidden=(32, 32), steps=1500, log_every=250, lr=3e-3))
    return pol, hist


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


# ------------------------------------------------------------------ demos
def test_dataset_loads_back_with_consistent_shapes(dataset):
    env = gym.make(ENV, **dataset.meta.env_kwargs)
    O, A = env.observation_space.shape[0], env.action_space.shape[0]
    assert (dataset.meta.obs_dim, dataset.meta.act_dim) == (O, A)
    assert dataset.seeds == [0, 1, 2, 3]
    for ep in dataset.episodes():
        T = ep.steps
        assert T > 20
        assert ep.observations.shape == (T + 1, O) and ep.observations.dtype == np.float32
        assert ep.actions.shape == (T, A) and np.all(np.abs(ep.actions) <= 1)
        assert ep.t.shape == (T + 1,) and np.allclose(np.diff(ep.t), dataset.meta.dt)
        assert ep.ref_q.shape == (T + 1, len(dataset.meta.coordinates))
        assert ep.plan_q.shape[0] == ep.plan_t.shape[0] == ep.plan_mode.shape[0]
        assert ep.success and ep.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        # each observation lies in the env's space
        assert all(env.observation_space.contains(o) for o in ep.observations[::10])
    X, Y = dataset.arrays()
    assert X.shape == (sum(e.steps for e in dataset.episodes()), O) and Y.shape[0] == X.shape[0]
    s = dataset.summary()
    assert s["episodes"] == 4 and s["successful"] == 4


def test_dataset_replays_in_the_env(dataset):
    """The simulator, stepped with the stored actions from the stored start,
    reproduces the stored observations (the plan is dynamically consistent)
    and reaches the goal at rest."""
    env = gym.make(ENV, **dataset.meta.env_kwargs)
    for ep in list(dataset.episodes())[:2]:
        obs, infos = demos.replay_episode(ep, env)
        n = min(40, len(obs))
        assert np.max(np.abs(obs[:n] - ep.observations[:n])) < 0.05
        assert infos[-1]["is_success"], infos[-1]
        # x of the robot against the plan over the whole replay (m)
        assert abs(obs[-1][0]) < 0.05  # goal_x entry: goal minus achieved


def test_failed_plans_are_recorded_not_dropped(tmp_path):
    cfg = demos.DemoConfig(ENV, expert=ExpertSettings(max_iter=1, warm_start=False))
    rep = demos.generate(ENV, 2, tmp_path, seed=10, config=cfg, progress=False)
    assert rep.written == 2 and len(rep.failed) == 2
    ds = demos.load_demos(tmp_path)
    assert ds.seeds == [10, 11]
    assert list(ds.episodes()) == []
    fails = ds.failures()
    assert [s for s, _ in fails] == [10, 11]
    assert all("Maximum_Iterations" in st for _, st in fails)
    ep = ds.episode(10)
    assert ep.attempts and ep.attempts[0]["status"] == ep.status and "violations" in ep.attempts[0]


def test_generate_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="executor"):
        demos.generate(ENV, 1, tmp_path, executor="dask")
    with pytest.raises(ValueError, match="episodes"):
        demos.generate(ENV, 0, tmp_path)
    with pytest.raises(ValueError, match="no planner expert"):
        demos.generate("CartPole-v1", 1, tmp_path)  # every TrackLeg id has an expert now


def test_a_directory_of_another_env_is_refused(dataset, tmp_path):
    with pytest.raises(ValueError, match="already holds"):
        demos.generate("TrackLeg/WheelRamp-v0", 1, dataset.root, progress=False)


def test_resume_after_interrupt_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "d"
    n = 30  # finer plans (201 nodes) so that the interrupt lands mid-run
    cmd = [sys.executable, "-m", "trackleg_cli", "demos", ENV, "--episodes", str(n), "--out", str(out),
           "--nodes", "201", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while time.time() - t0 < 120:
        done = list(out.glob("ep-*.npz")) if out.exists() else []
        if len(done) >= 2 or p.poll() is not None:
            break
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err.decode()[-2000:]
    first = {f.name: _sha(f) for f in out.glob("ep-*.npz")}
    assert 2 <= len(first) < n, f"interrupt came too late or too early: {sorted(first)}"
    for f in out.glob("ep-*.npz"):  # every file there is complete
        demos.load_demos(out).episode(int(f.stem.split("-")[1]))
    # a stale partial file from a killed writer must not count nor survive
    (out / "ep-00000029.npz.999.tmp").write_bytes(b"partial")
    cfg = demos.DemoConfig(ENV, expert=ExpertSettings(nodes=201))
    rep = demos.generate(ENV, n, out, seed=0, progress=False, config=cfg)
    assert rep.skipped == len(first) and rep.written == n - len(first)
    ds = demos.load_demos(out)
    assert ds.seeds == list(range(n))
    assert not list(out.glob("*.tmp"))
    for name, h in first.items():
        assert _sha(out / name) == h  # the episodes of the first run are untouched
    again = demos.generate(ENV, n, out, seed=0, progress=False, config=cfg)
    assert again.written == 0 and again.skipped == n


def test_ray_executor_makes_the_same_episodes(dataset, tmp_path):
    import ray  # the `ray` extra is part of `all`, which CI installs
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rep = demos.generate(ENV, 2, tmp_path, seed=0, workers=2, executor="ray", progress=False)
    finally:
        ray.shutdown()
    assert rep.written == 2
    ds = demos.load_demos(tmp_path)
    for s in (0, 1):
        a, b = ds.episode(s), dataset.episode(s)
        assert a.actions.shape == b.actions.shape
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)


def test_episode_writer_refuses_inconsistent_shapes(tmp_path):
    with pytest.raises(ValueError, match="rows"):
        write_episode(tmp_path, {"seed": 1, "status": "x", "success": True, "t": np.zeros(3),
                                 "observations": np.zeros((3, 2)), "actions": np.zeros((3, 1)),
                                 "ref_q": np.zeros((3, 4)), "ref_v": np.zeros((3, 4)), "ref_u": np.zeros((2, 1))})
    assert not episode_path(tmp_path, 1).exists()


# ------------------------------------------------------------------ learning
def test_bc_training_loss_falls_tenfold(bc_policy):
    _, hist = bc_policy
    assert hist.train_loss[-1] < hist.train_loss[0] / 10, hist.train_loss


def test_policy_save_load_gives_the_same_actions(bc_policy, dataset, tmp_path):
    pol, _ = bc_policy
    path = pol.save(tmp_path / "p.pt")
    back = load_policy(path)
    X, _ = dataset.arrays()
    np.testing.assert_array_equal(back.act(X), pol.act(X))
    a, state = back.predict(X[0], deterministic=True)
    assert a.shape == (1,) and state is None and np.all(np.abs(a) <= 1)
    assert back.env_id == ENV and back.env_kwargs == dict(dataset.meta.env_kwargs)
    # it acts in a gym.make env of its id
    ep = next(dataset.episodes())
    env = back.make_env(reference=ep.reference())
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(back.act(obs))
    with pytest.raises(ValueError, match="observation"):
        back.act(np.zeros(3))


def test_load_policy_rejects_other_files(tmp_path):
    p = tmp_path / "x.pt"
    torch.save({"format": "something-else"}, p)
    with pytest.raises(ValueError, match="not a trackleg-policy"):
        load_policy(p)
    (tmp_path / "y.pt").write_text("hello")
    with pytest.raises(ValueError):
        load_policy(tmp_path / "y.pt")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "none.pt")


def test_bc_rejects_bad_data():
    with pytest.raises(ValueError, match="expected"):
        train_bc(np.zeros((10, 3)), np.zeros((9, 1)))
    with pytest.raises(ValueError, match="NaN"):
        train_bc(np.full((10, 3), np.nan), np.zeros((10, 1)))


def test_one_dagger_iteration_runs(bc_policy, dataset):
    from training.dagger import DaggerConfig, train_dagger

    pol, _ = bc_policy
    cfg = DaggerConfig(iterations=1, rollouts=1, relabel_every=10, bc=BCConfig(hidden=(32, 32), steps=200),
                       retrain_steps=200, workers=1, final_steps=300)
    new, hist = train_dagger(dataset, cfg, policy=pol.clone())
    r, final = hist.rounds
    assert r["new_samples"] >= 5 and r["samples"] > len(dataset.arrays()[0])
    assert r["relabel_failures"] <= r["new_samples"] // 2
    assert final["round"] == "final" and final["samples"] == r["samples"]
    assert new.metadata["training"][-1]["algo"] == "dagger"
    assert [t["algo"] for t in new.metadata["training"]][-3:] == ["bc", "bc", "dagger"]
    # the final fit is a new network, with the normalization of the aggregate
    assert not np.allclose(new.obs_mean.numpy(), pol.obs_mean.numpy())


def test_dart_noise_rolls_out_the_expert(bc_policy, dataset):
    from training.dagger import collect_rollout

    ep = next(dataset.episodes())
    out = collect_rollout((ENV, dict(dataset.meta.env_kwargs), ExpertSettings(), None, ep, 3, 1.0, 0.02,
                           "dart", 10))
    assert out["labels"].shape[0] == out["obs"].shape[0] >= 5
    assert np.all(np.abs(out["labels"]) <= 1)


@pytest.mark.parametrize("init", ["bc", "residual"])
def test_ppo_runs_a_few_thousand_steps_on_the_batched_vecenv(bc_policy, dataset, init, tmp_path):
    from training.rl import RLConfig, make_tracking_vecenv, train_rl

    pol, _ = bc_policy
    pol.save(tmp_path / "bc.pt")
    # the env RL trains in is the batched SB3 adapter
    refs = [e.reference() for e in dataset.episodes()]
    venv = make_tracking_vecenv(ENV, 4, [{k: r[k] for k in ("t", "q", "v", "u")} for r in refs],
                                dataset.meta.env_kwargs)
    from trackleg_gym.envs.sb3 import SB3VecEnv

    assert isinstance(venv.venv, SB3VecEnv)
    venv.close()
    cfg = RLConfig(algo="ppo", init=init, timesteps=2048, num_envs=8, n_steps=64, batch_size=128)
    new, info = train_rl(ENV, dataset, cfg, bc_policy=tmp_path / "bc.pt")
    assert info["timesteps"] >= 2048 and info["episodes"] >= 1
    X, _ = dataset.arrays()
    a = new.act(X[:50])
    assert a.shape == (50, 1) and np.all(np.isfinite(a))
    if init == "residual":
        assert new.base is not None
    back = load_policy(new.save(tmp_path / "rl.pt"))
    np.testing.assert_array_equal(back.act(X[:50]), a)


def test_ppo_bc_init_starts_at_the_bc_policy(bc_policy, dataset):
    """The copied weights give the BC actions before any RL update."""
    from stable_baselines3 import PPO

    from training.rl import (
        FixedNormalize,
        _copy_bc_into_ppo,
        export_sb3_policy,
        make_tracking_vecenv,
    )

    pol, _ = bc_policy
    refs = [{k: e.reference()[k] for k in ("t", "q", "v", "u")} for e in dataset.episodes()]
    venv = FixedNormalize(make_tracking_vecenv(ENV, 2, refs, dataset.meta.env_kwargs),
                          pol.obs_mean.numpy(), pol.obs_std.numpy())
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8,
                policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[32, 32]), activation_fn=torch.nn.Tanh))
    _copy_bc_into_ppo(model, pol)
    X, _ = dataset.arrays()
    Xn = (X[:20] - pol.obs_mean.numpy()) / pol.obs_std.numpy()
    a, _ = model.predict(Xn, deterministic=True)
    np.testing.assert_allclose(a, pol.act(X[:20]), atol=1e-5)
    ex = export_sb3_policy(model, "ppo", pol.obs_mean.numpy(), pol.obs_std.numpy(), ENV, {}, "tanh")
    np.testing.assert_allclose(ex.act(X[:20]), pol.act(X[:20]), atol=1e-5)
    venv.close()


# ------------------------------------------------------------------ baselines
def test_tvlqr_linearization_matches_finite_differences():
    from trackleg_gym import robots
    from training.linearize import continuous_jacobians

    for name in ("tracked_ellipse", "wheel_ramp", "wheeled_bicycle"):
        r = robots.load(name)
        dyn = r.dynamics()
        q, _ = r.default_state()
        rng = np.random.default_rng(1)
        v = dyn.project(q, 0.3 * rng.normal(size=r.nq))[1]
        u = rng.normal(size=r.nu)
        Ac, Bc, _ = continuous_jacobians(dyn, q, v, u)
        n, h = r.nq, 1e-6
        for i in range(n):
            e = np.zeros(n)
            e[i] = h
            fd_q = (dyn.forward(q + e, v, u)[0] - dyn.forward(q - e, v, u)[0]) / (2 * h)
            fd_v = (dyn.forward(q, v + e, u)[0] - dyn.forward(q, v - e, u)[0]) / (2 * h)
            np.testing.assert_allclose(Ac[n:, i], fd_q, atol=1e-5)
            np.testing.assert_allclose(Ac[n:, n + i], fd_v, atol=1e-5)
        for j in range(r.nu):
            e = np.zeros(r.nu)
            e[j] = h
            fd_u = (dyn.forward(q, v, u + e)[0] - dyn.forward(q, v, u - e)[0]) / (2 * h)
            np.testing.assert_allclose(Bc[n:, j], fd_u, atol=1e-5)


def test_evaluate_baselines_and_policy_write_reports(bc_policy, tmp_path):
    from training.evaluate import evaluate, write_json

    for c in ("open-loop", "tvlqr"):
        rep = evaluate(ENV, c, episodes=2, seed=123, plot=tmp_path / f"{c}.png",
                       gif=tmp_path / f"{c}.gif" if c == "tvlqr" else None)
        assert rep.success_rate == 1.0 and rep.plan_failures == 0
        assert rep.final_error_mean < 0.05 and rep.tracking_rms_mean < 0.05
        assert Path(rep.files["plot"]).stat().st_size > 1000
    assert (tmp_path / "tvlqr.gif").read_bytes()[:3] == b"GIF"
    write_json(rep, tmp_path / "r.json")
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["success_rate"] == 1.0 and len(d["per_episode"]) == 2
    pol, _ = bc_policy
    rep = evaluate(ENV, pol, episodes=1, seed=123)
    assert rep.episodes == 1 and np.isfinite(rep.tracking_rms_mean)
    with pytest.raises(ValueError, match="trained on"):
        evaluate("TrackLeg/WheelRamp-v0", pol, episodes=1)
    with pytest.raises(ValueError, match="not a policy file"):
        evaluate(ENV, "nonsense", episodes=1)


def test_tracking_replan_from_a_point_of_the_plan_follows_the_plan(dataset):
    """Principle of optimality: the minimum-effort arc between two states of a
    minimum-effort plan is the plan's own arc, so a tracking re-plan started on
    the plan recovers the plan's controls (up to the different node spacing)."""
    from training.dagger import _plan_result_from_episode
    from training.experts import Expert, mean_controls

    ep = next(dataset.episodes())
    env = gym.make(ENV, **dataset.meta.env_kwargs)
    robot = env.unwrapped.robot
    ref = _plan_result_from_episode(ep, robot)
    ex = Expert(ENV, robot=robot)
    t = 1.0
    s = ref.interpolate(t)
    res = ex.track(s.q, s.v, ref.modes[0], t, ref)
    assert res.success, res.status
    H = float(res.t[-1])
    assert H == pytest.approx(3.0)  # the receding horizon, well before the plan's end
    ts = np.linspace(0.0, H, 7)
    mine = mean_controls(res, ts[:-1], 0.05)
    plan = mean_controls(ref, ts[:-1] + t, 0.05)
    lim = robot.effort_limits
    assert np.max(np.abs(mine - plan) / lim) < 0.02, (mine, plan)
    end = ref.interpolate(t + H)
    pinned = [robot.index(c) for c in ("theta", "s")]  # the independent velocities (beta, y follow)
    np.testing.assert_allclose(res.q[-1], end.q, atol=1e-5)  # y: interpolated vs on the constraint
    np.testing.assert_allclose(res.v[-1][pinned], end.v[pinned], atol=1e-9)
    # away from the plan, the tracking re-plan returns to it: its end is the same
    q1 = s.q.copy()
    q1[robot.index("theta")] += 0.01
    dyn = robot.dynamics(ref.modes[0])
    q1, v1 = dyn.project(q1, s.v)
    res1 = ex.track(q1, v1, ref.modes[0], t, ref)
    assert res1.success, res1.status
    np.testing.assert_allclose(res1.q[-1][pinned], end.q[pinned], atol=1e-6)
    np.testing.assert_allclose(res1.q[0], q1, atol=1e-9)


def test_ugv_goal_task_ends_with_both_front_wheels_on_the_upper_level():
    """The env's success is FW1 and FW2 on the upper level (seg2): the expert's
    task must end in that contact mode, from the env's start mode."""
    from training.experts import Expert

    env = gym.make("TrackLeg/ArticulatedUGV-v0")
    env.reset(seed=0)
    st = env.unwrapped.state
    ex = Expert("TrackLeg/ArticulatedUGV-v0", robot=env.unwrapped.robot)
    task = ex.task(st["goal"], st["q"], st["v"], st["mode"])
    modes = task.modes()
    assert modes[0] == str(env.unwrapped.robot.mode(st["mode"]))
    last = env.unwrapped.robot.mode(modes[-1])
    assert str(last) == "BW1@seg0,FW1@seg2,FW2@seg2", last
    assert len(modes) == 4 and task.horizon == pytest.approx(6.0)


def test_tvlqr_label_is_the_reference_control_on_the_reference(dataset):
    """On the reference (zero state error) the TVLQR label is the plan's own
    normalized control; off it, the label moves against the error along the
    gain (the feedback -K e, linear in e: +e and -e are symmetric about it)."""
    from training.baselines import TVLQR, PlanSamples
    from training.dagger import tvlqr_label

    ep = next(dataset.episodes())
    env = gym.make(ENV, **dataset.meta.env_kwargs)
    robot = env.unwrapped.robot
    mode = str(ep.plan_mode[0])
    env.reset(seed=0, options={"reference": ep.reference(), "state": (ep.ref_q[0], ep.ref_v[0], mode)})
    ctrl = TVLQR().bind(env, PlanSamples.from_episode(ep, env.unwrapped.dt))
    lim = robot.effort_limits
    np.testing.assert_allclose(tvlqr_label(ctrl), np.clip(ep.ref_u[0] / lim, -1, 1), atol=1e-6)
    # a small perturbation of the state, through the env's own state
    q, v = env.unwrapped.state["q"], env.unwrapped.state["v"]
    dq = np.zeros(robot.nq)
    dq[robot.index("theta")] = 1e-3
    dyn = robot.dynamics(mode)
    labels = []
    for sgn in (1.0, -1.0):
        q1, v1 = dyn.project(q + sgn * dq, v)
        env.reset(seed=0, options={"reference": ep.reference(), "state": (q1, v1, mode)})
        labels.append(tvlqr_label(ctrl))
        e = np.concatenate([env.unwrapped.state["q"] - ep.ref_q[0], env.unwrapped.state["v"] - ep.ref_v[0]])
        np.testing.assert_allclose(labels[-1], np.clip((ep.ref_u[0] - ctrl._K[0] @ e) / lim, -1, 1), atol=1e-6)
    assert np.abs(labels[0] - labels[1]).max() > 1e-6  # the feedback acts
    np.testing.assert_allclose(0.5 * (labels[0] + labels[1]), ep.ref_u[0] / lim, atol=1e-4)


def test_tvlqr_labelled_rollout_of_the_expert_reaches_the_goal(dataset):
    """The TVLQR label as the executed expert (DART mode, no noise) tracks the
    plan from the env's perturbed start to the goal (the TVLQR baseline's
    success on the tracked ellipse), and the labels are what it executed."""
    from training.dagger import DaggerConfig, collect_rollout

    ep = next(dataset.episodes())
    out = collect_rollout((ENV, dict(dataset.meta.env_kwargs), ExpertSettings(), None, ep, 7, 1.0, 0.0,
                           "dart", 1, "tvlqr"))
    assert out["success"]
    assert out["relabel_failures"] == 0
    assert out["labels"].shape == (out["steps"], 1) and np.all(np.abs(out["labels"]) <= 1)
    with pytest.raises(ValueError, match="relabel"):
        DaggerConfig(relabel="lqr")
    with pytest.raises(ValueError, match="track_nodes"):
        ExpertSettings(track_nodes=2)


def test_tracking_relabel_warm_started_from_the_previous_label_gives_the_same_label(dataset):
    """A tracking re-plan warm-started from the previous step's re-plan (IPOPT's
    primal-dual warm start) converges to the same optimum as one started from
    the reference window: the same label, in no more iterations."""
    from training.dagger import _plan_result_from_episode, expert_label
    from training.experts import Expert

    ep = next(dataset.episodes())
    env = gym.make(ENV, **dataset.meta.env_kwargs)
    robot = env.unwrapped.robot
    ref = _plan_result_from_episode(ep, robot)
    ex = Expert(ENV, robot=robot)
    obs, info = env.reset(seed=11, options={"reference": demos.reference_from_result(ref)})
    goal = np.asarray(info["goal"], float)
    prev = None
    for _ in range(4):
        cold, r0 = expert_label(ex, env, ref, goal, env.unwrapped.dt)
        warm, r1 = expert_label(ex, env, ref, goal, env.unwrapped.dt, previous=prev)
        assert cold is not None and warm is not None, (r0.status, r1.status)
        np.testing.assert_allclose(warm, cold, atol=1e-5)
        if prev is not None:
            assert r1.iterations <= r0.iterations
        prev = r1
        obs, *_ = env.step(cold)


def test_wheel_expert_plan_starts_at_the_env_start():
    """The planner eliminates the wheel contact coordinates (and ignores
    initial values given for them): the expert must pin the body's pose, so
    the plan starts where the env's reset put the robot (it was 11.7 m off
    when the pivoted QR pinned phi_wheel and arc_wheel instead of x)."""
    from training.experts import Expert, pinned_start

    env = gym.make("TrackLeg/WheelRamp-v0")
    env.reset(seed=3)
    st = env.unwrapped.state
    robot = env.unwrapped.robot
    initial, _, _ = pinned_start(robot, st["mode"], st["q"], st["v"])
    assert not any(c.startswith(("phi_", "arc_")) for c in initial), initial
    res, _ = Expert("TrackLeg/WheelRamp-v0", robot=robot).plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.status
    body = [robot.index(c) for c in ("x", "y", "theta")]
    np.testing.assert_allclose(res.q[0][body], st["q"][body], atol=1e-8)
    np.testing.assert_allclose(res.v[0], st["v"], atol=1e-8)


def test_dagger_fresh_rounds_with_tvlqr_labels(bc_policy, dataset):
    """``fresh_rounds``: each round fits a new network of the configured
    width (not the BC policy's) with its own normalization; TVLQR labels
    cost no re-plan and never fail."""
    from training.dagger import DaggerConfig, train_dagger

    pol, _ = bc_policy
    cfg = DaggerConfig(iterations=1, rollouts=1, relabel="tvlqr", relabel_every=1, fresh_rounds=True,
                       bc=BCConfig(hidden=(16, 16), steps=200), retrain_steps=200, final_steps=0, workers=1)
    new, hist = train_dagger(dataset, cfg, policy=pol.clone())
    (r,) = hist.rounds
    assert r["relabel_failures"] == 0 and r["new_samples"] == r["rollout_steps"] >= 10
    assert pol.config.hidden == (32, 32) and new.config.hidden == (16, 16)
    X, _ = dataset.arrays()
    assert np.all(np.isfinite(new.act(X[:20])))


def test_tracked_bicycle_tracking_window_shrinks_to_the_reference_end():
    """Straight legs hold the tracked bicycle's base up at zero effort, so a
    minimum-effort tracking window that recedes past the reference's end
    keeps putting the final lowering off. Its window shrinks to end on the
    reference's final state down to 0.5 s (``track_min_horizon``): 1 s before
    the end the re-plan spans exactly that second and ends at the plan's
    final pose (the goal), 0.2 s before it spans 0.5 s."""
    from trackleg_gym import robots
    from training.experts import GOAL_TASKS, Expert

    env_id = "TrackLeg/TrackedBicycle-v0"
    assert GOAL_TASKS[env_id].track_min_horizon == pytest.approx(0.5)
    robot = robots.load("tracked_bicycle")
    ex = Expert(env_id, robot=robot)
    q0, v0 = robot.default_state()
    base = robot.spec.base
    y0 = float(robot.link_poses(q0)[base][0][1])
    goal = np.array([3.0, y0 + 0.3])
    ref, _ = ex.plan(goal, q0, v0)
    assert ref.success, ref.status
    t_end = float(ref.t[-1])
    for back, H in ((1.0, 1.0), (0.2, 0.5)):
        s = ref.interpolate(t_end - back)
        res = ex.track(s.q, s.v, ref.modes[0], t_end - back, ref)
        assert res.success, res.status
        assert float(res.t[-1] - res.t[0]) == pytest.approx(H)
        (x, y), ang = robot.link_poses(res.q[-1])[base]
        np.testing.assert_allclose([x, y, ang], [goal[0], goal[1], 0.0], atol=2e-3)


def test_tracked_bicycle_plan_keeps_the_ellipses_off_their_tips():
    """From the default guess, the start and goal of env seed 100015 had a
    converged plan with both ellipses turned 90 deg (the base 2.15 m up on the
    ellipses' tips, a branch every later warm start inherited, on which TVLQR
    and every policy fell). The ellipse joints are bounded to 1.25 rad: the
    plan lifts the base on straight legs instead (0.70 m, against 1.12 m on the tips)."""
    from training.experts import Expert

    env_id = "TrackLeg/TrackedBicycle-v0"
    env = gym.make(env_id)
    robot = env.unwrapped.robot
    env.reset(seed=100015)
    st = env.unwrapped.state
    res, _ = Expert(env_id, robot=robot).plan(st["goal"], st["q"], st["v"], st["mode"])
    assert res.success, res.status
    joints = [robot.index(c) for c in ("rear_ellipse_joint", "front_ellipse_joint")]
    assert np.abs(res.q[:, joints]).max() <= 1.25 + 1e-6
    base = robot.spec.base
    y = [robot.link_poses(q)[base][0][1] for q in res.q]
    assert max(y) - y[0] < 0.75


def test_dagger_rounds_do_not_depend_on_which_rollout_finishes_first(bc_policy, dataset, monkeypatch):
    """A pool yields rollouts as they finish; the round aggregates them in
    the jobs' order, so two runs of one command fit the same network (in
    completion order the UGV's seed-0 pipeline validated its rounds at
    90/80/100 % in one run and 100/100/80 % in the next)."""
    from training import executors
    from training.dagger import DaggerConfig, in_job_order, train_dagger

    pol, _ = bc_policy
    cfg = DaggerConfig(iterations=1, rollouts=3, relabel="tvlqr", relabel_every=1, fresh_rounds=True,
                       bc=BCConfig(hidden=(16, 16), steps=100), retrain_steps=100, final_steps=0, workers=1)
    a, _ = train_dagger(dataset, cfg, policy=pol.clone())
    run = executors.WorkerPool.run
    monkeypatch.setattr(executors.WorkerPool, "run", lambda self, fn, items: reversed(list(run(self, fn, items))))
    b, _ = train_dagger(dataset, cfg, policy=pol.clone())
    X, _ = dataset.arrays()
    np.testing.assert_array_equal(a.act(X[:50]), b.act(X[:50]))
    jobs = [("a",), ("b",)]
    assert in_job_order(jobs, [(jobs[1], 2), (jobs[0], 1)]) == [1, 2]
    with pytest.raises(RuntimeError, match="1 results for 2 jobs"):
        in_job_order(jobs, [(jobs[0], 1)])
