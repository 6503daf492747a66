"""Simulator physics of the single-body ellipse robots against closed forms:
the rolling ellipse (paper Sec. II-C, eq. 6-10) and the tracked ellipse
(Sec. II-D, eq. 14-18, Fig. 7)."""

import numpy as np
import pytest
from scipy.special import ellipeinc

from trackleg_gym import robots, sim
from trackleg_gym.geometry import sigma


@pytest.fixture(scope="module")
def rolling():
    return robots.load("rolling_ellipse")


def _released(robot, theta0):
    a, b = robot.ellipses[0].a, robot.ellipses[0].b
    return np.array([0.0, float(sigma(theta0, a, b)), theta0]), np.zeros(3)


def test_rolling_ellipse_energy_height_and_elliptic_integral(rolling):
    """Released at rest from theta0 = 0.5 rad at the default step: energy constant to 1e-6 of
    the swing energy over 10 s, height = sigma(theta) to 1e-9, and x = -(E(theta) - E(theta0))
    with E the incomplete elliptic integral b * ellipeinc(theta, -(a^2 - b^2) / b^2)."""
    r = rolling
    a, b = r.ellipses[0].a, r.ellipses[0].b
    q0, v0 = _released(r, 0.5)
    traj = sim.rollout(r, q0, v0, None, dt=0.02, duration=10.0)
    assert traj.failure is None and traj.events == []
    assert traj.t[-1] == pytest.approx(10.0)
    dyn = r.dynamics()
    E = np.array([dyn.energy(q, v) for q, v in zip(traj.q, traj.v)])
    swing = E[0] - dyn.energy([0.0, b, 0.0], np.zeros(3))
    drift = np.abs(E - E[0]).max() / swing
    th = traj.q[:, 2]
    height_err = np.abs(traj.q[:, 1] - np.sqrt(a**2 * np.sin(th) ** 2 + b**2 * np.cos(th) ** 2)).max()
    m = -(a**2 - b**2) / b**2
    x_ref = -(b * ellipeinc(th, m) - b * ellipeinc(0.5, m))
    x_err = np.abs(traj.q[:, 0] - x_ref).max()
    print(f"rolling ellipse 10 s, dt 0.02: energy drift {drift:.2e} of swing, height err "
          f"{height_err:.2e} m, x err vs ellipeinc {x_err:.2e} m")
    assert drift <= 1e-6
    assert height_err <= 1e-9
    assert x_err <= 1e-6
    # it really rocks: reaches the mirror angle and comes back
    assert th.min() < -0.49 and th.max() == pytest.approx(0.5)
    # normal force: m g at the bottom of the swing would need the velocity; here just positive
    assert (traj.contact_forces[:, 0, 1] > 0).all() and traj.in_contact.all()


def test_rk4_convergence_order(rolling):
    """Halving the sub-step cuts the error by ~2^4 (classic RK4)."""
    r = rolling
    q0, v0 = _released(r, 0.8)
    ref = sim.rollout(r, q0, v0, None, dt=0.1, duration=1.0, substeps=32)
    errs = []
    for ns in (1, 2, 4):
        tr = sim.rollout(r, q0, v0, None, dt=0.1, duration=1.0, substeps=ns)
        errs.append(np.abs(tr.q[-1] - ref.q[-1]).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"errors at h = 0.1, 0.05, 0.025 s: {errs}; observed orders {orders}")
    assert np.all(orders > 3.5) and np.all(orders < 4.8)


def test_tracked_ellipse_track_momentum_and_counter_rotation():
    """Constant drive u: the track momentum I2 s_dot = u t exactly (eq. 17-18, the
    constraints do not involve s), and the body counter-rotates against the track's
    acceleration (theta_dot < 0 while s_ddot > 0, paper Fig. 7)."""
    r = robots.load("tracked_ellipse")
    I2 = r.tracks[0].track_inertia
    u = 1.0
    q0, v0 = r.default_state()
    traj = sim.rollout(r, q0, v0, [u], dt=0.02, duration=2.0)
    assert traj.failure is None and traj.events == []
    i_s, i_th = r.index("s"), r.index("theta")
    p = I2 * traj.v[:, i_s]
    err = np.abs(p - u * traj.t).max()
    print(f"tracked ellipse: max |I2 s_dot - u t| = {err:.2e} N s")
    assert err <= 1e-9 * u * traj.t[-1]
    early = traj.t <= 0.2
    assert (traj.v[early][1:, i_th] < 0).all()
    assert (np.diff(traj.v[early][:, i_s]) > 0).all()
    # the height constraint y = sigma(theta) holds throughout
    a, b = r.ellipses[0].a, r.ellipses[0].b
    th = traj.q[:, i_th]
    assert np.abs(traj.q[:, 1] - np.sqrt(a**2 * np.sin(th) ** 2 + b**2 * np.cos(th) ** 2)).max() < 1e-9
