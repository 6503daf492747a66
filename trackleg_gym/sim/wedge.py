"""A wheel or an ellipse wedged in a concave corner (the foot of a ramp or of a step face).

The model's contact modes let a wheel touch one terrain feature at a time. A
wheel pressed into a concave corner touches two segments, A and B, at once; if
the simulator only switched between "rolling on A" and "rolling on B", every
switch would push the wheel into the other segment and the contact would
chatter forever (a Zeno sequence of touch-downs).

:class:`WedgeDynamics` is the mode "rolling on A (no-slip, eq. 4) plus a
frictionless normal contact with B": one extra holonomic row, the wheel
centre's distance to B's line equal to the radius (for an ellipse: to its
support depth along B's normal, the touch-down gap of
:mod:`trackleg_gym.sim.events`). With the no-slip contact on
A the wheel cannot roll, so it is held in the corner; B's tangential force is
left out, which keeps the wedge statically determinate. The simulator enters it
when a wheel rolling on A touches B through a plastic impact that leaves A's
normal impulse compressive (otherwise A is released, as for the foot of a ramp
reached at speed; another contact whose impulse comes out tensile lifts off and
the wedge is entered without it, the impact's active set), and leaves it when
B's normal force turns tensile (back to
rolling on A) or A's does (the wheel goes on rolling on B). The state keeps the
mode "contact@A": a wedge is re-entered, without an impulse and without an
event record, at the start of each control step while the wheel stays pressed
into the corner.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..geometry import ellipse_support
from ..model.robot import ContactRows, Dynamics

__all__ = ["WedgeDynamics", "concave_neighbours"]


def concave_neighbours(terrain, feature_a: str, feature_b: str) -> bool:
    """Whether two segment features meet at a concave vertex."""
    feats = terrain.features
    fa, fb = feats.get(feature_a), feats.get(feature_b)
    if fa is None or fb is None or fa.kind != "segment" or fb.kind != "segment":
        return False
    if abs(fa.index - fb.index) != 1:
        return False
    v = feats.get(f"v{max(fa.index, fb.index)}")
    return v is not None and v.kind == "vertex" and not v.convex


class WedgeDynamics:
    """``base``'s mode plus a frictionless normal contact of wheel or ellipse ``contact``
    with segment ``feature`` (module docstring). Duck-types the parts of
    :class:`~trackleg_gym.model.robot.Dynamics` the simulator uses.

    Attributes:
        base: the dynamics of the mode with ``contact`` rolling on segment A.
        wedge_contact, wedge_feature: the wheel and the second segment B.
        wedge_row: the extra row's index in ``A`` / ``lam``.
    """

    def __init__(self, base: Dynamics, contact: str, feature: str):
        self.base = base
        self.robot, self.mode, self.terrain = base.robot, base.mode, base.terrain
        self.wedge_contact, self.wedge_feature = contact, feature
        r = self.robot
        q, v = r.symbols
        seg = self.terrain.features[feature].segment
        nv = seg.normal_vec
        w = next((w for w in r.wheels if w.name == contact), None)
        if w is not None:
            c, _ = r.link_pose_expr(w.link)
            depth = w.radius
        else:
            el = next((e for e in r.ellipses if e.name == contact), None)
            if el is None:
                raise ValueError(f"contact {contact!r} is neither a wheel nor an ellipse of {r.name!r}; "
                                 f"contacts: {r.contacts}")
            c, th = r.link_pose_expr(el.link)
            depth = ellipse_support(th, el.a, el.b, nv)  # the ellipse's reach below its centre along -n
        g = nv[0] * (c[0] - seg.start[0]) + nv[1] * (c[1] - seg.start[1]) - depth
        gd = ca.jtimes(g, q, v)
        e = base.expr
        k = base.nc
        A = ca.vertcat(e["A"], ca.jacobian(gd, v))
        bias = ca.vertcat(e["bias"], ca.jtimes(gd, q, v))
        phi = ca.vertcat(e["phi"], g)
        self.expr = dict(e, A=A, bias=bias, phi=phi, phi_q=ca.jacobian(phi, q))
        self.nc = k + 1
        self.wedge_row = k
        self.contact_rows = list(base.contact_rows) + [ContactRows(contact, feature, (k,), (k, k), "wedge")]
        self.position_rows = list(base.position_rows) + [k]
        self._f_eom = ca.Function("eom", [q, v], [e["M"], e["h"], A, bias])
        self._f_phi = ca.Function("phi", [q], [phi, self.expr["phi_q"]])
        self._f_A = ca.Function("A", [q], [A])

    def __repr__(self) -> str:
        return f"WedgeDynamics({self.mode}, {self.wedge_contact} also on {self.wedge_feature})"

    # numeric helpers, as Dynamics
    def matrices(self, q, v):
        M, h, A, b = self._f_eom(np.asarray(q, float), np.asarray(v, float))
        return (np.asarray(M), np.asarray(h).ravel(), self.robot.B, np.asarray(A).reshape(self.nc, -1),
                np.asarray(b).ravel())

    def phi(self, q) -> np.ndarray:
        return np.asarray(self._f_phi(np.asarray(q, float))[0]).ravel()

    def A(self, q) -> np.ndarray:
        return np.asarray(self._f_A(np.asarray(q, float))).reshape(self.nc, -1)

    def contact_forces(self, q, lam) -> dict[str, tuple[float, float]]:
        """The base mode's contact forces (the wedge row's normal force is
        ``lam[wedge_row]``)."""
        return self.base.contact_forces(q, np.asarray(lam, float)[: self.base.nc])

    def init_contact_coordinates(self, q) -> np.ndarray:
        return self.base.init_contact_coordinates(q)

    def project(self, q, v, tol: float = 1e-12, max_iter: int = 50, fixed=()):
        q = np.array(q, float)
        v = np.array(v, float)
        for _ in range(max_iter):
            ph, J = self._f_phi(q)
            ph = np.asarray(ph).ravel()
            if np.max(np.abs(ph)) < tol:
                break
            J = np.asarray(J).reshape(ph.size, -1)
            q += np.linalg.lstsq(J, -ph, rcond=None)[0]
        else:
            raise ValueError(f"could not project q onto the wedge {self}: |phi| = {np.max(np.abs(ph)):.3e}")
        A = self.A(q)
        return q, v - np.linalg.lstsq(A, A @ v, rcond=None)[0]
