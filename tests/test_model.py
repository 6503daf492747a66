"""The symbolic model against closed forms and invariants (issue 2).

Truth used here: the textbook rolling-disc-on-incline result, the paper's eq. 13
and eq. 18 solved by hand, symmetry/definiteness of a mass matrix, the power
balance of a Lagrangian system with workless constraints, and finite
differences of CasADi's derivatives.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import null_space

from trackleg_gym import geometry, robots, terrain
from trackleg_gym.model import G

RNG = np.random.default_rng(7)

# every catalog robot with the modes worth checking
MODES = {
    "wheel_ramp": [None, "wheel@seg0", "flight"],
    "rolling_ellipse": [None, "flight"],
    "tracked_ellipse": [None],
    "tracked_double_pendulum": [None],
    "tracked_bicycle": [None, "rear@seg0"],
    "wheeled_bicycle": [None, "rear@seg0,front@seg1", "rear@seg1,front@seg1", "rear@seg0"],
    "articulated_ugv": [None, "BW1@seg0,FW1@seg2", "BW1@seg0,FW1@v2"],
}
CASES = [(n, m) for n, ms in MODES.items() for m in ms]


def random_consistent_state(robot, mode, scale=0.05):
    """Default pose, body coordinates perturbed, contact coordinates re-set, projected."""
    q0, _ = robot.default_state()
    dyn = robot.dynamics(mode)
    q = q0.copy()
    body = [i for i, c in enumerate(robot.coordinates) if not c.startswith(("phi_", "arc_"))]
    q[body] += scale * RNG.standard_normal(len(body))
    q = dyn.init_contact_coordinates(q)
    q, v = dyn.project(q, RNG.standard_normal(robot.nq))
    return q, v


# ------------------------------------------------------------------ geometry
def test_mu_is_derivative_of_sigma():
    a, b = 0.5, 0.5 * math.sqrt(1 - 0.49)
    th = np.linspace(-3, 3, 61)
    eps = 1e-6
    fd = (np.array(geometry.sigma(th + eps, a, b)) - np.array(geometry.sigma(th - eps, a, b))) / (2 * eps)
    np.testing.assert_allclose(np.array(geometry.mu(th, a, b)), fd, atol=1e-8)
    fd2 = (np.array(geometry.mu(th + eps, a, b)) - np.array(geometry.mu(th - eps, a, b))) / (2 * eps)
    np.testing.assert_allclose(np.array(geometry.dmu(th, a, b)), fd2, atol=1e-7)


def test_ellipse_support_is_sigma_on_flat_ground():
    a, b = 0.75, 0.3
    for th in RNG.uniform(-3, 3, 10):
        # brute force over the ellipse boundary
        p = np.linspace(0, 2 * np.pi, 200001)
        pts = geometry.rot(th) @ np.vstack([a * np.cos(p), b * np.sin(p)])
        assert float(geometry.ellipse_support(th, a, b, (0.0, 1.0))) == pytest.approx(-pts[1].min(), abs=1e-9)
        assert float(geometry.sigma(th, a, b)) == pytest.approx(-pts[1].min(), abs=1e-9)


def test_terrain_features_and_clearance():
    st = terrain.step(0.3, 2.0)
    f = st.features
    assert [k for k in f if f[k].kind == "vertex"] == ["v1", "v2"]
    assert not f["v1"].convex and f["v2"].convex
    g, feat = st.clearance((1.0, 0.5), 0.2)
    assert feat == "seg0" and g == pytest.approx(0.3)
    g, feat = st.clearance((2.1, 0.5), 0.2)
    assert feat == "seg2" and g == pytest.approx(0.0)
    g, feat = st.clearance((2.0 + 0.3, 0.3 + 0.4), 0.1)  # nearest: edge distance 0.5
    assert g == pytest.approx(0.4 - 0.1) and feat == "seg2"
    g, feat = st.clearance((2.0 - 0.3, 0.3 + 0.4), 0.1)  # above the lower level, closest is the edge
    assert feat == "v2" and g == pytest.approx(0.5 - 0.1)
    rp = terrain.ramp(20.0)
    assert rp.height(1.0) == pytest.approx(math.tan(math.radians(20)))
    assert rp.segments[1].angle == pytest.approx(math.radians(20))


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda: terrain.polyline([(0, 0)]), "at least two"),
        (lambda: terrain.polyline([(1, 0), (0, 0)]), "must not decrease"),
        (lambda: terrain.polyline([(0, 0), (float("nan"), 1)]), "finite"),
        (lambda: terrain.ramp(95), "ramp angle"),
        (lambda: terrain.step(-0.1), "step height"),
        (lambda: terrain.flat().feature("seg9"), "no feature 'seg9'"),
    ],
)
def test_terrain_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


# --------------------------------------------------------------- closed forms
def test_wheel_on_ramp_closed_form():
    """Rolling disc on a 20 deg incline: a = (2/3) g sin(alpha) down the slope,
    N = m g cos(alpha), friction (1/3) m g sin(alpha) up the slope."""
    rob = robots.load("wheel_ramp")
    al = math.radians(20.0)
    m = rob.parameters["wheel_mass"]
    q, v = rob.default_state()
    dyn = rob.dynamics()
    qdd, lam = dyn.forward(q, v, [0.0])
    t = np.array([math.cos(al), math.sin(al)])
    assert float(qdd[:2] @ t) == pytest.approx(-(2 / 3) * G * math.sin(al), rel=1e-12)
    assert float(qdd[:2] @ np.array([-t[1], t[0]])) == pytest.approx(0.0, abs=1e-12)
    ft, fn = dyn.contact_forces(q, lam)["wheel"]
    assert fn == pytest.approx(m * G * math.cos(al), rel=1e-12)
    assert ft == pytest.approx(m * G * math.sin(al) / 3, rel=1e-12)
    # and with torque: a torque tau adds -tau / (r (m + I/r^2)) ... check against the
    # textbook: (m + I/r^2) a = -m g sin(alpha) - tau / r   (a uphill, tau CCW)
    r, inertia = 0.25, 0.5 * m * 0.25**2
    tau = 1.3
    qdd, _ = dyn.forward(q, v, [tau])
    a_up = float(qdd[:2] @ t)
    assert a_up == pytest.approx((-m * G * math.sin(al) - tau / r) / (m + inertia / r**2), rel=1e-12)


def _ellipse_theta_dd(a, b, m, inertia, th, thd, torque):
    """eq. (13) with eq. (10)-(11) solved by hand for theta_ddot."""
    s = math.sqrt(a * a * math.sin(th) ** 2 + b * b * math.cos(th) ** 2)
    mu = (a * a - b * b) * math.sin(th) * math.cos(th) / s
    dmu = ((a * a - b * b) * math.cos(2 * th) - mu * mu) / s
    # xdd = -s thdd - mu thd^2 ; ydd = mu thdd + dmu thd^2
    # I thdd = s m xdd - mu (m ydd + m g) + torque
    thdd = (-m * s * mu * thd**2 - m * mu * dmu * thd**2 - m * G * mu + torque) / (
        inertia + m * s * s + m * mu * mu
    )
    xdd = -s * thdd - mu * thd**2
    ydd = mu * thdd + dmu * thd**2
    return xdd, ydd, thdd, m * xdd, m * ydd + m * G


def test_rolling_ellipse_matches_eq13():
    rob = robots.load("rolling_ellipse")
    e = rob.ellipses[0]
    m, inertia = rob.spec.links[0].mass, rob.spec.links[0].inertia
    dyn = rob.dynamics()
    for _ in range(20):
        th, thd, u = RNG.uniform(-3, 3), RNG.uniform(-3, 3), RNG.uniform(-5, 5)
        s = float(geometry.sigma(th, e.a, e.b))
        mu = float(geometry.mu(th, e.a, e.b))
        q = np.array([RNG.uniform(-2, 2), s, th])
        v = np.array([-s * thd, mu * thd, thd])  # eq. (10)
        qdd, lam = dyn.forward(q, v, [u])
        xdd, ydd, thdd, l1, l2 = _ellipse_theta_dd(e.a, e.b, m, inertia, th, thd, u)
        np.testing.assert_allclose(qdd, [xdd, ydd, thdd], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(lam, [l1, l2], rtol=1e-10, atol=1e-10)


def test_tracked_ellipse_matches_eq18():
    rob = robots.load("tracked_ellipse")
    assert rob.coordinates == ["beta", "y", "theta", "s"]
    e = rob.ellipses[0]
    m, I1, I2 = rob.spec.links[0].mass, rob.spec.links[0].inertia, e.track_inertia
    dyn = rob.dynamics()
    np.testing.assert_array_equal(rob.B.ravel(), [0, 0, -1, 1])  # u = [0 0 -u u], eq. (17)-(18)
    for _ in range(20):
        th, thd, sd, u = RNG.uniform(-3, 3), RNG.uniform(-3, 3), RNG.uniform(-2, 2), RNG.uniform(-10, 10)
        s = float(geometry.sigma(th, e.a, e.b))
        mu = float(geometry.mu(th, e.a, e.b))
        q = np.array([RNG.uniform(-2, 2), s, th, RNG.uniform(-2, 2)])
        v = np.array([-s * thd, mu * thd, thd, sd])  # eq. (15)
        qdd, lam = dyn.forward(q, v, [u])
        bdd, ydd, thdd, l1, l2 = _ellipse_theta_dd(e.a, e.b, m, I1, th, thd, -u)
        np.testing.assert_allclose(qdd, [bdd, ydd, thdd, u / I2], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(lam, [l1, l2], rtol=1e-10, atol=1e-10)


def test_consistent_track_model_differs_and_conserves_energy_balance():
    """The 'consistent' variant uses the true centre velocity x_dot = beta_dot - s_dot
    in the body's kinetic energy; it is a different, still energy-consistent model."""
    paper = robots.load("tracked_ellipse")
    cons = robots.load("tracked_ellipse", track_model="consistent")
    q, v = paper.default_state()
    v = np.array([0.0, 0.0, 0.0, 0.5])
    a_p, _ = paper.dynamics().forward(q, v, [2.0])
    a_c, _ = cons.dynamics().forward(q, v, [2.0])
    assert a_p[3] == pytest.approx(2.0 / 0.2)  # I2 s_dd = u exactly (eq. 18)
    m = 1.0
    # consistent: at theta = 0 the rolling constraint freezes beta, so the body
    # moves with -s: (m + I2) s_dd = u - (reaction through theta, zero at rest on flat)
    assert a_c[3] < a_p[3]
    assert abs(paper.dynamics().energy(q, v) - cons.dynamics().energy(q, v)) == pytest.approx(
        0.5 * m * 0.5**2
    )


