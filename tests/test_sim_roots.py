"""The event-crossing search runs compiled (the step library's ``tl_root``) and in
Python (an event value computed from the output, the casadi backend): the two are the
same Illinois iteration in the same arithmetic order, so they must agree bit for bit,
single and batched."""

import operator

import numpy as np
import pytest

from trackleg_gym import robots, sim
from trackleg_gym.sim import compiled
from trackleg_gym.sim.roots import find_crossing

pytestmark = pytest.mark.skipif(compiled._compiler() is None, reason="needs a C compiler (the compiled search)")


def _setup():
    r = robots.load("rolling_ellipse")
    s = sim.Simulator(r, dt=0.05, backend="c")  # (compiled at once, not on demand)
    q, v = r.default_state()
    q = q.copy()
    q[0] = 0.002  # x, m: rolling left through x = 0 within a sub-step
    v = np.zeros(r.nq)
    v[2] = 2.0  # theta rate (rad/s): rolls towards -x
    q, v = sim.project_state(r, q, v)
    fn = s.mode_step().sub_fn()
    assert fn.has_crossing
    return r, fn, np.concatenate([q, v, np.zeros(r.nu), [0.0]])


def test_compiled_crossing_equals_python():
    r, fn, x = _setup()
    h = 0.01
    y1 = fn(np.concatenate([x[:-1], [h]]))
    fa, fb = float(x[0]), float(y1[0])
    assert fa > 0 > fb  # the bracket: x crosses zero inside the sub-step
    for g in (1e-3, 1e-8, 1e-14):
        par = (h, 1, fa, fb, g, 0.05, 0)
        tc, yc = fn.crossing(x.copy(), par)
        tp, yp = find_crossing(fn, x.copy(), par, operator.itemgetter(0))
        print(f"g = {g:g}: compiled tau {tc!r}, python {tp!r}")
        assert tc == tp and np.array_equal(yc, yp)
        assert 0 < tc < h and yc[0] <= g
    # batched (OpenMP over rows), rows with different brackets and an immediate one (j = 0)
    P = np.array([(h, 1, fa, fb, g, 0.05, 0) for g in (1e-3, 1e-8, 1e-14)] + [(h, 0, 0.0, fa, 1e-8, 0.05, 0)])
    X = np.tile(x, (len(P), 1))
    tau, Y, fin = fn.crossing_batch(X, P)
    assert fin.all()
    for k in range(len(P)):
        tk, yk = find_crossing(fn, x.copy(), tuple(P[k]), operator.itemgetter(0))
        assert tau[k] == tk and np.array_equal(Y[k], yk)
