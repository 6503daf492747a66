"""Planning tasks: what to plan, separate from how it is transcribed and solved.

A :class:`Task` is a robot, a terrain, a hand-scheduled sequence of contact
modes (:class:`Phase`), a fixed total horizon, boundary conditions, path
constraints, non-penetration (:class:`Clearance`) and an objective. The five
tasks of the paper's Table I and a small ``wheel_ramp`` task are in the
registry, one per robot record (:mod:`trackleg_gym.robots.registry`; a
record's ``planner`` names its builder here, ``_tracked_ellipse`` and so on)::

    from planners import tasks
    tasks.names()
    task = tasks.get("tracked_ellipse", distance=5.0)   # task or robot overrides

Users build their own tasks with the same classes. Expressions in constraints
and objectives are callables ``f(node) -> casadi.SX`` of a :class:`NodeVars`
(the SX decision variables of one collocation point). The helpers here
(:class:`Coordinate`, :class:`LinkPosition`, ...) are frozen dataclasses, so a
task rebuilt with other goal values has the same *structure* and reuses the
compiled NLP; a plain function or lambda works too (cached by identity).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from trackleg_gym import robots as _robots
from trackleg_gym.model.robot import Dynamics, Robot
from trackleg_gym.robots.registry import ROBOTS, RegistryView, RobotEntry, resolve
from trackleg_gym.terrain import Terrain

# ------------------------------------------------------------------ size and value checks
PLAN_BYTES_PER_NODE = 12e3
"""Measured planner memory per node and squared coordinate count (bytes): the
NLP, its derivatives and IPOPT's workspace (peak RSS of a build and one IPOPT
iteration: tracked_ellipse, 4 coordinates, 0.15 MB/node; articulated_ugv, 14
coordinates, 2.25 MB/node)."""
_PLAN_BASE_BYTES = 250e6


def plan_memory_budget() -> float:
    """Bytes a plan may take: ``$TRACKLEG_PLAN_MEMORY_GB``, default half the
    machine's physical memory (4 GB where it is unknown)."""
    import os

    env = os.environ.get("TRACKLEG_PLAN_MEMORY_GB")
    if env:
        try:
            gb = float(env)
        except ValueError:
            gb = math.nan
        if not (math.isfinite(gb) and gb > 0):
            raise ValueError(f"TRACKLEG_PLAN_MEMORY_GB = {env!r} is not accepted: need a number of GB > 0")
        return gb * 1e9
    try:
        return 0.5 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 4e9


def max_nodes(robot: Robot) -> int:
    """The largest node count a plan of ``robot`` may have: the memory budget
    (:func:`plan_memory_budget`) over :data:`PLAN_BYTES_PER_NODE` times the
    squared coordinate count (on a 24 GB machine: about 62,000 nodes for the
    tracked ellipse, 5,000 for the articulated UGV)."""
    n = len(robot.coordinates)
    return max(2, int((plan_memory_budget() - _PLAN_BASE_BYTES) / (PLAN_BYTES_PER_NODE * n * n)))


def check_nodes(nodes, robot: Robot | None = None, least: int = 2, what: str = "nodes") -> int:
    """``nodes`` as an int, or ValueError/TypeError: an integer (not a float,
    not a bool) >= ``least`` and at most :func:`max_nodes` of ``robot``."""
    import numbers

    if isinstance(nodes, bool) or not isinstance(nodes, numbers.Integral):
        raise TypeError(f"{what}={nodes!r} is not accepted: need an integer >= {least}")
    n = int(nodes)
    if n < least:
        raise ValueError(f"{what}={n} is not accepted: need an integer >= {least}")
    if robot is not None:
        top = max_nodes(robot)
        if n > top:
            gb = (_PLAN_BASE_BYTES + PLAN_BYTES_PER_NODE * len(robot.coordinates) ** 2 * n) / 1e9
            raise ValueError(
                f"{what}={n} is not accepted for robot {robot.name!r}: the plan would take about {gb:.1f} GB, "
                f"over the budget of {plan_memory_budget() / 1e9:.1f} GB ($TRACKLEG_PLAN_MEMORY_GB, default "
                f"half the machine's memory); need {least} <= {what} <= {top}")
    return n


def _check_task_value(task: str, name: str, value):
    """Task parameters: ``nodes`` an integer, ``mu`` None or > 0, ``horizon`` > 0, the rest finite."""
    import numbers

    if name == "nodes":
        return check_nodes(value)
    if name == "mu" and value is None:
        return None
    need = {"horizon": "a finite number > 0 (s)", "mu": "None or a finite number > 0"}.get(
        name, "a finite number (m)")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"task {task!r}: {name}={value!r} is a {type(value).__name__}, not accepted; need {need}")
    v = float(value)
    if not math.isfinite(v) or (name in ("horizon", "mu") and not v > 0):
        raise ValueError(f"task {task!r}: {name}={value!r} is not accepted; need {need}")
    return v


