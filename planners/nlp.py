"""Solve a task: build (or fetch) the NLP, guess, call IPOPT, package the result.

The NLP of a task *structure* (robot, terrain, modes, node counts, which
constraints, objective; not the goal values, which are bounds) is built once
and cached in-process with its IPOPT instance, so re-solving with another
goal reuses it (``Result.cache_hit``, ``setup_time`` ~ 0). IPOPT uses
CasADi's exact Hessian of the SX graph.

``solve(..., solver=...)``: IPOPT with MUMPS (``"ipopt"``, the default and
the reference) or CasADi's ``sqpmethod`` (exact Hessian, regularized to be
convex, warm-started from the same primal and dual point) with a sparse QP
solver: ``"sqp-osqp"`` (ADMM, polished) or ``"sqp-qrqp"`` (active set).
``benchmarks/bench_expert.py`` compares them on the expert's re-plans.
Structure-exploiting solvers (``fatrop``, ``hpipm``) need the NLP in stage
order with explicit dynamics per stage; the transcription's implicit
collocation rows and per-phase free durations are not in that form.
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from trackleg_gym.errors import interruptible as _interruptible

from .diagnostics import violations
from .result import Result
from .tasks import Task
from .transcription import CONSTRAINT_LEVELS, TRANSCRIPTIONS, Transcription, resolve_elimination

__all__ = ["SOLVERS", "SUCCESS_TOL", "cache_info", "clear_cache", "initial_guess", "solve"]

DEFAULT_REGULARIZATION = 1e-6
# proximal weight of feasibility tasks (objective "zero"): their Hessian is ~0
# on the null space of the Jacobian, so IPOPT's inertia test fails at every
# iteration and each step costs two factorizations; w ||x - x0||^2 (scaled x)
# makes the step unique and the first factorization good. The solution is the
# feasible point nearest the initial point, whatever w (measured: double
# pendulum 5 iterations either way, 12 -> 6 factorizations, solve time -45 %)
DEFAULT_PROXIMAL = 0.1
SUCCESS_TOL = 1e-6  # a solution must satisfy every constraint and bound to this (unscaled)
_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
SOLVERS = ("ipopt", "sqp-osqp", "sqp-qrqp")
"""NLP solvers of :func:`solve` (``solver=``); ``"ipopt"`` is the reference."""
_MAX_CACHE = 32


@dataclass
class _Entry:
    tr: Transcription
    build_time: float
    g_fun: ca.Function
    solvers: dict = field(default_factory=dict)  # options key -> (nlpsol, creation time)
    progress_cb: Any = None                      # the IPOPT iteration callback (made on first use)


class _IterationCallback(ca.Callback):
    """IPOPT's iteration callback: hands ``{"iteration", "objective",
    "infeasibility"}`` (the largest constraint violation of the iterate,
    unscaled rows) to ``self.sink`` (set per solve)."""

    def __init__(self, nx: int, ng: int, npar: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.npar = nx, ng, npar
        self.sink = None
        self.lbg = self.ubg = None
        self.iteration = 0
        self.construct("planner_iteration", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        if n == "lam_p":
            return ca.Sparsity.dense(self.npar)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        if self.sink is not None:
            g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
            inf = 0.0
            if self.lbg is not None and g.size:
                inf = float(max(np.max(self.lbg - g), np.max(g - self.ubg), 0.0))
            self.sink({"iteration": self.iteration, "objective": float(arg[ca.nlpsol_out().index("f")]),
                       "infeasibility": inf})
        self.iteration += 1
        return [0]


_CACHE: OrderedDict[tuple, _Entry] = OrderedDict()


def clear_cache() -> None:
    """Forget every cached NLP."""
    _CACHE.clear()


def cache_info() -> dict[str, int]:
    return {"entries": len(_CACHE), "solvers": sum(len(e.solvers) for e in _CACHE.values())}


def _entry(task: Task, method: str, level: str, eliminate: bool | str | None = None) -> tuple[_Entry, bool]:
    eliminate = resolve_elimination(task, eliminate)
    key = (task.structure_key(), method, level, eliminate)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key], True
    t0 = time.perf_counter()
    tr = Transcription(task, method, level, eliminate=eliminate)
    g_fun = ca.Function("g", [tr.x, tr.p], [tr.g, tr.f_task])
    e = _Entry(tr, time.perf_counter() - t0, g_fun)
    _CACHE[key] = e
    while len(_CACHE) > _MAX_CACHE:
        _CACHE.popitem(last=False)
    return e, False


# MUMPS with its own pivot order and scaling, adaptive mu: the alternatives
# tried on the wheeled bicycle (pivot orders, scaling, mu strategies, ...)
# gained nothing beyond noise; what helped is a smaller NLP
# (planners.reduction). The figures and how to measure them again:
# docs/architecture-notes.md.
def _ipopt_options(tol: float, max_iter: int, verbose: bool, warm: bool, jit: bool,
                   extra: dict | None) -> dict:
    o: dict[str, Any] = {
        "ipopt.tol": tol,
        "ipopt.constr_viol_tol": tol,
        "ipopt.max_iter": int(max_iter),
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": bool(verbose),
        "ipopt.linear_solver": "mumps",
        "ipopt.mu_strategy": "adaptive",
    }
    if warm:
        o.update({
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_slack_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-6,
        })
    o.update(_jit_options(jit))
    for k, v in (extra or {}).items():
        o[k if "." in k or k in ("jit", "compiler", "jit_options", "print_time") else f"ipopt.{k}"] = v
    return o


def _jit_options(jit: bool) -> dict:
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}} if jit else {}


def _sqp_options(solver: str, tol: float, max_iter: int, verbose: bool, jit: bool) -> dict:
    """``sqpmethod`` options: exact Hessian made convex by regularization,
    IPOPT's tolerance on the primal and dual residuals, the QP solver
    warm-started (OSQP) or exact (qrqp)."""
    qp = solver.split("-", 1)[1]
    if qp == "osqp":
        qo: dict[str, Any] = {"osqp": {"verbose": False, "eps_abs": min(tol, 1e-9), "eps_rel": min(tol, 1e-9),
                                       "polish": True, "max_iter": 4000},
                              "warm_start_primal": True, "warm_start_dual": True}
    else:
        qo = {"print_iter": False, "print_header": False, "print_info": False}
    qo["error_on_fail"] = False
    o = {"qpsol": qp, "qpsol_options": qo, "max_iter": int(max_iter), "tol_pr": tol, "tol_du": tol,
         "hessian_approximation": "exact", "convexify_strategy": "regularize", "convexify_margin": 1e-7,
         "print_header": bool(verbose), "print_iteration": bool(verbose), "print_status": bool(verbose),
         "print_time": bool(verbose), "error_on_fail": False}
    o.update(_jit_options(jit))
    return o


@functools.cache
def blas_threads() -> int | None:
    """Run the BLAS under IPOPT's MUMPS (CasADi's bundled OpenBLAS) on one
    thread, once per process (cached), unless ``OPENBLAS_NUM_THREADS`` or
    ``OMP_NUM_THREADS`` says otherwise; returns the thread count set (None:
    left to the environment, or no such library in this CasADi build).

    The KKT systems here are small (fronts of tens of rows): a second BLAS
    thread does not speed a factorization up, but it waits for a core. With
    the other core busy (a second worker, a test run) one recorded
    TrackedBicycle re-plan window took 64-197 ms (median 98) over 20 solves
    with OpenBLAS's default threads, 64-103 ms (median 66) on one thread
    (2026-12-24, this 2-core machine)."""
    if os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS"):
        return None
    lib = Path(ca.__file__).parent / "libcasadi-tp-openblas.so.0"
    if not lib.exists():  # another CasADi build: its BLAS keeps its own settings
        return None
    fn = getattr(ctypes.CDLL(str(lib)), "openblas_set_num_threads", None)
    if fn is None:
        return None
    fn.argtypes, fn.restype = [ctypes.c_int], None
    fn(1)
    return 1


def _solver(e: _Entry, opts: dict, plugin: str = "ipopt") -> tuple[Any, float, bool]:
    key = repr((plugin, sorted(opts.items())))
    if key in e.solvers:
        return e.solvers[key][0], 0.0, True
    blas_threads()
    t0 = time.perf_counter()
    # common subexpressions merged once: the derivative graphs IPOPT evaluates
    # shrink ~3x (measured: 26 -> 9 ms of function time per iteration, wheeled bicycle)
    # long C++ calls: a Ctrl-C inside them is swallowed by CasADi unless
    # turned back into KeyboardInterrupt (a demo run would go on to the end)
    with _interruptible():
        nlp = {"x": e.tr.x, "p": e.tr.p, "f": ca.cse(e.tr.f), "g": ca.cse(e.tr.g)}
        s = ca.nlpsol("planner", plugin, nlp, opts)
    dt = time.perf_counter() - t0
    e.solvers[key] = (s, dt)
    return s, dt, False


# ------------------------------------------------------------------ the guess
def _keyframe_table(task: Task) -> tuple[np.ndarray, list[tuple[float, dict]]]:
    r = task.robot
    qref, _ = r.default_state()
    for c, val in task.initial.items():
        qref[r.index(c)] = val
    frames = [(float(t), dict(d)) for t, d in task.guess] or [(0.0, {})]
    frames.sort(key=lambda f: f[0])
    frames = [(0.0, {})] + frames if frames[0][0] > 0 else frames
    frames[0] = (0.0, {**frames[0][1], **task.initial})
    T = task.horizon
    if frames[-1][0] < T:
        frames.append((T, {}))
    frames[-1] = (frames[-1][0], {**frames[-1][1], **task.final})
    return qref, frames


def _interp_frames(task: Task, qref: np.ndarray, frames, times: np.ndarray, knots=()) -> np.ndarray:
    """Key-framed coordinates at ``times``: through the key frames and the
    extra ``knots`` (phase switches at rest) with a smoothstep between
    successive knots, so the guess is at rest at each of them."""
    r = task.robot
    out = np.repeat(qref[None], len(times), 0)
    for c in r.coordinates:
        pts = [(t, d[c]) for t, d in frames if c in d]
        if not pts:
            continue
        if pts[0][0] > 0:
            pts = [(0.0, qref[r.index(c)])] + pts
        tt, vv = map(np.asarray, zip(*pts))
        kt = np.unique(np.concatenate([tt, np.asarray(knots, float)]))
        kv = np.interp(kt, tt, vv)
        i = np.clip(np.searchsorted(kt, times, side="right") - 1, 0, max(len(kt) - 2, 0))
        if len(kt) < 2:
            out[:, r.index(c)] = kv[0]
            continue
        tau = np.clip((times - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
        S = tau * tau * (3.0 - 2.0 * tau)
        out[:, r.index(c)] = kv[i] + (kv[i + 1] - kv[i]) * S
    return out


def initial_guess(task: Task, tr: Transcription) -> np.ndarray:
    """The default initial guess: key frames interpolated in time, each node
    projected onto its phase's position constraints (``dyn.project``),
    velocities and accelerations by finite differences (velocities projected
    onto ``A v = 0``), and inputs and multipliers from the equations of
    motion by least squares. At a switch at rest, the last node of a phase
    also puts each wheel that makes a new contact on its new feature, so the
    next phase starts on its own constraints (measured, wheeled bicycle: the
    guess's continuity and clearance violations of 2-8 cm at the switches
    vanish; 21 -> 15 IPOPT iterations)."""
    r = task.robot
    x = np.zeros(tr.nx)
    qref, frames = _keyframe_table(task)
    spec_coords = {c for _, d in frames[1:] for c in d} | {c for c, (lo, hi) in task.bounds.items() if lo == hi}
    # phase durations of the guess
    free_time = task.horizon - sum(p.duration for p in task.phases if p.duration is not None)
    free = [p for p in task.phases if p.duration is None]
    given = sum(p.guess_duration for p in free if p.guess_duration is not None)
    rest_nodes = sum(p.nodes for p in free if p.guess_duration is None)
    durs = []
    for p in task.phases:
        if p.duration is not None:
            durs.append(p.duration)
        elif p.guess_duration is not None:
            durs.append(p.guess_duration * (free_time / given if rest_nodes == 0 and given > 0 else 1.0))
        else:
            durs.append(max(p.min_duration, (free_time - given) * p.nodes / rest_nodes))
    if free:  # rescale the free ones to fill the horizon
        fsum = sum(d for d, p in zip(durs, task.phases) if p.duration is None)
        durs = [d if p.duration is not None else d * free_time / fsum for d, p in zip(durs, task.phases)]
    knots = list(np.cumsum(durs)[:-1]) if task.switch == "rest" else []
    t0 = 0.0
    prev_q = None
    for pv, _ph, D in zip(tr.phases, task.phases, durs):
        dyn = pv.dyn
        N = pv.N
        times = t0 + np.linspace(0.0, D, N)
        Q = _interp_frames(task, qref, frames, times, knots)
        weights = _guess_weights(task, spec_coords)
        if prev_q is None:
            q_start = dyn.init_contact_coordinates(Q[0])
        else:
            q_start = dyn.init_contact_coordinates(prev_q)
        first_fixed = pv.k == 0 and tr.fully_fixed_start
        if pv.k == 0:
            for c, val in task.initial.items():
                q_start[r.index(c)] = val
        touch = _touch_function(task, pv.k) if task.switch == "rest" else None
        Q = _kinematic_path(dyn, Q, q_start, weights, first_fixed, spec_coords, touch)
        prev_q = Q[-1].copy()
        V = np.gradient(Q, times, axis=0) if N > 1 and D > 0 else np.zeros_like(Q)
        for j in range(N):
            if dyn.nc:
                A = dyn.A(Q[j])
                V[j] = V[j] - np.linalg.lstsq(A, A @ V[j], rcond=None)[0]
        if (pv.k == 0 and task.start_at_rest) or (pv.k > 0 and task.switch == "rest"):
            V[0] = 0.0
        if (pv.k == len(tr.phases) - 1 and task.end_at_rest) or (pv.k < len(tr.phases) - 1 and task.switch == "rest"):
            V[-1] = 0.0
        Acc = np.gradient(V, times, axis=0) if N > 1 and D > 0 else np.zeros_like(V)
        U = np.zeros((N, r.nu))
        L = np.zeros((N, dyn.nc))
        for j in range(N):
            M, h, B, A, _ = dyn.matrices(Q[j], V[j])
            rhs = M @ Acc[j] + h
            K = np.hstack([B, A.T]) if dyn.nc else B
            sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
            U[j] = np.clip(sol[:r.nu], -r.effort_limits, r.effort_limits)
            L[j] = sol[r.nu:]
        for nm, arr in (("q", Q), ("v", V), ("a", Acc), ("u", U), ("lam", L)):
            tr.set_full(x, nm, pv.k, arr.T)
            if tr.hs:
                tr.set_full(x, nm, pv.k, 0.5 * (arr[:-1] + arr[1:]).T, mid=True)
        if pv.free:
            tr.set(x, "duration", pv.k, D)
        for (k, _ci, _feat, lo, hi, b, fpt, P) in tr.cone_specs:
            if k != pv.k:
                continue
            ang = []
            for j in range(N):
                c = np.asarray(fpt(Q[j])).ravel()
                a = math.atan2(c[1] - P[1], c[0] - P[0])
                while a < lo - math.pi:
                    a += 2 * math.pi
                while a > hi + math.pi:
                    a -= 2 * math.pi
                ang.append(min(max(a, lo), hi))
            x[b.start:b.start + b.size] = ang
        t0 += D
    return x


def _guess_weights(task: Task, spec_coords) -> np.ndarray:
    """Weights of the guess's least-squares fit to the key frames: key-framed
    coordinates 1, coordinates with fixed bounds 1e3, other body coordinates
    1e-2, wheel axles and contact coordinates 1e-4 (the wheels roll)."""
    r = task.robot
    w = np.full(r.nq, 1e-2)
    wheel_links = {wh.link for wh in r.wheels}
    axles = {j.name for j in r.spec.joints if j.child in wheel_links}
    for i, c in enumerate(r.coordinates):
        if c.startswith("phi_") or c.startswith("arc_") or c in axles:
            w[i] = 1e-4
        elif c in spec_coords:
            w[i] = 1.0
    for c, (lo, hi) in task.bounds.items():
        if lo == hi:
            w[r.index(c)] = 1e3
    return w


def _touch_function(task: Task, k: int):
    """gap(q), jacobian of the bodies that touch a new feature at the switch
    from phase k to k + 1 (wheels: line or vertex distance minus the radius),
    or None: the guess ends phase k where the next mode's contacts hold."""
    if k + 1 >= len(task.phases):
        return None
    r = task.robot
    prev = r.mode(task.phases[k].mode, task.terrain).as_dict()
    nxt = r.mode(task.phases[k + 1].mode, task.terrain).as_dict()
    qs, _ = r.symbols
    gaps = []
    for w in r.wheels:
        f = nxt.get(w.name)
        if f is None or prev.get(w.name) == f:
            continue
        c, _ = r.link_pose_expr(w.link)
        feat = task.terrain.features[f]
        if feat.kind == "segment":
            seg = feat.segment
            nv = seg.normal_vec
            gaps.append(nv[0] * (c[0] - seg.start[0]) + nv[1] * (c[1] - seg.start[1]) - w.radius)
        else:
            gaps.append(ca.norm_2(c - ca.DM(feat.point)) - w.radius)
    if not gaps:
        return None
    g = ca.vertcat(*gaps)
    return ca.Function("touch", [qs], [g, ca.jacobian(g, qs)])


