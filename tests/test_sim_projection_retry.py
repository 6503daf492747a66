"""Steps whose end-of-step projection did not converge under violent random inputs.

Both states were met by the raw simulator of ArticulatedUGV-v0 (dt = 0.05 s,
5 sub-steps) under seeded uniform random inputs within the effort limits
(``benchmarks/random_actions.py --only-sim``: seed 0, episodes 41 and 57),
at joint rates of 100-300 rad/s. Both steps used to end in "constraint
projection did not converge" (|phi| = 1.0e-8 and 1.6e-6 after the projection's
two Gauss-Newton iterations): the RK4 error of a 10 ms sub-step at those rates
is more than the iterations remove. The simulator now retries such a call over
half its interval (then the rest). The checks come from the physics, not from
the simulator's own report: the end mode's constraints, the energy balance (a
plastic impact cannot add energy; the work of a zero-order-hold input on
constant-B coordinates is u . B^T (q1 - q0) exactly, up to the integration
error), and agreement with the same interval integrated in 8 control steps of
dt / 8 (an independent, finer integration of the same equations) where no
contact ends the step held tensile (the second case does: the touch-down's
impact leaves both contacts tensile, held for the rest of the control step by
the simulator's Painleve rule, which a finer control step releases sooner).
"""

import numpy as np
import pytest
from sim_checks import assert_batch_equals_single, assert_energy_not_gained

from trackleg_gym import sim

CASES = {
    "lift-off at 100 rad/s": dict(
        mode="FW2@seg0",
        q=[-5.550180122620214, 1.3459133407827586, 18.798834393326423, -44.78202888334325, -39.55578600864435,
           -55.68492407943262, 56.492157827993815, 27.21720568593445, -3.8800653102646967, 998.1487228567311,
           -6.1183492369971475, 995.248265937733, -7.97454046078896, 994.5211718849882],
        v=[2.239597028177604, -2.5370043661050197, 7.692250284600793, -47.12228803958403, -59.653678321726595,
           -64.10719843892068, 102.43728659756033, -55.389317131657585, 0.0, 0.0, 0.0, 0.0, 4.91345857122305,
           0.9826917142446099],
        u=[-7.661460267887348, -5.8057520304376435, -6.35319132511317, -13.115864857992502, -2.0067685918005296]),
    "touch-down at 300 rad/s": dict(
        mode="BW1@seg2",
        q=[51.74580658937562, 0.5426216660331936, 56.634014671442216, -939.365040042767, 59.05222912317906,
           -1527.1403291765876, -9.312566036107581, 1243.9360179769642, 20.363841960926525, 49.24762650789448,
           -0.7124618333426446, 49.43175286844302, -0.38154503715596305, 48.54440958147812],
        v=[26.240489550145472, 14.613364363437706, 29.333497878900932, -166.78715838052756, 42.51756985211379,
           -304.2255046050617, -87.72413181320287, -144.1278582900094, 137.45366050162664, 27.490732100325328,
           0.0, 0.0, 0.0, 0.0],
        u=[0.32867115166412164, -15.597029143511506, -9.959946616501679, -15.73763831317824, 1.5375757334207063]),
}


@pytest.fixture(scope="module")
def ugv():
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    env = gym.make("TrackLeg/ArticulatedUGV-v0")  # the env's robot and terrain
    core = env.unwrapped.core
    return core.robot, core.sim


@pytest.mark.parametrize("name", list(CASES))
def test_violent_step_completes_with_constraints_held(ugv, name):
    r, s = ugv
    c = CASES[name]
    u = np.array(c["u"])
    st0 = s.initial_state(c["q"], c["v"], c["mode"])
    st1, info = s.step(st0, u)
    assert info.failure is None, info.failure
    assert abs(st1.t - (st0.t + s.dt)) < 1e-12
    dyn = r.dynamics(st1.mode)
    ph = dyn.phi(st1.q)
    assert ph.size == 0 or np.abs(ph).max() < 1e-8
    assert np.abs(dyn.A(st1.q) @ st1.v).max() < 1e-8 * (1.0 + np.abs(st1.v).max())
    print(f"{name}: mode {st0.mode} -> {st1.mode}, events {[(e.kind, e.contact, e.feature) for e in info.events]}")
    assert_energy_not_gained(r, st0, st1, u, rtol=1e-6)
    if any(fn < 0 for _, fn in info.contact_forces.values()):
        # a contact held tensile for the rest of the step (its release would sink it back at once,
        # cf. Painleve; StepInfo's documented rule): a finer control step releases it earlier, so
        # the finer integration is no reference here
        assert name == "touch-down at 300 rad/s"
        return
    # a finer integration of the same interval (8 control steps of dt / 8) ends in the same mode, near
    fine = sim.Simulator(r, dt=s.dt / 8, substeps=5, terrain=s.terrain)
    sf = st0
    for _ in range(8):
        sf, fi = fine.step(sf, u)
        assert fi.failure is None, fi.failure
    body = [i for i, nm in enumerate(r.coordinates) if not nm.startswith(("phi_", "arc_"))]
    scale = 1.0 + np.abs(st0.v).max()
    dq = np.abs(sf.q - st1.q)[body].max()
    dv = np.abs(sf.v - st1.v)[body].max()
    print(f"  fine integration: mode {sf.mode}, |dq| {dq:.3e}, |dv| {dv:.3e} (max |v0| {scale - 1:.0f})")
    assert dq < 2e-3 * scale * s.dt
    assert dv < 2e-2 * scale


def test_violent_step_batched_completes(ugv):
    """The batched step (16 rows: the SIMD lane kernel, the rows handed over to the
    one-by-one retry) completes the same steps, to the lane kernel's rounding."""
    r, s = ugv
    for name, c in CASES.items():
        st1, _ = s.step(s.initial_state(c["q"], c["v"], c["mode"]), np.array(c["u"]))
        assert_batch_equals_single(s, c["q"], c["v"], c["u"], c["mode"], st1, qtol=1e-6, vtol=1e-4, label=name)