__all__ = [
    "OBJECTIVES",
    "BaseSpeedSquared",
    "Clearance",
    "Constraint",
    "Coordinate",
    "Difference",
    "LinkAngle",
    "LinkPosition",
    "NodeVars",
    "Phase",
    "Speed",
    "Task",
    "get",
    "names",
    "register",
    "table1",
    "ugv_climb_pose",
]

OBJECTIVES = ("zero", "effort", "base_velocity")
_WHERE = ("start", "end", "all", "phase_start", "phase_end")


# --------------------------------------------------------------------------- nodes
@dataclass(frozen=True, eq=False)
class NodeVars:
    """The symbolic decision variables of one collocation point.

    Attributes:
        robot: the robot.
        dyn: the :class:`~trackleg_gym.model.robot.Dynamics` of the point's phase.
        phase: phase index (0-based).
        q, v, a: coordinates, velocities, accelerations, SX (nq,).
        u: actuator inputs, SX (nu,), N or N m.
        lam: constraint multipliers of the phase's mode, SX (nc,).
    """

    robot: Robot
    dyn: Dynamics
    phase: int
    q: ca.SX
    v: ca.SX
    a: ca.SX
    u: ca.SX
    lam: ca.SX

    def coord(self, name: str) -> ca.SX:
        """A coordinate by name."""
        return self.q[self.robot.index(name)]

    def _subs(self, expr: ca.SX) -> ca.SX:
        q0, v0 = self.robot.symbols
        return ca.substitute([expr], [q0, v0], [self.q, self.v])[0]

    def point(self, link: str, point=(0.0, 0.0)) -> ca.SX:
        """World position (2,) of a point fixed in a link frame."""
        return self._subs(self.robot.point_expr(link, point))

    def angle(self, link: str) -> ca.SX:
        """Absolute angle of a link frame (rad)."""
        return self._subs(self.robot.link_pose_expr(link)[1])

    def point_velocity(self, link: str, point=(0.0, 0.0)) -> ca.SX:
        """World velocity (2,) of a point fixed in a link frame."""
        q0, v0 = self.robot.symbols
        p = self.robot.point_expr(link, point)
        return self._subs(ca.jtimes(p, q0, v0))


@dataclass(frozen=True)
class Coordinate:
    """The coordinate ``name`` (m or rad)."""

    name: str

    def __call__(self, node: NodeVars) -> ca.SX:
        return node.coord(self.name)


@dataclass(frozen=True)
class Speed:
    """The velocity of coordinate ``name`` (m/s or rad/s)."""

    name: str

    def __call__(self, node: NodeVars) -> ca.SX:
        return node.v[node.robot.index(self.name)]


@dataclass(frozen=True)
class LinkPosition:
    """World x (``axis=0``) or y (``axis=1``) of a point fixed in a link (m)."""

    link: str
    axis: int = 0
    point: tuple[float, float] = (0.0, 0.0)

    def __call__(self, node: NodeVars) -> ca.SX:
        return node.point(self.link, self.point)[self.axis]


@dataclass(frozen=True)
class LinkAngle:
    """Absolute angle of a link frame (rad, CCW from +x)."""

    link: str

    def __call__(self, node: NodeVars) -> ca.SX:
        return node.angle(self.link)


@dataclass(frozen=True)
class Difference:
    """``first(node) - second(node)``."""

    first: Callable
    second: Callable

    def __call__(self, node: NodeVars) -> ca.SX:
        return self.first(node) - self.second(node)


@dataclass(frozen=True)
class BaseSpeedSquared:
    """Squared translational speed of a link's origin, ``||v_base||^2`` (m^2/s^2)."""

    link: str

    def __call__(self, node: NodeVars) -> ca.SX:
        w = node.point_velocity(self.link)
        return ca.dot(w, w)


# ------------------------------------------------------------------ specifications
@dataclass(frozen=True)
class Phase:
    """One contact mode held over part of the horizon.

    Attributes:
        mode: the contact mode (``"rear@seg0,front@seg1"``, a dict, a Mode, or
            None for the robot's default); normalized to its string by Task.
        nodes: collocation nodes of the phase (>= 2). Phases do not share
            nodes: the last node of a phase and the first of the next are at
            the same instant.
        duration: fixed duration (s), or None for a free duration (a decision
            variable; the free durations fill the horizon).
        min_duration: lower bound of a free duration (s).
        guess_duration: duration of the initial guess for a free phase (s);
            None = the free time split in proportion to the node counts.
    """

    mode: Any = None
    nodes: int = 21
    duration: float | None = None
    min_duration: float = 0.05
    guess_duration: float | None = None


