"""Symbolic pieces of the compiled control step (paper eq. 1-3).

One control step of length ``dt`` under a zero-order-hold input ``u`` is built
once per robot, contact mode, terrain and number of sub-steps as a single
:class:`casadi.Function` ``step(x) -> y`` on flat vectors:

``x = [q (nq), v (nq), u (nu), dt (1)]``

``y = [q1 (nq), v1 (nq), lam1 (nc), res (1), forces (2 n_active),
E ((substeps + 1) * n_events), B ((substeps - 1) * 2 nq)]``

Inside: ``substeps`` classic Runge-Kutta (order 4) sub-steps on
``(q, v)``; each stage solves the KKT system of eq. (1)-(3)

    M qdd - A^T lam = B u - h,        A qdd = -Adot v

with ``M``, ``h``, ``A`` and ``Adot v`` of the tree recursion
(:mod:`trackleg_gym.model.recursive`; the Lagrangian model's values in fewer
operations, tests/test_sim_recursive.py) by :func:`reduced_kkt_solve`: the
massless wheel contact coordinates eliminated through their own constraint
rows, then the range-space (Schur complement) solve on the body coordinates
in a minimum-degree order (:func:`kkt_solve` is the plain form with
``H = M + A^T A``); every solve is a symbolic Cholesky factorization that
skips structural zeros. After the last sub-step ``q`` is projected onto the
closed-form constraints ``phi(q) = 0`` (two Gauss-Newton iterations,
minimum-norm, with the first iterate's Jacobian) and ``v`` onto
``A(q) v = 0``; ``res`` is the
remaining ``max |phi|``. ``lam1`` and ``forces`` (tangential, normal per
active contact) are evaluated at the projected end state under ``u``. ``E``
holds the event functions (:mod:`trackleg_gym.sim.events`) at the start of
every sub-step and at the end (row-major, one row per instant); their
multipliers at sub-step starts are the first RK4 stage's, so they cost
nothing extra. ``B`` holds ``(q, v)`` at the inner sub-step boundaries (before
any projection): an event located inside sub-step ``j`` is searched for by
one-sub-step calls from boundary ``j - 1`` (the same discrete trajectory the
event functions ``E`` were sampled on).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.recursive import constraint_terms, recursive_terms
from ..model.robot import Dynamics
from . import events as _events

__all__ = ["StepLayout", "build_enter_function", "build_step_function", "chol_factor", "chol_solve", "kkt_solve",
           "reduced_kkt_solve", "stage_function"]


def chol_factor(H: ca.SX) -> list[list]:
    """Lower Cholesky factor of a symmetric positive definite SX matrix as a
    nested list (None for structural zeros, which are skipped), with the
    reciprocals ``1 / L_jj`` on the diagonal: one division per column, every
    other division a multiplication (divisions cost a SIMD lane kernel about
    ten multiplications each).

    A non positive definite ``H`` gives NaN (square root of a negative
    number), which the simulator reports as a numerical failure.
    """
    n = H.shape[0]
    L: list[list] = [[None] * n for _ in range(n)]
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            if L[j][k] is not None:
                s = s - L[j][k] ** 2
        d_inv = ca.sqrt(1.0 / s)  # (not 1 / sqrt(s): CasADi turns x * (1 / y) back into x / y)
        L[j][j] = d_inv
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                if L[i][k] is not None and L[j][k] is not None:
                    s = s - L[i][k] * L[j][k]
            L[i][j] = s * d_inv if _nz(s) else None
    return L


def _nz(e) -> bool:
    return not (isinstance(e, ca.SX) and e.is_zero())


def _forward(L: list[list], B: ca.SX) -> ca.SX:
    """L^-1 B (forward substitution), skipping structural zeros."""
    n = len(L)
    cols = []
    for c in range(B.shape[1]):
        y: list = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                if L[i][k] is not None and _nz(y[k]):
                    s = s - L[i][k] * y[k]
            y[i] = s * L[i][i]  # (the diagonal holds 1 / L_ii)
        cols.append(ca.vertcat(*y))
    return ca.horzcat(*cols)


def _backward(L: list[list], Y: ca.SX) -> ca.SX:
    """L^-T Y (back substitution), skipping structural zeros."""
    n = len(L)
    cols = []
    for c in range(Y.shape[1]):
        x: list = [None] * n
        for i in reversed(range(n)):
            s = Y[i, c]
            for k in range(i + 1, n):
                if L[k][i] is not None and _nz(x[k]):
                    s = s - L[k][i] * x[k]
            x[i] = s * L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def chol_solve(H: ca.SX, B: ca.SX) -> ca.SX:
    """Solve ``H X = B`` for a symmetric positive definite SX matrix ``H``
    (explicit Cholesky factorization, structural zeros skipped)."""
    if H.shape[0] == 0:
        return ca.SX(0, B.shape[1])
    L = chol_factor(H)
    return _backward(L, _forward(L, B))


def kkt_solve(M: ca.SX, A: ca.SX, f: ca.SX, bias: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Symbolic solution ``(qdd, lam)`` of ``M qdd - A^T lam = f``,
    ``A qdd = -bias`` (eq. 1-3) with a possibly singular ``M`` that is
    positive definite on the null space of ``A`` (see the module docstring).

    With ``H = M + A^T A = L L^T``, ``W = L^-1 A^T`` and ``y = L^-1 f``:
    ``(W^T W) mu = -bias - W^T y``, ``qdd = L^-T (y + W mu)``,
    ``lam = mu + bias``.
    """
    m = A.shape[0]
    if m == 0:
        return chol_solve(M, f), ca.SX(0, 1)
    L = chol_factor(M + ca.mtimes(A.T, A))
    YW = _forward(L, ca.horzcat(f, A.T))
    y, W = YW[:, 0], YW[:, 1:]
    S = ca.mtimes(W.T, W)
    mu = chol_solve(S, -bias - ca.mtimes(W.T, y))
    qdd = _backward(L, y + ca.mtimes(W, mu))
    return qdd, mu + bias


