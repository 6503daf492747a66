"""The simulator's recursive mass matrix and bias forces
(trackleg_gym/model/recursive.py) equal the Lagrangian model's (eq. 1, 5, 14),
and its forward-derivative constraint bias equals the model's Adot v (eq. 3),
on random states of every catalog robot, both track models, every mode the
UGV and the bicycles use."""

import casadi as ca
import numpy as np
import pytest

from trackleg_gym import robots
from trackleg_gym.model.recursive import bias_forward, constraint_terms, recursive_terms

CASES = [(name, {}) for name in robots.names()] + [
    ("tracked_ellipse", {"track_model": "consistent"}),
    ("tracked_double_pendulum", {"track_model": "consistent"}),
    ("tracked_bicycle", {"track_model": "consistent"}),
]


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b), initial=0.0)) <= tol * (1.0 + float(np.max(np.abs(b), initial=0.0)))


@pytest.mark.parametrize("name, kw", CASES)
def test_recursive_mass_matrix_and_bias_forces_equal_lagrangian(name, kw):
    r = robots.load(name, **kw)
    q, v = r.symbols
    M, h = recursive_terms(r, check=False)  # compared here, independently of the built-in check
    e = r.dynamics().expr
    f_rec = ca.Function("rec", [q, v], [M, h])
    f_lag = ca.Function("lag", [q, v], [e["M"], e["h"]])
    rng = np.random.default_rng(7)
    for _ in range(20):
        qq = rng.uniform(-3.0, 3.0, r.nq)
        vv = rng.uniform(-5.0, 5.0, r.nq)
        Mr, hr = (np.asarray(x) for x in f_rec(qq, vv))
        Ml, hl = (np.asarray(x) for x in f_lag(qq, vv))
        assert _close(Mr, Ml), (name, np.max(np.abs(Mr - Ml)))
        assert _close(hr, hl), (name, np.max(np.abs(hr - hl)))
        assert np.max(np.abs(hl)) > 1e-3  # a meaningful comparison (gravity, velocity products)


MODES = {
    "articulated_ugv": ["BW1@seg0,FW2@seg0", "BW1@seg0,FW1@seg0,FW2@seg0", "flight", "BW1@seg0", "BW1@seg0,FW1@v2"],
    "wheeled_bicycle": [None, "flight"],
    "tracked_bicycle": [None, "flight"],
    "wheel_ramp": [None],
    "tracked_ellipse": [None],
}


@pytest.mark.parametrize("name, mode", [(n, m) for n, ms in MODES.items() for m in ms])
def test_forward_constraint_bias_equals_model(name, mode):
    r = robots.load(name)
    dyn = r.dynamics(mode)
    q, v = r.symbols
    f = ca.Function("b", [q, v], [bias_forward(dyn), dyn.expr["bias"]])
    rng = np.random.default_rng(3)
    for _ in range(10):
        b1, b2 = (np.asarray(x) for x in f(rng.uniform(-3, 3, r.nq), rng.uniform(-5, 5, r.nq)))
        assert b1.shape == b2.shape
        assert _close(b1, b2), (name, mode, np.max(np.abs(b1 - b2)))


def test_recursive_check_catches_a_wrong_model():
    # the built-in check compares against the Lagrangian expressions: a robot whose Lagrangian
    # h is altered must be refused
    r = robots.load("tracked_double_pendulum")  # a fresh robot (load builds a new one)
    q, _ = r.symbols
    r._h = r._h + 1e-6 * q[0]
    with pytest.raises(RuntimeError, match="differs"):
        recursive_terms(r)