@dataclass(frozen=True)
class Constraint:
    """``lower <= expr(node) <= upper`` at some nodes.

    Attributes:
        name: shown in diagnostics (e.g. "final net x").
        expr: ``f(NodeVars) -> SX`` (scalar or vector).
        lower, upper: bounds (broadcast to the size of expr); equal = equality.
            They are bounds of the NLP, so changing them reuses the compiled NLP.
        where: ``"start"`` (first node), ``"end"`` (last node), ``"all"``
            (every mesh node of ``phases``), ``"phase_start"`` / ``"phase_end"``
            (first / last node of each phase in ``phases``).
        phases: phase indices for "all"/"phase_*" (None = every phase).
    """

    name: str
    expr: Callable
    lower: Any = 0.0
    upper: Any = 0.0
    where: str = "end"
    phases: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.where not in _WHERE:
            raise ValueError(f"constraint {self.name!r}: where={self.where!r} is not one of {_WHERE}")
        if not callable(self.expr):
            raise TypeError(f"constraint {self.name!r}: expr {self.expr!r} is not callable")


@dataclass(frozen=True)
class Clearance:
    """Non-penetration of one body with terrain features, at every mesh node.

    The gap functions are smooth where they are used (no min/max):

    * a *segment* feature: the signed distance of the body to the segment's
      supporting line, ``>= margin``. Use it where the line is a valid local
      model of the ground (e.g. both lines of a concave valley).
    * a *convex vertex* (a step edge): the body must lie outside the corner's
      wedge; exactly, there is a unit normal ``n(psi)`` between the outward
      normals of the two segments meeting there with ``n . (p - vertex) -
      support >= margin`` for the body. ``psi`` is an auxiliary decision
      variable per node, bounded to the cone: smooth, and exact for the
      wedge (it covers the face and the top of a step and the rounded corner).

    Attributes:
        body: a wheel name (circle), an ellipse contact name, or a link with a
            rod (its two end points, radius 0).
        features: terrain feature names (segments or convex vertices).
        margin: minimum gap (m).
        phases: phase indices (None = every phase).
    """

    body: str
    features: tuple[str, ...]
    margin: float = 0.0
    phases: tuple[int, ...] | None = None


def _freeze(d: Mapping | None) -> tuple:
    return tuple(sorted((str(k), float(v)) for k, v in (d or {}).items()))


def _freeze_bounds(d: Mapping | None) -> tuple:
    return tuple(sorted((str(k), (float(v[0]), float(v[1]))) for k, v in (d or {}).items()))


def _struct_of(f: Any) -> Any:
    """A hashable structural key of an expression callable (value for frozen
    dataclasses, identity otherwise)."""
    try:
        hash(f)
        return f
    except TypeError:
        return ("id", id(f))


_SOLVE_ARGUMENTS = ("tol", "constr_viol_tol", "max_iter", "print_level", "sb")


def _check_ipopt_options(name: str, opts) -> None:
    """A task's ``ipopt_options``: a mapping of option names to numbers or strings,
    none of them one :func:`planners.solve` sets from its own arguments."""
    if not isinstance(opts, Mapping):
        raise TypeError(f"task {name!r}: ipopt_options must be a mapping of IPOPT option names to values, "
                        f"not {type(opts).__name__}")
    for k, v in opts.items():
        if not isinstance(k, str) or not k:
            raise TypeError(f"task {name!r}: ipopt_options key {k!r} is not an IPOPT option name (a string)")
        if k.removeprefix("ipopt.") in _SOLVE_ARGUMENTS:
            raise ValueError(f"task {name!r}: ipopt_options {k!r} is set by planners.solve's own arguments "
                             f"(tol, max_iter, verbose); accepted: any other IPOPT option")
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise TypeError(f"task {name!r}: ipopt_options[{k!r}] = {v!r}: a number or a string")