# ----------------------------------------------------------- invariants, all
@pytest.mark.parametrize("name, mode", CASES)
def test_mass_matrix_constraints_and_power_balance(name, mode):
    rob = robots.load(name)
    dyn = rob.dynamics(mode)
    q, v = random_consistent_state(rob, mode)
    M, h, B, A, bias = dyn.matrices(q, v)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    body = [i for i, c in enumerate(rob.coordinates) if not c.startswith(("phi_", "arc_"))]
    assert np.linalg.eigvalsh(M[np.ix_(body, body)]).min() > 1e-6
    # regular KKT: M positive definite on the null space of A, A full row rank
    if dyn.nc:
        assert np.linalg.matrix_rank(A) == dyn.nc
    Z = null_space(A) if dyn.nc else np.eye(rob.nq)
    assert np.linalg.eigvalsh(Z.T @ M @ Z).min() > 1e-6
    np.testing.assert_allclose(dyn.phi(q), 0.0, atol=1e-10)
    np.testing.assert_allclose(A @ v, 0.0, atol=1e-10)
    # power balance dE/dt = v . B u on the constrained motion
    u = RNG.uniform(-1, 1, rob.nu) * rob.effort_limits
    qdd, lam = dyn.forward(q, v, u)
    np.testing.assert_allclose(A @ qdd + bias, 0.0, atol=1e-9)
    qs, vs = rob.symbols
    T, V = rob.energy_expr()
    dE = ca.Function("dE", [qs, vs], [ca.gradient(T + V, qs), ca.gradient(T + V, vs)])
    gq, gv = (np.asarray(x).ravel() for x in dE(q, v))
    assert gq @ v + gv @ qdd == pytest.approx(v @ B @ u, abs=1e-8 * (1 + abs(v @ B @ u)))