@pytest.mark.parametrize("name, mode", [(n, m) for n, ms in MODES.items() for m in ms])
def test_compiled_stage_equals_model_kkt_solve(name, mode):
    # the simulator's stage (recursive M, h, forward bias, structured elimination of the wheel
    # contact coordinates) against the model's dense KKT solve (numpy) of eq. 1-3
    from trackleg_gym.sim.integrator import stage_function

    r = robots.load(name)
    dyn = r.dynamics(mode)
    st = stage_function(dyn)
    rng = np.random.default_rng(11)
    q0, _ = r.default_state()
    for _ in range(5):
        q = dyn.init_contact_coordinates(q0 + rng.uniform(-0.3, 0.3, r.nq))
        v = rng.uniform(-2, 2, r.nq)
        u = rng.uniform(-1, 1, r.nu) * r.effort_limits
        qdd, lam = (np.asarray(x).ravel() for x in st(q, v, u))
        qdd_m, lam_m = dyn.forward(q, v, u)
        assert np.allclose(qdd, qdd_m, rtol=1e-9, atol=1e-9 * (1 + np.abs(qdd_m).max())), (name, mode)
        assert np.allclose(lam, lam_m, rtol=1e-9, atol=1e-9 * (1 + np.abs(lam_m).max(initial=0))), (name, mode)


@pytest.mark.parametrize("name, mode", [(n, m) for n, ms in MODES.items() for m in ms])
def test_recursive_constraint_rows_equal_model(name, mode):
    # the wheels' contact rows (eq. 4) written from the tree recursion against the model's
    # jacobian(A v, v) and its jacobian(A v, q) v
    r = robots.load(name)
    _assert_constraint_rows_match(r, r.dynamics(mode), seed=5, samples=10, label=(name, mode))


def _assert_constraint_rows_match(r, dyn, seed, samples, label):
    """constraint_terms(dyn) equals dyn's own A and Adot v at random states."""
    q, v = r.symbols
    A, b = constraint_terms(dyn)
    f = ca.Function("c", [q, v], [A, b, dyn.expr["A"], dyn.expr["bias"]])
    rng = np.random.default_rng(seed)
    for _ in range(samples):
        A1, b1, A2, b2 = (np.asarray(x) for x in f(rng.uniform(-3, 3, r.nq), rng.uniform(-5, 5, r.nq)))
        assert A1.shape == A2.shape and b1.shape == b2.shape
        assert _close(A1, A2), (label, np.max(np.abs(A1 - A2)))
        assert _close(b1, b2), (label, np.max(np.abs(b1 - b2)))


def test_recursive_constraint_rows_of_a_wedge_equal_its_own():
    from trackleg_gym.sim.wedge import WedgeDynamics

    r = robots.load("articulated_ugv")
    dyn = WedgeDynamics(r.dynamics("BW1@seg0,FW1@seg0"), "FW1", "seg1")
    _assert_constraint_rows_match(r, dyn, seed=8, samples=5, label="wedge FW1 seg0/seg1")


def test_batched_event_rounds_equal_single_steps_on_the_ugv():
    # 24 UGV states falling onto the front wheel FW1 at different times (lock-step event rounds of
    # _advance_many on the lane kernel, LANE_MIN_ROWS <= 24): each row ends as its own single step
    # does (mode, events, state to the lane kernel's rounding)
    from trackleg_gym import sim

    r = robots.load("articulated_ugv")
    s = sim.Simulator(r, dt=0.05)
    q0, v0 = r.default_state()
    st = s.initial_state(q0, v0)
    for _ in range(5):  # FW1 touches down at about 0.29 s
        st, _ = s.step(st, np.zeros(r.nu))
    N = 24
    rng = np.random.default_rng(4)
    U = rng.uniform(-1.0, 1.0, (N, r.nu)) * 0.3 * r.effort_limits
    U[::2] *= 0.02  # these touch down; the others' torques lift FW2 first
    Q2, V2, m2, infos = s.step_batch(np.tile(st.q, (N, 1)), np.tile(st.v, (N, 1)), U, [st.mode] * N)
    kinds = set()
    for i in range(N):
        st1, info = s.step(st, U[i])
        assert m2[i] == st1.mode and infos.failure[i] == info.failure
        assert [(e.kind, e.contact, e.feature) for e in infos.events[i]] == \
            [(e.kind, e.contact, e.feature) for e in info.events]
        for a, b in zip(infos.events[i], info.events):
            assert abs(a.time - (b.time - st.t)) < 1e-9 and np.abs(a.q - b.q).max() < 1e-8  # batch clock: 0
        np.testing.assert_allclose(Q2[i], st1.q, rtol=0, atol=1e-8)
        np.testing.assert_allclose(V2[i], st1.v, rtol=0, atol=1e-7)
        kinds |= {e.kind for e in info.events}
    assert "touch-down" in kinds
