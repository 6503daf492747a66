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

from trackleg_gym.model.robot import Dynamics, Robot

__all__ = ["ContactElimination", "ReducedRows", "eliminable"]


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
        if not eliminable(robot, mode, terrain):
            raise ValueError(f"contact elimination needs every wheel on a segment; mode {mode!r} has not")
        dyn: Dynamics = robot.dynamics(mode, terrain)
        self.robot, self.dyn = robot, dyn
        nq = robot.nq
        contact = _contact_index(robot)
        body = [i for i in range(nq) if i not in contact]
        self.body_idx, self.nb = body, len(body)
        self.body_names = [robot.coordinates[i] for i in body]
        qf, vf = robot.symbols
        qb, vb, ab = ca.SX.sym("qb", self.nb), ca.SX.sym("vb", self.nb), ca.SX.sym("ab", self.nb)
        self.symbols = (qb, vb)
        feats = terrain.features
        md = dyn.mode.as_dict()

        # the embedding q = q(q_b): body coordinates, then the closed forms
        parts = [ca.SX(0)] * nq
        for j, i in enumerate(body):
            parts[i] = qb[j]
        q_tmp = ca.vertcat(*parts)

        def on_body(expr):  # an expression of the full q with only body coordinates in it
            return ca.substitute([ca.SX(expr)], [qf], [q_tmp])[0]

        self.arcs = []
        for w in robot.wheels:
            seg = feats[md[w.name]].segment
            c, th = robot.link_pose_expr(w.link)
            c, th = on_body(c), on_body(th)
            nvec, tvec = seg.normal_vec, seg.tangent_vec
            # as Dynamics.init_contact_coordinates: the wheel point nearest the line
            parts[robot.index(f"phi_{w.name}")] = float(np.arctan2(-nvec[1], -nvec[0])) - th
            arc = tvec[0] * (c[0] - seg.start[0]) + tvec[1] * (c[1] - seg.start[1])
            parts[robot.index(f"arc_{w.name}")] = arc
            self.arcs.append((w.name, md[w.name], ca.Function(f"arc_{w.name}", [qb], [arc]), float(seg.length)))
        q_e = ca.vertcat(*parts)
        v_e = ca.jtimes(q_e, qb, vb)
        a_e = ca.jtimes(q_e, qb, ab) + ca.jtimes(v_e, qb, vb)
        self.embed_q = ca.Function("embed_q", [qb], [q_e])
        self.embed_v = ca.Function("embed_v", [qb, vb], [v_e])
        self.embed_a = ca.Function("embed_a", [qb, vb, ab], [a_e])

        # the massless coordinates carry no mass, force or input (eq. 5)
        E = dyn.expr
        f_Mh = ca.Function("Mh", [qf, vf], [E["M"], E["h"]])
        rng = np.random.default_rng(0)
        Mn, hn = f_Mh(rng.normal(size=nq), rng.normal(size=nq))
        Mn, hn = np.asarray(Mn), np.asarray(hn).ravel()
        if np.any(Mn[:, contact] != 0) or np.any(hn[contact] != 0) or np.any(robot.B[contact] != 0):
            raise ValueError("contact elimination: the wheel contact coordinates are not massless in this model")
        M_e, h_e = f_Mh(q_e, v_e)
        M_r, h_r = M_e[body, body], h_e[body]
        B_r = ca.DM(robot.B[body, :])

        # reduced constraint rows
        A_full = E["A"]
        Av_full = ca.mtimes(A_full, vf)
        Av_e = ca.substitute([Av_full], [qf, vf], [q_e, v_e])[0]
        vel: list[ca.SX] = []
        pos: list[ca.SX] = []
        pos_rows: list[int] = []
        crs: list[ReducedRows] = []
        names: list[str] = []
        # lam_r = P lam (the guess); lam = L(q) lam_r (the result)
        P = []
        nc_full = dyn.nc
        lam_parts: list = [None] * nc_full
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
                nvec, tvec = seg.normal_vec, seg.tangent_vec
                c, _ = robot.link_pose_expr(w.link)
                c = on_body(c)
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
                phi_n = ca.substitute([E["phi"][pi]], [qf], [q_e])[0]
                i_n = add(ca.jtimes(phi_n, qb, vb), phi_n, f"{cr.contact}@{cr.feature} height")
                crs.append(ReducedRows(cr.contact, cr.feature, (i_t, i_n), cr.kind, tuple(cr.rows)))
                p_t, p_n = np.zeros(nc_full), np.zeros(nc_full)
                p_t[r_t], p_n[r_n] = 1.0, 1.0
                P += [p_t, p_n]
            else:
                raise ValueError(f"contact elimination: cannot reduce a {cr.kind!r} contact")
        lr = ca.vertcat(*lr_syms) if lr_syms else ca.SX(0, 1)
        self.nc = len(vel)
        self.contact_rows = crs
        self.position_rows = pos_rows
        self.lam_names = names
        self.reduce_lam = np.array(P).reshape(self.nc, nc_full)
        Av_r = ca.vertcat(*vel) if vel else ca.SX(0, 1)
        A_r = ca.jacobian(Av_r, vb) if vel else ca.SX(0, self.nb)
        bias_r = ca.mtimes(ca.jacobian(ca.mtimes(A_r, vb), qb), vb) if vel else ca.SX(0, 1)
        phi_r = ca.vertcat(*pos) if pos else ca.SX(0, 1)
        self.expr = {"M": M_r, "h": h_r, "B": B_r, "A": A_r, "bias": bias_r, "phi": phi_r,
                     "phi_q": ca.jacobian(phi_r, qb)}

        # the full multipliers: force rows from the reduced ones, then the rows
        # of the massless coordinates (A^T lam)[phi_W, arc_W] = 0 for the other two
        A_e = ca.substitute([A_full], [qf], [q_e])[0]
        for cr, rc in zip(dyn.contact_rows, crs):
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
        lam_e = ca.vertcat(*lam_parts) if lam_parts else ca.SX(0, 1)
        self.full_lam = ca.Function("full_lam", [qb, lr], [lam_e])
        self._lr = lr