def _kinematic_path(dyn, targets: np.ndarray, q_start: np.ndarray, weights: np.ndarray, first_fixed: bool,
                    spec_coords, touch=None) -> np.ndarray:
    """A path through the key frames that satisfies the mode's constraints.

    Node by node, the weighted least-squares fit to the key-framed
    coordinates (the others stay where they were) subject to the closed-form
    position constraints ``phi(q) = 0`` and, for the rows that exist only in
    velocity form (arc lengths, ellipse rolling, frozen free wheels), their
    midpoint discretization ``A((q + q_prev)/2) (q - q_prev) = 0``: so the
    guess rolls instead of sliding. Gauss-Newton on the small KKT system.
    """
    r = dyn.robot
    N, nq = targets.shape
    pos = set(dyn.position_rows)
    vel_rows = [i for i in range(dyn.nc) if i not in pos]
    spec = np.array([c in spec_coords for c in r.coordinates])
    W2 = np.diag(weights**2)
    f_phi = dyn.functions["phi"]
    Q = np.empty_like(targets)
    q_prev = None
    for j in range(N):
        if j == 0:
            q = q_start.copy()
            tgt = q_start.copy()
            if first_fixed:
                Q[0] = q
                q_prev = q
                continue
        else:
            tgt = np.where(spec, targets[j], q_prev)
            q = q_prev + np.where(spec, targets[j] - targets[j - 1], 0.0)
        for _ in range(12):
            ph, J = f_phi(q)
            ph = np.asarray(ph).ravel()
            J = np.asarray(J).reshape(ph.size, nq)
            if j > 0 and vel_rows:
                Av = dyn.A(0.5 * (q + q_prev))[vel_rows]
                C = np.concatenate([ph, Av @ (q - q_prev)])
                Jc = np.vstack([J, Av])
            else:
                C, Jc = ph, J
            if touch is not None and j == N - 1 and j > 0:
                tg, tJ = touch(q)
                C = np.concatenate([C, np.asarray(tg).ravel()])
                Jc = np.vstack([Jc, np.asarray(tJ).reshape(-1, nq)])
            if C.size == 0:
                break
            m = C.size
            K = np.zeros((nq + m, nq + m))
            K[:nq, :nq] = W2 + 1e-12 * np.eye(nq)
            K[:nq, nq:] = Jc.T
            K[nq:, :nq] = Jc
            rhs = np.concatenate([-W2 @ (q - tgt), -C])
            dq = np.linalg.lstsq(K, rhs, rcond=None)[0][:nq]
            q = q + dq
            if np.max(np.abs(C)) < 1e-11 and np.max(np.abs(dq)) < 1e-10:
                break
        Q[j] = q
        q_prev = q
    return Q


