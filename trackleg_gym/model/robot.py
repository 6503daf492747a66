"""Symbolic planar multibody robot: Lagrangian equations of motion and
contact constraints, derived once with CasADi SX (paper Sec. II).

Coordinates ``q`` (see :attr:`Robot.coordinates`), in this order:

1. the floating base pose: ``x, y, theta`` of the base link frame; if the base
   link is a tracked ellipse, ``beta, y, theta`` with the centre at
   ``x = beta - s`` (paper eq. 14);
2. one track circulation ``s`` per tracked ellipse (m);
3. one relative angle per revolute joint (rad);
4. two contact coordinates per wheel: the body-frame contact angle
   ``phi_<wheel>`` (rad) and the terrain arc length ``arc_<wheel>`` (m) of
   eq. (4).

Equations of motion (eq. 1-3)::

    M(q) qdd + h(q, v) = B u + A(q)^T lam,      A(q) qdd + Adot(q, v) v = 0

The wheel contact coordinates carry no inertia (as in the paper's eq. 5), so
``M`` is singular in their directions; the KKT matrix is regular because every
contact mode constrains them (rolling on a segment by eq. 4, pivoting on a
vertex, or frozen when the wheel is in the air). ``M`` is positive definite on
the null space of ``A``.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from ..geometry import Circle, rot, sigma
from ..terrain import Terrain
from .spec import EllipseShape, RobotSpec, Wheel

__all__ = ["Robot", "Mode", "Dynamics", "ContactRows", "G", "DYNAMICS_KEPT"]

G = 9.81  # m/s^2

DYNAMICS_KEPT = 16
"""Most recently used :class:`Dynamics` a robot keeps alive by itself. Beyond
those, a robot remembers a contact mode's Dynamics only while something else
holds it (a simulator's compiled mode step, a planner's transcription): a long
simulation visits ever more contact modes, and each Dynamics holds its
symbolic expressions and CasADi functions; one no longer held is freed and
derived again if its mode comes back."""


@dataclass(frozen=True)
class Mode:
    """A contact mode: which contact touches which terrain feature.

    Attributes:
        contacts: ``((contact_name, feature_name), ...)`` for the contacts in
            touch, in the robot's contact order; contacts not listed are free.
    """

    contacts: tuple[tuple[str, str], ...] = ()

    def __str__(self) -> str:
        return ",".join(f"{c}@{f}" for c, f in self.contacts) or "flight"

    def as_dict(self) -> dict[str, str]:
        return dict(self.contacts)

    def feature_of(self, contact: str) -> str | None:
        return self.as_dict().get(contact)


@dataclass(frozen=True)
class ContactRows:
    """Where one active contact's rows sit in ``A``/``lam``.

    Attributes:
        contact: contact name.
        feature: terrain feature name.
        rows: indices of all its rows in ``A``.
        force_rows: the two rows whose multipliers give the contact force.
        kind: ``"wheel_segment"``, ``"wheel_vertex"`` or ``"ellipse_segment"``.
    """

    contact: str
    feature: str
    rows: tuple[int, ...]
    force_rows: tuple[int, int]
    kind: str


class Robot:
    """A planar multibody robot built from a :class:`RobotSpec`.

    Attributes:
        spec: the description it was built from.
        name: robot name.
        coordinates: names of q (and of v = dq/dt).
        actuators: names of u, in order.
        parameters: the named parameters of the robot (dict).
        terrain: default :class:`~trackleg_gym.terrain.Terrain`.
    """

    def __init__(self, spec: RobotSpec, default_q: Mapping[str, float] | None = None):
        self.spec = spec
        self.name = spec.name
        self.terrain = Terrain(spec.terrain, f"{spec.name}-terrain")
        self._default_q = dict(default_q or {})
        self._links = {lk.name: lk for lk in spec.links}
        # (mode, terrain) -> Dynamics: every one alive, whoever holds it (so one
        # mode has one Dynamics), and the DYNAMICS_KEPT most recently used held here
        self._dyn_cache: weakref.WeakValueDictionary[tuple[str, Terrain], Dynamics] = weakref.WeakValueDictionary()
        self._dyn_kept: OrderedDict[tuple[str, Terrain], Dynamics] = OrderedDict()
        self._build()

    # ----------------------------------------------------------------- building
    def _build(self) -> None:
        spec = self.spec
        base_track = next((e for e in spec.ellipses if e.link == spec.base and e.tracked), None)
        names = ["beta" if base_track else "x", "y", "theta"]
        tracked = [e for e in spec.ellipses if e.tracked]
        self.tracks: list[EllipseShape] = tracked
        track_names = ["s"] if len(tracked) == 1 else [f"s_{e.name}" for e in tracked]
        names += track_names
        names += [j.name for j in spec.joints]
        self.wheels: list[Wheel] = list(spec.wheels)
        self.ellipses: list[EllipseShape] = list(spec.ellipses)
        for w in self.wheels:
            names += [f"phi_{w.name}", f"arc_{w.name}"]
        self.coordinates: list[str] = names
        n = len(names)
        self.nq = n
        self._idx = {nm: i for i, nm in enumerate(names)}
        q = ca.SX.sym("q", n)
        v = ca.SX.sym("v", n)
        self._q, self._v = q, v
        self._track_index = {e.name: self._idx[tn] for e, tn in zip(tracked, track_names)}

        # --- forward kinematics of link frames
        pose: dict[str, tuple[Any, Any]] = {}
        bx = q[0] - (q[self._track_index[base_track.name]] if base_track else 0)
        pose[spec.base] = (ca.vertcat(bx, q[1]), q[2])
        pending = list(spec.joints)
        while pending:
            for j in list(pending):
                if j.parent in pose:
                    p, th = pose[j.parent]
                    pj = p + ca.mtimes(rot(th), ca.DM(j.origin))
                    pose[j.child] = (pj, th + j.origin_angle + q[self._idx[j.name]])
                    pending.remove(j)
        self._pose = pose
        com = {}
        for ln, lk in self._links.items():
            p, th = pose[ln]
            com[ln] = p + ca.mtimes(rot(th), ca.DM(lk.com))
        self._com = com

        # --- Lagrangian (eq. 1, 5, 14)
        T = 0
        V = 0
        track_links = {e.link: e for e in tracked}
        for ln, lk in self._links.items():
            vc = ca.jtimes(com[ln], q, v)
            w = ca.jtimes(pose[ln][1], q, v)
            if ln in track_links and spec.track_model == "paper":
                # eq. (14): the body's translational energy uses beta_dot, the
                # rolling velocity, i.e. the centre velocity plus the track speed.
                sd = v[self._track_index[track_links[ln].name]]
                vc = vc + ca.vertcat(sd, 0)
            T += 0.5 * lk.mass * ca.dot(vc, vc) + 0.5 * lk.inertia * w**2
            V += lk.mass * G * com[ln][1]
        for e in tracked:
            T += 0.5 * e.track_inertia * v[self._track_index[e.name]] ** 2
        self._T, self._V = T, V
        M = ca.hessian(T, v)[0]
        M = ca.simplify(M) if n <= 6 else M
        Mv = ca.mtimes(M, v)
        h = ca.mtimes(ca.jacobian(Mv, q), v) - ca.gradient(T, q) + ca.gradient(V, q)
        self._M, self._h = M, h

        # --- actuators and the input map B
        cols, act, limits = [], [], []
        if spec.base_torque_limit > 0:
            col = np.zeros(n)
            col[2] = 1.0
            cols.append(col)
            act.append("torque")
            limits.append(spec.base_torque_limit)
        self._theta_fun = {}
        for e in tracked:
            if e.drive_limit > 0:
                # paper eq. (18): +u on s, -u on the ellipse body's angle
                dth = ca.Function("dth", [q], [ca.jacobian(pose[e.link][1], q)])(np.zeros(n))
                col = np.zeros(n)
                col[self._track_index[e.name]] = 1.0
                col -= np.asarray(dth).ravel()
                cols.append(col)
                act.append("track" if len(tracked) == 1 else f"track_{e.name}")
                limits.append(e.drive_limit)
        for j in spec.joints:
            if j.actuated:
                col = np.zeros(n)
                col[self._idx[j.name]] = 1.0
                cols.append(col)
                act.append(j.name)
                limits.append(j.effort_limit)
        self.actuators: list[str] = act
        self.nu = len(act)
        self.B = np.array(cols).T if cols else np.zeros((n, 0))
        self.effort_limits = np.array(limits, float)

        # joint limits as coordinate bounds
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        for j in spec.joints:
            i = self._idx[j.name]
            if j.lower is not None:
                lo[i] = j.lower
            if j.upper is not None:
                hi[i] = j.upper
        self.q_lower, self.q_upper = lo, hi

        self._fun_kin = ca.Function(
            "kin",
            [q],
            [ca.horzcat(*[ca.vertcat(pose[ln][0], pose[ln][1]) for ln in self._links])],
        )
        self._fun_energy = ca.Function("energy", [q, v], [T + V, T, V])
        self._fun_com = ca.Function(
            "com",
            [q],
            [sum(self._links[ln].mass * com[ln] for ln in self._links) / self.total_mass],
        )

    # ----------------------------------------------------------------- queries
    @property
    def parameters(self) -> dict[str, float]:
        return self.spec.params

    @property
    def total_mass(self) -> float:
        return float(sum(lk.mass for lk in self.spec.links))

    @property
    def contacts(self) -> list[str]:
        return [w.name for w in self.wheels] + [e.name for e in self.ellipses]

    def index(self, coordinate: str) -> int:
        """Index of a coordinate name in q."""
        if coordinate not in self._idx:
            raise ValueError(f"{self.name}: unknown coordinate {coordinate!r}; known: {self.coordinates}")
        return self._idx[coordinate]

    @property
    def symbols(self) -> tuple[ca.SX, ca.SX]:
        """The SX symbols (q, v) in which every expression here is written."""
        return self._q, self._v

    def link_pose_expr(self, link: str) -> tuple[ca.SX, ca.SX]:
        """Symbolic (origin position (2,), angle) of a link frame in the world."""
        if link not in self._pose:
            raise ValueError(f"{self.name}: unknown link {link!r}; known: {list(self._pose)}")
        return self._pose[link]

    def com_expr(self, link: str | None = None) -> ca.SX:
        """Symbolic centre of mass of a link, or of the whole robot."""
        if link is None:
            return sum(self._links[ln].mass * self._com[ln] for ln in self._links) / self.total_mass
        return self._com[link]

    def point_expr(self, link: str, point=(0.0, 0.0)) -> ca.SX:
        """World position of a point fixed in a link frame."""
        p, th = self.link_pose_expr(link)
        return p + ca.mtimes(rot(th), ca.DM(point))

    def link_poses(self, q) -> dict[str, tuple[np.ndarray, float]]:
        """Numeric world pose (origin, angle) of every link frame (:meth:`link_pose_array`
        of one configuration)."""
        K = self.link_pose_array(np.asarray(q, float).reshape(1, -1))[0]
        return {ln: (K[:2, i].copy(), float(K[2, i])) for i, ln in enumerate(self._links)}

    @property
    def link_names(self) -> tuple[str, ...]:
        """The links in the order of :meth:`link_pose_array`'s last axis."""
        return tuple(self._links)

    def link_pose_array(self, Q) -> np.ndarray:
        """World poses of every link frame at N configurations in one call of
        the kinematics function (what :meth:`link_poses` gives one at a
        time): shape (N, 3, links), ``[x, y, angle]`` per link in the order
        of :attr:`link_names`.

        Raises:
            ValueError: ``Q`` not of shape (N, nq).
        """
        Q = np.asarray(Q, float)
        if Q.ndim != 2 or Q.shape[1] != self.nq or Q.shape[0] == 0:
            raise ValueError(f"link_pose_array: Q has shape {Q.shape}; expected (N, {self.nq}) with N >= 1")
        L = len(self._links)
        K = np.asarray(self._fun_kin(Q.T))  # (3, L * N): the function evaluated column block by block
        return K.reshape(3, Q.shape[0], L).transpose(1, 0, 2)

    def com(self, q) -> np.ndarray:
        return np.asarray(self._fun_com(np.asarray(q, float))).ravel()

    def energy_expr(self) -> tuple[ca.SX, ca.SX]:
        """(kinetic, potential) energy as SX in (q, v), J."""
        return self._T, self._V

    # ------------------------------------------------------------------- modes
    def default_mode(self) -> Mode:
        return self.mode(dict(self.spec.default_mode))

    def mode(self, mode: Mode | Mapping[str, str | None] | str | None = None, terrain: Terrain | None = None) -> Mode:
        """Normalize a contact mode: a :class:`Mode`, a dict ``{contact:
        feature}``, a string ``"W1@seg0,W2@seg1"`` (``"flight"`` = none), or
        None for the robot's default mode."""
        terrain = terrain or self.terrain
        if mode is None:
            return self.default_mode() if self.spec.default_mode else Mode(())
        if isinstance(mode, Mode):
            d = mode.as_dict()
        elif isinstance(mode, str):
            d = {}
            if mode.strip() not in ("", "flight"):
                for part in mode.split(","):
                    if "@" not in part:
                        raise ValueError(
                            f"mode {mode!r}: part {part!r} is not 'contact@feature' "
                            f"(contacts {self.contacts}, features {sorted(terrain.features)})"
                        )
                    c, f = part.split("@", 1)
                    d[c.strip()] = f.strip()
        elif isinstance(mode, Mapping):
            d = {c: f for c, f in mode.items() if f is not None}
        else:
            raise TypeError(f"mode {mode!r}: expected Mode, dict, str or None")
        feats = terrain.features
        for c, f in d.items():
            if c not in self.contacts:
                raise ValueError(f"mode {mode!r}: unknown contact {c!r}; contacts: {self.contacts}")
            if f not in feats:
                raise ValueError(
                    f"mode {mode!r}: unknown terrain feature {f!r}; features: {sorted(feats)}"
                )
            if feats[f].kind == "vertex":
                if c not in [w.name for w in self.wheels]:
                    raise ValueError(f"mode {mode!r}: only a wheel can touch vertex {f!r}")
                if not feats[f].convex:
                    raise ValueError(
                        f"mode {mode!r}: vertex {f!r} is concave; touch its two segments instead"
                    )
        return Mode(tuple((c, d[c]) for c in self.contacts if c in d))

    def dynamics(self, mode: Mode | Mapping | str | None = None, terrain: Terrain | None = None) -> Dynamics:
        """Equations of motion in a contact mode (cached: the same object while
        it is in use, see :data:`DYNAMICS_KEPT`)."""
        terrain = terrain or self.terrain
        m = self.mode(mode, terrain)
        key = (str(m), terrain)
        dyn = self._dyn_cache.get(key)
        if dyn is None:
            dyn = self._dyn_cache[key] = Dynamics(self, m, terrain)
        kept = self._dyn_kept
        kept[key] = dyn
        kept.move_to_end(key)
        while len(kept) > DYNAMICS_KEPT:
            kept.popitem(last=False)
        return dyn

    # ----------------------------------------------------------------- states
    def default_state(self, mode=None) -> tuple[np.ndarray, np.ndarray]:
        """A consistent state at rest in ``mode`` (default mode if None)."""
        dyn = self.dynamics(mode)
        q = np.zeros(self.nq)
        for k, val in self._default_q.items():
            q[self.index(k)] = val
        q = dyn.init_contact_coordinates(q)
        q, v = dyn.project(q, np.zeros(self.nq))
        return q, v

    def __reduce__(self):
        # a Robot is its spec (plain data) and default pose: pickling sends
        # those and the receiver derives the CasADi model again (SX
        # expressions do not pickle), so results, tasks and envs that hold a
        # robot go through pickle, multiprocessing and SubprocVecEnv
        return (Robot, (self.spec, dict(self._default_q)))

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, coordinates={self.coordinates}, actuators={self.actuators})"
        )


