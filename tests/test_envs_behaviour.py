"""What the TrackLeg environments do, beyond the API checks of test_envs.py.

Shown here:

* the compiled world kinematics the observations are built from agree with
  the symbolic model's link poses and centre of mass, and their velocities
  with finite differences of the poses;
* the native batched env gives exactly the trajectories of N scalar envs reset
  with seeds ``seed + i`` (falls, resets and contact events included), in both
  autoreset modes; the SB3 adapter passes them through with SB3's
  conventions and PPO trains on it;
* NaN or wrong-shaped actions raise ``ValueError``; out-of-range actions act as
  the clipped ones and are counted;
* reset options fix the goal or the start; bad options raise ``ValueError``;
  perturbed starts satisfy the contact constraints;
* the progress reward is the change of the distance to the goal, so it sums
  to the distance covered; a scripted goal controller reaches the goal of
  TrackedEllipse-v0 and WheelRamp-v0 (the tasks are solvable) and earns more
  than doing nothing or acting at random;
* falls, forbidden contacts and numerical failures end the episode with their
  reason; contact events reach ``info``;
* reference tracking: replaying a recorded rollout as the reference gives the
  full tracking reward and a zero tracking error in the observation, leaving
  it gives less; references come as objects, dicts, tuples or .npz files;
* ``trackleg render`` writes an animation.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import trackleg_gym  # noqa: F401  (registers the ids)
from trackleg_gym import robots
from trackleg_gym.envs.compiled import Kinematics
from trackleg_gym.envs.controllers import GoalPD
from trackleg_gym.envs.tracking import Reference
from trackleg_gym.envs.vector import TrackLegVectorEnv

TE = "TrackLeg/TrackedEllipse-v0"
WR = "TrackLeg/WheelRamp-v0"
TDP = "TrackLeg/TrackedDoublePendulum-v0"
TB = "TrackLeg/TrackedBicycle-v0"


# ----------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("name", robots.names())
def test_kinematics_agree_with_the_model(name):
    r = robots.load(name)
    kin = Kinematics(r)
    rng = np.random.default_rng(0)
    q0, _ = r.default_state()
    Q = q0 + rng.uniform(-0.5, 0.5, (4, r.nq))
    V = rng.uniform(-2, 2, (4, r.nq))
    k = kin(Q, V)
    eps = 1e-6
    for i in range(4):
        poses = r.link_poses(Q[i])
        plus, minus = r.link_poses(Q[i] + eps * V[i]), r.link_poses(Q[i] - eps * V[i])
        for j, ln in enumerate(kin.link_names):
            (p, th) = poses[ln]
            assert k.px[i, j] == pytest.approx(p[0], abs=1e-12)
            assert k.py[i, j] == pytest.approx(p[1], abs=1e-12)
            assert k.ang[i, j] == pytest.approx(th, abs=1e-12)
            assert k.sincos[i, 2 * j] == pytest.approx(np.sin(th), abs=1e-12)
            vel = (plus[ln][0] - minus[ln][0]) / (2 * eps)
            assert k.vx[i, j] == pytest.approx(vel[0], abs=1e-6)
            assert k.vy[i, j] == pytest.approx(vel[1], abs=1e-6)
            assert k.omega[i, j] == pytest.approx((plus[ln][1] - minus[ln][1]) / (2 * eps), abs=1e-6)
        np.testing.assert_allclose(k.com[i], r.com(Q[i]), atol=1e-12)
        cv = (r.com(Q[i] + eps * V[i]) - r.com(Q[i] - eps * V[i])) / (2 * eps)
        np.testing.assert_allclose(k.com_vel[i], cv, atol=1e-6)


@pytest.mark.parametrize("env_id", ["TrackLeg/ArticulatedUGV-v0", "TrackLeg/WheeledBicycle-v0", TB])
def test_compiled_terrain_and_rod_checks(env_id):
    from trackleg_gym.envs.compiled import TerrainHeight

    core = gym.make(env_id).unwrapped.core
    terr = core.robot.terrain
    h = TerrainHeight(terr)
    xs = np.linspace(-3, 12, 301)
    xs = xs[np.abs(xs - 2.0) > 1e-9]  # the step face itself is ambiguous
    np.testing.assert_allclose(h(xs), [terr.height(x) for x in xs], atol=1e-12)
    import casadi as ca

    x = ca.SX.sym("x")
    f = ca.Function("h", [x], [h.sym(x)])
    np.testing.assert_allclose([float(f(v)) for v in xs[::10]], h(xs[::10]), atol=1e-12)
    # the evaluator's "rod below the terrain" flags against the link poses
    rng = np.random.default_rng(1)
    q0, v0 = core.robot.default_state()
    for _ in range(20):
        q = q0 + rng.uniform(-1.0, 1.0, q0.size) * 0.8
        Y = core.evaluator(q[None], v0[None], np.zeros((1, core.ng)), -np.ones((1, core.nc)),
                           np.zeros((1, core.nc)), np.zeros((1, core.nu)))[0]
        poses = core.robot.link_poses(q)
        want = []
        for ln, pt in core.rod_points:
            (p, th) = poses[ln]
            c, s = np.cos(th), np.sin(th)
            w = p + np.array([c * pt[0] - s * pt[1], s * pt[0] + c * pt[1]])
            want.append(w[1] < terr.height(w[0]))
        np.testing.assert_array_equal(Y[core.evaluator.sl["below"]] > 0.5, want)


@pytest.mark.parametrize("name", ["tracked_double_pendulum", "wheeled_bicycle", "articulated_ugv"])
def test_start_projection_agrees_with_the_simulator(name):
    from trackleg_gym import sim
    from trackleg_gym.envs.compiled import Projector

    r = robots.load(name)
    q0, v0 = r.default_state()
    mode = r.default_mode()
    rng = np.random.default_rng(2)
    Q = q0 + 0.02 * rng.uniform(-1, 1, (5, r.nq))
    V = v0 + 0.02 * rng.uniform(-1, 1, (5, r.nq))
    Qp, Vp = Projector(r, mode)(Q, V)  # batched
    s = sim.Simulator(r, dt=0.05)
    for i in range(5):
        qs, vs = sim.project_state(r, Q[i], V[i], mode)
        np.testing.assert_allclose(Qp[i], qs, atol=1e-10)
        np.testing.assert_allclose(Vp[i], vs, atol=1e-10)
        s.initial_state(Qp[i], Vp[i], mode)  # accepted: constraints hold to 1e-8
        q1, v1 = Projector(r, mode)(Q[i], V[i])  # one state
        np.testing.assert_allclose(q1[0], Qp[i], atol=1e-12)


@pytest.mark.parametrize("env_id", ["TrackLeg/WheeledBicycle-v0", "TrackLeg/ArticulatedUGV-v0", TB])
def test_one_env_reset_equals_the_batched_reset_and_draws_once(env_id):
    """The one-env start (Python floats and the one compiled projection, the
    wheels' contact coordinates inside it) equals the batched start of the
    same generator bitwise, and both draw the same numbers once (the
    generators end in the same state)."""
    core = gym.make(env_id).unwrapped.core
    for seed in range(3):
        g1, g2 = np.random.default_rng(seed), np.random.default_rng(seed)
        one = core._initial_plain([g1], True)
        two = core._initial_plain([g2, np.random.default_rng(seed + 7)], False)
        np.testing.assert_array_equal(one.q[0], two.q[0])
        np.testing.assert_array_equal(one.v[0], two.v[0])
        np.testing.assert_array_equal(one.goal[0], two.goal[0])
        assert g1.random() == g2.random()  # the same number of draws


# ----------------------------------------------------------------------------- batched
def _compare_vector_scalar(env_id, N, T, mode, seed=10):
    venv = gym.make_vec(env_id, num_envs=N, autoreset_mode=mode)
    assert isinstance(venv, TrackLegVectorEnv) and venv.metadata["autoreset_mode"] == mode
    envs = [gym.make(env_id) for _ in range(N)]
    rng = np.random.default_rng(1)
    A = rng.uniform(-1.2, 1.2, (T, N) + venv.single_action_space.shape)
    ov, _ = venv.reset(seed=seed)
    np.testing.assert_allclose(ov, np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]),
                               rtol=0, atol=1e-6)
    pending = [False] * N
    ends = events = 0
    for t in range(T):
        ov, rv, tv, trv, iv = venv.step(A[t])
        for i, e in enumerate(envs):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                o, _ = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = e.step(A[t, i])
                # same-step autoreset: the ending step's info is in final_info
                src = iv["final_info"] if mode == AutoresetMode.SAME_STEP and (te or tr) else iv
                assert src["mode"][i] == info["mode"] and src["failure"][i] == info["failure"]
                assert [ev.kind for ev in src["events"][i]] == [ev.kind for ev in info["events"]]
                assert [ev.time for ev in src["events"][i]] == pytest.approx(
                    [ev.time for ev in info["events"]], abs=1e-12)
                events += len(info["events"])
                if mode == AutoresetMode.SAME_STEP and (te or tr):
                    np.testing.assert_array_equal(iv["final_obs"][i], o)
                    assert iv["final_info"]["failure"][i] == info["failure"]
                    o, _ = e.reset()
            pending[i] = te or tr
            ends += te or tr
            np.testing.assert_allclose(o, ov[i], rtol=0, atol=1e-6)  # float32 observations
            assert r == pytest.approx(rv[i], abs=1e-9) and te == tv[i] and tr == trv[i]
    return ends, events


def test_vector_env_equals_scalar_envs_next_step():
    ends, _ = _compare_vector_scalar(TDP, N=3, T=40, mode=AutoresetMode.NEXT_STEP)
    assert ends >= 3  # falls and autoresets were part of it
    ends, _ = _compare_vector_scalar(TDP, N=1, T=30, mode=AutoresetMode.NEXT_STEP)  # the one-env path
    assert ends >= 1


def test_vector_env_equals_scalar_envs_with_contact_events_same_step():
    ends, events = _compare_vector_scalar(TB, N=2, T=30, mode=AutoresetMode.SAME_STEP)
    assert ends >= 1 and events >= 1


def test_vector_env_api():
    venv = gym.make_vec(TE, num_envs=4, render_mode="rgb_array", render_envs=(0, 2))
    assert venv.observation_space.shape == (4,) + venv.single_observation_space.shape
    assert venv.action_space.shape == (4, 1)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, venv.single_observation_space.shape[0]) and obs.dtype == np.float32
    assert info["mode"].shape == (4,) and info["_mode"].all()
    frames = venv.render()
    assert len(frames) == 2 and frames[0].shape == (360, 640, 3)
    with pytest.raises(ValueError, match="not finite.*env"):
        venv.step(np.array([[0.0], [np.nan], [0.0], [0.0]]))
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 1)))
    # partial reset keeps the others
    venv.step(np.full((4, 1), 0.5))
    q_before = venv.unwrapped.state["q"]
    goal = np.array([3.0])
    venv.reset(options={"reset_mask": np.array([False, True, False, False]), "goal": goal})
    st = venv.unwrapped.state
    np.testing.assert_array_equal(st["q"][[0, 2, 3]], q_before[[0, 2, 3]])
    assert st["goal"][1] == pytest.approx(goal) and st["t"][1] == 0.0 and st["t"][0] > 0
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.zeros(4, bool)})
    # per-env options
    venv.reset(seed=1, options={"per_env": [{"goal": [2.0 + i]} for i in range(4)]})
    np.testing.assert_allclose(venv.unwrapped.state["goal"][:, 0], [2.0, 3.0, 4.0, 5.0])
    # time limit from the registration
    assert venv.unwrapped.max_episode_steps == gym.spec(TE).max_episode_steps
    short = gym.make_vec(TE, num_envs=2, max_episode_steps=3)
    short.reset(seed=0)
    trunc = [short.step(np.zeros((2, 1)))[3] for _ in range(3)]
    assert not trunc[1].any() and trunc[2].all()
    # disabled autoreset: an ended env must be reset explicitly
    dis = gym.make_vec(TE, num_envs=2, max_episode_steps=1, autoreset_mode="disabled")
    dis.reset(seed=0)
    dis.step(np.zeros((2, 1)))
    with pytest.raises(RuntimeError, match="reset_mask"):
        dis.step(np.zeros((2, 1)))
    dis.reset(options={"reset_mask": np.array([True, True])})
    dis.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(TE, num_envs=2, autoreset_mode="sometimes")


def test_sb3_adapter_conventions_and_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

    from trackleg_gym.envs.sb3 import SB3VecEnv, make_sb3

    venv = make_sb3(TDP, num_envs=3, info_keys=("failure", "mode"))
    assert isinstance(venv, VecEnv) and venv.num_envs == 3
    venv.seed(5)
    obs = venv.reset()
    ref = gym.make(TDP)
    np.testing.assert_array_equal(obs[1], ref.reset(seed=6)[0])
    seen_end = False
    for _ in range(40):
        obs, rew, dones, infos = venv.step(np.zeros((3, 1), np.float32))
        assert rew.dtype == np.float32 and dones.dtype == bool and len(infos) == 3
        for i, d in enumerate(dones):
            assert "is_success" in infos[i] and "TimeLimit.truncated" in infos[i]
            if d:
                seen_end = True
                assert infos[i]["terminal_observation"].shape == obs[i].shape
                assert infos[i]["failure"].startswith("fall")  # zero drive: the rods fall
    assert seen_end
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(gym.make_vec(TDP, num_envs=2))
    model = PPO("MlpPolicy", make_sb3(TE, num_envs=2), n_steps=16, batch_size=16, n_epochs=1,
                policy_kwargs={"net_arch": [8]}, device="cpu", seed=0)
    model.learn(total_timesteps=32)
    act, _ = model.predict(make_sb3(TE, num_envs=1).reset(), deterministic=True)
    assert act.shape == (1, 1)


# ----------------------------------------------------------------------------- actions
def test_action_validation_and_clipping():
    env = gym.make(TE)
    with pytest.raises(ValueError, match="not finite"):
        env.reset(seed=0)
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, 1), np.float32))
    env.reset(seed=0)
    o_big, r_big, *_, i_big = env.step(np.array([3.0]))
    env.reset(seed=0)
    o_one, r_one, *_, i_one = env.step(np.array([1.0]))
    np.testing.assert_array_equal(o_big, o_one)
    assert r_big == r_one
    assert i_big["action_clipped"] == 1 and i_one["action_clipped"] == 0
    env.step(np.array([-5.0]))
    _, _, _, _, info = env.step(np.array([7.0]))
    assert info["action_clipped_total"] == 2


# ----------------------------------------------------------------------------- reset
def test_reset_options_and_start_states():
    env = gym.make(TB)
    u = env.unwrapped
    goals = [env.reset(seed=s)[1]["goal"] for s in range(20)]
    y0 = u.robot.default_state()[0][1]
    for g in goals:  # the documented draw: x in 3-10 m, y 0.2-0.6 m above the start
        assert 3.0 <= g[0] <= 10.0 and 0.18 <= g[1] - y0 <= 0.62
    assert len({round(float(g[0]), 9) for g in goals}) == 20
    _, info = env.reset(seed=0, options={"goal": [5.0, 1.5]})
    np.testing.assert_array_equal(info["goal"], [5.0, 1.5])
    # perturbed starts satisfy the mode's constraints (position and velocity)
    for s in range(3):
        env.reset(seed=s)
        st = u.state
        dyn = u.robot.dynamics(st["mode"])
        assert np.max(np.abs(dyn.phi(st["q"]))) < 1e-8
        assert np.max(np.abs(dyn.A(st["q"]) @ st["v"])) < 1e-8
    q0, v0 = u.robot.default_state()
    env.reset(seed=3, options={"noise": 0.0})
    np.testing.assert_allclose(u.state["q"], q0, atol=1e-12)
    env.reset(seed=3, options={"state": (q0, v0)})
    np.testing.assert_array_equal(u.state["q"], q0)
    bad = [
        {"gaol": [1.0, 1.0]},
        {"goal": [1.0]},
        {"goal": [np.nan, 1.0]},
        {"goal": [500.0, 1.0]},
        {"state": (q0[:-1], v0)},
        {"state": (q0 + 0.3, v0)},  # violates the contact constraints
        {"state": {"q": q0, "mode": "rear@seg7"}},
        {"noise": -1.0},
        {"reference": {"t": [0, 1]}},
    ]
    for opts in bad:
        with pytest.raises(ValueError):
            env.reset(seed=0, options=opts)


# ----------------------------------------------------------------------------- rewards
def test_progress_reward_is_the_distance_covered():
    env = gym.make(TE)
    obs, _ = env.reset(seed=2)
    e0, total = abs(obs[0]), 0.0
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 1))
        total += info["reward_progress"]
        assert info["reward_effort"] <= 0
    assert total == pytest.approx(e0 - abs(float(obs[0])), abs=1e-5)  # obs is float32


def _episode(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        obs, r, term, trunc, info = env.step(policy(obs))
        total += r
        if term or trunc:
            return total, info


@pytest.mark.parametrize("env_id", [TE, WR])
def test_scripted_controller_reaches_the_goal(env_id):
    env = gym.make(env_id)
    pd = GoalPD(env)
    rng = np.random.default_rng(0)
    for seed in (100, 101):
        ret, info = _episode(env, pd, seed)
        assert info["is_success"] and info["failure"] is None, info
        st = env.unwrapped.state
        ach = env.unwrapped.core.current(st["q"], st["v"]).ach[0]
        assert np.all(np.abs(info["goal"] - ach) < 0.05)
        zero, _ = _episode(env, lambda o: np.zeros(1, np.float32), seed)
        rand, _ = _episode(env, lambda o: rng.uniform(-1, 1, 1).astype(np.float32), seed)
        assert ret > zero + 1.0 and ret > rand + 1.0
    with pytest.raises(ValueError, match="GoalPD supports"):
        GoalPD(gym.make(TB))


# ----------------------------------------------------------------------------- ends
def test_failures_end_the_episode_with_their_reason(monkeypatch):
    _, info = _episode(gym.make(TDP), lambda o: np.zeros(1, np.float32), 0)
    assert info["failure"].startswith("fall: a rod") and not info["is_success"]
    _, info = _episode(gym.make(TB), lambda o: np.zeros(6, np.float32), 0)
    assert info["failure"].startswith("forbidden contact") and "rod touches" in info["failure"]
    # a numerical failure of the simulator ends the episode, the state stays finite
    env = gym.make(TE)
    obs0, _ = env.reset(seed=0)
    sim = env.unwrapped.core.sim
    real = sim.step

    def failing(state, u):
        s2, info = real(state, u)
        return s2, type(info)(info.contact_forces, [], "singular KKT matrix (test)")

    monkeypatch.setattr(sim, "step", failing)
    obs, r, term, trunc, info = env.step(np.zeros(1))
    assert term and info["failure"] == "numerical failure: singular KKT matrix (test)"
    np.testing.assert_array_equal(obs, obs0)
    assert info["reward_failure"] == -1.0


def test_contact_events_reach_info():
    env = gym.make(WR)
    env.reset(seed=0, options={"noise": 0.0})
    kinds, modes = [], set()
    for _ in range(60):  # no torque: the wheel rolls down the ramp onto the flat
        _, _, term, trunc, info = env.step(np.zeros(1))
        kinds += [(e.kind, e.contact) for e in info["events"]]
        modes.add(info["mode"])
    # the wheel passes the concave foot of the ramp: a contact event onto the flat
    assert any(c == "wheel" for _, c in kinds), kinds
    assert "wheel@seg1" in modes and "wheel@seg0" in modes


# ----------------------------------------------------------------------------- tracking
def _recorded_reference(env_id=TE, steps=40, seed=0):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed, options={"noise": 0.0})
    pd = GoalPD(env)
    st = env.unwrapped.state
    t, q, v, acts = [0.0], [st["q"]], [st["v"]], []
    for _ in range(steps):
        a = pd(obs)
        obs, *_ = env.step(a)
        st = env.unwrapped.state
        t.append(st["t"])
        q.append(st["q"])
        v.append(st["v"])
        acts.append(a)
    lim = env.unwrapped.robot.effort_limits
    return Reference(np.array(t), np.array(q), np.array(v), np.array(acts) * lim), np.array(acts)


def test_tracking_a_recorded_rollout(tmp_path):
    ref, acts = _recorded_reference()
    env = gym.make(TE, reference=ref, lookahead=(1, 5))
    names = env.unwrapped.core.obs_names
    for n in ("ref0_dx", "ref5_sin_ellipse", "ref_u_track", "ref_time_left"):
        assert n in names
    obs, _ = env.reset(seed=0, options={"noise": 0.0})
    dt = env.unwrapped.dt
    for k, a in enumerate(acts):
        assert obs[names.index("ref_u_track")] == pytest.approx(float(a[0]), abs=1e-6)
        obs, r, term, trunc, info = env.step(a)
        assert info["reward_tracking"] == pytest.approx(dt, rel=1e-9)  # exp(-0) per step
        assert abs(obs[names.index("ref0_dx")]) < 1e-6
        assert obs[names.index("ref_time_left")] == pytest.approx((len(acts) - k - 1) * dt, abs=1e-6)
    # leaving the reference earns less
    env.reset(seed=0, options={"noise": 0.0})
    off = [env.step(np.zeros(1))[4]["reward_tracking"] for _ in range(20)]
    assert off[-1] < 0.5 * dt
    # the other accepted forms, and the reference swap at reset
    path = tmp_path / "ref.npz"
    ref.save(path)
    for form in (str(path), {"t": ref.t, "q": ref.q, "v": ref.v, "u": ref.u}, (ref.t, ref.q, ref.v, ref.u),
                 (ref.t, (ref.q, ref.v), ref.u)):
        e = gym.make(TE, reference=form)
        o, _ = e.reset(seed=0, options={"noise": 0.0})
        assert o[e.unwrapped.core.obs_names.index("ref0_dx")] == pytest.approx(0.0, abs=1e-9)
    tr = gym.make(TE, tracking=True)
    with pytest.raises(ValueError, match="no reference"):
        tr.unwrapped.reset(seed=0)  # (a failing first reset confuses gymnasium's passive checker)
    tr.reset(seed=0, options={"reference": ref, "noise": 0.0})
    # truncated reference_hold after the reference's end
    steps = 0
    while True:
        _, _, term, trunc, _ = tr.step(np.zeros(1))
        steps += 1
        if term or trunc:
            break
    assert trunc and steps == len(acts) + round(1.0 / dt)
    with pytest.raises(ValueError, match="tracking environment"):
        gym.make(TE).reset(options={"reference": ref})
    for bad in ((ref.t[::-1], ref.q, ref.v, ref.u), (ref.t, ref.q[:, :2], ref.v, ref.u),
                (ref.t, ref.q, ref.v, ref.u[:3]), {"t": ref.t}, 42):
        with pytest.raises(ValueError):
            gym.make(TE, reference=bad)


def test_observations_along_a_trajectory_equal_the_env_s():
    from trackleg_gym.envs import observations_along

    ref, acts = _recorded_reference(steps=20)
    env = gym.make(TE, reference=ref)
    obs, _ = env.reset(seed=5)  # perturbed start: the trajectory leaves the reference
    core = env.unwrapped.core
    O, Q, V, M = [obs], [env.unwrapped.state["q"]], [env.unwrapped.state["v"]], [env.unwrapped.state["mode"]]
    rng = np.random.default_rng(0)
    A = [a + 0.3 * rng.uniform(-1, 1, a.shape) for a in acts[:15]]
    for a in A:
        o, *_ = env.step(a)
        st = env.unwrapped.state
        O.append(o), Q.append(st["q"]), V.append(st["v"]), M.append(st["mode"])
    U = np.clip(np.array(A, float), -1, 1) * core.limits
    got = observations_along(env, ref, np.array(Q), np.array(V), M, U)
    np.testing.assert_allclose(got, np.array(O), rtol=0, atol=1e-6)
    # without u the observed contact forces are those under zero input: only the normal forces differ
    no_u = observations_along(core, ref, np.array(Q), np.array(V), M)
    normal = [i for i, n in enumerate(core.obs_names) if n.startswith("normal_")]
    keep = [i for i in range(core.n_obs) if i not in normal]
    np.testing.assert_allclose(no_u[:, keep], np.array(O)[:, keep], rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="tracking env"):
        observations_along(gym.make(TE), ref, np.array(Q), np.array(V))
    with pytest.raises(ValueError, match="must both be"):
        observations_along(env, ref, np.array(Q)[:, :2], np.array(V))


def test_vector_tracking_matches_scalar():
    """The scalar tracking env (Core.step_one), the one-env vector env (the same
    path) and a row of a two-env vector env (the batched path) agree step for step,
    to the truncation at the reference's end plus its hold."""
    ref, acts = _recorded_reference(steps=20)
    venv = gym.make_vec(TE, num_envs=2, reference=ref)
    venv1 = gym.make_vec(TE, num_envs=1, reference=ref)
    env = gym.make(TE, reference=ref)
    ov, _ = venv.reset(seed=3)
    o0 = env.reset(seed=4)[0]
    np.testing.assert_array_equal(ov[1], o0)
    np.testing.assert_array_equal(venv1.reset(seed=4)[0][0], o0)
    zero = np.zeros_like(acts[0])
    for k in range(60):
        a = acts[k] if k < len(acts) else zero
        ov, rv, tv, trv, iv = venv.step(np.stack([a, a]))
        o1, r1, t1, tr1, _ = venv1.step(a[None])
        o, r, te, tr, info = env.step(a)
        np.testing.assert_array_equal(ov[1], o)
        np.testing.assert_array_equal(o1[0], o)
        assert rv[1] == r == r1[0] and tv[1] == te == t1[0] and trv[1] == tr == tr1[0]
        assert iv["reward_tracking"][1] == info["reward_tracking"]
        if te or tr:
            break
    assert tr and not te and k == len(acts) - 1 + env.unwrapped.core.reference_hold_steps


def test_a_singular_step_ends_a_tracking_episode_and_keeps_the_state(monkeypatch):
    ref, acts = _recorded_reference(steps=20)
    env = gym.make(TE, reference=ref)
    env.reset(seed=4)
    env.step(acts[0])
    q1 = env.unwrapped.state["q"].copy()

    def raising(state, u):
        raise np.linalg.LinAlgError("singular (test)")

    monkeypatch.setattr(env.unwrapped.core.sim, "step", raising)
    obs, r, term, trunc, info = env.step(acts[1])
    assert term and not trunc and info["failure"] == "numerical failure: LinAlgError: singular (test)"
    assert info["reward_tracking"] == 0.0 and info["reward_failure"] == -1.0 and info["t"] == pytest.approx(0.1)
    np.testing.assert_array_equal(env.unwrapped.state["q"], q1)
    assert np.isfinite(obs).all()


# ----------------------------------------------------------------------------- CLI
def test_render_cli_writes_a_gif(tmp_path, capsys):
    from PIL import Image

    import trackleg_cli as cli

    out = tmp_path / "roll.gif"
    assert cli.main(["render", WR, "--policy", "pd", "--out", str(out), "--steps", "4",
                     "--width", "160", "--height", "90"]) == 0
    im = Image.open(out)
    assert im.size == (160, 90) and im.n_frames == 5
    assert "4 steps" in capsys.readouterr().out
    np.save(tmp_path / "acts.npy", np.zeros((3, 1), np.float32))
    assert cli.main(["render", WR, "--policy", str(tmp_path / "acts.npy"), "--out", str(out),
                     "--steps", "3", "--width", "160", "--height", "90"]) == 0
    assert cli.main(["render", WR, "--policy", "nonsense", "--out", str(out)]) == 2
    assert cli.main(["render", "TrackLeg/Nope-v0", "--out", str(out)]) == 2
