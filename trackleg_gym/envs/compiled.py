"""Compiled pieces of the environments' functional core.

Everything an environment computes from a state each step - world
kinematics, the task's achieved goal, progress potential, success and failure
tests, and the observation - is one symbolic CasADi function of
``(q, v, goal, contact features, normal forces, action)``, built from the
model's own expressions (``robot.link_pose_expr``, ``robot.com_expr``) and the
task's symbolic definitions, and compiled with the simulator's
:func:`trackleg_gym.sim.compiled.compile_function` (generated C, cached on
disk; CasADi's virtual machine without a compiler). The scalar env evaluates it
at one state, the vector env at N states in one call, so both run the same
code.

Also here: :class:`Kinematics` (numeric world kinematics, for reference
tables and tests), :class:`TerrainHeight` (the polyline terrain height,
numeric and symbolic alike) and :class:`Projector` (the compiled projection of
a perturbed start state onto a contact mode's constraints).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "FAILURE_KINDS",
    "VERDICT",
    "Evaluator",
    "KinState",
    "Kinematics",
    "Projector",
    "SymKin",
    "TerrainHeight",
    "sym_kinematics",
]

_VERSION = "envs.compiled.v4"  # part of every cache key: bump when the generated code changes


def _key(robot, *parts) -> str:
    return "|".join([_VERSION, repr(dataclasses.replace(robot.spec, parameters=()))] + [repr(p) for p in parts])


def _cse(build):
    """``build`` with common subexpressions eliminated (CasADi's ``cse``
    option): the model's expressions repeat the same link angles' sines and
    cosines many times over (the evaluator: 21 sines, 12 cosines and 6
    atan2 -> 5, 5 and 2). Structurally equal nodes are computed once, so the
    results are the same, bit for bit."""

    def built():
        f = build()
        if not f.is_a("SXFunction"):
            return f
        x = ca.SX.sym("x", f.sparsity_in(0))
        return ca.Function(f.name(), [x], f.call([x]), {"cse": True})

    return built


def _compile(key: str, build, nx: int, ny: int):
    from ..sim.compiled import compile_function

    return compile_function(key, _cse(build), nx, ny)


# ----------------------------------------------------------------------------- kinematics
@dataclass
class SymKin:
    """Symbolic world kinematics (SX scalars, links in ``robot.spec.links`` order).

    Attributes:
        ang, omega: link angles (rad) and angular velocities (rad/s).
        px, py, vx, vy: link frame origins (m) and their velocities (m/s).
        com, com_vel: whole-robot centre of mass (m) and its velocity (m/s), SX (2,).
        track_speed: track circulation speeds (m/s).
        rx, ry: world positions of the extra points (m).
    """

    ang: list
    omega: list
    px: list
    py: list
    vx: list
    vy: list
    com: Any
    com_vel: Any
    track_speed: list
    rx: list
    ry: list


def sym_kinematics(robot, points: Sequence[tuple[str, tuple[float, float]]] = ()) -> SymKin:
    """World kinematics of ``robot`` as SX in ``robot.symbols`` (velocities by ``jtimes``)."""
    q, v = robot.symbols
    k = SymKin([], [], [], [], [], [], None, None, [], [], [])
    for lk in robot.spec.links:
        p, th = robot.link_pose_expr(lk.name)
        pd = ca.jtimes(p, q, v)
        k.ang.append(th)
        k.omega.append(ca.jtimes(th, q, v))
        k.px.append(p[0])
        k.py.append(p[1])
        k.vx.append(pd[0])
        k.vy.append(pd[1])
    c = robot.com_expr()
    k.com, k.com_vel = c, ca.jtimes(c, q, v)
    names = ["s"] if len(robot.tracks) == 1 else [f"s_{e.name}" for e in robot.tracks]
    k.track_speed = [v[robot.index(n)] for n in names]
    for ln, pt in points:
        w = robot.point_expr(ln, pt)
        k.rx.append(w[0])
        k.ry.append(w[1])
    return k


class KinState:
    """Numeric world kinematics of N states; attributes are (N, ...) views.

    Attributes:
        ang, omega, sincos (interleaved sin/cos, (N, 2 nl)), px, py, vx, vy:
            per link; com, com_vel: (N, 2); track_speed: (N, n_tracks).
    """

    __slots__ = ("ang", "com", "com_vel", "omega", "px", "py", "sincos", "track_speed", "vx", "vy")

    def __init__(self, Y: np.ndarray, sl: dict):
        for k, s in sl.items():
            setattr(self, k, Y[:, s])


class Kinematics:
    """Numeric world kinematics of a robot, batched, one compiled call."""

    def __init__(self, robot):
        self.link_names = [lk.name for lk in robot.spec.links]
        self.index = {n: i for i, n in enumerate(self.link_names)}
        self.base = self.index[robot.spec.base]
        self.track_names = [e.name for e in robot.tracks]
        nl, nt = len(self.link_names), len(self.track_names)
        sizes = [("ang", nl), ("omega", nl), ("sincos", 2 * nl), ("px", nl), ("py", nl), ("vx", nl),
                 ("vy", nl), ("com", 2), ("com_vel", 2), ("track_speed", nt)]
        self.slices, off = {}, 0
        for name, n in sizes:
            self.slices[name] = slice(off, off + n)
            off += n
        self.ny, self.nq = off, robot.nq

        def build():
            q, v = robot.symbols
            k = sym_kinematics(robot)
            sc = [f for th in k.ang for f in (ca.sin(th), ca.cos(th))]
            y = ca.vertcat(*k.ang, *k.omega, *sc, *k.px, *k.py, *k.vx, *k.vy, k.com, k.com_vel,
                           *k.track_speed)
            return ca.Function("tl_env_kinematics", [ca.vertcat(q, v)], [ca.densify(y)])

        self.fn = _compile(_key(robot, "kinematics"), build, 2 * robot.nq, self.ny)

    def __call__(self, Q: np.ndarray, V: np.ndarray) -> KinState:
        """Kinematics of states ``Q``, ``V`` of shape (N, nq)."""
        X = np.concatenate([np.atleast_2d(Q), np.atleast_2d(V)], axis=1)
        Y = self.fn(X[0])[None] if X.shape[0] == 1 else self.fn.batch(X)
        return KinState(Y, self.slices)


# ----------------------------------------------------------------------------- terrain
class TerrainHeight:
    """Height ``y = f(x)`` of a polyline terrain, with its first and last
    segments extended (as :class:`~trackleg_gym.terrain.Terrain` does) and
    vertical segments as steps: ``f(x) = y0 + s0 (x - x0) + sum_k ds_k
    max(x - x_k, 0) + sum_j dy_j [x >= x_j]``. :meth:`__call__` is numeric
    (numpy), :meth:`sym` symbolic (CasADi); both use the same breakpoints."""

    def __init__(self, terrain):
        pts = np.asarray(terrain.points, float)
        self.x0, self.y0 = float(pts[0, 0]), float(pts[0, 1])
        d = np.diff(pts, axis=0)
        slopes = [dy / dx if dx > 0 else None for dx, dy in d]
        if slopes[0] is None or slopes[-1] is None:
            raise ValueError(f"terrain {terrain.name!r}: the first and last segments must not be vertical")
        self.s0 = slopes[0]
        self.kinks: list[tuple[float, float]] = []  # (x, slope change)
        self.jumps: list[tuple[float, float]] = []  # (x, height change)
        cur = self.s0
        for i in range(1, len(pts) - 1):
            s = slopes[i]
            if s is None:
                self.jumps.append((float(pts[i, 0]), float(d[i, 1])))
            elif s != cur:
                self.kinks.append((float(pts[i, 0]), s - cur))
                cur = s
        self.flat = self.s0 == 0 and not self.kinks and not self.jumps

    def __call__(self, x):
        x = np.asarray(x, float)
        y = self.y0 + self.s0 * (x - self.x0)
        for xk, ds in self.kinks:
            y = y + ds * np.maximum(x - xk, 0.0)
        for xj, dy in self.jumps:
            y = y + dy * (x >= xj)
        return y

    def sym(self, x):
        y = self.y0 + self.s0 * (x - self.x0)
        for xk, ds in self.kinks:
            y = y + ds * ca.fmax(x - xk, 0.0)
        for xj, dy in self.jumps:
            y = y + dy * (x >= xj)
        return y


# ----------------------------------------------------------------------------- evaluator
@dataclass(frozen=True)
class EvalInputs:
    """Symbols of the evaluator's inputs (SX column vectors)."""

    q: Any
    v: Any
    goal: Any
    feat: Any
    normal: Any
    action: Any