def _from_result(task: Task, tr: Transcription, res: Result) -> np.ndarray:
    """Primal guess by interpolating an earlier result of the same mode sequence."""
    if tuple(res.modes) != tuple(p.mode for p in task.phases):
        raise ValueError(f"warm start: result modes {list(res.modes)} differ from the task's "
                         f"{[p.mode for p in task.phases]}")
    x = initial_guess(task, tr)
    for pv in tr.phases:
        t0, t1 = res.phase_times[pv.k]
        times = np.linspace(t0, t1, pv.N)
        eps = 1e-12 * max(1.0, t1)
        times[-1] = t1 - eps if pv.k < len(tr.phases) - 1 else t1
        s = res.interpolate(times)
        lam = res.lam_phases[pv.k]
        tl = np.linspace(0, 1, lam.shape[0])
        L = (np.array([np.interp(np.linspace(0, 1, pv.N), tl, lam[:, i]) for i in range(lam.shape[1])])
             if lam.size else np.zeros((0, pv.N)))
        for nm, arr in (("q", s.q.T), ("v", s.v.T), ("a", s.a.T), ("u", s.u.T), ("lam", L)):
            tr.set_full(x, nm, pv.k, arr)
            if tr.hs:
                tr.set_full(x, nm, pv.k, 0.5 * (arr[:, :-1] + arr[:, 1:]), mid=True)
        if pv.free:
            tr.set(x, "duration", pv.k, t1 - t0)
    return x


