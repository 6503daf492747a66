"""Bounded per-mode caches (issue 16): a long run that visits ever more contact
modes keeps at most a bounded number of them, and what a cache drops is really
freed (the Python objects, their CasADi functions and the compiled libraries).
No wall-clock assertions: counts, weak references and the process's own maps."""

from __future__ import annotations

import gc
import os
import weakref

import casadi as ca
import numpy as np
import pytest

from trackleg_gym import robots
from trackleg_gym.model import robot as robot_mod
from trackleg_gym.sim import Simulator, compiled, modestep

MODES = ("flight", "wheel@seg0", "wheel@seg1")  # wheel_ramp's three contact modes


def _mapped(name: str) -> bool:
    """Whether this process maps a library loaded from the memory file ``name``."""
    with open("/proc/self/maps") as fh:
        return any(f"memfd:{name} " in line or line.rstrip().endswith(f"memfd:{name}") for line in fh)


def test_dynamics_cache_keeps_a_bounded_number_and_frees_the_rest(monkeypatch):
    monkeypatch.setattr(robot_mod, "DYNAMICS_KEPT", 1)
    r = robots.load("wheel_ramp")
    held = r.dynamics(MODES[0])  # held by the caller: stays, and stays the one Dynamics of its mode
    first = r.dynamics(MODES[1])
    refs = [weakref.ref(first)]
    fun = weakref.ref(first.functions["eom"])  # its CasADi function goes with it
    del first
    refs.append(weakref.ref(r.dynamics(MODES[2])))
    gc.collect()
    assert refs[0]() is None and fun() is None  # neither held nor among the last DYNAMICS_KEPT used
    assert refs[1]() is not None  # the most recently used one is kept
    assert r.dynamics(MODES[2]) is refs[1]()
    assert set(r._dyn_cache.values()) == {held, refs[1]()}
    assert r.dynamics(MODES[0]) is held  # now the most recently used: the one kept
    gc.collect()
    assert refs[1]() is None and list(r._dyn_kept.values()) == [held] and list(r._dyn_cache.values()) == [held]
    again = r.dynamics(MODES[1])  # derived again when its mode comes back
    assert again.mode == r.mode(MODES[1]) and len(r._dyn_kept) == 1


def test_unreferenced_library_is_unloaded_and_loads_again(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("TRACKLEG_THREADS", "2")
    # a fresh process's memory files: a long test session keeps more libraries
    # loaded than the memory-file cap (_MAX_MEMFDS), and past it libraries load by path
    monkeypatch.setattr(compiled, "_MEMFDS", set())
    x = ca.SX.sym("x", 3)
    build = lambda: ca.Function("f", [x], [ca.vertcat(x * x + 1, ca.sin(x))])  # noqa: E731
    X = np.random.default_rng(0).normal(size=(compiled.PARALLEL_MIN_ROWS + 3, 3))  # OpenMP threads run
    f = compiled.compile_function(f"test-memory-{os.getpid()}", build, 3, 6, backend="c")
    Y = f.batch(X)
    assert compiled._unload_ready()  # Linux: the OpenMP runtime is pinned, libraries can go
    lib = weakref.ref(f._lib)
    name = f.path.name
    assert f._lib._name.startswith("/proc/self/fd/") and _mapped(name)
    gc.disable()  # by reference counting: a long run's cyclic collections are rare
    try:
        del f
        assert lib() is None and not _mapped(name)  # unloaded, and its memory file closed
    finally:
        gc.enable()
    g = compiled.compile_function(f"test-memory-{os.getpid()}", build, 3, 6, backend="c")
    np.testing.assert_array_equal(g.batch(X), Y)  # OpenMP after an unload: the runtime stayed


@pytest.mark.parametrize("size", [1, 2])
def test_mode_step_caches_stay_bounded_and_release_what_they_drop(monkeypatch, size):
    """More modes visited than the bound: the robot's and the simulator's mode-step
    caches hold at most ``size``; a dropped mode step, its Dynamics and its
    compiled libraries are freed (nothing else keeps them, not the release-probe
    cache either), and a mode that comes back gets a step that computes the same."""
    monkeypatch.setattr(modestep, "MODE_STEP_CACHE_SIZE", size)
    monkeypatch.setattr(robot_mod, "DYNAMICS_KEPT", 0)  # the robot holds none itself: only the steps do
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 0)  # libraries to watch: every function compiled at once
    # a mass no other test uses: libraries of its own (a library is shared by every
    # simulator of an equal robot, so another test's live simulator could hold it)
    r = robots.load("wheel_ramp", wheel_mass=1.0 + 1 / 8192)
    s = Simulator(r, dt=0.01)
    steps, dyns, libs, outputs = [], [], [], []
    gc.collect()
    gc.disable()  # what an eviction drops goes by reference counting: a long run's full collections are rare
    try:
        _visit(s, steps, dyns, libs, outputs)
    finally:
        gc.enable()
    for k in range(len(MODES)):  # every mode, dropped or not, gets a step that computes the same
        back = s.mode_step(MODES[k])
        np.testing.assert_array_equal(back.fn(np.zeros(back.layout.nx)), outputs[k])


def _visit(s, steps, dyns, libs, outputs):
    """Visit every mode (its step, mode entry and release probes), then check with
    no cyclic collection: at most the bound alive, every step alive is a cached one,
    and a dropped one's Dynamics and libraries are gone with it."""
    r = s.robot
    size = modestep.MODE_STEP_CACHE_SIZE
    for name in MODES:
        ms = s.mode_step(name)
        ms.enter_fn()
        for col, sp in enumerate(ms.specs):  # the release-probe cache too
            if sp.kind == "lift-off":
                s._sw.release_target(ms, col)
        steps.append(weakref.ref(ms))
        dyns.append(weakref.ref(ms.dyn))
        libs.append(weakref.ref(ms.fn._lib))
        outputs.append(ms.fn(np.zeros(ms.layout.nx)))
        del ms
    assert s._sw._release_targets
    s._ms_last = s._sw._ms_last = (None, None)  # (the last one used, held for speed)
    assert len(modestep._STEP_CACHE[r]) <= size  # the one cache (the simulator's switches use it)
    dead = [k for k, w in enumerate(steps) if w() is None]
    assert len(dead) >= len(MODES) - size
    live = {key[1] for key in modestep._STEP_CACHE[r]}  # (a release probe may have built a mode's step again)
    gone = [k for k in dead if r.mode(MODES[k]) not in live]
    assert gone
    for k in gone:
        assert dyns[k]() is None and libs[k]() is None
    for k in range(len(MODES)):
        if k not in dead:  # alive only because the cache holds it
            assert s.mode_step(MODES[k]) is steps[k]()