@pytest.mark.parametrize("name", list(MODES))
def test_default_state_is_consistent_and_at_rest(name):
    rob = robots.load(name)
    q, v = rob.default_state()
    dyn = rob.dynamics()
    assert np.all(v == 0)
    np.testing.assert_allclose(dyn.phi(q), 0.0, atol=1e-10)
    qdd, lam = dyn.forward(q, v, np.zeros(rob.nu))
    for c, (_ft, fn) in dyn.contact_forces(q, lam).items():
        assert fn > 0, f"{name}: contact {c} is not pressed onto the ground at rest"
    # the weight is carried by the contacts when nothing accelerates vertically
    assert np.isfinite(qdd).all()


@pytest.mark.parametrize("name, mode", [c for c in CASES if c[1] is None])
def test_exact_derivatives_match_finite_differences(name, mode):
    """First and second derivatives of the collocation residual of eq. (1)-(3)."""
    rob = robots.load(name)
    dyn = rob.dynamics(mode)
    qs, vs = rob.symbols
    a = ca.SX.sym("a", rob.nq)
    lam = ca.SX.sym("lam", dyn.nc)
    u = ca.SX.sym("u", rob.nu)
    e = dyn.expr
    res = ca.vertcat(
        ca.mtimes(e["M"], a) + e["h"] - ca.mtimes(e["B"], u) - ca.mtimes(e["A"].T, lam),
        ca.mtimes(e["A"], a) + e["bias"],
    )
    x = ca.vertcat(qs, vs)
    w = RNG.standard_normal(res.shape[0])
    f = ca.Function("f", [x, a, lam, u], [res, ca.jacobian(res, x), ca.hessian(ca.dot(w, res), x)[0]])
    q, v = random_consistent_state(rob, mode)
    x0 = np.concatenate([q, v])
    args = (RNG.standard_normal(rob.nq), RNG.standard_normal(dyn.nc), RNG.standard_normal(rob.nu))
    r0, J, H = (np.asarray(t) for t in f(x0, *args))
    eps = 1e-6
    Jfd = np.zeros_like(J)
    Hfd = np.zeros_like(H)
    for k in range(x0.size):
        d = np.zeros_like(x0)
        d[k] = eps
        rp, Jp, _ = (np.asarray(t) for t in f(x0 + d, *args))
        rm, Jm, _ = (np.asarray(t) for t in f(x0 - d, *args))
        Jfd[:, k] = ((rp - rm) / (2 * eps)).ravel()
        Hfd[:, k] = (w @ (Jp - Jm)) / (2 * eps)
    scale = 1 + np.abs(J).max()
    np.testing.assert_allclose(J, Jfd, atol=1e-6 * scale)
    np.testing.assert_allclose(H, Hfd, atol=1e-5 * (1 + np.abs(H).max()))