@dataclass(frozen=True, eq=False)
class Task:
    """A trajectory-optimization task (paper Sec. III).

    Attributes:
        name: task name.
        robot: the :class:`~trackleg_gym.model.robot.Robot`.
        phases: the contact-mode schedule (fixed by hand, as in the paper).
        horizon: total duration T (s), fixed.
        initial: coordinates fixed at t = 0 ({name: value}, m or rad).
        final: coordinates fixed at t = T.
        start_at_rest, end_at_rest: all velocities zero at t = 0 / t = T.
        switch: ``"rest"`` (paper: all velocities zero at every mode switch)
            or ``"continuous"`` (body velocities continuous).
        bounds: {coordinate: (lower, upper)} at every node, on top of the
            joint limits. Equal bounds *freeze* the coordinate (e.g. a level
            base): its velocity and acceleration are zero at every node and
            its integration rows are dropped.
        constraints: boundary and path :class:`Constraint` s.
        clearances: non-penetration :class:`Clearance` s.
        objective: ``"zero"``, ``"effort"`` (integral of ||u||^2, the smooth
            square of the paper's ||u||_2), ``"base_velocity"`` (integral of
            ||v_base||^2) or a callable ``f(node) -> SX`` integrand.
        mu: friction coefficient of the optional friction cone
            (lam_n >= 0, |lam_t| <= mu lam_n); None = no cone (the paper).
        terrain: the terrain (None = the robot's).
        guess: key frames ``((t, {coordinate: value}), ...)`` of the default
            initial guess (linear in t, projected onto each phase's
            constraints); coordinates not given come from ``initial`` and the
            robot's default state.
        regularization: weight of the small input regularization the solver
            adds (see :func:`planners.solve`); None = the solver's default.
        rate_regularization: weight of the input-rate regularization (see
            :func:`planners.solve`); None = the solver's default (0).
        ipopt_options: IPOPT options this task is solved with (``{"mu_strategy":
            "monotone"}``), under those a caller passes to :func:`planners.solve`
            (which win); not part of the NLP's structure. ``solve``'s own
            arguments (tol, max_iter, verbosity) are not accepted here.
        paper_time: the paper's Table I computation time (s), if any.
        paper_nodes: the paper's node count, if any.
        description: one line.
        params: the goal values the task was built with (documentation).
    """

    name: str
    robot: Robot
    phases: tuple[Phase, ...]
    horizon: float
    initial: Mapping[str, float] = field(default_factory=dict)
    final: Mapping[str, float] = field(default_factory=dict)
    start_at_rest: bool = True
    end_at_rest: bool = True
    switch: str = "rest"
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    constraints: tuple[Constraint, ...] = ()
    clearances: tuple[Clearance, ...] = ()
    objective: Any = "effort"
    mu: float | None = None
    terrain: Terrain | None = None
    guess: tuple = ()
    regularization: float | None = None
    rate_regularization: float | None = None
    ipopt_options: Mapping[str, Any] = field(default_factory=dict)
    paper_time: float | None = None
    paper_nodes: int | None = None
    description: str = ""
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.robot, Robot):
            raise TypeError(f"task {self.name!r}: robot must be a trackleg_gym Robot, not {type(self.robot)}")
        terrain = self.terrain or self.robot.terrain
        object.__setattr__(self, "terrain", terrain)
        phases = tuple(self.phases)
        if not phases:
            raise ValueError(f"task {self.name!r}: needs at least one Phase")
        norm = []
        for k, ph in enumerate(phases):
            if not isinstance(ph, Phase):
                raise TypeError(f"task {self.name!r}: phase {k} is {ph!r}, not a Phase")
            check_nodes(ph.nodes, what=f"task {self.name!r}: phase {k} nodes")
            if ph.duration is not None and not (ph.duration > 0):
                raise ValueError(f"task {self.name!r}: phase {k} duration {ph.duration!r} must be > 0 s")
            mode = str(self.robot.mode(ph.mode, terrain))
            norm.append(Phase(mode, int(ph.nodes), ph.duration, ph.min_duration, ph.guess_duration))
        object.__setattr__(self, "phases", tuple(norm))
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"task {self.name!r}: horizon {self.horizon!r} must be a finite T > 0 s")
        fixed = sum(p.duration for p in norm if p.duration is not None)
        nfree = sum(p.duration is None for p in norm)
        if nfree == 0 and abs(fixed - self.horizon) > 1e-9 * self.horizon:
            raise ValueError(
                f"task {self.name!r}: fixed phase durations sum to {fixed} s, not the horizon {self.horizon} s"
            )
        if nfree and fixed + sum(p.min_duration for p in norm if p.duration is None) >= self.horizon:
            raise ValueError(f"task {self.name!r}: no time left for the free phases within {self.horizon} s")
        if nfree == 1:  # a lone free phase fills what the fixed ones leave
            norm = [Phase(p.mode, p.nodes, self.horizon - fixed, p.min_duration, p.guess_duration)
                    if p.duration is None else p for p in norm]
            object.__setattr__(self, "phases", tuple(norm))
        if self.switch not in ("rest", "continuous"):
            raise ValueError(f"task {self.name!r}: switch={self.switch!r}; accepted: 'rest', 'continuous'")
        if isinstance(self.objective, str) and self.objective not in OBJECTIVES:
            raise ValueError(
                f"task {self.name!r}: objective {self.objective!r} is not one of {OBJECTIVES} or a callable"
            )
        if not isinstance(self.objective, str) and not callable(self.objective):
            raise TypeError(f"task {self.name!r}: objective {self.objective!r} is neither a name nor callable")
        if self.mu is not None and not (self.mu > 0):
            raise ValueError(f"task {self.name!r}: friction coefficient mu={self.mu!r} must be > 0 or None")
        for d in (self.initial, self.final, self.bounds):
            for c in d:
                self.robot.index(c)  # raises ValueError naming the coordinate
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise TypeError(f"task {self.name!r}: {c!r} is not a Constraint")
            for k in c.phases or ():
                if not 0 <= k < len(norm):
                    raise ValueError(f"constraint {c.name!r}: phase {k} not in 0..{len(norm) - 1}")
        feats = terrain.features
        for cl in self.clearances:
            for f in cl.features:
                if f not in feats:
                    raise ValueError(f"clearance of {cl.body!r}: unknown feature {f!r}; features {sorted(feats)}")
                if feats[f].kind == "vertex" and not feats[f].convex:
                    raise ValueError(
                        f"clearance of {cl.body!r}: vertex {f!r} is concave; use its two segments' lines"
                    )
            _body_kind(self.robot, cl.body)
        _check_ipopt_options(self.name, self.ipopt_options)
        object.__setattr__(self, "ipopt_options", dict(self.ipopt_options))
        object.__setattr__(self, "initial", dict(self.initial))
        object.__setattr__(self, "final", dict(self.final))
        object.__setattr__(self, "bounds", dict(self.bounds))
        object.__setattr__(self, "constraints", tuple(self.constraints))
        object.__setattr__(self, "clearances", tuple(self.clearances))

    # ------------------------------------------------------------------ queries
    @property
    def nodes(self) -> int:
        """Total node count (sum over phases)."""
        return sum(p.nodes for p in self.phases)

    def modes(self) -> list[str]:
        return [p.mode for p in self.phases]

    def with_nodes(self, nodes: int | None) -> Task:
        """The same task with ``nodes`` in all, split over the phases in
        proportion to their node counts (at least 2 each)."""
        if nodes is None:
            return self
        nodes = check_nodes(nodes, self.robot, least=2 * len(self.phases))
        if nodes == self.nodes:
            return self
        K = len(self.phases)
        if nodes < 2 * K:
            raise ValueError(f"nodes={nodes} is too few for {K} phase(s): need >= {2 * K}")
        w = np.array([p.nodes for p in self.phases], float)
        raw = w / w.sum() * nodes
        n = np.maximum(2, np.floor(raw).astype(int))
        while n.sum() < nodes:
            n[np.argmax(raw - n)] += 1
        while n.sum() > nodes:
            i = np.argmax(np.where(n > 2, n - raw, -np.inf))
            n[i] -= 1
        phases = tuple(Phase(p.mode, int(k), p.duration, p.min_duration, p.guess_duration)
                       for p, k in zip(self.phases, n))
        import dataclasses

        return dataclasses.replace(self, phases=phases)

    def structure_key(self) -> tuple:
        """Everything that shapes the NLP (not the bound values)."""
        return (
            self.robot.spec,
            self.terrain,
            tuple((p.mode, p.nodes, p.duration is None) for p in self.phases),
            tuple(sorted(self.initial)),
            tuple(sorted(self.final)),
            self.start_at_rest,
            self.end_at_rest,
            self.switch,
            tuple(sorted((c, lo == hi) for c, (lo, hi) in self.bounds.items())),
            tuple((c.name, _struct_of(c.expr), c.where, c.phases, np.size(c.lower), np.size(c.upper))
                  for c in self.constraints),
            tuple(self.clearances),
            _struct_of(self.objective),
            self.mu is not None,
        )

    def __repr__(self) -> str:
        return (f"Task({self.name!r}, robot={self.robot.name!r}, phases={self.modes()}, "
                f"nodes={[p.nodes for p in self.phases]}, T={self.horizon})")


