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
and columns in both. :func:`constraint_terms` writes the wheels' contact rows
of ``A`` and their bias ``Adot v`` (eq. 3-4) from the same recursion.
:func:`recursive_terms` checks the result against the Lagrangian expressions
at random states (an internal invariant: a mismatch is a bug here and raises).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .robot import Dynamics, G, Robot

__all__ = ["bias_forward", "constraint_terms", "recursive_terms"]

_CHECK_TOL = 1e-10
"""Relative agreement with the Lagrangian M and h that :func:`recursive_terms`
requires at its random check states."""


_CACHE: weakref.WeakKeyDictionary[Robot, tuple[ca.SX, ca.SX]] = weakref.WeakKeyDictionary()
_TREE: weakref.WeakKeyDictionary[Robot, dict] = weakref.WeakKeyDictionary()


def _turn(theta, vec) -> ca.SX:
    """R(theta) vec for a constant 2-vector (structural zeros for a zero vector)."""
    x, y = float(vec[0]), float(vec[1])
    if x == 0.0 and y == 0.0:
        return ca.SX.zeros(2, 1)
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(x * c - y * s, x * s + y * c)


def _cross(a, b):
    """2-D cross product a x b (scalar)."""
    return a[0] * b[1] - a[1] * b[0]


@dataclass(frozen=True)
class _Tree:
    """The robot's link tree, parents before children.

    Attributes:
        order: link names, every parent before its children.
        parent: link -> parent link (None for the base).
        rotc: link -> index of its rotational coordinate (``theta`` for the base, the joint otherwise).
        children: link -> child links.
        sub: link -> the links of its subtree (itself first).
        jorig: child link -> its joint's origin in the parent's frame (m).
        trans: indices of the translational coordinates (neither rotational nor wheel contact).
    """

    order: list[str]
    parent: dict[str, str | None]
    rotc: dict[str, int]
    children: dict[str, list[str]]
    sub: dict[str, list[str]]
    jorig: dict[str, tuple]
    trans: list[int]


def _tree(robot: Robot) -> _Tree:
    spec, links, idx = robot.spec, robot._links, robot._idx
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
    trans = [k for k in range(robot.nq) if k not in rot_coords and k not in contact_coords]
    return _Tree(order, parent, rotc, children, sub, {j.child: j.origin for j in spec.joints}, trans)


def _translational_columns(robot: Robot, tree: _Tree, point: dict[str, ca.SX],
                           paper_track: bool) -> dict[str, np.ndarray]:
    """The constant translational Jacobian columns ``D_i`` (2 x len(trans)) of
    each link's ``point`` (its centre of mass or its frame origin); with
    ``paper_track``, of the paper-adjusted (eq. 14) centre velocity."""
    q = robot.symbols[0]
    trans = tree.trans
    paper = paper_track and robot.spec.track_model == "paper"
    track_links = {e.link: e for e in robot.tracks} if paper else {}
    z = np.zeros(robot.nq)
    D: dict[str, np.ndarray] = {}
    for ln in tree.order:
        Jt = np.asarray(ca.Function("jt", [q], [ca.jacobian(point[ln], q)[:, trans]])(z), float).reshape(2, len(trans))
        if ln in track_links:
            Jt[0, trans.index(robot._track_index[track_links[ln].name])] += 1.0
        D[ln] = Jt
    return D


def _segments(robot: Robot, tree: _Tree) -> tuple[dict[str, ca.SX], dict[str, ca.SX]]:
    """Segment vectors in the world frame: ``d[ln] = p_ln - p_parent`` (the
    joint origin turned by the parent's angle), ``r[ln] = c_ln - p_ln`` (the
    centre of mass turned by the link's angle)."""
    pose, links = robot._pose, robot._links
    d: dict[str, ca.SX] = {}
    r: dict[str, ca.SX] = {}
    for ln in tree.order:
        r[ln] = _turn(pose[ln][1], links[ln].com)
        if tree.parent[ln] is not None:
            d[ln] = _turn(pose[tree.parent[ln]][1], tree.jorig[ln])
    return d, r


