"""Symbolic pieces of the compiled control step (paper eq. 1-3).

One control step of length ``dt`` under a zero-order-hold input ``u`` is built
once per robot, contact mode, terrain and number of sub-steps as a single
:class:`casadi.Function` ``step(x) -> y`` on flat vectors:

``x = [q (nq), v (nq), u (nu), dt (1)]``

``y = [q1 (nq), v1 (nq), lam1 (nc), res (1), forces (2 n_active),
E ((substeps + 1) * n_events)]``

Inside: ``substeps`` classic Runge-Kutta (order 4) sub-steps on
``(q, v)``; each stage solves the KKT system of eq. (1)-(3)

    M qdd - A^T lam = B u - h,        A qdd = -Adot v

by the exact range-space reduction with ``H = M + A^T A`` (positive definite
although ``M`` is singular in the massless wheel contact coordinates, because
every mode constrains those directions): ``mu = lam - Adot v`` solves
``(A H^-1 A^T) mu = -Adot v - A H^-1 (B u - h)`` and
``qdd = H^-1 (B u - h + A^T mu)``; both solves are symbolic Cholesky
factorizations that skip structural zeros. After the last sub-step ``q`` is
projected onto the closed-form constraints ``phi(q) = 0`` (two Gauss-Newton
iterations, minimum-norm) and ``v`` onto ``A(q) v = 0``; ``res`` is the
remaining ``max |phi|``. ``lam1`` and ``forces`` (tangential, normal per
active contact) are evaluated at the projected end state under ``u``. ``E``
holds the event functions (:mod:`trackleg_gym.sim.events`) at the start of
every sub-step and at the end (row-major, one row per instant); their
multipliers at sub-step starts are the first RK4 stage's, so they cost
nothing extra.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..model.robot import Dynamics
from . import events as _events

__all__ = ["chol_solve", "kkt_solve", "StepLayout", "build_step_function"]


def chol_solve(H: ca.SX, B: ca.SX) -> ca.SX:
    """Solve ``H X = B`` for a symmetric positive definite SX matrix ``H`` by
    an explicit Cholesky factorization that skips structural zeros.

    A non positive definite ``H`` gives NaN (square root of a negative
    number), which the simulator reports as a numerical failure.
    """
    n = H.shape[0]
    if n == 0:
        return ca.SX(0, B.shape[1])
    L: list[list[ca.SX | None]] = [[None] * n for _ in range(n)]

    def nz(e) -> bool:
        return not (isinstance(e, ca.SX) and e.is_zero())

    for j in range(n):
        s = H[j, j]
        for k in range(j):
            if L[j][k] is not None:
                s = s - L[j][k] ** 2
        d = ca.sqrt(s)
        L[j][j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                if L[i][k] is not None and L[j][k] is not None:
                    s = s - L[i][k] * L[j][k]
            L[i][j] = s / d if nz(s) else None
    cols = []
    for c in range(B.shape[1]):
        y: list = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                if L[i][k] is not None and nz(y[k]):
                    s = s - L[i][k] * y[k]
            y[i] = s / L[i][i]
        x: list = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                if L[k][i] is not None and nz(x[k]):
                    s = s - L[k][i] * x[k]
            x[i] = s / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def kkt_solve(M: ca.SX, A: ca.SX, f: ca.SX, bias: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Symbolic solution ``(qdd, lam)`` of ``M qdd - A^T lam = f``,
    ``A qdd = -bias`` (eq. 1-3) with a possibly singular ``M`` that is
    positive definite on the null space of ``A`` (see the module docstring)."""
    m = A.shape[0]
    if m == 0:
        return chol_solve(M, f), ca.SX(0, 1)
    H = M + ca.mtimes(A.T, A)
    X = chol_solve(H, ca.horzcat(f, A.T))
    Hf, HA = X[:, 0], X[:, 1:]
    S = ca.mtimes(A, HA)
    S = 0.5 * (S + S.T)
    mu = chol_solve(S, -bias - ca.mtimes(A, Hf))
    return Hf + ca.mtimes(HA, mu), mu + bias


def _stage_function(dyn: Dynamics) -> ca.Function:
    r = dyn.robot
    q, v = r.symbols
    u = ca.SX.sym("u", r.nu)
    e = dyn.expr
    f = ca.mtimes(ca.DM(r.B), u) - e["h"] if r.nu else -e["h"]
    qdd, lam = kkt_solve(e["M"], e["A"], f, e["bias"])
    return ca.Function("tl_stage", [q, v, u], [qdd, lam])


