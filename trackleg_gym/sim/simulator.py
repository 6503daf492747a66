"""The analytic simulator: compiled constrained dynamics through contact changes.

:class:`Simulator` advances a :class:`SimState` by one control period ``dt``
under a zero-order-hold input (``step``), or many states at once
(``step_batch``). It integrates the model's own equations (paper eq. 1-3, no
physics engine): RK4 sub-steps with a KKT solve per stage, then a projection
onto the closed-form position constraints and onto ``A(q) v = 0``, all in one
compiled call per contact mode (:mod:`trackleg_gym.sim.integrator`). Contact
events (:mod:`trackleg_gym.sim.events`) are located in time by root finding
(Illinois) inside the sub-step where the event function changes sign, by
one-sub-step calls from that sub-step's start, and handled by a mode switch
(with a plastic impact on touch-down). Two situations the
one-feature-per-contact modes cannot express are handled inside a step: a
lift-off after which the contact would sink back at once (no-slip contacts can
be inconsistent, cf. Painleve) keeps the contact, tensile, until release is
consistent, and so does a contact that touches the feature it left again
within :data:`_RETOUCH_TIME` (1 us; chatter at one instant), and such a held
contact is not released by a later impact's active set in the same step; a
wheel pressed into a concave corner is held there by
:mod:`trackleg_gym.sim.wedge`. A touch-down whose plastic impact would pull on
other contacts takes the largest consistent active set (kept contacts
compressive, released ones separating) where one exists. A compiled call whose
end-of-step projection does not converge (``|phi| > 1e-8``, met at joint rates
of hundreds of rad/s) or whose state is not finite is retried over half its
interval, then the rest (:data:`_MAX_HALVINGS`), before it counts as a failure.

Batches: rows without events take one compiled call per mode (the SIMD lane
kernel of :mod:`trackleg_gym.sim.lanes` for 16 rows or more); rows with
events are handled per (mode, event) group, each mode entry, root-search
iteration and release probe one compiled call for the whole group; groups of
fewer than ``LANE_MIN_ROWS`` rows (which would run on the scalar kernel anyway)
go row by row through the single-state path, which makes the same decisions on
the same bits with less Python bookkeeping.
"""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import math
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..model.robot import Dynamics, Mode, Robot
from ..terrain import Terrain
from . import compiled as _compiled
from . import events as _events
from . import release as _release
from .events import ContactEvent
from .integrator import StepLayout, build_enter_function, build_step_function
from .wedge import WedgeDynamics, concave_neighbours

__all__ = [
    "MAX_SUBSTEP",
    "BatchStepInfo",
    "SimState",
    "Simulator",
    "StepInfo",
    "impact",
    "project_state",
]

MAX_SUBSTEP = 0.01
"""Longest RK4 sub-step (s) when ``substeps`` is not given."""

_MAX_EVENTS_PER_STEP = 32
_RETOUCH_TIME = 1e-6
"""A contact that touches the feature it lifted off within this time (s)
stays in contact for the rest of the control step (no lift-off/touch-down
chatter at one instant, which would otherwise end in the Zeno failure)."""
_ONE_BY_ONE_ROWS = _compiled.LANE_MIN_ROWS - 1
"""Event rows of one mode (and event root searches) are handled one by one
(:meth:`Simulator._advance_one`, :meth:`Simulator._root1`) rather than in
lock-step batches when there are at most this many: batches this small run on
the scalar kernel anyway (no SIMD lanes), so one by one makes the same
decisions on the same bits with less Python bookkeeping."""
_RES_TOL = 1e-8  # max |phi| after projection before it counts as a failure
_MAX_HALVINGS = 12
"""A step call whose projection does not converge to ``_RES_TOL`` (or whose
state is not finite) is retried over half its interval, up to this many times
in one control step (down to dt / 4096 for one interval), before it counts as
a failure: under violent inputs (rates of hundreds of rad/s) the RK4 error of
a full sub-step can exceed what the projection's Gauss-Newton iterations
remove."""
_FAST_SCALE = 2.0**60
"""Simulator.step's fast path takes an output y only if ``y . (2**60, ...)`` is
finite: then every y_i is finite and below 2 * max_float / 2**60 (~3e290) in
magnitude (an overflowed term or partial sum stays inf or NaN, even with fused
multiply-adds), so no sum of fewer than 1e17 of them overflows; others go the
plain way."""
_STATE_TOL = 1e-8  # initial_state: accepted |phi| (m, rad) and |A v|
_PENETRATION_TOL = 1e-6  # initial_state: accepted penetration (m)


# ---------------------------------------------------------------- records
class SimState(NamedTuple):
    """A simulator state (immutable; ``state._replace(...)`` makes a copy).

    Attributes:
        t: time (s).
        q: coordinates (nq,), ordered as ``robot.coordinates``.
        v: their rates (nq,).
        mode: the contact mode (:class:`~trackleg_gym.model.Mode`).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    mode: Mode


class StepInfo(NamedTuple):
    """What happened during one control step (immutable).

    Attributes:
        contact_forces: ``{contact: (tangential, normal)}`` (N) for the
            contacts active at the end of the step, at the end state under the
            step's input, in the contact frame (tangent along the terrain
            feature, normal out of it; normal > 0 is compressive). A normal
            force < 0 means the contact was held although tensile, because
            releasing it would have let it sink back at once (no-slip contacts
            can be inconsistent that way, cf. Painleve's paradox); it is
            released at the next step where release is consistent.
        events: contact changes during the step, in time order.
        failure: None, or why the step stopped (the returned state is then
            the last good one).
        cone_ratio: with a friction coefficient, ``|tangential| / normal`` per
            active contact (inf if normal <= 0); else None.
        cone_violated: contacts whose ratio exceeds the friction coefficient.
    """

    contact_forces: dict[str, tuple[float, float]]
    events: list[ContactEvent] | tuple = ()
    failure: str | None = None
    cone_ratio: dict[str, float] | None = None
    cone_violated: tuple[str, ...] = ()


class BatchStepInfo(Sequence):
    """Per-state step information of :meth:`Simulator.step_batch`, as arrays
    (cheap) and, by indexing, as :class:`StepInfo` records.

    Attributes:
        contacts: contact names (``robot.contacts``).
        contact_forces: (N, n_contacts, 2) tangential and normal force (N), 0
            for contacts not in touch.
        in_contact: (N, n_contacts) bool.
        cone_ratio: (N, n_contacts) ``|tangential| / normal`` (NaN where not
            in touch), or None without friction coefficient.
        cone_violated: (N, n_contacts) bool, or None.
        events: per state, the list of :class:`ContactEvent` (mostly empty).
        failure: per state, None or the failure message.
    """

    def __init__(self, contacts, contact_forces, in_contact, cone_ratio, cone_violated, events, failure):
        self.contacts = list(contacts)
        self.contact_forces = contact_forces
        self.in_contact = in_contact
        self.cone_ratio = cone_ratio
        self.cone_violated = cone_violated
        self.events = events
        self.failure = failure

    def __len__(self) -> int:
        return len(self.failure)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        cf = {c: (float(self.contact_forces[i, k, 0]), float(self.contact_forces[i, k, 1]))
              for k, c in enumerate(self.contacts) if self.in_contact[i, k]}
        ratio = None
        viol: tuple[str, ...] = ()
        if self.cone_ratio is not None:
            ratio = {c: float(self.cone_ratio[i, k]) for k, c in enumerate(self.contacts) if self.in_contact[i, k]}
            viol = tuple(c for k, c in enumerate(self.contacts) if self.cone_violated[i, k])
        return StepInfo(cf, list(self.events[i]), self.failure[i], ratio, viol)


class _Advanced(NamedTuple):
    """Per-row results of Simulator._advance_many."""

    Q: np.ndarray
    V: np.ndarray
    T: np.ndarray
    ms: list
    Y: list
    events: list
    failure: list


# ------------------------------------------------------------ mode steps
_CODE_HASH: str | None = None


def _code_hash() -> str:
    """Hash of the source files the compiled step depends on."""
    global _CODE_HASH
    if _CODE_HASH is None:
        root = Path(__file__).resolve().parent.parent
        h = hashlib.sha256()
        for rel in ("sim/integrator.py", "sim/events.py", "sim/compiled.py", "model/robot.py", "model/recursive.py",
                    "model/spec.py", "geometry.py", "terrain.py"):
            p = root / rel
            if p.exists():
                h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()
    return _CODE_HASH


class _ModeStep:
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

        def build():
            fun, lay = build_step_function(self.dyn, substeps, self.events)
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
        self.hold_col = {(sp.contact, sp.kind): k for k, sp in enumerate(self.specs)
                         if sp.kind in ("lift-off", "wedge-release", "wedge-slide")}
        self.touch_col = {(sp.contact, sp.feature): k for k, sp in enumerate(self.specs)
                          if sp.kind == "touch-down"}
        self._enter = None
        self._forces = None
        self._release: dict[int, _compiled.CompiledFunction] = {}
        self._sub = None if substeps > 1 else self.fn
        self._key = key
        self._backend = backend
        self.n = n
        self.q_shape, self.u_shape = (n,), (robot.nu,)
        self.fast = self._fast_call()

    def _fast_call(self) -> tuple | None:
        """What :meth:`Simulator.step`'s no-event path needs to call the
        compiled step without per-call allocations (C backend only; None
        otherwise): (C entry point, input pointer, output pointer, input
        buffer, output buffer, lower bounds, bool scratch, output length,
        scale vector).

        ``y . scale`` finite (:data:`_FAST_SCALE`) stands for "every value
        finite and no sum of them overflows", one comparison ``y >= lo`` (all
        true) for "no event triggers" (``lo`` = the event tolerances in the
        event columns, -inf elsewhere): together a sufficient condition for
        the plain path's test, so a step that passes them is exactly a step
        the plain path would take without events; anything else goes the
        plain way."""
        fn = self.fn
        lib = getattr(fn, "_lib", None)
        if lib is None:
            return None
        lo = np.full(fn.ny, -math.inf)
        lo[self.sl_e] = self.tol_flat
        return (fn._eval, fn._xp, fn._yp, fn._x, fn._y, lo, np.empty(fn.ny, dtype=bool), fn.ny,
                np.full(fn.ny, _FAST_SCALE))

    def sub_fn(self) -> _compiled.CompiledFunction:
        """The step function with one sub-step (``x = [q, v, u, h]``; same
        output layout with ``substeps = 1``): event location and release
        probes inside one sub-step."""
        if self._sub is None:
            lay1 = dataclasses.replace(self.layout, substeps=1)
            self._sub = _compiled.compile_function(
                self._key + "|sub1", lambda: build_step_function(self.dyn, 1, self.events)[0],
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
            from .integrator import _stage_function

            r = self.dyn.robot
            n, nu, nc = r.nq, r.nu, self.dyn.nc

            def build():
                import casadi as ca

                x = ca.SX.sym("x", 2 * n + nu)
                stage = _stage_function(self.dyn)
                q_s = ca.SX.sym("q", n)
                lam_s = ca.SX.sym("lam", nc)
                f_fun = ca.Function("tl_forces", [q_s, lam_s], [self.events.forces(q_s, lam_s)])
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
                lambda: _release.build_release_function(self.events, col), 2 * r.nq + r.nu, 1, self._backend)
        return fn

    def _enter_fn(self) -> _compiled.CompiledFunction:
        if self._enter is None:
            n = self.dyn.robot.nq
            self._enter = _compiled.compile_function(
                self._key + "|enter", lambda: build_enter_function(self.dyn, self.events),
                2 * n, 2 * n + self.events.n_forces + 1, self._backend)
        return self._enter

    def enter(self, q, v):
        """Compiled mode entry (integrator.build_enter_function): returns
        (q1, v1, impulses (n_active, 2), res)."""
        n = self.dyn.robot.nq
        y = self._enter_fn()(np.concatenate([q, v]))
        return y[:n], y[n : 2 * n], y[2 * n : -1].reshape(-1, 2), float(y[-1])

    def enter_batch(self, Q: np.ndarray, V: np.ndarray):
        """:meth:`enter` of K states at once: (Q1, V1, impulses (K, n_active,
        2), res (K,))."""
        n = self.dyn.robot.nq
        fn = self._enter_fn()
        X = np.concatenate([Q, V], axis=1)
        Y = fn.batch(X) if X.shape[0] > 1 else fn(X[0])[None, :]
        return Y[:, :n], Y[:, n : 2 * n], Y[:, 2 * n : -1].reshape(len(Y), -1, 2), Y[:, -1]


_STEP_CACHE: weakref.WeakKeyDictionary[Robot, dict] = weakref.WeakKeyDictionary()


def _mode_step(robot: Robot, terrain: Terrain, mode: Mode, substeps: int, backend: str,
               wedge: tuple[str, str] | None = None) -> _ModeStep:
    d = _STEP_CACHE.setdefault(robot, {})
    key = (terrain, mode, substeps, backend, wedge)
    ms = d.get(key)
    if ms is None:
        ms = d[key] = _ModeStep(robot, terrain, mode, substeps, backend, wedge)
    return ms


# ---------------------------------------------------------- state helpers
def impact(dyn: Dynamics, q: np.ndarray, v_minus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plastic impact into ``dyn``'s mode: ``[[M, -A^T], [A, 0]] [v+; Lambda]
    = [M v-; 0]`` (the M-weighted projection of ``v-`` onto ``A v = 0``; M is
    singular in the massless wheel contact coordinates, the KKT matrix is not).

    Returns:
        (v+, Lambda) with Lambda the constraint impulses (N s, per row of A).

    Raises:
        numpy.linalg.LinAlgError: singular KKT matrix.
    """
    M, _, _, A, _ = dyn.matrices(q, v_minus)
    n, m = M.shape[0], A.shape[0]
    if m == 0:
        return np.array(v_minus, float), np.zeros(0)
    K = np.zeros((n + m, n + m))
    K[:n, :n] = M
    K[:n, n:] = -A.T
    K[n:, :n] = A
    sol = np.linalg.solve(K, np.concatenate([M @ v_minus, np.zeros(m)]))
    return sol[:n], sol[n:]