def _velocity_products(robot: Robot, tree: _Tree, d, r):
    """Angular rates ``Omega``, velocity-product accelerations (``q_dd = 0``)
    of the frame origins, and each link's ``m (a_com + g e_y)``."""
    v = robot.symbols[1]
    links = robot._links
    Om: dict[str, ca.SX] = {}
    a_org: dict[str, ca.SX] = {}
    F: dict[str, ca.SX] = {}
    for ln in tree.order:
        par = tree.parent[ln]
        if par is None:
            Om[ln] = v[tree.rotc[ln]]
            a_org[ln] = ca.SX.zeros(2, 1)
        else:
            Om[ln] = Om[par] + v[tree.rotc[ln]]
            a_org[ln] = a_org[par] - Om[par] ** 2 * d[ln]
        a_com = a_org[ln] - Om[ln] ** 2 * r[ln]
        F[ln] = links[ln].mass * (a_com + ca.vertcat(0, G))
    return Om, a_org, F


def _composites(robot: Robot, tree: _Tree, d, r, F):
    """Composite quantities about each frame origin, children first: subtree
    mass, first moment ``s_b = sum m_i (c_i - p_b)``, ``J_b = sum m_i |c_i -
    p_b|^2 + I_i``, force sum and moment ``h_b = sum (c_i - p_b) x F_i``
    (``|d|`` and ``|r|`` are constants: rotations keep lengths)."""
    links = robot._links
    msub: dict[str, float] = {}
    s_l: dict[str, ca.SX] = {}
    J_l: dict[str, ca.SX] = {}
    Fs: dict[str, ca.SX] = {}
    hr: dict[str, ca.SX] = {}
    for b in reversed(tree.order):
        lk = links[b]
        cl = np.asarray(lk.com, float)
        mb = lk.mass
        s_b = mb * r[b]
        J_b = ca.SX(mb * float(cl @ cl) + lk.inertia)
        F_b = F[b]
        h_b = _cross(r[b], F[b])
        for ch in tree.children[b]:
            dc = d[ch]
            do = np.asarray(tree.jorig[ch], float)
            s_b = s_b + s_l[ch] + msub[ch] * dc
            J_b = J_b + J_l[ch] + 2.0 * (dc[0] * s_l[ch][0] + dc[1] * s_l[ch][1]) + msub[ch] * float(do @ do)
            F_b = F_b + Fs[ch]
            h_b = h_b + hr[ch] + _cross(dc, Fs[ch])
            mb += msub[ch]
        msub[b], s_l[b], J_l[b], Fs[b], hr[b] = mb, s_b, J_b, F_b, h_b
    return s_l, J_l, hr


def _rotational_rows(robot: Robot, tree: _Tree, D, d, s_l, J_l, hr, M: ca.SX, h: ca.SX) -> None:
    """The rotational rows of ``M`` and ``h`` (and their translational columns), in place."""
    pose, com, links = robot._pose, robot._com, robot._links
    parent, rotc = tree.parent, tree.rotc
    for b in tree.order:
        s, J = s_l[b], J_l[b]
        kb = rotc[b]
        M[kb, kb] = J
        a, dd = parent[b], d.get(b)
        while a is not None:  # ancestors of b; dd = p_b - p_a
            ka = rotc[a]
            M[ka, kb] = M[kb, ka] = J + dd[0] * s[0] + dd[1] * s[1]
            if parent[a] is not None:
                dd = dd + d[a]
            a = parent[a]
        h[kb] = hr[b]
        # translational-rotational: sum_i m_i D_i[:, t] . S (c_i - p_b), S r = (-r_y, r_x)
        for ti, t in enumerate(tree.trans):
            cols = {tuple(D[i][:, ti]) for i in tree.sub[b]}
            if len(cols) == 1:
                dx, dy = next(iter(cols))
                val = -dx * s[1] + dy * s[0]
            else:
                pb = pose[b][0]
                val = sum(links[i].mass * (-D[i][0, ti] * (com[i][1] - pb[1]) + D[i][1, ti] * (com[i][0] - pb[0]))
                          for i in tree.sub[b])
            M[t, kb] = M[kb, t] = val


