"""A wheel pressed into a concave corner while another contact is loaded lightly.

State met under TVLQR tracking on WheeledBicycle-v0 (seed 100012, step 68): the
front wheel rolls on seg0 (flat) into the foot of the 15 deg ramp (x = 4 m, a
concave vertex) while the rear wheel carries almost no load. The plastic impact
into the wedge (front no-slip on seg1, normal contact with seg0) leaves the
rear wheel's normal impulse slightly tensile. This step used to end in "more
than 32 contact events in one step (Zeno)": the wedge was refused, the front
wheel alternated touch-downs on seg0 and seg1 while the rear wheel lifted off
and touched down between them. The checks come from the physics, not from the
simulator: the constraints of the end mode, the wheel's distances to both
segment lines (closed form), and the energy balance (a plastic impact cannot
add energy; the work of a zero-order-hold input on constant-B coordinates is
u . B^T (q1 - q0) exactly).
"""

import numpy as np
from sim_checks import assert_batch_equals_single, assert_energy_not_gained

from trackleg_gym import robots, sim

Q = [3.110586277777353, 1.0744847762379302, 0.025672934229096674, -0.36179674719698063, -9.208022553020156,
     0.09953515470923655, -10.84104947049403, 9.544146365988038, 1002.0969691844598, 10.715841381555695,
     1003.9602440858554]
V = [0.006978875256147757, 0.003380465959545173, -0.01058172318058084, 0.053460375461395634,
     -0.1734069463398363, 0.056157151171445575, -0.19010049721210617, 0.1305282940590215, 0.03915848821770645,
     0.14452506922124145, 0.043357520766372434]
U = [0.7591099664568901, -1.1291620880365372, -2.3508446663618088, 0.0947695691138506]
MODE = "rear@seg0,front@seg0"


def _gaps(r, q):
    """The front wheel centre's distance to the lines of seg0 and seg1, minus the radius."""
    w = next(w for w in r.wheels if w.name == "front")
    c = np.asarray(r.link_poses(q)[w.link][0], float)
    out = []
    for name in ("seg0", "seg1"):
        seg = r.terrain.features[name].segment
        out.append(float(np.asarray(seg.normal_vec) @ (c - np.asarray(seg.start))) - w.radius)
    return out, c


def test_wedge_at_ramp_foot_with_light_rear_contact_is_not_zeno():
    r = robots.load("wheeled_bicycle")
    s = sim.Simulator(r, dt=0.05, substeps=5)
    st0 = s.initial_state(Q, V, MODE)
    st1, info = s.step(st0, U)
    assert info.failure is None, info.failure
    assert len(info.events) < 32
    # the wheel went into the corner: a touch-down of the front wheel between seg0 and seg1 with
    # the rear wheel's lift-off at the same instant (the impact's active set)
    fr = [e for e in info.events if e.contact == "front" and e.kind == "touch-down" and e.previous in ("seg0", "seg1")]
    assert fr and {fr[0].feature, fr[0].previous} == {"seg0", "seg1"}
    # the front wheel ends in contact, at the corner, touching (not sinking into) both segments
    md = st1.mode.as_dict()
    assert md.get("front") in ("seg0", "seg1")
    (g0, g1), c = _gaps(r, st1.q)
    print(f"front wheel at x = {c[0]:.6f} m in mode {st1.mode}: gaps seg0 {g0:.3e} m, seg1 {g1:.3e} m; "
          f"{len(info.events)} events")
    assert min(g0, g1) > -1e-9 and max(g0, g1) < 1e-2 and abs(c[0] - 4.0) < 0.1
    dyn = r.dynamics(st1.mode)
    assert np.abs(dyn.phi(st1.q)).max() < 1e-9
    assert np.abs(dyn.A(st1.q) @ st1.v).max() < 1e-9
    assert_energy_not_gained(r, st0, st1, U, rtol=1e-9)
    # the batched path (the lane kernel and the batched mode entries) ends in the same mode and
    # state (to the lane kernel's rounding, amplified by the events at one instant)
    assert_batch_equals_single(s, Q, V, U, MODE, st1, qtol=1e-5, vtol=1e-4)
