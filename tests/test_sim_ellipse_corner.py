"""An ellipse driven into a concave corner (a ramp's foot, a step face).

These used to crash with a bare StopIteration from sim/wedge.py (the wedge assumed a
wheel). An ellipse rolling on segment A that touches its concave neighbour B now takes
the same plastic impact into the wedge as a wheel (A no-slip, B a frictionless normal
contact, B's gap the ellipse's support depth along B's normal), or, where that impact
pulls on A, is released from A onto B. The checks come from the physics, not from the
simulator: the energy balance of every control step (plastic impacts only remove
energy; between events the energy changes by the input's work, u . B^T (q1 - q0) for
a zero-order hold on constant-B coordinates, up to the integration error), and in the
wedge both gaps (closed form) at zero. Where the model has no consistent mode (an
ellipse pushed against a corner with neither wedge consistent, or rolling onto a
convex corner), the rollout ends with a named failure, not an exception.
"""

import math

import numpy as np

from trackleg_gym import robots, sim, terrain


def _step_energy(r, ter, tr):
    """Per step: (t, energy change minus input work, whether an event happened in the step)."""
    out = []
    for k in range(len(tr.u)):
        e0 = r.dynamics(tr.mode[k], ter).energy(tr.q[k], tr.v[k])
        e1 = r.dynamics(tr.mode[k + 1], ter).energy(tr.q[k + 1], tr.v[k + 1])
        work = float(tr.u[k] @ (r.B.T @ (tr.q[k + 1] - tr.q[k])))
        ev = any(tr.t[k] < e.time <= tr.t[k + 1] + 1e-12 for e in tr.events)
        out.append((float(tr.t[k]), e1 - e0 - work, ev, e0))
    return out


def _gap(r, q, seg) -> float:
    """The ellipse's distance to a segment's line minus its support depth (closed form)."""
    el = r.ellipses[0]
    c, th = r.link_poses(q)[el.link]
    n = np.asarray(seg.normal_vec, float)
    e1 = n[0] * math.cos(th) + n[1] * math.sin(th)
    e2 = -n[0] * math.sin(th) + n[1] * math.cos(th)
    return float(n @ (np.asarray(c, float) - np.asarray(seg.start, float))) - math.sqrt(
        el.a**2 * e1**2 + el.b**2 * e2**2)


def test_rolling_ellipse_into_ramp_foot():
    """The issue's case: no exception, the corner passed (released onto the ramp), no energy gained."""
    r = robots.load("rolling_ellipse")
    ter = terrain.polyline([(-5, 0), (1, 0), (5, 1.456)])
    tr = sim.rollout(r, *r.default_state(), controls=[-3.0], dt=0.05, duration=4, terrain=ter)
    assert tr.failure is None
    first = tr.events[0]
    assert (first.kind, first.feature, first.previous) == ("touch-down", "seg1", "seg0")
    bal = _step_energy(r, ter, tr)
    for t, gain, ev, e0 in bal:
        assert gain <= 2e-5 * (1.0 + abs(e0)), (t, gain)
        if not ev:  # no event: the energy balance holds to the integration error
            assert abs(gain) <= 2e-5 * (1.0 + abs(e0)), (t, gain)
    corner = next(g for t, g, ev, _ in bal if t < first.time <= t + 0.05)
    assert corner < -1e-3  # the plastic impact at the foot dissipates


def test_tracked_ellipse_wedged_against_steep_ramp():
    """A tracked ellipse driven slowly into a 79 deg ramp: the impact into the wedge (no-slip
    on the ramp, normal contact with the ground) holds it against both faces, both gaps at
    zero; no energy is gained. Pushed back out of the corner, the model has no consistent
    mode (neither wedge, nor either face alone): the rollout ends with the named corner
    failure, not an exception."""
    r = robots.load("tracked_ellipse")
    ter = terrain.polyline([(-5, 0), (1, 0), (1.3, 1.5), (5, 1.5)])
    tr = sim.rollout(r, *r.default_state(), controls=[-0.5], dt=0.05, duration=4, terrain=ter)
    assert tr.failure is not None and "concave corner v1" in tr.failure
    t_in = next(e.time for e in tr.events if e.kind == "touch-down" and e.feature == "seg1")
    wedged = [k for k in range(len(tr.t)) if t_in + 0.01 < tr.t[k] < 1.5]
    assert len(wedged) >= 10
    for k in wedged:
        assert abs(_gap(r, tr.q[k], ter.segments[0])) < 1e-9
        assert abs(_gap(r, tr.q[k], ter.segments[1])) < 1e-9
    for t, gain, _, e0 in _step_energy(r, ter, tr):
        assert gain <= 1e-8 * (1.0 + abs(e0)), (t, gain)


def test_rolling_ellipse_up_a_step_face_ends_with_named_failure():
    """Rolled onto a vertical step face, the ellipse reaches the face's convex top corner,
    which an ellipse contact cannot carry: the named terrain failure."""
    r = robots.load("rolling_ellipse")
    ter = terrain.polyline([(-5, 0), (1, 0), (1.0001, 0.6), (5, 0.6)])
    tr = sim.rollout(r, *r.default_state(), controls=[-3.0], dt=0.05, duration=4, terrain=ter)
    assert tr.failure is not None and "ran off the modelled terrain at the end of feature 'seg1'" in tr.failure
    assert any(e.kind == "touch-down" and e.feature == "seg1" and e.previous == "seg0" for e in tr.events)
    for t, gain, _, e0 in _step_energy(r, ter, tr):
        assert gain <= 2e-5 * (1.0 + abs(e0)), (t, gain)