# ---------------------------------------------------------------------- solve
def solve(task: Task, nodes: int | None = None, transcription: str = "trapezoid",
          warm_start: Result | None = None, *, constraint_level: str = "all", tol: float = 1e-8,
          max_iter: int = 3000, verbose: bool = False, jit: bool = False,
          ipopt_options: dict | None = None, top_violations: int = 10,
          regularization: float | None = None, rate_regularization: float | None = None,
          proximal: float | None = None, eliminate_contacts: bool | str | None = None,
          progress=None, solver: str = "ipopt") -> Result:
    """Plan a trajectory for ``task`` by direct collocation and IPOPT.

    Args:
        task: a :class:`~planners.tasks.Task` (``planners.tasks.get(name)``).
        nodes: total node count (split over the phases in proportion to their
            counts); None = the task's.
        transcription: ``"trapezoid"`` (the paper's; the default, fastest on
            5 of the 6 tasks) or ``"hermite-simpson"`` (4th-order accurate).
        warm_start: an earlier :class:`Result`: of the same NLP structure, its
            primal and dual values and IPOPT's warm-start point are used; of
            the same mode sequence, its trajectories are interpolated.
        constraint_level: ``"all"`` (phi and A v at every node, stabilized;
            the default: it converges where ``"first"`` stalls) or
            ``"first"`` (at each phase's first node only, the paper's).
        tol: IPOPT tolerance (the paper: 1e-8).
        max_iter: IPOPT iteration limit.
        verbose: print IPOPT's log.
        jit: compile the NLP's functions with the C compiler (setup time up,
            evaluation time down).
        ipopt_options: extra IPOPT options (``{"mu_strategy": "monotone"}``),
            over the task's own (``Task.ipopt_options``).
        top_violations: how many violated constraints to name.
        regularization: weight eps of ``eps * integral of sum_i (u_i /
            limit_i)^2 dt`` added to the objective IPOPT sees (it removes flat
            directions: internal forces of closed chains, motions a velocity
            objective does not see); ``Result.objective`` is the task's
            objective alone. None = the task's choice, else 1e-6; 0 = the
            paper's objective exactly.
        rate_regularization: weight of ``integral of sum_i (du_i/dt /
            limit_i)^2 dt`` (damps the trapezoid's alternating input mode);
            None = the task's choice, else 0.
        proximal: weight w of ``w * ||x - x0||^2`` (NLP variables, scaled;
            x0 the initial point) added to the objective IPOPT sees; None =
            ``DEFAULT_PROXIMAL`` for a task with objective ``"zero"`` (a
            feasibility problem: the plan is then the feasible point nearest
            the initial guess, and IPOPT needs no inertia correction), else 0.
        eliminate_contacts: substitute coordinates by closed forms
            (:mod:`planners.reduction`) instead of carrying them as
            variables: ``"contacts"`` the wheel contact coordinates ``phi_W,
            arc_W`` (every phase has every wheel on a segment, no bound or
            final value names them); ``"rolling"`` also the wheel axle angles
            (the rolling rows integrated; a free leaf axle of a model cyclic in
            it); None = the deepest that applies (see
            :func:`~planners.transcription.can_eliminate`); True = the same,
            raising ValueError where none applies; False or ``"none"`` = the
            full model. The result has the full coordinates and multipliers
            either way.
        progress: None, or a callable given each IPOPT iteration's
            ``{"iteration", "objective", "infeasibility"}`` (the objective IPOPT
            sees; the largest constraint violation of the iterate), for progress
            lines of long plans (it costs one constraint read per iteration).
        solver: one of :data:`SOLVERS` (see the module doc): ``"ipopt"``
            (MUMPS; the default), ``"sqp-osqp"`` or ``"sqp-qrqp"``
            (``sqpmethod``; ``ipopt_options`` and ``progress`` are IPOPT's only).

    Returns:
        A frozen :class:`Result`; ``success`` False when IPOPT fails or any
        constraint is violated by more than ``SUCCESS_TOL`` (then
        ``violations`` names them).

    Raises:
        ValueError: bad arguments (unknown transcription, too few nodes, ...).
        TypeError: ``task`` is not a Task.
    """
    _check_arguments(task, transcription, constraint_level, tol, warm_start)
    if solver not in SOLVERS:
        raise ValueError(f"solver {solver!r} is not one of {SOLVERS}")
    if solver != "ipopt" and (ipopt_options or progress is not None):
        raise ValueError(f"solver {solver!r}: ipopt_options and progress are IPOPT's (solver='ipopt')")
    task = task.with_nodes(nodes)
    e, hit = _entry(task, transcription, constraint_level, eliminate_contacts)
    tr = e.tr
    lbx, ubx, lbg, ubg = tr.bounds(task)
    regularization, rate_regularization, proximal = _weights(task, regularization, rate_regularization, proximal)
    if tr.fully_fixed_start:
        _check_initial(task)

    warm_dual = warm_start is not None and warm_start._raw.get("key") == (task.structure_key(), transcription,
                                                                            constraint_level, tr.elimination)
    if solver == "ipopt":
        opts = _ipopt_options(tol, max_iter, verbose, warm_dual, jit, {**task.ipopt_options, **(ipopt_options or {})})
        if progress is not None:
            _attach_progress(e, opts, progress, lbg, ubg)
    else:
        opts = _sqp_options(solver, tol, max_iter, verbose, jit)
    nlp_solver, t_solver, shit = _solver(e, opts, "ipopt" if solver == "ipopt" else "sqpmethod")
    setup = (0.0 if hit else e.build_time) + t_solver

    args, x0 = _start_point(task, tr, warm_start, warm_dual, lbx, ubx, lbg, ubg)
    p = tr.parameters(task, regularization, rate_regularization, proximal, x0)
    args["p"] = p
    sol, st, t_solve = _run_ipopt(nlp_solver, args, e if progress is not None else None)
    x_nlp = np.asarray(sol["x"]).ravel()
    g, f = e.g_fun(x_nlp, p)
    x = x_nlp * tr.S
    g = np.asarray(g).ravel()
    viol, worst = violations(tr, x, g, lbx, ubx, lbg, ubg, top=top_violations)
    status = str(st.get("return_status", "unknown"))
    success = bool(st.get("success", False) and status in _OK and worst <= SUCCESS_TOL and np.all(np.isfinite(x)))
    return _package(task, tr, x, sol, st, status, success, float(f), viol, worst, setup, hit and shit,
                    transcription, constraint_level, t_solve)


