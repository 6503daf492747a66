"""The simulator's speed paths decide as the plain computation does.

* The batched energy check takes the start energies of rows equal to the last
  batched step's end states from that step (a vector env steps on from them):
  they equal a fresh evaluation, also when some rows changed in between.
* The one event loop (``sim.advance.advance_rows``) gives a row the same
  result alone as inside a batch of rows in other modes with other events
  (one code path at two sizes).
"""

from __future__ import annotations

import numpy as np

from trackleg_gym import robots
from trackleg_gym.sim import Simulator


def _batch(r, s, n: int, seed: int):
    rng = np.random.default_rng(seed)
    q0, v0 = r.default_state()
    Q = np.tile(q0, (n, 1))
    V = np.tile(v0, (n, 1))
    U = rng.uniform(-1, 1, (n, r.nu)) * np.asarray(r.effort_limits, float)
    return Q, V, U


def test_batched_energy_start_reuses_the_last_end_states_exactly():
    r = robots.load("wheeled_bicycle")
    s = Simulator(r, dt=0.05)
    Q, V, U = _batch(r, s, 6, 0)
    Q2, V2, m2, info = s.step_batch(Q, V, U)
    chk = s._energy_check
    if chk is None:  # TRACKLEG_ENERGY_RTOL=0: no check, nothing cached
        assert getattr(s, "_energy_last_batch", None) is None
        return
    np.testing.assert_array_equal(chk.energy_start(s, Q2, V2), chk.energy_batch(Q2, V2))
    Q3, V3 = Q2.copy(), V2.copy()
    Q3[2] = Q[2]  # one row reset in between (as an autoreset does)
    V3[2] = V[2]
    V3[4, 0] += 0.5  # another changed
    E = chk.energy_start(s, Q3, V3)
    np.testing.assert_array_equal(E, chk.energy_batch(Q3, V3))
    # a different batch size: evaluated afresh
    np.testing.assert_array_equal(chk.energy_start(s, Q3[:3], V3[:3]), chk.energy_batch(Q3[:3], V3[:3]))


def test_a_row_alone_equals_the_row_in_a_mixed_event_batch():
    """Rows of the wheeled bicycle under random inputs, stepped until most have
    had events: each row stepped alone (a batch of one through the same loop)
    equals its row of the batch to the lane kernel's rounding, events and
    modes included."""
    r = robots.load("wheeled_bicycle")
    s = Simulator(r, dt=0.05)
    Q, V, U = _batch(r, s, 24, 1)
    modes = [s.mode(None)] * len(Q)
    rng = np.random.default_rng(2)
    n_events = 0
    for _ in range(12):
        U = rng.uniform(-1, 1, U.shape) * np.asarray(r.effort_limits, float)
        Q2, V2, m2, info = s.step_batch(Q, V, U, modes)
        for i in range(len(Q)):
            st1, inf1 = s.step(_state(Q[i], V[i], modes[i]), U[i])
            assert str(st1.mode) == str(m2[i])
            assert inf1.failure == info.failure[i]
            assert [(e.kind, e.contact, e.feature) for e in inf1.events] == \
                [(e.kind, e.contact, e.feature) for e in info.events[i]]
            np.testing.assert_allclose(st1.q, Q2[i], rtol=0, atol=1e-8)
            np.testing.assert_allclose(st1.v, V2[i], rtol=0, atol=1e-6)
            n_events += len(inf1.events)
        ok = [f is None for f in info.failure]
        Q, V, modes = Q2[ok], V2[ok], [m for m, o in zip(m2, ok) if o]
        U = U[ok]
    assert n_events > 10  # the batch went through events, in several modes


def _state(q, v, mode):
    from trackleg_gym.sim import SimState

    return SimState(0.0, q.copy(), v.copy(), mode)
