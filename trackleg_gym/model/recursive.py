"""Recursive (composite-rigid-body / projected Newton-Euler) form of the
planar tree's mass matrix and bias forces, for the simulator.

The Lagrangian model (:class:`~trackleg_gym.model.Robot`) derives ``M`` and
``h`` of eq. (1) by differentiating the kinetic energy (``M = d2T/dv2``,
``h = dM/dq[v] v - dT/dq + dV/dq``), which CasADi expands into many
operations. The same two quantities follow from the tree's structure with far
fewer:

* every link ``i`` is one frame: origin ``p_i`` (its joint; the base frame
  for the base link), centre of mass ``c_i``, absolute angular rate
  ``Omega_i = Omega_parent + v[k_i]`` (``k_i`` its rotational coordinate:
  ``theta`` for the base, the joint otherwise);
* a rotational coordinate ``k`` moves the subtree of its link about ``p_k``:
  the Jacobian column of ``c_i`` is ``S (c_i - p_k)`` (``S`` the 90 degree
  rotation), of the link angle 1; the translational coordinates (``x`` or
  ``beta``, ``y``, the track circulations ``s``) have constant columns ``D_i``
  (with the paper's track model, eq. 14, the tracked body's translational
  velocity uses ``beta_dot``: its ``s`` column is 0);
* composite rigid body: for ``k`` an ancestor of (or equal to) ``l``,
  ``M_kl = J_l + (p_l - p_k) . s_l`` with ``s_l = sum m_i (c_i - p_l)`` and
  ``J_l = sum m_i |c_i - p_l|^2 + I_i`` over the subtree of ``l``;
* projected Newton-Euler (Kane): ``h = sum_i J_i^T m_i (a_i + g e_y)``, with
  the velocity-product acceleration ``a_i = dJ_i/dt v`` of ``c_i`` from the
  recursion ``a_child_origin = a_parent_origin - Omega_parent^2 (p_child -
  p_parent)``, ``a_i = a_origin(i) - Omega_i^2 (c_i - p_i)`` (the link angles'
  Jacobians are constant, so inertia adds no bias). This equals the
  Lagrangian ``h`` because each ``J_i`` is the gradient of a position.

The massless wheel contact coordinates (``phi_W``, ``arc_W``) have zero rows
and columns in both. :func:`recursive_terms` checks the result against the
Lagrangian expressions at random states (an internal invariant: a mismatch is
a bug here and raises).
"""

from __future__ import annotations

import weakref

import casadi as ca
import numpy as np

from .robot import Dynamics, G, Robot

__all__ = ["bias_forward", "recursive_terms"]

_CHECK_TOL = 1e-10
"""Relative agreement with the Lagrangian M and h that :func:`recursive_terms`
requires at its random check states."""


_CACHE: weakref.WeakKeyDictionary[Robot, tuple[ca.SX, ca.SX]] = weakref.WeakKeyDictionary()


def _cross(a, b):
    """2-D cross product a x b (scalar)."""
    return a[0] * b[1] - a[1] * b[0]