def _min_degree(idx: list[int], M: ca.SX) -> list[int]:
    """``idx`` in a greedy minimum-degree elimination order of the structural
    sparsity of ``M[idx, idx]`` (ties: the earlier index): the wheels' axle
    coordinates, which couple only to their chain, come first, so the
    symbolic Cholesky factor and the solves with it keep more structural zeros."""
    nb = {i: {j for j in idx if j != i and not M[i, j].is_zero()} for i in idx}
    order: list[int] = []
    left = list(idx)
    while left:
        i = min(left, key=lambda k: (len(nb[k]), idx.index(k)))
        left.remove(i)
        order.append(i)
        for j in nb[i]:  # fill-in among its neighbours
            nb[j] |= nb[i] - {j}
            nb[j].discard(i)
    return order


def _inv2(A: ca.SX) -> ca.SX:
    """Inverse of a 2 x 2 SX matrix (adjugate times one reciprocal of the determinant)."""
    a, b, c, d = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
    r = 1.0 / (a * d - b * c)
    return ca.vertcat(ca.horzcat(d * r, -b * r), ca.horzcat(-c * r, a * r))


def reduced_kkt_solve(dyn: Dynamics, f: ca.SX, bias: ca.SX | None = None,
                      M: ca.SX | None = None, A: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """``(qdd, lam)`` of eq. (1)-(3) with the massless wheel contact
    coordinates eliminated first (same solution as :func:`kkt_solve`, fewer
    operations).

    The contact coordinates ``c`` carry no mass, force or input (their rows
    of ``M``, ``h`` and ``B`` vanish), so their dynamics rows read
    ``A_c^T lam = 0``: each active wheel's multipliers lie in the null space of
    its ``A_c^T``, spanned by ``N = P[:, force_rows]`` with the projector
    ``P = I - A_c (A_c^T A_c)^-1 A_c^T``. With ``lam = N mu`` the body
    coordinates ``b`` solve a KKT system with the positive definite ``M_bb``
    and the rows ``N^T (A_b qdd_b + bias) = 0``; then
    ``qdd_c = -(A_c^T A_c)^-1 A_c^T (A_b qdd_b + bias)``. For the wheels'
    four-row blocks (two contact-coordinate rows ``A_1``, regular, and the two
    force rows) the basis is ``N = [-(A_1^-T A_2^T); I]`` instead (the force
    rows' multipliers as coordinates; fewer operations, the same solution) and
    ``qdd_c = -A_1^-1 (A_b qdd_b + bias)_1``. A free wheel's rows
    (its contact coordinates frozen) give ``qdd_c = 0``, ``lam = 0``.
    ``bias``, ``M`` and ``A`` default to the model's expressions (``dyn.expr``).
    """
    r = dyn.robot
    e = dyn.expr
    A = e["A"] if A is None else A
    M = e["M"] if M is None else M
    bias = e["bias"] if bias is None else bias
    n, m = r.nq, dyn.nc
    cidx = [r.index(f"{p}_{w.name}") for w in r.wheels for p in ("phi", "arc")]
    bidx = _min_degree([i for i in range(n) if i not in cidx], M)
    rows_b, rows_bias, blocks = [], [], []
    used_rows: set[int] = set()
    for cr in dyn.contact_rows:
        R = list(cr.rows)
        used_rows |= set(R)
        Ab = A[R, bidx]
        br = bias[R]
        if cr.kind not in ("wheel_segment", "wheel_vertex"):  # no contact coordinates involved
            rows_b.append(Ab)
            rows_bias.append(br)
            blocks.append((cr, None, None, None, Ab, br))
            continue
        w = next(w for w in r.wheels if w.name == cr.contact)
        C = [r.index(f"phi_{w.name}"), r.index(f"arc_{w.name}")]
        Ac = A[R, C]
        fr = [R.index(k) for k in cr.force_rows]
        top = [k for k in range(len(R)) if k not in fr]
        if len(R) == 4 and len(top) == 2:
            # the null space of A_c^T with the force rows as its coordinates: A_c = [A1; A2]
            # (A1 = the two contact-coordinate rows, regular: [[r, -1], [dtan/dphi, 0]] rolling,
            # the identity pivoting), N = P [-(A1^-T A2^T); I] (P the row order), lam = N mu
            # with mu the force rows' multipliers; qdd_c from the A1 rows (consistent system)
            A1, A2 = Ac[top, :], Ac[fr, :]
            A1inv = _inv2(A1)
            T = -ca.mtimes(A1inv.T, A2.T)  # 2 x 2: the contact-coordinate rows' multipliers
            N = ca.SX(len(R), 2)
            N[top, :] = T
            N[fr, :] = ca.SX.eye(2)
            rows_b.append(Ab[fr, :] + ca.mtimes(T.T, Ab[top, :]))
            rows_bias.append(br[fr] + ca.mtimes(T.T, br[top]))
            blocks.append((cr, N, C, ("rows", A1inv, top), Ab, br))
            continue
        Ginv = ca.inv(ca.mtimes(Ac.T, Ac))  # 2 x 2, explicit
        P = ca.SX.eye(len(R)) - ca.mtimes(ca.mtimes(Ac, Ginv), Ac.T)
        N = P[:, fr]
        rows_b.append(ca.mtimes(N.T, Ab))
        rows_bias.append(ca.mtimes(N.T, br))
        blocks.append((cr, N, C, (Ac, Ginv), Ab, br))
    Mbb = M[bidx, bidx]
    fb = f[bidx]
    L = chol_factor(Mbb)
    if rows_b:
        At = ca.vertcat(*rows_b)
        bt = ca.vertcat(*rows_bias)
        YW = _forward(L, ca.horzcat(fb, At.T))
        y, W = YW[:, 0], YW[:, 1:]
        mu = chol_solve(ca.mtimes(W.T, W), -bt - ca.mtimes(W.T, y))
        ab = _backward(L, y + ca.mtimes(W, mu))
    else:
        ab = _backward(L, _forward(L, fb))
    qdd = [ca.SX(0)] * n
    for k, i in enumerate(bidx):
        qdd[i] = ab[k]
    lam = [ca.SX(0)] * m
    k0 = 0
    for cr, N, C, G, Ab, br in blocks:
        if N is None:
            nb = len(cr.rows)
            mu_c = mu[k0 : k0 + nb]
            for j, row in enumerate(cr.rows):
                lam[row] = mu_c[j]
        else:
            nb = N.shape[1]
            mu_c = mu[k0 : k0 + nb]
            lw = ca.mtimes(N, mu_c)
            for j, row in enumerate(cr.rows):
                lam[row] = lw[j]
            if G[0] == "rows":
                _, A1inv, top = G
                ac = -ca.mtimes(A1inv, ca.mtimes(Ab[top, :], ab) + br[top])
            else:
                Ac, Ginv = G
                ac = -ca.mtimes(Ginv, ca.mtimes(Ac.T, ca.mtimes(Ab, ab) + br))
            qdd[C[0]], qdd[C[1]] = ac[0], ac[1]
        k0 += nb
    # rows not in any contact (free wheels: contact-coordinate rates frozen): lam = 0, qdd_c = 0
    return ca.vertcat(*qdd), (ca.vertcat(*lam) if m else ca.SX(0, 1))


def stage_function(dyn: Dynamics) -> ca.Function:
    """One KKT stage ``(q, v, u) -> (qdd, lam)``, with ``M``, ``h``, ``A``
    and ``Adot v`` of the recursive formulation
    (:mod:`trackleg_gym.model.recursive`: the model's values, fewer
    operations)."""
    r = dyn.robot
    q, v = r.symbols
    u = ca.SX.sym("u", r.nu)
    M, h = recursive_terms(r)
    A, bias = constraint_terms(dyn)
    f = ca.mtimes(ca.DM(r.B), u) - h if r.nu else -h
    qdd, lam = reduced_kkt_solve(dyn, f, bias, M, A)
    return ca.Function("tl_stage", [q, v, u], ca.cse([ca.densify(qdd), ca.densify(lam)]))


def _phi_q(dyn: Dynamics) -> ca.SX:
    """``dphi/dq``: the position rows of the recursive ``A`` (the gradients of
    ``phi``, in its order; ``dyn.position_rows``), fewer operations than the
    model's ``phi_q``."""
    if not dyn.position_rows:
        return dyn.expr["phi_q"]
    return constraint_terms(dyn)[0][list(dyn.position_rows), :]


def _projection_function(dyn: Dynamics, iterations: int = 2) -> ca.Function:
    r = dyn.robot
    q, _ = r.symbols
    phi_f = ca.Function("tl_phi", [q], [dyn.expr["phi"], _phi_q(dyn)])
    A_f = ca.Function("tl_A", [q], [constraint_terms(dyn)[0]])
    qi = ca.SX.sym("qi", r.nq)
    vi = ca.SX.sym("vi", r.nq)
    qk = qi
    npos = dyn.expr["phi"].shape[0]
    if npos:
        # Gauss-Newton (minimum norm) with the first iterate's Jacobian and factor throughout: the
        # step starts within the integration error of phi = 0, where this converges as fast
        ph, J = phi_f(qk)
        L = chol_factor(ca.mtimes(J, J.T))
        for it in range(iterations):
            if it:
                ph = phi_f(qk)[0]
            qk = qk - ca.mtimes(J.T, _backward(L, _forward(L, ph)))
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
        return self.off_bounds + (self.substeps - 1) * 2 * self.nq

    @property
    def off_bounds(self) -> int:
        """Start of the inner sub-step boundary states ``B``."""
        return self.off_events + (self.substeps + 1) * self.n_events

    def bound(self, j: int) -> slice:
        """Where ``[q; v]`` at inner boundary ``j`` (1 .. substeps - 1) sits in ``y``."""
        o = self.off_bounds + (j - 1) * 2 * self.nq
        return slice(o, o + 2 * self.nq)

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


def build_step_function(dyn: Dynamics, substeps: int, ev: _events.EventSet) -> tuple[ca.Function, StepLayout]:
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
    stage = stage_function(dyn)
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
    bounds = []
    for k in range(substeps):
        if k:
            bounds.extend([q, v])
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
    outs.extend(bounds)
    # dense output: generated C writes only structural nonzeros
    return ca.Function("tl_step", [x], [ca.densify(ca.vertcat(*outs))]), lay


def build_enter_function(dyn: Dynamics, ev: _events.EventSet, iterations: int = 3) -> ca.Function:
    """Entering ``dyn``'s mode at a contact event, one compiled call:
    ``enter([q; v]) -> [q1; v1; impulses (2 n_active); res]``.

    Sets each wheel's contact coordinates for its feature (the angle kept
    within pi of its previous value), projects ``q`` onto ``phi(q) = 0``
    (``iterations`` Gauss-Newton steps; ``res`` = remaining ``max |phi|``) and
    applies the plastic impact ``[[M, -A^T], [A, 0]] [v1; Lambda] = [M v; 0]``
    (the KKT system of eq. 1-3 with ``f = M v`` and no bias, solved by
    :func:`reduced_kkt_solve`); ``impulses`` are the (tangential, normal)
    impulses per active contact (N s).
    """
    r = dyn.robot
    n = r.nq
    q, v = r.symbols
    x = ca.SX.sym("x", 2 * n)
    qi, vi = x[:n], x[n:]
    md = dyn.mode.as_dict()
    feats = dyn.terrain.features
    qs = [qi[k] for k in range(n)]
    for w in r.wheels:
        f = md.get(w.name)
        if f is None:
            continue
        c, th = r.link_pose_expr(w.link)
        cf = ca.Function("c", [q], [c, th])
        cq, thq = cf(qi)
        iphi, iarc = r.index(f"phi_{w.name}"), r.index(f"arc_{w.name}")
        feat = feats[f]
        if feat.kind == "segment":
            nv, tv = feat.segment.normal_vec, feat.segment.tangent_vec
            phi_new = float(np.arctan2(-nv[1], -nv[0])) - thq
            st = feat.segment.start
            qs[iarc] = tv[0] * (cq[0] - st[0]) + tv[1] * (cq[1] - st[1])
        else:
            p = feat.point
            phi_new = ca.atan2(p[1] - cq[1], p[0] - cq[0]) - thq
        # keep the angle within pi of its previous value
        qs[iphi] = phi_new + 2 * np.pi * ca.floor((qi[iphi] - phi_new) / (2 * np.pi) + 0.5)
    qk = ca.vertcat(*qs)
    phi_f = ca.Function("tl_phi", [q], [dyn.expr["phi"], _phi_q(dyn)])
    npos = dyn.expr["phi"].shape[0]
    if npos:
        for _ in range(iterations):
            ph, J = phi_f(qk)
            qk = qk - ca.mtimes(J.T, chol_solve(ca.mtimes(J, J.T), ph))
        res = ca.mmax(ca.fabs(phi_f(qk)[0]))
    else:
        res = ca.SX(0)
    # plastic impact at qk: reduced KKT with f = M v, bias = 0
    M, _ = recursive_terms(r)
    kk = ca.Function("kk", [q, v], list(reduced_kkt_solve(dyn, ca.mtimes(M, v), ca.SX.zeros(dyn.nc, 1), M,
                                                            constraint_terms(dyn)[0])))
    v1, lam = kk(qk, vi)
    lam_s = ca.SX.sym("lam", dyn.nc)
    imp = ca.Function("imp", [q, lam_s], [ev.forces(q, lam_s)])(qk, lam) if ev.n_forces else ca.SX(0, 1)
    return ca.Function("tl_enter", [x], [ca.densify(ca.vertcat(qk, v1, imp, res))])