def _translational_rows(robot: Robot, tree: _Tree, D, F, M: ca.SX, h: ca.SX) -> None:
    """The translational rows of ``M`` and ``h`` and the tracks' own inertia (eq. 14), in place."""
    links, order = robot._links, tree.order
    for ti, t in enumerate(tree.trans):
        for tj, t2 in enumerate(tree.trans):
            M[t, t2] = float(sum(links[i].mass * (D[i][:, ti] @ D[i][:, tj]) for i in order))
        h[t] = sum((D[i][0, ti] * F[i][0] + D[i][1, ti] * F[i][1] for i in order
                    if D[i][0, ti] or D[i][1, ti]), ca.SX(0))
    for e in robot.tracks:  # eq. (14): the track's own inertia
        k = robot._track_index[e.name]
        M[k, k] += e.track_inertia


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
    tree = _tree(robot)
    D = _translational_columns(robot, tree, robot._com, paper_track=True)
    d, r = _segments(robot, tree)
    Om, a_org, F = _velocity_products(robot, tree, d, r)
    s_l, J_l, hr = _composites(robot, tree, d, r, F)
    M = ca.SX.zeros(robot.nq, robot.nq)
    h = ca.SX.zeros(robot.nq, 1)
    _rotational_rows(robot, tree, D, d, s_l, J_l, hr, M, h)
    _translational_rows(robot, tree, D, F, M, h)
    if check:
        _check(robot, M, h)
    _CACHE[robot] = (M, h)
    # for constraint_terms: the true (not paper-adjusted) translational Jacobian of each frame origin
    origins = {ln: robot._pose[ln][0] for ln in tree.order}
    Dorig = _translational_columns(robot, tree, origins, paper_track=False)
    _TREE[robot] = {"parent": tree.parent, "rotc": tree.rotc, "d": d, "Om": Om, "a_org": a_org,
                    "trans": tree.trans, "Dorig": Dorig}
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


