"""The SIMD lane kernel (sim.lanes) against CasADi's own evaluation and the
scalar compiled step: the same numbers to 1e-12 relative (bit for bit but
for the vector sin/cos)."""

import ctypes
import shutil

import casadi as ca
import numpy as np
import pytest

from trackleg_gym import robots, sim
from trackleg_gym.sim import compiled, lanes

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _close(a, b):
    """max |a - b| / max(1, |b|); NaN must match NaN and inf the same inf."""
    assert np.array_equal(np.isnan(a), np.isnan(b))
    inf = np.isinf(b)
    assert np.array_equal(a[inf], b[inf])
    m = np.isfinite(b)
    return float(np.max(np.abs(a[m] - b[m]) / np.maximum(1.0, np.abs(b[m])), initial=0.0))


@pytest.mark.parametrize("width", [1, 4, 8])
def test_lane_source_every_operation(tmp_path, width):
    """Every operation the emitter knows, on rows that also hit NaN/inf, a
    partial last block (7 rows) and a shared sin/cos argument, equals
    CasADi's virtual machine."""
    x = ca.SX.sym("x", 3)
    a, b, c = x[0], x[1], x[2]
    exprs = [a + b, a - b, a * b, a / b, -a, a**2, 2 * a, ca.sqrt(ca.fabs(b)), ca.sin(c), ca.cos(c),
             ca.tan(a), ca.atan2(a, b), ca.fmax(a, b), ca.fmin(a, b), ca.floor(c), ca.ceil(c), ca.exp(-a * a),
             ca.log(1 + b * b), ca.atan(a), ca.asin(ca.sin(c)), ca.acos(ca.cos(a)), 1 / a, ca.sign(b), a < b,
             a <= b, a == b, ca.logic_and(a > 0, b > 0), ca.logic_or(a > 0, b > 0), ca.if_else(a > b, c, 0),
             ca.tanh(b), ca.sinh(a), ca.cosh(a), ca.power(ca.fabs(a) + 1, b), ca.constpow(ca.fabs(c), 2.5),
             ca.sin(a) * ca.cos(a), 3.25 + 0 * a, ca.copysign(a, b), ca.fmod(c, 0.7)]
    f = ca.Function("f", [x], [ca.vertcat(*exprs)])
    src = tmp_path / "k.c"
    src.write_text(lanes.lane_source(f, width, chunk=10))
    so = tmp_path / "k.so"
    lanes.compile_lanes("gcc", src, so)
    k = ctypes.CDLL(str(so)).tl_lanes
    k.argtypes = [ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, 3)) * 2
    X[3] = [0.0, 0.0, 0.0]  # 0/0, sign 0, equality
    X[4, 1] = np.inf
    Y = np.empty((7, f.numel_out(0)))
    assert k(7, X.ctypes.data, Y.ctypes.data, 1) == 0
    with np.errstate(all="ignore"):
        ref = np.array([np.asarray(f(xr)).ravel() for xr in X])
    assert _close(Y, ref) <= 1e-12


@pytest.mark.parametrize("name", ["wheel_ramp"])
def test_batched_step_on_lanes_equals_scalar_step(name):
    """A batch of LANE_MIN_ROWS + 3 states (random inputs and rates) through
    the lane kernel equals the scalar compiled step row by row."""
    r = robots.load(name)
    s = sim.Simulator(r, dt=0.05, backend="c")  # (compiled at once, not on demand)
    st = s.initial_state(*r.default_state())
    ms = s.mode_step(st.mode)
    if ms.fn.lanes() is None:
        pytest.skip("lane kernel disabled ($TRACKLEG_LANES=0) or not compilable")
    N = compiled.LANE_MIN_ROWS + 3
    rng = np.random.default_rng(2)
    X = np.tile(np.concatenate([st.q, st.v, np.zeros(r.nu), [s.dt]]), (N, 1))
    X[:, 2 * r.nq : -1] = rng.normal(size=(N, r.nu)) * 0.5
    X[:, -1] = rng.uniform(0.0, s.dt, N)
    Y = ms.fn.batch(X)
    ref = np.array([ms.fn(xr) for xr in X])
    assert _close(Y, ref) <= 1e-12
