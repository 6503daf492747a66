"""The compiled step of one contact mode.

A :class:`ModeStep` holds, for one (robot, terrain, mode, substeps, backend)
and optionally a wedge (:mod:`trackleg_gym.sim.wedge`), the compiled control
step of :mod:`trackleg_gym.sim.integrator` (``x = [q, v, u, dt] -> y``), its
layout and event specs, and, built on first use, the one-sub-step variant
(event location and release probes), the mode entry (projection and plastic
impact), the contact forces at a state and the release functions of
:mod:`trackleg_gym.sim.release`. :func:`mode_step` caches them per robot.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import weakref
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from ..model.robot import Mode, Robot
from ..terrain import Terrain
from . import compiled as _compiled
from . import events as _events
from . import release as _release
from .integrator import StepLayout, build_enter_function, build_step_function, stage_function
from .wedge import WedgeDynamics

__all__ = ["FAST_SCALE", "LRU", "MODE_STEP_CACHE_SIZE", "ModeStep", "mode_step"]

FAST_SCALE = 2.0**60
"""Simulator.step's fast path takes an output y only if ``y . (2**60, ...)`` is
finite: then every y_i is finite and below 2 * max_float / 2**60 (~3e290) in
magnitude (an overflowed term or partial sum stays inf or NaN, even with fused
multiply-adds), so no sum of fewer than 1e17 of them overflows; others go the
plain way."""

_CODE_HASH: str | None = None


def _code_hash() -> str:
    """Hash of the source files the compiled step depends on."""
    global _CODE_HASH
    if _CODE_HASH is None:
        root = Path(__file__).resolve().parent.parent
        h = hashlib.sha256()
        for rel in ("sim/integrator.py", "sim/events.py", "sim/compiled.py", "sim/modestep.py", "sim/wedge.py",
                    "model/robot.py", "model/recursive.py", "model/spec.py", "geometry.py", "terrain.py"):
            p = root / rel
            if p.exists():
                h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()
    return _CODE_HASH


class ModeStep:
    """The compiled step of one (robot, terrain, mode, substeps)."""

    def __init__(self, robot: Robot, terrain: Terrain, mode: Mode, substeps: int, backend: str,
                 wedge: tuple[str, str] | None = None):
        base = robot.dynamics(mode, terrain)
        self.dyn = WedgeDynamics(base, *wedge) if wedge else base
        self.wedge = wedge
        self.mode = base.mode
        self.events = _events.build_event_set(self.dyn)
        self.specs = self.events.specs
        self.tol = self.events.tolerances
        self.active = list(self.events.active)
        self.substeps = substeps
        box: dict[str, Any] = {}
        # the build closures take the pieces, not the ModeStep: a compiled function
        # keeps its closure (the lane builder), and one holding the ModeStep would
        # be a reference cycle: an evicted step, its Dynamics and libraries would
        # wait for the cyclic garbage collector (rare in a long run) to be freed
        dyn, events = self.dyn, self.events

        def build():
            fun, lay = build_step_function(dyn, substeps, events)
            box["lay"] = lay
            return fun

        lay = StepLayout(robot.nq, robot.nu, self.dyn.nc, self.events.n_forces, self.events.n_events, substeps)
        self.layout = lay
        # the spec's ``parameters`` are a record of the builder's arguments (some,
        # like a start position, do not change the dynamics): leave them out
        spec_key = repr(dataclasses.replace(robot.spec, parameters=()))
        key = "|".join([_code_hash(), spec_key, str(self.mode), repr(terrain.points), str(substeps)]
                       + ([f"wedge:{wedge[0]}@{wedge[1]}"] if wedge else []))
        self.fn = _compiled.compile_function(key, build, lay.nx, lay.ny, backend)
        if "lay" in box and box["lay"] != lay:  # internal invariant
            raise RuntimeError(f"step layout mismatch {box['lay']} != {lay}")
        n = robot.nq
        self.sl_q = slice(0, n)
        self.sl_v = slice(n, 2 * n)
        self.i_res = lay.off_res
        self.sl_f = slice(lay.off_forces, lay.off_events)
        self.sl_e = slice(lay.off_events, lay.off_bounds)
        self.contact_index = [robot.contacts.index(c) for c in self.active]
        self.contact_index_of = {c: k for k, c in enumerate(self.active)}  # force pair of an active contact
        self.tol_flat = -np.tile(self.tol, substeps + 1)
        self.tol_list = [float(v) for v in self.tol]
        # where event column k sits in the output of a one-sub-step call (sub_fn)
        self.event_index = [lay.off_events + lay.n_events + k for k in range(lay.n_events)]
        self.hold_col = {(sp.contact, sp.kind): k for k, sp in enumerate(self.specs)
                         if sp.kind in ("lift-off", "wedge-release", "wedge-slide")}
        self.touch_col = {(sp.contact, sp.feature): k for k, sp in enumerate(self.specs)
                          if sp.kind == "touch-down"}
        self._enter = None
        self._forces = None
        self._release: dict[int, _compiled.CompiledFunction] = {}
        self._release_search: dict[tuple, _compiled.CompiledFunction] = {}
        self._sub = None if substeps > 1 else self.fn
        self._key = key
        self._backend = backend
        self.n = n
        self.q_shape, self.u_shape = (n,), (robot.nu,)
        self.fast = self._fast_call()

    def fast_path(self) -> tuple | None:
        """:attr:`fast` made again if the step function has been compiled
        since it was made (compiled on demand, :mod:`trackleg_gym.sim.compiled`)."""
        if self.fast is None and self.fn.backend == "c":
            self.fast = self._fast_call()
        return self.fast

    def _fast_call(self) -> tuple | None:
        """What :meth:`Simulator.step`'s no-event path needs to call the
        compiled step without per-call allocations (C backend only; None
        otherwise): (``fn.fast_eval``, input buffer, output buffer, lower
        bounds, bool scratch, output length, scale vector).

        ``y . scale`` finite (:data:`FAST_SCALE`) stands for "every value
        finite and no sum of them overflows", one comparison ``y >= lo`` (all
        true) for "no event triggers" (``lo`` = the event tolerances in the
        event columns, -inf elsewhere): together a sufficient condition for
        the plain path's test, so a step that passes them is exactly a step
        the plain path would take without events; anything else goes the
        plain way."""
        fn = self.fn
        if fn.backend != "c":
            return None
        lo = np.full(fn.ny, -math.inf)
        lo[self.sl_e] = self.tol_flat
        return (fn.fast_eval, fn.x_buffer, fn.y_buffer, lo, np.empty(fn.ny, dtype=bool), fn.ny,
                np.full(fn.ny, FAST_SCALE))

    def sub_fn(self) -> _compiled.CompiledFunction:
        """The step function with one sub-step (``x = [q, v, u, h]``; same
        output layout with ``substeps = 1``): event location and release
        probes inside one sub-step."""
        if self._sub is None:
            lay1 = dataclasses.replace(self.layout, substeps=1)
            dyn, events = self.dyn, self.events
            self._sub = _compiled.compile_function(
                self._key + "|sub1", lambda: build_step_function(dyn, 1, events)[0],
                lay1.nx, lay1.ny, self._backend)
        return self._sub

    def start_states(self, X: np.ndarray, Y: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """``[q; v]`` at sub-step boundary ``jj - 1`` (the call's start for
        ``jj <= 1``) of rows X -> Y of this step function."""
        n2 = 2 * self.dyn.robot.nq
        S = X[:, :n2].copy()
        for j in np.unique(jj):
            if j >= 2:
                m = jj == j
                S[m] = Y[m, self.layout.bound(int(j) - 1)]
        return S

    def forces_fn(self) -> _compiled.CompiledFunction:
        """Compiled ``[q; v; u] -> contact forces`` (2 per active contact):
        one KKT stage at the state, without the step's integration."""
        if self._forces is None:
            dyn, events = self.dyn, self.events
            r = dyn.robot
            n, nu, nc = r.nq, r.nu, dyn.nc

            def build():
                import casadi as ca

                x = ca.SX.sym("x", 2 * n + nu)
                stage = stage_function(dyn)
                q_s = ca.SX.sym("q", n)
                lam_s = ca.SX.sym("lam", nc)
                f_fun = ca.Function("tl_forces", [q_s, lam_s], [events.forces(q_s, lam_s)])
                _, lam = stage(x[:n], x[n : 2 * n], x[2 * n :])
                return ca.Function("tl_force_eval", [x], [ca.densify(f_fun(x[:n], lam))])

            self._forces = _compiled.compile_function(self._key + "|forces.v1", build, 2 * n + nu,
                                                      self.events.n_forces, self._backend)
        return self._forces

    def release_fn(self, contact: str, feature: str) -> _compiled.CompiledFunction | None:
        """Compiled ``[q; v; u] -> g''``: the free-flight acceleration of the
        gap of ``contact`` to ``feature`` in this mode (which must not hold
        the contact on it), at the state entered into this mode
        (:mod:`trackleg_gym.sim.release`); None if this mode has no such
        touch-down event."""
        col = self.touch_col.get((contact, feature))
        if col is None:
            return None
        fn = self._release.get(col)
        if fn is None:
            r = self.dyn.robot
            fn = self._release[col] = _compiled.compile_function(
                self._key + f"|release:{col}|" + _release.source_hash(),
                lambda events=self.events: _release.build_release_function(events, col), 2 * r.nq + r.nu, 1,
                self._backend)
        return fn

    def release_search_fn(self, target: ModeStep, contact: str, feature: str) -> _compiled.CompiledFunction | None:
        """The one-sub-step function of this mode (:meth:`sub_fn`, same
        output layout) with one more output at its end: the release event
        value ``-g''`` of ``contact`` on ``feature`` in mode step ``target``
        (:meth:`release_fn` of ``target``) at the sub-step's end state and
        the input's ``u``. The release of a held contact is searched on it
        by the compiled crossing search, as a touch-down on its gap; None if
        ``target`` has no such touch-down event."""
        tcol = target.touch_col.get((contact, feature))
        if tcol is None:
            return None
        key = (target.mode, target.wedge, tcol)
        fn = self._release_search.get(key)
        if fn is None:
            import casadi as ca

            lay1 = dataclasses.replace(self.layout, substeps=1)
            n2 = 2 * self.n
            # the target's events are made again on a cache miss, not held: this mode step must
            # not keep an evicted target's Dynamics alive (the build closure stays with the function)
            dyn, events, tmode, twedge, terrain = self.dyn, self.events, target.mode, target.wedge, target.dyn.terrain

            def build():
                sub = build_step_function(dyn, 1, events)[0]
                tdyn = dyn.robot.dynamics(tmode, terrain)
                tevents = _events.build_event_set(WedgeDynamics(tdyn, *twedge) if twedge else tdyn)
                rel = _release.build_release_function(tevents, tcol)
                x = ca.MX.sym("x", lay1.nx)
                y = sub(x)
                g = rel(ca.vertcat(y[:n2], x[n2:-1]))
                return ca.Function("tl_sub_release", [x], [ca.vertcat(y, -g)])

            fn = self._release_search[key] = _compiled.compile_function(
                self._key + "|sub1|release-search:" + target._key + f"|{tcol}|" + _release.source_hash(),
                build, lay1.nx, lay1.ny + 1, self._backend)
        return fn

    def enter_fn(self) -> _compiled.CompiledFunction:
        """The compiled mode entry ``[q; v] -> [q1; v1; impulses; res]`` (:meth:`enter`)."""
        if self._enter is None:
            n = self.dyn.robot.nq
            self._enter = _compiled.compile_function(
                self._key + "|enter", lambda dyn=self.dyn, events=self.events: build_enter_function(dyn, events),
                2 * n, 2 * n + self.events.n_forces + 1, self._backend)
        return self._enter

    def enter(self, q, v):
        """Compiled mode entry (integrator.build_enter_function): returns
        (q1, v1, impulses (n_active, 2), res)."""
        n = self.dyn.robot.nq
        y = self.enter_fn()(np.concatenate([q, v]))
        return y[:n], y[n : 2 * n], y[2 * n : -1].reshape(-1, 2), float(y[-1])

    def enter_batch(self, Q: np.ndarray, V: np.ndarray):
        """:meth:`enter` of K states at once: (Q1, V1, impulses (K, n_active,
        2), res (K,))."""
        n = self.dyn.robot.nq
        fn = self.enter_fn()
        X = np.concatenate([Q, V], axis=1)
        Y = fn.batch(X) if X.shape[0] > 1 else fn(X[0])[None, :]
        return Y[:, :n], Y[:, n : 2 * n], Y[:, 2 * n : -1].reshape(len(Y), -1, 2), Y[:, -1]