def _body_kind(robot: Robot, body: str) -> str:
    if body in [w.name for w in robot.wheels]:
        return "wheel"
    if body in [e.name for e in robot.ellipses]:
        return "ellipse"
    if body in [r.link for r in robot.spec.rods]:
        return "rod"
    raise ValueError(
        f"clearance body {body!r} is not a wheel {[w.name for w in robot.wheels]}, an ellipse "
        f"{[e.name for e in robot.ellipses]} or a rod link {[r.link for r in robot.spec.rods]}"
    )


# -------------------------------------------------------------------- the registry
# The robots' own tasks come from their records (trackleg_gym.robots.registry:
# a record's ``planner`` names its builder here); register() adds others.
_REGISTRY: dict[str, tuple[Callable[..., Task], tuple[str, ...]]] = {}


def register(name: str, builder: Callable[..., Task], task_parameters: Sequence[str]) -> None:
    """Add a task builder. ``builder(robot_overrides: dict, **task_parameters) -> Task``
    (a robot's own task is declared in its record instead: ``docs/adding-a-robot.md``)."""
    _REGISTRY[name] = (builder, tuple(task_parameters))


def _record_task(entry: RobotEntry) -> tuple[Callable[..., Task], tuple[str, ...]]:
    builder = resolve(entry.planner.builder, __name__)
    if not callable(builder):
        raise TypeError(f"robot {entry.name!r}: planner builder {entry.planner.builder!r} is not callable")
    return functools.partial(builder, robot=entry.name), tuple(entry.planner.parameters)


