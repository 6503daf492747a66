"""Simulator physics of a rolling wheel (paper Sec. II-B, eq. 4) against closed
forms and against pymunk as an independent engine: the 20 degree ramp, a drop
onto flat ground (touch-down time, plastic impact), the concave foot of the
ramp, and the convex edge of a 0.3 m step."""

import math

import numpy as np
import pytest

from trackleg_gym import robots, sim, terrain
from trackleg_gym.model import Robot
from trackleg_gym.model.robot import G
from trackleg_gym.model.spec import Link, RobotSpec, Wheel

ALPHA = math.radians(20.0)


def lone_wheel(radius=0.25, mass=1.0, terr=((-1.0, 0.0), (1.0, 0.0)), torque_limit=10.0) -> Robot:
    """A uniform disc wheel with a torque on its angle, q = [x, y, theta, phi, arc]."""
    spec = RobotSpec(name="lone_wheel", links=(Link("wheel", mass, 0.5 * mass * radius**2),),
                     wheels=(Wheel("wheel", "wheel", radius),), base="wheel",
                     base_torque_limit=torque_limit, terrain=tuple(terr),
                     default_mode=(("wheel", "seg0"),))
    return Robot(spec, {"y": radius})


def assert_constraints_held(robot, traj, terr=None, tol=1e-9):
    """phi(q) = 0 and A(q) v = 0 of each sample's own mode."""
    worst = 0.0
    for k in range(len(traj.t)):
        dyn = robot.dynamics(traj.mode[k], terr)
        ph = dyn.phi(traj.q[k])
        av = dyn.A(traj.q[k]) @ traj.v[k]
        worst = max(worst, np.abs(ph).max(initial=0.0), np.abs(av).max(initial=0.0))
    assert worst <= tol, worst
    return worst


def test_wheel_on_ramp_closed_form():
    """No torque: distance (1/3) g sin(alpha) t^2 to 1e-6 relative after 2 s; normal force
    m g cos(alpha) and friction (1/3) m g sin(alpha) up the slope."""
    r = robots.load("wheel_ramp", start_arc=6.0)
    q0, v0 = r.default_state()
    traj = sim.rollout(r, q0, v0, None, dt=0.02, duration=2.0)
    assert traj.failure is None and traj.events == [] and set(traj.mode) == {"wheel@seg1"}
    d = np.hypot(*(traj.q[:, :2] - traj.q[0, :2]).T)
    d_ref = G * math.sin(ALPHA) * traj.t**2 / 3.0
    rel = abs(d[-1] - d_ref[-1]) / d_ref[-1]
    print(f"ramp: distance after 2 s {d[-1]:.12f} m vs closed form {d_ref[-1]:.12f} m (rel {rel:.1e})")
    assert rel <= 1e-6
    assert np.abs(d - d_ref).max() <= 1e-6 * d_ref[-1]
    m = r.total_mass
    F = traj.contact_forces[:, 0]
    assert np.abs(F[:, 1] - m * G * math.cos(ALPHA)).max() <= 1e-9
    assert np.abs(F[:, 0] - m * G * math.sin(ALPHA) / 3.0).max() <= 1e-9
    assert_constraints_held(r, traj)


def _pymunk_ramp_distance(duration, hz=1000, iterations=50):
    import pymunk  # the `dev` extra, which CI installs
    space = pymunk.Space()
    space.gravity = (0.0, -G)
    space.iterations = iterations
    r, m, start = 0.25, 1.0, 6.0
    ramp = pymunk.Segment(space.static_body, (-20 * math.cos(ALPHA), -20 * math.sin(ALPHA)),
                          (20 * math.cos(ALPHA), 20 * math.sin(ALPHA)), 0.0)
    ramp.friction = 10.0
    body = pymunk.Body(m, pymunk.moment_for_circle(m, 0.0, r))
    body.position = (start * math.cos(ALPHA) - r * math.sin(ALPHA), start * math.sin(ALPHA) + r * math.cos(ALPHA))
    wheel = pymunk.Circle(body, r)
    wheel.friction = 10.0
    space.add(body, wheel, ramp)
    p0 = body.position
    for _ in range(round(duration * hz)):
        space.step(1.0 / hz)
    return (body.position - p0).length


