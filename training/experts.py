"""The planner as expert: env goals to planner tasks, and re-planning from any state.

An :class:`Expert` knows, for one environment id, how to turn the goal the
env drew and a start state into a :class:`planners.Task` (the same kind of
task as the paper's, with the env's goal as its final condition), how long a
horizon that goal needs, and how to re-plan from a state the learner visited
(DAgger): back onto the reference over a short receding horizon
(:meth:`Expert.track`, the default label) or to the goal over the rest of
the reference (:meth:`Expert.replan`), warm-started from the reference.

Start states are pinned exactly, at rest or not: the coordinates (and
velocities) that the mode's position constraints ``phi(q) = 0`` (and velocity
constraints ``A v = 0``) determine are left free, chosen by a pivoted QR of
``phi_q`` (and ``A``) at the state, the wheel contact coordinates first (the
planner eliminates those and ignores initial values given for them), so the pinned values and the constraints
at the first node are independent (no redundant equality rows for IPOPT),
and by the implicit function theorem they fix the state uniquely.

Plans use ``constraint_level="all"`` (``phi = 0`` and ``A v = 0`` at every
node): the simulator follows them, and a re-plan from a point of a plan
recovers the plan's own remainder (with ``"first"`` the drift off the
manifold changes the optimum).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from trackleg_gym.robots.registry import RegistryView, RobotEntry, env_id, resolve

__all__ = ["Expert", "ExpertSettings", "GOAL_TASKS", "expert_for", "pinned_start",
           "result_tail", "result_window", "mean_controls", "holding_control", "SpeedsOf", "AccelerationsOf",
           "ProjectedOn", "NormalForceOf", "EffortAndSpeed"]


# ------------------------------------------------------------ expression helpers
@dataclass(frozen=True)
class SpeedsOf:
    """The velocities of the coordinates ``indices`` (vector)."""

    indices: tuple[int, ...]

    def __call__(self, node):
        return ca.vertcat(*[node.v[i] for i in self.indices])


@dataclass(frozen=True)
class AccelerationsOf:
    """The accelerations of the coordinates ``indices`` (vector)."""

    indices: tuple[int, ...]

    def __call__(self, node):
        return ca.vertcat(*[node.a[i] for i in self.indices])


@dataclass(frozen=True)
class ProjectedOn:
    """``dot(point(link) - origin, direction)``: the position of a link's
    origin along a direction (e.g. the distance along a ramp), m."""

    link: str
    origin: tuple[float, float]
    direction: tuple[float, float]

    def __call__(self, node):
        p = node.point(self.link)
        return (p[0] - self.origin[0]) * self.direction[0] + (p[1] - self.origin[1]) * self.direction[1]


def _contact_columns(robot) -> list[int]:
    """The wheel contact coordinates (``phi_<wheel>``, ``arc_<wheel>``)."""
    return [i for i, c in enumerate(robot.coordinates) if c.startswith("phi_") or c.startswith("arc_")]


def _dependent(J: np.ndarray, prefer=()) -> list[int]:
    """Columns a pivoted QR picks to be solved for (rank of J of them);
    the columns ``prefer`` are scaled up so that they are picked first."""
    if J.size == 0 or J.shape[0] == 0:
        return []
    J = np.array(J, float)
    if len(prefer):
        J[:, list(prefer)] *= 1e3
    _, R, piv = scipy.linalg.qr(J, pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > 1e-9 * max(1.0, d[0]))) if d.size else 0
    return sorted(int(i) for i in piv[:rank])


def _well_posed(J: np.ndarray, dep) -> bool:
    """Whether the columns ``dep`` of J can be solved for: as many as J's
    rank, and the submatrix well conditioned (smallest of its singular
    values >= 1e-3 x the largest)."""
    J = np.asarray(J, float)
    if J.size == 0 or J.shape[0] == 0:
        return len(dep) == 0
    s = np.linalg.svd(J, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * max(1.0, s[0])))
    if rank != len(dep):
        return False
    if rank == 0:
        return True
    sd = np.linalg.svd(J[:, sorted(dep)], compute_uv=False)
    return bool(sd[rank - 1] >= 1e-3 * sd[0])


def pinned_start(robot, mode, q, v, keep=None) -> tuple[dict[str, float], tuple[int, ...], np.ndarray]:
    """Which coordinates and velocities to pin so that a task starts at (q, v).

    Args:
        keep: optional ``(dependent coordinates, dependent velocities)``
            index sets of an earlier call (:func:`dependent_sets`), reused
            where they are still well posed at (q, v): successive re-plans
            then keep one NLP structure.

    Returns:
        (initial {coordinate: value} for the independent coordinates,
        indices of the independent velocities, their values).
    """
    dep_q, dep_v = dependent_sets(robot, mode, q, keep)
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    initial = {c: float(q[i]) for i, c in enumerate(robot.coordinates) if i not in dep_q}
    iv = tuple(i for i in range(robot.nq) if i not in dep_v)
    return initial, iv, v[list(iv)]


def dependent_sets(robot, mode, q, keep=None) -> tuple[frozenset, frozenset]:
    """The coordinates and velocities that the mode's constraints determine
    at q (see the module doc): ``keep`` (an earlier answer) where it is
    still well posed, else a pivoted QR of ``phi_q`` and ``A``."""
    dyn = robot.dynamics(mode)
    q = np.asarray(q, float)
    _, Jphi = dyn.functions["phi"](q)
    Jphi = np.asarray(Jphi).reshape(-1, robot.nq)
    A = dyn.A(q)
    if keep is not None and _well_posed(Jphi, keep[0]) and _well_posed(A, keep[1]):
        return frozenset(keep[0]), frozenset(keep[1])
    # the wheel contact coordinates are the ones to solve for: the planner
    # eliminates them by their closed forms where it can, and then ignores
    # initial values given for them (the body's pose would be left free)
    contact = _contact_columns(robot)
    return frozenset(_dependent(Jphi, contact)), frozenset(_dependent(A, contact))


def holding_control(robot, mode, q) -> np.ndarray:
    """The control that keeps the robot at rest at ``q`` (zero acceleration),
    least squares: the KKT forward dynamics are affine in u, so with
    ``qdd(u) = qdd(0) + D u`` it is ``-pinv(D) qdd(0)`` (N or N m)."""
    from .linearize import continuous_jacobians

    dyn = robot.dynamics(mode)
    n = robot.nq
    v0 = np.zeros(n)
    u0 = np.zeros(robot.nu)
    _, Bc, a0 = continuous_jacobians(dyn, q, v0, u0)
    D = Bc[n:]
    return -np.linalg.pinv(D) @ a0


def mean_controls(result, times: np.ndarray, dt: float, samples: int = 8,
                  after=None) -> np.ndarray:
    """Mean planned control over each period ``[t, t + dt]`` (zero-order-hold
    labels). Past the plan's end the control is ``after`` (e.g. the holding
    control), or the final control when None. Returns (len(times), nu)."""
    t0, t1 = float(result.t[0]), float(result.t[-1])
    # midpoint rule on `samples` sub-intervals (exact for piecewise-linear u
    # up to the node kinks)
    off = (np.arange(samples) + 0.5) / samples * dt
    raw = np.asarray(times, float)[:, None] + off[None, :]
    ts = np.clip(raw, t0, t1)
    u = result.interpolate(ts.ravel()).u.reshape(len(times), samples, -1)
    if after is not None:
        u[raw > t1] = np.asarray(after, float)
    return u.mean(axis=1)


def result_tail(result, t_from: float, nodes: int | None = None):
    """The part of a single-phase (or last-phase) plan after ``t_from``,
    re-timed to start at 0: a primal warm start for a re-plan (the solver
    interpolates it onto the new nodes)."""
    k = result.phase_at(t_from)
    sl = result.phase_slice(k)
    t_end = float(result.t[sl][-1])
    n = nodes or max(2, sl.stop - sl.start)
    ts = np.linspace(t_from, t_end, n)
    ts[-1] = t_end
    s = result.interpolate(ts)
    lam = result.lam_phases[k]
    tk = result.t[sl]
    L = (np.array([np.interp(ts, tk, lam[:, i]) for i in range(lam.shape[1])]).T
         if lam.size else np.zeros((n, 0)))
    later = list(range(k + 1, len(result.modes)))
    # keep later phases unchanged (shifted)
    t_parts, q_parts, v_parts, a_parts, u_parts, ph, lams, ptimes = [ts - t_from], [s.q], [s.v], [s.a], [s.u], \
        [np.zeros(n, int)], [L], [(0.0, t_end - t_from)]
    for j, kk in enumerate(later, start=1):
        sl2 = result.phase_slice(kk)
        t_parts.append(result.t[sl2] - t_from)
        q_parts.append(result.q[sl2])
        v_parts.append(result.v[sl2])
        a_parts.append(result.a[sl2])
        u_parts.append(result.u[sl2])
        ph.append(np.full(sl2.stop - sl2.start, j))
        lams.append(result.lam_phases[kk])
        a0, a1 = result.phase_times[kk]
        ptimes.append((a0 - t_from, a1 - t_from))
    ncmax = max(l.shape[1] for l in lams)
    lam_all = np.vstack([np.hstack([l, np.full((l.shape[0], ncmax - l.shape[1]), np.nan)]) for l in lams])
    return dataclasses.replace(
        result, t=np.concatenate(t_parts), q=np.vstack(q_parts), v=np.vstack(v_parts),
        a=np.vstack(a_parts), u=np.vstack(u_parts), lam=lam_all, lam_phases=tuple(lams),
        phase=np.concatenate(ph), modes=tuple(result.modes[k:]), phase_times=tuple(ptimes),
        transcription="trapezoid", mid=(), _raw={})


def result_window(result, t_from: float, horizon: float, nodes: int):
    """The plan on ``[t_from, t_from + horizon]`` as a one-phase result re-timed
    to start at 0 (a primal warm start for a tracking re-plan). Past the plan's
    end the final state is held (zero velocity and acceleration, the final
    control). Raises ValueError if the window spans a mode switch."""
    t_end = float(result.t[-1])
    ts = np.linspace(t_from, t_from + horizon, int(nodes))
    k0 = result.phase_at(min(t_from, t_end))
    k1 = result.phase_at(min(t_from + horizon, t_end))
    if k0 != k1:
        raise ValueError(f"window [{t_from}, {t_from + horizon}] s spans modes {result.modes[k0]} -> "
                         f"{result.modes[k1]}")
    s = result.interpolate(np.clip(ts, float(result.t[0]), t_end))
    past = ts > t_end
    v, a = s.v.copy(), s.a.copy()
    v[past] = 0.0
    a[past] = 0.0
    sl = result.phase_slice(k0)
    lam = result.lam_phases[k0]
    tk = result.t[sl]
    tc = np.clip(ts, tk[0], tk[-1])
    L = (np.array([np.interp(tc, tk, lam[:, i]) for i in range(lam.shape[1])]).T
         if lam.size else np.zeros((len(ts), 0)))
    return dataclasses.replace(
        result, t=ts - t_from, q=s.q, v=v, a=a, u=s.u, lam=L, lam_phases=(L,),
        phase=np.zeros(len(ts), int), modes=(result.modes[k0],), phase_times=((0.0, float(horizon)),),
        transcription="trapezoid", mid=(), _raw={})


_MIN_LAST = 0.3   # s: shortest last phase of a multiphase tracking window
_MIN_PHASE = 0.05  # s: shortest phase of a tracking window (its first may be nearly over)


def _window_phases(result, t_from: float, horizon: float, ks, nodes: int):
    """The plan on ``[t_from, t_from + horizon]`` over its phases ``ks`` as a
    multiphase result re-timed to start at 0, ``nodes`` nodes per phase
    (past the plan's end its final state at rest)."""
    t_end = float(result.t[-1])
    te = t_from + horizon
    ts_all, q, v, a, u, lams, ph, times = [], [], [], [], [], [], [], []
    for j, k in enumerate(ks):
        pa, pb = (float(x) for x in result.phase_times[k])
        lo = max(pa, t_from) if j == 0 else pa
        hi = min(pb, te) if j < len(ks) - 1 else te
        ts = np.linspace(lo, hi, int(nodes))
        eps = 1e-9
        tc = np.clip(ts, pa + eps, min(pb, t_end) - eps)
        sl = result.phase_slice(k)
        tk = result.t[sl]
        s = _interp_in_phase(result, sl, tc)
        vv, aa = s[1].copy(), s[2].copy()
        past = ts > t_end
        vv[past] = 0.0
        aa[past] = 0.0
        lam = result.lam_phases[k]
        L = (np.array([np.interp(np.clip(tc, tk[0], tk[-1]), tk, lam[:, i]) for i in range(lam.shape[1])]).T
             if lam.size else np.zeros((len(ts), 0)))
        ts_all.append(ts - t_from)
        q.append(s[0])
        v.append(vv)
        a.append(aa)
        u.append(s[3])
        lams.append(L)
        ph.append(np.full(len(ts), j))
        times.append((lo - t_from, hi - t_from))
    ncmax = max(l.shape[1] for l in lams)
    lam_all = np.vstack([np.hstack([l, np.full((l.shape[0], ncmax - l.shape[1]), np.nan)]) for l in lams])
    return dataclasses.replace(
        result, t=np.concatenate(ts_all), q=np.vstack(q), v=np.vstack(v), a=np.vstack(a), u=np.vstack(u),
        lam=lam_all, lam_phases=tuple(lams), phase=np.concatenate(ph), modes=tuple(result.modes[k] for k in ks),
        phase_times=tuple(times), transcription="trapezoid", mid=(), _raw={})


def _interp_in_phase(result, sl, ts):
    """(q, v, a, u) of phase slice ``sl`` linearly interpolated at ``ts``
    (inside the phase: a switch's repeated instant takes this phase's node)."""
    tk = result.t[sl]
    out = []
    for arr in (result.q, result.v, result.a, result.u):
        A = arr[sl]
        out.append(np.array([np.interp(ts, tk, A[:, i]) for i in range(A.shape[1])]).T.reshape(len(ts), -1))
    return out


def _clearances_of(clearances, m: int):
    """The clearances of the first ``m`` phases of a schedule."""
    out = []
    for c in clearances:
        if c.phases is None:
            out.append(c)
            continue
        ph = tuple(p for p in c.phases if p < m)
        if ph:
            out.append(dataclasses.replace(c, phases=ph))
    return tuple(out)


def _admit_start(robot, constraints, q0):
    """Path bands (``where="all"``) on a link angle or position that the start
    lies outside, widened to admit it (the plan cannot be back inside at
    t = 0; e.g. the tracked bicycle's base tilted past its band by a push).
    Only the bounds change, not the NLP structure. A band of later phases
    only (``phases`` without 0) is kept: the plan has until then to enter it
    (the UGV's FW1 past the step's edge once on the step)."""
    from planners.tasks import LinkAngle, LinkPosition

    out = []
    poses = None
    for c in constraints:
        if c.where == "all" and isinstance(c.expr, (LinkAngle, LinkPosition)) and np.size(c.lower) == 1 \
                and np.size(c.upper) == 1 and (c.phases is None or 0 in c.phases):
            if poses is None:
                poses = robot.link_poses(np.asarray(q0, float))
            if isinstance(c.expr, LinkAngle):
                val = float(poses[c.expr.link][1])
            else:
                p, th = poses[c.expr.link]
                R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
                val = float((np.asarray(p) + R @ np.asarray(c.expr.point, float))[c.expr.axis])
            lo, hi = float(c.lower), float(c.upper)
            if val < lo or val > hi:
                c = dataclasses.replace(c, lower=min(lo, val - 1e-3), upper=max(hi, val + 1e-3))
        out.append(c)
    return tuple(out)


def _learn_iterations() -> int:
    from .library import LEARN_ITERATIONS

    return LEARN_ITERATIONS


# ------------------------------------------------------------ goal -> task
@dataclass(frozen=True)
class GoalTask:
    """How one environment's goal becomes a planner task.

    Attributes:
        robot: catalog robot name.
        build: ``build(robot, start_mode, goal, horizon, nodes) -> (phases,
            constraints, clearances, bounds, final, objective)``; see the builders.
        distance: ``distance(goal, q0, robot) -> float`` the size of the move (m).
        horizon: ``horizon(distance) -> s``.
        nodes: node count of a full plan.
        node_spacing: target spacing of re-plan nodes (s).
        min_replan_horizon: shortest re-plan horizon (s).
        track_horizon: horizon of a tracking re-plan (:meth:`Expert.track`), s.
        track_nodes: its node count.
        track_min_horizon: near the reference's end the tracking horizon
            shrinks to end there (at rest), but not below this (s).
        guess: ``guess(robot, start_mode, horizon) -> key frames`` of the
            default initial guess (``planners.Task.guess``), or None.
        mpc_nodes: nodes of the receding-horizon expert's goal re-plans
            (:class:`training.mpc.ExpertController`), or None for 31 (enough
            for the small robots' short plans). The bicycles and the UGV use
            their plans' node count: the first re-plan then has the cold
            plan's NLP structure and starts from its solution and multipliers
            (at 31 nodes the UGV's first re-plans did not converge in 30
            iterations, and 0.29 s apart the re-plans' first controls drove
            the tracked bicycle 0.7 m behind its plan).
        mpc_min_horizon: the receding-horizon expert's shortest goal re-plan
            horizon, s (:attr:`training.mpc.MPCSettings.min_horizon`).
        mpc_hold_controller: what acts in its hold (:attr:`training.mpc.MPCSettings.hold_controller`).
        mpc_warm_mu_strategy: IPOPT's barrier strategy of its warm re-plans
            (:attr:`training.mpc.MPCSettings.warm_mu_strategy`).
        mpc_mumps_scaling: MUMPS scales the KKT matrix of its warm re-plans
            (:attr:`training.mpc.MPCSettings.warm_mumps_scaling`).
        mpc_warm_tol: IPOPT tolerance of its warm re-plans, None = the
            planner's (:attr:`training.mpc.MPCSettings.warm_tol`).
    """

    # every field from the robot's ExpertEntry (:func:`_goal_task`), which
    # alone declares the defaults
    robot: str
    build: Callable
    distance: Callable
    horizon: Callable
    nodes: int
    node_spacing: float
    min_replan_horizon: float
    track_horizon: float
    track_nodes: int
    track_min_horizon: float
    guess: Callable | None
    mpc_nodes: int | None
    mpc_min_horizon: float
    mpc_mumps_scaling: bool
    mpc_hold_controller: str
    mpc_warm_mu_strategy: str
    mpc_warm_tol: float | None


def _base_x(robot, q) -> float:
    return float(robot.link_poses(q)[robot.spec.base][0][0])


def _sqrt_horizon(T0: float, d0: float, lo: float) -> Callable[[float], float]:
    # time of a rest-to-rest move grows like sqrt(distance) at bounded effort
    return lambda d: max(lo, T0 * math.sqrt(max(d, 0.0) / d0))


def _single(mode, nodes):
    from planners import Phase

    return (Phase(mode, nodes),)


def _build_x_goal(robot, mode, goal, horizon, nodes, extra=(), clear=()):
    from planners import Constraint
    from planners.tasks import LinkPosition

    base = robot.spec.base
    cons = (Constraint("goal x", LinkPosition(base, 0), float(goal[0]), float(goal[0]), "end"),) + tuple(extra)
    return _single(mode, nodes), cons, tuple(clear), {}, {}, "effort"


def _build_wheel_ramp(robot, mode, goal, horizon, nodes):
    from planners import Constraint

    seg = robot.terrain.features["seg1"].segment
    p0 = tuple(float(x) for x in seg.start)
    t = tuple(float(x) for x in seg.tangent_vec)
    cons = (Constraint("goal arc", ProjectedOn("wheel", p0, t), float(goal[0]), float(goal[0]), "end"),)
    return _single(mode, nodes), cons, (), {}, {}, "effort"


def _build_double_pendulum(robot, mode, goal, horizon, nodes):
    from planners import Clearance, Constraint
    from planners.tasks import LinkAngle

    up = math.pi / 2
    extra = (Constraint("final rod1 upright", LinkAngle("rod1"), up, up, "end"),
             Constraint("final rod2 upright", LinkAngle("rod2"), up, up, "end"))
    clear = (Clearance("rod1", ("seg0",)), Clearance("rod2", ("seg0",)))
    return _build_x_goal(robot, mode, goal, horizon, nodes, extra, clear)


def _build_tracked_bicycle(robot, mode, goal, horizon, nodes):
    from planners import Clearance, Constraint
    from planners.tasks import LinkAngle, LinkPosition

    base = robot.spec.base
    cons = (Constraint("goal x", LinkPosition(base, 0), float(goal[0]), float(goal[0]), "end"),
            Constraint("goal y", LinkPosition(base, 1), float(goal[1]), float(goal[1]), "end"),
            Constraint("level at the end", LinkAngle(base), 0.0, 0.0, "end"),
            # the base kept near level throughout (the paper: exactly level; a
            # perturbed start is not exactly level, so a band)
            Constraint("base near level", LinkAngle(base), -0.05, 0.05, "all"))
    clear = (Clearance("base", ("seg0",)), Clearance("rear_leg", ("seg0",)), Clearance("front_leg", ("seg0",)))
    # the ellipses below their tips: from the default guess IPOPT can also
    # find a plan with both ellipses turned 90 deg (base 2.15 m up, standing
    # on the tips), which every later warm start then inherits; the plans of
    # the other branch stay within 1.07 rad (100 demos)
    bounds = {"rear_ellipse_joint": (-1.25, 1.25), "front_ellipse_joint": (-1.25, 1.25)}
    return _single(mode, nodes), cons, clear, bounds, {}, "effort"


def _build_wheeled_bicycle(robot, mode, goal, horizon, nodes):
    from planners import Clearance, Constraint, Phase
    from planners.tasks import LinkPosition

    schedule = ["rear@seg0,front@seg0", "rear@seg0,front@seg1", "rear@seg1,front@seg1"]
    m = str(robot.mode(mode))
    start = schedule.index(m) if m in schedule else 0
    w = (35, 16, 50)[start:]
    n = [max(4, int(round(nodes * wi / sum(w)))) for wi in w]
    phases = tuple(Phase(md, ni, None, 0.2) for md, ni in zip(schedule[start:], n))
    both = ("seg0", "seg1")
    clear = []
    for k, md in enumerate(schedule[start:]):
        if md.endswith("front@seg0"):
            clear.append(Clearance("front", ("seg1",), phases=(k,)))
        if md.startswith("rear@seg0"):
            clear.append(Clearance("rear", ("seg1",), phases=(k,)))
    clear += [Clearance("base", both), Clearance("rear_leg", both), Clearance("front_leg", both)]
    cons = (Constraint("goal x", LinkPosition(robot.spec.base, 0), float(goal[0]), float(goal[0]), "end"),)
    return phases, cons, tuple(clear), {}, {}, "effort"


#: FW1 onto the step; FW2's load onto FW1 with all three wheels down; FW2
#: swung over; FW2 down on the step too (the env's success), at rest
_UGV_SCHEDULE = ("BW1@seg0,FW2@seg0", "BW1@seg0,FW1@seg2,FW2@seg0", "BW1@seg0,FW1@seg2",
                 "BW1@seg0,FW1@seg2,FW2@seg2")


def _ugv_guess(robot, horizon: float, split: tuple[float, float, float]) -> tuple:
    """Key frames of the four-phase step climb: the Table I frames
    (:func:`planners.tasks.ugv_climb_pose`: the shank back down at the first
    switch and through the load transfer, swung clockwise over the top after)
    and from the last switch the shank level, FW2 on the upper level one
    shank length ahead of FW1."""
    from planners.tasks import ugv_climb_pose

    t1, t2, t3 = split
    down = ugv_climb_pose(robot, -150.0)
    level = ugv_climb_pose(robot, -360.0)
    return ((0.0, {}), (t1, down), (t2, down), (t3, level), (horizon, level))


@dataclass(frozen=True)
class NormalForceOf:
    """The normal force (N) of ``contact`` on its terrain segment: the
    contact force (the mode's multipliers, eq. 1) along the segment's normal,
    positive when the ground pushes."""

    contact: str

    def __call__(self, node):
        rows = [cr for cr in node.dyn.contact_rows if cr.contact == self.contact]
        if not rows:
            raise ValueError(f"NormalForceOf: {self.contact!r} is not in contact in mode {node.dyn.mode}")
        cr = rows[0]
        feat = node.dyn.terrain.features[cr.feature]
        if feat.kind != "segment":
            raise ValueError(f"NormalForceOf: {self.contact!r} touches {cr.feature!r}, not a segment")
        f = ca.vertcat(node.lam[cr.force_rows[0]], node.lam[cr.force_rows[1]])
        return ca.dot(f, ca.DM(feat.segment.normal_vec))


@dataclass(frozen=True)
class EffortAndSpeed:
    """Objective integrand ``sum_i (u_i / limit_i)^2 + speed_weight * sum_j
    v_j^2`` over the coordinates ``indices`` (the body's, not the wheels'
    spin or contact coordinates)."""

    limits: tuple[float, ...]
    indices: tuple[int, ...]
    speed_weight: float

    def __call__(self, node):
        u = node.u / ca.DM(self.limits)
        v = ca.vertcat(*[node.v[i] for i in self.indices])
        return ca.sumsqr(u) + self.speed_weight * ca.sumsqr(v)


#: the UGV plan's nodes per phase (of :data:`_UGV_SCHEDULE`), in proportion
_UGV_NODE_WEIGHTS = (30, 8, 27, 6)
#: the phases' shares of the horizon in the initial guess
_UGV_GUESS_SHARES = (0.37, 0.08, 0.5, 0.05)
#: s: the phases' shortest durations (the load transfer long enough for a
#: tracking controller to settle FW1 on the step before FW2 lifts)
_UGV_MIN_DURATIONS = (0.2, 0.3, 0.2, 0.2)
#: N: least normal force of every contact of the plan's mode, at every node
_UGV_MIN_NORMAL = 1.0
#: m: FW1 on the step stays this far past its edge, or more
_UGV_EDGE_MARGIN = 0.05
#: weight of the body speeds in the UGV's objective, per (m/s)^2 or (rad/s)^2
_UGV_SPEED_WEIGHT = 0.1


def _build_articulated_ugv(robot, mode, goal, horizon, nodes):
    """Table I's two phases (FW1 onto the step; FW2 swung over, BW1 below)
    with a load transfer between them (all three wheels down) and a last
    phase with FW2 on the upper level too (the env's success), ending with
    FW2's axle at or past the goal x, at rest (:data:`_UGV_SCHEDULE`).

    Beyond Table I (which is a feasibility problem), for a plan that the
    simulator and a tracking controller can follow:

    * every contact of a phase's mode pushes on the ground by at least
      ``_UGV_MIN_NORMAL`` at every node: the paper's contacts are bilateral,
      the simulator's lift off;
    * between FW1's touch-down on the step and FW2's lift-off the robot
      stands on all three wheels for at least 0.3 s: with Table I's direct
      switch, a FW1 that met the step a step late (a small error) had FW2
      lifted under it, and the robot fell;
    * FW1 stays at least ``_UGV_EDGE_MARGIN`` past the step's edge while on
      the step (a plan that put it on the edge, or rolled it back there,
      left it on the corner or rolling back off in the simulator);
    * the objective is the effort relative to the limits plus the body
      speeds (:class:`EffortAndSpeed`): the effort alone, over the 6 s
      horizon, was lowest for a 4 s swing of the thigh back over the base
      with the base pitched up 1 rad, which no controller followed.
    """
    from planners import Clearance, Constraint, Phase
    from planners.tasks import LinkPosition

    m = str(robot.mode(mode))
    start = _UGV_SCHEDULE.index(m) if m in _UGV_SCHEDULE else 0
    sched = _UGV_SCHEDULE[start:]
    w = _UGV_NODE_WEIGHTS[start:]
    n = [max(4, int(round(nodes * wi / sum(_UGV_NODE_WEIGHTS)))) for wi in w]
    phases = tuple(Phase(md, ni, None, lo, d * horizon) for md, ni, lo, d in
                   zip(sched, n, _UGV_MIN_DURATIONS[start:], _UGV_GUESS_SHARES[start:]))
    edge = "v2"  # the step's convex edge; its wedge covers the face and the top
    clear = [Clearance("BW1", ("seg0", edge)), Clearance("base", ("seg0", edge)),
             Clearance("thigh", (edge,)), Clearance("shank", (edge,))]
    for k, md in enumerate(sched):
        touching = robot.mode(md).as_dict()
        # a front wheel on the ground or the step clears the edge; in the air
        # the lower ground's line too
        clear += [Clearance(wh, (edge,) if wh in touching else ("seg0", edge), phases=(k,)) for wh in ("FW1", "FW2")]
    # with FW1 and FW2 on the upper level the shank is level, FW2 one shank
    # length ahead of FW1, and FW1 must be past the edge: goals nearer the edge
    # than that are out of reach, and the env's success is the contact
    # condition (the goal shapes its reward), so FW2 ends at the goal or past it
    cons = [Constraint("FW2 at or past the goal x", LinkPosition("FW2_wheel", 0), float(goal[0]), np.inf,
                       "end")]
    on_step = tuple(k for k, md in enumerate(sched) if "FW1@seg2" in md)
    x_edge = float(robot.parameters["step_x"]) + _UGV_EDGE_MARGIN
    cons.append(Constraint("FW1 on the step past its edge", LinkPosition("FW1_wheel", 0), x_edge, np.inf,
                           "all", on_step))
    for k, md in enumerate(sched):
        for c in robot.mode(md).as_dict():
            cons.append(Constraint(f"{c} pushes on the ground", NormalForceOf(c), _UGV_MIN_NORMAL, np.inf,
                                   "all", (k,)))
    body = tuple(robot.index(c) for c in ("x", "y", "theta", "hip", "knee"))
    objective = EffortAndSpeed(tuple(float(x) for x in robot.effort_limits), body, _UGV_SPEED_WEIGHT)
    return phases, tuple(cons), tuple(clear), {}, {}, objective


def _ugv_guess_of(robot, mode, horizon):
    m = str(robot.mode(mode))
    if m != _UGV_SCHEDULE[0]:
        return ()
    c = np.cumsum(_UGV_GUESS_SHARES) * horizon
    return _ugv_guess(robot, horizon, (float(c[0]), float(c[1]), float(c[2])))


def _x_distance(goal, q0, robot) -> float:
    return abs(float(goal[0]) - _base_x(robot, q0))


def _ramp_distance(goal, q0, robot) -> float:
    seg = robot.terrain.features["seg1"].segment
    c = robot.link_poses(q0)["wheel"][0]
    return abs(float(goal[0]) - float((c - np.asarray(seg.start)) @ np.asarray(seg.tangent_vec)))


def _horizon_rule(rule) -> Callable[[float], float]:
    """An :class:`~trackleg_gym.robots.registry.ExpertEntry` horizon: a
    constant (s) or ``(T0, d0, lowest)`` for :func:`_sqrt_horizon`."""
    if isinstance(rule, (int, float)):
        T = float(rule)
        return lambda d: T
    return _sqrt_horizon(*rule)


def _goal_task(entry: RobotEntry) -> GoalTask:
    x = entry.expert
    ref = functools.partial(resolve, module=__name__)
    numbers = {f.name: getattr(x, f.name) for f in dataclasses.fields(x)
               if f.name not in ("build", "distance", "horizon", "guess")}
    return GoalTask(entry.name, ref(x.build), ref(x.distance), _horizon_rule(x.horizon),
                    guess=None if x.guess is None else ref(x.guess), **numbers)


GOAL_TASKS: Mapping[str, GoalTask] = RegistryView(lambda e: env_id(e) if e.expert is not None else None,
                                                  _goal_task)
"""env id -> :class:`GoalTask`, one per robot record with an expert entry
(``trackleg_gym/robots/catalog.py`` holds the numbers; the builders and
distances named there are the functions above)."""


# ------------------------------------------------------------ the expert
@dataclass(frozen=True)
class ExpertSettings:
    """Planner settings of an expert.

    Attributes:
        nodes: nodes of a full plan (None = the env's default).
        transcription: "trapezoid" or "hermite-simpson".
        constraint_level: "all" (default, see the module doc) or "first".
        tol: IPOPT tolerance.
        max_iter: IPOPT iteration limit.
        horizon_scale: factor on the default horizon of a goal.
        warm_start: warm-start from the nearest solved neighbour (falling
            back to the default guess when that fails).
        track_max_iter: IPOPT iteration limit of a tracking re-plan
            (:meth:`Expert.track`).
        track_nodes: node count of a tracking re-plan (None = the env's
            ``GoalTask.track_nodes``).
        library: with ``warm_start``, a plan with no solved neighbour in this
            process starts from the nearest plan of the env's plan library
            (:mod:`training.library`: shipped, and learned where enabled).
    """

    nodes: int | None = None
    transcription: str = "trapezoid"
    constraint_level: str = "all"
    tol: float = 1e-8
    max_iter: int = 500
    horizon_scale: float = 1.0
    warm_start: bool = True
    track_max_iter: int = 30
    track_nodes: int | None = None
    library: bool = True

    def __post_init__(self):
        if self.track_nodes is not None and self.track_nodes < 3:
            raise ValueError(f"track_nodes={self.track_nodes}: need >= 3 (or None for the env's default)")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class Expert:
    """The planner as expert for one environment id.

    Args:
        env_id: a TrackLeg id with a goal-task mapping (:data:`GOAL_TASKS`).
        settings: planner settings.
        robot: the env's robot (so robot_kwargs match); None = the catalog default.

    Raises:
        ValueError: an env id without a mapping.
    """

    def __init__(self, env_id: str, settings: ExpertSettings = ExpertSettings(), robot=None):
        if env_id not in GOAL_TASKS:
            raise ValueError(f"no planner expert for {env_id!r}; available: {sorted(GOAL_TASKS)}")
        self.env_id = env_id
        self.spec = GOAL_TASKS[env_id]
        self.settings = settings
        if robot is None:
            from trackleg_gym import robots

            robot = robots.load(self.spec.robot)
        self.robot = robot
        self.nodes = settings.nodes or self.spec.nodes
        self._solved: list[tuple[np.ndarray, Any]] = []  # (goal, result) for warm starts
        self._keep: dict = {}  # pinned index sets per mode (one NLP structure per window kind)
        self._library = None

    # ------------------------------------------------------------------ tasks
    def horizon(self, goal, q0) -> float:
        d = self.spec.distance(np.asarray(goal, float), np.asarray(q0, float), self.robot)
        return float(self.spec.horizon(d) * self.settings.horizon_scale)

    def task(self, goal, q0, v0, mode=None, horizon: float | None = None, nodes: int | None = None,
             in_mode: float = 0.0, keep_structure: bool = True):
        """The planner task from (q0, v0) in ``mode`` to ``goal`` (env goal vector).

        ``keep_structure``: reuse the dependent-coordinate sets (which start
        coordinates and velocities the constraints determine) of this
        expert's earlier tasks where they are still well posed, so that
        successive re-plans keep one NLP structure; False: choose them from
        ``q0`` alone (a plan that does not depend on what came before, and
        whose structure is the shipped library's). Either way the sets used
        are kept for the re-plans that follow.

        ``in_mode``: how long (s) the robot has been in ``mode`` already. A
        phase's minimum duration counts from the phase's start, so the first
        phase of a re-plan made ``in_mode`` seconds into the mode keeps only
        what is left of it (at least 1 ms). A receding-horizon expert that
        re-imposed the whole 0.2 s at every step put the switch off at every
        step: the wheeled bicycle's rear wheel sat in the ramp's corner,
        touching the ramp, for 1.6 s.
        """
        from planners import Task

        robot = self.robot
        mode = robot.mode(mode)
        T = float(horizon if horizon is not None else self.horizon(goal, q0))
        n = int(nodes or self.nodes)
        phases, cons, clear, bounds, final, objective = self.spec.build(robot, mode, np.asarray(goal, float), T, n)
        if in_mode > 0 and phases and phases[0].duration is None:
            p0 = phases[0]
            phases = (dataclasses.replace(p0, min_duration=max(p0.min_duration - float(in_mode), 1e-3)),) + \
                tuple(phases[1:])
        cons = _admit_start(robot, cons, q0)
        # read the earlier sets only with keep_structure; always store the
        # ones used, so that re-plans after a plan keep the plan's structure
        keep = self._keep
        sets0 = dependent_sets(robot, mode, q0, keep.get(str(mode)) if keep_structure else None)
        keep[str(mode)] = sets0
        initial, iv, vals = pinned_start(robot, mode, q0, v0, sets0)
        from planners import Constraint

        cons = tuple(cons) + (Constraint("start velocity", SpeedsOf(iv), vals, vals, "start"),)
        # end in static equilibrium (zero independent accelerations): "at rest"
        # that lasts, and the final control holds it (an ellipse tilted at
        # rest would roll back). The independent set is taken in the final
        # phase's mode at the start pose (the pivot structure, not the values).
        fdyn = robot.dynamics(phases[-1].mode)
        qf = fdyn.init_contact_coordinates(np.asarray(q0, float))
        kq = ("equilibrium", str(robot.mode(phases[-1].mode)))
        dep = keep.get(kq) if keep_structure else None
        if dep is None or not _well_posed(fdyn.A(qf), dep):
            dep = frozenset(_dependent(fdyn.A(qf), _contact_columns(robot)))
            keep[kq] = dep
        ia = tuple(i for i in range(robot.nq) if i not in dep)
        cons = cons + (Constraint("end in equilibrium", AccelerationsOf(ia), 0.0, 0.0, "end"),)
        guess = self.spec.guess(robot, mode, T) if self.spec.guess is not None else ()
        return Task(name=f"{self.spec.robot}-goal", robot=robot, phases=phases, horizon=T, guess=guess,
                    initial=initial, start_at_rest=False, end_at_rest=True, bounds=bounds,
                    final=final, constraints=cons, clearances=clear, objective=objective,
                    params={"goal": [float(g) for g in np.atleast_1d(goal)]})

    def _solve(self, task, warm, max_iter: int | None = None, progress=None, tol: float | None = None, **kw):
        """``planners.solve`` with this expert's settings (``tol``: IPOPT's
        tolerance instead of ``settings.tol``)."""
        from planners import solve

        s = self.settings
        if progress is not None:
            kw["progress"] = progress
        return solve(task, transcription=s.transcription, warm_start=warm, constraint_level=s.constraint_level,
                     tol=s.tol if tol is None else tol, max_iter=max_iter or s.max_iter, **kw)

    def _nearest(self, goal, modes) -> Any:
        best, bd = None, np.inf
        for g, r in self._solved:
            if tuple(r.modes) != tuple(modes):
                continue
            d = float(np.sum((g - goal) ** 2))
            if d < bd:
                best, bd = r, d
        return best

    def plan(self, goal, q0, v0, mode=None, horizon: float | None = None, progress=None):
        """Plan from (q0, v0) to ``goal``: warm-started from the nearest plan
        of the env's shipped library (:mod:`training.library`) where there is
        one, else (or if that fails) from the nearest plan this expert solved,
        then from the default guess. With a library, the plan depends only on
        the goal, the start and the library, not on this expert's history. A plan in an
        implausible posture (:mod:`training.posture`) counts as failed.
        ``progress``: called with each IPOPT iteration's
        ``{"iteration", "objective", "infeasibility"}`` (see :func:`planners.solve`).

        Returns:
            (result, attempts): the last result and a list of
            ``{warm_start, status, iterations, solve_time, success}``.
        """
        goal = np.asarray(goal, float)
        task = self.task(goal, q0, v0, mode, horizon, keep_structure=False)
        attempts = []
        tries = []
        if self.settings.warm_start:
            # the library first: a plan that depends only on (goal, start) and
            # the library, not on what this expert planned before (the tracked
            # bicycle's plans have two branches of similar cost, and a chain of
            # neighbour warm starts stays on the branch its first plan took)
            lib = self.library() if self.settings.library else None
            near = lib.nearest(goal, q0, task.modes(), task) if lib is not None else None
            if near is not None:
                tries.append(("library", near))
            warm = self._nearest(goal, task.modes())
            if warm is not None:
                tries.append(("neighbour", warm))
        tries.append(("default", None))
        res = None
        for name, w in tries:
            res = self._guarded(task, self._solve(task, w, progress=progress))
            attempts.append({"warm_start": name, "status": res.status, "iterations": res.iterations,
                             "solve_time": res.solve_time, "setup_time": res.setup_time, "success": res.success})
            if res.success:
                self._solved.append((goal, res))
                self._solved = self._solved[-50:]
                if self.settings.library and sum(max(a["iterations"], 0) for a in attempts) > _learn_iterations():
                    lib = self.library()
                    if lib is not None and lib.cache is not None:
                        lib.add(goal, q0, res)
                break
        return res, attempts

    def library(self):
        """The env's :class:`~training.library.PlanLibrary` (loaded on first use)."""
        if self._library is None:
            from .library import PlanLibrary

            self._library = PlanLibrary(self.env_id, self.robot)
        return self._library

    def _guarded(self, task, res):
        """``res``, or a failed copy of it whose status names the implausible
        posture (:func:`training.posture.implausible_posture`): such a plan is
        never stored nor used as a warm start."""
        if not res.success:
            return res
        from .posture import implausible_posture

        why = implausible_posture(self.robot, res, dict(task.bounds))
        if not why:
            return res
        return dataclasses.replace(res, success=False, status="implausible posture: " + "; ".join(why))

    def replan(self, q, v, mode, t: float, goal, reference=None):
        """Re-plan from a visited state at episode time ``t`` (DAgger relabelling).

        The horizon is what remains of the reference (``reference`` a planner
        Result starting at t = 0), at least ``min_replan_horizon``; the node
        count keeps the spacing near ``node_spacing`` (rounded up to a
        multiple of 10 plus 1, so few NLP structures are compiled). Warm start:
        the reference's remaining part.

        Returns:
            A planner Result (check ``success``).
        """
        spec = self.spec
        T_ref = float(reference.t[-1]) if reference is not None else 0.0
        H = max(T_ref - t, spec.min_replan_horizon)
        n = int(10 * math.ceil(H / spec.node_spacing / 10) + 1)
        n = max(11, min(n, self.nodes))
        task = self.task(goal, q, v, mode, horizon=H, nodes=n)
        warm = None
        if reference is not None and t < T_ref - 1e-6:
            try:
                tail = result_tail(reference, t)
                if tuple(tail.modes) == tuple(task.modes()):
                    warm = tail
            except ValueError:
                warm = None
        res = self._solve(task, warm)
        if not res.success and warm is not None:
            res = self._solve(task, None)
        return res

    def reference_clock(self, reference, mode, t: float) -> float | None:
        """The reference time a state in ``mode`` at episode time ``t`` is
        tracked against: ``t`` clamped into the reference's phase of that
        mode (a robot that switched early or late follows the reference from
        its own phase), or None where the reference has no such phase."""
        m = str(self.robot.mode(mode))
        modes = [str(self.robot.mode(md)) for md in reference.modes]
        ks = [k for k, md in enumerate(modes) if md == m]
        if not ks:
            return None
        # the phase of that mode nearest t
        k = min(ks, key=lambda k: max(reference.phase_times[k][0] - t, t - reference.phase_times[k][1], 0.0))
        a, b = (float(x) for x in reference.phase_times[k])
        last = k == len(modes) - 1
        return float(max(t, a)) if last else float(min(max(t, a), b - 1e-6))

    def window(self, q, v, mode, t_ref: float, reference, horizon: float | None = None,
               nodes: int | None = None, multiphase: bool = True, keep: dict | None = None,
               speed_weight: float = 0.0):
        """The tracking task of a window of ``reference`` from ``t_ref`` and
        its primal warm start (see :meth:`track`).

        A window that spans mode switches of the reference has one phase per
        mode (free durations, the reference's as the guess, switches at rest
        as in the plans); its last phase lasts at least ``_MIN_LAST`` s (the
        window is lengthened to that). ``keep``: a dict per mode of the
        pinned index sets (:func:`dependent_sets`), read and updated (one
        NLP structure for successive windows). ``speed_weight``: the
        objective is the effort plus this weight times the squared rates of
        every coordinate (:class:`EffortAndSpeed`; 0: the effort alone).

        Returns:
            (task, warm-start Result of the window).

        Raises:
            ValueError: the state's mode is not the reference's at ``t_ref``,
                or the window spans a switch and ``multiphase`` is False.
        """
        from planners import Constraint, Phase, Task

        spec = self.spec
        robot = self.robot
        mode = robot.mode(mode)
        t_ref = float(t_ref)
        t_end = float(reference.t[-1])
        if horizon is None:
            # receding, then shrinking to end at the reference's end (at rest):
            # a receding horizon alone keeps putting the stop off
            horizon = min(spec.track_horizon, max(t_end - t_ref, spec.track_min_horizon))
        H = float(horizon)
        n = int(nodes or self.settings.track_nodes or spec.track_nodes)
        k0 = reference.phase_at(min(t_ref, t_end))
        if str(robot.mode(reference.modes[k0])) != str(mode):
            raise ValueError(f"track: the reference at {t_ref} s is in mode {reference.modes[k0]}, "
                             f"the state in {mode}")
        k1 = reference.phase_at(min(t_ref + H, t_end))
        if k1 != k0 and not multiphase:
            raise ValueError(f"track: the reference on [{t_ref}, {t_ref + H}] s is not all in mode {mode}")
        if k1 != k0:
            a1 = float(reference.phase_times[k1][0])
            if t_ref + H - a1 < _MIN_LAST:
                H = a1 + _MIN_LAST - t_ref
        ks = list(range(k0, k1 + 1))
        m = len(ks)
        if m == 1:
            warm = result_window(reference, t_ref, H, n)
            phases = (Phase(mode, n),)
        else:
            nk = max(8, (n + m - 1) // m + 1)
            warm = _window_phases(reference, t_ref, H, ks, nk)
            phases = tuple(Phase(md, nk, None, _MIN_PHASE, float(b - a))
                           for md, (a, b) in zip(warm.modes, warm.phase_times))
        qe, ve = warm.q[-1], warm.v[-1]
        mode_e = robot.mode(warm.modes[-1])
        _, _, clear, bounds, _, _ = spec.build(robot, mode, np.zeros(len(self._goal_names())), H, n)
        clear = _clearances_of(clear, m)
        keep = {} if keep is None else keep
        sets0 = dependent_sets(robot, mode, q, keep.get(str(mode)))
        keep[str(mode)] = sets0
        initial, iv, vals = pinned_start(robot, mode, q, v, sets0)
        setse = dependent_sets(robot, mode_e, qe, keep.get(("end", str(mode_e))))
        keep[("end", str(mode_e))] = setse
        fq, fv, fvals = pinned_start(robot, mode_e, qe, ve, setse)
        # at the end only the coordinates whose velocities are independent: the
        # others follow from the path (a rolling contact's velocity form
        # integrates to a function of the angle), pinning them too would be
        # redundant or, discretized, infeasible
        final = {c: x for c, x in fq.items() if robot.index(c) in fv}
        cons = (Constraint("start velocity", SpeedsOf(iv), vals, vals, "start"),
                Constraint("end on the reference (velocity)", SpeedsOf(fv), fvals, fvals, "end"))
        task = Task(name=f"{spec.robot}-track", robot=robot, phases=phases, horizon=H,
                    initial=initial, final=final, start_at_rest=False, end_at_rest=False, bounds=bounds,
                    constraints=cons, clearances=clear,
                    objective=EffortAndSpeed(tuple(float(x) for x in robot.effort_limits), tuple(range(robot.nq)),
                                             float(speed_weight)) if speed_weight > 0 else "effort",
                    params={"t": t_ref, "t_end": t_end})
        return task, warm

    def track(self, q, v, mode, t: float, reference, horizon: float | None = None,
              nodes: int | None = None, previous=None, multiphase: bool = False):
        """A short-horizon tracking re-plan (DAgger relabelling, the default).

        From the visited state (q, v) at episode time ``t``, the minimum-effort
        plan over ``horizon`` s (default: the goal task's ``track_horizon``,
        shrinking near the reference's end so as to end there, but at least
        ``track_min_horizon``) that ends on
        the reference's state at ``t + horizon`` (its independent velocities
        and their coordinates; past the reference's end, its final state at rest),
        with the goal task's clearances. A receding-horizon tracker: unlike
        a re-plan to the goal over the shrinking rest of the horizon it stays
        feasible near the reference's end. Warm start: the reference on
        ``[t, t + horizon]``.

        ``previous``: the tracking re-plan of an earlier step of the same
        rollout. When its NLP has this one's structure (same mode, nodes and
        horizon), the solver starts from its solution and multipliers
        (IPOPT's warm start; the planner's default-guess construction is
        skipped), otherwise from the reference window.

        ``multiphase``: a window that spans mode switches of the reference
        becomes a multiphase task (:meth:`window`) instead of an error.

        Returns:
            A planner Result (check ``success``).

        Raises:
            ValueError: the window spans a mode switch of the reference (and
                ``multiphase`` is False), or the state is in another mode
                (use :meth:`replan` there).
        """
        task, warm = self.window(q, v, mode, t, reference, horizon, nodes, multiphase=multiphase,
                                 keep=self._keep)
        # one attempt, warm-started: a state the reference cannot be regained
        # from within the horizon is infeasible, and proving that from the
        # default guess too costs more than the label is worth
        if previous is not None and getattr(previous, "success", False):
            key = getattr(previous, "_raw", {}).get("key")
            if key is not None and key[0] == task.structure_key():
                warm = previous
        return self._solve(task, warm, max_iter=self.settings.track_max_iter)

    def _goal_names(self):
        # the builders need a goal vector only for their goal constraints,
        # which a tracking task drops: zeros of the right size
        from trackleg_gym.envs import TASKS

        name = self.env_id.split("/")[-1].rsplit("-v", 1)[0]
        return TASKS[name].goal_names


def expert_for(env_id: str, settings: ExpertSettings = ExpertSettings(), robot=None) -> Expert:
    """An :class:`Expert` for ``env_id``."""
    return Expert(env_id, settings, robot)