_RECORD_TASKS = RegistryView(lambda e: None if e.planner is None else e.name, _record_task)
"""robot name -> (builder, task parameters) of every record with a planner task."""


def _lookup(name: str) -> tuple[Callable[..., Task], tuple[str, ...]]:
    if name in _RECORD_TASKS:
        return _RECORD_TASKS[name]
    if name in _REGISTRY:
        return _REGISTRY[name]
    raise ValueError(f"unknown task {name!r}; registered: {names()}")


def names() -> list[str]:
    """Registered task names: the robot records' tasks, then those of :func:`register`."""
    return list(_RECORD_TASKS) + [n for n in _REGISTRY if n not in _RECORD_TASKS]


def table1() -> list[str]:
    """The paper's Table I tasks, in its order (the records' ``planner.table1`` rows)."""
    rows = sorted((e.planner.table1, e.name) for e in ROBOTS.values()
                  if e.planner is not None and e.planner.table1 is not None)
    return [n for _, n in rows]


def get(name: str, **overrides) -> Task:
    """Build a registered task.

    Keyword arguments are task parameters (goal distance, horizon, ...; see
    ``parameters(name)``) or robot parameters (``robots.parameter_names``),
    e.g. ``get("wheel_ramp", torque_limit=0.5)``.

    Raises:
        ValueError: unknown task or parameter.
    """
    builder, tparams = _lookup(name)
    rparams = _robots.parameter_names(name) if name in _robots.names() else []
    bad = [k for k in overrides if k not in tparams and k not in rparams]
    if bad:
        raise ValueError(
            f"task {name!r}: unknown parameter(s) {bad}; task parameters {list(tparams)}, "
            f"robot parameters {rparams}"
        )
    tkw = {k: _check_task_value(name, k, v) for k, v in overrides.items() if k in tparams}
    rkw = {k: v for k, v in overrides.items() if k not in tparams}
    task = builder(rkw, **tkw)
    check_nodes(task.nodes, task.robot, least=2 * len(task.phases))
    return task


def parameters(name: str) -> list[str]:
    """Task parameters of a registered task."""
    return list(_lookup(name)[1])


def _rest_q(robot: Robot) -> dict[str, float]:
    q, _ = robot.default_state()
    return {c: float(x) for c, x in zip(robot.coordinates, q)}


# ------------------------------------------------------------------------ the tasks
def _wheel_ramp(rkw, distance=3.0, horizon=3.0, nodes=51, mu=None, *, robot: str):
    """Roll ``distance`` m up the ramp in ``horizon`` s, rest to rest, effort."""
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    arc1 = q0["arc_wheel"] + distance
    return Task(
        name=name,
        robot=robot,
        phases=(Phase(None, nodes),),
        horizon=horizon,
        initial=q0,
        final={"arc_wheel": arc1},
        objective="effort",
        mu=mu,
        guess=((0.0, {"arc_wheel": q0["arc_wheel"]}), (horizon, {"arc_wheel": arc1})),
        description=f"roll {distance} m up the ramp in {horizon} s, rest to rest, integral of ||u||^2",
        params=dict(distance=distance, horizon=horizon),
    )


def _tracked_ellipse(rkw, distance=7.0, horizon=5.0, nodes=101, mu=None, *, robot: str):
    """Net CoM x 0 -> distance in horizon s by track drive alone (Fig. 7)."""
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    return Task(
        name=name,
        robot=robot,
        phases=(Phase(None, nodes),),
        horizon=horizon,
        initial=q0,
        constraints=(Constraint("final net x", LinkPosition("ellipse", 0), distance, distance, "end"),),
        objective="effort",
        mu=mu,
        guess=((0.0, {}), (horizon, {"beta": 0.0, "s": -distance})),
        paper_time=0.9,
        paper_nodes=101,
        description=f"net centre x 0 -> {distance} m in {horizon} s on flat ground, track drive, integral of ||u||^2",
        params=dict(distance=distance, horizon=horizon),
    )