def test_ramp_against_pymunk():
    """pymunk (independent engine, 1 kHz, high friction) against the closed form, and ours."""
    T = 2.0
    ref = G * math.sin(ALPHA) * T**2 / 3.0
    d_pm = _pymunk_ramp_distance(T)
    r = robots.load("wheel_ramp", start_arc=6.0)
    traj = sim.rollout(r, *r.default_state(), None, dt=0.02, duration=T)
    d_ours = float(np.hypot(*(traj.q[-1, :2] - traj.q[0, :2])))
    e_pm, e_ours = abs(d_pm - ref) / ref, abs(d_ours - ref) / ref
    print(f"wheel on the 20 deg ramp after {T} s: closed form {ref:.9f} m; pymunk {d_pm:.9f} m "
          f"(rel err {e_pm:.2e}); trackleg sim {d_ours:.9f} m (rel err {e_ours:.2e})")
    assert e_pm < 1e-2  # pymunk is a sound reference, within its soft-contact accuracy
    assert e_ours <= 1e-6
    assert e_ours < 1e-3 * e_pm


def test_drop_touchdown_time_and_plastic_impact():
    """A spinning wheel dropped from height h touches down at sqrt(2 h / g) and leaves the
    plastic impact with the velocity that conserves angular momentum about the contact
    point: omega+ = (I omega- - m r vx-) / (I + m r^2), vx+ = -r omega+, vy+ = 0."""
    rad, m, h = 0.25, 1.0, 0.2
    r = lone_wheel(rad, m)
    vx, om = 1.0, 3.0
    q0 = np.array([0.0, rad + h, 0.0, 0.0, 0.0])
    v0 = np.array([vx, 0.0, om, 0.0, 0.0])
    traj = sim.rollout(r, q0, v0, None, dt=0.02, duration=0.5, mode="flight")
    assert traj.failure is None
    assert [(e.kind, e.feature) for e in traj.events] == [("touch-down", "seg0")]
    t_ref = math.sqrt(2 * h / G)
    print(f"drop: touch-down at {traj.events[0].time:.15f} s, closed form {t_ref:.15f} s")
    assert traj.events[0].time == pytest.approx(t_ref, abs=1e-10)
    I = 0.5 * m * rad**2
    om_p = (I * om - m * rad * vx) / (I + m * rad**2)
    after = traj.t > traj.events[0].time
    assert np.abs(traj.v[after, 2] - om_p).max() <= 1e-9
    assert np.abs(traj.v[after, 0] + rad * om_p).max() <= 1e-9
    assert np.abs(traj.v[after, 1]).max() <= 1e-9
    assert traj.mode[0] == "flight" and traj.mode[-1] == "wheel@seg0"
    # in flight: free fall, spin kept
    before = traj.t < traj.events[0].time
    assert np.abs(traj.q[before, 1] - (rad + h - 0.5 * G * traj.t[before] ** 2)).max() <= 1e-12
    assert_constraints_held(r, traj)


def test_ramp_foot_concave_corner():
    """Rolling down the ramp, the wheel touches the flat (seg0) when its contact arc on the
    ramp is r tan(alpha/2) (closed-form time), leaves the impact at
    V+ = V (I + m r^2 cos alpha) / (I + m r^2) and rolls on with constraints held."""
    r = robots.load("wheel_ramp", start_arc=0.5)
    rad, m = 0.25, 1.0
    traj = sim.rollout(r, *r.default_state(), None, dt=0.02, duration=1.2)
    assert traj.failure is None
    assert [(e.kind, e.contact, e.feature, e.previous) for e in traj.events] == [
        ("touch-down", "wheel", "seg0", "seg1")]
    dist = 0.5 - rad * math.tan(ALPHA / 2)
    a = G * math.sin(ALPHA) / 1.5
    t_ref = math.sqrt(2 * dist / a)
    assert traj.events[0].time == pytest.approx(t_ref, abs=1e-9)
    V = a * t_ref
    I = 0.5 * m * rad**2
    Vp = V * (I + m * rad**2 * math.cos(ALPHA)) / (I + m * rad**2)
    after = traj.t > traj.events[0].time
    assert np.abs(traj.v[after, 0] + Vp).max() <= 1e-8
    assert np.abs(traj.q[after, 1] - rad).max() <= 1e-12
    assert_constraints_held(r, traj)


