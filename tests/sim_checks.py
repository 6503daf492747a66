"""Checks shared by the simulator's saved-state regression tests
(``test_sim_wedge_zeno``, ``test_sim_impact_cascade``, ``test_sim_projection_retry``)."""

import numpy as np


def assert_energy_not_gained(robot, st0, st1, u, rtol: float) -> tuple[float, float, float]:
    """Energy after the step at most the energy before plus the input's work
    (plastic impacts and the velocity projection only remove energy; the work of a
    zero-order-hold input on constant-B coordinates is u . B^T (q1 - q0)).
    Returns (e0, e1, work)."""
    e0 = robot.dynamics(st0.mode).energy(st0.q, st0.v)
    e1 = robot.dynamics(st1.mode).energy(st1.q, st1.v)
    work = float(np.asarray(u, float) @ (robot.B.T @ (st1.q - st0.q)))
    print(f"energy {e0:.9f} -> {e1:.9f} J, input work {work:.9f} J, dissipated {e0 + work - e1:.3e} J")
    assert e1 <= e0 + work + rtol * (1.0 + abs(e0))
    return e0, e1, work


def assert_batch_equals_single(s, q, v, u, mode, st1, qtol: float, vtol: float, label=None, n: int = 16):
    """The batched step of ``n`` copies (the SIMD lane kernel and the batched event
    handling) completes, ends in the single step's mode and state ``st1`` to
    ``qtol`` / ``vtol`` (the lane kernel's rounding, amplified by events)."""
    Q2, V2, modes2, binfo = s.step_batch(np.tile(q, (n, 1)), np.tile(v, (n, 1)), np.tile(u, (n, 1)), mode)
    assert all(f is None for f in binfo.failure), (label, binfo.failure[0])
    assert all(m == st1.mode for m in modes2), label
    assert np.abs(Q2 - st1.q).max() < qtol and np.abs(V2 - st1.v).max() < vtol, label