def _wrap_like(robot: Robot, q_new: np.ndarray, q_old: np.ndarray) -> np.ndarray:
    """Keep each wheel's contact angle within pi of its previous value."""
    for w in robot.wheels:
        i = robot.index(f"phi_{w.name}")
        q_new[i] += 2 * math.pi * round((q_old[i] - q_new[i]) / (2 * math.pi))
    return q_new


_FEATURES: dict[Terrain, dict] = {}


def _features(terrain: Terrain) -> dict:
    f = _FEATURES.get(terrain)
    if f is None:
        f = _FEATURES[terrain] = {
            k: (ft, None if ft.segment is None else
                (np.asarray(ft.segment.start, float), ft.segment.tangent_vec, ft.segment.normal_vec))
            for k, ft in terrain.features.items()}
    return f


def _init_contact_coordinates(robot: Robot, terrain: Terrain, mode: Mode, q) -> np.ndarray:
    """``Dynamics.init_contact_coordinates`` with the terrain's features cached:
    each wheel in contact gets the contact angle of its feature and, on a
    segment, the arc length of its foot point."""
    q = np.array(q, float)
    md = mode.as_dict()
    if not any(w.name in md for w in robot.wheels):
        return q
    poses = robot.link_poses(q)
    feats = _features(terrain)
    for w in robot.wheels:
        f = md.get(w.name)
        if f is None:
            continue
        c, th = poses[w.link]
        feat, seg = feats[f]
        if seg is not None:
            start, t_, n_ = seg
            q[robot.index(f"phi_{w.name}")] = math.atan2(-n_[1], -n_[0]) - th
            q[robot.index(f"arc_{w.name}")] = float(t_ @ (c - start))
        else:
            d = np.asarray(feat.point) - c
            q[robot.index(f"phi_{w.name}")] = math.atan2(d[1], d[0]) - th
    return q


def _enter_mode(robot: Robot, terrain: Terrain, mode: Mode, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, Dynamics]:
    """Contact coordinates, position projection and plastic impact into ``mode``."""
    dyn = robot.dynamics(mode, terrain)
    q1 = _wrap_like(robot, _init_contact_coordinates(robot, terrain, mode, q), np.asarray(q, float))
    q1, _ = dyn.project(q1, np.zeros(robot.nq))
    v1, lam = impact(dyn, q1, np.asarray(v, float))
    return q1, v1, lam, dyn