def recursive_terms(robot: Robot, check: bool = True) -> tuple[ca.SX, ca.SX]:
    """Mass matrix and bias forces of eq. (1) by the recursive formulation
    (module docstring), as SX in ``robot.symbols``.

    Args:
        robot: the robot.
        check: compare with the Lagrangian ``M``, ``h`` at three random states.

    Returns:
        (M (nq, nq), h (nq, 1)); the same values as ``robot.dynamics().expr``'s
        ``M`` and ``h`` to round-off.

    Raises:
        RuntimeError: the check fails (a structure this formulation does not
            cover; internal invariant).
    """
    cached = _CACHE.get(robot)
    if cached is not None:
        return cached
    q, v = robot.symbols
    n = robot.nq
    spec = robot.spec
    links = robot._links
    pose, com = robot._pose, robot._com
    idx = robot._idx
    parent: dict[str, str | None] = {spec.base: None}
    rotc: dict[str, int] = {spec.base: idx["theta"]}
    for j in spec.joints:
        parent[j.child] = j.parent
        rotc[j.child] = idx[j.name]
    order = [spec.base]  # parents before children
    while len(order) < len(links):
        for ln in links:
            if ln not in order and parent.get(ln) in order:
                order.append(ln)
    children: dict[str, list[str]] = {ln: [] for ln in order}
    for ln in order[1:]:
        children[parent[ln]].append(ln)
    sub: dict[str, list[str]] = {}
    for ln in reversed(order):
        sub[ln] = [ln] + [d for c in children[ln] for d in sub[c]]
    contact_coords = {idx[f"{p}_{w.name}"] for w in robot.wheels for p in ("phi", "arc")}
    rot_coords = set(rotc.values())
    trans = [k for k in range(n) if k not in rot_coords and k not in contact_coords]
    # constant translational Jacobian columns D_i (2 x len(trans)) of each link's
    # (paper-adjusted, eq. 14) centre velocity
    track_links = {e.link: e for e in robot.tracks}
    z = np.zeros(n)
    D: dict[str, np.ndarray] = {}
    for ln in order:
        Jt = np.asarray(ca.Function("jt", [q], [ca.jacobian(com[ln], q)[:, trans]])(z), float).reshape(2, len(trans))
        if ln in track_links and spec.track_model == "paper":
            Jt[0, trans.index(robot._track_index[track_links[ln].name])] += 1.0
        D[ln] = Jt
    # velocities and velocity-product accelerations (q_dd = 0) of frame origins and centres
    Om: dict[str, ca.SX] = {}
    a_org: dict[str, ca.SX] = {}
    a_com: dict[str, ca.SX] = {}
    for ln in order:
        p = pose[ln][0]
        par = parent[ln]
        if par is None:
            Om[ln] = v[rotc[ln]]
            a_org[ln] = ca.SX.zeros(2, 1)
        else:
            Om[ln] = Om[par] + v[rotc[ln]]
            a_org[ln] = a_org[par] - Om[par] ** 2 * (p - pose[par][0])
        a_com[ln] = a_org[ln] - Om[ln] ** 2 * (com[ln] - p)
    M = ca.SX.zeros(n, n)
    h = ca.SX.zeros(n, 1)
    F = {ln: links[ln].mass * (a_com[ln] + ca.vertcat(0, G)) for ln in order}
    # rotational rows
    s_l: dict[str, ca.SX] = {}
    for b in order:
        pb = pose[b][0]
        rel = {i: com[i] - pb for i in sub[b]}
        s = sum((links[i].mass * rel[i] for i in sub[b]), ca.SX.zeros(2, 1))
        J = sum(links[i].mass * (rel[i][0] ** 2 + rel[i][1] ** 2) + links[i].inertia for i in sub[b])
        s_l[b] = s
        kb = rotc[b]
        M[kb, kb] = J
        a = parent[b]
        while a is not None:  # ancestors of b
            ka = rotc[a]
            d = pb - pose[a][0]
            M[ka, kb] = M[kb, ka] = J + d[0] * s[0] + d[1] * s[1]
            a = parent[a]
        h[kb] = sum((_cross(rel[i], F[i]) for i in sub[b]), ca.SX(0))
        # translational-rotational: sum_i m_i D_i[:, t] . S (c_i - p_b), S r = (-r_y, r_x)
        for ti, t in enumerate(trans):
            cols = {tuple(D[i][:, ti]) for i in sub[b]}
            if len(cols) == 1:
                dx, dy = next(iter(cols))
                val = -dx * s[1] + dy * s[0]
            else:
                val = sum(links[i].mass * (-D[i][0, ti] * rel[i][1] + D[i][1, ti] * rel[i][0]) for i in sub[b])
            M[t, kb] = M[kb, t] = val
    # translational rows
    for ti, t in enumerate(trans):
        for tj, t2 in enumerate(trans):
            M[t, t2] = float(sum(links[i].mass * (D[i][:, ti] @ D[i][:, tj]) for i in order))
        h[t] = sum((D[i][0, ti] * F[i][0] + D[i][1, ti] * F[i][1] for i in order
                    if D[i][0, ti] or D[i][1, ti]), ca.SX(0))
    for e in robot.tracks:  # eq. (14): the track's own inertia
        k = robot._track_index[e.name]
        M[k, k] += e.track_inertia
    if check:
        _check(robot, M, h)
    _CACHE[robot] = (M, h)
    return M, h


def _check(robot: Robot, M: ca.SX, h: ca.SX) -> None:
    q, v = robot.symbols
    f_rec = ca.Function("rec", [q, v], [M, h])
    f_lag = ca.Function("lag", [q, v], [robot._M, robot._h])
    rng = np.random.default_rng(12345)
    for _ in range(3):
        qq, vv = rng.normal(size=robot.nq), rng.normal(size=robot.nq)
        for name, a, b in zip("Mh", f_rec(qq, vv), f_lag(qq, vv)):
            a, b = np.asarray(a), np.asarray(b)
            err = float(np.max(np.abs(a - b), initial=0.0))
            if err > _CHECK_TOL * (1.0 + float(np.max(np.abs(b), initial=0.0))):
                raise RuntimeError(f"{robot.name}: recursive {name} differs from the Lagrangian one by "
                                   f"{err:.3e} (internal invariant)")


def bias_forward(dyn: Dynamics) -> ca.SX:
    """The constraint bias ``Adot v`` of eq. (3) by one forward directional
    derivative, ``d(A(q) v)/dq [v]`` (the model's ``bias`` expands the
    Jacobian ``d(A v)/dq`` first; same value, fewer operations)."""
    q, v = dyn.robot.symbols
    if dyn.nc == 0:
        return ca.SX(0, 1)
    return ca.jtimes(ca.mtimes(dyn.expr["A"], v), q, v)