def _tracked_double_pendulum(rkw, distance=2.0, horizon=4.0, nodes=51, mu=None, *, robot: str):
    """Balance two passive rods upright while driving distance m (Fig. 8).

    The horizon is 4 s, not the 3 s of robots-and-tasks.md: with the catalog
    numbers (drive limit 10 N) 2 m in 3 s sits on the edge of feasibility
    (solutions saturate the drive with the body rocking by +-80 deg, and IPOPT
    fails from goals of 1.8 or 2.2 m); from 3.4 s on it solves in a few
    iterations from the default guess.
    """
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    up = math.pi / 2
    return Task(
        name=name,
        robot=robot,
        phases=(Phase(None, nodes),),
        horizon=horizon,
        initial=q0,  # rods upright: absolute angle theta + pivot1 + pi/2 = pi/2
        constraints=(
            Constraint("final net x", LinkPosition("ellipse", 0), distance, distance, "end"),
            Constraint("final rod1 upright", LinkAngle("rod1"), up, up, "end"),
            Constraint("final rod2 upright", LinkAngle("rod2"), up, up, "end"),
        ),
        clearances=(Clearance("rod1", ("seg0",)), Clearance("rod2", ("seg0",))),
        objective="zero",
        mu=mu,
        guess=((0.0, {}), (horizon, {"s": -distance})),
        paper_time=0.4,
        paper_nodes=51,
        description=f"both rods upright at start and end, x 0 -> {distance} m in {horizon} s, feasibility",
        params=dict(distance=distance, horizon=horizon),
    )


def _tracked_bicycle(rkw, distance=10.0, lift=0.6, horizon=10.0, nodes=101, mu=None, *, robot: str):
    """Drive the base distance m and lift it by lift m, level (Fig. 9)."""
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    x1, y1 = q0["x"] + distance, q0["y"] + lift
    return Task(
        name=name,
        robot=robot,
        phases=(Phase(None, nodes),),
        horizon=horizon,
        initial=q0,
        final={"x": x1, "y": y1},
        bounds={"theta": (0.0, 0.0)},  # base horizontal at every instant
        # a leg rod runs from a base end (clear when the base rod is) to an
        # ellipse centre (above the ground in contact), so only the base needs a row
        clearances=(Clearance("base", ("seg0",)),),
        objective="base_velocity",
        mu=mu,
        guess=((0.0, {}), (horizon, {"x": x1, "s_rear": -distance, "s_front": -distance})),
        # the objective sees only the base: the legs, ellipses and tracks have
        # flat directions (and two contacts an internal force), and trapezoid
        # inputs ring along them. 1e-2 of the normalized effort and of its rate
        # make them unique and smooth: objective +0.5 % over the 1e-6-regularized
        # optimum (10.19 vs 10.14), 27 instead of 51 (1e-2, 0) or 500+ (1e-6) iterations
        regularization=1e-2,
        rate_regularization=1e-2,
        # the monotone barrier: 32 iterations instead of 35, one factorization
        # each (the adaptive strategy's probing solves gone), the same
        # optimum (10.189750); 1.03-1.17 s against 1.25-1.32 s median of 5
        # solves (2026-12-24, idle machine, scratch scan of IPOPT options).
        # Not for the other Table I tasks: the double pendulum 7 instead of 5
        # iterations, the UGV 97 instead of 14
        ipopt_options={"mu_strategy": "monotone"},
        paper_time=38.5,
        paper_nodes=101,
        description=f"base x +{distance} m and height +{lift} m in {horizon} s, base level, integral of ||v_base||^2",
        params=dict(distance=distance, lift=lift, horizon=horizon),
    )


def _wheeled_bicycle(rkw, distance=10.0, horizon=10.0, nodes=(35, 16, 50), mu=None, *, robot: str):
    """Climb onto the 15 deg ramp through three contact modes (Fig. 10)."""
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    x1 = q0["x"] + distance
    p = robot.parameters
    half = p["base_length"] / 2
    xr = p["ramp_x"]
    # guess: constant speed; the front wheel reaches the ramp foot at base x =
    # ramp_x - half, the rear one at ramp_x + half
    v = distance / horizon
    t1, t2 = (xr - half - q0["x"]) / v, (xr + half - q0["x"]) / v
    n = tuple(nodes) if not isinstance(nodes, int) else _split(nodes, (35, 16, 50))
    both_lines = ("seg0", "seg1")
    return Task(
        name=name,
        robot=robot,
        phases=(
            Phase("rear@seg0,front@seg0", n[0], None, 0.2, t1),
            Phase("rear@seg0,front@seg1", n[1], None, 0.2, t2 - t1),
            Phase("rear@seg1,front@seg1", n[2], None, 0.2, horizon - t2),
        ),
        horizon=horizon,
        initial=q0,
        final={"x": x1},
        clearances=(
            Clearance("front", ("seg1",), phases=(0,)),
            Clearance("rear", ("seg1",), phases=(0, 1)),
            # the legs run from the base ends to wheel centres (r clear of both
            # lines), so base clearance covers them: a segment is above a line
            # when both its ends are
            Clearance("base", both_lines),
        ),
        objective="effort",
        mu=mu,
        guess=((0.0, {}), (horizon, {"x": x1})),
        paper_time=3.8,
        paper_nodes=101,
        description=(f"flat then a {p['ramp_angle_deg']} deg ramp at x = {xr} m; base x +{distance} m in "
                     f"{horizon} s through three contact modes, rest at each switch, integral of ||u||^2"),
        params=dict(distance=distance, horizon=horizon),
    )


