"""Compiled on demand ($TRACKLEG_COMPILE_AFTER > 0; the default 0 compiles at
once): a function of the "auto" backend whose library is not in the cache
runs on the CasADi virtual machine until it has evaluated COMPILE_AFTER
inputs, then is compiled in place; the results are the same bit
for bit before and after, and a simulator stepping through it takes its fast
path once its step is compiled."""

from __future__ import annotations

import os
import warnings

import casadi as ca
import numpy as np
import pytest

from trackleg_gym import robots
from trackleg_gym.errors import DegradedWarning
from trackleg_gym.sim import Simulator, compiled

pytestmark = pytest.mark.skipif(compiled._compiler() is None, reason="needs a C compiler")


def _fun(n):
    x = ca.SX.sym("x", n)
    return ca.Function("f", [x], [ca.vertcat(x * x + 1, ca.sin(x) * ca.exp(x[0]))])


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled, "_USES", {})  # (inputs counted per function key and process)
    monkeypatch.setattr(compiled, "_DROPS", {})
    return tmp_path


def _libs(d):
    return sorted(p.name for p in d.glob("tl_*.so"))


def test_a_function_runs_on_the_virtual_machine_until_its_inputs_reach_the_threshold(fresh_cache, monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 6)
    key = f"test-on-demand-{os.getpid()}"
    f = compiled.compile_function(key, lambda: _fun(3), 3, 6)
    X = np.random.default_rng(0).normal(size=(8, 3))
    ref = np.asarray(_fun(3)(X.T)).T  # the CasADi function itself
    fe = f.fast_eval  # kept by a caller before the function is compiled
    assert f.backend == "casadi" and _libs(fresh_cache) == []
    y0 = f(X[0])
    Y = f.batch(X[1:5])  # 1 + 4 inputs: still below 6
    assert f.backend == "casadi" and _libs(fresh_cache) == []
    np.testing.assert_array_equal(y0, ref[0])
    np.testing.assert_array_equal(Y, ref[1:5])
    f.x_buffer[:] = X[5]
    fe()  # the sixth input: compiled now, in place
    assert f.backend == "c" and len(_libs(fresh_cache)) == 1
    np.testing.assert_array_equal(f.y_buffer, ref[5])
    np.testing.assert_array_equal(f(X[6]), ref[6])
    np.testing.assert_array_equal(f.batch(X), ref)
    f.x_buffer[:] = X[7]
    assert fe() == 0  # the fast call kept from before still evaluates (now compiled)
    np.testing.assert_array_equal(f.y_buffer, ref[7])
    assert f.has_crossing
    # another process (here: a second lookup) loads the library at once
    g = compiled.compile_function(key, lambda: _fun(3), 3, 6)
    assert g.backend == "c"


def test_a_function_made_again_in_the_process_is_compiled_at_once(fresh_cache, monkeypatch):
    """A mode step evicted from its bounded cache and made again: its functions came back,
    so they are compiled then (a graph is not made at each return)."""
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 10)
    key = f"test-on-demand-again-{os.getpid()}"
    x = np.array([0.1, 0.2])
    f = compiled.compile_function(key, lambda: _fun(2), 2, 4)
    assert f.backend == "casadi"
    y = f(x)
    g = compiled.compile_function(key, lambda: _fun(2), 2, 4)
    assert g.backend == "c" and len(_libs(fresh_cache)) == 1
    np.testing.assert_array_equal(g(x), y)


def test_only_the_most_recently_used_waiting_graphs_are_kept(fresh_cache, monkeypatch):
    """PENDING_GRAPHS bounds the memory of functions waiting to be compiled: the least
    recently used one's graph is dropped and made again when it is used again; back after
    its graph was dropped twice, the function is compiled; the same results throughout."""
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 1000)
    monkeypatch.setattr(compiled, "PENDING_GRAPHS", 2)
    monkeypatch.setattr(compiled, "_GRAPHS", compiled.OrderedDict())
    monkeypatch.setattr(compiled, "_DROPS", {})
    made = []

    def build(k):
        made.append(k)
        return _fun(2 + k)

    fs = [compiled.compile_function(f"test-on-demand-graphs-{k}-{os.getpid()}", lambda k=k: build(k), 2 + k,
                                    2 * (2 + k)) for k in range(3)]
    xs = [np.linspace(0.1, 0.5, 2 + k) for k in range(3)]
    refs = [np.asarray(_fun(2 + k)(xs[k])).ravel() for k in range(3)]
    assert made == [0, 1, 2] and fs[0]._fun is None  # the third made: the first's graph dropped
    for k in (1, 2):
        np.testing.assert_array_equal(fs[k](xs[k]), refs[k])
    assert made == [0, 1, 2]
    assert all(f.backend == "casadi" for f in fs)
    np.testing.assert_array_equal(fs[0](xs[0]), refs[0])  # back: its graph made again, the second's dropped
    assert made == [0, 1, 2, 0] and fs[0]._fun is not None and fs[1]._fun is None
    np.testing.assert_array_equal(fs[2](xs[2]), refs[2])
    np.testing.assert_array_equal(fs[1](xs[1]), refs[1])  # made again; drops the first's graph a second time
    assert made == [0, 1, 2, 0, 1] and fs[0]._fun is None and _libs(fresh_cache) == []
    np.testing.assert_array_equal(fs[0](xs[0]), refs[0])  # back after two drops: compiled now
    assert made == [0, 1, 2, 0, 1, 0] and fs[0].backend == "c" and fs[0]._fun is None
    assert len(_libs(fresh_cache)) == 1 and len(compiled._GRAPHS) == 2


