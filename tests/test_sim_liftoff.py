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


def test_lift_off_and_immediate_retouch_stays_in_contact():
    """A state met under large random torques (fast joint motion, front wheel
    rolling on seg0 alone): releasing the front wheel lets it leave seg0 and
    touch it again within picoseconds, over and over (this step used to end in
    the "more than 32 contact events (Zeno)" failure). The wheel is kept in
    contact for the rest of the step: one lift-off, one touch-down at the same
    instant, the constraints of the end mode held to round-off, and the rollout
    goes on."""
    r = robots.load("wheeled_bicycle")
    s = sim.Simulator(r, dt=0.05)
    q = [0.022010358587614322, 1.0012279922722866, -0.1582441875346443, 0.1545964830123062, 2.519539516264516,
         -0.5959851539948363, 2.538036817484158, -0.05884966438923689, 999.2323450913536, -1.7838074759546776,
         1000.2148577061065]
    v = [-0.2529540650496024, -2.416170104681977, -4.030749499107448, 5.961354318801906, 44.86203652735746,
         -5.829857089035096, 31.455492446467627, 0.0, 0.0, -21.594885858325085, -6.478465757497525]
    u = [26.153994310308445, 5.419785443515783, 4.1944221949849085, 3.9758133459917566]
    st = s.initial_state(q, v, "front@seg0")
    st1, info = s.step(st, u)
    assert info.failure is None
    kinds = [(e.kind, e.contact, e.feature) for e in info.events]
    assert kinds == [("lift-off", "front", "seg0"), ("touch-down", "front", "seg0")]
    assert info.events[1].time - info.events[0].time <= 1e-6
    assert st1.mode.as_dict() == {"front": "seg0"}
    dyn = r.dynamics(st1.mode)
    assert np.abs(dyn.phi(st1.q)).max() < 1e-9 and np.abs(dyn.A(st1.q) @ st1.v).max() < 1e-9
    for _ in range(5):  # and on: no failure with the input off
        st1, info = s.step(st1, np.zeros(r.nu))
        assert info.failure is None
