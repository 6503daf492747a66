"""Linearization of the constrained dynamics along a trajectory (for TVLQR).

In one contact mode the forward dynamics ``qdd = f(q, v, u)`` are defined
implicitly by the KKT system of eq. (1)-(3)::

    r(q, v, u, a, lam) = [ M(q) a + h(q, v) - B u - A(q)^T lam ]  = 0
                         [ A(q) a + Adot(q, v) v               ]

so by the implicit function theorem, with ``K = dr/d(a, lam) =
[[M, -A^T], [A, 0]]`` (regular in every mode, see the model docs),
``d(a, lam)/d(q, v, u) = -K^{-1} dr/d(q, v, u)``. The partial derivatives
come from CasADi (exact), built once per :class:`~trackleg_gym.model.Dynamics`.

The continuous linearization of ``x = (q, v)``, ``xdot = (v, a)`` is then
discretized with a zero-order hold on ``u`` over the control period ``dt``
(matrix exponential of the augmented matrix), which matches an environment
that holds each action for one period.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence

import casadi as ca
import numpy as np
import scipy.linalg

__all__ = ["continuous_jacobians", "discrete_jacobians", "riccati_gains", "dare_iterate",
           "consistent_basis", "in_mode"]

# per Dynamics object, held weakly: a mode's functions go with its Dynamics
# (which the robot's own cache bounds, model.robot.DYNAMICS_KEPT)
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _per_dynamics(dyn, name: str, build) -> ca.Function:
    """``build(dyn)`` once per Dynamics object and name."""
    fs = _CACHE.get(dyn)
    if fs is None:
        fs = _CACHE[dyn] = {}
    f = fs.get(name)
    if f is None:
        f = fs[name] = build(dyn)
    return f


def _constraint_jacobian(dyn) -> ca.Function:
    """``(q, v) -> G``: the Jacobian of the state constraints ``[phi(q); A(q) v]``
    with respect to ``(q, v)``."""
    q, v = dyn.robot.symbols
    e = dyn.expr
    g = ca.vertcat(e["phi"], ca.mtimes(e["A"], v))
    return ca.Function("state_constraints_jac", [q, v], [ca.jacobian(g, ca.vertcat(q, v))])


def consistent_basis(dyn, q, v, tol: float = 1e-9) -> np.ndarray:
    """An orthonormal basis (2nq, m) of the state perturbations that keep the
    mode's constraints: the null space of the Jacobian of ``[phi(q); A(q) v]``
    with respect to ``(q, v)``, at (q, v).

    The coordinates are redundant (eq. 1-3): of the 2 nq directions of
    ``(dq, dv)`` only m are states the robot can be in. A linear controller
    designed on all 2 nq of them spends its gains on directions no true
    state error has (and the zero-order-hold model of those directions is
    not the robot's); designed on this basis it acts on the real ones only.
    """
    if not dyn.nc:
        return np.eye(2 * dyn.robot.nq)
    G = np.asarray(_per_dynamics(dyn, "G", _constraint_jacobian)(np.asarray(q, float), np.asarray(v, float)))
    return scipy.linalg.null_space(G, rcond=tol)


def in_mode(dyn, q, v, like=None) -> tuple[np.ndarray, np.ndarray]:
    """A state in another contact mode's coordinates: ``(q, v)`` with the
    wheel contact coordinates (``phi_<wheel>``, ``arc_<wheel>``) and their
    velocities set for the mode of ``dyn``; the other coordinates unchanged.

    A wheel's arc length is measured along the segment of its mode (and its
    contact angle from that segment's normal), so a state in one mode and a
    plan sample in the next (the wheel on the flat, the plan already on the
    ramp) differ by metres in ``arc_<wheel>`` while the robot is millimetres
    away. Re-expressed here, the difference is the physical one: the contact
    coordinates of the point of the wheel nearest the plan's feature
    (:meth:`~trackleg_gym.model.Dynamics.init_contact_coordinates`), and the
    contact velocities that satisfy the mode's velocity constraints
    ``A(q) v = 0`` best for the given body velocities (least squares).

    Args:
        dyn: the :class:`~trackleg_gym.model.Dynamics` of the target mode.
        q, v: the state (nq,).
        like: optional (nq,) coordinates whose contact angles the result's
            are wrapped to (within pi), e.g. the plan sample compared against.
    """
    robot = dyn.robot
    q = np.asarray(q, float)
    v = np.array(v, float)
    cols = [i for i, c in enumerate(robot.coordinates) if c.startswith(("phi_", "arc_"))]
    if not cols:
        return q.copy(), v
    q1 = dyn.init_contact_coordinates(q)
    if like is not None:
        phis = [i for i in cols if robot.coordinates[i].startswith("phi_")]
        ref = np.asarray(like, float)[phis]
        q1[phis] = ref + (q1[phis] - ref + np.pi) % (2 * np.pi) - np.pi
    if dyn.nc:
        A = np.asarray(dyn.A(q1), float)
        rest = [i for i in range(robot.nq) if i not in cols]
        v[cols] = np.linalg.lstsq(A[:, cols], -A[:, rest] @ v[rest], rcond=None)[0]
    return q1, v


def _kkt_jacobians(dyn) -> ca.Function:
    robot = dyn.robot
    q, v = robot.symbols
    n, nu, nc = robot.nq, robot.nu, dyn.nc
    u = ca.SX.sym("u", nu)
    a = ca.SX.sym("a", n)
    lam = ca.SX.sym("lam", nc)
    e = dyn.expr
    M, h, A, bias = e["M"], e["h"], e["A"], e["bias"]
    B = ca.DM(robot.B)
    r1 = ca.mtimes(M, a) + h - ca.mtimes(B, u) - (ca.mtimes(A.T, lam) if nc else 0)
    r2 = ca.mtimes(A, a) + bias if nc else ca.SX(0, 1)
    r = ca.vertcat(r1, r2)
    x = ca.vertcat(q, v, u)
    z = ca.vertcat(a, lam)
    return ca.Function("kkt_jac", [q, v, u, a, lam], [ca.jacobian(r, x), ca.jacobian(r, z)])


def continuous_jacobians(dyn, q, v, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time linearization of ``xdot = (v, qdd(q, v, u))`` in one mode.

    Args:
        dyn: a :class:`~trackleg_gym.model.Dynamics` (the contact mode).
        q, v: state (nq,); u: control (nu,), N or N m.

    Returns:
        (Ac (2nq, 2nq), Bc (2nq, nu), qdd (nq,)).
    """
    robot = dyn.robot
    n, nu = robot.nq, robot.nu
    q = np.asarray(q, float).reshape(n)
    v = np.asarray(v, float).reshape(n)
    u = np.asarray(u, float).reshape(nu)
    a, lam = dyn.forward(q, v, u)
    Jx, Jz = _per_dynamics(dyn, "kkt", _kkt_jacobians)(q, v, u, a, lam)
    Jx, Jz = np.asarray(Jx), np.asarray(Jz)
    d = -np.linalg.solve(Jz, Jx)  # d(a, lam)/d(q, v, u)
    da = d[:n]
    Ac = np.zeros((2 * n, 2 * n))
    Ac[:n, n:] = np.eye(n)
    Ac[n:, :] = da[:, : 2 * n]
    Bc = np.zeros((2 * n, nu))
    Bc[n:, :] = da[:, 2 * n:]
    return Ac, Bc, a


def discrete_jacobians(dyn, q, v, u, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization (Ad, Bd) of :func:`continuous_jacobians` over ``dt``."""
    if not dt > 0:
        raise ValueError(f"dt = {dt} must be > 0")
    Ac, Bc, _ = continuous_jacobians(dyn, q, v, u)
    nx, nu = Bc.shape
    Z = np.zeros((nx + nu, nx + nu))
    Z[:nx, :nx] = Ac
    Z[:nx, nx:] = Bc
    E = scipy.linalg.expm(Z * dt)
    return E[:nx, :nx], E[:nx, nx:]


def riccati_gains(
    Ad: Sequence[np.ndarray], Bd: Sequence[np.ndarray], Q, R: np.ndarray, Qf: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Finite-horizon discrete LQR: gains K_k with ``du_k = -K_k dx_k``.

    Minimizes ``sum_k dx_k^T Q_k dx_k + du_k^T R du_k + dx_N^T Qf dx_N`` for
    ``dx_{k+1} = Ad_k dx_k + Bd_k du_k`` (``Q`` one matrix or one per step).

    ``Ad[k]`` may be (nx_{k+1}, nx_k): the state size may change from step to step.

    Returns:
        (K (N, nu, nx), P0 (nx, nx)): the gains (a list of (nu, nx_k) when the
        state sizes differ) and the cost-to-go at k = 0.
    """
    N = len(Ad)
    P = np.array(Qf, float)
    nu = Bd[0].shape[1]
    shapes = {a.shape for a in Ad}
    # one array when every step has the same state size, else a list (state
    # sizes that change with the contact mode, e.g. on a consistent basis)
    K = np.zeros((N, nu, Ad[0].shape[1])) if len(shapes) == 1 else [None] * N
    for k in range(N - 1, -1, -1):
        A, B = Ad[k], Bd[k]
        BtP = B.T @ P
        Kk = np.linalg.solve(R + BtP @ B, BtP @ A)
        Qk = Q[k] if isinstance(Q, (list, tuple)) else Q
        P = Qk + A.T @ P @ (A - B @ Kk)
        P = 0.5 * (P + P.T)
        K[k] = Kk
    return K, P


def dare_iterate(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 iterations: int = 2000, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Time-invariant LQR by Riccati iteration (works when some directions
    are uncontrollable but bounded, as the constraint directions of the
    redundant coordinates are). Returns (K, P) after convergence or
    ``iterations`` steps (a long finite horizon)."""
    P = np.array(Q, float)
    K = np.zeros((B.shape[1], A.shape[0]))
    for _ in range(iterations):
        BtP = B.T @ P
        K = np.linalg.solve(R + BtP @ B, BtP @ A)
        Pn = Q + A.T @ P @ (A - B @ K)
        Pn = 0.5 * (Pn + Pn.T)
        if np.max(np.abs(Pn - P)) <= tol * max(1.0, np.max(np.abs(P))):
            P = Pn
            break
        P = Pn
    return K, P