def test_zero_threshold_and_the_c_backend_compile_at_once(fresh_cache, monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 0)
    f = compiled.compile_function(f"test-on-demand-zero-{os.getpid()}", lambda: _fun(2), 2, 4)
    assert f.backend == "c" and len(_libs(fresh_cache)) == 1
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 1000)
    g = compiled.compile_function(f"test-on-demand-c-{os.getpid()}", lambda: _fun(2), 2, 4, backend="c")
    assert g.backend == "c" and len(_libs(fresh_cache)) == 2


def test_a_batch_for_the_lane_kernel_compiles_at_once(fresh_cache, monkeypatch):
    """Batches of LANE_MIN_ROWS or more run on the lane kernel (last bits differ from the
    scalar C): such a batch compiles the function at once, so a run's results do not depend
    on what the cache held; smaller batches count their rows."""
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 1000)
    f = compiled.compile_function(f"test-on-demand-batch-{os.getpid()}", lambda: _fun(3), 3, 6)
    X = np.random.default_rng(1).normal(size=(compiled.LANE_MIN_ROWS, 3))
    ref = np.asarray(_fun(3)(X.T)).T
    np.testing.assert_array_equal(f.batch(X[:-1]), ref[:-1])  # below the lane size: counted, VM
    assert f.backend == "casadi" and _libs(fresh_cache) == []
    g = compiled.compile_function(f"test-on-demand-batch-{os.getpid()}", lambda: _fun(3), 3, 6, backend="c")
    np.testing.assert_array_equal(f.batch(X), g.batch(X))  # the same kernel as compiled at once
    assert f.backend == "c"
    if compiled._lane_width() > 1:
        assert any(p.endswith("_lanes.so") for p in _libs(fresh_cache))


def test_a_compile_that_fails_later_degrades_with_a_warning_and_keeps_the_results(fresh_cache, monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 2)
    monkeypatch.setattr(compiled, "_DEGRADED", set())
    monkeypatch.setenv("CC", "false")  # a compiler that fails, found only when the function is compiled
    f = compiled.compile_function(f"test-on-demand-fail-{os.getpid()}", lambda: _fun(2), 2, 4)
    assert f.backend == "casadi"
    x = np.array([0.3, -0.7])
    ref = np.asarray(_fun(2)(x)).ravel()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        for _ in range(4):
            np.testing.assert_array_equal(f(x), ref)
    assert f.backend == "casadi" and _libs(fresh_cache) == []
    msgs = [str(m.message) for m in w if issubclass(m.category, DegradedWarning)]
    assert len(msgs) == 1 and "compiling into the cache" in msgs[0]


def test_a_simulator_on_functions_compiled_on_demand_steps_bit_for_bit_as_compiled(fresh_cache, monkeypatch):
    """The wheel on the ramp with a contact event: on a fresh cache (every function on the
    virtual machine first, compiled after 40 inputs) the same states as with backend "c",
    and the fast path of Simulator.step in use once the step is compiled."""
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 40)
    r = robots.load("wheel_ramp")
    q0, v0 = r.default_state()
    # (a robot object of its own: the mode steps of one robot are cached per robot object)
    sim_a = Simulator(r, dt=0.02)
    ms = sim_a.mode_step()
    assert ms.fn.backend == "casadi" and ms.fast is None
    rc = robots.load("wheel_ramp")
    sim_c = Simulator(rc, dt=0.02, backend="c")
    sa = sim_a.initial_state(q0, v0)
    sc = sim_c.initial_state(q0, v0)
    events = 0
    used: dict = {}
    for k in range(120):
        u = np.array([4.0 * np.sin(0.1 * k)])
        sa, ia = sim_a.step(sa, u)
        sc, ic = sim_c.step(sc, u)
        np.testing.assert_array_equal(sa.q, sc.q)
        np.testing.assert_array_equal(sa.v, sc.v)
        assert sa.mode == sc.mode
        events += len(ia.events)
        used[sa.mode] = used.get(sa.mode, 0) + 1
    assert events > 0  # (the event loop's functions went through the virtual machine too)
    busiest = sim_a.mode_step(max(used, key=used.get))
    assert max(used.values()) > 50
    assert busiest.fn.backend == "c" and busiest.fast is not None  # compiled after 40 inputs, its fast path taken


def test_threshold_settings_are_checked(monkeypatch):
    monkeypatch.setenv("TRACKLEG_COMPILE_AFTER", "soon")
    with pytest.raises(ValueError, match="TRACKLEG_COMPILE_AFTER = 'soon' is not accepted"):
        compiled._count_setting("TRACKLEG_COMPILE_AFTER", 256)
    monkeypatch.setenv("TRACKLEG_COMPILE_AFTER", "-1")
    with pytest.raises(ValueError, match="TRACKLEG_COMPILE_AFTER = '-1' is not accepted"):
        compiled._count_setting("TRACKLEG_COMPILE_AFTER", 256)
    monkeypatch.setenv("TRACKLEG_COMPILE_AFTER", "")
    assert compiled._count_setting("TRACKLEG_COMPILE_AFTER", 256) == 256