def _articulated_ugv(rkw, ahead=0.3, horizon=4.0, nodes=(26, 25), mu=None, *, robot: str):
    """Put FW1 on the step, then bring FW2 ahead of it (Fig. 11)."""
    name, robot = robot, _robots.load(robot, **rkw)
    q0 = _rest_q(robot)
    n = tuple(nodes) if not isinstance(nodes, int) else _split(nodes, (26, 25))
    edge = "v2"  # the step's convex edge; its wedge covers the face and the top
    clear = [Clearance(w, ("seg0", edge)) for w in ("BW1",)]
    clear += [Clearance("FW2", (edge,), phases=(0,)), Clearance("FW1", ("seg0", edge), phases=(0,))]
    clear += [Clearance("FW2", ("seg0", edge), phases=(1,)), Clearance("FW1", (edge,), phases=(1,))]
    # rods: the wheel centres at their ends are clear of the ground line, so the
    # base (whose front end is the hip) needs the line row; every rod needs the edge
    clear += [Clearance("base", ("seg0", edge)), Clearance("thigh", (edge,)), Clearance("shank", (edge,))]
    p = robot.parameters
    sx = p["step_x"]
    return Task(
        name=name,
        robot=robot,
        phases=(
            Phase("BW1@seg0,FW2@seg0", n[0], None, 0.2, horizon / 2),
            Phase("BW1@seg0,FW1@seg2", n[1], None, 0.2, horizon / 2),
        ),
        horizon=horizon,
        initial=q0,
        constraints=(
            Constraint("FW2 ahead of FW1", Difference(LinkPosition("FW2_wheel", 0), LinkPosition("FW1_wheel", 0)),
                       ahead, np.inf, "end"),
        ),
        clearances=tuple(clear),
        objective="zero",
        mu=mu,
        guess=_ugv_guess(robot, horizon),
        paper_time=35.1,
        paper_nodes=51,
        description=(f"step {p['step_height']} m at x = {sx} m: mode 1 puts FW1 on the step, mode 2 brings "
                     f"FW2 >= {ahead} m ahead of FW1, at rest; feasibility"),
        params=dict(ahead=ahead, horizon=horizon),
    )


def ugv_climb_pose(robot: Robot, knee_abs_deg: float) -> dict[str, float]:
    """A key-frame pose of the UGV's step climb (Fig. 11): FW1 on the step
    0.15 m past the edge, the thigh 10 deg down from the hip to it, BW1 on the
    ground, and the shank at ``knee_abs_deg`` from horizontal (-150: back down
    to FW2 on the lower ground; -330: swung clockwise over the top, 30 deg
    above horizontal ahead of FW1; -360: level)."""
    p = robot.parameters
    r, Lb, Lt = p["wheel_radius"], p["base_length"], p["thigh_length"]
    fw1 = (p["step_x"] + 0.15, p["step_height"] + r)
    th_abs = math.radians(-10.0)
    hip = (fw1[0] - Lt * math.cos(th_abs), fw1[1] - Lt * math.sin(th_abs))
    theta = math.asin(max(-0.9, min(0.9, (hip[1] - r) / Lb)))
    x = hip[0] - 0.5 * Lb * math.cos(theta)
    return {"x": x, "theta": theta, "hip": th_abs - theta,
            "knee": math.radians(knee_abs_deg) - th_abs}


def _ugv_guess(robot: Robot, horizon: float) -> tuple:
    """Key frames for the step climb: the shank back down at the switch,
    swung over the top at the end (see :func:`ugv_climb_pose`)."""
    return ((0.0, {}), (horizon / 2, ugv_climb_pose(robot, -150.0)),
            (horizon, ugv_climb_pose(robot, -330.0)))


def _split(total: int, weights: Sequence[int]) -> tuple[int, ...]:
    w = np.asarray(weights, float)
    n = np.maximum(2, np.round(w / w.sum() * total).astype(int))
    n[-1] += total - n.sum()
    if n[-1] < 2:
        raise ValueError(f"nodes={total} is too few for {len(weights)} phases")
    return tuple(int(k) for k in n)