STEP = terrain.step(0.3, 2.0)


def _on_flat(r, x, speed):
    rad = r.wheels[0].radius
    return sim.project_state(r, [x, rad, 0.0, 0.0, 0.0], [speed, 0.0, -speed / rad, 0.0, 0.0],
                             "wheel@seg0", STEP)


def test_step_edge_impact_time_and_energy():
    """A wheel of radius 0.5 rolling at V into the 0.3 m step hits the convex edge (v2) at the
    closed-form time; the plastic impact leaves omega+ = -(I / r + m (r - h)) V / (I + m r^2)
    about the edge, and the pivot then conserves energy (no torque)."""
    rad, m, hgt, V, x0 = 0.5, 1.0, 0.3, 2.0, 1.0
    r = lone_wheel(rad, m, STEP.points)
    q0, v0 = _on_flat(r, x0, V)
    s = sim.Simulator(r, terrain=STEP, dt=0.01)
    traj = sim.rollout(r, q0, v0, None, simulator=s, duration=0.5)
    assert traj.failure is None
    ev = traj.events[0]
    assert (ev.kind, ev.feature, ev.previous) == ("touch-down", "v2", "seg0")
    d = math.sqrt(rad**2 - (rad - hgt) ** 2)
    assert ev.time == pytest.approx((2.0 - d - x0) / V, abs=1e-10)
    I = 0.5 * m * rad**2
    om_p = -(I / rad + m * (rad - hgt)) * V / (I + m * rad**2)
    E_after = 0.5 * (I + m * rad**2) * om_p**2 + m * G * rad
    dyn = r.dynamics("wheel@v2", STEP)
    pivot = [k for k in range(len(traj.t)) if traj.mode[k] == "wheel@v2"]
    assert len(pivot) >= 5
    E = np.array([dyn.energy(traj.q[k], traj.v[k]) for k in pivot])
    print(f"step edge: impact at {ev.time:.12f} s; pivot energy {E.min():.10f}..{E.max():.10f} J, "
          f"closed form {E_after:.10f} J")
    assert np.abs(E - E_after).max() <= 1e-8 * E_after  # RK4, 10 ms sub-steps
    assert_constraints_held(r, traj, STEP)


def test_driven_over_the_step():
    """Driven by a constant torque, the wheel passes the 0.3 m step (edge impact, over the
    edge) onto the upper level with every sample's constraints held."""
    r = lone_wheel(0.5, 1.0, STEP.points)
    q0, v0 = _on_flat(r, 1.0, 1.0)
    traj = sim.rollout(r, q0, v0, [-6.0], dt=0.01, duration=1.5, terrain=STEP)
    assert traj.failure is None
    kinds = [(e.kind, e.feature) for e in traj.events]
    print("over the step:", kinds)
    assert kinds[0] == ("touch-down", "v2")
    assert traj.mode[-1] == "wheel@seg2"
    assert traj.q[-1, 0] > 2.5 and abs(traj.q[-1, 1] - 0.8) < 1e-9
    assert_constraints_held(r, traj, STEP)


