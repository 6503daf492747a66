"""Plain, frozen records that describe a planar multibody robot.

A :class:`RobotSpec` is what a URDF file (with the trackleg extension) or a
catalog builder produces and what :class:`trackleg_gym.model.Robot` turns into
symbolic equations of motion. Everything is in SI units, in the x-y plane
(x right, y up), angles counter-clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["Link", "Joint", "Wheel", "EllipseShape", "Rod", "RobotSpec", "TRACK_MODELS"]

TRACK_MODELS = ("paper", "consistent")


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r} is not finite")
    return v


@dataclass(frozen=True)
class Link:
    """A rigid body.

    Attributes:
        name: unique link name.
        mass: mass (kg), > 0.
        inertia: rotational inertia about the centre of mass (kg m^2), > 0.
        com: centre of mass in the link frame (m).
    """

    name: str
    mass: float
    inertia: float
    com: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if not (_finite(f"link {self.name!r} mass", self.mass) > 0):
            raise ValueError(f"link {self.name!r}: mass {self.mass!r} is not accepted, need > 0 kg")
        if not (_finite(f"link {self.name!r} inertia", self.inertia) > 0):
            raise ValueError(
                f"link {self.name!r}: inertia {self.inertia!r} is not accepted, need > 0 kg m^2"
            )


@dataclass(frozen=True)
class Joint:
    """A revolute joint, axis normal to the plane.

    The child frame sits at ``origin`` in the parent frame, rotated by
    ``origin_angle + q_joint``.

    Attributes:
        name: joint (and coordinate) name.
        parent, child: link names.
        origin: joint position in the parent frame (m).
        origin_angle: fixed rotation of the child frame at q = 0 (rad).
        actuated: whether a motor drives the joint.
        effort_limit: |torque| bound (N m) for an actuated joint.
        lower, upper: joint position limits (rad); None = unlimited.
    """

    name: str
    parent: str
    child: str
    origin: tuple[float, float] = (0.0, 0.0)
    origin_angle: float = 0.0
    actuated: bool = False
    effort_limit: float = 0.0
    lower: float | None = None
    upper: float | None = None


@dataclass(frozen=True)
class Wheel:
    """A disc wheel: link ``link``'s contact shape is a circle at its origin.

    Attributes:
        name: contact name (e.g. ``"FW1"``).
        link: the wheel link.
        radius: wheel radius (m), > 0.
    """

    name: str
    link: str
    radius: float

    def __post_init__(self):
        if not (_finite(f"wheel {self.name!r} radius", self.radius) > 0):
            raise ValueError(f"wheel {self.name!r}: radius {self.radius!r} is not accepted, need > 0 m")


@dataclass(frozen=True)
class EllipseShape:
    """An elliptical rolling body or track on link ``link``, centred at its
    origin with the major axis along the link x axis.

    Attributes:
        name: contact name.
        link: the link.
        a: semi-major axis (m).
        b: semi-minor axis (m), 0 < b <= a.
        tracked: whether a circulating track runs around it (paper Sec. II-D).
        track_inertia: I_2 of eq. (14), the track's inertia for its
            circulation s (kg); tracked only.
        drive_limit: |u| bound of the track drive (N); 0 = passive track.
    """

    name: str
    link: str
    a: float
    b: float
    tracked: bool = False
    track_inertia: float = 0.0
    drive_limit: float = 0.0

    def __post_init__(self):
        a = _finite(f"ellipse {self.name!r} a", self.a)
        b = _finite(f"ellipse {self.name!r} b", self.b)
        if not (a > 0 and b > 0):
            raise ValueError(f"ellipse {self.name!r}: axes a={a!r}, b={b!r} must be > 0 m")
        if b > a:
            raise ValueError(f"ellipse {self.name!r}: b={b!r} > a={a!r}; need 0 < b <= a")
        if self.tracked and not (self.track_inertia > 0):
            raise ValueError(
                f"ellipse {self.name!r}: track_inertia {self.track_inertia!r} must be > 0 kg"
            )

    @property
    def eccentricity(self) -> float:
        return math.sqrt(max(0.0, 1.0 - (self.b / self.a) ** 2))


@dataclass(frozen=True)
class Rod:
    """Drawing and non-penetration geometry: a rod on ``link`` from ``start``
    to ``end`` (link frame, m)."""

    link: str
    start: tuple[float, float]
    end: tuple[float, float]


@dataclass(frozen=True)
class RobotSpec:
    """A planar multibody tree with a floating base.

    Attributes:
        name: robot name.
        links: all links; ``base`` is the root.
        joints: revolute joints, each connecting a parent and a child link.
        wheels, ellipses: contact shapes.
        rods: rod geometry for drawing and path constraints.
        base: the root link (floating: x, y, theta).
        base_torque_limit: > 0 adds an actuator ``"base_torque"`` acting on the
            base angle against the world (the lone wheel and the rolling
            ellipse, paper Sec. II-B/C).
        track_model: ``"paper"`` (eq. 14 as printed) or ``"consistent"``.
        terrain: default terrain as polyline points (m).
        default_mode: default contact mode, ``{contact: feature}``.
        base_angle_offset: not used by the model; kept for drawing.
        parameters: the builder's named parameters (documentation).
    """

    name: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...] = ()
    wheels: tuple[Wheel, ...] = ()
    ellipses: tuple[EllipseShape, ...] = ()
    rods: tuple[Rod, ...] = ()
    base: str = ""
    base_torque_limit: float = 0.0
    track_model: str = "paper"
    terrain: tuple[tuple[float, float], ...] = ((-1.0, 0.0), (1.0, 0.0))
    default_mode: tuple[tuple[str, str], ...] = ()
    parameters: tuple[tuple[str, float], ...] = field(default_factory=tuple)

    def __post_init__(self):
        names = [lk.name for lk in self.links]
        if len(set(names)) != len(names):
            raise ValueError(f"robot {self.name!r}: duplicate link names in {names}")
        if not self.links:
            raise ValueError(f"robot {self.name!r} has no link")
        base = self.base or names[0]
        object.__setattr__(self, "base", base)
        if base not in names:
            raise ValueError(f"robot {self.name!r}: base link {base!r} is not one of {names}")
        if self.track_model not in TRACK_MODELS:
            raise ValueError(
                f"track_model {self.track_model!r} is not accepted; use one of {TRACK_MODELS}"
            )
        children = set()
        jnames = set()
        for j in self.joints:
            if j.name in jnames:
                raise ValueError(f"robot {self.name!r}: duplicate joint name {j.name!r}")
            jnames.add(j.name)
            for role, ln in (("parent", j.parent), ("child", j.child)):
                if ln not in names:
                    raise ValueError(
                        f"joint {j.name!r} names unknown {role} link {ln!r}; known links: {names}"
                    )
            if j.child in children or j.child == base:
                raise ValueError(
                    f"joint {j.name!r}: link {j.child!r} already has a parent (cycle or second "
                    f"parent); a planar tree gives each link but the base exactly one parent"
                )
            children.add(j.child)
        # every link reachable from base (no cycles, connected)
        reach, frontier = {base}, [base]
        while frontier:
            p = frontier.pop()
            for j in self.joints:
                if j.parent == p and j.child not in reach:
                    reach.add(j.child)
                    frontier.append(j.child)
        missing = [n for n in names if n not in reach]
        if missing:
            raise ValueError(
                f"robot {self.name!r}: links {missing} are not connected to the base {base!r} "
                f"by a tree of joints (cycle or missing joint)"
            )
        cnames = [w.name for w in self.wheels] + [e.name for e in self.ellipses]
        if len(set(cnames)) != len(cnames):
            raise ValueError(f"robot {self.name!r}: duplicate contact names {cnames}")
        for c in list(self.wheels) + list(self.ellipses):
            if c.link not in names:
                raise ValueError(f"contact {c.name!r} names unknown link {c.link!r}; known: {names}")
        for r in self.rods:
            if r.link not in names:
                raise ValueError(f"rod on unknown link {r.link!r}; known: {names}")

    @property
    def params(self) -> dict[str, float]:
        return dict(self.parameters)