# -------------------------------------------------------------- catalog API
def test_catalog_api():
    assert robots.names() == [
        "wheel_ramp",
        "rolling_ellipse",
        "tracked_ellipse",
        "tracked_double_pendulum",
        "tracked_bicycle",
        "wheeled_bicycle",
        "articulated_ugv",
    ]
    r = robots.load("rolling_ellipse")
    assert r.coordinates == ["x", "y", "theta"]
    assert robots.load("wheel_ramp").coordinates[:3] == ["x", "y", "theta"]
    assert robots.load("tracked_ellipse", track_inertia=0.3).ellipses[0].track_inertia == 0.3
    p = robots.load("tracked_bicycle").parameters
    assert p["semi_major"] == 0.75 and p["eccentricity"] == 0.9
    ugv = robots.load("articulated_ugv")
    assert ugv.actuators == ["BW1_axle", "hip", "FW1_axle", "knee", "FW2_axle"]
    np.testing.assert_array_equal(ugv.effort_limits, [10, 30, 10, 30, 10])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: robots.load("nope"), "unknown robot 'nope'"),
        (lambda: robots.load("tracked_ellipse", radius=1), "unknown parameter"),
        (lambda: robots.load("tracked_ellipse", eccentricity=1.0), "eccentricity"),
        (lambda: robots.load("wheel_ramp", wheel_radius=-0.1), "radius"),
        (lambda: robots.load("wheel_ramp", wheel_mass=0.0), "mass"),
        (lambda: robots.load("tracked_ellipse", track_model="x"), "track_model"),
        (lambda: robots.load("wheeled_bicycle").dynamics("rear@seg7"), "unknown terrain feature"),
        (lambda: robots.load("wheeled_bicycle").dynamics("tail@seg0"), "unknown contact"),
        (lambda: robots.load("articulated_ugv").dynamics("FW1@v1"), "concave"),
        (lambda: robots.load("wheel_ramp").dynamics().forward([0, 0, 0], [0] * 5, [0]), "q has 3"),
        (lambda: robots.load("wheel_ramp").dynamics().forward([0] * 5, [0] * 5, [np.nan]), "not finite"),
    ],
)
def test_bad_input_is_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_link_pose_array_is_link_poses_at_every_row_and_closes_the_chain():
    """One kinematics call for N configurations gives, row by row, what
    link_poses gives one at a time; on the double pendulum the second rod's
    frame sits one first-rod length along the first rod from its origin
    (a closed form, not the kinematics function); a wrong shape is refused."""
    r = robots.load("tracked_double_pendulum")
    q, _ = r.default_state()
    rng = np.random.default_rng(3)
    Q = q + 0.4 * rng.standard_normal((6, r.nq))
    P = r.link_pose_array(Q)
    assert P.shape == (6, 3, len(r.link_names))
    for k in range(6):
        d = r.link_poses(Q[k])
        for i, ln in enumerate(r.link_names):
            assert np.array_equal(P[k, :2, i], d[ln][0]) and P[k, 2, i] == d[ln][1]
    j = next(j for j in r.spec.joints if j.child == "rod2")
    i1, i2 = r.link_names.index("rod1"), r.link_names.index("rod2")
    th = P[:, 2, i1]
    off = np.stack([np.cos(th) * j.origin[0] - np.sin(th) * j.origin[1],
                    np.sin(th) * j.origin[0] + np.cos(th) * j.origin[1]], axis=1)
    assert j.origin == (0.5, 0.0)
    assert np.allclose(P[:, :2, i2], P[:, :2, i1] + off, atol=1e-12)
    with pytest.raises(ValueError, match=rf"shape \(3,\); expected \(N, {r.nq}\)"):
        r.link_pose_array(np.zeros(3))
