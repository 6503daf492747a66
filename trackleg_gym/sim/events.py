"""Contact events: the event functions of a contact mode and what happens
when one of them crosses zero.

Every event function ``g(q, v, lam)`` is positive while the mode stays valid;
the simulator locates its zero crossing in time (root finding on re-integrated
sub-steps) and applies the event's action:

``lift-off``
    an active contact's normal force ``lam_n`` turns tensile: the contact is
    released (a free wheel's contact coordinates are frozen).
``touch-down``
    a free (or other-feature) contact's gap to a terrain feature reaches zero:
    ``g = max(gap, -e, e - L)`` for a segment of length ``L`` (``e`` the
    centre's coordinate along it, so only the segment's own extent counts),
    ``g = |c - p| - r`` for a convex vertex ``p``. The contact switches to the
    feature through a plastic impact.
``feature-change``
    a rolling wheel's contact arc leaves its segment (``g = arc`` or
    ``g = L - arc``) onto the convex vertex at that end, or a wheel pivoting on
    a convex vertex ``p`` reaches the normal of a neighbouring segment
    (``g = t_prev . (c - p)`` or ``g = -t_next . (c - p)``).
``wedge-release``, ``wedge-slide`` (internal, see :mod:`trackleg_gym.sim.wedge`)
    a wheel wedged in a concave corner leaves the second segment B (recorded
    as a ``lift-off`` from B) or the first one A (recorded as a
    ``feature-change`` to B).
``terrain-end``
    a contact runs off the modelled terrain (the first or last segment's far
    end, or an ellipse reaching a convex corner, which the model cannot
    carry): the rollout stops with a failure.

A concave corner (the foot of a ramp, a step's foot) is passed by a touch-down
on the next segment, which releases the previous one (a wheel touches only one
feature at a time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..geometry import ellipse_support
from ..model.robot import Dynamics, G

__all__ = ["EVENT_KINDS", "ContactEvent", "EventSet", "EventSpec", "build_event_set"]

EVENT_KINDS = ("lift-off", "touch-down", "feature-change")

_GAP_TOL = 1e-10  # m
_FORCE_TOL_REL = 1e-10  # x total weight, N


@dataclass(frozen=True)
class ContactEvent:
    """One recorded contact change.

    Attributes:
        time: when it happened (s).
        contact: contact name (``robot.contacts``).
        feature: the terrain feature touched (touch-down, feature-change) or
            released (lift-off).
        kind: ``"lift-off"``, ``"touch-down"`` or ``"feature-change"``.
        previous: the contact's feature before the change (None if free).
        q, v: the state just after the change (after the impact for a
            touch-down); not compared, not printed.
    """

    time: float
    contact: str
    feature: str
    kind: str
    previous: str | None = None
    q: np.ndarray | None = field(default=None, compare=False, repr=False)
    v: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class EventSpec:
    """One event function of a mode.

    Attributes:
        kind: ``"lift-off"``, ``"touch-down"``, ``"feature-change"`` or
            ``"terrain-end"``.
        contact: the contact concerned.
        feature: target feature (touch-down, feature-change), or the
            released / current feature (lift-off, terrain-end).
        tol: the event fires once ``g < -tol`` (units of ``g``: N or m).
    """

    kind: str
    contact: str
    feature: str
    tol: float


@dataclass
class EventSet:
    """The event functions and contact-force outputs of one mode.

    Attributes:
        specs: one :class:`EventSpec` per event function, in output order.
        active: active contacts in force output order.
    """

    dyn: Dynamics
    specs: list[EventSpec] = field(default_factory=list)
    active: list[str] = field(default_factory=list)
    _exprs: list = field(default_factory=list)

    @property
    def n_events(self) -> int:
        return len(self.specs)

    @property
    def n_forces(self) -> int:
        return 2 * len(self.active)

    @property
    def tolerances(self) -> np.ndarray:
        return np.array([s.tol for s in self.specs], float)

    def g(self, q, v, lam) -> ca.SX:
        """The event functions, SX in (q, v, lam)."""
        if not self._exprs:
            return ca.SX(0, 1)
        fun = ca.Function("g", list(self.dyn.robot.symbols) + [self._lam], [ca.vertcat(*self._exprs)])
        return fun(q, v, lam)

    def forces(self, q, lam) -> ca.SX:
        """(tangential, normal) force per active contact, N, SX in (q, lam)."""
        if not self._force_exprs:
            return ca.SX(0, 1)
        fun = ca.Function("f", [self.dyn.robot.symbols[0], self._lam], [ca.vertcat(*self._force_exprs)])
        return fun(q, lam)


def build_event_set(dyn: Dynamics) -> EventSet:
    """Event functions and contact-force expressions of ``dyn``'s mode."""
    robot, terrain, mode = dyn.robot, dyn.terrain, dyn.mode
    q, _ = robot.symbols
    lam = ca.SX.sym("lam", dyn.nc)
    feats = terrain.features
    segs = terrain.segments
    nseg = len(segs)
    md = mode.as_dict()
    ftol = _FORCE_TOL_REL * robot.total_mass * G
    es = EventSet(dyn)
    es._lam = lam
    es._force_exprs = []
    exprs: list = []

    def add(kind: str, contact: str, feature: str, expr, tol: float) -> None:
        es.specs.append(EventSpec(kind, contact, feature, tol))
        exprs.append(expr)

    def vertex_at_end(i: int, upper: bool) -> str | None:
        """The vertex at a segment's lower (start) or upper (end) end, or None
        for the terrain's outer ends."""
        k = i + 1 if upper else i
        return f"v{k}" if 1 <= k <= nseg - 1 else None

    def seg_extent(c, s):
        p0, t = np.asarray(s.start), s.tangent_vec
        return t[0] * (c[0] - p0[0]) + t[1] * (c[1] - p0[1])

    def seg_line_gap(c, s):
        p0, n_ = np.asarray(s.start), s.normal_vec
        return n_[0] * (c[0] - p0[0]) + n_[1] * (c[1] - p0[1])

    crs = [cr for cr in dyn.contact_rows if cr.kind != "wedge"]
    wedges = [cr for cr in dyn.contact_rows if cr.kind == "wedge"]
    rows = {cr.contact: cr for cr in crs}

    # ---- wheels
    for w in robot.wheels:
        c, _ = robot.link_pose_expr(w.link)
        f = md.get(w.name)
        excluded: set[str] = set()
        if f is not None:
            feat = feats[f]
            cr = rows[w.name]
            lx, ly = lam[cr.force_rows[0]], lam[cr.force_rows[1]]
            excluded.add(f)
            if feat.kind == "segment":
                i = feat.index
                s = segs[i]
                n_, t_ = s.normal_vec, s.tangent_vec
                es.active.append(w.name)
                es._force_exprs += [t_[0] * lx + t_[1] * ly, n_[0] * lx + n_[1] * ly]
                add("lift-off", w.name, f, n_[0] * lx + n_[1] * ly, ftol)
                arc = q[robot.index(f"arc_{w.name}")]
                for upper, gexpr in ((False, arc), (True, s.length - arc)):
                    vk = vertex_at_end(i, upper)
                    if vk is None:
                        add("terrain-end", w.name, f, gexpr, _GAP_TOL)
                    elif feats[vk].convex:
                        excluded.add(vk)
                        add("feature-change", w.name, vk, gexpr, _GAP_TOL)
                    else:  # concave: the neighbour should have been touched first
                        nb = f"seg{i + 1}" if upper else f"seg{i - 1}"
                        add("touch-down", w.name, nb, gexpr, _GAP_TOL)
            else:  # convex vertex pivot
                k = feat.index
                p = np.asarray(feat.point)
                d = c - ca.DM(p)
                nn = d / ca.norm_2(d)
                es.active.append(w.name)
                es._force_exprs += [nn[1] * lx - nn[0] * ly, nn[0] * lx + nn[1] * ly]
                add("lift-off", w.name, f, nn[0] * lx + nn[1] * ly, ftol)
                tp, tn = segs[k - 1].tangent_vec, segs[k].tangent_vec
                excluded |= {f"seg{k - 1}", f"seg{k}"}
                add("feature-change", w.name, f"seg{k - 1}", tp[0] * d[0] + tp[1] * d[1], _GAP_TOL)
                add("feature-change", w.name, f"seg{k}", -(tn[0] * d[0] + tn[1] * d[1]), _GAP_TOL)
        for name, feat in feats.items():
            if name in excluded:
                continue
            if feat.kind == "segment":
                s = feat.segment
                e = seg_extent(c, s)
                g = ca.fmax(seg_line_gap(c, s) - w.radius, ca.fmax(-e, e - s.length))
                add("touch-down", w.name, name, g, _GAP_TOL)
            elif feat.convex:
                p = feat.point
                g = ca.sqrt((c[0] - p[0]) ** 2 + (c[1] - p[1]) ** 2) - w.radius
                add("touch-down", w.name, name, g, _GAP_TOL)

    # ---- ellipses
    for el in robot.ellipses:
        c, th = robot.link_pose_expr(el.link)
        f = md.get(el.name)
        excluded = set()
        if f is not None:
            feat = feats[f]
            cr = rows[el.name]
            i = feat.index
            s = segs[i]
            es.active.append(el.name)
            es._force_exprs += [lam[cr.force_rows[0]], lam[cr.force_rows[1]]]
            add("lift-off", el.name, f, lam[cr.force_rows[1]], ftol)
            excluded.add(f)
            e = seg_extent(c, s)
            for upper, gexpr in ((False, e), (True, s.length - e)):
                vk = vertex_at_end(i, upper)
                if vk is None or feats[vk].convex:
                    add("terrain-end", el.name, f, gexpr, _GAP_TOL)
                else:
                    nb = f"seg{i + 1}" if upper else f"seg{i - 1}"
                    add("touch-down", el.name, nb, gexpr, _GAP_TOL)
        for name, feat in feats.items():
            if name in excluded or feat.kind != "segment":
                continue
            s = feat.segment
            e = seg_extent(c, s)
            gap = seg_line_gap(c, s) - ellipse_support(th, el.a, el.b, s.normal_vec)
            g = ca.fmax(gap, ca.fmax(-e, e - s.length))
            add("touch-down", el.name, name, g, _GAP_TOL)

    # a wedged wheel (sim.wedge): held in its corner, it has two events only:
    # B's normal force turning tensile (back to rolling on A) and A's (on to B)
    for cr in wedges:
        keep = [k for k, sp in enumerate(es.specs) if sp.contact != cr.contact or sp.kind == "lift-off"]
        es.specs = [es.specs[k] if es.specs[k].contact != cr.contact else
                    EventSpec("wedge-slide", cr.contact, cr.feature, es.specs[k].tol) for k in keep]
        exprs = [exprs[k] for k in keep]
        es.specs.append(EventSpec("wedge-release", cr.contact, cr.feature, ftol))
        exprs.append(lam[cr.rows[0]])
    es._exprs = exprs
    # active contacts in robot.contacts order (dyn.contact_rows order)
    order = [cr.contact for cr in crs]
    assert es.active == order or sorted(es.active) == sorted(order)
    if es.active != order:  # reorder force expressions to contact_rows order
        pairs = {c: es._force_exprs[2 * k : 2 * k + 2] for k, c in enumerate(es.active)}
        es.active = order
        es._force_exprs = [x for c in order for x in pairs[c]]
    return es