def constraint_terms(dyn) -> tuple[ca.SX, ca.SX]:
    """The constraint Jacobian ``A`` and bias ``Adot v`` of eq. (3) with the
    wheels' rows written from the tree recursion (the model's values, fewer
    operations); other rows (ellipses, wedges, free wheels) are the model's
    ``A`` rows and their forward-derivative bias.

    A wheel ``W`` on link ``w`` (centre ``c = p_w``, angle ``th``, radius
    ``r``) touches at ``c + rho``, ``rho = R(th) r (cos phi, sin phi)``; every
    rotational coordinate ``k`` of its chain turns the contact point about
    ``p_k``, so the contact rows (eq. 4: points coincide) have columns
    ``S (c + rho - p_k)``, ``S rho`` for ``phi_W``, ``-t`` for ``arc_W``
    (segment tangent ``t``) and the constant translational columns, with bias
    ``a_w - omega^2 rho`` (``a_w`` the centre's velocity-product acceleration,
    ``omega`` the contact frame's rate: the link's plus ``v_phi``); the
    tangent row ``t1 x t`` (``t1 = S rho / r``) has ``-(t1 . t)`` in the same
    angle columns and bias ``-(t1 x t) omega^2``; the arc row
    ``r v_phi - v_arc`` (or, on a vertex, ``v_phi``, ``v_arc``) is constant.

    Args:
        dyn: a contact mode's dynamics (or a wedge's, same attributes).

    Returns:
        (A (nc, nq), bias (nc, 1)).
    """
    r = dyn.robot
    q, v = r.symbols
    n, nc = r.nq, dyn.nc
    A_m = dyn.expr["A"]
    if nc == 0:
        return A_m, ca.SX(0, 1)
    recursive_terms(r)
    T = _TREE[r]
    parent, rotc, dseg, Om, a_org = T["parent"], T["rotc"], T["d"], T["Om"], T["a_org"]
    trans, Dorig = T["trans"], T["Dorig"]
    pose = r._pose
    rows_A: list = [A_m[k, :] for k in range(nc)]
    rows_b: list = [None] * nc
    feats = dyn.terrain.features
    for cr in dyn.contact_rows:
        if cr.kind not in ("wheel_segment", "wheel_vertex"):
            continue
        w = next(w for w in r.wheels if w.name == cr.contact)
        iphi, iarc = r.index(f"phi_{w.name}"), r.index(f"arc_{w.name}")
        wl = w.link
        th = pose[wl][1]
        cth, sth = ca.cos(th), ca.sin(th)
        cph, sph = ca.cos(q[iphi]), ca.sin(q[iphi])
        rho = ca.vertcat(w.radius * (cth * cph - sth * sph), w.radius * (sth * cph + cth * sph))
        om = Om[wl] + v[iphi]
        rx, ry = ca.SX(1, n), ca.SX(1, n)
        a, dd = wl, None  # dd = p_w - p_a
        while a is not None:
            u = rho if dd is None else dd + rho
            rx[0, rotc[a]] = -u[1]
            ry[0, rotc[a]] = u[0]
            if parent[a] is not None:
                dd = dseg[a] if dd is None else dd + dseg[a]
            a = parent[a]
        for ti, t in enumerate(trans):
            if Dorig[wl][0, ti]:
                rx[0, t] = float(Dorig[wl][0, ti])
            if Dorig[wl][1, ti]:
                ry[0, t] = float(Dorig[wl][1, ti])
        rx[0, iphi] = -rho[1]
        ry[0, iphi] = rho[0]
        bx = a_org[wl] - om**2 * rho
        r0, r1, kx, ky = cr.rows
        if cr.kind == "wheel_segment":
            tv = feats[cr.feature].segment.tangent_vec
            t2x, t2y = float(tv[0]), float(tv[1])
            rx[0, iarc] = -t2x
            ry[0, iarc] = -t2y
            t1x, t1y = -rho[1] / w.radius, rho[0] / w.radius  # (S rho / r: exact in exact arithmetic)
            kap = -(t1x * t2x + t1y * t2y)
            rt = ca.SX(1, n)
            a = wl
            while a is not None:
                rt[0, rotc[a]] = kap
                a = parent[a]
            rt[0, iphi] = kap
            rows_A[r1] = rt
            rows_b[r1] = -(t1x * t2y - t1y * t2x) * om**2
            ra = ca.SX(1, n)
            ra[0, iphi] = w.radius
            ra[0, iarc] = -1.0
            rows_A[r0] = ra
            rows_b[r0] = ca.SX(0)
        else:
            rows_b[r0] = rows_b[r1] = ca.SX(0)
        rows_A[kx], rows_A[ky] = rx, ry
        rows_b[kx], rows_b[ky] = bx[0], bx[1]
    others = [k for k in range(nc) if rows_b[k] is None]
    if others:
        bo = ca.jtimes(ca.mtimes(A_m[others, :], v), q, v)
        for j, k in enumerate(others):
            rows_b[k] = bo[j]
    return ca.vertcat(*rows_A), ca.vertcat(*rows_b)


def bias_forward(dyn: Dynamics) -> ca.SX:
    """The constraint bias ``Adot v`` of eq. (3) by one forward directional
    derivative, ``d(A(q) v)/dq [v]`` (the model's ``bias`` expands the
    Jacobian ``d(A v)/dq`` first; same value, fewer operations)."""
    q, v = dyn.robot.symbols
    if dyn.nc == 0:
        return ca.SX(0, 1)
    return ca.jtimes(ca.mtimes(dyn.expr["A"], v), q, v)