def _run_ipopt(solver, args: dict[str, Any], progress_entry) -> tuple[dict, dict, float]:
    """One IPOPT run: (solution, stats, seconds); a progress sink is detached afterwards."""
    t = time.perf_counter()
    try:
        with _interruptible():
            sol = solver(**args)
    finally:
        if progress_entry is not None:
            progress_entry.progress_cb.sink = None
    t = time.perf_counter() - t
    return sol, solver.stats(), t


def _check_arguments(task, transcription: str, constraint_level: str, tol: float, warm_start) -> None:
    """:func:`solve`'s argument checks (TypeError/ValueError naming the value)."""
    if not isinstance(task, Task):
        raise TypeError(f"solve: task must be a planners.Task (see planners.tasks.get), not {type(task).__name__}")
    if transcription not in TRANSCRIPTIONS:
        raise ValueError(f"transcription {transcription!r} is not one of {TRANSCRIPTIONS}")
    if constraint_level not in CONSTRAINT_LEVELS:
        raise ValueError(f"constraint_level {constraint_level!r} is not one of {CONSTRAINT_LEVELS}")
    if not (tol > 0):
        raise ValueError(f"tol={tol!r} must be > 0")
    if warm_start is not None and not isinstance(warm_start, Result):
        raise TypeError(f"warm_start must be a planners Result, not {type(warm_start).__name__}")