def _cache_size() -> int:
    env = os.environ.get("TRACKLEG_MODE_STEPS")
    if not env:
        return 48
    try:
        n = int(env)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"TRACKLEG_MODE_STEPS = {env!r} is not accepted: need an integer >= 1")
    return n


MODE_STEP_CACHE_SIZE = _cache_size()
"""Most compiled mode steps kept per robot (``$TRACKLEG_MODE_STEPS``, default
48), least recently used dropped first: a long run visits ever more contact
modes (the articulated UGV: 35 after 10,000 random-action steps), and each
holds its compiled functions and symbolic event set. A dropped one is made
again from the compile cache when its mode comes back. 48, not 64: a 1e6-step
random-action soak of the UGV grows 7.5 MB after warm-up at 48 (247 mode
steps built, about 27 ms each) and 10.8 MB at 64 (``benchmarks/soak.py``)."""


class LRU(OrderedDict):
    """A dict of at most ``size`` entries; ``get`` and ``[]=`` mark an entry
    recently used, and the least recently used one is dropped past ``size``.
    ``size=None``: the module's :data:`MODE_STEP_CACHE_SIZE` at each insertion
    (a live setting, also for caches made before it changed)."""

    def __init__(self, size: int | None = None):
        super().__init__()
        self._size = size

    @property
    def size(self) -> int:
        return self._size if self._size is not None else MODE_STEP_CACHE_SIZE

    def get(self, key, default=None):
        try:
            self.move_to_end(key)
        except KeyError:
            return default
        return super().__getitem__(key)

    def __setitem__(self, key, value):
        super().__setitem__(key, value)
        self.move_to_end(key)
        while len(self) > self.size:
            self.popitem(last=False)


_STEP_CACHE: weakref.WeakKeyDictionary[Robot, LRU] = weakref.WeakKeyDictionary()


def mode_step(robot: Robot, terrain: Terrain, mode: Mode, substeps: int, backend: str,
               wedge: tuple[str, str] | None = None) -> ModeStep:
    d = _STEP_CACHE.get(robot)
    if d is None:
        d = _STEP_CACHE[robot] = LRU()
    key = (terrain, mode, substeps, backend, wedge)
    ms = d.get(key)
    if ms is None:
        ms = d[key] = ModeStep(robot, terrain, mode, substeps, backend, wedge)
    return ms
