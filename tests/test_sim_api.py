"""Simulator API: bad input, failures, batched vs single steps, backends, rollouts."""

import math

import numpy as np
import pytest

from trackleg_gym import robots, sim


@pytest.fixture(scope="module")
def wheel():
    return robots.load("wheel_ramp", start_arc=2.0)


@pytest.fixture(scope="module")
def wheel_sim(wheel):
    return sim.Simulator(wheel, dt=0.02)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("dt", [0.0, -0.01, math.inf, math.nan, "fast"])
def test_bad_dt(wheel, dt):
    with pytest.raises(ValueError, match="dt"):
        sim.Simulator(wheel, dt=dt)
    with pytest.raises(ValueError, match="dt"):
        sim.rollout(wheel, *wheel.default_state(), None, dt=dt, duration=1.0)


def test_bad_controls(wheel, wheel_sim):
    st = wheel_sim.initial_state(*wheel.default_state())
    for u, what in (([0.0, 1.0], "shape"), ([math.nan], "not finite"), ([math.inf], "not finite"),
                    ("x", "numeric"), (np.zeros((2, 2)), "shape")):
        with pytest.raises(ValueError, match=what):
            wheel_sim.step(st, u)
    with pytest.raises(ValueError, match="controls"):
        sim.rollout(wheel, *wheel.default_state(), np.zeros((3, 1)), dt=0.02, duration=1.0)
    with pytest.raises(ValueError, match="control"):
        sim.rollout(wheel, *wheel.default_state(), lambda t, q, v: [math.nan], dt=0.02, duration=0.1)


