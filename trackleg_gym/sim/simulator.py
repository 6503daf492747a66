"""The analytic simulator: compiled constrained dynamics through contact changes.

:class:`Simulator` advances a :class:`SimState` by one control period ``dt``
under a zero-order-hold input (``step``), or many states at once
(``step_batch``). It integrates the model's own equations (paper eq. 1-3, no
physics engine): RK4 sub-steps with a KKT solve per stage, then a projection
onto the closed-form position constraints and onto ``A(q) v = 0``, all in one
compiled call per contact mode (:mod:`trackleg_gym.sim.modestep`, built by
:mod:`trackleg_gym.sim.integrator`). A step without contact events is that
one call; a step with events goes through the event loop of
:mod:`trackleg_gym.sim.advance` (events of :mod:`trackleg_gym.sim.events`
located by the root search of :mod:`trackleg_gym.sim.roots`, applied by the
mode switches and impacts of :mod:`trackleg_gym.sim.switches`, a held
contact released by :mod:`trackleg_gym.sim.release`, a wheel or ellipse in a
concave corner held by :mod:`trackleg_gym.sim.wedge`).

Batches: the rows of each mode take one batched compiled call (the SIMD lane
kernel of :mod:`trackleg_gym.sim.lanes` for 16 rows or more); the rows whose
call shows an event or a failure go on through the same event loop as a
single state (one event algorithm for any number of rows,
:func:`~trackleg_gym.sim.advance.advance_rows`), all of them in one call that
groups them by mode step and batches its compiled calls per group.
"""

from __future__ import annotations

import gc
import math
from typing import Any

import numpy as np

from ..model.robot import Mode, Robot
from ..terrain import Terrain
from . import compiled as _compiled
from . import energy as _energy
from .advance import advance_rows
from .events import ContactEvent
from .modestep import ModeStep
from .records import BatchStepInfo, SimState, StepInfo
from .switches import RES_TOL, ModeSwitches, check_vector, impact, project_state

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
MAX_SUBSTEPS = 1000
"""Most RK4 sub-steps per control period, given or implied by ``dt`` (the
compiled step unrolls them: 100 make a C file of a few MB)."""