def _projection_function(dyn: Dynamics, iterations: int = 2) -> ca.Function:
    r = dyn.robot
    q, v = r.symbols
    phi_f = ca.Function("tl_phi", [q], [dyn.expr["phi"], dyn.expr["phi_q"]])
    A_f = ca.Function("tl_A", [q], [dyn.expr["A"]])
    qi = ca.SX.sym("qi", r.nq)
    vi = ca.SX.sym("vi", r.nq)
    qk = qi
    npos = dyn.expr["phi"].shape[0]
    if npos:
        for _ in range(iterations):
            ph, J = phi_f(qk)
            qk = qk - ca.mtimes(J.T, chol_solve(ca.mtimes(J, J.T), ph))
        res = ca.mmax(ca.fabs(phi_f(qk)[0]))
    else:
        res = ca.SX(0)
    vk = vi
    if dyn.nc:
        Aq = A_f(qk)
        vk = vk - ca.mtimes(Aq.T, chol_solve(ca.mtimes(Aq, Aq.T), ca.mtimes(Aq, vk)))
    return ca.Function("tl_project", [qi, vi], [qk, vk, res])


@dataclass(frozen=True)
class StepLayout:
    """Where things sit in the flat input ``x`` and output ``y`` of a step
    function (see the module docstring).

    Attributes:
        nq, nu, nc: sizes of q, u and lam.
        n_forces: 2 x number of active contacts.
        n_events: number of event functions.
        substeps: RK4 sub-steps per call.
    """

    nq: int
    nu: int
    nc: int
    n_forces: int
    n_events: int
    substeps: int

    @property
    def nx(self) -> int:
        return 2 * self.nq + self.nu + 1

    @property
    def ny(self) -> int:
        return 2 * self.nq + self.nc + 1 + self.n_forces + (self.substeps + 1) * self.n_events

    @property
    def off_lam(self) -> int:
        return 2 * self.nq

    @property
    def off_res(self) -> int:
        return 2 * self.nq + self.nc

    @property
    def off_forces(self) -> int:
        return self.off_res + 1

    @property
    def off_events(self) -> int:
        return self.off_forces + self.n_forces


def build_step_function(dyn: Dynamics, substeps: int, ev: "_events.EventSet") -> tuple[ca.Function, StepLayout]:
    """The compiled control step of one contact mode (module docstring).

    Args:
        dyn: the mode's dynamics.
        substeps: RK4 sub-steps per control step (>= 1).
        ev: the mode's event functions.

    Returns:
        (function ``tl_step(x) -> y``, its :class:`StepLayout`).
    """
    r = dyn.robot
    n, nu, nc = r.nq, r.nu, dyn.nc
    stage = _stage_function(dyn)
    proj = _projection_function(dyn)
    q_s, v_s = r.symbols
    lam_s = ca.SX.sym("lam", nc)
    g_fun = ca.Function("tl_events", [q_s, v_s, lam_s], [ev.g(q_s, v_s, lam_s)])
    f_fun = ca.Function("tl_forces", [q_s, lam_s], [ev.forces(q_s, lam_s)])
    lay = StepLayout(n, nu, nc, ev.n_forces, ev.n_events, int(substeps))

    x = ca.MX.sym("x", lay.nx)
    q, v, u, dt = x[:n], x[n : 2 * n], x[2 * n : 2 * n + nu], x[2 * n + nu]
    h = dt / substeps
    rows = []
    for _ in range(substeps):
        a1, l1 = stage(q, v, u)
        if ev.n_events:
            rows.append(g_fun(q, v, l1))
        q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
        a2, _ = stage(q2, v2, u)
        q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
        a3, _ = stage(q3, v3, u)
        q4, v4 = q + h * v3, v + h * a3
        a4, _ = stage(q4, v4, u)
        q = q + (h / 6.0) * (v + 2 * v2 + 2 * v3 + v4)
        v = v + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
    q, v, res = proj(q, v)
    _, lam = stage(q, v, u)
    outs = [q, v]
    if nc:
        outs.append(lam)
    outs.append(res)
    if ev.n_forces:
        outs.append(f_fun(q, lam))
    if ev.n_events:
        rows.append(g_fun(q, v, lam))
        outs.extend(rows)
    return ca.Function("tl_step", [x], [ca.vertcat(*outs)]), lay
