"""Headless drawing of planar robots on their terrain.

The :class:`Renderer` draws one configuration ``q`` of a
:class:`~trackleg_gym.model.Robot` into an RGB ``numpy`` array with PIL's
``ImageDraw`` (no matplotlib, no display): fast enough to render every step of
an environment. The environments (``render_mode="rgb_array"``), the planner's
animations and ``trackleg render-robot`` all use it.

What a frame shows:

* the terrain polyline, filled below (ground), on a faint 1 m grid, with a
  scale bar;
* each link's rods (``robot.spec.rods``) as thick rounded lines;
* wheels as a tyre, a hub and a spoke along the wheel frame's x axis, so that
  rotation is visible;
* ellipses with their major and minor axes;
* tracked ellipses (paper Sec. II-D) as a belt with tread marks; the marks sit
  at arc lengths ``s + k * pitch`` counter-clockwise around the outline in the
  body frame, so they circulate with the track coordinate ``s`` (one mark is
  highlighted to show the absolute phase). Positive ``s`` moves the bottom of
  the track forward (+x) relative to the body, which pushes the body backwards
  (paper Fig. 6: net CoM ``x = beta - s``);
* joints as small dots, the centre of mass as the usual quartered disc;
* an optional goal: a flag standing on the terrain at ``goal = x`` or a target
  marker at ``goal = (x, y)``;
* an optional translucent "ghost" of a reference configuration;
* optional text (time, mode) in the top-left corner.

Also here: :func:`save_png`, :func:`save_gif` (atomic writes) and
:func:`plot_trajectory` (matplotlib, Agg backend, for planner solution plots).

Coordinates: world x right, y up (m); the view window is
``(x_min, x_max, y_min)``, its height follows from the image's aspect ratio.
"""

from __future__ import annotations

import functools
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Renderer", "Palette", "DEFAULT_PALETTE", "GHOST_PALETTE", "save_png", "save_gif",
           "plot_trajectory", "frame_lines", "position_series"]

_RGB = tuple[int, int, int]


def _pil():
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError(
            "trackleg_gym.render needs Pillow: pip install 'trackleg-gym[render]' (or pip install "
            "pillow)"
        ) from e
    return Image, ImageDraw, ImageFont


@dataclass(frozen=True)
class Palette:
    """Colours (RGB 0-255) of a drawing.

    Attributes:
        sky, grid: background and 1 m grid lines.
        ground, ground_edge: terrain fill and its surface line.
        base_rod, rod: rods of the base link and of the other links.
        tyre, hub, spoke: wheel parts.
        body, body_edge, axes: ellipse fill, outline, and its axes.
        belt, tread, tread_mark: track belt, its tread marks, the highlighted mark.
        joint, joint_edge: joint dots.
        com_dark, com_light: the CoM symbol.
    """

    sky: _RGB = (244, 247, 251)
    grid: _RGB = (222, 228, 236)
    ground: _RGB = (196, 176, 142)
    ground_edge: _RGB = (104, 84, 56)
    base_rod: _RGB = (38, 52, 70)
    rod: _RGB = (58, 104, 168)
    tyre: _RGB = (45, 45, 48)
    hub: _RGB = (170, 174, 180)
    spoke: _RGB = (235, 125, 25)
    body: _RGB = (126, 170, 214)
    body_edge: _RGB = (30, 50, 90)
    axes: _RGB = (30, 50, 90)
    belt: _RGB = (40, 40, 44)
    tread: _RGB = (175, 175, 180)
    tread_mark: _RGB = (240, 130, 30)
    joint: _RGB = (255, 255, 255)
    joint_edge: _RGB = (20, 20, 20)
    com_dark: _RGB = (15, 15, 15)
    com_light: _RGB = (255, 255, 255)


DEFAULT_PALETTE = Palette()
_G = (70, 110, 200)
_GL = (150, 180, 235)
GHOST_PALETTE = Palette(base_rod=_G, rod=_G, tyre=_G, hub=_GL, spoke=_G, body=_GL, body_edge=_G,
                        axes=_G, belt=_G, tread=_GL, tread_mark=_GL, joint=_GL, joint_edge=_G,
                        com_dark=_G, com_light=_GL)

# sizes in metres (scaled to pixels, with minimum pixel sizes)
_ROD_WIDTH = 0.045
_BELT_WIDTH = 0.05
_TREAD_PITCH = 0.1
_JOINT_RADIUS = 0.022
_COM_RADIUS = 0.04


@dataclass(frozen=True)
class _EllipseGeom:
    link: str
    a: float
    b: float
    tracked: bool
    s_index: int | None
    track_k: int | None
    outline: np.ndarray  # (N, 2) body frame, counter-clockwise
    inner: np.ndarray  # (N, 2) inner belt edge (tracked only)
    arc: np.ndarray  # (N + 1,) cumulative arc length of ``outline`` (closed)
    normals: np.ndarray  # (N, 2) outward unit normals at ``outline``


