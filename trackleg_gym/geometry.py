"""Planar curves used by the contact models: circle, ellipse, line segment.

Every function here works on numbers and on CasADi symbols alike (it only uses
``casadi`` elementwise operations), so the same code builds the symbolic model
and evaluates it numerically.

Curve conventions (paper Sec. II-B): a *body* curve (wheel, ellipse) is
parametrized counter-clockwise in its body frame, so its outward normal lies to
the right of its tangent; a *terrain* curve is parametrized left to right, so
its outward normal (up, out of the ground) lies to the left of its tangent. At a
no-slip contact the two unit tangents coincide and the arc lengths advance
together.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = [
    "Circle",
    "Ellipse",
    "Segment",
    "rot",
    "sigma",
    "mu",
    "dmu",
    "ellipse_support",
]


def rot(theta):
    """2x2 rotation matrix R(theta) (body to world), numeric or symbolic."""
    c, s = ca.cos(theta), ca.sin(theta)
    if isinstance(theta, (ca.SX, ca.MX)):
        return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))
    return np.array([[float(c), -float(s)], [float(s), float(c)]])


def sigma(theta, a: float, b: float):
    """Height of an ellipse centre above flat ground, eq. (6).

    sigma(theta) = sqrt(a^2 sin^2 theta + b^2 cos^2 theta), with the major axis
    horizontal at theta = 0.
    """
    return ca.sqrt(a**2 * ca.sin(theta) ** 2 + b**2 * ca.cos(theta) ** 2)


def mu(theta, a: float, b: float):
    """eq. (7): mu = (a^2 - b^2) sin cos / sigma, which equals d sigma / d theta."""
    return (a**2 - b**2) * ca.sin(theta) * ca.cos(theta) / sigma(theta, a, b)


def dmu(theta, a: float, b: float):
    """d mu / d theta = d^2 sigma / d theta^2 (closed form)."""
    s = sigma(theta, a, b)
    k = a**2 - b**2
    return (k * ca.cos(2 * theta) - mu(theta, a, b) ** 2) / s


def ellipse_support(theta, a: float, b: float, normal):
    """Distance from an ellipse centre to its supporting line with unit normal.

    For an ellipse with semi-axes (a, b) whose major axis points along
    (cos theta, sin theta), returns max over the ellipse of (p - c) . (-n), the
    depth the ellipse reaches below its centre along -n. On flat ground
    (n = (0, 1)) this is sigma(theta).
    """
    nx, ny = normal[0], normal[1]
    e1 = nx * ca.cos(theta) + ny * ca.sin(theta)
    e2 = -nx * ca.sin(theta) + ny * ca.cos(theta)
    return ca.sqrt(a**2 * e1**2 + b**2 * e2**2)


@dataclass(frozen=True)
class Circle:
    """A circle of radius ``radius`` (m) about its body-frame origin.

    Parametrized by the body-frame contact angle ``phi`` (rad), CCW.
    """

    radius: float

    def point(self, phi):
        """Body-frame point alpha_1(phi) (m)."""
        return ca.vertcat(self.radius * ca.cos(phi), self.radius * ca.sin(phi))

    def tangent(self, phi):
        """Body-frame unit tangent T_1(phi), CCW."""
        return ca.vertcat(-ca.sin(phi), ca.cos(phi))

    def speed(self, phi):
        """|d alpha_1 / d phi| (m/rad): arc length per unit of the parameter."""
        return self.radius


@dataclass(frozen=True)
class Ellipse:
    """An ellipse with semi-major axis ``a`` (m) along the body x axis and
    semi-minor axis ``b`` (m)."""

    a: float
    b: float

    @classmethod
    def from_eccentricity(cls, a: float, e: float) -> Ellipse:
        if not (0.0 <= e < 1.0):
            raise ValueError(f"eccentricity {e!r} is not accepted: need 0 <= e < 1")
        return cls(a, a * float(np.sqrt(1.0 - e * e)))

    @property
    def eccentricity(self) -> float:
        return float(np.sqrt(1.0 - (self.b / self.a) ** 2))

    def point(self, p):
        return ca.vertcat(self.a * ca.cos(p), self.b * ca.sin(p))

    def tangent(self, p):
        d = ca.vertcat(-self.a * ca.sin(p), self.b * ca.cos(p))
        return d / self.speed(p)

    def speed(self, p):
        return ca.sqrt(self.a**2 * ca.sin(p) ** 2 + self.b**2 * ca.cos(p) ** 2)


@dataclass(frozen=True)
class Segment:
    """A terrain line segment from ``start`` to ``end`` (world frame, m).

    Parametrized by arc length ``s`` from ``start``; the outward normal is the
    tangent turned +90 degrees (up for a left-to-right segment).
    """

    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        return float(np.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]))

    @property
    def tangent_vec(self) -> np.ndarray:
        d = np.asarray(self.end, float) - np.asarray(self.start, float)
        return d / np.linalg.norm(d)

    @property
    def normal_vec(self) -> np.ndarray:
        t = self.tangent_vec
        return np.array([-t[1], t[0]])

    @property
    def angle(self) -> float:
        """Inclination (rad), CCW from +x."""
        t = self.tangent_vec
        return float(np.arctan2(t[1], t[0]))

    def point(self, s):
        t = self.tangent_vec
        return ca.vertcat(self.start[0] + t[0] * s, self.start[1] + t[1] * s)

    def tangent(self, s):
        t = self.tangent_vec
        return ca.vertcat(float(t[0]), float(t[1]))

    def speed(self, s):
        return 1.0
