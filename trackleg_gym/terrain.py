"""Piecewise-line terrain (paper Sec. II-E) and gap functions to it.

A :class:`Terrain` is a polyline ``y = f(x)`` given by its vertices from left to
right. Its *features* are the segments (``"seg0"``, ``"seg1"``, ...) and the
interior vertices (``"v1"``, ...); a wheel or ellipse is in contact with one
feature at a time. Convex vertices (a step edge) can carry a contact; concave
ones (the foot of a ramp) are reached through their two segments.

Gap functions are smooth (no min/max) on the region where each applies: the
line gap of a segment is the signed distance to its supporting line, the vertex
gap is the distance to the vertex; :meth:`Terrain.clearance` combines them
numerically into the exact signed distance and names the nearest feature.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .geometry import Segment, ellipse_support

__all__ = ["Terrain", "Feature", "flat", "ramp", "step", "flat_then_ramp", "polyline", "polyline_problem"]

_EXTENT = 1000.0


@dataclass(frozen=True)
class Feature:
    """One contact feature of a terrain.

    Attributes:
        name: ``"seg<i>"`` or ``"v<i>"``.
        kind: ``"segment"`` or ``"vertex"``.
        index: segment index or vertex index into ``Terrain.points``.
        segment: the :class:`Segment` (segments only).
        point: the vertex position (vertices only), m.
        convex: for vertices, whether the corner points out of the ground.
    """

    name: str
    kind: str
    index: int
    segment: Segment | None = None
    point: tuple[float, float] | None = None
    convex: bool = False


@dataclass(frozen=True)
class Terrain:
    """Polyline terrain, vertices ``points`` (m) left to right.

    The first and last segments are extended to x = -1000 m and +1000 m.
    """

    points: tuple[tuple[float, float], ...]
    name: str = "terrain"

    def __post_init__(self):
        bad = polyline_problem(self.points)
        if bad is not None:
            raise ValueError(f"terrain points {self.points!r}: {bad[1]}")

    # ------------------------------------------------------------------ features
    @property
    def segments(self) -> list[Segment]:
        """The segments left to right (a new list each call; built once per terrain)."""
        return list(self._segments)

    @property
    def features(self) -> dict[str, Feature]:
        """Name -> :class:`Feature`, segments then vertices (a new dict each call; built once)."""
        return dict(self._features)

    # (a frozen terrain's segments and features, built on first use: the planner's
    # tasks and the mode lookups read them many times per re-plan)
    @functools.cached_property
    def _segments(self) -> tuple[Segment, ...]:
        pts = [tuple(map(float, p)) for p in self.points]
        out = []
        for i in range(len(pts) - 1):
            a, b = pts[i], pts[i + 1]
            if i == 0 and b[0] > a[0]:
                t = np.subtract(b, a) / np.hypot(*np.subtract(b, a))
                k = (a[0] + _EXTENT) / t[0]
                a = (a[0] - k * t[0], a[1] - k * t[1])
            if i == len(pts) - 2 and b[0] > a[0]:
                t = np.subtract(b, a) / np.hypot(*np.subtract(b, a))
                k = (_EXTENT - b[0]) / t[0]
                b = (b[0] + k * t[0], b[1] + k * t[1])
            out.append(Segment(a, b))
        return tuple(out)

    @functools.cached_property
    def _features(self) -> dict[str, Feature]:
        segs = self._segments
        feats = {f"seg{i}": Feature(f"seg{i}", "segment", i, segment=s) for i, s in enumerate(segs)}
        for i in range(1, len(self.points) - 1):
            t0, t1 = segs[i - 1].tangent_vec, segs[i].tangent_vec
            turn = t0[0] * t1[1] - t0[1] * t1[0]  # > 0: turns left (CCW) = concave
            p = tuple(map(float, self.points[i]))
            feats[f"v{i}"] = Feature(f"v{i}", "vertex", i, point=p, convex=bool(turn < 0))
        return feats

    def feature(self, name: str) -> Feature:
        feats = self._features
        if name not in feats:
            raise ValueError(
                f"terrain {self.name!r} has no feature {name!r}; accepted: {sorted(feats)}"
            )
        return feats[name]

    def height(self, x: float) -> float:
        """Terrain height y(x) (m), numeric."""
        pts = np.asarray(self.points, float)
        segs = self.segments
        for s in segs:
            if s.start[0] <= x <= s.end[0] and s.end[0] > s.start[0]:
                t = (x - s.start[0]) / (s.end[0] - s.start[0])
                return float(s.start[1] + t * (s.end[1] - s.start[1]))
        return float(np.interp(x, pts[:, 0], pts[:, 1]))

    def segment_at(self, x: float) -> str:
        """Name of the (non-vertical) segment under abscissa ``x``."""
        for i, s in enumerate(self.segments):
            if s.start[0] <= x <= s.end[0] and s.end[0] > s.start[0]:
                return f"seg{i}"
        raise ValueError(f"x = {x!r} is outside the terrain")

    # ------------------------------------------------------------- gap functions
    @staticmethod
    def circle_gap_segment(center, radius: float, seg: Segment):
        """Signed gap (m) from a circle to the supporting line of ``seg``."""
        n = seg.normal_vec
        return n[0] * (center[0] - seg.start[0]) + n[1] * (center[1] - seg.start[1]) - radius

    @staticmethod
    def circle_gap_vertex(center, radius: float, point):
        """Gap (m) from a circle to a terrain vertex (distance minus radius)."""
        dx, dy = center[0] - point[0], center[1] - point[1]
        return ca.sqrt(dx**2 + dy**2) - radius

    @staticmethod
    def ellipse_gap_segment(center, theta, a: float, b: float, seg: Segment):
        """Signed gap (m) from an ellipse (major axis at ``theta``) to a segment's line."""
        n = seg.normal_vec
        d = n[0] * (center[0] - seg.start[0]) + n[1] * (center[1] - seg.start[1])
        return d - ellipse_support(theta, a, b, n)

    @staticmethod
    def ellipse_gap_vertex(center, theta, a: float, b: float, point):
        """Approximate gap (m) from an ellipse to a vertex: the vertex's value of
        the ellipse's implicit function scaled to metres (exact zero set)."""
        dx, dy = point[0] - center[0], point[1] - center[1]
        u = ca.cos(theta) * dx + ca.sin(theta) * dy
        v = -ca.sin(theta) * dx + ca.cos(theta) * dy
        return ca.sqrt(b**2 * u**2 + a**2 * v**2) / max(a, b) - a * b / max(a, b)

    def clearance(self, center, radius: float) -> tuple[float, str]:
        """Exact signed distance (m) from a circle to the terrain, and the
        nearest feature's name. Numeric."""
        c = np.asarray(center, float)
        best = (np.inf, "")
        for i, s in enumerate(self.segments):
            p0, t, n = np.asarray(s.start), s.tangent_vec, s.normal_vec
            u = float(t @ (c - p0))
            if 0.0 <= u <= s.length:
                g = float(n @ (c - p0)) - radius
                if abs(g) < abs(best[0]) or (g < best[0] and g < 0):
                    best = (g, f"seg{i}")
        for f in self.features.values():
            if f.kind == "vertex" and f.convex:
                g = float(np.hypot(*(c - np.asarray(f.point)))) - radius
                if g < best[0]:
                    best = (g, f.name)
        return best

    def ellipse_clearance(self, center, theta: float, a: float, b: float) -> tuple[float, str]:
        """Signed gap (m) of an ellipse to the nearest segment line under it."""
        c = np.asarray(center, float)
        best = (np.inf, "")
        for i, s in enumerate(self.segments):
            p0, t = np.asarray(s.start), s.tangent_vec
            u = float(t @ (c - p0))
            if -a <= u <= s.length + a:
                g = float(self.ellipse_gap_segment(c, theta, a, b, s))
                if g < best[0]:
                    best = (g, f"seg{i}")
        return best


