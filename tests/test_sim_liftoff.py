"""A wheel-leg robot lifts a wheel: the simulator releases the contact where its normal
force crosses zero. The reference is independent of the compiled step: scipy's DOP853
integrates the two-contact mode's forward dynamics (numpy KKT solve of the model), and
brentq finds the zero of the normal force on its dense output."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from trackleg_gym import robots, sim


def test_wheeled_bicycle_front_wheel_lift_off():
    r = robots.load("wheeled_bicycle")
    q0, v0 = r.default_state()
    u = np.zeros(r.nu)
    u[r.actuators.index("front_hip")] = 5.0
    traj = sim.rollout(r, q0, v0, u, dt=0.01, duration=0.4)
    assert traj.failure is None
    first = traj.events[0]
    assert (first.kind, first.contact, first.feature) == ("lift-off", "front", "seg0")

    dyn = r.dynamics()  # both wheels on seg0
    n = r.nq

    def rhs(t, x):
        qdd, _ = dyn.forward(x[:n], x[n:], u)
        return np.concatenate([x[n:], qdd])

    def normal(x):
        _, lam = dyn.forward(x[:n], x[n:], u)
        return dyn.contact_forces(x[:n], lam)["front"][1]

    sol = solve_ivp(rhs, (0.0, 0.4), np.concatenate([q0, v0]), method="DOP853", rtol=1e-12,
                    atol=1e-12, dense_output=True)
    ts = np.linspace(0.0, 0.4, 401)
    fn = np.array([normal(sol.sol(t)) for t in ts])
    k = int(np.argmax(fn < 0))
    assert k > 0 and fn[0] > 0
    t_ref = brentq(lambda t: normal(sol.sol(t)), ts[k - 1], ts[k], xtol=1e-14)
    print(f"front wheel lift-off: simulator {first.time:.12f} s, scipy DOP853 + brentq {t_ref:.12f} s")
    assert first.time == pytest.approx(t_ref, abs=1e-7)
    # before the event the simulator's normal force matches the reference and is compressive
    before = traj.t < first.time
    ref_fn = np.array([normal(sol.sol(t)) for t in traj.t[before]])
    i_front = r.contacts.index("front")
    weight = r.total_mass * 9.81
    assert np.abs(traj.contact_forces[before, i_front, 1] - ref_fn).max() < 1e-6 * weight
    assert (traj.contact_forces[before, i_front, 1] > 0).all()
    # afterwards, until it touches down again, the wheel is free and clear of the ground
    back = [e.time for e in traj.events if e.contact == "front" and e.kind == "touch-down"]
    after = (traj.t > first.time) & (traj.t < (back[0] if back else np.inf))
    assert after.sum() >= 3 and not traj.in_contact[after, i_front].any()
    wheel_y = np.array([r.link_poses(q)["front_wheel"][0][1] for q in traj.q[after]])
    assert (wheel_y > r.wheels[1].radius).all()