def _weights(task: Task, regularization, rate_regularization, proximal) -> tuple[float, float, float]:
    """The objective's added weights: the arguments, or the task's choice, or the defaults (see :func:`solve`)."""
    if regularization is None:
        regularization = task.regularization if task.regularization is not None else DEFAULT_REGULARIZATION
    if not (regularization >= 0 and math.isfinite(regularization)):
        raise ValueError(f"regularization={regularization!r} must be finite and >= 0")
    if rate_regularization is None:
        rate_regularization = task.rate_regularization if task.rate_regularization is not None else 0.0
    if not (rate_regularization >= 0 and math.isfinite(rate_regularization)):
        raise ValueError(f"rate_regularization={rate_regularization!r} must be finite and >= 0")
    if proximal is None:
        proximal = DEFAULT_PROXIMAL if isinstance(task.objective, str) and task.objective == "zero" else 0.0
    if not (proximal >= 0 and math.isfinite(proximal)):
        raise ValueError(f"proximal={proximal!r} must be finite and >= 0")
    return regularization, rate_regularization, proximal


def _attach_progress(e, opts: dict, progress, lbg, ubg) -> None:
    """Route IPOPT's iterations to ``progress`` (the entry's one callback object)."""
    tr = e.tr
    if e.progress_cb is None:
        e.progress_cb = _IterationCallback(tr.nx, tr.ng, tr.p.numel())
    opts["iteration_callback"] = e.progress_cb
    e.progress_cb.sink, e.progress_cb.iteration = progress, 0
    e.progress_cb.lbg, e.progress_cb.ubg = lbg, ubg


