"""Direct-collocation transcription of a :class:`~planners.tasks.Task` (paper Sec. II-F, eq. 19).

Decision variables at every node of every phase: the coordinates ``q``, the
velocities ``v``, the accelerations ``a`` (the slack variable of eq. 19),
the multipliers ``lam`` of the phase's contact mode and the inputs ``u``.
At every collocation point (the nodes, and the interval midpoints for
Hermite-Simpson)::

    M(q) a + h(q, v) = B u + A(q)^T lam          (eq. 1-3)
    A(q) a + Adot(q, v) v = 0                     (eq. 2, acceleration level)

integrated by the trapezoidal rule (the paper's) or by separated
Hermite-Simpson::

    trapezoid:  q1 - q0 = h/2 (v0 + v1),   v1 - v0 = h/2 (a0 + a1)
    H-S:        qm = (q0 + q1)/2 + h/8 (v0 - v1),  q1 - q0 = h/6 (v0 + 4 vm + v1)
                vm = (v0 + v1)/2 + h/8 (a0 - a1),  v1 - v0 = h/6 (a0 + 4 am + a1)

The constraints on the manifold itself are held in one of two ways
(``constraint_level``):

* ``"first"`` (the paper's formulation): the closed-form position
  constraints ``phi(q) = 0`` and the velocity constraints ``A v = 0`` (all
  rows, including the velocity-form arc-length and ellipse-rolling rows) at
  the first node of each phase; inside a phase only the acceleration level
  holds, so the plan drifts off the manifold by the collocation error.
* ``"all"`` (stabilized, after Posa, Kuindersma & Tedrake 2016): ``phi = 0``
  and ``A v = 0`` at every node, made compatible with the acceleration level
  by small correction variables in the integration,
  ``q1 - q0 = ... + phi_q(q1)^T gamma`` and ``v1 - v0 = ... + A(q1)^T delta``
  (one gamma per position row and one delta per velocity row and interval);
  gamma and delta vanish at the collocation error's order.

Why ``"all"`` is the default: with every velocity fixed at a rest node, the
acceleration-level rows of ``"first"`` propagate ``A v`` exactly where ``A``
is constant, so those rest conditions are (nearly) redundant and the
Jacobian of a multiphase task nearly rank-deficient; ``"all"`` has exactly
the right number of conditions. (The iteration counts of both on the
Table I tasks: ``benchmarks/bench_planner.py``, whose peer is ``"first"``;
see ``docs/architecture-notes.md``.)

The build (:meth:`Transcription._build`) is a sequence of named steps per
phase (variables, dynamics, integration, manifold, task constraints,
clearances, objective) and then the links between phases; the integration
rule is an object (:class:`Trapezoid`, :class:`HermiteSimpson`) with one
interface, so the steps hold no branch on the rule's name.

Eliminated coordinates (``eliminate``, :mod:`planners.reduction`): where
every wheel rolls on a segment, the wheel contact coordinates ``phi_W,
arc_W`` are closed-form functions of the body's and need not be variables
(``"contacts"``), and on a free leaf axle the axle angle follows from the
integrated rolling row and one constant per wheel and phase (``"rolling"``,
the default where it applies). The rows above are then written in the
reduced model; task constraints, clearances and objectives still see the
full coordinates and multipliers, as expressions of the variables.

Phases: body coordinates continuous at each boundary; a wheel's contact
coordinates ``phi_W, arc_W`` continuous only when the wheel keeps its
contact feature (a wheel that makes a new contact meets the new feature at
the phase's first node, where the new mode's closed-form constraints hold);
all velocities zero at a switch (``switch="rest"``, the paper) or body
velocities continuous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from trackleg_gym.model.robot import Dynamics, G, Robot

from .reduction import ContactElimination, RollingElimination, _axle_joint, eliminable, rolling_eliminable
from .tasks import NodeVars, Task, _body_kind

__all__ = ["CONSTRAINT_LEVELS", "ELIMINATIONS", "RULES", "TRANSCRIPTIONS", "Block", "HermiteSimpson", "Transcription",
           "Trapezoid", "can_eliminate", "resolve_elimination"]

TRANSCRIPTIONS = ("trapezoid", "hermite-simpson")
CONSTRAINT_LEVELS = ("first", "all")


@dataclass
class Block:
    """A block of NLP rows (constraints) or entries (variables).

    Attributes:
        name: what it is ("dynamics", "trapezoid q", ...).
        phase: phase index, or -1 for task-level rows.
        start: offset in g (or x).
        rows: labels of the block's rows (one per row of the matrix).
        nodes: node index of each column (phase-local; midpoints as k + 0.5).
    """

    name: str
    phase: int
    start: int
    rows: list[str]
    nodes: list[float]

    @property
    def size(self) -> int:
        return len(self.rows) * len(self.nodes)

    def label(self, i: int) -> tuple[str, int, float]:
        """(label, phase, node) of entry ``i`` of the block (column-major)."""
        m = len(self.rows)
        r, c = i % m, i // m
        return f"{self.name} of {self.rows[r]}", self.phase, self.nodes[c]


@dataclass
class _PhaseVars:
    k: int
    dyn: Dynamics
    N: int
    Q: ca.SX
    V: ca.SX
    A: ca.SX
    U: ca.SX
    L: ca.SX
    mid: dict = field(default_factory=dict)   # Q, V, A, U, L at midpoints (H-S), NLP variables
    mid_full: dict = field(default_factory=dict)  # the same in full coordinates and multipliers
    red: ContactElimination | None = None     # the reduced model (contact coordinates eliminated)
    vidx: list = field(default_factory=list)  # full index of each row of the q, v, a variables
    gam: ca.SX | None = None                  # stabilization corrections
    dlt: ca.SX | None = None
    psi: dict = field(default_factory=dict)   # (clearance index, feature) -> SX (1, N)
    T: Any = None                             # duration: SX variable or parameter
    free: bool = False


def _fmt_node(c: float) -> str:
    return f"{c:g}"


def _at(F: ca.Function, X, n: int):
    """``F`` on ``n`` columns of its arguments (mapped for n > 1)."""
    return F.map(n)(*X) if n > 1 else F(*X)


class Trapezoid:
    """The trapezoidal rule (the paper's): values at the nodes only.

    The interface of an integration rule (:class:`HermiteSimpson` is the
    other): ``name``, ``mids`` (whether the interval midpoints carry
    variables and collocation rows), :meth:`interpolation` (rows tying the
    midpoint values to the nodes', None without midpoints), :meth:`defect`
    (the integration rows of ``dX/dt = D`` over each interval) and
    :meth:`quadrature` (the integral of a row of node, and midpoint, values).
    """

    name = "trapezoid integration"
    mids = False

    def interpolation(self, X, D, Xm, h):
        return None

    def defect(self, X, D, Dm, h):
        return X[:, 1:] - X[:, :-1] - h / 2 * (D[:, :-1] + D[:, 1:])

    def quadrature(self, Fn, Fm, h):
        return h / 2 * ca.sum2(Fn[:, :-1] + Fn[:, 1:])


class HermiteSimpson:
    """Separated Hermite-Simpson: values at the nodes and the interval
    midpoints, the midpoints tied to the nodes by Hermite interpolation and
    the intervals integrated by Simpson's rule (interface: :class:`Trapezoid`)."""

    name = "Simpson integration"
    mids = True

    def interpolation(self, X, D, Xm, h):
        return Xm - (X[:, :-1] + X[:, 1:]) / 2 - h / 8 * (D[:, :-1] - D[:, 1:])

    def defect(self, X, D, Dm, h):
        return X[:, 1:] - X[:, :-1] - h / 6 * (D[:, :-1] + 4 * Dm + D[:, 1:])

    def quadrature(self, Fn, Fm, h):
        return h / 6 * (ca.sum2(Fn[:, :-1] + Fn[:, 1:]) + 4 * ca.sum2(Fm))


RULES = {"trapezoid": Trapezoid(), "hermite-simpson": HermiteSimpson()}
"""The integration rule of each name of :data:`TRANSCRIPTIONS`."""


@dataclass
class _Phase:
    """What the build steps of one phase share (see :meth:`Transcription._build`)."""

    k: int
    ph: Any
    dyn: Dynamics
    red: ContactElimination | None
    N: int
    nodes: list
    mids: list
    mq: ca.SX          # the symbols of the model the rows are written in (full or reduced)
    mv: ca.SX
    ma: ca.SX
    nqm: int
    nc: int
    vcoords: list
    vidx: list
    lam_rows: list
    E: dict
    pos_rows: list
    lsym: ca.SX
    lsym_f: ca.SX
    live: list
    live_q: list
    live_v: list
    pv: Any = None     # _PhaseVars
    Qx: Any = None     # the NLP's q, v, a, u, lam variables (reduced model's rows)
    Vx: Any = None
    Ax: Any = None
    U: Any = None
    Lx: Any = None
    h: Any = None
    node_syms: Any = None


ELIMINATIONS = ("none", "contacts", "rolling")


def can_eliminate(task: Task, level: str = "contacts") -> tuple[bool, str]:
    """Whether ``task`` admits the elimination ``level``
    (:mod:`planners.reduction`), and if not, why.

    ``"contacts"`` (the wheel contact coordinates): every phase must have
    every wheel on a segment, and no bound or final value may name a contact
    coordinate, and initial values of them only with every body coordinate
    fixed too (they are then implied by the body's).
    ``"rolling"`` (also the wheel axle angles, by the integrated rolling
    rows): in addition each wheel on a free leaf axle of a model cyclic in
    it, no bound or final value naming an axle, and axles named in the
    initial values only with the whole start fixed.
    """
    if level not in ELIMINATIONS:
        raise ValueError(f"elimination {level!r} is not one of {ELIMINATIONS}")
    if level == "none":
        return True, ""
    r = task.robot
    if level == "rolling":
        ok, why = can_eliminate(task, "contacts")
        if not ok:
            return ok, why
        for k, ph in enumerate(task.phases):
            if not rolling_eliminable(r, ph.mode, task.terrain):
                return False, f"phase {k} ({ph.mode}): a wheel axle is not a free leaf joint of a model cyclic in it"
        axles = {_axle_joint(r, w.link).name for w in r.wheels}
        named = sorted(axles & (set(task.bounds) | set(task.final)))
        if named:
            return False, f"bounds or final values name wheel axles {named}"
        body = [c for c in r.coordinates if not (c.startswith("phi_") or c.startswith("arc_"))]
        if axles & set(task.initial) and not (task.start_at_rest and all(c in task.initial for c in body)):
            return False, "initial values name a wheel axle without fixing the whole start"
        return True, ""
    if not r.wheels:
        return False, "has no wheels"
    for k, ph in enumerate(task.phases):
        if not eliminable(r, ph.mode, task.terrain):
            return False, f"phase {k} ({ph.mode}) has a wheel off every segment"
    contact = {f"{p}_{w.name}" for w in r.wheels for p in ("phi", "arc")}
    named = sorted(contact & (set(task.bounds) | set(task.final)))
    if named:
        return False, f"bounds or final values name contact coordinates {named}"
    # initial contact coordinates are implied by the body's only where the body's
    # start is fixed; otherwise they would pin it and eliminating them would
    # silently drop that condition
    body = [c for c in r.coordinates if c not in contact]
    named = sorted(contact & set(task.initial))
    if named and not all(c in task.initial for c in body):
        return False, f"initial values name contact coordinates {named} without fixing every body coordinate"
    return True, ""


def resolve_elimination(task: Task, eliminate: bool | str | None) -> str:
    """The elimination level (one of ``ELIMINATIONS``) that ``eliminate``
    asks for: None = the deepest that applies; True = the deepest, which
    must be at least ``"contacts"``; False = ``"none"``; a level by name (it
    must apply).

    Raises:
        ValueError: the asked level does not apply to ``task``, or a bad value.
    """
    if eliminate is None or eliminate is True:
        for lev in ("rolling", "contacts"):
            if can_eliminate(task, lev)[0]:
                return lev
        if eliminate is True:
            raise ValueError(f"eliminate_contacts=True: task {task.name!r} {can_eliminate(task)[1]}")
        return "none"
    if eliminate is False:
        return "none"
    if eliminate not in ELIMINATIONS:
        raise ValueError(f"eliminate_contacts={eliminate!r} must be None, True, False or one of {ELIMINATIONS}")
    ok, why = can_eliminate(task, eliminate)
    if not ok:
        raise ValueError(f"eliminate_contacts={eliminate!r}: task {task.name!r} {why}")
    return eliminate


class Transcription:
    """The NLP of one task structure and transcription.

    Build once per :meth:`Task.structure_key`; :meth:`bounds` and
    :meth:`initial_guess` take the task's numbers at solve time.

    Attributes:
        x, g, f, p: the NLP (SX): variables, constraints, objective, parameters.
            ``x`` is scaled: the physical values are ``x * S`` (inputs by
            their limits, multipliers by the robot's weight); every other
            method here works in physical values.
        f_task: the task's objective alone (f adds the small regularization
            ``eps * integral of sum (u_i / limit_i)^2`` that makes flat
            directions, e.g. internal forces of closed chains, unique).
        xblocks, gblocks: :class:`Block` layout of x and g.
        method, level: transcription and constraint level.
        elimination: one of ``ELIMINATIONS`` (:mod:`planners.reduction`):
            ``"contacts"``: the ``q``, ``v``, ``a`` variables hold the body
            coordinates only and ``lam`` the reduced multipliers (per wheel:
            rolling, height); ``"rolling"``: the wheel axles are eliminated
            too (one ``rolling constant`` variable per wheel and phase), ``lam``
            holds the heights' multipliers. :meth:`view_full` and
            :meth:`set_full` convert from and to the full model's.
        eliminate: ``elimination != "none"``.
    """

    def __init__(self, task: Task, method: str = "trapezoid", level: str = "all", scale_variables: bool = True,
                 eliminate: bool | str | None = None):
        if method not in TRANSCRIPTIONS:
            raise ValueError(f"transcription {method!r} is not one of {TRANSCRIPTIONS}")
        if level not in CONSTRAINT_LEVELS:
            raise ValueError(f"constraint_level {level!r} is not one of {CONSTRAINT_LEVELS}")
        self.elimination = resolve_elimination(task, eliminate)
        self.eliminate = self.elimination != "none"
        self.method, self.level = method, level
        self.scale_variables = scale_variables
        self.rule = RULES[method]
        self.hs = self.rule.mids  # midpoint variables (Hermite-Simpson)
        self.robot: Robot = task.robot
        self.task_key = task.structure_key()
        self.nphase = len(task.phases)
        r = self.robot
        self.nq, self.nu = r.nq, r.nu
        self._xparts: list[ca.SX] = []
        self.xblocks: list[Block] = []
        self._gparts: list[ca.SX] = []
        self.gblocks: list[Block] = []
        self._nx = 0
        self._ng = 0
        self._scales: list[np.ndarray] = []
        # parameters: phase durations (used for fixed phases), horizon, mu, the
        # weights of the regularization, of its rate and of the proximal term;
        # then the proximal term's reference point (scaled, one per variable)
        K = self.nphase
        self.p = ca.SX.sym("p", K + 5)
        self._build(task)

    # ---------------------------------------------------------------- helpers
    def _var(self, name: str, phase: int, rows: list[str], nodes: list[float], scale=None) -> ca.SX:
        """New variables; the NLP sees them divided by ``scale`` (per row)."""
        X = ca.SX.sym(f"{name}{phase}", len(rows), len(nodes))
        self.xblocks.append(Block(name, phase, self._nx, rows, nodes))
        self._xparts.append(ca.vec(X))
        self._nx += X.numel()
        sc = np.ones(len(rows)) if scale is None else np.broadcast_to(np.asarray(scale, float), (len(rows),))
        self._scales.append(np.tile(sc, len(nodes)))
        if scale is None or np.all(sc == 1.0):
            return X
        return X * ca.repmat(ca.DM(sc), 1, len(nodes))

    def _con(self, name: str, phase: int, expr: ca.SX, rows: list[str], nodes: list[float],
             lower: Any = 0.0, upper: Any = 0.0) -> Block:
        expr = ca.SX(expr)
        m, n = len(rows), len(nodes)
        if expr.shape != (m, n):
            if expr.numel() == m * n:
                expr = ca.reshape(expr, m, n)
            else:
                raise AssertionError(f"{name}: shape {expr.shape} vs {(m, n)}")
        b = Block(name, phase, self._ng, rows, nodes)
        b.lower, b.upper = lower, upper  # type: ignore[attr-defined]
        self.gblocks.append(b)
        self._gparts.append(ca.vec(expr))
        self._ng += m * n
        return b

    # ------------------------------------------------------------------ build
    def _build(self, task: Task) -> None:
        """The NLP in named steps, per phase: its variables, the dynamics, the
        integration, the manifold, the task constraints, the clearances, the
        objective; then the links between phases. (The order of the steps is
        the order of the rows in g and of the variables in x.)"""
        r = self.robot
        self._qs, self._vs = r.symbols
        self._asym = ca.SX.sym("a", self.nq)
        self._usym = ca.SX.sym("u", self.nu)
        self.phases: list[_PhaseVars] = []
        # variable scaling: inputs by their limits, multipliers by the weight
        self._u_scale = np.where(r.effort_limits > 0, r.effort_limits, 1.0) if self.scale_variables else None
        self._lam_scale = r.total_mass * G if self.scale_variables else None
        coords = list(r.coordinates)
        self.body_idx = [i for i, c in enumerate(coords) if not (c.startswith("phi_") or c.startswith("arc_"))]
        # coordinates frozen by equal bounds (e.g. a level base): q fixed, v = a = 0,
        # and no integration rows for them (they would be redundant)
        self.frozen = sorted(r.index(c) for c, (lo, hi) in task.bounds.items() if lo == hi)
        need = [coords[i] for i in self.body_idx] if self.eliminate else coords
        self.fully_fixed_start = task.start_at_rest and all(c in task.initial for c in need)
        self.cone_specs: list[tuple] = []  # (phase, clearance index, feature, lo, hi)
        self._objective_terms: list = []
        self._reg_terms: list = []
        self._rate_terms: list = []
        self._ulim = np.where(r.effort_limits > 0, r.effort_limits, 1.0)
        self._f_reg = ca.Function("reg", [self._usym], [ca.sumsqr(self._usym / ca.DM(self._ulim))])

        for k, ph in enumerate(task.phases):
            c = self._phase_model(task, k, ph)
            self._add_variables(c)
            self._add_dynamics(c)
            self._add_integration(c)
            self._add_manifold(task, c)
            self._add_task_constraints(task, c)
            self._add_clearances(task, c)
            self._add_objective(task, c)
        self._link_phases(task)
        self._finish()

    def _phase_model(self, task: Task, k: int, ph) -> _Phase:
        """The model phase ``k``'s dynamics, integration and manifold rows are
        written in: the full one, or the reduced one without the wheel contact
        coordinates (planners.reduction); task constraints, clearances and the
        objective always see the full coordinates and multipliers."""
        r = self.robot
        dyn = r.dynamics(ph.mode, task.terrain)
        red = {"none": None, "contacts": ContactElimination, "rolling": RollingElimination}[self.elimination]
        red = red(r, ph.mode, task.terrain) if red is not None else None
        N = ph.nodes
        if red is None:
            mq, mv, ma = self._qs, self._vs, self._asym
            nqm, nc = self.nq, dyn.nc
            vcoords, vidx = list(r.coordinates), list(range(self.nq))
            lam_rows = self._lam_names(dyn)
            E = dyn.expr
            pos_rows = list(dyn.position_rows)
        else:
            mq, mv = red.symbols
            ma = ca.SX.sym("ab", red.nb)
            nqm, nc = red.nb, red.nc
            vcoords, vidx = red.body_names, red.body_idx
            lam_rows = list(red.lam_names)
            E = red.expr
            pos_rows = list(red.position_rows)
        lsym = ca.SX.sym("lam", nc)
        lsym_f = lsym if red is None else ca.SX.sym("lamf", dyn.nc)
        live = [j for j, i in enumerate(vidx) if i not in self.frozen]
        return _Phase(k=k, ph=ph, dyn=dyn, red=red, N=N, nodes=list(range(N)), mids=[j + 0.5 for j in range(N - 1)],
                      mq=mq, mv=mv, ma=ma, nqm=nqm, nc=nc, vcoords=vcoords, vidx=vidx, lam_rows=lam_rows, E=E,
                      pos_rows=pos_rows, lsym=lsym, lsym_f=lsym_f, live=live,
                      live_q=[f"q[{vcoords[j]}]" for j in live], live_v=[f"v[{vcoords[j]}]" for j in live])

    def _add_variables(self, c: _Phase) -> None:
        """The phase's variables: q, v, a, u, lam at the nodes (and the
        midpoints of a rule that has them), the rolling constants, the
        stabilization corrections, a free duration."""
        k, N, red, nodes, mids = c.k, c.N, c.red, c.nodes, c.mids
        acts = list(self.robot.actuators)
        c.Qx = self._var("q", k, c.vcoords, nodes)
        c.Vx = self._var("v", k, c.vcoords, nodes)
        c.Ax = self._var("a", k, c.vcoords, nodes)
        c.U = self._var("u", k, acts, nodes, self._u_scale)
        c.Lx = self._var("lam", k, c.lam_rows, nodes, self._lam_scale)

        # the rolling constants C_W (rolling elimination): one per wheel and phase
        Cx = (self._var("rolling constant", k, [f"C[{w}]" for w in red.wheels], [0])
              if red is not None and red.nconst else ca.SX(0, 1))

        def full(Qv, Vv, Av, Uv, Lv, n):
            if red is None:
                return Qv, Vv, Av, Lv
            return red.to_full(Qv, Vv, Av, Uv, Lv, Cx, n)

        Q, V, Acc, L = full(c.Qx, c.Vx, c.Ax, c.U, c.Lx, N)
        pv = _PhaseVars(k, c.dyn, N, Q, V, Acc, c.U, L)
        pv.red, pv.vidx = red, c.vidx
        if self.rule.mids:
            pv.mid = dict(
                Q=self._var("q", k, c.vcoords, mids), V=self._var("v", k, c.vcoords, mids),
                A=self._var("a", k, c.vcoords, mids), U=self._var("u", k, acts, mids, self._u_scale),
                L=self._var("lam", k, c.lam_rows, mids, self._lam_scale),
            )
            m_ = pv.mid
            fm = full(m_["Q"], m_["V"], m_["A"], m_["U"], m_["L"], N - 1)
            pv.mid_full = dict(Q=fm[0], V=fm[1], A=fm[2], U=m_["U"], L=fm[3])
        if self.level == "all":
            pv.gam = self._var("gamma", k, [f"position row {i}" for i in range(c.E["phi"].numel())], mids)
            pv.dlt = self._var("delta", k, c.lam_rows, mids)
        if c.ph.duration is None:
            pv.T = self._var("duration", k, ["T"], [0])[0, 0]
            pv.free = True
        else:
            pv.T = self.p[k]
        self.phases.append(pv)
        c.pv = pv
        c.h = pv.T / (N - 1)

    def _add_dynamics(self, c: _Phase) -> None:
        """Eq. 1-3 at acceleration level at every collocation point."""
        k, E, N = c.k, c.E, c.N
        M, hv, A, bias = E["M"], E["h"], E["A"], E["bias"]
        Bm = ca.DM(self.robot.B) if c.red is None else E["B"]
        res_dyn = ca.mtimes(M, c.ma) + hv - ca.mtimes(Bm, self._usym) - ca.mtimes(A.T, c.lsym)
        res_acc = ca.mtimes(A, c.ma) + bias
        f_dyn = ca.Function(f"dyn{k}", [c.mq, c.mv, c.ma, self._usym, c.lsym], [ca.vertcat(res_dyn, res_acc)])

        def dyn_blocks(vals, cols):
            self._con("dynamics", k, vals[:c.nqm, :], c.vcoords, cols)
            if c.nc:
                self._con("acceleration constraint", k, vals[c.nqm:, :], c.lam_rows, cols)

        dyn_blocks(_at(f_dyn, (c.Qx, c.Vx, c.Ax, c.U, c.Lx), N), c.nodes)
        if self.rule.mids:
            m_ = c.pv.mid
            dyn_blocks(_at(f_dyn, (m_["Q"], m_["V"], m_["A"], m_["U"], m_["L"]), N - 1), c.mids)

    def _add_integration(self, c: _Phase) -> None:
        """The rule's interpolation and integration rows for q (rate v) and v
        (rate a), with the stabilization corrections at level ``"all"``."""
        k, h, live, rule, m_ = c.k, c.h, c.live, self.rule, c.pv.mid
        Qx, Vx, Ax = c.Qx, c.Vx, c.Ax
        iq = rule.interpolation(Qx, Vx, m_.get("Q"), h)
        if iq is not None:
            self._con("Hermite interpolation", k, iq[live, :], c.live_q, c.mids)
            iv = rule.interpolation(Vx, Ax, m_.get("V"), h)
            self._con("Hermite interpolation", k, iv[live, :], c.live_v, c.mids)
        dq = rule.defect(Qx, Vx, m_.get("V"), h)
        dv = rule.defect(Vx, Ax, m_.get("A"), h)
        if self.level == "all":
            E, A = c.E, c.E["A"]
            gsym, dsym = ca.SX.sym("g", E["phi"].numel()), ca.SX.sym("d", c.nc)
            f_corr = ca.Function(f"corr{k}", [c.mq, gsym, dsym],
                                 [ca.mtimes(ca.jacobian(E["phi"], c.mq).T, gsym), ca.mtimes(A.T, dsym)])
            cq, cv = _at(f_corr, (Qx[:, 1:], c.pv.gam, c.pv.dlt), c.N - 1)
            dq = dq - cq
            dv = dv - cv
        self._con(rule.name, k, dq[live, :], c.live_q, c.mids)
        self._con(rule.name, k, dv[live, :], c.live_v, c.mids)

    def _add_manifold(self, task: Task, c: _Phase) -> None:
        """phi = 0 and A v = 0 (at every node, or at the phase's first), and
        an eliminated contact point's arc length on its real segment."""
        k, N, Qx, Vx, lam_rows = c.k, c.N, c.Qx, c.Vx, c.lam_rows
        f_phi = ca.Function(f"phi{k}", [c.mq], [c.E["phi"]])
        f_Av = ca.Function(f"Av{k}", [c.mq, c.mv], [ca.mtimes(c.E["A"], c.mv)])
        hold = c.nodes if self.level == "all" else [0]
        at_rest_first = (k == 0 and task.start_at_rest) or (k > 0 and task.switch == "rest")
        hold_phi = [j for j in hold if not (j == 0 and k == 0 and self.fully_fixed_start)]
        hold_v = [j for j in hold
                  if not ((j == 0 and at_rest_first) or (j == N - 1 and k == self.nphase - 1 and task.end_at_rest)
                          or (j == N - 1 and k < self.nphase - 1 and task.switch == "rest"))]
        # at a switch with every node held, the rows of contacts that persist
        # (same feature, or a wheel free in both modes) already hold at the
        # previous phase's last node: holding them again would be redundant
        skip = self._persistent_rows(task, k, c.red) if (self.level == "all" and k > 0) else set()
        for nm, F, rows_all, sel_nodes, args in (
                ("position constraint", f_phi, c.pos_rows, hold_phi, lambda cols: (Qx[:, cols],)),
                ("velocity constraint", f_Av, list(range(c.nc)), hold_v, lambda cols: (Qx[:, cols], Vx[:, cols]))):
            if not rows_all or not sel_nodes:
                continue
            first, rest_nodes = [j for j in sel_nodes if j == 0], [j for j in sel_nodes if j > 0]
            if first and skip:
                keep_i = [i for i, rw in enumerate(rows_all) if rw not in skip]
                if keep_i:
                    val = F(*args([0]))[keep_i, :]
                    self._con(nm, k, val, [lam_rows[rows_all[i]] for i in keep_i], [0])
                sel_nodes = rest_nodes
            if sel_nodes:
                self._con(nm, k, _at(F, args(sel_nodes), len(sel_nodes)), [lam_rows[i] for i in rows_all],
                          sel_nodes)

        # contact points stay on the real segment (not its extension):
        # bounds on arc_W in the full form, rows on its closed form here
        if c.red is not None:
            for wname, feat, f_arc, length in c.red.arcs:
                lo, hi = self._arc_limits(task, k, wname, feat, length)
                if lo == -np.inf and hi == np.inf:
                    continue
                self._con("contact on segment", k, _at(f_arc, (Qx,), N), [f"arc_{wname} on {feat}"], c.nodes,
                          lo, hi)
                if self.rule.mids:
                    self._con("contact on segment", k, _at(f_arc, (c.pv.mid["Q"],), N - 1),
                              [f"arc_{wname} on {feat}"], c.mids, lo, hi)

    def _add_task_constraints(self, task: Task, c: _Phase) -> None:
        """The friction cone (optional, beyond the paper) and the task's own
        constraints, on the full coordinates and multipliers."""
        k, N, pv, dyn = c.k, c.N, c.pv, c.dyn
        qs, vs, asym, usym = self._qs, self._vs, self._asym, self._usym
        Q, V, Acc, U, L = pv.Q, pv.V, pv.A, pv.U, pv.L
        if task.mu is not None and dyn.contact_rows:
            musym = ca.SX.sym("mu")
            fexp, fnames = self._friction_rows(dyn, qs, c.lsym_f, musym)
            f_fr = ca.Function(f"fric{k}", [qs, c.lsym_f, musym], [fexp])
            self._con("friction cone", k, _at(f_fr, (Q, L, ca.repmat(self.p[self.nphase + 1], 1, N)), N),
                      fnames, c.nodes, -np.inf, 0.0)
        c.node_syms = NodeVars(self.robot, dyn, k, qs, vs, asym, usym, c.lsym_f)
        for ci, con in enumerate(task.constraints):
            sel = self._select(con.where, con.phases, k, N)
            if not sel:
                continue
            ex = ca.SX(con.expr(c.node_syms))
            ex = ca.vec(ex)
            f_c = ca.Function(f"c{k}_{ci}", [qs, vs, asym, usym, c.lsym_f], [ex])
            cols = (Q[:, sel], V[:, sel], Acc[:, sel], U[:, sel], L[:, sel])
            val = _at(f_c, cols, len(sel))
            rows = [con.name] if ex.numel() == 1 else [f"{con.name}[{i}]" for i in range(ex.numel())]
            b = self._con("constraint", k, val, rows, sel)
            b.task_constraint = ci  # type: ignore[attr-defined]

    def _add_clearances(self, task: Task, c: _Phase) -> None:
        """Non-penetration of the task's clearance bodies and the features
        they do not touch in this phase's mode."""
        for ci, cl in enumerate(task.clearances):
            if cl.phases is not None and c.k not in cl.phases:
                continue
            for feat in cl.features:
                if self._in_contact(c.dyn, cl.body, feat):
                    continue
                self._clearance(task, c.pv, ci, cl, feat, self._qs, c.nodes)

    def _add_objective(self, task: Task, c: _Phase) -> None:
        """The task's integrand by the rule's quadrature, and the
        regularization eps * int sum (u_i / limit_i)^2 dt and its rate term
        (which kills the trapezoid's alternating null mode of (a, u))."""
        k, N, h, pv, rule = c.k, c.N, c.h, c.pv, self.rule
        U = pv.U
        dU = (U[:, 1:] - U[:, :-1]) / ca.DM(self._ulim)
        self._rate_terms.append(ca.sumsqr(dU) / h)
        Rn = _at(self._f_reg, (U,), N)
        Rm = _at(self._f_reg, (pv.mid["U"],), N - 1) if rule.mids else None
        self._reg_terms.append(rule.quadrature(Rn, Rm, h))
        integrand = self._integrand(task, c.node_syms)
        if integrand is not None:
            f_L = ca.Function(f"L{k}", [self._qs, self._vs, self._asym, self._usym, c.lsym_f], [integrand])
            Ln = _at(f_L, (pv.Q, pv.V, pv.A, pv.U, pv.L), N)
            Lm = None
            if rule.mids:
                m_ = pv.mid_full
                Lm = _at(f_L, (m_["Q"], m_["V"], m_["A"], m_["U"], m_["L"]), N - 1)
            self._objective_terms.append(rule.quadrature(Ln, Lm, h))

    def _link_phases(self, task: Task) -> None:
        """Continuity at each phase boundary, and the free durations filling the horizon."""
        r = self.robot
        coords = list(r.coordinates)
        K = self.nphase
        for k in range(1, K):
            a, b = self.phases[k - 1], self.phases[k]
            keep = [i for i in self.body_idx if i not in self.frozen]
            mda, mdb = a.dyn.mode.as_dict(), b.dyn.mode.as_dict()
            for w in (w.name for w in r.wheels):
                # (eliminated contact coordinates are functions of the body ones)
                if (mda.get(w) == mdb.get(w) or mdb.get(w) is None) and not self.eliminate:
                    keep += [r.index(f"phi_{w}"), r.index(f"arc_{w}")]
            keep = sorted(keep)
            self._con("continuity", k, b.Q[keep, 0] - a.Q[keep, -1], [f"q[{coords[i]}]" for i in keep], [0])
            if task.switch == "continuous":
                self._con("continuity", k, b.V[keep, 0] - a.V[keep, -1], [f"v[{coords[i]}]" for i in keep], [0])
        free = [pv.T for pv in self.phases if pv.free]
        if free:
            fixed = sum(self.p[pv.k] for pv in self.phases if not pv.free)
            self._con("horizon", -1, ca.sum1(ca.vertcat(*free)) + fixed - self.p[K], ["sum of phase durations"], [0])

    def _finish(self) -> None:
        """x, g, f and p from the parts."""
        K = self.nphase
        self.x = ca.vertcat(*self._xparts)
        self.S = np.concatenate(self._scales) if self._scales else np.zeros(0)
        self.g = ca.vertcat(*self._gparts) if self._gparts else ca.SX(0, 1)
        obj, reg, rate = self._objective_terms, self._reg_terms, self._rate_terms
        self.f_task = ca.SX(sum(obj) if obj else ca.SX(0))
        self.f = self.f_task + self.p[K + 2] * sum(reg) + self.p[K + 3] * sum(rate)
        # proximal term w * ||x - x_ref||^2 (scaled variables): positive
        # curvature on the flat directions of a feasibility problem, whose
        # Hessian is otherwise ~0 on the null space of the Jacobian
        xref = ca.SX.sym("x_ref", self._nx)
        if self._nx:
            self.f = self.f + self.p[K + 4] * ca.sumsqr(self.x - xref)
        self.p = ca.vertcat(self.p, xref)
        del self._xparts, self._gparts, self._objective_terms, self._reg_terms, self._rate_terms

    # -------------------------------------------------------------- sub-builders
    @staticmethod
    def _lam_names(dyn: Dynamics) -> list[str]:
        names = [f"row {i}" for i in range(dyn.nc)]
        kinds = {"wheel_segment": ("arc", "tangent", "contact x", "contact y"),
                 "wheel_vertex": ("phi frozen", "arc frozen", "contact x", "contact y"),
                 "ellipse_segment": ("rolling", "height")}
        used = set()
        for cr in dyn.contact_rows:
            for i, lab in zip(cr.rows, kinds.get(cr.kind, ())):
                names[i] = f"{cr.contact}@{cr.feature} {lab}"
                used.add(i)
        # free wheels: the frozen contact coordinates, in robot order
        free = [w.name for w in dyn.robot.wheels if w.name not in dyn.mode.as_dict()]
        rest = [i for i in range(dyn.nc) if i not in used]
        labs = [f"{w} {s} frozen" for w in free for s in ("phi", "arc")]
        for i, lab in zip(rest, labs):
            names[i] = lab
        return names

    def _persistent_rows(self, task: Task, k: int, red: ContactElimination | None = None) -> set[int]:
        """Rows of A (phase k's mode; of the reduced model ``red`` if given) of
        contacts unchanged from phase k - 1."""
        r = self.robot
        dyn = r.dynamics(task.phases[k].mode, task.terrain)
        prev = r.mode(task.phases[k - 1].mode, task.terrain).as_dict()
        cur = dyn.mode.as_dict()
        out: set[int] = set()
        if red is not None:
            for rc in red.contact_rows:
                if prev.get(rc.contact) == rc.feature:
                    out.update(rc.rows)
            return out
        for cr in dyn.contact_rows:
            if prev.get(cr.contact) == cr.feature:
                out.update(cr.rows)
        used = {i for cr in dyn.contact_rows for i in cr.rows}
        rest = [i for i in range(dyn.nc) if i not in used]
        free = [w.name for w in r.wheels if w.name not in cur]
        for n, w in enumerate(free):
            if w not in prev:
                out.update(rest[2 * n:2 * n + 2])
        return out

    def _arc_limits(self, task: Task, k: int, wheel: str, feat: str, length: float) -> tuple[float, float]:
        """Bounds (lo, hi) on a rolling wheel's arc length along segment ``feat``
        in phase k, without the sides that other rows already imply: at a
        concave vertex (a valley) the wheel's clearance from the adjacent
        segment in the same phase keeps its contact point on this segment
        (centre at r from this line and at least r from the other: its foot
        point lies on this side of the vertex). The outer ends of the
        terrain's first and last segments, which only mark the model's
        extent (x = -1000 m, +1000 m; ``trackleg_gym.terrain``), are not
        imposed: their rows, with slacks near 1000 m, cost IPOPT iterations
        (measured, wheeled bicycle: 15 without, 32 with)."""
        segs = task.terrain.segments
        feats = task.terrain.features
        i = feats[feat].index
        lo, hi = 0.0, float(length)

        def implied(vertex_index: int, other: int) -> bool:
            v = feats.get(f"v{vertex_index}")
            if v is None or v.convex:
                return False
            return any(cl.body == wheel and f"seg{other}" in cl.features and (cl.phases is None or k in cl.phases)
                       and cl.margin >= 0 for cl in task.clearances)

        if i == 0 or implied(i, i - 1):
            lo = -np.inf
        if i == len(segs) - 1 or implied(i + 1, i + 1):
            hi = np.inf
        return lo, hi

    def _select(self, where: str, phases, k: int, N: int) -> list[int]:
        last = self.nphase - 1
        if where == "start":
            return [0] if k == 0 else []
        if where == "end":
            return [N - 1] if k == last else []
        if phases is not None and k not in phases:
            return []
        if where == "all":
            return list(range(N))
        if where == "phase_start":
            return [0]
        return [N - 1]

    @staticmethod
    def _in_contact(dyn: Dynamics, body: str, feature: str) -> bool:
        return dyn.mode.as_dict().get(body) == feature

    def _friction_rows(self, dyn: Dynamics, qs, lsym, mu):
        """lam_t - mu lam_n <= 0 and -lam_t - mu lam_n <= 0 per contact (implies lam_n >= 0)."""
        r = self.robot
        out, names = [], []
        feats = dyn.terrain.features
        for cr in dyn.contact_rows:
            if cr.kind == "ellipse_segment":
                ft, fn = lsym[cr.force_rows[0]], lsym[cr.force_rows[1]]
            else:
                f = ca.vertcat(lsym[cr.force_rows[0]], lsym[cr.force_rows[1]])
                feat = feats[cr.feature]
                if feat.kind == "segment":
                    t_, n_ = feat.segment.tangent_vec, feat.segment.normal_vec
                    t_, n_ = ca.DM(t_), ca.DM(n_)
                else:
                    w = next(w for w in r.wheels if w.name == cr.contact)
                    c, _ = r.link_pose_expr(w.link)
                    d = c - ca.DM(feat.point)
                    n_ = d / ca.norm_2(d)
                    t_ = ca.vertcat(n_[1], -n_[0])
                ft, fn = ca.dot(f, t_), ca.dot(f, n_)
            out += [ft - mu * fn, -ft - mu * fn]
            names += [f"{cr.contact} +tangential", f"{cr.contact} -tangential"]
        return ca.vertcat(*out), names

    def _body_points(self, body: str, qs):
        """[(point SX (2,), support function of a unit normal)] of a body."""
        r = self.robot
        kind = _body_kind(r, body)
        if kind == "wheel":
            w = next(w for w in r.wheels if w.name == body)
            c, _ = r.link_pose_expr(w.link)
            return [(c, lambda n, rr=w.radius: rr)]
        if kind == "ellipse":
            from trackleg_gym.geometry import ellipse_support

            e = next(e for e in r.ellipses if e.name == body)
            c, th = r.link_pose_expr(e.link)
            return [(c, lambda n, th=th, e=e: ellipse_support(th, e.a, e.b, n))]
        pts = []
        for rod in r.spec.rods:
            if rod.link == body:
                pts += [(r.point_expr(body, rod.start), lambda n: 0.0),
                        (r.point_expr(body, rod.end), lambda n: 0.0)]
        return pts

    def _clearance(self, task: Task, pv: _PhaseVars, ci: int, cl, feat: str, qs, nodes) -> None:
        fobj = task.terrain.features[feat]
        pts = self._body_points(cl.body, qs)
        if fobj.kind == "segment":
            seg = fobj.segment
            n_ = seg.normal_vec
            gaps = [n_[0] * (p[0] - seg.start[0]) + n_[1] * (p[1] - seg.start[1]) - sup(n_) for p, sup in pts]
            f = ca.Function(f"gap{pv.k}_{ci}_{feat}", [qs], [ca.vertcat(*gaps)])
            val = f.map(pv.N)(pv.Q)
            rows = [f"{cl.body} above {feat} line" + (f" (point {i})" if len(pts) > 1 else "") for i in range(len(pts))]
            self._con("clearance", pv.k, val, rows, nodes, cl.margin, np.inf)
            return
        # convex vertex: a separating normal n(psi) inside the cone of the two
        # adjacent segments' outward normals (smooth, exact for the wedge)
        segs = task.terrain.segments
        i = fobj.index
        n_in, n_out = segs[i - 1].normal_vec, segs[i].normal_vec
        a_in, a_out = math.atan2(n_in[1], n_in[0]), math.atan2(n_out[1], n_out[0])
        while a_in < a_out:
            a_in += 2 * math.pi
        lo, hi = a_out, a_in
        psi = self._var("separating angle", pv.k, [f"{cl.body} / {feat}"], nodes)
        pv.psi[(ci, feat)] = psi
        mean = sum(p for p, _ in pts) / len(pts)
        self.cone_specs.append((pv.k, ci, feat, lo, hi, self.xblocks[-1], ca.Function("pt", [qs], [mean]),
                                fobj.point))
        ps = ca.SX.sym("psi")
        nv = ca.vertcat(ca.cos(ps), ca.sin(ps))
        P = fobj.point
        gaps = [nv[0] * (p[0] - P[0]) + nv[1] * (p[1] - P[1]) - sup(nv) for p, sup in pts]
        f = ca.Function(f"cone{pv.k}_{ci}_{feat}", [qs, ps], [ca.vertcat(*gaps)])
        val = f.map(pv.N)(pv.Q, psi)
        rows = [f"{cl.body} clear of edge {feat}" + (f" (point {i})" if len(pts) > 1 else "") for i in range(len(pts))]
        self._con("clearance", pv.k, val, rows, nodes, cl.margin, np.inf)

    def _integrand(self, task: Task, node: NodeVars):
        obj = task.objective
        if obj == "zero":
            return None
        if obj == "effort":
            return ca.sumsqr(node.u)  # the smooth square of the paper's ||u||_2
        if obj == "base_velocity":
            w = node.point_velocity(self.robot.spec.base)
            return ca.dot(w, w)
        ex = ca.SX(obj(node))
        if ex.numel() != 1:
            raise ValueError(f"objective callable returned shape {ex.shape}; need a scalar")
        return ex

    # ------------------------------------------------------------- numbers
    @property
    def nx(self) -> int:
        return self._nx

    @property
    def ng(self) -> int:
        return self._ng

    def xblock(self, name: str, phase: int, mid: bool = False) -> Block:
        for b in self.xblocks:
            if b.name == name and b.phase == phase and (not b.nodes or (b.nodes[0] % 1 != 0) == mid):
                return b
        raise KeyError((name, phase, mid))

    def view(self, x: np.ndarray, name: str, phase: int, mid: bool = False) -> np.ndarray:
        """The (rows, nodes) array of block ``name`` of ``phase`` in vector x."""
        b = self.xblock(name, phase, mid)
        return np.asarray(x[b.start:b.start + b.size]).reshape(len(b.nodes), len(b.rows)).T

    def set(self, x: np.ndarray, name: str, phase: int, value, mid: bool = False) -> None:
        b = self.xblock(name, phase, mid)
        arr = np.broadcast_to(np.asarray(value, float), (len(b.rows), len(b.nodes)))
        x[b.start:b.start + b.size] = arr.T.reshape(-1)

    def view_full(self, x: np.ndarray, name: str, phase: int, mid: bool = False) -> np.ndarray:
        """As :meth:`view`, but ``q``, ``v``, ``a`` (nq, nodes) and ``lam``
        (the full model's nc, nodes) of the full model also when coordinates
        are eliminated (reconstructed in closed form)."""
        if self.phases[phase].red is None or name not in ("q", "v", "a", "lam"):
            return self.view(x, name, phase, mid)
        return self.views_full(x, phase, mid)[name]

    def views_full(self, x: np.ndarray, phase: int, mid: bool = False) -> dict[str, np.ndarray]:
        """:meth:`view_full` of ``q``, ``v``, ``a``, ``u`` and ``lam`` at once
        (one closed-form reconstruction of the eliminated coordinates for all
        four where :meth:`view_full` would make one per name)."""
        red = self.phases[phase].red
        names = ("q", "v", "a", "u", "lam")
        parts = [self.view(x, nm, phase, mid) for nm in names]
        if red is None:
            return dict(zip(names, parts))
        n = parts[0].shape[1]
        C = self.view(x, "rolling constant", phase) if red.nconst else np.zeros((0, 1))
        full = red.to_full(*parts, ca.DM(C), n)
        got = dict(zip(("q", "v", "a", "lam"), full))
        return {nm: (parts[3] if nm == "u" else np.asarray(got[nm]).reshape(-1, n)) for nm in names}

    def set_full(self, x: np.ndarray, name: str, phase: int, value, mid: bool = False) -> None:
        """As :meth:`set`, with ``q``, ``v``, ``a`` and ``lam`` given in the full
        model's rows (converted when the contact coordinates are eliminated:
        the body rows, and the reduced multipliers ``reduce_lam @ lam``)."""
        red = self.phases[phase].red
        if red is None or name not in ("q", "v", "a", "lam"):
            return self.set(x, name, phase, value, mid)
        arr = np.atleast_2d(np.asarray(value, float))
        if name == "lam":
            return self.set(x, name, phase, red.reduce_lam @ arr, mid)
        if name == "q" and red.nconst and not mid:
            # the rolling constants from the first node
            self.set(x, "rolling constant", phase, np.asarray(red.constants(arr[:, 0])).reshape(-1, 1))
        return self.set(x, name, phase, arr[red.body_idx], mid)

    def parameters(self, task: Task, regularization: float = 0.0, rate_regularization: float = 0.0,
                   proximal: float = 0.0, reference: np.ndarray | None = None) -> np.ndarray:
        """NLP parameters: phase durations, horizon, mu, regularization weights,
        the proximal weight and its reference point ``reference`` (physical
        values, length ``nx``; None = zeros, allowed only with ``proximal=0``)."""
        p = np.zeros(self.nphase + 5 + self.nx)
        p[self.nphase + 2] = regularization
        p[self.nphase + 3] = rate_regularization
        p[self.nphase + 4] = proximal
        if reference is not None:
            ref = np.asarray(reference, float).ravel()
            if ref.size != self.nx:
                raise ValueError(f"reference has {ref.size} entries; the NLP has {self.nx} variables")
            p[self.nphase + 5:] = ref / np.where(self.S != 0, self.S, 1.0)
        elif proximal != 0.0:
            raise ValueError("a proximal weight needs a reference point")
        for k, ph in enumerate(task.phases):
            p[k] = ph.duration if ph.duration is not None else 0.0
        p[self.nphase] = task.horizon
        p[self.nphase + 1] = task.mu if task.mu is not None else 0.0
        return p

    def bounds(self, task: Task) -> tuple[np.ndarray, ...]:
        """(lbx, ubx, lbg, ubg) for the task's numbers."""
        if task.structure_key() != self.task_key:
            raise ValueError(f"task {task.name!r} does not have the structure this NLP was built for")
        r = self.robot
        lbx, ubx = np.full(self.nx, -np.inf), np.full(self.nx, np.inf)
        qlo, qhi = r.q_lower.copy(), r.q_upper.copy()
        for c, (lo, hi) in task.bounds.items():
            i = r.index(c)
            qlo[i], qhi[i] = max(qlo[i], lo), min(qhi[i], hi)
        lim = r.effort_limits
        last = self.nphase - 1
        for pv in self.phases:
            k, N = pv.k, pv.N
            mids = [False, True] if self.hs else [False]
            vidx = pv.vidx
            row = {i: j for j, i in enumerate(vidx)}  # full index -> row of the q, v, a blocks
            nr = len(vidx)
            for mid in mids:
                n = N - 1 if mid else N
                for nm, lo, hi in (("q", qlo[vidx], qhi[vidx]), ("u", -lim, lim)):
                    b = self.xblock(nm, k, mid)
                    lo_, hi_ = np.repeat(lo[None], n, 0).ravel(), np.repeat(hi[None], n, 0).ravel()
                    lbx[b.start:b.start + b.size], ubx[b.start:b.start + b.size] = lo_, hi_
            for mid in mids:
                for nm in ("v", "a"):
                    b = self.xblock(nm, k, mid)
                    for i in self.frozen:
                        idx = b.start + row[i] + nr * np.arange(len(b.nodes))
                        lbx[idx] = ubx[idx] = 0.0
            # contact points stay on the real segment (not its extension; when
            # eliminated, rows "contact on segment" do this)
            for cr in (pv.dyn.contact_rows if pv.red is None else ()):
                if cr.kind != "wheel_segment":
                    continue
                seg = task.terrain.features[cr.feature].segment
                i = r.index(f"arc_{cr.contact}")
                for mid in mids:
                    b = self.xblock("q", k, mid)
                    n = len(b.nodes)
                    idx = b.start + i + self.nq * np.arange(n)
                    lbx[idx] = np.maximum(lbx[idx], 0.0)
                    ubx[idx] = np.minimum(ubx[idx], seg.length)
            bq, bv = self.xblock("q", k), self.xblock("v", k)
            if k == 0:
                for c, val in task.initial.items():
                    if r.index(c) not in row:
                        continue  # an eliminated contact coordinate: implied by the body's
                    j = bq.start + row[r.index(c)]
                    lbx[j] = ubx[j] = val
                if pv.red is not None and pv.red.nconst and self.fully_fixed_start:
                    # the initial axle angles fix the rolling constants
                    q0, _ = r.default_state(task.phases[0].mode)
                    for c, val in task.initial.items():
                        q0[r.index(c)] = val
                    b = self.xblock("rolling constant", 0)
                    lbx[b.start:b.start + b.size] = ubx[b.start:b.start + b.size] = np.asarray(
                        pv.red.constants(q0)).ravel()
                if task.start_at_rest:
                    lbx[bv.start:bv.start + nr] = ubx[bv.start:bv.start + nr] = 0.0
            if k == last:
                for c, val in task.final.items():
                    j = bq.start + (N - 1) * nr + row[r.index(c)]
                    lbx[j] = ubx[j] = val
                if task.end_at_rest:
                    j = bv.start + (N - 1) * nr
                    lbx[j:j + nr] = ubx[j:j + nr] = 0.0
            if task.switch == "rest":
                if k > 0:
                    lbx[bv.start:bv.start + nr] = ubx[bv.start:bv.start + nr] = 0.0
                if k < last:
                    j = bv.start + (N - 1) * nr
                    lbx[j:j + nr] = ubx[j:j + nr] = 0.0
            if pv.free:
                b = self.xblock("duration", k)
                lbx[b.start] = task.phases[k].min_duration
                ubx[b.start] = task.horizon
        for (_k, _ci, _feat, lo, hi, b, _, _) in self.cone_specs:
            lbx[b.start:b.start + b.size] = lo
            ubx[b.start:b.start + b.size] = hi
        bad = np.nonzero(lbx > ubx + 1e-12)[0]
        if bad.size:
            i = bad[0]
            lab = self.xlabel(i)
            raise ValueError(f"task {task.name!r}: empty bounds on {lab}: [{lbx[i]}, {ubx[i]}]")
        lbg, ubg = np.zeros(self.ng), np.zeros(self.ng)
        for b in self.gblocks:
            lo, hi = b.lower, b.upper  # type: ignore[attr-defined]
            ci = getattr(b, "task_constraint", None)
            if ci is not None:
                c = task.constraints[ci]
                lo, hi = c.lower, c.upper
            m, n = len(b.rows), len(b.nodes)
            lo, hi = (np.broadcast_to(np.asarray(x, float).reshape(-1, 1) if np.size(x) > 1 else np.asarray(x, float),
                                      (m, n)) for x in (lo, hi))
            lbg[b.start:b.start + b.size] = lo.T.ravel()
            ubg[b.start:b.start + b.size] = hi.T.ravel()
        return lbx, ubx, lbg, ubg

    def xlabel(self, i: int) -> str:
        for b in self.xblocks:
            if b.start <= i < b.start + b.size:
                lab, k, node = b.label(i - b.start)
                return f"{lab}, phase {k}, node {_fmt_node(node)}"
        return f"x[{i}]"

    def glabel(self, i: int) -> tuple[str, int, float]:
        for b in self.gblocks:
            if b.start <= i < b.start + b.size:
                return b.label(i - b.start)
        return f"g[{i}]", -1, -1
