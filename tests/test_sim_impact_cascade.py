"""Three wheels meeting flat ground within one instant under violent inputs.

State met by the raw simulator of ArticulatedUGV-v0 (dt = 0.05 s, 5 sub-steps)
under seeded uniform random inputs within the effort limits
(``benchmarks/random_actions.py --only-sim --seed 2000 --steps 400``, episode
48, step 106; joint rates up to 320 rad/s): in flight, FW1 and BW1 touch down,
then FW2, with every plastic impact pulling on one of the other no-slip
contacts. Dropping each pulled contact left it approaching the ground again at
the same instant, whose touch-down pulled on another, and so on: "more than 32
contact events in one step (Zeno)". Now an impact takes a consistent active set
(impulses >= 0 on the kept contacts, the released ones separating) where one
exists, and a contact that touches the feature it has just left stays in
contact for the rest of the step (tensile if need be, as the simulator's
documented Painleve rule) instead of being released again by the next impact.
Checks from the physics: the end mode's constraints, every wheel on or above
the ground (closed-form distance of its centre to the ground line), and the
energy balance (plastic impacts cannot add energy; the work of a zero-order-
hold input on constant-B coordinates is u . B^T (q1 - q0)).
"""

import numpy as np
import pytest
from sim_checks import assert_batch_equals_single, assert_energy_not_gained

MODE = "flight"
Q = [-10.025710853480636, 0.011623482354928695, -19.259077765214666, 22.78751565358196, 45.1093204890443,
     -476.95097230627067, -42.075048302499184, 200.61020266417557, 7.680017396371588, 993.5177464960872,
     -0.3562775789413269, 1000.5533491225483, -3.0607457468503454, 994.1390914966706]
V = [-5.372115015776002, -1.598534251379691, 7.702237554903613, -99.40485318954345, -22.828998496778585,
     -321.57771140490325, 34.35820301824169, -11.894737599982506, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
U = [8.581189327055945, -15.90785509186319, -7.852702153915527, 10.593775205081354, -2.46863997215649]


@pytest.fixture(scope="module")
def ugv():
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    core = gym.make("TrackLeg/ArticulatedUGV-v0").unwrapped.core  # the env's robot and terrain
    return core.robot, core.sim


def test_simultaneous_touch_downs_settle(ugv):
    r, s = ugv
    st0 = s.initial_state(Q, V, MODE)
    st1, info = s.step(st0, np.array(U))
    assert info.failure is None, info.failure
    assert len(info.events) < 16
    assert abs(st1.t - (st0.t + s.dt)) < 1e-12
    dyn = r.dynamics(st1.mode)
    assert np.abs(dyn.phi(st1.q)).max() < 1e-9
    assert np.abs(dyn.A(st1.q) @ st1.v).max() < 1e-9
    # every wheel on or above the ground line y = 0 (the UGV starts on seg0, the flat part at x < 2)
    poses = r.link_poses(st1.q)
    for w in r.wheels:
        c = np.asarray(poses[w.link][0], float)
        assert c[0] < 2.0 - w.radius
        assert c[1] - w.radius > -1e-9, w.name
    print(f"{len(info.events)} events, end mode {st1.mode}")
    assert_energy_not_gained(r, st0, st1, U, rtol=1e-9)
    # the batched path (the lane kernel, batched root search and mode entries) too
    assert_batch_equals_single(s, Q, V, U, MODE, st1, qtol=1e-6, vtol=1e-4)


def test_held_contacts_are_the_tensile_ones(ugv):
    """A contact ends the step with a tensile normal force only if it was held:
    it touched down again on the feature an impact had released it from."""
    r, s = ugv
    st1, info = s.step(s.initial_state(Q, V, MODE), np.array(U))
    retouched = set()
    lifted = {}
    for e in info.events:
        if e.kind == "lift-off":
            lifted[e.contact] = e.feature
        elif e.kind == "touch-down" and lifted.get(e.contact) == e.feature:
            retouched.add(e.contact)
    tensile = {c for c, (_, fn) in info.contact_forces.items() if fn < 0}
    assert tensile <= retouched, (tensile, retouched)