def _start_point(task: Task, tr, warm_start, warm_dual: bool, lbx, ubx, lbg, ubg) -> tuple[dict[str, Any], np.ndarray]:
    """IPOPT's arguments but ``p`` (scaled bounds, initial point, multipliers
    of a primal-dual warm start) and the unscaled initial point ``x0``."""
    S = tr.S
    args: dict[str, Any] = dict(lbx=lbx / S, ubx=ubx / S, lbg=lbg, ubg=ubg)
    if warm_dual:
        x0 = warm_start._raw["x"]
        args.update(lam_x0=warm_start._raw["lam_x"], lam_g0=warm_start._raw["lam_g"])
    elif warm_start is not None:
        x0 = np.clip(_from_result(task, tr, warm_start), lbx, ubx)
    else:
        x0 = np.clip(initial_guess(task, tr), lbx, ubx)
    args["x0"] = x0 / S
    return args, x0


def _check_initial(task: Task) -> None:
    r = task.robot
    q0 = np.array([task.initial[c] for c in r.coordinates], float)
    dyn = r.dynamics(task.phases[0].mode, task.terrain)
    ph = dyn.phi(q0)
    if ph.size and np.max(np.abs(ph)) > 1e-8:
        i = int(np.argmax(np.abs(ph)))
        raise ValueError(f"task {task.name!r}: the initial state violates the position constraints of mode "
                         f"{task.phases[0].mode} (row {i}: {ph[i]:.2e}); project it with dyn.project")