def test_unknown_mode_and_inconsistent_state(wheel, wheel_sim):
    q, v = wheel.default_state()
    with pytest.raises(ValueError, match="seg9"):
        wheel_sim.initial_state(q, v, mode="wheel@seg9")
    with pytest.raises(ValueError, match="unknown contact"):
        wheel_sim.initial_state(q, v, mode="axle@seg0")
    with pytest.raises(ValueError, match="position constraints"):
        wheel_sim.initial_state(q + np.array([0.0, 0.01, 0, 0, 0]), v)
    with pytest.raises(ValueError, match="velocity constraints"):
        wheel_sim.initial_state(q, v + np.array([0.0, 0.1, 0, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        wheel_sim.initial_state(q[:3], v)
    with pytest.raises(ValueError, match="not finite"):
        wheel_sim.initial_state(q * np.nan, v)
    # a wheel in flight below the ground
    qf = q.copy()
    qf[1] -= 0.05
    with pytest.raises(ValueError, match="penetrates"):
        wheel_sim.initial_state(qf, v, mode="flight")
    # project_state repairs a near-consistent state
    q1, v1 = sim.project_state(wheel, q + 1e-4, v + np.array([0.1, 0.0, 0.0, 0.0, 0.0]))
    st = wheel_sim.initial_state(q1, v1)
    dyn = wheel.dynamics()
    assert np.abs(dyn.phi(st.q)).max() < 1e-12 and np.abs(dyn.A(st.q) @ st.v).max() < 1e-12
    # and the repaired velocity is the M-weighted (plastic-impact) projection: for a wheel
    # on the ramp, along-slope momentum with the rolling inertia, (m v.t) / (1.5 m)
    t_ = np.array([math.cos(math.radians(20)), math.sin(math.radians(20))])
    assert v1[:2] @ t_ == pytest.approx(0.1 * t_[0] / 1.5, rel=1e-9)


def test_step_batch_bad_shapes(wheel, wheel_sim):
    q, v = wheel.default_state()
    with pytest.raises(ValueError, match="Q has shape"):
        wheel_sim.step_batch(q, v, [0.0])
    with pytest.raises(ValueError, match="U has shape"):
        wheel_sim.step_batch(q[None], v[None], np.zeros((1, 2)))
    with pytest.raises(ValueError, match="not finite"):
        wheel_sim.step_batch(q[None], v[None], np.full((1, 1), np.nan))
    with pytest.raises(ValueError, match="modes has"):
        wheel_sim.step_batch(q[None], v[None], np.zeros((1, 1)), ["wheel@seg1"] * 2)


# ----------------------------------------------------------------- failures
def test_numerical_failure_stops_without_raising(wheel, wheel_sim):
    """An overflowing input makes the state non-finite: step() returns the last good state
    with the cause, rollout() stops and keeps the trajectory so far."""
    st = wheel_sim.initial_state(*wheel.default_state())
    st1, info = wheel_sim.step(st, [1e308])
    assert info.failure and "non-finite" in info.failure
    assert np.array_equal(st1.q, st.q) and np.isfinite(st1.v).all()
    u = np.zeros((50, 1))
    u[10] = 1e308
    traj = sim.rollout(wheel, *wheel.default_state(), u, dt=0.02, duration=1.0)
    assert traj.failure and "non-finite" in traj.failure
    assert len(traj.t) == 11 and len(traj.u) == 10 and np.isfinite(traj.q).all()
    Q2, _, _, infos = wheel_sim.step_batch(np.tile(st.q, (2, 1)), np.tile(st.v, (2, 1)),
                                             np.array([[0.0], [1e308]]))
    assert infos.failure[0] is None and "non-finite" in infos.failure[1]
    assert np.array_equal(Q2[1], st.q) and infos[1].failure == infos.failure[1]


# ------------------------------------------------------------ batch = single
def test_step_batch_matches_step_across_modes_and_events():
    """Mixed modes in one batch (one state crosses the ramp foot inside the step): each row
    equals its own single step, events included."""
    r = robots.load("wheel_ramp")
    s = sim.Simulator(r, dt=0.05)
    states = []
    for arc, speed in ((0.5, 0.0), (0.05, -1.0), (1.5, 0.3)):  # on the ramp (seg1)
        qq, vv = sim.project_state(r, [arc * 0.94 - 0.085, arc * 0.342 + 0.235, 0, 0, 0],
                                   [speed * 0.94, speed * 0.342, 0, 0, 0], "wheel@seg1")
        states.append(s.initial_state(qq, vv, "wheel@seg1"))
    qf, vf = sim.project_state(r, [-1.0, 0.25, 0, 0, 0], [0.5, 0, -2.0, 0, 0], "wheel@seg0")
    states.append(s.initial_state(qf, vf, "wheel@seg0"))
    U = np.array([[0.0], [0.5], [-1.0], [-2.0]])
    Q2, V2, m2, infos = s.step_batch(np.array([x.q for x in states]), np.array([x.v for x in states]),
                                     U, [x.mode for x in states])
    assert len(infos) == 4
    saw_event = False
    for i, st in enumerate(states):
        st1, info = s.step(st, U[i])
        np.testing.assert_allclose(Q2[i], st1.q, rtol=0, atol=1e-13)
        np.testing.assert_allclose(V2[i], st1.v, rtol=0, atol=1e-13)
        assert m2[i] == st1.mode
        assert [(e.kind, e.feature) for e in infos.events[i]] == [(e.kind, e.feature) for e in info.events]
        saw_event |= bool(info.events)
        for c, (ft, fn) in info.contact_forces.items():
            k = r.contacts.index(c)
            assert infos.in_contact[i, k]
            assert infos.contact_forces[i, k] == pytest.approx((ft, fn), abs=1e-10)
        assert infos[i].contact_forces.keys() == info.contact_forces.keys()
    assert saw_event


def test_fast_step_path_equals_plain_path():
    """Simulator.step takes an allocation-free path for float64 arrays (the common case) and the
    plain, checking path for anything else (here: lists): both give the same states, modes,
    forces, events and friction ratios bit for bit, along a rollout with touch-downs and
    lift-offs (the UGV under random torques)."""
    r = robots.load("articulated_ugv")
    s = sim.Simulator(r, dt=0.05, friction=0.8)
    rng = np.random.default_rng(3)
    st_fast = st_plain = s.initial_state(*r.default_state())
    kinds = set()
    for _ in range(40):
        u = rng.uniform(-1, 1, r.nu) * r.effort_limits
        a, ia = s.step(st_fast, u)
        b, ib = s.step(st_plain, u.tolist())
        assert a.t == b.t and a.mode == b.mode
        assert a.q.tobytes() == b.q.tobytes() and a.v.tobytes() == b.v.tobytes()
        assert ia.contact_forces == ib.contact_forces and ia.cone_ratio == ib.cone_ratio
        assert [(e.kind, e.contact, e.feature, e.time) for e in ia.events] == \
               [(e.kind, e.contact, e.feature, e.time) for e in ib.events]
        assert ia.failure == ib.failure
        kinds |= {e.kind for e in ia.events}
        if ia.failure:
            break
        st_fast, st_plain = a, b
    assert kinds, "the rollout should cross at least one contact event"


def test_casadi_backend_matches_c(wheel):
    st_c = sim.Simulator(wheel, dt=0.02, backend="c")
    st_ca = sim.Simulator(wheel, dt=0.02, backend="casadi")
    assert st_c.compiled_backend() == "c" and st_ca.compiled_backend() == "casadi"
    a = st_c.initial_state(*wheel.default_state())
    b = st_ca.initial_state(*wheel.default_state())
    for _ in range(5):
        a, _ = st_c.step(a, [0.3])
        b, _ = st_ca.step(b, [0.3])
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-12)
    Qc = st_c.step_batch(np.tile(a.q, (3, 1)), np.tile(a.v, (3, 1)), np.ones((3, 1)))[0]
    Qa = st_ca.step_batch(np.tile(a.q, (3, 1)), np.tile(a.v, (3, 1)), np.ones((3, 1)))[0]
    np.testing.assert_allclose(Qc, Qa, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ rollouts
def test_rollout_arrays_controls_and_friction(wheel, tmp_path):
    q0, v0 = wheel.default_state()
    f = lambda t, q, v: [-2.0 * math.cos(t)]
    traj = sim.rollout(wheel, q0, v0, f, dt=0.02, duration=0.5, friction=0.05)
    T = 25
    assert traj.t.shape == (T + 1,) and traj.q.shape == (T + 1, wheel.nq) and traj.u.shape == (T, 1)
    assert traj.contact_forces.shape == (T + 1, 1, 2) and traj.in_contact.all()
    assert len(traj.mode) == T + 1 and traj.failure is None
    np.testing.assert_allclose(traj.u[:, 0], -2.0 * np.cos(traj.t[:-1]))
    # the same with an array of controls gives the same trajectory
    traj2 = sim.rollout(wheel, q0, v0, traj.u, dt=0.02, duration=0.5)
    np.testing.assert_allclose(traj2.q, traj.q, rtol=0, atol=1e-14)
    # cone ratio |t|/n, and mu = 0.05 is violated (the ramp alone needs tan(20 deg) / 3)
    ratio = traj.cone_ratio[:, 0]
    np.testing.assert_allclose(ratio, np.abs(traj.contact_forces[:, 0, 0]) / traj.contact_forces[:, 0, 1])
    s = sim.Simulator(wheel, dt=0.02, friction=0.05)
    _, info = s.step(s.initial_state(q0, v0), [0.0])
    assert info.cone_ratio["wheel"] == pytest.approx(math.tan(math.radians(20)) / 3, rel=1e-9)
    assert info.cone_violated == ("wheel",)
    path = tmp_path / "traj.npz"
    traj.save(path)
    d = np.load(path)
    np.testing.assert_array_equal(d["q"], traj.q)
    assert list(d["mode"]) == traj.mode


def test_cli_simulate(tmp_path, capsys):
    from trackleg_cli import main

    out = tmp_path / "t.npz"
    rc = main(["simulate", "wheel_ramp", "--duration", "1.2", "--param", "start_arc=0.5",
               "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "touch-down" in text and out.exists()
    assert main(["simulate", "wheel_ramp", "--control", "const:1,2"]) == 2