VERDICT = ("kind", "hold", "success", "r_progress", "r_effort", "r_success", "r_failure", "reward", "potential")
"""The evaluator's verdict outputs, consecutive, in this order (see :class:`Evaluator`)."""
FAILURE_KINDS = (None, "numerical", "forbidden contact", "fall", "left the terrain")
"""The verdict's ``kind`` codes 0-4."""
_NO_PREV = np.zeros(3)


class Evaluator:
    """One compiled function ``y = f(q, v, goal, feat, normal, a, prev)`` per env kind.

    Outputs (slices in :attr:`sl`): ``obs`` (the non-tracking observation,
    clipped to its bounds), ``ach`` (achieved goal), ``pot`` (progress
    potential), ``at_goal``, ``rest``, ``fall``, ``away`` (0/1 flags),
    ``effort`` (mean squared normalized action), ``below`` (0/1 per forbidden
    rod sample point: below the terrain), ``base`` (base x, y, vx, vy),
    ``ang`` (link angles), and the step's verdict, the one computation of the
    env's reward, success and failure (``prev = (potential, hold, numeric)``
    of the state before the step: its progress potential, the steps the
    success condition has held, 1 if the simulator step failed
    numerically): ``kind`` (0 no failure, 1 numerical, 2 a forbidden rod
    contact, 3 a fall, 4 left the terrain, the first that applies),
    ``hold`` (the new hold count: +1 while at the goal at rest and not
    failed, else 0), ``success`` (hold count >= the task's hold steps),
    ``r_progress`` (potential gain, 0 after a numerical failure),
    ``r_effort`` (``-effort_weight dt effort``), ``r_success``,
    ``r_failure`` (bonus and penalty), ``reward`` (their sum, in that order)
    and ``potential`` (the new one: kept after a numerical failure).

    Args:
        core: the :class:`~trackleg_gym.envs.core.Core` (robot, task, layout).
        build_obs: ``f(core, kin, inputs, ach) -> list of SX`` (the observation
            before clipping, in layout order).
        lo, hi: observation bounds.
    """

    def __init__(self, core, build_obs, lo: np.ndarray, hi: np.ndarray):
        r, task = core.robot, core.task
        nq, ng, nc, nu = r.nq, core.ng, core.nc, r.nu
        points = core.rod_points
        P, nl = len(points), len(core.link_names)
        sizes = [("obs", lo.size), ("ach", ng), ("pot", 1), ("at_goal", 1), ("rest", 1), ("fall", 1),
                 ("away", 1), ("effort", 1), ("below", P), ("base", 4), ("ang", nl)] + \
            [(k, 1) for k in VERDICT]
        verdict = (int(core.hold_steps), float(core.dt), float(task.effort_weight), float(task.success_bonus),
                   float(task.failure_penalty))
        self.sl, off = {}, 0
        for name, n in sizes:
            self.sl[name] = slice(off, off + n)
            off += n
        self.ny = off
        self.nx = 2 * nq + ng + 2 * nc + nu + 3
        self.off = np.cumsum([0, nq, nq, ng, nc, nc, nu, 3])

        def build():
            q, v = r.symbols
            goal, feat = ca.SX.sym("goal", ng), ca.SX.sym("feat", nc)
            normal, act = ca.SX.sym("normal", nc), ca.SX.sym("a", nu)
            prev = ca.SX.sym("prev", 3)  # potential, hold count, numerical failure (0/1) before the step
            inp = EvalInputs(q, v, goal, feat, normal, act)
            k = sym_kinematics(r, points)
            ach = task.sym_achieved(core, k)
            pot = task.sym_potential(core, k, goal, ach)
            at_goal = task.sym_at_goal(core, k, goal, ach, feat)
            fall = task.sym_fall(core, k)
            speed2 = k.com_vel[0] ** 2 + k.com_vel[1] ** 2
            rate = ca.mmax(ca.fabs(ca.vertcat(*k.omega)))
            rest = (speed2 < task.rest_speed**2) * (rate < task.rest_rate)
            b = core.base_index
            away = ca.fabs(k.px[b]) > core.x_limit
            effort = ca.sumsqr(act) / max(nu, 1)
            below = [ry < core.height.sym(rx) for rx, ry in zip(k.rx, k.ry)]
            obs = ca.vertcat(*build_obs(core, k, inp, ach))
            obs = ca.fmin(ca.fmax(obs, ca.DM(lo)), ca.DM(hi))
            hold_steps, dt, w_effort, bonus, penalty = verdict
            numeric = prev[2] > 0.5
            rod = ca.mmax(ca.vertcat(*below)) > 0.5 if below else ca.SX(0)
            kind = ca.if_else(numeric, 1, ca.if_else(rod, 2, ca.if_else(fall > 0.5, 3, ca.if_else(away > 0.5, 4, 0))))
            failed = kind > 0.5
            ok = (at_goal > 0.5) * (rest > 0.5) * (1 - failed)
            hold = ok * (prev[1] + 1)
            success = hold >= hold_steps
            r_progress = ca.if_else(numeric, 0.0, pot - prev[0])
            r_effort = (-w_effort * dt) * effort
            r_success = bonus * success
            r_failure = -penalty * failed
            reward = r_progress + r_effort + r_success + r_failure
            potential = ca.if_else(numeric, prev[0], pot)
            y = ca.vertcat(obs, ach, pot, at_goal, rest, fall, away, effort, *below,
                           k.px[b], k.py[b], k.vx[b], k.vy[b], *k.ang,
                           kind, hold, success, r_progress, r_effort, r_success, r_failure, reward, potential)
            x = ca.vertcat(q, v, goal, feat, normal, act, prev)
            return ca.Function("tl_env_eval", [x], [ca.densify(y)])

        key = _key(r, "evaluator", task, tuple(points), core.layout_key, lo.tolist(), hi.tolist(), verdict)
        self.fn = _compile(key, build, self.nx, self.ny)

    def __call__(self, Q, V, goal, feat, normal, A, prev=None) -> np.ndarray:
        """(N, ny) outputs at N states (arguments with N rows; ``prev`` (N, 3)
        the verdict's inputs, see the class doc; None: zeros)."""
        N = Q.shape[0]
        if N == 1:  # one env: the common case, kept cheap
            p = _NO_PREV if prev is None else prev[0]
            return self.fn(np.concatenate((Q[0], V[0], goal[0], feat[0], normal[0], A[0], p)))[None]
        o = self.off
        X = np.empty((N, self.nx))
        X[:, o[0]:o[1]] = Q
        X[:, o[1]:o[2]] = V
        X[:, o[2]:o[3]] = goal
        X[:, o[3]:o[4]] = feat
        X[:, o[4]:o[5]] = normal
        X[:, o[5]:o[6]] = A
        X[:, o[6]:o[7]] = 0.0 if prev is None else prev
        return self.fn(X[0])[None] if N == 1 else self.fn.batch(X)