def _package(task, tr, x, sol, st, status, success, f, viol, worst, setup, cache_hit, method, level,
             t_solve) -> Result:
    r = task.robot
    ts, qs, vs, as_, us, lams, phs, mids, ptimes = [], [], [], [], [], [], [], [], []
    t0 = 0.0
    for pv in tr.phases:
        D = float(tr.view(x, "duration", pv.k)[0, 0]) if pv.free else float(task.phases[pv.k].duration)
        ts.append(t0 + np.linspace(0.0, D, pv.N))
        ptimes.append((t0, t0 + D))
        full = tr.views_full(x, pv.k)
        qs.append(full["q"].T)
        vs.append(full["v"].T)
        as_.append(full["a"].T)
        us.append(full["u"].T)
        lams.append(full["lam"].T.copy())
        phs.append(np.full(pv.N, pv.k))
        if tr.hs:
            mids.append({nm: a.T.copy() for nm, a in tr.views_full(x, pv.k, mid=True).items()})
        t0 += D
    ncmax = max(l.shape[1] for l in lams)
    lam = np.vstack([np.hstack([l, np.full((l.shape[0], ncmax - l.shape[1]), np.nan)]) for l in lams])
    raw = dict(x=x, lam_x=np.asarray(sol["lam_x"]).ravel(), lam_g=np.asarray(sol["lam_g"]).ravel(),
               key=(task.structure_key(), method, level, tr.elimination))
    return Result(
        task=task.name, success=success, status=status, objective=f,
        iterations=int(st.get("iter_count", -1)), solve_time=float(t_solve),
        setup_time=float(setup), cache_hit=bool(cache_hit), transcription=method, constraint_level=level,
        t=np.concatenate(ts), q=np.vstack(qs), v=np.vstack(vs), a=np.vstack(as_), u=np.vstack(us), lam=lam,
        lam_phases=tuple(lams), phase=np.concatenate(phs), modes=tuple(p.mode for p in task.phases),
        phase_times=tuple(ptimes), coordinates=tuple(r.coordinates), actuators=tuple(r.actuators),
        violations=tuple(viol), max_violation=float(worst), mid=tuple(mids), robot=r, _raw=raw,
    )