def polyline_problem(points) -> tuple[int, str] | None:
    """Why ``points`` is not a terrain polyline, as ``(vertex index, reason)``,
    or None: at least two finite (x, y) pairs with |x| < 1000 m (the ends are
    extended to +-1000 m) and |y| <= 1e9 m, x never decreasing, no vertex
    repeated, and no fold (a segment that goes straight back along the one
    before it, e.g. (1, 0) -> (1, 1) -> (1, 0.5))."""
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return 0, "need a sequence of (x, y) pairs of real numbers"
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        return 0, "need at least two (x, y) pairs"
    def at(i):
        return f"({float(pts[i][0]):g}, {float(pts[i][1]):g})"

    for i, (x, y) in enumerate(pts.tolist()):
        if not (np.isfinite(x) and np.isfinite(y)):
            return i, f"vertex {i} ({x}, {y}) is not finite"
        if not (abs(x) < _EXTENT and abs(y) <= 1e9):
            return i, f"vertex {i} ({x:g}, {y:g}) is out of range: need |x| < {_EXTENT:g} m, |y| <= 1e9 m"
    d = np.diff(pts, axis=0)
    for i, (dx, dy) in enumerate(d, start=1):
        if dx < 0:
            return i, f"vertex {i} {at(i)} after {at(i - 1)}: x must not decrease (left to right)"
        if dx == 0 and dy == 0:
            return i, f"vertex {i} {at(i)} repeats the one before"
    for i in range(1, len(d)):
        (ax, ay), (bx, by) = d[i - 1], d[i]
        if ax * by - ay * bx == 0 and ax * bx + ay * by < 0:
            return i + 1, (f"vertex {i + 1} {at(i + 1)}: the polyline folds back on itself at {at(i)} "
                           "(the segment after it retraces the one before)")
    return None


def polyline(points, name: str = "polyline") -> Terrain:
    """Any polyline terrain from its vertices (m), left to right."""
    return Terrain(tuple((float(x), float(y)) for x, y in points), name)


def flat(height: float = 0.0) -> Terrain:
    """Flat ground at ``height`` (m): one feature, ``seg0``."""
    return Terrain(((-1.0, float(height)), (1.0, float(height))), "flat")


def ramp(angle_deg: float = 20.0, foot_x: float = 0.0) -> Terrain:
    """Flat ground for x < ``foot_x``, then a ramp rising at ``angle_deg``.

    Features: ``seg0`` (flat), ``v1`` (concave foot), ``seg1`` (ramp).
    """
    if not (0.0 < angle_deg < 90.0):
        raise ValueError(f"ramp angle {angle_deg!r} deg is not accepted: need 0 < angle < 90")
    a = np.radians(angle_deg)
    return Terrain(
        ((foot_x - 1.0, 0.0), (foot_x, 0.0), (foot_x + np.cos(a), np.sin(a))),
        f"ramp{angle_deg:g}",
    )


flat_then_ramp = ramp


def step(height: float = 0.3, x: float = 2.0) -> Terrain:
    """Flat ground y = 0 for x < ``x``, a vertical step up to ``height``.

    Features: ``seg0`` (lower), ``v1`` (concave foot), ``seg1`` (face),
    ``v2`` (convex edge), ``seg2`` (upper).
    """
    if height <= 0:
        raise ValueError(f"step height {height!r} is not accepted: need > 0")
    return Terrain(((x - 1.0, 0.0), (x, 0.0), (x, float(height)), (x + 1.0, float(height))), "step")