def _contact_coordinates(robot, dyn, mode):
    """The coordinates ``q`` (``robot.symbols``) with each wheel's contact coordinates (phi, arc) set from the
    wheel pose, symbolically: the rule of ``Dynamics.init_contact_coordinates``
    (on a segment: phi from the segment's normal, arc the wheel centre's
    position along it; at a vertex: phi towards the vertex); free wheels keep
    theirs."""
    q = robot.symbols[0]
    md = mode.as_dict()
    out = [q[i] for i in range(robot.nq)]
    for w in robot.wheels:
        f = md.get(w.name)
        if f is None:
            continue
        p, th = robot.link_pose_expr(w.link)
        feat = dyn.terrain.features[f]
        iphi = robot.index(f"phi_{w.name}")
        if feat.kind == "segment":
            seg = feat.segment
            nvec, tvec, p0 = (np.asarray(a, float) for a in (seg.normal_vec, seg.tangent_vec, seg.start))
            out[iphi] = math.atan2(-nvec[1], -nvec[0]) - th
            out[robot.index(f"arc_{w.name}")] = tvec[0] * (p[0] - p0[0]) + tvec[1] * (p[1] - p0[1])
        else:
            p0 = np.asarray(feat.point, float)
            out[iphi] = ca.atan2(p0[1] - p[1], p0[0] - p[0]) - th
    return ca.vertcat(*out)


