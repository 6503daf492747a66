"""Elimination of the massless wheel contact coordinates (paper eq. 4-5).

A wheel rolling on a terrain *segment* carries two massless contact
coordinates, ``phi_W`` (the contact point's angle on the wheel) and
``arc_W`` (its arc length along the segment). The full model holds them
with four rows per wheel (eq. 4: arc lengths equal, tangents aligned, points
coincide in x and y). On a straight segment three of those rows have a closed
form solution::

    phi_W = atan2(-n) - theta_W        (the wheel point nearest the line)
    arc_W = t . (c_W - start)          (the wheel centre's foot point)

with t, n the segment's tangent and outward normal, c_W, theta_W the wheel
centre and angle. Substituting them leaves, per wheel, the rolling row
(eq. 4's arc lengths, velocity form: ``r d(phi_W)/dt - d(arc_W)/dt = 0``)
and the height row ``n . (c_W - start) - r = 0`` (the normal component of
"points coincide"), over the body coordinates only.

Reduced equations of motion (d'Alembert: premultiply the full ones by
``T^T``, ``T = dq/dq_b`` the embedding's Jacobian; M, h and B vanish on the
massless coordinates)::

    M_bb a_b + h_b = B_b u + A_r^T lam_r,     A_r a_b + Adot_r v_b = 0

The multipliers of the full model follow in closed form: the contact force
on the wheel is ``f = -lam_roll t + lam_height n`` (the full model's force
rows), and the rows of the massless coordinates, ``(A^T lam)[phi_W, arc_W]
= 0``, give the two others. Ellipse contacts (eq. 10, 15) use body
coordinates only and are kept as they are.

Applies to a mode in which every wheel touches a segment (a wheel on a
vertex or in the air keeps the full form).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from trackleg_gym.model.robot import Robot

__all__ = ["ContactElimination", "ReducedRows", "RollingElimination", "eliminable", "rolling_eliminable"]


@dataclass(frozen=True)
class ReducedRows:
    """Rows of one contact in the reduced model.

    Attributes:
        contact: wheel or ellipse name.
        feature: terrain feature.
        rows: (rolling row, height row) indices into the reduced lam.
        kind: the full model's kind (``"wheel_segment"``, ``"ellipse_segment"``).
        full_rows: the contact's rows in the full model.
    """

    contact: str
    feature: str
    rows: tuple[int, int]
    kind: str
    full_rows: tuple[int, ...]


def eliminable(robot: Robot, mode, terrain) -> bool:
    """True when every wheel of ``robot`` touches a segment in ``mode``."""
    if not robot.wheels:
        return False
    md = robot.mode(mode, terrain).as_dict()
    feats = terrain.features
    for w in robot.wheels:
        f = md.get(w.name)
        if f is None or feats[f].kind != "segment":
            return False
    return True


def _contact_index(robot: Robot) -> list[int]:
    return sorted(robot.index(f"{p}_{w.name}") for w in robot.wheels for p in ("phi", "arc"))


class ContactElimination:
    """The reduced model of one contact mode (see the module doc).

    Attributes:
        robot, dyn: the robot and its full :class:`Dynamics` in this mode.
        body_idx: full indices of the body coordinates (the reduced ones, in order).
        body_names: their names.
        nb: number of body coordinates.
        nc: number of reduced constraint rows (= len(lam_r)).
        contact_rows: :class:`ReducedRows` per active contact.
        position_rows: reduced rows that are gradients of ``phi_r``.
        lam_names: a label per reduced row.
        symbols: (q_b, v_b) SX symbols.
        expr: ``M``, ``h``, ``B``, ``A``, ``bias``, ``phi``, ``phi_q`` in the symbols.
        embed_q: Function q_b -> q (full).
        embed_v: Function (q_b, v_b) -> v (full).
        embed_a: Function (q_b, v_b, a_b) -> a (full).
        full_lam: Function (q_b, lam_r) -> lam (full model's rows).
        reduce_lam: (nc, nc_full) array: lam_r = reduce_lam @ lam (full).
        arcs: [(wheel, feature, Function q_b -> arc_W, segment length)].
    """

    def __init__(self, robot: Robot, mode, terrain):
        """In named steps: check the mode, the embedding ``q = q(q_b)``, the
        reduced equations of motion, the reduced constraint rows, the full
        multipliers from the reduced ones."""
        self._check(robot, mode, terrain)
        self.robot, self.dyn = robot, robot.dynamics(mode, terrain)
        self._feats = terrain.features
        self._embed()
        M_r, h_r, B_r = self._reduce_dynamics()
        self.expr = {"M": M_r, "h": h_r, "B": B_r, **self._reduce_rows()}
        self.full_lam = ca.Function("full_lam", [self.symbols[0], self._lr], [self._full_multipliers()])

    @staticmethod
    def _check(robot: Robot, mode, terrain) -> None:
        if not eliminable(robot, mode, terrain):
            md = robot.mode(mode, terrain).as_dict()
            off = [f"{w.name} ({md.get(w.name) or 'in the air'})" for w in robot.wheels
                   if md.get(w.name) is None or terrain.features[md[w.name]].kind != "segment"]
            raise ValueError(f"contact elimination needs every wheel on a segment; in mode {mode!r} "
                             f"{', '.join(off) or 'no wheel'} is not")

    def _on_body(self, expr):
        """An expression of the full q with only body coordinates in it, in q_b."""
        return ca.substitute([ca.SX(expr)], [self.robot.symbols[0]], [self._q_body])[0]

    def _embed(self) -> None:
        """The embedding q = q(q_b): body coordinates, then the closed forms."""
        robot, dyn = self.robot, self.dyn
        nq = robot.nq
        self._contact = contact = _contact_index(robot)
        body = [i for i in range(nq) if i not in contact]
        self.body_idx, self.nb = body, len(body)
        self.body_names = [robot.coordinates[i] for i in body]
        qb, vb, ab = ca.SX.sym("qb", self.nb), ca.SX.sym("vb", self.nb), ca.SX.sym("ab", self.nb)
        self.symbols = (qb, vb)
        md = dyn.mode.as_dict()
        parts = [ca.SX(0)] * nq
        for j, i in enumerate(body):
            parts[i] = qb[j]
        self._q_body = ca.vertcat(*parts)
        self.arcs = []
        for w in robot.wheels:
            seg = self._feats[md[w.name]].segment
            c, th = robot.link_pose_expr(w.link)
            c, th = self._on_body(c), self._on_body(th)
            nvec, tvec = seg.normal_vec, seg.tangent_vec
            # as Dynamics.init_contact_coordinates: the wheel point nearest the line
            parts[robot.index(f"phi_{w.name}")] = float(np.arctan2(-nvec[1], -nvec[0])) - th
            arc = tvec[0] * (c[0] - seg.start[0]) + tvec[1] * (c[1] - seg.start[1])
            parts[robot.index(f"arc_{w.name}")] = arc
            self.arcs.append((w.name, md[w.name], ca.Function(f"arc_{w.name}", [qb], [arc]), float(seg.length)))
        q_e = ca.vertcat(*parts)
        v_e = ca.jtimes(q_e, qb, vb)
        a_e = ca.jtimes(q_e, qb, ab) + ca.jtimes(v_e, qb, vb)
        self._q_e, self._v_e = q_e, v_e
        self.embed_q = ca.Function("embed_q", [qb], [q_e])
        self.embed_v = ca.Function("embed_v", [qb, vb], [v_e])
        self.embed_a = ca.Function("embed_a", [qb, vb, ab], [a_e])

    def _reduce_dynamics(self):
        """M_bb, h_b, B_b: the massless coordinates carry no mass, force or input (eq. 5)."""
        robot, E, contact, body = self.robot, self.dyn.expr, self._contact, self.body_idx
        qf, vf = robot.symbols
        nq = robot.nq
        f_Mh = ca.Function("Mh", [qf, vf], [E["M"], E["h"]])
        rng = np.random.default_rng(0)
        Mn, hn = f_Mh(rng.normal(size=nq), rng.normal(size=nq))
        Mn, hn = np.asarray(Mn), np.asarray(hn).ravel()
        if np.any(Mn[:, contact] != 0) or np.any(hn[contact] != 0) or np.any(robot.B[contact] != 0):
            raise ValueError("contact elimination: the wheel contact coordinates are not massless in this model")
        M_e, h_e = f_Mh(self._q_e, self._v_e)
        return M_e[body, body], h_e[body], ca.DM(robot.B[body, :])

    def _reduce_rows(self) -> dict:
        """The reduced constraint rows (two per contact: rolling and height),
        their guess map ``reduce_lam`` and the row expressions A, bias, phi, phi_q."""
        robot, dyn, feats = self.robot, self.dyn, self._feats
        E = dyn.expr
        qf, vf = robot.symbols
        qb, vb = self.symbols
        Av_e = ca.substitute([ca.mtimes(E["A"], vf)], [qf, vf], [self._q_e, self._v_e])[0]
        vel: list[ca.SX] = []
        pos: list[ca.SX] = []
        pos_rows: list[int] = []
        crs: list[ReducedRows] = []
        names: list[str] = []
        P = []  # lam_r = P lam (the guess)
        nc_full = dyn.nc
        lr_syms = []

        def add(expr_v, is_pos=None, name=""):
            vel.append(expr_v)
            names.append(name)
            if is_pos is not None:
                pos.append(is_pos)
                pos_rows.append(len(vel) - 1)
            sym = ca.SX.sym(f"lr{len(vel) - 1}")
            lr_syms.append(sym)
            return len(vel) - 1

        for cr in dyn.contact_rows:
            if cr.kind == "wheel_segment":
                w = next(w for w in robot.wheels if w.name == cr.contact)
                seg = feats[cr.feature].segment
                nvec = seg.normal_vec
                c, _ = robot.link_pose_expr(w.link)
                c = self._on_body(c)
                r_arc, r_tan, rx, ry = cr.rows
                height = nvec[0] * (c[0] - seg.start[0]) + nvec[1] * (c[1] - seg.start[1]) - w.radius
                i_roll = add(Av_e[r_arc], None, f"{cr.contact}@{cr.feature} rolling")
                i_h = add(ca.jtimes(height, qb, vb), height, f"{cr.contact}@{cr.feature} height")
                crs.append(ReducedRows(cr.contact, cr.feature, (i_roll, i_h), cr.kind, tuple(cr.rows)))
                p_roll, p_h = np.zeros(nc_full), np.zeros(nc_full)
                p_roll[r_arc] = 1.0
                p_h[rx], p_h[ry] = nvec[0], nvec[1]
                P += [p_roll, p_h]
            elif cr.kind == "ellipse_segment":
                r_t, r_n = cr.rows
                pi = dyn.position_rows.index(r_n)
                i_t = add(Av_e[r_t], None, f"{cr.contact}@{cr.feature} rolling")
                phi_n = ca.substitute([E["phi"][pi]], [qf], [self._q_e])[0]
                i_n = add(ca.jtimes(phi_n, qb, vb), phi_n, f"{cr.contact}@{cr.feature} height")
                crs.append(ReducedRows(cr.contact, cr.feature, (i_t, i_n), cr.kind, tuple(cr.rows)))
                p_t, p_n = np.zeros(nc_full), np.zeros(nc_full)
                p_t[r_t], p_n[r_n] = 1.0, 1.0
                P += [p_t, p_n]
            else:
                raise ValueError(f"contact elimination: cannot reduce a {cr.kind!r} contact")
        self._lr = ca.vertcat(*lr_syms) if lr_syms else ca.SX(0, 1)
        self.nc = len(vel)
        self.contact_rows = crs
        self.position_rows = pos_rows
        self.lam_names = names
        self.reduce_lam = np.array(P).reshape(self.nc, nc_full)
        Av_r = ca.vertcat(*vel) if vel else ca.SX(0, 1)
        A_r = ca.jacobian(Av_r, vb) if vel else ca.SX(0, self.nb)
        bias_r = ca.mtimes(ca.jacobian(ca.mtimes(A_r, vb), qb), vb) if vel else ca.SX(0, 1)
        phi_r = ca.vertcat(*pos) if pos else ca.SX(0, 1)
        return {"A": A_r, "bias": bias_r, "phi": phi_r, "phi_q": ca.jacobian(phi_r, qb)}

    def _full_multipliers(self):
        """The full multipliers lam = L(q_b) lam_r: force rows from the reduced
        ones, then the rows of the massless coordinates (A^T lam)[phi_W, arc_W] = 0
        for the other two."""
        robot, dyn, feats, lr = self.robot, self.dyn, self._feats, self._lr
        lam_parts: list = [None] * dyn.nc
        A_e = ca.substitute([dyn.expr["A"]], [robot.symbols[0]], [self._q_e])[0]
        for cr, rc in zip(dyn.contact_rows, self.contact_rows):
            if cr.kind == "ellipse_segment":
                lam_parts[cr.rows[0]], lam_parts[cr.rows[1]] = lr[rc.rows[0]], lr[rc.rows[1]]
                continue
            w = next(w for w in robot.wheels if w.name == cr.contact)
            seg = feats[cr.feature].segment
            nvec, tvec = seg.normal_vec, seg.tangent_vec
            r_arc, r_tan, rx, ry = cr.rows
            lroll, lh = lr[rc.rows[0]], lr[rc.rows[1]]
            fx = -lroll * tvec[0] + lh * nvec[0]
            fy = -lroll * tvec[1] + lh * nvec[1]
            zc = [robot.index(f"phi_{w.name}"), robot.index(f"arc_{w.name}")]
            K = A_e[[r_arc, r_tan], zc].T          # 2 x 2
            rhs = -ca.mtimes(A_e[[rx, ry], zc].T, ca.vertcat(fx, fy))
            sol = ca.solve(K, rhs)
            lam_parts[r_arc], lam_parts[r_tan] = sol[0], sol[1]
            lam_parts[rx], lam_parts[ry] = fx, fy
        if any(p is None for p in lam_parts):
            raise ValueError("contact elimination: a full multiplier row is not reconstructed")
        return ca.vertcat(*lam_parts) if lam_parts else ca.SX(0, 1)

    # ------------------------------------------------------------ conversion
    nconst = 0  # per-phase constants of the embedding (RollingElimination: one per wheel)

    def to_full(self, Q, V, A, U, L, C, n: int):
        """Full (q, v, a, lam) of ``n`` columns of reduced variables (SX or numbers)."""
        mp = (lambda F: F.map(n)) if n > 1 else (lambda F: F)
        return (mp(self.embed_q)(Q), mp(self.embed_v)(Q, V), mp(self.embed_a)(Q, V, A), mp(self.full_lam)(Q, L))

    def from_full(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, lam: np.ndarray):
        """Reduced (q, v, a, lam) columns and the constants (nconst,) from full
        columns (rows = the full model's): the body rows, ``reduce_lam @ lam``."""
        b = self.body_idx
        return q[b], v[b], a[b], self.reduce_lam @ lam, np.zeros(0)


_ROLLING_OK: dict[tuple, bool] = {}


def rolling_eliminable(robot: Robot, mode, terrain) -> bool:
    """True when :class:`RollingElimination` applies: every wheel on a
    segment, each on a free leaf axle joint, the model cyclic in the axles
    (the answer is cached per robot spec, mode and terrain: the check builds
    the reduced model)."""
    if not eliminable(robot, mode, terrain):
        return False
    if any(_axle_joint(robot, w.link) is None for w in robot.wheels):
        return False
    key = (robot.spec, str(robot.mode(mode, terrain)), terrain)
    if key not in _ROLLING_OK:
        try:
            RollingElimination(robot, mode, terrain)
            _ROLLING_OK[key] = True
        except ValueError:
            _ROLLING_OK[key] = False
        if len(_ROLLING_OK) > 256:
            _ROLLING_OK.pop(next(iter(_ROLLING_OK)))
    return _ROLLING_OK[key]


def _axle_joint(robot: Robot, link: str):
    """The revolute joint that carries wheel link ``link`` if it is a leaf (no
    child link) without limits, else None."""
    j = next((j for j in robot.spec.joints if j.child == link), None)
    if j is None or j.lower is not None or j.upper is not None:
        return None
    if any(k.parent == link for k in robot.spec.joints):
        return None
    return j


class RollingElimination(ContactElimination):
    """A :class:`ContactElimination` that also integrates the rolling rows.

    On a straight segment the rolling row ``r omega_W + t . c_W' = 0`` is
    integrable: ``r theta_W + t . c_W = C_W``, a constant per wheel and phase.
    When a wheel's axle joint is a leaf and the model is cyclic in it (a disc
    with its centre of mass on the axle: M and h do not depend on the axle
    angle), the axle angle is eliminated too::

        axle_W = (C_W - t . c_W) / r - theta_W|axle=0

    leaving per wheel only the height row. The reduced equations are
    ``T^T (M (T a + Tdot v) + h - B u - A^T lam) = 0`` (``T = dq_b/dq``; the
    rolling rows' forces drop out since ``A_roll T = 0``), with M, B now
    configuration dependent. The rolling multiplier (the tangential force)
    follows from the eliminated axle's equation,
    ``lam_roll = -(M a + h - B u)[axle] / A[roll, axle]``.

    Attributes (beyond :class:`ContactElimination`'s): stage1 (the
    :class:`ContactElimination` of the mode), wheels (names, one constant
    each), nconst, constants: Function q (full) -> C (nconst,), and
    embed_q takes (q, C); embed_v, embed_a, full_lam take
    (q, v), (q, v, a), (q, v, a, u, lam).
    """

    def __init__(self, robot: Robot, mode, terrain):
        """In named steps on top of the mode's :class:`ContactElimination`:
        the axles and the kept coordinates, the cyclic check, the embedding
        q_b(q2, C), the reduced equations of motion, the remaining rows, the
        multipliers and the embeddings into the full model. (One random
        generator runs through the checks in this order.)"""
        ce = ContactElimination(robot, mode, terrain)
        self.stage1 = ce
        self.robot, self.dyn = robot, ce.dyn
        self._feats = terrain.features
        self._rng = np.random.default_rng(1)
        self._axles_and_kept()
        self._check_cyclic()
        self._embed()
        self._reduce_dynamics()
        self._reduce_rows()
        self._multipliers_and_embeddings()

    def _axles_and_kept(self) -> None:
        robot, ce = self.robot, self.stage1
        axles = []
        for w in robot.wheels:
            j = _axle_joint(robot, w.link)
            if j is None:
                raise ValueError(f"rolling elimination: wheel {w.name!r} has no free leaf axle joint")
            axles.append(ce.body_names.index(j.name))
        keep = [i for i in range(ce.nb) if i not in axles]
        self._axles, self._keep = axles, keep
        self.body_idx = [ce.body_idx[i] for i in keep]
        self.body_names = [ce.body_names[i] for i in keep]
        self.nb = len(keep)
        self.wheels = [w.name for w in robot.wheels]
        self.nconst = len(axles)
        self._q2, self._v2, self._a2 = (ca.SX.sym("q2", self.nb), ca.SX.sym("v2", self.nb),
                                        ca.SX.sym("a2", self.nb))
        self._C = ca.SX.sym("C", self.nconst)
        self._u = ca.SX.sym("u", robot.nu)
        self.symbols = (self._q2, self._v2)

    def _check_cyclic(self) -> None:
        """M and h must not depend on the axle angles."""
        ce, rng, axles = self.stage1, self._rng, self._axles
        qb, vb = ce.symbols
        E1 = ce.expr
        f_Mh = ca.Function("Mh1", [qb, vb], [E1["M"], E1["h"]])
        x1, v1 = rng.normal(size=ce.nb), rng.normal(size=ce.nb)
        x2 = x1.copy()
        x2[axles] += rng.normal(size=len(axles))
        Ma, ha = f_Mh(x1, v1)
        Mb, hb = f_Mh(x2, v1)
        if np.max(np.abs(np.asarray(Ma - Mb))) > 1e-12 or np.max(np.abs(np.asarray(ha - hb))) > 1e-12:
            raise ValueError("rolling elimination: the model is not cyclic in the wheel axle angles")
        self._x1 = x1

    def _embed(self) -> None:
        """q_b(q2, C): body coordinates, axle angles from the integrated rolling rows."""
        robot, ce, md = self.robot, self.stage1, self.stage1.dyn.mode.as_dict()
        qb, _ = ce.symbols
        nb, q2, Csym = ce.nb, self._q2, self._C
        parts = [ca.SX(0)] * nb
        for j, i in enumerate(self._keep):
            parts[i] = q2[j]
        q_b0 = ca.vertcat(*parts)  # axle angles 0 (M, h, A do not depend on them)
        qf, _ = robot.symbols
        emb0 = ce.embed_q(q_b0)
        consts = []
        for n_, (w, ia) in enumerate(zip(robot.wheels, self._axles)):
            seg = self._feats[md[w.name]].segment
            tvec = seg.tangent_vec
            c, th = robot.link_pose_expr(w.link)
            f_ct = ca.Function("ct", [qf], [c, th])
            c0, th0 = f_ct(emb0)
            # theta_W = th0 + axle (checked), c_W independent of the axle
            e1 = np.zeros(nb)
            e1[ia] = 1.0
            fq = ca.Function("cth", [qb], [ca.vertcat(*f_ct(ce.embed_q(qb)))])
            d = np.asarray(fq(self._x1 + e1) - fq(self._x1)).ravel()
            if np.max(np.abs(d[:2])) > 1e-12 or abs(d[2] - 1.0) > 1e-12:
                raise ValueError(f"rolling elimination: wheel {w.name!r}'s angle is not theta + axle")
            roll0 = tvec[0] * c0[0] + tvec[1] * c0[1]
            parts[ia] = (Csym[n_] - roll0) / w.radius - th0
            cq, thq = f_ct(qf)
            consts.append(w.radius * thq + tvec[0] * cq[0] + tvec[1] * cq[1])
        self._q_b, self._q_b0 = ca.vertcat(*parts), q_b0
        self.constants = ca.Function("rolling_constants", [qf], [ca.vertcat(*consts)])

    def _reduce_dynamics(self) -> None:
        """T^T (M (T a + Tdot v) + h - B u - A^T lam) = 0 with T = dq_b/dq2."""
        ce, q2, v2, a2, Csym = self.stage1, self._q2, self._v2, self._a2, self._C
        qb, vb = ce.symbols
        E1 = ce.expr
        q_b = self._q_b
        v_b = ca.jtimes(q_b, q2, v2)  # C is constant in a phase; T does not depend on C
        a_b = ca.jtimes(q_b, q2, a2) + ca.jtimes(v_b, q2, v2)
        zC = np.zeros(self.nconst)
        v_b = ca.substitute([v_b], [Csym], [ca.DM(zC)])[0]
        a_b = ca.substitute([a_b], [Csym], [ca.DM(zC)])[0]
        T = ca.jacobian(q_b, q2)
        T = ca.substitute([T], [Csym], [ca.DM(zC)])[0]
        Tdv = ca.jtimes(v_b, q2, v2)  # Tdot v
        f_E1 = ca.Function("E1", [qb, vb], [E1["M"], E1["h"]])
        M1, h1 = f_E1(self._q_b0, v_b)
        B1 = E1["B"]
        self._v_b, self._a_b, self._M1, self._h1, self._B1 = v_b, a_b, M1, h1, B1
        self.expr = {"M": ca.mtimes([T.T, M1, T]), "h": ca.mtimes(T.T, ca.mtimes(M1, Tdv) + h1),
                     "B": ca.mtimes(T.T, B1)}

    def _reduce_rows(self) -> None:
        """The rows left: heights (and ellipse rows) of stage 1; the wheels' rolling rows drop."""
        ce, q2, v2 = self.stage1, self._q2, self._v2
        qb, vb = ce.symbols
        E1 = ce.expr
        f_rows = ca.Function("rows1", [qb, vb], [ca.mtimes(E1["A"], vb)])
        Av1 = f_rows(self._q_b0, self._v_b)
        f_phi1 = ca.Function("phi1", [qb], [E1["phi"]])
        phi1 = f_phi1(self._q_b0)
        vel, pos, pos_rows, names, crs, P = [], [], [], [], [], []
        roll_of = {}
        for rc in ce.contact_rows:
            rows = []
            for i1 in rc.rows:
                if rc.kind == "wheel_segment" and i1 == rc.rows[0]:
                    roll_of[rc.contact] = i1
                    continue
                vel.append(Av1[i1])
                names.append(ce.lam_names[i1])
                P.append(ce.reduce_lam[i1])
                if i1 in ce.position_rows:
                    pos.append(phi1[ce.position_rows.index(i1)])
                    pos_rows.append(len(vel) - 1)
                rows.append(len(vel) - 1)
            crs.append(ReducedRows(rc.contact, rc.feature, tuple(rows), rc.kind, rc.full_rows))
        self._roll_of = roll_of
        self.nc = len(vel)
        self.contact_rows, self.position_rows, self.lam_names = crs, pos_rows, names
        self.reduce_lam = np.array(P).reshape(self.nc, ce.dyn.nc)
        Av = ca.vertcat(*vel) if vel else ca.SX(0, 1)
        A = ca.jacobian(Av, v2) if vel else ca.SX(0, self.nb)
        phi = ca.vertcat(*pos) if pos else ca.SX(0, 1)
        self.expr.update({"A": A, "bias": ca.mtimes(ca.jacobian(ca.mtimes(A, v2), q2), v2), "phi": phi,
                          "phi_q": ca.jacobian(phi, q2)})

    def _multipliers_and_embeddings(self) -> None:
        """Stage 1's multipliers, each wheel's rolling one from its axle's row;
        the embeddings of (q2, v2, a2, u, lam2) into the full model."""
        robot, ce, q2, v2, a2, u = self.robot, self.stage1, self._q2, self._v2, self._a2, self._u
        qb, _ = ce.symbols
        E1, q_b0 = ce.expr, self._q_b0
        lam2 = ca.SX.sym("lam2", self.nc)
        A1 = ca.Function("A1", [qb], [E1["A"]])(q_b0)
        res1 = ca.mtimes(self._M1, self._a_b) + self._h1 - ca.mtimes(self._B1, u)
        lam1 = [None] * ce.nc
        for j, i1 in enumerate(i for rc in ce.contact_rows for i in rc.rows
                               if not (rc.kind == "wheel_segment" and i == rc.rows[0])):
            lam1[i1] = lam2[j]
        A1n = np.asarray(ca.Function("A1n", [q2], [A1])(self._rng.normal(size=self.nb)))
        for w, ia in zip(robot.wheels, self._axles):
            ir = self._roll_of[w.name]
            col = A1n[:, ia]
            if np.any(np.delete(col, ir) != 0) or col[ir] == 0:
                raise ValueError(f"rolling elimination: wheel {w.name!r}'s axle enters other rows")
            # (A1^T lam1)[axle] = A1[roll, axle] lam_roll = res1[axle]
            lam1[ir] = res1[ia] / A1[ir, ia]
        lam_full = ce.full_lam(q_b0, ca.vertcat(*lam1))
        self.embed_q = ca.Function("embed_q", [q2, self._C], [ce.embed_q(self._q_b)])
        self.embed_v = ca.Function("embed_v", [q2, v2], [ce.embed_v(q_b0, self._v_b)])
        self.embed_a = ca.Function("embed_a", [q2, v2, a2], [ce.embed_a(q_b0, self._v_b, self._a_b)])
        self.full_lam = ca.Function("full_lam", [q2, v2, a2, u, lam2], [lam_full])
        self.arcs = [(wn, ft, ca.Function(f"arc_{wn}", [q2], [f(q_b0)]), L) for wn, ft, f, L in ce.arcs]

    def to_full(self, Q, V, A, U, L, C, n: int):
        mp = (lambda F: F.map(n)) if n > 1 else (lambda F: F)
        Cn = ca.repmat(C, 1, n) if n > 1 else C
        return (mp(self.embed_q)(Q, Cn), mp(self.embed_v)(Q, V), mp(self.embed_a)(Q, V, A),
                mp(self.full_lam)(Q, V, A, U, L))

    def from_full(self, q, v, a, lam):
        b = self.body_idx
        C = np.asarray(self.constants(q[:, 0] if np.ndim(q) == 2 else q)).ravel()
        return q[b], v[b], a[b], self.reduce_lam @ lam, C