_STATE_TOL = 1e-8  # initial_state: accepted |phi| (m, rad) and |A v|
_PENETRATION_TOL = 1e-6  # initial_state: accepted penetration (m)
_F64 = np.dtype(np.float64)
_tuple_new = tuple.__new__  # a NamedTuple from all its fields, without its Python __new__
_greater_equal = np.greater_equal
_count_nonzero = np.count_nonzero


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
        if substeps > MAX_SUBSTEPS:
            raise ValueError(f"substeps = {float(substeps):.6g} (dt = {dt!r} s) is not accepted: need at most "
                             f"{MAX_SUBSTEPS} RK4 sub-steps per period (sub-steps of at most {MAX_SUBSTEP} s "
                             f"by default: dt <= {MAX_SUBSTEPS * MAX_SUBSTEP:g} s)")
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
        self._ms_last: tuple = (None, None)
        self._nc = len(robot.contacts)
        self._sw = ModeSwitches(robot, self.terrain, self.substeps, backend, dt)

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

    def mode_step(self, mode=None) -> ModeStep:
        """The compiled step of a mode (anything ``robot.mode`` accepts)
        (:class:`~trackleg_gym.sim.modestep.ModeStep`), cached."""
        return self._ms(self.mode(mode))

    def _ms(self, mode: Mode) -> ModeStep:
        last = self._ms_last  # by identity first: hashing a Mode costs more than the lookup
        if last[0] is mode:
            return last[1]
        ms = self._sw.ms(mode)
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
        q = check_vector("q", q, r.nq)
        v = check_vector("v", v, r.nq)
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
        groups = self._groups(modes, N)
        whole = len(groups) == 1  # one mode: its rows are all rows, in order
        for m, ix in groups.items():
            ms = self._ms(m)
            if not ms.active:
                continue
            fn = ms.forces_fn()
            Y = fn.batch(X if whole else X[ix]) if ix.size > 1 else fn(X[ix[0]])[None]
            if whole:
                F[:, ms.contact_index] = Y.reshape(N, len(ms.active), 2)
            else:
                F[ix[:, None], ms.contact_index] = Y.reshape(ix.size, len(ms.active), 2)
        return F

    def _groups(self, modes, N: int) -> dict[Mode, np.ndarray]:
        """Row indices per (normalized) mode; ``modes`` as in :meth:`step_batch`."""
        if modes is None or isinstance(modes, (Mode, str, dict)):
            return {self.mode(modes): np.arange(N)}
        if len(modes) != N:
            raise ValueError(f"modes has {len(modes)} entries; expected {N}")
        # the common case: one mode for all (identity first)
        if N and isinstance(modes, (list, tuple)) and modes.count(modes[0]) == N:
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
        (nu,), ordered as ``robot.actuators``), held constant, with the
        integration-error check of :mod:`trackleg_gym.sim.energy` (a step that
        gains energy beyond the input's work is taken again in checked halves,
        else ends with an ``"integration error"`` failure).

        Returns:
            (new state, :class:`StepInfo`). A numerical failure does not
            raise: the last good state is returned with ``info.failure`` set.

        Raises:
            ValueError: a wrong-shaped or non-finite ``u``.
        """
        return _energy.checked_step(self, state, u)

    def _step_once(self, state: SimState, u) -> tuple[SimState, StepInfo]:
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
        if fast is None and ms is not None:  # (a step function compiled since: its fast path from now on)
            fast = ms.fast_path()
        if (fast is not None and type(u) is np.ndarray and u.dtype == _F64 and u.shape == ms.u_shape
                and type(q0) is np.ndarray and type(v0) is np.ndarray and q0.shape == ms.q_shape
                and v0.shape == ms.q_shape):
            # the common case, without allocations: write [q, v, u, dt] into the compiled
            # function's input buffer, call it, copy its output once (q, v are views of the copy)
            fe, xb, yb, lo, bb, ny, scale = fast
            n = ms.n
            xb[:n] = q0
            xb[n : 2 * n] = v0
            xb[2 * n : -1] = u
            xb[-1] = self.dt
            # a finite u (a non-finite sum of finite values, or a non-finite q or v, takes the plain
            # path's checks; u raises there)
            if math.isfinite(sum(u.tolist())):
                fe()
                y = yb.copy()
                if (math.isfinite(y.dot(scale)) and _count_nonzero(_greater_equal(y, lo, out=bb)) == ny
                        and y[ms.i_res] <= RES_TOL):
                    it = iter(y[ms.sl_f].tolist())
                    cf = dict(zip(ms.active, zip(it, it)))
                    ratio, viol = None, ()
                    if self.friction is not None:
                        ratio = {c: (abs(ft) / fn if fn > 0 else math.inf) for c, (ft, fn) in cf.items()}
                        viol = tuple(c for c, rr in ratio.items() if rr > self.friction)
                    return (_tuple_new(SimState, (state.t + self.dt, y[:n], y[n : 2 * n], ms.mode)),
                            _tuple_new(StepInfo, (cf, [], None, ratio, viol)))
                x = xb.copy()  # an event or a failure (or an output beyond the bound): the event loop
        checked = y is not None
        if not checked:  # the plain path (any other input; checks and raises as before)
            u = self._control(u)
            ms = self._ms(state.mode)
            x = self._pack(state.q, state.v, u, self.dt)
            y = ms.fn(x)
        n = ms.n
        if not checked and (math.isfinite(y.sum()) and y[ms.i_res] <= RES_TOL
                            and not (ms.layout.n_events and (y[ms.sl_e] < ms.tol_flat).any())):
            q, v, mode, t, evs, fail = y[:n], y[n : 2 * n], ms.mode, state.t + self.dt, [], None
        else:  # an event or a failure: the general path
            q, v, t, ms, y, evs, fail = advance_rows(self._sw, x[None], [ms], [y], [float(state.t)])[0]
            mode = ms.mode
            if ms.wedge is None:  # the next step's mode step, found by identity (as :meth:`_ms` would find it)
                self._ms_last = (mode, ms)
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

    def step_batch(self, Q, V, U, modes=None):
        """:meth:`_step_batch_once` (see there) with the integration-error
        check of every row (:mod:`trackleg_gym.sim.energy`); a failing row is
        stepped again by :meth:`step`, the one algorithm of the halving."""
        return _energy.checked_batch(self, Q, V, U, modes)

    def _step_batch_once(self, Q, V, U, modes=None):
        """Advance N states by ``dt`` in one compiled call per contact mode.

        Args:
            Q, V: (N, nq) coordinates and rates.
            U: (N, nu) inputs (N, N m).
            modes: list of N modes (anything ``robot.mode`` accepts), one mode
                for all, or None (default mode).

        Returns:
            (Q2, V2, modes2, infos): new (N, nq) arrays, list of N
            :class:`Mode`, and a :class:`BatchStepInfo`. States with a contact
            event or a failure go on through the event loop of
            :meth:`step` (:func:`~trackleg_gym.sim.advance.advance_rows`, the
            same function); a failed state keeps its last good value and has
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
        ev_rows: list[int] = []  # rows with an event or a failure, their mode steps and first outputs
        ev_ms: list[ModeStep] = []
        ev_y: list[np.ndarray] = []
        for m, ix in groups.items():
            ms = self._ms(m)
            Y = ms.fn.batch(X if whole else X[ix])
            bad = ~np.isfinite(Y.sum(axis=1)) | (Y[:, ms.i_res] > RES_TOL)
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
            bk = np.flatnonzero(bad)
            if bk.size:
                ev_rows.extend(ix[bk].tolist())
                ev_ms.extend([ms] * bk.size)
                ev_y.extend(Y[bk])
        if ev_rows:
            # the rows with an event or a failure: the event loop (the one event algorithm) of all
            # of them at once, without cyclic garbage collection while the event records are built
            # (they are not cyclic; collections triggered by their allocations scan the whole heap)
            gc_off = len(ev_rows) >= _compiled.LANE_MIN_ROWS and gc.isenabled()
            if gc_off:
                gc.disable()
            try:
                outs = advance_rows(self._sw, X[ev_rows], ev_ms, ev_y)
                Q2[ev_rows] = [o[0] for o in outs]
                V2[ev_rows] = [o[1] for o in outs]
                ends: dict[int, tuple] = {}  # per end mode step: its rows with forces
                for i, (_, _, _, msi, y, evs[i], fails[i]) in zip(ev_rows, outs):
                    modes2[i] = msi.mode
                    if y is not None and msi.active:
                        ends.setdefault(id(msi), (msi, []))[1].append((i, y))
                for msi, part in ends.values():
                    ii = np.array([i for i, _ in part])[:, None]
                    F[ii, msi.contact_index] = np.array([y[msi.sl_f] for _, y in part]).reshape(len(part), -1, 2)
                    inc[ii, msi.contact_index] = True
            finally:
                if gc_off:
                    gc.enable()
        ratio = viol = None
        if self.friction is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(inc, np.abs(F[..., 0]) / np.where(F[..., 1] > 0, F[..., 1], 0.0), np.nan)
            ratio = np.where(inc & ~(F[..., 1] > 0), np.inf, ratio)
            viol = inc & (ratio > self.friction)
        return Q2, V2, modes2, BatchStepInfo(r.contacts, F, inc, ratio, viol, evs, fails)
