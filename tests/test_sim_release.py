"""A held contact lets go at the instant release becomes consistent, whatever the
control period.

The tracked double pendulum under a constant drive of -2 N: its ellipse lifts off,
touches down again (plastic impact), and then its normal force is tensile while a
released ellipse would sink back at once (the free-flight gap acceleration is
negative; no-slip contacts can be inconsistent, cf. Painleve). The simulator holds
the contact and releases it where the free-flight gap acceleration crosses zero,
found inside the control step by the touch-down root search. The lift-off time must
not depend on dt (it used to be rounded up to the end of the control step in which
release first became consistent). All three runs use the same RK4 sub-step length
(1 ms), so their trajectories before the event agree to round-off and the comparison
isolates the event timing from the integration error.

The consistency at the found instant is checked independently of the compiled
functions: the free-flight gap acceleration from the numpy model (forward dynamics
of the flight mode, second central difference of the gap along q + v t + qdd t^2/2)
is ~0 at the lift-off state and negative at the last sample before it (held).
"""

import math

import numpy as np
import pytest

from trackleg_gym import robots, sim

DRIVE = [-2.0]
SUB = 0.001  # s, RK4 sub-step length of every run


def _held_lift_off(dt: float):
    r = robots.load("tracked_double_pendulum")
    s = sim.Simulator(r, dt=dt, substeps=round(dt / SUB))
    q0, v0 = r.default_state()
    tr = sim.rollout(r, q0, v0, controls=DRIVE, dt=dt, duration=1.6, simulator=s)
    assert tr.failure is None
    kinds = [(e.kind, e.contact) for e in tr.events]
    assert kinds[:3] == [("lift-off", "ellipse"), ("touch-down", "ellipse"), ("lift-off", "ellipse")]
    return r, tr, tr.events[2]


def _free_gap_acceleration(r, q, v, u) -> float:
    """Gap acceleration of the ellipse to the flat ground in flight, numpy model."""
    el = r.ellipses[0]
    qdd, _ = r.dynamics("flight").forward(q, v, np.asarray(u, float))

    def gap(qq):
        c, th = r.link_poses(qq)[el.link]
        return c[1] - math.sqrt(el.a**2 * math.sin(th) ** 2 + el.b**2 * math.cos(th) ** 2)

    h = 1e-4
    return (gap(q + v * h + 0.5 * qdd * h * h) - 2 * gap(q) + gap(q - v * h + 0.5 * qdd * h * h)) / h**2


def test_held_lift_off_time_does_not_depend_on_dt():
    times = {}
    for dt in (0.02, 0.005, 0.001):
        r, tr, lo = _held_lift_off(dt)
        times[dt] = lo.time
        # the contact was held, tensile, in the steps before the lift-off (so this lift-off is a release)
        k = int(np.searchsorted(tr.t, lo.time))
        assert tr.in_contact[k - 1, 0] and tr.contact_forces[k - 1, 0, 1] < 0
    print("held lift-off times:", times)
    spread = max(times.values()) - min(times.values())
    assert spread <= 1e-4
    # not on the coarse grid: found inside the 20 ms step
    assert min(abs(times[0.02] - 0.02 * round(times[0.02] / 0.02)), 1.0) > 1e-4


def test_release_instant_is_where_free_flight_gap_acceleration_crosses_zero():
    r, tr, lo = _held_lift_off(0.02)
    a_release = _free_gap_acceleration(r, lo.q, lo.v, DRIVE)
    # earlier on the held trajectory: the last sample before the release, stepped on in contact
    s = sim.Simulator(r, dt=0.002, substeps=2)
    k = int(np.searchsorted(tr.t, lo.time)) - 1
    st = s.initial_state(tr.q[k], tr.v[k], tr.mode[k], t=tr.t[k])
    while st.t < lo.time - 2.5e-3:
        st, info = s.step(st, DRIVE)
        assert not info.events
    a_before = _free_gap_acceleration(r, st.q, st.v, DRIVE)
    print(f"free-flight gap acceleration: {a_before:.4g} m/s^2 at {st.t:.5f} s (held), "
          f"{a_release:.3g} m/s^2 at the release {lo.time:.6f} s")
    assert a_before < -1e-3
    assert abs(a_release) < 1e-5 * 9.81


def test_batched_release_equals_single():
    r = robots.load("tracked_double_pendulum")
    dt = 0.02
    s = sim.Simulator(r, dt=dt, substeps=20)
    _, tr, lo = _held_lift_off(dt)
    k = int(np.searchsorted(tr.t, lo.time)) - 1  # the step in which it lets go
    st = s.initial_state(tr.q[k], tr.v[k], tr.mode[k])
    st1, info = s.step(st, DRIVE)
    assert [e.kind for e in info.events][:1] == ["lift-off"]
    assert info.events[0].time == pytest.approx(lo.time - tr.t[k], abs=1e-9)  # (the state starts at t = 0)
    N = 20  # enough rows for the batched (lock-step) path
    Q2, V2, modes2, infos = s.step_batch(np.tile(st.q, (N, 1)), np.tile(st.v, (N, 1)),
                                         np.tile(DRIVE, (N, 1)), [st.mode] * N)
    for i in range(N):
        assert infos.failure[i] is None
        assert [(e.kind, e.contact) for e in infos.events[i]] == [(e.kind, e.contact) for e in info.events]
        # (the batched compiled calls run on the SIMD lane kernel: equal to about 1e-13 relative)
        assert infos.events[i][0].time == pytest.approx(info.events[0].time, abs=1e-12)
        assert np.abs(Q2[i] - st1.q).max() < 1e-9 and np.abs(V2[i] - st1.v).max() < 1e-9
        assert modes2[i] == st1.mode
