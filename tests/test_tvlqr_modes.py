"""TVLQR across contact switches: the state error in the plan mode's coordinates.

A wheel's contact coordinates are the contact angle from its feature's normal
and the arc length along its feature (``phi_<wheel>``, ``arc_<wheel>``). When
the env reaches a switch one control step before or after the plan (the front
wheel of the wheeled bicycle 2 mm short of the ramp while the plan is already
on it), the raw difference in ``arc_front`` is the front wheel's distance
along the flat, about 4 m, and the tracker saturated every actuator: 0 % of
100 held-out episodes. :func:`training.linearize.in_mode` expresses the env
state in the plan mode's contact coordinates, so the difference is the
physical one.
"""

from __future__ import annotations

import numpy as np

from trackleg_gym import robots


def _wedge_state():
    """The wheeled bicycle with its front wheel in the ramp's concave corner,
    touching the flat (its mode) and 1 mm short of the ramp."""
    robot = robots.load("wheeled_bicycle")
    terr = robot.terrain
    flat, ramp = terr.features["seg0"].segment, terr.features["seg1"].segment
    r = robot.parameters["wheel_radius"]
    # the wheel centre r above the flat and r + 1 mm from the ramp's line
    corner = np.asarray(ramp.start, float)
    nr = np.asarray(ramp.normal_vec, float)
    # centre c = (cx, r): nr . (c - corner) = r + 1e-3
    cx = corner[0] + (r + 1e-3 - nr[1] * (r - corner[1])) / nr[0]
    q, _ = robot.default_state()
    dyn0 = robot.dynamics("rear@seg0,front@seg0")
    front_centre = robot.link_poses(q)["front_wheel"][0]
    q = q.copy()
    q[robot.index("x")] += cx - front_centre[0]
    q, _ = dyn0.project(dyn0.init_contact_coordinates(q), np.zeros(robot.nq))
    return robot, q, flat, ramp, r


def test_in_mode_measures_the_arc_along_the_plan_modes_segment():
    from training.linearize import in_mode

    robot, q, flat, ramp, r = _wedge_state()
    v = np.zeros(robot.nq)
    v[robot.index("x")] = 0.3  # rolling forward
    dyn0 = robot.dynamics("rear@seg0,front@seg0")
    v = v - np.linalg.pinv(dyn0.A(q)) @ (dyn0.A(q) @ v)
    dyn1 = robot.dynamics("rear@seg0,front@seg1")
    q1, v1 = in_mode(dyn1, q, v)
    ia, ip = robot.index("arc_front"), robot.index("phi_front")
    # before: the arc along the flat, metres; after: along the ramp, near its start
    assert q[ia] > 3.0
    c = robot.link_poses(q)["front_wheel"][0]
    tr = np.asarray(ramp.tangent_vec, float)
    assert abs(q1[ia] - tr @ (c - np.asarray(ramp.start, float))) < 1e-12
    assert abs(q1[ia]) < 0.1
    # the contact point in the ramp's coordinates is the wheel point nearest
    # the ramp: its gap is the 1 mm left, not a metre-scale mismatch
    gap = np.atleast_1d(dyn1.phi(q1))
    assert np.max(np.abs(gap)) < 2e-3
    # body coordinates and velocities untouched
    body = [i for i, c_ in enumerate(robot.coordinates) if not c_.startswith(("phi_", "arc_"))]
    np.testing.assert_array_equal(q1[body], q[body])
    np.testing.assert_array_equal(v1[body], v[body])
    # the contact velocities satisfy the target mode's velocity constraints
    # as well as the body velocities allow (residual only from the 1 mm gap
    # geometry), and they equal the source mode's where the modes agree
    # (the rear wheel on the flat in both)
    assert np.linalg.norm(dyn1.A(q1) @ v1) < 0.05 * np.linalg.norm(v)
    irear = [robot.index("phi_rear"), robot.index("arc_rear")]
    np.testing.assert_allclose(q1[irear], q[irear], atol=1e-9)
    np.testing.assert_allclose(v1[irear], v[irear], atol=1e-9)
    # the contact angle is wrapped to a given sample's
    like = q1.copy()
    like[ip] += 4 * np.pi
    q2, _ = in_mode(dyn1, q, v, like=like)
    assert abs(q2[ip] - like[ip]) <= np.pi


def test_in_mode_is_the_identity_on_a_state_of_that_mode():
    from training.linearize import in_mode

    robot, q, *_ = _wedge_state()
    dyn0 = robot.dynamics("rear@seg0,front@seg0")
    v = np.random.default_rng(1).normal(size=robot.nq)
    v = v - np.linalg.pinv(dyn0.A(q)) @ (dyn0.A(q) @ v)
    q1, v1 = in_mode(dyn0, q, v, like=q)
    np.testing.assert_allclose(q1, q, atol=1e-9)
    np.testing.assert_allclose(v1, v, atol=1e-9)


def test_tvlqr_takes_the_wheeled_bicycle_over_both_ramp_switches():
    """Closed loop on a held-out start: the plan's three contact modes, the
    env reaching each switch within a control step of the plan. Fails on the
    raw coordinate error (all four actuators saturated at the first switch,
    the robot thrown off)."""
    from tracking_plans import planned_tracking

    from training.baselines import TVLQR

    p = planned_tracking("TrackLeg/WheeledBicycle-v0", 100001)
    tenv, core, res, plan = p.tenv, p.core, p.result, p.plan
    assert len(res.modes) == 3
    ctrl = TVLQR().bind(tenv, plan)
    modes, mismatched, worst, k = [], 0, 0.0, 0
    while True:
        _, _, term, trunc, info = tenv.step(ctrl.act(None))
        k += 1
        s = tenv.unwrapped.state
        modes.append(str(s["mode"]))
        mismatched += str(s["mode"]) != plan.modes[min(k, plan.steps)]
        base = core.robot.link_poses(s["q"])[core.robot.spec.base][0]
        ref_base = core.robot.link_poses(plan.q[min(k, plan.steps)])[core.robot.spec.base][0]
        worst = max(worst, float(np.linalg.norm(base - ref_base)))
        if term or trunc:
            break
    assert info["is_success"], (info.get("failure"), worst)
    # the env went through the plan's three modes, some steps out of phase
    # with it, and stayed within a few cm of the plan's base position
    for m in res.modes:
        assert str(m) in modes
    assert mismatched >= 1
    assert worst < 0.05, worst


def test_linearization_functions_go_with_their_dynamics():
    """training.linearize caches its CasADi functions per Dynamics object,
    weakly: a dropped Dynamics is freed with them (it kept every mode ever
    linearized alive)."""
    import gc
    import weakref

    from trackleg_gym.model.robot import Dynamics
    from training import linearize

    robot = robots.load("wheeled_bicycle")
    q, _ = robot.default_state()
    dyn = Dynamics(robot, robot.mode("rear@seg0,front@seg0"), robot.terrain)
    E = linearize.consistent_basis(dyn, q, np.zeros(robot.nq))
    assert E.shape[0] == 2 * robot.nq
    assert dyn in linearize._CACHE
    ref = weakref.ref(dyn)
    del dyn
    gc.collect()
    assert ref() is None