def project_state(robot: Robot, q, v, mode=None, terrain: Terrain | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project a near-consistent state onto a contact mode's constraints.

    Sets the wheel contact coordinates from the wheel poses, moves ``q`` onto
    ``phi(q) = 0`` (minimum-norm Gauss-Newton) and ``v`` onto ``A(q) v = 0``
    (M-weighted, i.e. the plastic-impact velocity).

    Args:
        robot: the robot.
        q, v: coordinates and rates (nq,).
        mode: contact mode (anything ``robot.mode`` accepts; None = default).
        terrain: terrain (None = the robot's).

    Returns:
        (q, v) consistent with the mode.

    Raises:
        ValueError: bad shapes, non-finite values, unknown mode, or a state too
            far from the constraints to project.
    """
    terrain = terrain or robot.terrain
    m = robot.mode(mode, terrain)
    q = _vector("q", q, robot.nq)
    v = _vector("v", v, robot.nq)
    try:
        q1, v1, _, _ = _enter_mode(robot, terrain, m, q, v)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"cannot project onto mode {m}: singular constraint matrix ({e})") from None
    return q1, v1


def _vector(name: str, x, size: int) -> np.ndarray:
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {x!r} is not a numeric vector of length {size}") from None
    if a.shape != (size,):
        raise ValueError(f"{name} has shape {a.shape}; expected ({size},)")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {a} is not finite")
    return a


def _event(time: float, contact: str, feature: str, kind: str, previous: str | None) -> ContactEvent:
    """A :class:`ContactEvent` without state, built without the frozen
    dataclass's ``__init__`` (a few times cheaper; equal to
    ``ContactEvent(time, contact, feature, kind, previous)``)."""
    e = _object_new(ContactEvent)
    _object_setattr(e, "__dict__", {"time": time, "contact": contact, "feature": feature, "kind": kind,
                                    "previous": previous, "q": None, "v": None})
    return e


def _set_state(evs: list, q: np.ndarray, v: np.ndarray) -> list:
    """Give the events just created by an event action (fresh objects, not
    shared) the state after the change (copies of q, v), in place."""
    for e in evs:
        d = e.__dict__
        d["q"], d["v"] = q.copy(), v.copy()
    return evs


_object_new = object.__new__
_object_setattr = object.__setattr__
_F64 = np.dtype(np.float64)
_tuple_new = tuple.__new__  # a NamedTuple from all its fields, without its Python __new__
_greater_equal = np.greater_equal
_count_nonzero = np.count_nonzero


# ---------------------------------------------------------------- simulator
class Simulator:
    """Steps a robot's constrained dynamics by control periods.

    Args:
        robot: the robot (``robots.load(...)``).
        terrain: terrain (None = the robot's own).
        dt: control period (s), > 0; the input is held over it.
        substeps: RK4 sub-steps per control period (None: the fewest with a
            sub-step of at most :data:`MAX_SUBSTEP`).
        friction: Coulomb friction coefficient for the cone check (None: the
            paper's unbounded no-slip friction, no check). The contacts stay
            no-slip either way; a violated cone is reported, not simulated.
        backend: ``"auto"``, ``"c"`` (generated C, compiled and cached) or
            ``"casadi"`` (see :mod:`trackleg_gym.sim.compiled`).

    Raises:
        ValueError: ``dt`` not a positive finite number, ``substeps`` < 1,
            negative friction, unknown backend.
    """

    def __init__(self, robot: Robot, terrain: Terrain | None = None, dt: float = 0.02,
                 substeps: int | None = None, friction: float | None = None, backend: str = "auto"):
        if not isinstance(robot, Robot):
            raise ValueError(f"robot {robot!r} is not a trackleg_gym Robot (use robots.load(name))")  # noqa: TRY004
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise ValueError(f"dt = {dt!r} is not accepted: need a number > 0 (s)") from None
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is not accepted: need a finite number > 0 (s)")
        if substeps is None:
            substeps = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps = {substeps!r} is not accepted: need an integer >= 1")
        if friction is not None:
            friction = float(friction)
            if not (math.isfinite(friction) and friction >= 0):
                raise ValueError(f"friction = {friction!r} is not accepted: need a finite number >= 0")
        if backend not in _compiled.BACKENDS:
            raise ValueError(f"backend {backend!r} is not accepted; use one of {_compiled.BACKENDS}")
        if terrain is not None and not isinstance(terrain, Terrain):
            raise ValueError(f"terrain {terrain!r} is not a trackleg_gym.terrain.Terrain")
        self.robot = robot
        self.terrain = terrain or robot.terrain
        self.dt = dt
        self.substeps = int(substeps)
        self.friction = friction
        self.backend = backend
        self._modes: dict[Any, Mode] = {}
        self._ms_cache: dict[Mode, _ModeStep] = {}
        self._ms_last: tuple = (None, None)
        self._nc = len(robot.contacts)
        self._concave: dict[tuple[str, str], bool] = {}
        self._release_targets: dict[tuple, tuple] = {}

    # ------------------------------------------------------------ helpers
    def mode(self, mode=None) -> Mode:
        """Normalize a mode (``robot.mode``), cached; raises ValueError if unknown."""
        try:
            return self._modes[mode]
        except (KeyError, TypeError):
            pass
        m = self.robot.mode(mode, self.terrain)
        try:
            self._modes[mode] = m
        except TypeError:  # unhashable (dict)
            pass
        return m

    def _ms(self, mode: Mode) -> _ModeStep:
        last = self._ms_last  # by identity first: hashing a Mode costs more than the lookup
        if last[0] is mode:
            return last[1]
        ms = self._ms_cache.get(mode)
        if ms is None:
            ms = self._ms_cache[mode] = _mode_step(self.robot, self.terrain, mode, self.substeps, self.backend)
        self._ms_last = (mode, ms)
        return ms

    def compiled_backend(self, mode=None) -> str:
        """The backend actually used for a mode (``"c"`` or ``"casadi"``)."""
        return self._ms(self.mode(mode)).fn.backend

    def _control(self, u) -> np.ndarray:
        nu = self.robot.nu
        if type(u) is np.ndarray and u.shape == (nu,) and u.dtype == np.float64 and math.isfinite(u.sum()):
            return u.copy()
        try:
            a = np.asarray(u, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"control u = {u!r} is not numeric; expected shape ({nu},) "
                             f"ordered as {self.robot.actuators}") from None
        if a.shape != (nu,):
            if a.size == nu and a.ndim <= 1:
                a = a.reshape(nu)
            else:
                raise ValueError(f"control u has shape {a.shape}; expected ({nu},) ordered as "
                                 f"{self.robot.actuators}")
        if not np.isfinite(a).all():
            raise ValueError(f"control u = {a} is not finite")
        return a

    def _pack(self, q, v, u, dt) -> np.ndarray:
        n = self.robot.nq
        x = np.empty(2 * n + self.robot.nu + 1)
        x[:n] = q
        x[n : 2 * n] = v
        x[2 * n : -1] = u
        x[-1] = dt
        return x

    # ------------------------------------------------------------- states
    def initial_state(self, q, v, mode=None, t: float = 0.0) -> SimState:
        """A validated initial state.

        Args:
            q, v: coordinates and rates (nq,), consistent with the mode's
                constraints (``sim.project_state`` makes a near-consistent
                state consistent).
            mode: contact mode (anything ``robot.mode`` accepts; None = the
                robot's default mode).
            t: start time (s).

        Raises:
            ValueError: wrong shape, non-finite values, unknown mode, a state
                that violates the mode's constraints beyond 1e-8, or a free
                contact penetrating the terrain by more than 1e-6 m.
        """
        r = self.robot
        q = _vector("q", q, r.nq)
        v = _vector("v", v, r.nq)
        m = self.mode(mode)
        ms = self._ms(m)
        dyn = ms.dyn
        ph = dyn.phi(q)
        if ph.size and np.max(np.abs(ph)) > _STATE_TOL:
            k = int(np.argmax(np.abs(ph)))
            raise ValueError(
                f"q violates the position constraints of mode {m}: |phi| = {abs(ph[k]):.3e} > "
                f"{_STATE_TOL:g} (row {k}); sim.project_state(robot, q, v, mode) projects a "
                f"near-consistent state")
        if dyn.nc:
            Av = dyn.A(q) @ v
            if np.max(np.abs(Av)) > _STATE_TOL:
                raise ValueError(
                    f"v violates the velocity constraints A(q) v = 0 of mode {m}: |A v| = "
                    f"{np.max(np.abs(Av)):.3e} > {_STATE_TOL:g} (a free wheel's contact-coordinate "
                    f"rates must be 0); sim.project_state(robot, q, v, mode) projects it")
        if ms.layout.n_events:
            y = ms.fn(self._pack(q, v, np.zeros(r.nu), 0.0))
            E = y[ms.sl_e].reshape(ms.substeps + 1, -1)[0]
            for g, sp in zip(E, ms.specs):
                if sp.kind == "touch-down" and g < -_PENETRATION_TOL:
                    raise ValueError(
                        f"contact {sp.contact!r} penetrates terrain feature {sp.feature!r} (gap "
                        f"function {g:.3e} m) in mode {m}; put it in contact (mode) or lift it")
        return SimState(float(t), q, v, m)

    def contact_forces(self, state: SimState, u) -> dict[str, tuple[float, float]]:
        """Contact forces ``{contact: (tangential, normal)}`` (N) at a state
        under input ``u``."""
        u = self._control(u)
        ms = self._ms(state.mode)
        y = ms.fn(self._pack(state.q, state.v, u, 0.0))
        f = y[ms.sl_f]
        return {c: (float(f[2 * k]), float(f[2 * k + 1])) for k, c in enumerate(ms.active)}

    def contact_forces_batch(self, Q, V, U, modes) -> np.ndarray:
        """Contact forces of N states under inputs ``U`` (one compiled call
        per mode), as an (N, n_contacts, 2) array of (tangential, normal)
        forces (N) ordered as ``robot.contacts``; 0 for contacts not in
        touch. Row i equals :meth:`contact_forces` of state i to round-off
        (this evaluates the KKT system at the given states, that one after
        the step's projection onto the constraints).

        Args:
            Q, V: (N, nq) coordinates and rates.
            U: (N, nu) inputs.
            modes: list of N modes (anything ``robot.mode`` accepts).
        """
        r = self.robot
        n, nu = r.nq, r.nu
        Q = np.asarray(Q, dtype=float)
        N = Q.shape[0]
        X = np.empty((N, 2 * n + nu))
        X[:, :n] = Q
        X[:, n : 2 * n] = V
        X[:, 2 * n :] = np.asarray(U, dtype=float).reshape(N, nu)
        F = np.zeros((N, self._nc, 2))
        for m, ix in self._groups(modes, N).items():
            ms = self._ms(m)
            if not ms.active:
                continue
            fn = ms.forces_fn()
            Y = fn.batch(X[ix]) if ix.size > 1 else fn(X[ix[0]])[None]
            F[ix[:, None], ms.contact_index] = Y.reshape(ix.size, len(ms.active), 2)
        return F

    def _groups(self, modes, N: int) -> dict[Mode, np.ndarray]:
        """Row indices per (normalized) mode; ``modes`` as in :meth:`step_batch`."""
        if modes is None or isinstance(modes, (Mode, str, dict)):
            return {self.mode(modes): np.arange(N)}
        if len(modes) != N:
            raise ValueError(f"modes has {len(modes)} entries; expected {N}")
        if N and isinstance(modes, (list, tuple)) and modes.count(modes[0]) == N:  # the common case: one mode for all (identity first)
            return {self.mode(modes[0]): np.arange(N)}
        # group by object identity first (a batch's rows share a few mode objects), then
        # normalize one representative per group; groups whose modes normalize alike merge
        by_id: dict[int, list[int]] = {}
        for i, m in enumerate(modes):
            ix = by_id.get(id(m))
            if ix is None:
                by_id[id(m)] = [i]
            else:
                ix.append(i)
        gl: dict[Mode, list[list[int]]] = {}
        for ix in by_id.values():  # in order of first row, as a per-row pass would insert them
            gl.setdefault(self.mode(modes[ix[0]]), []).append(ix)
        return {m: (np.asarray(parts[0]) if len(parts) == 1 else np.sort(np.concatenate(parts)))
                for m, parts in gl.items()}

    # --------------------------------------------------------------- step
    def step(self, state: SimState, u) -> tuple[SimState, StepInfo]:
        """Advance ``state`` by ``dt`` under the input ``u`` (N, N m; shape
        (nu,), ordered as ``robot.actuators``), held constant.

        Returns:
            (new state, :class:`StepInfo`). A numerical failure does not
            raise: the last good state is returned with ``info.failure`` set.

        Raises:
            ValueError: a wrong-shaped or non-finite ``u``.
        """
        mode, q0, v0 = state.mode, state.q, state.v
        y = None
        last = self._ms_last  # (:meth:`_ms` inlined: the mode step of the last mode, by identity)
        ms = last[1] if last[0] is mode else (self._ms(mode) if type(mode) is Mode else None)
        fast = ms.fast if ms is not None else None
        if (fast is not None and type(u) is np.ndarray and u.dtype == _F64 and u.shape == ms.u_shape
                and type(q0) is np.ndarray and type(v0) is np.ndarray and q0.shape == ms.q_shape
                and v0.shape == ms.q_shape):
            # the common case, without allocations: write [q, v, u, dt] into the compiled
            # function's input buffer, call it, copy its output once (q, v are views of the copy)
            ev, xp, yp, xb, yb, lo, bb, ny, scale = fast
            n = ms.n
            xb[:n] = q0
            xb[n : 2 * n] = v0
            xb[2 * n : -1] = u
            xb[-1] = self.dt
            # a finite u (a non-finite sum of finite values, or a non-finite q or v, takes the plain
            # path's checks; u raises there)
            if math.isfinite(sum(u.tolist())):
                ev(xp, yp)
                y = yb.copy()
                if (math.isfinite(y.dot(scale)) and _count_nonzero(_greater_equal(y, lo, out=bb)) == ny
                        and y[ms.i_res] <= _RES_TOL):
                    it = iter(y[ms.sl_f].tolist())
                    cf = dict(zip(ms.active, zip(it, it)))
                    ratio, viol = None, ()
                    if self.friction is not None:
                        ratio = {c: (abs(ft) / fn if fn > 0 else math.inf) for c, (ft, fn) in cf.items()}
                        viol = tuple(c for c, rr in ratio.items() if rr > self.friction)
                    return (_tuple_new(SimState, (state.t + self.dt, y[:n], y[n : 2 * n], ms.mode)),
                            _tuple_new(StepInfo, (cf, [], None, ratio, viol)))
                x = xb.copy()  # an event or a failure (or an output beyond the bound): decided below
        if y is None:  # the plain path (any other input; checks and raises as before)
            u = self._control(u)
            ms = self._ms(state.mode)
            x = self._pack(state.q, state.v, u, self.dt)
            y = ms.fn(x)
        n = ms.n
        if (math.isfinite(y.sum()) and y[ms.i_res] <= _RES_TOL
                and not (ms.layout.n_events and (y[ms.sl_e] < ms.tol_flat).any())):
            q, v, mode, t, evs, fail = y[:n], y[n : 2 * n], ms.mode, state.t + self.dt, [], None
        else:  # an event or a failure: the general path
            q, v, t, ms, y, evs, fail = self._advance_one(x, ms, float(state.t), y)
            mode = ms.mode
        if y is None:  # failed, and the forces at the last good state are not finite either
            cf = {}
        else:
            f = y[ms.sl_f].tolist()
            cf = {c: (f[2 * k], f[2 * k + 1]) for k, c in enumerate(ms.active)}
        ratio, viol = None, ()
        if self.friction is not None:
            ratio = {c: (abs(ft) / fn if fn > 0 else math.inf) for c, (ft, fn) in cf.items()}
            viol = tuple(c for c, rr in ratio.items() if rr > self.friction)
        return SimState(t, q, v, mode), StepInfo(cf, evs, fail, ratio, viol)

    def _advance_many(self, X: np.ndarray, mss: list, T0: np.ndarray, Y0: np.ndarray | None = None) -> _Advanced:
        """Integrate K states (rows of X = [q, v, u, dt]) over their dt with
        contact events, in batched compiled calls: per round, one call per
        mode; rows whose event functions trigger get their earliest crossing
        (first triggering sub-step, then the event crossing first by linear
        interpolation there) located by a lock-step Illinois search; the
        event is applied and the rest of the interval goes to the next round.
        ``Y0``: the first round's step values of all rows (one mode), if
        already evaluated.
        """
        K = X.shape[0]
        n = self.robot.nq
        if K <= _ONE_BY_ONE_ROWS:
            # a few rows: one by one costs less than the batched bookkeeping (and decides the same;
            # with fewer than LANE_MIN_ROWS rows both evaluate on the scalar kernel)
            out = _Advanced(np.empty((K, n)), np.empty((K, n)), np.array(T0, float), list(mss), [None] * K,
                            [[] for _ in range(K)], [None] * K)
            for k in range(K):
                q, v, t, msk, y, evs, fail = self._advance_one(X[k], mss[k], float(T0[k]),
                                                               None if Y0 is None else Y0[k])
                out.Q[k], out.V[k], out.T[k] = q, v, t
                out.ms[k], out.Y[k], out.events[k], out.failure[k] = msk, y, evs, fail
            return out
        X = X.copy()
        T = np.array(T0, float)
        out = _Advanced(np.empty((K, n)), np.empty((K, n)), T, list(mss), [None] * K,
                        [[] for _ in range(K)], [None] * K)
        # per row, created when first needed: held contacts, and contact -> (feature, time) lifted off
        held: dict[int, set[tuple[str, str]]] = {}
        lifted: dict[int, dict[str, tuple[str, float]]] = {}
        pending = np.arange(K)
        for rnd in range(_MAX_EVENTS_PER_STEP):
            if pending.size == 0:
                return out
            if rnd and pending.size <= _ONE_BY_ONE_ROWS:
                # the last few rows (no later batch can reach LANE_MIN_ROWS): one by one, with
                # what the rounds so far recorded and the rest of the event budget
                for i in pending.tolist():
                    q, v, t, msk, y, _, fail = self._advance_one(
                        X[i], out.ms[i], float(out.T[i]), None, out.events[i], held.setdefault(i, set()),
                        lifted.setdefault(i, {}),
                        _MAX_EVENTS_PER_STEP - rnd)
                    out.Q[i], out.V[i], out.T[i] = q, v, t
                    out.ms[i], out.Y[i], out.failure[i] = msk, y, fail
                return out
            pl = pending.tolist()
            ms0 = out.ms[pl[0]]
            groups: dict[int, tuple[_ModeStep, list[int]]] = {}
            if all(out.ms[i] is ms0 for i in pl):  # the common case: one mode
                groups[id(ms0)] = (ms0, pl)
            else:
                for i in pl:
                    groups.setdefault(id(out.ms[i]), (out.ms[i], []))[1].append(i)
            nxt: list[int] = []
            for ms, idx in groups.values():
                idx = np.asarray(idx)
                if Y0 is not None:  # the first round's values, already evaluated (one mode)
                    Y, Y0 = Y0, None
                else:
                    Y = ms.fn.batch(X[idx])
                ns, ne = ms.substeps, ms.layout.n_events
                ok = np.isfinite(Y.sum(axis=1)) & (Y[:, ms.i_res] <= _RES_TOL)
                for r in np.nonzero(~ok)[0].tolist():
                    # the projection did not converge (or not finite): this row goes on one by one
                    # (halving retries, :meth:`_advance_one`), with its record so far, exactly as the
                    # single-state path would
                    i = int(idx[r])
                    q, v, t, msk, y, _, fail = self._advance_one(
                        X[i], ms, float(out.T[i]), Y[r], out.events[i], held.setdefault(i, set()),
                        lifted.setdefault(i, {}), _MAX_EVENTS_PER_STEP - rnd)
                    out.Q[i], out.V[i], out.T[i] = q, v, t
                    out.ms[i], out.Y[i], out.failure[i] = msk, y, fail
                if ne:
                    E = Y[:, ms.sl_e].reshape(len(idx), ns + 1, ne)
                    trig = E < -ms.tol
                    if held:
                        for r, i in enumerate(idx.tolist()):
                            if held.get(i):
                                trig[r][:, [ms.hold_col[h] for h in held[i] if h in ms.hold_col]] = False
                    hit = ok & trig.any(axis=(1, 2))
                else:
                    hit = np.zeros(len(idx), bool)
                done = np.nonzero(ok & ~hit)[0]
                if done.size:
                    di = idx[done]
                    out.Q[di], out.V[di] = Y[done, :n], Y[done, n : 2 * n]
                    out.T[di] += X[di, -1]
                    for r, i in zip(done.tolist(), di.tolist()):
                        out.ms[i], out.Y[i] = ms, Y[r]
                rows = np.nonzero(hit)[0]
                if rows.size == 0:
                    continue
                # first triggering boundary and the event crossing first there (at the
                # boundary 0: the deepest in units of its tolerance; else: the earliest
                # linear-interpolation fraction; ties: the lowest column)
                tr = trig[rows]
                jj = np.argmax(tr.any(axis=2), axis=1)
                ar = np.arange(rows.size)
                t_j = tr[ar, jj]
                g1 = E[rows, jj]
                g0 = E[rows, np.maximum(jj - 1, 0)]
                with np.errstate(divide="ignore", invalid="ignore"):
                    frac = np.where(g0 > 0, g0 / np.maximum(g0 - g1, 1e-300), 0.0)
                    score = np.where((jj == 0)[:, None], g1 / ms.tol, frac)
                cols = np.argmin(np.where(t_j, score, np.inf), axis=1)
                tau, YB, fine = self._roots(ms, X[idx[rows]], cols, jj, E[rows],
                                      ms.start_states(X[idx[rows]], Y[rows], jj))
                # the events, one batched call per event column; then the release probes, one per
                # (target mode, released contact)
                applied: dict[int, Any] = {}
                for k in np.nonzero(~fine)[0].tolist():
                    r = rows[k]
                    self._fail_row(out, int(idx[r]), X[idx[r]], ms,
                                   f"numerical failure while locating a {ms.specs[int(cols[k])].kind} event")
                kf = np.nonzero(fine)[0]
                for col in np.unique(cols[kf]).tolist():
                    ks = kf[cols[kf] == col]
                    Qe, Ve = YB[ks, :n], YB[ks, n : 2 * n]
                    TE = out.T[idx[rows[ks]]] + tau[ks]
                    ks = ks.tolist()
                    Ue = X[idx[rows[ks]], 2 * n : -1]
                    He = [held.get(i) for i in idx[rows[ks]].tolist()] if held else None
                    for k, res in zip(ks, self._apply_many(ms, col, Qe, Ve, TE, Ue, He)):
                        applied[k] = res
                probes: dict[tuple, list[int]] = {}
                for k, res in applied.items():
                    if not isinstance(res, str) and res[4] is not None:
                        probes.setdefault((id(res[2]), res[4]), []).append(k)
                separates: dict[int, bool] = {}
                for (_, probe), ks in probes.items():
                    target = applied[ks[0]][2]
                    U_ = X[idx[rows[ks]], 2 * n : -1]
                    sep = self._separates_many(target, np.array([applied[k][0] for k in ks]),
                                               np.array([applied[k][1] for k in ks]), U_, *probe)
                    separates.update(zip(ks, sep.tolist()))
                ri = idx[rows]
                rows_i = ri.tolist()
                if applied:  # event times, and the rest of each row's interval
                    ka = np.fromiter(applied, int, len(applied))
                    out.T[ri[ka]] += tau[ka]
                rem_l = np.maximum(0.0, X[ri, -1] - tau).tolist()
                moved_i, moved_q, moved_v, moved_rem = [], [], [], []
                ev_rows: list[tuple[int, list, int]] = []  # (row, its new events, index in moved_*)
                for k, res in applied.items():
                    i = rows_i[k]
                    if isinstance(res, str):
                        xe = X[i].copy()
                        xe[:n], xe[n : 2 * n] = YB[k, :n], YB[k, n : 2 * n]
                        self._fail_row(out, i, xe, ms, res)
                        continue
                    qn, vn, target, new_evs, probe = res
                    rem = rem_l[k]
                    if probe is not None and not separates[k]:
                        # released, the contact would sink back at once (no-slip contacts
                        # can do this, cf. Painleve): keep it, tensile, until release becomes
                        # consistent; the row goes on one by one (the release search of
                        # :meth:`_advance_one`), with its record so far
                        sp = ms.specs[int(cols[k])]
                        hk = (sp.contact, sp.kind)
                        held.setdefault(i, set()).add(hk)
                        xh = X[i].copy()
                        xh[:n], xh[n : 2 * n], xh[-1] = YB[k, :n], YB[k, n : 2 * n], rem
                        q, v, t, msk, y, _, fail = self._advance_one(
                            xh, ms, float(out.T[i]), None, out.events[i], held[i], lifted.setdefault(i, {}),
                            _MAX_EVENTS_PER_STEP - rnd - 1, {hk})
                        out.Q[i], out.V[i], out.T[i] = q, v, t
                        out.ms[i], out.Y[i], out.failure[i] = msk, y, fail
                        continue
                    else:
                        for e in new_evs:
                            if e.kind == "lift-off":
                                lifted.setdefault(i, {})[e.contact] = (e.feature, e.time)
                            elif e.kind == "touch-down":
                                lf = lifted[i].get(e.contact) if i in lifted else None
                                if lf is not None and lf[0] == e.feature and e.time - lf[1] <= _RETOUCH_TIME:
                                    # back on the feature it left a moment ago: it stays in contact
                                    # (held, tensile if need be) for the rest of this step
                                    held.setdefault(i, set()).add((e.contact, "lift-off"))
                        if new_evs:
                            ev_rows.append((i, new_evs, len(moved_i)))
                        out.ms[i] = target
                    moved_i.append(i)
                    moved_q.append(qn)
                    moved_v.append(vn)
                    moved_rem.append(rem)
                if moved_i:
                    Qm, Vm = np.array(moved_q), np.array(moved_v)  # fresh arrays: the events' states
                    X[moved_i, :n] = Qm
                    X[moved_i, n : 2 * n] = Vm
                    X[moved_i, -1] = moved_rem
                    nxt.extend(moved_i)
                    for i, new_evs, m in ev_rows:  # the state after the change, a row of Qm, Vm
                        for j, e in enumerate(new_evs):
                            d = e.__dict__
                            d["q"], d["v"] = (Qm[m], Vm[m]) if j == 0 else (Qm[m].copy(), Vm[m].copy())
                        out.events[i].extend(new_evs)
            pending = np.asarray(nxt, int)
        for i in pending:
            self._fail_row(out, int(i), X[i], out.ms[i], self._zeno_message(out.events[int(i)]))
        return out

    def _zeno_message(self, evs: list) -> str:
        msg = f"more than {_MAX_EVENTS_PER_STEP} contact events in one step (Zeno)"
        last = [e for e in evs[-6:] if e.kind == "touch-down"]
        pair = {e.feature for e in last}
        if len(last) >= 4 and len({e.contact for e in last}) == 1 and len(pair) == 2:
            feats = _features(self.terrain)
            for name, (f, _) in feats.items():
                if f.kind == "vertex" and not f.convex and pair == {f"seg{f.index - 1}", f"seg{f.index}"}:
                    return (f"{msg}: contact {last[0].contact!r} is wedged in the concave corner {name} "
                            f"between {min(pair)} and {max(pair)}, and neither wedge is consistent "
                            f"(no-slip on one face with a normal contact on the other: the impact pulls "
                            f"on the no-slip face); this model has no mode with both faces slipping, so "
                            f"the contact cannot rest in that corner")
        return msg

    def _advance_one(self, x: np.ndarray, ms: _ModeStep, t: float, y: np.ndarray | None = None,
                     events: list | None = None, held: set[tuple[str, str]] | None = None,
                     lifted: dict[str, tuple[str, float]] | None = None, budget: int = _MAX_EVENTS_PER_STEP,
                     pending: set[tuple[str, str]] | None = None):
        """:meth:`_advance_many` of one state in plain Python (the same steps
        and decisions, a fraction of the overhead). ``y``: ``ms.fn(x)`` if
        already evaluated; ``events``, ``held``, ``lifted``, ``budget``: the
        row's record so far when :meth:`_advance_many` hands it over (events
        are appended to ``events``). Returns (q, v, t, mode step, y, events,
        failure)."""
        n = self.robot.nq
        x = x.copy()
        events = [] if events is None else events
        held = set() if held is None else held
        lifted = {} if lifted is None else lifted
        pending = set() if pending is None else pending  # held contacts awaiting their release

        def fail(xf, msf, msg):
            xx = xf.copy()
            xx[-1] = 0.0
            yf = msf.fn(xx)
            return xf[:n].copy(), xf[n : 2 * n].copy(), t, msf, (yf if np.isfinite(yf).all() else None), events, msg

        rest = 0.0  # time still to integrate after this call's interval (halving retries)
        halvings = 0
        calls = 0
        while calls < budget:
            if y is None:
                y = ms.fn(x)
            if not (math.isfinite(y.sum()) and y[ms.i_res] <= _RES_TOL):
                if halvings < _MAX_HALVINGS and float(x[-1]) > 0.0:
                    # the projection did not converge (or the state is not finite): the
                    # integration error of this interval is too large for the projection's
                    # Gauss-Newton iterations; retry its first half, the rest after it
                    h = 0.5 * float(x[-1])
                    rest += float(x[-1]) - h
                    x[-1] = h
                    halvings += 1
                    y = None
                    continue
                return fail(x, ms, self._check(y, ms) or "non-finite values")
            ne = ms.layout.n_events
            if ne:
                ye = y[ms.sl_e]
                hl = np.flatnonzero(ye < ms.tol_flat).tolist()  # (boundary, column) pairs, boundary-major
                if held and hl:
                    hc = {ms.hold_col[h] for h in held if h in ms.hold_col}
                    if hc:
                        hl = [p for p in hl if p % ne not in hc]
            if not ne:
                hl = []
            rel = self._release_candidate(ms, x, y, pending) if pending else None
            if not hl and rel is None:
                if rest > 0.0:  # a halved interval done: on to the rest of the step
                    t += float(x[-1])
                    x[:n], x[n : 2 * n], x[-1] = y[:n], y[n : 2 * n], rest
                    rest = 0.0
                    y = None
                    continue
                return y[:n], y[n : 2 * n], t + float(x[-1]), ms, y, events, None
            col = -1
            if hl:
                # first triggering boundary and the event crossing first there (as in _advance_many;
                # in Python floats: the same divisions and comparisons, ties to the lowest column)
                j = hl[0] // ne
                lo = j * ne
                c = [p - lo for p in hl if p < lo + ne]
                el = ye.tolist()
                if j == 0:
                    tl = ms.tol_list
                    sc = [el[k] / tl[k] for k in c]
                else:
                    o = lo - ne
                    sc = [(el[o + k] / max(el[o + k] - el[lo + k], 1e-300) if el[o + k] > 0 else 0.0) for k in c]
                col = c[sc.index(min(sc))]
            if rel is not None and (col < 0 or rel[0] < j or (rel[0] == j and rel[1] < min(sc))):
                # a held contact's release becomes consistent first
                j, _, key, col, Er, value = rel
                s0 = x[: 2 * n] if j <= 1 else y[ms.layout.bound(j - 1)]
                tau, yb = self._root1(ms, x, 0, j, Er, s0, value, _release.RELEASE_TOL)
                if yb is None:
                    return fail(x, ms, "numerical failure while locating a release")
                qe, ve = yb[:n].copy(), yb[n : 2 * n].copy()
                te = t + tau
                rem = max(0.0, float(x[-1]) - tau) + rest
                rest = 0.0
                calls += 1
                t = te
                pending.discard(key)
                held.discard(key)
                k = ms.contact_index_of.get(key[0])
                if k is not None and yb[ms.sl_f][2 * k + 1] >= 0.0:
                    # compressive again before release became consistent: no longer held (its
                    # lift-off event decides from here)
                    x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
                    y = None
                    continue
                res = self._apply(ms, col, qe, ve, te, x[2 * n : -1], held)
                if isinstance(res, str):
                    xe = x.copy()
                    xe[:n], xe[n : 2 * n] = qe, ve
                    return fail(xe, ms, res)
                qn, vn, target, new_evs, _ = res  # (consistent by construction: no release probe)
                for e in new_evs:
                    if e.kind == "lift-off":
                        lifted[e.contact] = (e.feature, e.time)
                events.extend(_set_state(new_evs, qn, vn))
                ms = target
                x[:n], x[n : 2 * n], x[-1] = qn, vn, rem
                y = None
                continue
            E = ye.reshape(ms.substeps + 1, ne)
            s0 = x[: 2 * n] if j <= 1 else y[ms.layout.bound(j - 1)]
            tau, yb = self._root1(ms, x, col, j, E, s0)
            if yb is None:
                return fail(x, ms, f"numerical failure while locating a {ms.specs[col].kind} event")
            qe, ve = yb[:n].copy(), yb[n : 2 * n].copy()
            te = t + tau
            res = self._apply(ms, col, qe, ve, te, x[2 * n : -1], held)
            t = te
            if isinstance(res, str):
                xe = x.copy()
                xe[:n], xe[n : 2 * n] = qe, ve
                return fail(xe, ms, res)
            qn, vn, target, new_evs, probe = res
            rem = max(0.0, float(x[-1]) - tau) + rest
            rest = 0.0
            calls += 1
            if probe is not None and not self._separates(target, qn, vn, x[2 * n : -1], *probe):
                # released, the contact would sink back at once: held, tensile, until release
                # becomes consistent (the release search, sim.release) or the step ends
                sp = ms.specs[col]
                held.add((sp.contact, sp.kind))
                pending.add((sp.contact, sp.kind))
                x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
            else:
                for e in new_evs:
                    if e.kind == "lift-off":
                        lifted[e.contact] = (e.feature, e.time)
                    elif e.kind == "touch-down":
                        lf = lifted.get(e.contact)
                        if lf is not None and lf[0] == e.feature and e.time - lf[1] <= _RETOUCH_TIME:
                            held.add((e.contact, "lift-off"))  # back on it at once: stays in contact
                            pending.discard((e.contact, "lift-off"))
                events.extend(_set_state(new_evs, qn, vn))
                ms = target
                x[:n], x[n : 2 * n], x[-1] = qn, vn, rem
            y = None
        return fail(x, ms, self._zeno_message(events))

    def _release_target(self, ms: _ModeStep, col: int):
        """The mode step that event ``col`` of ``ms`` switches to and the
        release function of its probe (``_ModeStep.release_fn``; None if the
        probe has no gap), cached."""
        key = (ms, col)
        got = self._release_targets.get(key)
        if got is None:
            sp = ms.specs[col]
            md = ms.mode.as_dict()
            prev = md.get(sp.contact)
            if sp.kind == "wedge-release":
                target, probe = self._ms(ms.mode), (sp.contact, sp.feature)
            elif sp.kind == "wedge-slide":
                md[sp.contact] = sp.feature
                target, probe = self._ms(Mode(tuple((c, md[c]) for c in self.robot.contacts if c in md))), \
                    (sp.contact, prev)
            else:  # lift-off
                md.pop(sp.contact, None)
                target, probe = self._ms(Mode(tuple((c, md[c]) for c in self.robot.contacts if c in md))), \
                    (sp.contact, sp.feature)
            got = self._release_targets[key] = (target, target.release_fn(*probe))
        return got

    def _release_candidate(self, ms: _ModeStep, x: np.ndarray, y: np.ndarray, pending: set):
        """The held contact (of ``pending``) whose release becomes consistent
        first in the call ``x -> y`` of ``ms``: its free-flight gap
        acceleration (:mod:`trackleg_gym.sim.release`) at the sub-step
        boundaries, the first boundary where it exceeds
        :data:`~trackleg_gym.sim.release.RELEASE_TOL` and the score there (as
        for the event columns: at boundary 0 the depth in units of the
        tolerance, else the linear-interpolation fraction). Returns (boundary,
        score, hold key, event column, event values (substeps + 1, 1),
        value function of a one-sub-step output) or None."""
        n, ns = ms.n, ms.substeps
        u = x[2 * n : -1]
        best = None
        for key in sorted(pending):
            col = ms.hold_col.get(key)
            if col is None:
                continue
            _, fnr = self._release_target(ms, col)
            if fnr is None:
                continue
            X = np.empty((ns + 1, fnr.nx))
            X[0, : 2 * n] = x[: 2 * n]
            for j in range(1, ns):
                X[j, : 2 * n] = y[ms.layout.bound(j)]
            X[ns, : 2 * n] = y[: 2 * n]
            X[:, 2 * n :] = u
            R = -np.array([fnr(X[j])[0] for j in range(ns + 1)])
            trig = np.flatnonzero(R < -_release.RELEASE_TOL)
            if trig.size == 0:
                continue
            j = int(trig[0])
            if j == 0:
                score = float(R[0]) / _release.RELEASE_TOL
            else:
                g0, g1 = float(R[j - 1]), float(R[j])
                score = g0 / max(g0 - g1, 1e-300) if g0 > 0 else 0.0
            if best is None or (j, score) < (best[0], best[1]):
                def value(yy, fnr=fnr, u=u):
                    xr = np.concatenate([yy[: 2 * n], u])
                    return -float(fnr(xr)[0])

                best = (j, score, key, col, R[:, None], value)
        return best

    def _fail_row(self, out: _Advanced, i: int, x: np.ndarray, ms: _ModeStep, msg: str) -> None:
        """Record a failure: keep the state at the start of the failed call."""
        n = self.robot.nq
        out.Q[i], out.V[i] = x[:n], x[n : 2 * n]
        out.ms[i], out.failure[i] = ms, msg
        xx = x.copy()
        xx[-1] = 0.0
        y = ms.fn(xx)
        out.Y[i] = y if np.isfinite(y).all() else None

    def _roots(self, ms: _ModeStep, X: np.ndarray, cols: np.ndarray, jj: np.ndarray, E: np.ndarray,
               S0: np.ndarray):
        """Lock-step Illinois (modified regula falsi) search, one event
        function per row, between the sub-step boundaries ``jj - 1`` and
        ``jj`` of each row's interval: each trial time ``c`` is one sub-step
        of length ``c - t_{jj-1}`` from the boundary state ``S0`` (rows
        ``[q; v]``, see ``_ModeStep.start_states``). Returns tau (R,), y at
        tau on the crossed side in the one-sub-step layout (R, ny1), and
        whether that y is finite (R,)."""
        R = X.shape[0]
        if R <= _ONE_BY_ONE_ROWS:  # row by row: the same arithmetic on the same (scalar) kernel
            tau = np.empty(R)
            YB = np.zeros((R, ms.sub_fn().ny))
            fine = np.ones(R, bool)
            for k in range(R):
                t1, y1 = self._root1(ms, X[k], int(cols[k]), int(jj[k]), E[k], S0[k])
                tau[k] = t1
                if y1 is None:
                    fine[k] = False
                else:
                    YB[k] = y1
            return tau, YB, fine
        fn = ms.sub_fn()
        h = X[:, -1] / ms.substeps
        i_last = ms.layout.off_events + ms.layout.n_events
        a = np.maximum(jj - 1, 0) * h
        t0 = a.copy()  # the boundary the one-sub-step calls start from
        b = jj * h
        ar = np.arange(R)
        fa = np.where(jj > 0, E[ar, np.maximum(jj - 1, 0), cols], 0.0)
        fb = E[ar, jj, cols]
        tau = np.zeros(R)
        todo = jj > 0
        done0 = ~todo  # immediate (at the interval start)
        tol_t = 1e-12 * np.maximum(1.0, X[:, -1])
        gtol = 0.1 * ms.tol[cols]
        side = np.zeros(R, int)
        # already crossed at the bracket start (within tolerance): take it
        at_a = todo & (fa <= 0)
        todo &= ~at_a
        tau[at_a] = a[at_a]
        fresh_b = np.zeros(R, bool)
        XX = X.copy()
        XX[:, : S0.shape[1]] = S0
        YB = np.zeros((R, fn.ny))
        ybad = np.zeros(R, bool)  # the last fresh evaluation was not finite
        for _ in range(100):
            act = np.nonzero(todo)[0]
            if act.size == 0:
                break
            aa, ba, fa_, fb_ = a[act], b[act], fa[act], fb[act]
            c = (aa * fb_ - ba * fa_) / (fb_ - fa_)
            bad = ~((aa < c) & (c < ba))
            c[bad] = 0.5 * (aa[bad] + ba[bad])
            XX[act, -1] = c - t0[act]
            Yc = fn.batch(XX[act]) if act.size > 1 else fn(XX[act[0]])[None, :]
            fc = Yc[np.arange(act.size), i_last + cols[act]]
            fin = np.isfinite(Yc.sum(axis=1))
            g = gtol[act]
            # not finite: stop there (the failure is reported by the caller)
            nf = act[~fin]
            todo[nf], tau[nf], ybad[nf], fresh_b[nf] = False, c[~fin], True, True
            neg = fin & (fc < 0)
            near = fin & ~neg & (fc <= g)
            pos = fin & ~neg & ~near
            take = neg | near  # the crossed (or at-zero) side moves to c
            ti = act[take]
            b[ti], fb[ti], YB[ti], ybad[ti], fresh_b[ti] = c[take], fc[take], Yc[take], False, True
            ni = act[neg]
            fa[ni[side[ni] == -1]] *= 0.5  # Illinois: the stale end's value is halved
            side[ni] = -1
            todo[act[(neg & (-fc <= g)) | near]] = False
            pi = act[pos]
            a[pi], fa[pi] = c[pos], fc[pos]
            fb[pi[side[pi] == 1]] *= 0.5
            side[pi] = 1
            still = act[todo[act]]
            todo[still[b[still] - a[still] <= tol_t[still]]] = False
        # rows whose b side was never evaluated afresh (and at_a / immediate rows)
        need = (~fresh_b) & (jj > 0) & ~at_a
        tau[need] = b[need]
        ev_rows = np.nonzero(need | at_a | done0)[0]
        if ev_rows.size:
            XX[ev_rows, -1] = tau[ev_rows] - t0[ev_rows]
            Ye = fn.batch(XX[ev_rows]) if ev_rows.size > 1 else fn(XX[ev_rows[0]])[None, :]
            YB[ev_rows] = Ye
            ybad[ev_rows] = ~np.isfinite(Ye).all(axis=1)
        good_b = fresh_b & ~ybad
        tau[good_b] = b[good_b]
        return tau, YB, ~ybad

    def _root1(self, ms: _ModeStep, x: np.ndarray, col: int, j: int, E: np.ndarray, s0: np.ndarray,
               value=None, tol: float | None = None):
        """:meth:`_roots` of one row in Python floats (the same arithmetic and
        decisions; a fraction of the overhead). ``value``: the event
        function as ``value(y) -> float`` of a one-sub-step output ``y``
        (default: event column ``col`` at the sub-step's end), with the
        tolerance ``tol`` (default the column's) and its values at the
        sub-step boundaries in ``E[:, col]`` (the release search of
        :mod:`trackleg_gym.sim.release` passes its own)."""
        h = float(x[-1]) / ms.substeps
        i_c = ms.layout.off_events + ms.layout.n_events + col
        if value is None:
            def value(y):
                return float(y[i_c])
        a, b = max(j - 1, 0) * h, j * h
        t0 = a  # the boundary the one-sub-step calls start from
        fa = float(E[j - 1, col]) if j > 0 else 0.0
        fb = float(E[j, col])
        xx = x.copy()
        xx[: len(s0)] = s0
        fn = ms.sub_fn()
        if j == 0 or fa <= 0:  # immediate, or already crossed at the bracket start: take it
            tau = 0.0 if j == 0 else a
            xx[-1] = 0.0
            y = fn(xx)
            return tau, (y if np.isfinite(y).all() else None)
        tol_t = 1e-12 * max(1.0, float(x[-1]))
        g = 0.1 * float(ms.tol[col] if tol is None else tol)
        side = 0
        yb = None
        for _ in range(100):
            c = (a * fb - b * fa) / (fb - fa)
            if not (a < c < b):
                c = 0.5 * (a + b)
            xx[-1] = c - t0
            y = fn(xx)
            fc = value(y)
            if not math.isfinite(y.sum()):
                return c, None
            if fc < 0:
                b, fb, yb = c, fc, y
                if side == -1:
                    fa *= 0.5
                side = -1
                if -fc <= g:
                    break
            elif fc <= g:
                b, fb, yb = c, fc, y
                break
            else:
                a, fa = c, fc
                if side == 1:
                    fb *= 0.5
                side = 1
            if b - a <= tol_t:
                break
        if yb is None:  # the b side was never evaluated afresh
            xx[-1] = b - t0
            y = fn(xx)
            return b, (y if np.isfinite(y).all() else None)
        return b, yb

    def _separates(self, ms: _ModeStep, q, v, u, contact: str, feature: str) -> bool:
        """Whether a released contact moves away from its feature: probe the
        motion in the new mode over 1 % of a control period."""
        col = ms.touch_col.get((contact, feature))
        if col is None:
            return True
        y = ms.sub_fn()(self._pack(q, v, u, 0.01 * self.dt))  # one sub-step of 1 % of dt
        if not np.isfinite(y).all():
            return True
        o, ne = ms.layout.off_events, ms.layout.n_events
        return bool(y[o + ne + col] >= y[o + col])

    def _check(self, y: np.ndarray, ms: _ModeStep) -> str | None:
        if not math.isfinite(y.sum()) and not np.isfinite(y).all():
            return (f"non-finite state or force in mode {ms.mode} (singular or indefinite KKT "
                    f"system, or the state blew up)")
        if y[ms.i_res] > _RES_TOL:
            return f"constraint projection did not converge in mode {ms.mode}: |phi| = {y[ms.i_res]:.3e}"
        return None

    def _apply(self, ms: _ModeStep, col: int, q, v, te: float, u: np.ndarray | None = None,
               held: set | None = None):
        """Apply event ``col`` of ``ms`` at (q, v). Returns (q, v, target
        mode step, events, probe) or a failure message; ``probe`` is None or
        the (contact, feature) just released, to check that it separates.
        ``u``: the step's input (with it, a touch-down whose impact pulls on
        other contacts takes a consistent active set, see
        :meth:`_impact_active_set`). ``held``: the row's held (contact, kind)
        pairs; a contact held in contact (``(c, "lift-off")``: it touched the
        feature it had just left again) is not released by an impact's
        active set either, it stays, tensile if need be, for the rest of the
        step (else a cascade of touch-downs and impact lift-offs at one
        instant can go on without end)."""
        sp = ms.specs[col]
        stay = {c for c, k in held if k == "lift-off"} if held else set()
        md = ms.mode.as_dict()
        prev = md.get(sp.contact)
        contacts = self.robot.contacts
        if sp.kind == "terrain-end":
            return (f"contact {sp.contact!r} ran off the modelled terrain at the end of feature "
                    f"{sp.feature!r} at t = {te:.6g} s")
        if sp.kind == "wedge-release":  # B lets go: roll on A
            target = self._ms(ms.mode)
            qn, vn, _, _ = target.enter(q, v)
            return qn, vn, target, [_event(te, sp.contact, sp.feature, "lift-off", sp.feature)], \
                (sp.contact, sp.feature)
        if sp.kind == "wedge-slide":  # A lets go: roll on B
            md[sp.contact] = sp.feature
            target = self._ms(Mode(tuple((c, md[c]) for c in contacts if c in md)))
            qn, vn, _, _ = target.enter(q, v)
            return qn, vn, target, [_event(te, sp.contact, sp.feature, "feature-change", prev)], \
                (sp.contact, prev)
        if sp.kind == "touch-down" and prev is not None and self._is_concave(prev, sp.feature):
            out = self._try_wedge(ms, sp, q, v, te, prev)
            if out is not None:
                return out
        evs = []
        if sp.kind == "lift-off":
            md.pop(sp.contact, None)
            evs.append(_event(te, sp.contact, sp.feature, "lift-off", prev))
        else:
            md[sp.contact] = sp.feature
            evs.append(_event(te, sp.contact, sp.feature, sp.kind, prev))
        probe = (sp.contact, sp.feature) if sp.kind == "lift-off" else None
        for _ in range(len(contacts) + 1):
            mode = Mode(tuple((c, md[c]) for c in contacts if c in md))  # valid by construction
            target = self._ms(mode)
            qn, vn, imp_a, res = target.enter(q, v)
            if res > _RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                try:  # far from the new constraints: the iterative numeric path
                    qn, vn, lam, dyn = _enter_mode(self.robot, self.terrain, mode, q, v)
                except (ValueError, np.linalg.LinAlgError) as e:
                    return f"could not switch to mode {mode} at t = {te:.6g} s ({sp.kind} of {sp.contact!r}): {e}"
                imp = dyn.contact_forces(qn, lam)
            else:
                imp = {c: (float(imp_a[k, 0]), float(imp_a[k, 1])) for k, c in enumerate(target.active)}
            if sp.kind != "touch-down" or not imp:
                return qn, vn, target, evs, probe
            # active set: an impact may not pull on another contact
            tol = 1e-9 * (1.0 + max(abs(b) for _, b in imp.values()))
            pulling = [c for c, (_, fn) in imp.items() if fn < -tol and c != sp.contact and c not in stay]
            if not pulling:
                return qn, vn, target, evs, probe
            if u is not None and len(evs) == 1:
                found = self._impact_active_set(sp, md, q, v, te, u, stay)
                if found is not None:
                    return (*found[:3], evs + found[3], probe)
            for c in pulling:
                evs.append(_event(te, c, md[c], "lift-off", md[c]))
                md.pop(c)
        return f"impact active set did not settle at t = {te:.6g} s"

    def _impact_active_set(self, sp, md: dict, q, v, te: float, u: np.ndarray, stay: set):
        """A touch-down of ``sp.contact`` whose plastic impact with every
        current contact kept pulls on some of them: the largest set ``S`` of
        the other contacts (in contact order) such that the impact onto ``S``
        plus the touching contact pulls on none of them and every contact
        left out separates from its feature afterwards (the release probe of
        :meth:`_separates`). Both conditions together are the complementarity
        of a simultaneous plastic impact (impulse >= 0, separating velocity
        >= 0, one of them zero); dropping every pulled contact at once, the
        rule without ``u``, can leave a dropped contact approaching its
        feature, which touches down again at the same instant, pulls on
        another, and so on (an event cascade at one instant that ends in the
        Zeno failure). The contacts in ``stay`` are kept whatever their
        impulse. Returns (q, v, target mode step, lift-off events) or None if
        no such set exists (then the caller's rule applies)."""
        from itertools import combinations

        contacts = self.robot.contacts
        others = [c for c in contacts if c in md and c != sp.contact and c not in stay]
        fixed = tuple(c for c in contacts if c in md and c in stay and c != sp.contact)
        for size in range(len(others) - 1, -1, -1):
            for keep in combinations(others, size):
                md2 = {c: md[c] for c in (*keep, *fixed, sp.contact)}
                mode = Mode(tuple((c, md2[c]) for c in contacts if c in md2))
                target = self._ms(mode)
                qn, vn, imp_a, res = target.enter(q, v)
                if res > _RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                    continue
                tol = 1e-9 * (1.0 + float(np.abs(imp_a[:, 1]).max(initial=0.0)))
                if any(imp_a[k, 1] < -tol for k, c in enumerate(target.active) if c != sp.contact and c not in stay):
                    continue
                dropped = [c for c in others if c not in keep]
                if all(self._separates(target, qn, vn, u, c, md[c]) for c in dropped):
                    return qn, vn, target, [_event(te, c, md[c], "lift-off", md[c]) for c in dropped]
        return None

    def _is_concave(self, a: str, b: str) -> bool:
        key = (a, b)
        c = self._concave.get(key)
        if c is None:
            c = self._concave[key] = concave_neighbours(self.terrain, a, b)
        return c

    def _apply_many(self, ms: _ModeStep, col: int, Q: np.ndarray, V: np.ndarray, TE,
                    U: np.ndarray | None = None, H: list | None = None) -> list:
        """:meth:`_apply` of one event on K states at once (the mode entries
        in one compiled call); rows the batched path cannot settle (an entry
        far from the new constraints, an impact that pulls on another
        contact) go through :meth:`_apply`. Same results as :meth:`_apply`."""
        sp = ms.specs[col]
        K = len(Q)
        if sp.kind == "terrain-end" or K == 1:
            return [self._apply(ms, col, Q[k], V[k], float(TE[k]), None if U is None else U[k], None if H is None else H[k]) for k in range(K)]
        TEl = np.asarray(TE, float).tolist()
        md = ms.mode.as_dict()
        prev = md.get(sp.contact)
        contacts = self.robot.contacts
        out: list = [None] * K
        if sp.kind in ("wedge-release", "wedge-slide"):
            if sp.kind == "wedge-release":
                target = self._ms(ms.mode)
                kind, prev_e, probe = "lift-off", sp.feature, (sp.contact, sp.feature)
            else:
                md[sp.contact] = sp.feature
                target = self._ms(Mode(tuple((c, md[c]) for c in contacts if c in md)))
                kind, prev_e, probe = "feature-change", prev, (sp.contact, prev)
            Qn, Vn, _, _ = target.enter_batch(Q, V)
            return [(Qn[k], Vn[k], target, [_event(TEl[k], sp.contact, sp.feature, kind, prev_e)],
                     probe) for k in range(K)]
        rest = np.arange(K)
        if sp.kind == "touch-down" and prev is not None and self._is_concave(prev, sp.feature):
            target = _mode_step(self.robot, self.terrain, ms.mode, self.substeps, self.backend,
                                (sp.contact, sp.feature))
            Qn, Vn, Imp, Res = target.enter_batch(Q, V)
            fin = np.isfinite(Qn).all(axis=1) & np.isfinite(Vn).all(axis=1)
            tol = 1e-9 * (1.0 + np.abs(Imp).max(axis=(1, 2), initial=0.0))
            ok = (Res <= _RES_TOL) & fin & ~(Imp[:, :, 1] < -tol[:, None]).any(axis=1)
            jolt = np.abs(Vn - V).max(axis=1, initial=0.0) > 1e-9 * (1.0 + np.abs(V).max(axis=1, initial=0.0))
            for k in np.nonzero(ok)[0]:
                evs = [_event(TEl[k], sp.contact, sp.feature, "touch-down", prev)] if jolt[k] else []
                out[k] = (Qn[k], Vn[k], target, evs, None)
            # the impact pulls on another contact only (A itself holds): _try_wedge's active set
            ia = target.active.index(sp.contact)
            redo = ~ok & (Res <= _RES_TOL) & fin & (Imp[:, ia, 1] >= -tol)
            for k in np.nonzero(redo)[0]:
                out[k] = self._apply(ms, col, Q[k], V[k], float(TE[k]), None if U is None else U[k], None if H is None else H[k])
            rest = np.nonzero(~ok & ~redo)[0]
        if rest.size:
            md2 = dict(md)
            if sp.kind == "lift-off":
                md2.pop(sp.contact, None)
                kind, probe = "lift-off", (sp.contact, sp.feature)
            else:
                md2[sp.contact] = sp.feature
                kind, probe = sp.kind, None
            target = self._ms(Mode(tuple((c, md2[c]) for c in contacts if c in md2)))
            Qn, Vn, Imp, Res = target.enter_batch(Q[rest], V[rest])
            fin = np.isfinite(Qn).all(axis=1) & np.isfinite(Vn).all(axis=1)
            ok = (Res <= _RES_TOL) & fin
            if sp.kind == "touch-down" and target.active:
                tol = 1e-9 * (1.0 + np.abs(Imp[:, :, 1]).max(axis=1))
                others = np.array([c != sp.contact for c in target.active])
                ok &= ~((Imp[:, :, 1] < -tol[:, None]) & others).any(axis=1)
            c_, f_ = sp.contact, sp.feature
            for k, okj, qj, vj in zip(rest.tolist(), ok.tolist(), Qn, Vn):
                if okj:
                    out[k] = (qj, vj, target, [_event(TEl[k], c_, f_, kind, prev)], probe)
                else:
                    out[k] = self._apply(ms, col, Q[k], V[k], float(TE[k]), None if U is None else U[k], None if H is None else H[k])
        return out

    def _separates_many(self, ms: _ModeStep, Q, V, U, contact: str, feature: str) -> np.ndarray:
        """:meth:`_separates` of K states at once (one compiled call)."""
        K = len(Q)
        col = ms.touch_col.get((contact, feature))
        if col is None:
            return np.ones(K, bool)
        n = self.robot.nq
        X = np.empty((K, 2 * n + self.robot.nu + 1))
        X[:, :n], X[:, n : 2 * n], X[:, 2 * n : -1], X[:, -1] = Q, V, U, 0.01 * self.dt
        fn = ms.sub_fn()  # one sub-step of 1 % of dt
        Y = fn.batch(X) if K > 1 else fn(X[0])[None, :]
        o, ne = ms.layout.off_events, ms.layout.n_events
        return ~np.isfinite(Y).all(axis=1) | (Y[:, o + ne + col] >= Y[:, o + col])

    def _try_wedge(self, ms: _ModeStep, sp, q, v, te: float, prev: str):
        """A wheel rolling on segment A touches its concave neighbour B: the
        plastic impact into the wedge (A no-slip, B normal; sim.wedge). Taken
        if no contact's normal impulse comes out tensile; else None (then A
        is released as for any touch-down)."""
        contacts = self.robot.contacts
        md = ms.mode.as_dict()
        lifts: list[ContactEvent] = []
        for _ in range(len(contacts)):
            mode = Mode(tuple((c, md[c]) for c in contacts if c in md))
            target = _mode_step(self.robot, self.terrain, mode, self.substeps, self.backend,
                                (sp.contact, sp.feature))
            qn, vn, imp_a, res = target.enter(q, v)
            if res > _RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                return None
            tol = 1e-9 * (1.0 + float(np.abs(imp_a).max(initial=0.0)))
            pulling = [c for k, c in enumerate(target.active) if imp_a[k, 1] < -tol]
            if not pulling:
                break
            if sp.contact in pulling:  # A itself lets go: not a wedge
                return None
            # active set: the impact may not pull on another contact; that one lifts off and the
            # wedge is tried again without it (else the wheel chatters between A and B while the
            # other contact lifts off and touches down in between)
            for c in pulling:
                lifts.append(_event(te, c, md[c], "lift-off", md[c]))
                md.pop(c)
        else:
            return None
        # a new contact only if the impact changed the velocity (else: re-entered at a step start)
        jolt = float(np.abs(vn - v).max(initial=0.0)) > 1e-9 * (1.0 + float(np.abs(v).max(initial=0.0)))
        evs = [_event(te, sp.contact, sp.feature, "touch-down", prev)] if jolt or lifts else []
        return qn, vn, target, evs + lifts, None

    # -------------------------------------------------------------- batch
    def step_batch(self, Q, V, U, modes=None):
        """Advance N states by ``dt`` in one compiled call per contact mode.

        Args:
            Q, V: (N, nq) coordinates and rates.
            U: (N, nu) inputs (N, N m).
            modes: list of N modes (anything ``robot.mode`` accepts), one mode
                for all, or None (default mode).

        Returns:
            (Q2, V2, modes2, infos): new (N, nq) arrays, list of N
            :class:`Mode`, and a :class:`BatchStepInfo`. States with a contact
            event or a failure are re-stepped one by one (events located as in
            :meth:`step`); a failed state keeps its last good value and has
            ``infos.failure[i]`` set. All states share the start time 0 for
            the event times (add your own clock).

        Raises:
            ValueError: wrong shapes, non-finite inputs or an unknown mode.
        """
        r = self.robot
        n, nu = r.nq, r.nu
        Q = np.asarray(Q, dtype=float)
        V = np.asarray(V, dtype=float)
        U = np.asarray(U, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != n:
            raise ValueError(f"Q has shape {Q.shape}; expected (N, {n})")
        N = Q.shape[0]
        if V.shape != (N, n):
            raise ValueError(f"V has shape {V.shape}; expected ({N}, {n})")
        if nu == 0 and U.size == 0:
            U = np.zeros((N, 0))
        if U.shape != (N, nu):
            raise ValueError(f"U has shape {U.shape}; expected ({N}, {nu}) ordered as {r.actuators}")
        X = np.empty((N, 2 * n + nu + 1))
        X[:, :n] = Q
        X[:, n : 2 * n] = V
        X[:, 2 * n : -1] = U
        X[:, -1] = self.dt
        if not np.isfinite(X).all():
            bad = [nm for nm, A_ in (("Q", Q), ("V", V), ("U", U)) if not np.isfinite(A_).all()]
            raise ValueError(f"step_batch: {', '.join(bad)} not finite")
        groups = self._groups(modes, N)
        if len(groups) == 1:
            mlist = [next(iter(groups))] * N
        else:
            mlist = [None] * N
            for m, ix in groups.items():
                for i in ix.tolist():
                    mlist[i] = m
        nc = self._nc
        Q2 = np.empty((N, n))
        V2 = np.empty((N, n))
        F = np.zeros((N, nc, 2))
        inc = np.zeros((N, nc), bool)
        evs: list[list[ContactEvent]] = [[] for _ in range(N)]
        fails: list[str | None] = [None] * N
        modes2 = list(mlist)
        whole = len(groups) == 1  # one mode: its rows are all rows, in order
        for m, ix in groups.items():
            ms = self._ms(m)
            Y = ms.fn.batch(X if whole else X[ix])
            bad = ~np.isfinite(Y.sum(axis=1)) | (Y[:, ms.i_res] > _RES_TOL)
            if ms.layout.n_events:
                bad |= (Y[:, ms.sl_e] < ms.tol_flat).any(axis=1)
            if whole and not bad.any():  # no event, no failure: plain copies
                Q2[:] = Y[:, :n]
                V2[:] = Y[:, n : 2 * n]
                if ms.active:
                    F[:, ms.contact_index] = Y[:, ms.sl_f].reshape(N, len(ms.active), 2)
                    inc[:, ms.contact_index] = True
                continue
            good = ~bad
            gi = ix[good]
            Q2[gi] = Y[good, : n]
            V2[gi] = Y[good, n : 2 * n]
            if ms.active:
                F[gi[:, None], ms.contact_index] = Y[good, ms.sl_f].reshape(-1, len(ms.active), 2)
                inc[gi[:, None], ms.contact_index] = True
            bi = ix[bad]
            if bi.size:
                every = whole and bi.size == N  # (then no copies of X and Y: _advance_many copies X)
                # many rows: no cyclic garbage collection while the event records are built (they
                # are not cyclic; collections triggered by their allocations scan the whole heap)
                gc_off = bi.size >= _compiled.LANE_MIN_ROWS and gc.isenabled()
                if gc_off:
                    gc.disable()
                try:
                    out = self._advance_many(X if every else X[bi], [ms] * bi.size, np.zeros(bi.size),
                                             Y if every else Y[bad])
                finally:
                    if gc_off:
                        gc.enable()
                Q2[bi], V2[bi] = out.Q, out.V
                by_ms: dict[int, tuple[_ModeStep, list[int]]] = {}
                for k, i in enumerate(bi.tolist()):
                    msi = out.ms[k]
                    modes2[i], evs[i], fails[i] = msi.mode, out.events[k], out.failure[k]
                    if out.Y[k] is not None and msi.active:
                        by_ms.setdefault(id(msi), (msi, []))[1].append(k)
                for msi, ks in by_ms.values():  # forces, one assignment per end mode
                    rows_ = bi[ks]
                    Yk = np.array([out.Y[k][msi.sl_f] for k in ks])
                    F[rows_[:, None], msi.contact_index] = Yk.reshape(len(ks), -1, 2)
                    inc[rows_[:, None], msi.contact_index] = True
        ratio = viol = None
        if self.friction is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(inc, np.abs(F[..., 0]) / np.where(F[..., 1] > 0, F[..., 1], 0.0), np.nan)
            ratio = np.where(inc & ~(F[..., 1] > 0), np.inf, ratio)
            viol = inc & (ratio > self.friction)
        return Q2, V2, modes2, BatchStepInfo(r.contacts, F, inc, ratio, viol, evs, fails)