# ----------------------------------------------------------------------------- projection
class Projector:
    """Projection of near-consistent states onto one contact mode's constraints, batched.

    One compiled call per state: the wheel contact coordinates set from the
    wheel poses (the rule of ``Dynamics.init_contact_coordinates``: the point
    of the wheel nearest its feature), then :attr:`GN_ITERATIONS`
    minimum-norm Gauss-Newton steps on the closed-form position constraints
    ``phi(q) = 0``, then the M-weighted projection of ``v`` onto
    ``A(q) v = 0`` (the plastic-impact velocity, as
    :func:`trackleg_gym.sim.project_state`). States that have not converged
    after it go on iterating in numpy (one compiled call per iteration for
    all of them).

    Raises:
        ValueError: when Gauss-Newton does not converge.
    """

    def __init__(self, robot, mode):
        self.robot, self.mode = robot, mode
        dyn = robot.dynamics(mode)
        self.dyn = dyn
        n, m, nc = robot.nq, dyn.expr["phi"].numel(), dyn.nc
        self.n, self.m, self.nc = n, m, nc

        def build_phi():
            q, _ = robot.symbols
            y = ca.vertcat(dyn.expr["phi"], ca.vec(ca.densify(dyn.expr["phi_q"])))
            return ca.Function("tl_env_phi", [q], [ca.densify(y)])

        def build_am():
            q, _ = robot.symbols
            y = ca.vertcat(ca.vec(ca.densify(dyn.expr["A"])), ca.vec(ca.densify(dyn.expr["M"])))
            return ca.Function("tl_env_am", [q], [ca.densify(y)])

        def build_proj():
            from ..sim.integrator import chol_solve, reduced_kkt_solve

            q, v = robot.symbols
            x = ca.SX.sym("x", 2 * n)
            q0, vi = x[:n], x[n:]
            wc = ca.Function("tl_env_wc", [q], [_contact_coordinates(robot, dyn, mode)])
            qw = wc(q0)
            qk = qw
            res = ca.SX(0)
            if m:
                phi_f = ca.Function("tl_env_phi", [q], [dyn.expr["phi"], dyn.expr["phi_q"]])
                for _ in range(self.GN_ITERATIONS):
                    ph, J = phi_f(qk)
                    qk = qk - ca.mtimes(J.T, chol_solve(ca.mtimes(J, J.T), ph))
                res = ca.mmax(ca.fabs(phi_f(qk)[0]))
            vk = vi
            if nc:  # the M-weighted projection (plastic impact): f = M v, bias = 0
                kk = ca.Function("tl_env_kk", [q, v], [reduced_kkt_solve(
                    dyn, ca.mtimes(dyn.expr["M"], v), ca.SX.zeros(nc, 1))[0]])
                vk = kk(qk, vi)
            return ca.Function("tl_env_proj", [x], [ca.densify(ca.vertcat(qk, vk, res, qw))])

        self.f_phi = _compile(_key(robot, "phi", str(mode)), build_phi, n, m + m * n) if m else None
        self.f_am = _compile(_key(robot, "am", str(mode)), build_am, n, nc * n + n * n)
        self.f_proj = _compile(_key(robot, "proj.wc", str(mode), dyn.terrain.points, self.GN_ITERATIONS),
                               build_proj, 2 * n, 3 * n + 1)

    GN_ITERATIONS = 5
    """Gauss-Newton steps of the compiled one-call projection; states whose
    residual is still >= tol after them continue on the iterative path."""

    def one(self, x: list, tol: float = 1e-12):
        """Project one state ``x = q + v`` (a list of 2 nq floats) in the one
        compiled call: ((1, nq), (1, nq)) arrays, or None when the state
        needs the iterative path of :meth:`__call__` (not converged)."""
        n = self.n
        y = self.f_proj(np.array(x, float))
        if not (math.isfinite(y.sum()) and y[2 * n] < tol):
            return None
        return y[None, :n].copy(), y[None, n : 2 * n].copy()

    @staticmethod
    def _call(fn, X):
        return fn(X[0])[None] if X.shape[0] == 1 else fn.batch(X)

    def __call__(self, Q, V, tol: float = 1e-12, max_iter: int = 30):
        """Project states ``Q``, ``V`` (N, nq); returns new (N, nq) arrays."""
        Q = np.atleast_2d(Q)
        V = np.atleast_2d(V)
        n = self.n
        # one compiled call: the contact coordinates, GN_ITERATIONS Gauss-Newton steps and the
        # velocity projection
        X = np.concatenate([Q, V], axis=1)
        Y = self._call(self.f_proj, X)
        if math.isfinite(Y.sum()) and Y[:, 2 * n].max() < tol:  # the common case, cheaply
            return Y[:, :n].copy(), Y[:, n : 2 * n].copy()
        ok = (Y[:, 2 * n] < tol) & np.isfinite(Y).all(axis=1)
        Q2, V2 = Y[:, :n].copy(), Y[:, n : 2 * n].copy()
        bad = np.flatnonzero(~ok)  # far from the constraints, or rank-deficient: iterate
        # from the start state with its contact coordinates set (output 2 n + 1 on)
        Q2[bad], V2[bad] = self._iterate(Y[bad, 2 * n + 1 :].copy(), np.array(V[bad], float), tol, max_iter)
        return Q2, V2

    def _iterate(self, Q, V, tol: float, max_iter: int):
        """Gauss-Newton until ``max |phi| < tol``, then the velocity
        projection, in numpy (contact coordinates already set)."""
        N, n, m = Q.shape[0], self.n, self.m
        if m:
            todo = np.arange(N)
            for _ in range(max_iter):
                Y = self._call(self.f_phi, Q[todo])
                ph = Y[:, :m]
                big = np.max(np.abs(ph), axis=1) >= tol
                if not big.any():
                    break
                todo, ph = todo[big], ph[big]
                J = Y[big, m:].reshape(-1, n, m).transpose(0, 2, 1)  # column-major blocks
                JJt = J @ J.transpose(0, 2, 1)
                try:  # minimum-norm Gauss-Newton step
                    lam = np.linalg.solve(JJt, -ph[:, :, None])
                    Q[todo] += (J.transpose(0, 2, 1) @ lam)[:, :, 0]
                except np.linalg.LinAlgError:  # rank-deficient: least squares, one by one
                    for r, i in enumerate(todo):
                        Q[i] += np.linalg.lstsq(J[r], -ph[r], rcond=None)[0]
            else:
                raise ValueError(
                    f"could not project the start state onto mode {self.mode}: |phi| = "
                    f"{np.max(np.abs(ph)):.3e}"
                )
        nc = self.nc
        if nc:
            Y = self._call(self.f_am, Q)
            A = Y[:, : nc * n].reshape(N, n, nc).transpose(0, 2, 1)
            M = Y[:, nc * n:].reshape(N, n, n).transpose(0, 2, 1)
            K = np.zeros((N, n + nc, n + nc))
            K[:, :n, :n], K[:, :n, n:], K[:, n:, :n] = M, -A.transpose(0, 2, 1), A
            rhs = np.concatenate([(M @ V[:, :, None])[:, :, 0], np.zeros((N, nc))], axis=1)
            V = np.linalg.solve(K, rhs[:, :, None])[:, :n, 0]
        return Q, V