def _ellipse_geom(robot, e, n: int = 120) -> _EllipseGeom:
    p = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    pts = np.stack([e.a * np.cos(p), e.b * np.sin(p)], axis=1)
    nrm = np.stack([e.b * np.cos(p), e.a * np.sin(p)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    closed = np.vstack([pts, pts[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    inner = pts - _BELT_WIDTH * nrm if e.tracked else pts
    s_index = k = None
    if e.tracked:
        k = [t.name for t in robot.tracks].index(e.name)
        s_name = "s" if len(robot.tracks) == 1 else f"s_{e.name}"
        s_index = robot.index(s_name)
    return _EllipseGeom(e.link, float(e.a), float(e.b), bool(e.tracked), s_index, k, pts, inner,
                        arc, nrm)


def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def _check_q(robot, q, name: str = "q") -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.ndim != 1 or a.size != robot.nq:
        raise ValueError(
            f"{name} has shape {a.shape}; robot {robot.name!r} needs ({robot.nq},) values for "
            f"{robot.coordinates}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {a} is not finite; every coordinate must be a finite number")
    return a


def _check_view(view) -> tuple[float, float, float]:
    try:
        x0, x1, y0 = (float(v) for v in view)
    except (TypeError, ValueError):
        raise ValueError(f"view {view!r} is not accepted: need (x_min, x_max, y_min) in m") from None
    if not all(math.isfinite(v) for v in (x0, x1, y0)) or not x1 > x0:
        raise ValueError(f"view {view!r} is not accepted: need finite x_min < x_max and y_min")
    return x0, x1, y0


class Renderer:
    """Draws configurations of one robot on a terrain.

    Args:
        robot: a :class:`~trackleg_gym.model.Robot`.
        terrain: the terrain to draw (default: ``robot.terrain``).
        width, height: image size in pixels.
        view: world window ``(x_min, x_max, y_min)`` in m; the top edge follows
            from the aspect ratio. None: fitted to the robot's default
            configuration and the terrain features (ramp foot, step) within
            ``feature_margin`` of it.
        follow: keep the robot centred: each frame shifts the window (its width
            kept) to the robot's bounding-box centre.
        supersample: draw at this many times the resolution and downsample
            (anti-aliasing); 1 is fastest.
        palette: colours of the robot and the scene.
        feature_margin: see ``view`` (m).

    Raises:
        ValueError: bad sizes or view.
    """

    def __init__(self, robot, terrain=None, width: int = 640, height: int = 360, view=None,
                 follow: bool = False, supersample: int = 2, palette: Palette = DEFAULT_PALETTE,
                 feature_margin: float = 4.0):
        for nm, v in (("width", width), ("height", height)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 16 <= v <= 8192:
                raise ValueError(f"{nm} = {v!r} is not accepted: need an integer 16..8192 (pixels)")
        if supersample not in (1, 2, 3, 4):
            raise ValueError(f"supersample = {supersample!r} is not accepted: use 1, 2, 3 or 4")
        self.robot = robot
        self.terrain = terrain if terrain is not None else robot.terrain
        self.width, self.height = int(width), int(height)
        self.follow = bool(follow)
        self.supersample = int(supersample)
        self.palette = palette
        spec = robot.spec
        self._rods = [(r.link, np.asarray(r.start, float), np.asarray(r.end, float),
                       r.link == spec.base) for r in spec.rods]
        self._wheels = [(w.link, float(w.radius)) for w in robot.wheels]
        self._ellipses = [_ellipse_geom(robot, e) for e in robot.ellipses]
        self._joints = [j.child for j in spec.joints]
        shaped = {r[0] for r in self._rods} | {w[0] for w in self._wheels} | {
            e.link for e in self._ellipses}
        self._bare = [lk.name for lk in spec.links if lk.name not in shaped]
        if view is None:
            try:
                q0, _ = robot.default_state()
            except ValueError:
                q0 = np.zeros(robot.nq)
            view = self.fit_view([q0], feature_margin=feature_margin)
        self.view = _check_view(view)

    # ------------------------------------------------------------- geometry
    def bounding_box(self, q) -> tuple[float, float, float, float]:
        """World bounding box (x_min, x_max, y_min, y_max) of the robot at q (m)."""
        q = _check_q(self.robot, q)
        poses = self.robot.link_poses(q)
        pts = [self.robot.com(q)]
        for link, p0, p1, _ in self._rods:
            c, th = poses[link]
            R = _rot(th)
            pts += [c + R @ p0, c + R @ p1]
        for link, r in self._wheels:
            c, _ = poses[link]
            pts += [c - r, c + r]
        for e in self._ellipses:
            c, _ = poses[e.link]
            pts += [c - e.a, c + e.a]
        for link in self._bare:
            pts.append(poses[link][0])
        P = np.asarray(pts)
        return float(P[:, 0].min()), float(P[:, 0].max()), float(P[:, 1].min()), float(P[:, 1].max())

    def fit_view(self, qs, feature_margin: float = 0.0, pad: float = 0.15) -> tuple[float, float, float]:
        """A view ``(x_min, x_max, y_min)`` showing every configuration in
        ``qs`` with some ground below, plus the terrain vertices within
        ``feature_margin`` m of them; ``pad`` is the relative margin."""
        boxes = np.array([self.bounding_box(q) for q in qs])
        x0, x1 = boxes[:, 0].min(), boxes[:, 1].max()
        y0, y1 = boxes[:, 2].min(), boxes[:, 3].max()
        pts = np.asarray(self.terrain.points, float)
        if feature_margin > 0 and len(pts) > 2:
            inner = pts[1:-1]
            near = inner[(inner[:, 0] > x0 - feature_margin) & (inner[:, 0] < x1 + feature_margin)]
            if len(near):  # show the feature and a little of what follows it
                x0, x1 = min(x0, near[:, 0].min() - 0.5), max(x1, near[:, 0].max() + 0.5)
                y0, y1 = min(y0, near[:, 1].min()), max(y1, near[:, 1].max())
        for x in (x0, x1, 0.5 * (x0 + x1)):
            y0 = min(y0, self.terrain.height(x))
        y0 -= 0.25  # some ground under the robot
        w, h = x1 - x0, y1 - y0
        w, h = max(w, 0.5), max(h, 0.5)
        aspect = self.width / self.height
        w, h0 = (1 + 2 * pad) * w, (1 + 2 * pad) * h
        if w / h0 < aspect:
            w, h = h0 * aspect, h0
        else:
            h = w / aspect
        cx = 0.5 * (x0 + x1)
        # extra height from the aspect ratio goes mostly above (less ground)
        bottom = y0 - pad * (y1 - y0) - 0.3 * (h - h0)
        return (cx - w / 2, cx + w / 2, bottom)

    def _frame_view(self, q) -> tuple[float, float, float]:
        x0, x1, _ = self.view
        if not self.follow:
            return self.view
        bx0, bx1, by0, by1 = self.bounding_box(q)
        w = x1 - x0
        h = w * self.height / self.width
        cx, cy = 0.5 * (bx0 + bx1), 0.5 * (by0 + by1)
        return (cx - w / 2, cx + w / 2, cy - 0.45 * h)

    # --------------------------------------------------------------- frames
    def frame(self, q, ghost_q=None, goal=None, track_phase=None, text: str | None = None) -> np.ndarray:
        """Draw configuration ``q``.

        Args:
            q: coordinates, shape ``(robot.nq,)``, ordered as ``robot.coordinates``.
            ghost_q: a reference configuration drawn translucent behind the robot.
            goal: a float x (a flag on the terrain at x) or an (x, y) target (m).
            track_phase: overrides the tread phase of the tracks: a float for
                every track or one value per track in ``robot.tracks`` order
                (m of circulation); None takes each track's ``s`` from q.
            text: drawn in the top-left corner (lines split on newlines).

        Returns:
            ``(height, width, 3)`` uint8 RGB image.

        Raises:
            ValueError: q or ghost_q of the wrong length or not finite, a bad
                goal or track_phase.
        """
        Image, ImageDraw, _ = _pil()
        q = _check_q(self.robot, q)
        gq = None if ghost_q is None else _check_q(self.robot, ghost_q, "ghost_q")
        phases = self._phases(q, track_phase)
        goal = self._check_goal(goal)
        view = self._frame_view(q)
        ss = self.supersample
        W, H = self.width * ss, self.height * ss
        scale = W / (view[1] - view[0])
        tf = _Transform(view[0], view[2], scale, H)
        pal = self.palette
        img = Image.new("RGB", (W, H), pal.sky)
        d = ImageDraw.Draw(img)
        self._draw_grid(d, tf, view, W, H)
        self._draw_terrain(d, tf, view, W, H)
        if gq is not None:
            # translucent: blend only the ghost's bounding box (fast)
            bx0, bx1, by0, by1 = self.bounding_box(gq)
            m = 0.1
            box = tuple(round(v) for v in (
                max(0.0, tf.u(bx0 - m)), max(0.0, tf.v(by1 + m)),
                min(float(W), tf.u(bx1 + m)), min(float(H), tf.v(by0 - m))))
            if box[2] > box[0] and box[3] > box[1]:
                before = img.crop(box)
                self._draw_robot(d, tf, gq, self._phases(gq, track_phase), GHOST_PALETTE, ss)
                img.paste(Image.blend(before, img.crop(box), 0.45), box[:2])
        if goal is not None:
            self._draw_goal(d, tf, goal, view, ss)
        self._draw_robot(d, tf, q, phases, pal, ss)
        if ss > 1:
            img = img.reduce(ss)
        self._draw_scale_bar(img, scale / ss)
        if text:
            self._draw_text(img, str(text))
        return np.array(img, dtype=np.uint8)

    __call__ = frame

    # --------------------------------------------------------------- inputs
    def _phases(self, q, track_phase) -> list[float]:
        nt = len(self.robot.tracks)
        if track_phase is None:
            return [float(q[e.s_index]) for e in sorted(
                (e for e in self._ellipses if e.tracked), key=lambda e: e.track_k)]
        tp = np.atleast_1d(np.asarray(track_phase, dtype=float)).ravel()
        if tp.size == 1:
            tp = np.repeat(tp, nt)
        if tp.size != nt or not np.all(np.isfinite(tp)):
            raise ValueError(
                f"track_phase = {track_phase!r} is not accepted: need one finite number or {nt} "
                f"(one per track {[t.name for t in self.robot.tracks]}), in m"
            )
        return [float(v) for v in tp]

    @staticmethod
    def _check_goal(goal):
        if goal is None:
            return None
        g = np.atleast_1d(np.asarray(goal, dtype=float)).ravel()
        if g.size not in (1, 2) or not np.all(np.isfinite(g)):
            raise ValueError(
                f"goal = {goal!r} is not accepted: need a finite x (flag) or (x, y) target, in m"
            )
        return g

    # -------------------------------------------------------------- drawing
    def _draw_grid(self, d, tf, view, W, H):
        span = view[1] - view[0]
        step = 1.0 if span > 4 else 0.5 if span > 1.5 else 0.1
        top = view[2] + H / tf.scale
        for x in np.arange(math.ceil(view[0] / step) * step, view[1], step):
            u = tf.u(x)
            d.line([(u, 0), (u, H)], fill=self.palette.grid, width=1)
        for y in np.arange(math.ceil(view[2] / step) * step, top, step):
            v = tf.v(y)
            d.line([(0, v), (W, v)], fill=self.palette.grid, width=1)

    def _terrain_polyline(self, x_lo: float, x_hi: float) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for seg in self.terrain.segments:
            (ax, ay), (bx, by) = seg.start, seg.end
            if bx < x_lo or ax > x_hi:
                continue
            if bx > ax:
                ta, tb = max(0.0, (x_lo - ax) / (bx - ax)), min(1.0, (x_hi - ax) / (bx - ax))
                pa = (ax + ta * (bx - ax), ay + ta * (by - ay))
                pb = (ax + tb * (bx - ax), ay + tb * (by - ay))
            else:  # vertical face
                pa, pb = (ax, ay), (bx, by)
            if not out or out[-1] != pa:
                out.append(pa)
            out.append(pb)
        return out

    def _draw_terrain(self, d, tf, view, W, H):
        margin = 0.05 * (view[1] - view[0])
        line = self._terrain_polyline(view[0] - margin, view[1] + margin)
        if not line:
            return
        px = [tf(p) for p in line]
        poly = px + [(px[-1][0], H + 10), (px[0][0], H + 10)]
        d.polygon(poly, fill=self.palette.ground)
        d.line(px, fill=self.palette.ground_edge, width=max(2, int(0.02 * tf.scale)), joint="curve")

    def _draw_goal(self, d, tf, g, view, ss: int):
        H_view = (view[1] - view[0]) * self.height / self.width
        if g.size == 1:
            x = float(g[0])
            y = self.terrain.height(x)
            hpole = 0.22 * H_view
            w = max(2 * ss, int(0.012 * tf.scale))
            d.line([tf((x, y)), tf((x, y + hpole))], fill=(60, 60, 60), width=w)
            fl = 0.3 * hpole
            d.polygon([tf((x, y + hpole)), tf((x + 1.2 * fl, y + hpole - 0.35 * fl)),
                       tf((x, y + hpole - 0.7 * fl))], fill=(220, 45, 45), outline=(120, 20, 20))
        else:
            c = tf((float(g[0]), float(g[1])))
            r = max(6.0 * ss, 0.06 * tf.scale)
            for k, col in ((1.0, (220, 45, 45)), (0.62, (255, 255, 255)), (0.3, (220, 45, 45))):
                d.ellipse([c[0] - k * r, c[1] - k * r, c[0] + k * r, c[1] + k * r], fill=col)
            lw = max(1, ss)
            d.line([(c[0] - 1.4 * r, c[1]), (c[0] + 1.4 * r, c[1])], fill=(120, 20, 20), width=lw)
            d.line([(c[0], c[1] - 1.4 * r), (c[0], c[1] + 1.4 * r)], fill=(120, 20, 20), width=lw)

    def _draw_robot(self, d, tf, q, phases, pal: Palette, ss: int):
        robot = self.robot
        poses = robot.link_poses(q)
        S = tf.scale

        def px(m: float, lo: float) -> int:
            return max(round(lo * ss), round(m * S))

        # ellipses (and tracks)
        for e in self._ellipses:
            c, th = poses[e.link]
            R = _rot(th)
            outer = tf.many(e.outline @ R.T + c)
            if e.tracked:
                d.polygon(outer, fill=pal.belt)
                inner = tf.many(e.inner @ R.T + c)
                d.polygon(inner, fill=pal.body, outline=pal.body_edge)
                self._draw_treads(d, tf, e, R, c, phases[e.track_k], pal, ss)
            else:
                d.polygon(outer, fill=pal.body, outline=pal.body_edge)
                d.line(outer + outer[:2], fill=pal.body_edge, width=max(1, ss))
            aw = max(1, ss)
            inset = _BELT_WIDTH if e.tracked else 0.0
            for ax in (np.array([e.a - inset, 0.0]), np.array([0.0, e.b - inset])):
                d.line([tf(c - R @ ax), tf(c + R @ ax)], fill=pal.axes, width=aw)

        # wheels: tyre, hub, spoke along the wheel frame's x axis
        for link, r in self._wheels:
            c, th = poses[link]
            u, v = tf(c)
            rp = r * S
            d.ellipse([u - rp, v - rp, u + rp, v + rp], fill=pal.tyre)
            rh = 0.68 * rp
            d.ellipse([u - rh, v - rh, u + rh, v + rh], fill=pal.hub)
            # spoke from the centre along the wheel frame's x axis, and a thin
            # cross-bar, so that the wheel's rotation is visible
            sw = px(0.1 * r, 2)
            spoke = _rot(th) @ np.array([0.95 * r, 0.0])
            bar = _rot(th + math.pi / 2) @ np.array([0.65 * r, 0.0])
            d.line([tf(c - bar), tf(c + bar)], fill=pal.tyre, width=max(1, sw // 2))
            d.line([tf(c), tf(c + spoke)], fill=pal.spoke, width=sw)

        # rods
        rw = px(_ROD_WIDTH, 3)
        for link, p0, p1, is_base in self._rods:
            c, th = poses[link]
            R = _rot(th)
            a, b = tf(c + R @ p0), tf(c + R @ p1)
            col = pal.base_rod if is_base else pal.rod
            d.line([a, b], fill=col, width=rw)
            for p in (a, b):
                d.ellipse([p[0] - rw / 2, p[1] - rw / 2, p[0] + rw / 2, p[1] + rw / 2], fill=col)

        for link in self._bare:
            u, v = tf(poses[link][0])
            h = px(0.04, 3)
            d.rectangle([u - h, v - h, u + h, v + h], fill=pal.rod)

        # joints (at each child frame origin) and wheel axles
        jr = px(_JOINT_RADIUS, 2.5)
        for link in self._joints + [w[0] for w in self._wheels]:
            u, v = tf(poses[link][0])
            d.ellipse([u - jr, v - jr, u + jr, v + jr], fill=pal.joint, outline=pal.joint_edge,
                      width=max(1, ss))

        # centre of mass: quartered disc
        u, v = tf(robot.com(q))
        cr = px(_COM_RADIUS, 4)
        box = [u - cr, v - cr, u + cr, v + cr]
        d.ellipse(box, fill=pal.com_light, outline=pal.com_dark, width=max(1, ss))
        d.pieslice(box, 0, 90, fill=pal.com_dark)
        d.pieslice(box, 180, 270, fill=pal.com_dark)

    def _draw_treads(self, d, tf, e: _EllipseGeom, R, c, s: float, pal: Palette, ss: int):
        perim = float(e.arc[-1])
        n = max(8, round(perim / _TREAD_PITCH))
        pitch = perim / n
        ls = (s + pitch * np.arange(n)) % perim  # arc positions, counter-clockwise
        idx = np.searchsorted(e.arc, ls, side="right") - 1
        idx = np.clip(idx, 0, len(e.outline) - 1)
        nxt = (idx + 1) % len(e.outline)
        f = ((ls - e.arc[idx]) / (e.arc[idx + 1] - e.arc[idx]))[:, None]
        p = (1 - f) * e.outline[idx] + f * e.outline[nxt]
        nr = (1 - f) * e.normals[idx] + f * e.normals[nxt]
        nr /= np.linalg.norm(nr, axis=1, keepdims=True)
        a = (p - 0.08 * _BELT_WIDTH * nr) @ R.T + c
        b = (p - 0.92 * _BELT_WIDTH * nr) @ R.T + c
        w = max(ss, round(0.018 * tf.scale))
        A, B = tf.many(a), tf.many(b)
        for k in range(n - 1, -1, -1):  # the highlighted mark (k = 0) last, on top
            col = pal.tread_mark if k == 0 else pal.tread
            d.line(A[2 * k:2 * k + 2] + B[2 * k:2 * k + 2], fill=col,
                   width=w + (ss if k == 0 else 0))

    def _draw_scale_bar(self, img, scale: float):
        _, ImageDraw, _ = _pil()
        d = ImageDraw.Draw(img)
        span = self.width / scale
        length = 1.0 if span > 3 else 0.5 if span > 1.2 else 0.1
        L = length * scale
        y, x1 = self.height - 10, self.width - 12
        col = (40, 40, 40)
        d.line([(x1 - L, y), (x1, y)], fill=col, width=2)
        for x in (x1 - L, x1):
            d.line([(x, y - 4), (x, y + 3)], fill=col, width=2)
        label = f"{length:g} m"
        font = _font(max(9, self.height // 32))
        w = d.textlength(label, font=font)
        d.text((x1 - L / 2 - w / 2, y - 6 - font.size), label, fill=col, font=font)

    def _draw_text(self, img, text: str):
        _, ImageDraw, _ = _pil()
        font = _font(max(10, self.height // 24))
        d = ImageDraw.Draw(img, "RGBA")
        box = d.multiline_textbbox((8, 6), text, font=font, spacing=2)
        d.rectangle([box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3], fill=(255, 255, 255, 190))
        d.multiline_text((8, 6), text, fill=(20, 20, 20, 255), font=font, spacing=2)


@functools.lru_cache(maxsize=16)
def _font(size: int):
    _, _, ImageFont = _pil()
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


@dataclass(frozen=True)
class _Transform:
    x0: float
    y0: float
    scale: float
    H: int

    def u(self, x: float) -> float:
        return (x - self.x0) * self.scale

    def v(self, y: float) -> float:
        return self.H - (y - self.y0) * self.scale

    def many(self, P: np.ndarray) -> list[float]:
        """Pixel coordinates of world points ``P`` (N, 2) as a flat list."""
        out = np.empty_like(P, dtype=float)
        out[:, 0] = (P[:, 0] - self.x0) * self.scale
        out[:, 1] = self.H - (P[:, 1] - self.y0) * self.scale
        return out.ravel().tolist()

    def __call__(self, p) -> tuple[float, float]:
        return ((float(p[0]) - self.x0) * self.scale, self.H - (float(p[1]) - self.y0) * self.scale)


# ------------------------------------------------------------------- files
_CTOR = ("terrain", "width", "height", "view", "follow", "supersample", "palette", "feature_margin")
_FRAME = ("ghost_q", "goal", "track_phase", "text")


def _split_kw(kw: dict[str, Any], frame_keys: Sequence[str]) -> tuple[dict, dict]:
    bad = [k for k in kw if k not in _CTOR and k not in frame_keys]
    if bad:
        raise ValueError(f"unknown keyword(s) {bad}; accepted: {list(_CTOR) + list(frame_keys)}")
    return ({k: v for k, v in kw.items() if k in _CTOR},
            {k: v for k, v in kw.items() if k in frame_keys})


def _umask() -> int:
    """The process umask (read by setting it and putting it back)."""
    m = os.umask(0o022)
    os.umask(m)
    return m


def _atomic_save(path, save, suffix: str) -> Path:
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise ValueError(f"path {str(path)!r} is not accepted: need a {suffix} file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        save(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a new file follows the umask
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def save_png(robot, q, path, **kw) -> Path:
    """Draw configuration ``q`` of ``robot`` to a PNG file (written atomically).

    Args:
        robot: the robot.
        q: coordinates ``(robot.nq,)``.
        path: output file, ``.png``.
        **kw: :class:`Renderer` arguments (terrain, width, height, view, follow,
            supersample, palette, feature_margin) and :meth:`Renderer.frame`
            arguments (ghost_q, goal, track_phase, text).

    Returns:
        The path written.

    Raises:
        ValueError: bad q, keyword or file name.
    """
    Image, _, _ = _pil()
    ctor, fkw = _split_kw(kw, _FRAME)
    q = _check_q(robot, q)
    img = Renderer(robot, **ctor).frame(q, **fkw)
    return _atomic_save(path, lambda p: Image.fromarray(img).save(p, format="PNG"), ".png")


def frame_lines(robot, q, time: float | None = None, text: str | None = None,
                readout: bool = True) -> list[str]:
    """The caption lines of one GIF frame: ``t = ... s  x = ... m`` (the
    centre of mass x) and ``text``."""
    head = []
    if time is not None:
        head.append(f"t = {float(time):.2f} s")
    if readout:
        head.append(f"x = {float(robot.com(q)[0]):.2f} m")
    lines = ["   ".join(head)] if head else []
    if text:
        lines.append(str(text))
    return lines


def save_gif(robot, qs, path, fps: float = 20.0, ghost_qs=None, goal=None, texts=None,
             times=None, x_readout: bool = True, **kw) -> Path:
    """Animate configurations ``qs`` to a GIF file (written atomically).

    Args:
        robot: the robot.
        qs: ``(T, robot.nq)`` configurations, one per frame.
        path: output file, ``.gif``.
        fps: frames per second (> 0).
        ghost_qs: reference drawn as a ghost: ``(T, nq)`` (one per frame) or
            ``(nq,)`` (the same for every frame).
        goal: as in :meth:`Renderer.frame`.
        texts: one string per frame, or None.
        times: ``(T,)`` times (s) printed as ``t = ... s`` (before ``texts``).
        x_readout: print the centre of mass x, ``x = ... m`` (see :func:`frame_lines`).
        **kw: :class:`Renderer` arguments and ``track_phase``; without
            ``view`` (and with ``follow`` false) the view fits the whole motion.

    Returns:
        The path written.

    Raises:
        ValueError: bad shapes, non-finite values, fps <= 0, bad keywords.
    """
    Image, _, _ = _pil()
    ctor, fkw = _split_kw(kw, ("track_phase",))
    Q = np.asarray(qs, dtype=float)
    if Q.ndim != 2 or Q.shape[0] < 1 or Q.shape[1] != robot.nq:
        raise ValueError(f"qs has shape {Q.shape}; need (T, {robot.nq}) with T >= 1 for "
                         f"robot {robot.name!r}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("qs contains non-finite values")
    T = Q.shape[0]
    if not (isinstance(fps, (int, float, np.number)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} is not accepted: need a finite number > 0")
    G = None
    if ghost_qs is not None:
        G = np.asarray(ghost_qs, dtype=float)
        if G.ndim == 1:
            G = np.broadcast_to(G, Q.shape)
        if G.shape != Q.shape:
            raise ValueError(f"ghost_qs has shape {np.shape(ghost_qs)}; need {Q.shape} or "
                             f"({robot.nq},)")
    if texts is not None and len(texts) != T:
        raise ValueError(f"texts has {len(texts)} entries; need one per frame ({T})")
    if times is not None:
        times = np.asarray(times, dtype=float).ravel()
        if times.size != T or not np.all(np.isfinite(times)):
            raise ValueError(f"times must be {T} finite values (s), got shape {times.shape}")
    r = Renderer(robot, **ctor)
    if ctor.get("view") is None and not r.follow:
        stride = max(1, T // 50)
        sample = list(Q[::stride]) + [Q[-1]] + ([] if G is None else list(G[::stride]))
        r.view = r.fit_view(sample, feature_margin=0.0)
    frames = []
    for k in range(T):
        lines = frame_lines(robot, Q[k], None if times is None else times[k],
                            None if texts is None else texts[k], readout=x_readout)
        img = r.frame(Q[k], ghost_q=None if G is None else G[k], goal=goal,
                      text="\n".join(lines) or None, **fkw)
        frames.append(Image.fromarray(img).quantize(colors=255, method=Image.Quantize.MEDIANCUT,
                                                    dither=Image.Dither.NONE))
    duration = max(10, round(1000.0 / fps))

    def _save(p):
        frames[0].save(p, format="GIF", save_all=True, append_images=frames[1:],
                       duration=duration, loop=0, optimize=False, disposal=1)

    return _atomic_save(path, _save, ".gif")


# ------------------------------------------------------------------- plots
_ANGLE_PREFIXES = ("theta", "phi_")


def _is_angle(name: str, robot=None) -> bool:
    if name.startswith(_ANGLE_PREFIXES):
        return True
    if robot is not None:
        return name in {j.name for j in robot.spec.joints}
    return not (name in ("x", "y", "beta") or name == "s" or name.startswith(("s_", "arc_")))


def position_series(Q: np.ndarray, names: Sequence[str], robot=None,
                    rows: Sequence[int] | None = None) -> list[tuple[str, np.ndarray]]:
    """The lines of the positions panel: the coordinates ``rows`` (all by
    default) and, with a robot, its centre of mass x (``centre x (CoM)``),
    which for a tracked ellipse is ``beta - s`` (neither coordinate alone
    shows how far it travels)."""
    rows = range(Q.shape[1]) if rows is None else rows
    out = [(names[i], Q[:, i]) for i in rows]
    if robot is not None and "x" not in names:
        out.insert(0, ("centre x (CoM)", np.array([float(robot.com(q)[0]) for q in Q])))
    return out


def _matplotlib_pyplot():
    """``matplotlib.pyplot`` on the Agg backend, or an ImportError with an install hint."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover
        raise ImportError("plot_trajectory needs matplotlib: pip install 'trackleg-gym[render]' "
                          "(or pip install matplotlib)") from e
    return plt


def _rows_array(name: str, x, rows: tuple[int, ...], T: int) -> np.ndarray:
    """``x`` as a finite 2-D float array with one of ``rows`` rows (a 1-D ``x`` is one column)."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] not in rows:
        raise ValueError(f"{name} has shape {np.shape(x)}; need {sorted(set(rows))} rows "
                         f"(len(t) = {T})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _draw_series(ax, t: np.ndarray, a: np.ndarray, names: Sequence[str]) -> None:
    """Columns of ``a`` against ``t``: lines at the T times, or piecewise
    constant on the T - 1 intervals."""
    if a.shape[0] == t.size:
        for j in range(a.shape[1]):
            ax.plot(t, a[:, j], label=names[j])
    else:  # piecewise constant on intervals
        for j in range(a.shape[1]):
            ax.step(t, np.append(a[:, j], a[-1, j]), where="post", label=names[j])


def _coordinate_panels(t, Q, cn, robot, v, include_contact_coordinates: bool) -> list[tuple[str, Any]]:
    """The positions, angles and (with ``v``) velocities panels."""
    keep = [i for i, n in enumerate(cn)
            if include_contact_coordinates or not n.startswith(("phi_", "arc_"))]
    lin = [i for i in keep if not _is_angle(cn[i], robot)]
    ang = [i for i in keep if _is_angle(cn[i], robot)]
    panels: list[tuple[str, Any]] = []
    pos = position_series(Q, cn, robot, lin)
    if pos:
        panels.append(("positions (m)", lambda ax: [ax.plot(t, y, label=lb) for lb, y in pos]))
    if ang:
        panels.append(("angles (rad)", lambda ax: [ax.plot(t, Q[:, i], label=cn[i]) for i in ang]))
    if v is not None:
        V = _rows_array("v", v, (t.size,), t.size)
        panels.append(("velocities (m/s, rad/s)",
                       lambda ax: [ax.plot(t, V[:, i], label=cn[i]) for i in keep]))
    return panels


def _force_series(forces, force_names, T: int) -> tuple[np.ndarray, list[str]]:
    """The contact forces as one ``(T or T - 1, k)`` array and its k legend names."""
    if not isinstance(forces, dict):
        Fm = _rows_array("forces", forces, (T, T - 1), T)
        names = list(force_names or [f"f{j}" for j in range(Fm.shape[1])])
        if len(names) != Fm.shape[1]:
            raise ValueError(f"{len(names)} force names for {Fm.shape[1]} force series")
        return Fm, names
    cols, names = [], []
    for c, f in forces.items():
        a = _rows_array(f"forces[{c!r}]", f, (T, T - 1), T)
        if a.shape[1] == 2:
            cols += [a[:, :1], a[:, 1:]]
            names += [f"{c} tangential", f"{c} normal"]
        else:
            cols.append(a)
            names += [f"{c}"] if a.shape[1] == 1 else [f"{c}[{j}]" for j in range(a.shape[1])]
    if len({c.shape[0] for c in cols}) > 1:
        raise ValueError("every force series must have the same length")
    return (np.hstack(cols) if cols else np.zeros((T, 0))), names


def _save_panels(plt, panels: list[tuple[str, Any]], title: str | None, path) -> Path:
    """One subplot per panel (shared time axis), legends beside them, to a PNG."""
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels) + 0.6), sharex=True,
                             squeeze=False)
    try:
        for ax, (label, draw) in zip(axes[:, 0], panels):
            draw(ax)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        axes[-1, 0].set_xlabel("time (s)")
        if title:
            fig.suptitle(title)
        fig.tight_layout()

        def _save(p):
            fig.savefig(p, format="png", dpi=100)

        return _atomic_save(path, _save, ".png")
    finally:
        plt.close(fig)


def plot_trajectory(t, q, u=None, forces=None, path=None, *, v=None, robot=None,
                    coordinate_names: Sequence[str] | None = None,
                    actuator_names: Sequence[str] | None = None,
                    force_names: Sequence[str] | None = None, title: str | None = None,
                    include_contact_coordinates: bool = False) -> Path:
    """Plot a trajectory (states, controls, contact forces over time) to a PNG.

    Subplots: positions (m; with ``robot``, the centre of mass x too, see
    :func:`position_series`), angles (rad), optionally velocities, controls
    (N or N m) and contact forces (N). Wheel contact coordinates (``phi_*``,
    ``arc_*``) are left out unless ``include_contact_coordinates``.

    Args:
        t: ``(T,)`` times (s).
        q: ``(T, nq)`` coordinates.
        u: ``(T, nu)`` or ``(T - 1, nu)`` controls (the latter drawn piecewise
            constant), or None.
        forces: ``(T', k)`` array (with ``force_names``), or a dict
            ``{contact: (T',) or (T', 2)}`` of (tangential, normal) forces, T'
            = T or T - 1; or None.
        path: output ``.png`` file (required).
        v: optional ``(T, nq)`` velocities.
        robot: names coordinates and actuators when the name lists are None.
        coordinate_names, actuator_names, force_names: legend names.
        title: figure title.
        include_contact_coordinates: also plot ``phi_*`` and ``arc_*``.

    Returns:
        The path written.

    Raises:
        ValueError: missing path, mismatched shapes, non-finite values.
        ImportError: matplotlib is not installed (with an install hint).
    """
    if path is None:
        raise ValueError("plot_trajectory needs path= (a .png file name)")
    plt = _matplotlib_pyplot()
    t = np.asarray(t, dtype=float).ravel()
    T = t.size
    if T < 2 or not np.all(np.isfinite(t)):
        raise ValueError(f"t must hold at least 2 finite times, got shape {t.shape}")
    Q = _rows_array("q", q, (T,), T)
    cn = list(coordinate_names or (robot.coordinates if robot is not None else
                                   [f"q{i}" for i in range(Q.shape[1])]))
    if len(cn) != Q.shape[1]:
        raise ValueError(f"{len(cn)} coordinate names for {Q.shape[1]} coordinates")
    panels = _coordinate_panels(t, Q, cn, robot, v, include_contact_coordinates)
    if u is not None:
        U = _rows_array("u", u, (T, T - 1), T)
        an = list(actuator_names or (robot.actuators if robot is not None else
                                     [f"u{j}" for j in range(U.shape[1])]))
        if len(an) != U.shape[1]:
            raise ValueError(f"{len(an)} actuator names for {U.shape[1]} controls")
        panels.append(("controls (N, N m)", lambda ax: _draw_series(ax, t, U, an)))
    if forces is not None:
        Fm, names = _force_series(forces, force_names, T)
        if Fm.shape[1]:
            panels.append(("contact forces (N)", lambda ax: _draw_series(ax, t, Fm, names)))
    return _save_panels(plt, panels, title, path)