def test_pivot_over_edge_lifts_off_where_normal_force_vanishes():
    """A wheel crossing a convex edge by pivoting (no torque) lifts off where the normal
    force m g cos(phi) - m r omega^2 vanishes: with energy conservation about the edge,
    cos(phi*) = (3 r omega0^2 / g + 4) / 7 (phi from the vertical, uniform disc)."""
    rad, m = 0.25, 1.0
    # a flat top ending at a convex edge, then a drop: polyline (-1, 0) (0, 0) (0.01, -1)
    terr = terrain.polyline([(-1.0, 0.0), (0.0, 0.0), (0.001, -2.0)])
    r = lone_wheel(rad, m, terr.points)
    V = 0.6
    q0, v0 = sim.project_state(r, [-0.5, rad, 0.0, 0.0, 0.0], [V, 0.0, -V / rad, 0.0, 0.0], "wheel@seg0", terr)
    traj = sim.rollout(r, q0, v0, None, dt=0.01, duration=1.5, terrain=terr)
    assert traj.failure is None
    kinds = [(e.kind, e.feature) for e in traj.events]
    assert kinds[:2] == [("feature-change", "v1"), ("lift-off", "v1")], kinds
    omega0 = V / rad
    cos_ref = (3 * rad * omega0**2 / G + 4) / 7
    c = traj.events[1].q[:2]  # wheel centre at lift-off; the edge is at the origin
    cos_sim = c[1] / np.hypot(*c)
    print(f"edge lift-off: cos(phi*) sim {cos_sim:.10f}, closed form {cos_ref:.10f}")
    assert cos_sim == pytest.approx(cos_ref, abs=1e-7)  # RK4, 10 ms sub-steps
    assert_constraints_held(r, traj, terr)


def test_wheel_wedged_in_the_ramp_foot_statics():
    """Pushed into the concave foot of the ramp with a torque below m g r sin(alpha), the
    wheel comes to rest wedged in the corner with the closed-form statics of the wedge model
    (no-slip on one segment, frictionless normal contact on the other). Above that torque
    it climbs out."""
    r = robots.load("wheel_ramp")
    rad, m = 0.25, 1.0
    x_c = -rad * math.tan(ALPHA / 2)  # centre x when touching both segments
    q0, v0 = sim.project_state(r, [x_c - 0.001, rad, 0, 0, 0], [0.0, 0, 0, 0, 0], "wheel@seg0")
    tau = -0.5
    assert abs(tau) < m * G * rad * math.sin(ALPHA)
    traj = sim.rollout(r, q0, v0, [tau], dt=0.02, duration=3.0, mode="wheel@seg0")
    assert traj.failure is None
    kinds = {(e.kind, e.feature) for e in traj.events}
    assert ("touch-down", "seg1") in kinds
    last = slice(-10, None)
    assert np.abs(traj.v[last]).max() < 1e-9
    assert np.abs(traj.q[last, 0] - x_c).max() < 1e-9 and np.abs(traj.q[last, 1] - rad).max() < 1e-12
    # statics: the no-slip segment A carries the friction T = -tau / r; the other, B, is
    # frictionless in the wedge model (the split is indeterminate with friction on both)
    T = -tau / rad
    ft, fn = traj.contact_forces[-1, 0]
    if traj.mode[-1] == "wheel@seg0":  # rolling contact on the flat, the ramp pushes normally
        fn_ref = m * G - T / math.tan(ALPHA)
    else:  # rolling contact on the ramp, the flat pushes up
        assert traj.mode[-1] == "wheel@seg1"
        fn_ref = T / math.tan(ALPHA)
    print(f"wedged ({traj.mode[-1]}): friction {ft:.9f} N (closed form {T:.9f}), normal {fn:.9f} N "
          f"(closed form {fn_ref:.9f})")
    assert ft == pytest.approx(T, abs=1e-8)
    assert fn == pytest.approx(fn_ref, abs=1e-8)
    assert_constraints_held(r, traj)
    # a torque above m g r sin(alpha) drives it out of the corner and up the ramp
    st = sim.Simulator(r, dt=0.02)
    s0 = st.initial_state(traj.q[-1], traj.v[-1], traj.mode[-1])
    out = sim.rollout(r, s0.q, s0.v, [-1.2], simulator=st, duration=1.0, mode=s0.mode)
    assert out.failure is None and out.mode[-1] == "wheel@seg1"
    assert out.q[-1, 0] > 0.2 and out.v[-1, 0] > 0