class Dynamics:
    """The equations of motion of a :class:`Robot` in one contact mode.

    The symbolic expressions (SX in ``robot.symbols``) are in :attr:`expr`;
    compiled :class:`casadi.Function` objects are built once and shared by the
    simulator and the planner.

    Attributes:
        robot, mode, terrain: what it describes.
        nc: number of constraint rows (= len(lam)).
        contact_rows: per active contact, where its rows sit.
        position_rows: rows of A that are gradients of closed-form position
            constraints ``phi(q) = 0`` (in the order of :meth:`phi`).
    """

    def __init__(self, robot: Robot, mode: Mode, terrain: Terrain):
        self.robot, self.mode, self.terrain = robot, mode, terrain
        q, v = robot.symbols
        n = robot.nq
        rows_vel: list[ca.SX] = []  # each a scalar expression linear in v (A v)
        pos: list[ca.SX] = []
        pos_rows: list[int] = []
        crow: list[ContactRows] = []
        feats = terrain.features
        md = mode.as_dict()

        def add_vel(expr) -> int:
            rows_vel.append(expr)
            return len(rows_vel) - 1

        def add_pos(expr) -> int:
            pos.append(expr)
            r = add_vel(ca.jtimes(expr, q, v))
            pos_rows.append(r)
            return r

        for w in robot.wheels:
            iphi, iarc = robot.index(f"phi_{w.name}"), robot.index(f"arc_{w.name}")
            c, th = robot.link_pose_expr(w.link)
            circ = Circle(w.radius)
            f = md.get(w.name)
            if f is None:
                add_vel(v[iphi])
                add_vel(v[iarc])
                continue
            feat = feats[f]
            if feat.kind == "segment":
                seg = feat.segment
                r_arc = add_vel(w.radius * v[iphi] - v[iarc])  # eq. 4, arc lengths (velocity form)
                R = rot(th)
                t1 = ca.mtimes(R, circ.tangent(q[iphi]))
                t2 = seg.tangent(q[iarc])
                r_tan = add_pos(t1[0] * t2[1] - t1[1] * t2[0])  # eq. 4, tangents aligned
                gap = c + ca.mtimes(R, circ.point(q[iphi])) - seg.point(q[iarc])
                rx = add_pos(gap[0])  # eq. 4, points coincide
                ry = add_pos(gap[1])
                crow.append(ContactRows(w.name, f, (r_arc, r_tan, rx, ry), (rx, ry), "wheel_segment"))
            else:
                r1 = add_vel(v[iphi])  # pivot: the contact material point stays
                r2 = add_vel(v[iarc])
                gap = c + ca.mtimes(rot(th), circ.point(q[iphi])) - ca.DM(feat.point)
                rx = add_pos(gap[0])
                ry = add_pos(gap[1])
                crow.append(ContactRows(w.name, f, (r1, r2, rx, ry), (rx, ry), "wheel_vertex"))

        for e in robot.ellipses:
            f = md.get(e.name)
            if f is None:
                continue
            feat = feats[f]
            if feat.kind != "segment":
                raise ValueError(f"ellipse {e.name!r} can only touch a segment, not {f!r}")
            seg = feat.segment
            c, th = robot.link_pose_expr(e.link)
            psi = th - seg.angle
            tvec, nvec = seg.tangent_vec, seg.normal_vec
            cd = ca.jtimes(c, q, v)
            thd = ca.jtimes(th, q, v)
            vt = tvec[0] * cd[0] + tvec[1] * cd[1] + sigma(psi, e.a, e.b) * thd  # eq. 10 / 15
            if e.tracked:
                vt = vt + v[robot._track_index[e.name]]
            r_t = add_vel(vt)
            height = nvec[0] * (c[0] - seg.start[0]) + nvec[1] * (c[1] - seg.start[1])
            r_n = add_pos(height - sigma(psi, e.a, e.b))  # closed form of eq. 10's 2nd row
            crow.append(ContactRows(e.name, f, (r_t, r_n), (r_t, r_n), "ellipse_segment"))

        self.nc = len(rows_vel)
        Av = ca.vertcat(*rows_vel) if rows_vel else ca.SX(0, 1)
        A = ca.jacobian(Av, v) if rows_vel else ca.SX(0, n)
        bias = ca.mtimes(ca.jacobian(ca.mtimes(A, v), q), v) if rows_vel else ca.SX(0, 1)
        phi = ca.vertcat(*pos) if pos else ca.SX(0, 1)
        self.contact_rows = crow
        self.position_rows = pos_rows
        T, V = robot.energy_expr()
        self.expr = {
            "M": robot._M,
            "h": robot._h,
            "B": ca.DM(robot.B),
            "A": A,
            "bias": bias,
            "phi": phi,
            "phi_q": ca.jacobian(phi, q),
            "T": T,
            "V": V,
        }
        # contact frames (tangent, normal) per active contact, world frame
        frames = []
        for cr in crow:
            feat = feats[cr.feature]
            if feat.kind == "segment":
                t_, n_ = feat.segment.tangent_vec, feat.segment.normal_vec
                frames.append(ca.DM([[t_[0], n_[0]], [t_[1], n_[1]]]))
            else:
                w = next(w for w in robot.wheels if w.name == cr.contact)
                c, _ = robot.link_pose_expr(w.link)
                d = c - ca.DM(feat.point)
                nn = d / ca.norm_2(d)
                frames.append(ca.horzcat(ca.vertcat(nn[1], -nn[0]), nn))
        self._frames = ca.horzcat(*frames) if frames else ca.DM(2, 0)

    # -------------------------------------------------------------- evaluation
    # The numeric functions are made on first use: the simulator compiles its
    # own steps from ``expr`` and never calls them, and each one holds a copy of
    # the (large) M and h algorithm, two thirds of a Dynamics' memory.
    @cached_property
    def _f_eom(self) -> ca.Function:
        q, v = self.robot.symbols
        e = self.expr
        return ca.Function("eom", [q, v], [e["M"], e["h"], e["A"], e["bias"]])

    @cached_property
    def _f_phi(self) -> ca.Function:
        return ca.Function("phi", [self.robot.symbols[0]], [self.expr["phi"], self.expr["phi_q"]])

    @cached_property
    def _f_A(self) -> ca.Function:
        return ca.Function("A", [self.robot.symbols[0]], [self.expr["A"]])

    @cached_property
    def _f_frames(self) -> ca.Function:
        return ca.Function("frames", [self.robot.symbols[0]], [self._frames])

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        """Compiled functions: ``eom(q, v) -> (M, h, A, bias)``, ``phi(q) ->
        (phi, phi_q)``, ``energy(q, v) -> (E, T, V)``."""
        return {"eom": self._f_eom, "phi": self._f_phi, "energy": self.robot._fun_energy}

    def _check(self, name: str, x, size: int) -> np.ndarray:
        a = np.asarray(x, float).reshape(-1)
        if a.size != size:
            raise ValueError(f"{name} has {a.size} entries; {self.robot.name} needs {size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} = {a} is not finite")
        return a

    def matrices(self, q, v):
        """Numeric (M, h, B, A, bias) at (q, v)."""
        q = self._check("q", q, self.robot.nq)
        v = self._check("v", v, self.robot.nq)
        M, h, A, b = self._f_eom(q, v)
        return (np.asarray(M), np.asarray(h).ravel(), self.robot.B, np.asarray(A).reshape(self.nc, self.robot.nq),
                np.asarray(b).ravel())

    def kkt(self, q, v, u):
        """Solve the KKT system; returns (qdd, lam)."""
        u = self._check("u", u, self.robot.nu)
        M, h, B, A, b = self.matrices(q, v)
        n, m = self.robot.nq, self.nc
        K = np.zeros((n + m, n + m))
        K[:n, :n] = M
        K[:n, n:] = -A.T
        K[n:, :n] = A
        rhs = np.concatenate([B @ u - h, -b])
        sol = np.linalg.solve(K, rhs)
        return sol[:n], sol[n:]

    def forward(self, q, v, u) -> tuple[np.ndarray, np.ndarray]:
        """Forward dynamics: (qdd, lam) with M qdd + h = B u + A^T lam and
        A qdd + Adot v = 0. u in N or N m, ordered as ``robot.actuators``."""
        return self.kkt(q, v, u)

    def energy(self, q, v) -> float:
        """Kinetic plus potential energy (J)."""
        E, _, _ = self.robot._fun_energy(np.asarray(q, float), np.asarray(v, float))
        return float(E)

    def phi(self, q) -> np.ndarray:
        """Closed-form position constraints (should be 0)."""
        return np.asarray(self._f_phi(np.asarray(q, float))[0]).ravel()

    def A(self, q) -> np.ndarray:
        return np.asarray(self._f_A(np.asarray(q, float))).reshape(self.nc, self.robot.nq)

    def contact_forces(self, q, lam) -> dict[str, tuple[float, float]]:
        """Contact force on each active contact as (tangential, normal), N,
        in the contact frame (tangent along the terrain, normal out of it)."""
        lam = np.asarray(lam, float).ravel()
        F = np.asarray(self._f_frames(np.asarray(q, float)))
        out = {}
        for k, cr in enumerate(self.contact_rows):
            if cr.kind == "ellipse_segment":
                out[cr.contact] = (float(lam[cr.force_rows[0]]), float(lam[cr.force_rows[1]]))
            else:
                f = lam[list(cr.force_rows)]
                t_, n_ = F[:, 2 * k], F[:, 2 * k + 1]
                out[cr.contact] = (float(f @ t_), float(f @ n_))
        return out

    def init_contact_coordinates(self, q) -> np.ndarray:
        """Set each wheel's contact coordinates (phi, arc) from the wheel pose:
        the point of the wheel nearest its feature in this mode (keeps them
        for free wheels)."""
        q = np.array(q, float)
        r = self.robot
        md = self.mode.as_dict()
        poses = r.link_poses(q)
        for w in r.wheels:
            f = md.get(w.name)
            if f is None:
                continue
            c, th = poses[w.link]
            feat = self.terrain.features[f]
            if feat.kind == "segment":
                nvec, tvec = feat.segment.normal_vec, feat.segment.tangent_vec
                q[r.index(f"phi_{w.name}")] = math.atan2(-nvec[1], -nvec[0]) - th
                q[r.index(f"arc_{w.name}")] = float(tvec @ (c - np.asarray(feat.segment.start)))
            else:
                d = np.asarray(feat.point) - c
                q[r.index(f"phi_{w.name}")] = math.atan2(d[1], d[0]) - th
        return q

    def project(self, q, v, tol: float = 1e-12, max_iter: int = 50, fixed: tuple[int, ...] = ()):
        """Project (q, v) onto phi(q) = 0 (Gauss-Newton, minimum norm step)
        and A(q) v = 0 (Euclidean projection). Coordinates in ``fixed`` are
        not moved. Raises ValueError if it does not converge."""
        q = np.array(q, float)
        v = np.array(v, float)
        free = np.ones(self.robot.nq, bool)
        free[list(fixed)] = False
        for _ in range(max_iter):
            ph, J = self._f_phi(q)
            ph = np.asarray(ph).ravel()
            if ph.size == 0 or np.max(np.abs(ph)) < tol:
                break
            J = np.asarray(J).reshape(ph.size, -1)[:, free]
            dq = np.linalg.lstsq(J, -ph, rcond=None)[0]
            q[free] += dq
        else:
            raise ValueError(
                f"could not project q onto the constraints of mode {self.mode}: |phi| = "
                f"{np.max(np.abs(ph)):.3e}"
            )
        if self.nc:
            A = self.A(q)
            v = v - np.linalg.lstsq(A, A @ v, rcond=None)[0]
        return q, v

