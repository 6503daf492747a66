"""Implausible-posture guard: plans that must not become warm starts.

IPOPT can converge to a solution of a plan that no one would drive: the
tracked bicycle standing on its ellipse tips, a base lying on the ground, a
joint pressed against its bound the whole time. Every warm start from such
a plan inherits the posture. :func:`implausible_posture` names what is wrong
with a plan (an empty list: nothing); the expert re-plans cold where it
fires and never stores or warm-starts from such a plan.

Checks (the posture ones on up to 9 evenly spaced nodes, the last included;
the bound one on every node):

* *ellipse on its tips*: an ellipse that is not the robot's base (a track on
  a leg) with its major axis within ``tip_angle`` of vertical, at the final
  node or at half the nodes or more;
* *base on the ground*: a rod of the base link (its end points) within
  ``ground_gap`` of the terrain, at the final node or at half the nodes or
  more (not for robots whose base is itself a wheel or an ellipse);
* *joint at its limit*: a coordinate with finite bounds (the robot's, or the
  task's ``bounds``) within ``limit_tol`` of the same bound at every node;
* *against a task bound*: a coordinate within ``limit_tol`` of one of the
  task's own ``bounds`` (a range narrower than the robot's, put there to
  exclude a branch of solutions) at any node. The tracked bicycle's expert
  bounds its ellipse joints to +-1.25 rad so that no plan stands on the
  ellipse tips; a plan warm-started from its neighbours' ran along both
  bounds with the base 2.08 m up instead of 1.73 m (similar cost: 84.6 vs
  81.9), and TVLQR lost it (4 of 10 validation episodes) where the cold
  plan of the same goal was tracked (effort 84 instead of 2670).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["implausible_posture"]


def _terrain_gap(terrain, p: np.ndarray) -> float:
    """Signed distance of point p above the terrain segments it lies over
    (inf where it lies over none)."""
    best = math.inf
    for seg in terrain.segments:
        st = np.asarray(seg.start, float)
        tv = np.asarray(seg.tangent_vec, float)
        s = float((p - st) @ tv)
        if -1e-9 <= s <= float(seg.length) + 1e-9:
            best = min(best, float((p - st) @ np.asarray(seg.normal_vec, float)))
    return best


def implausible_posture(robot, result, bounds: dict | None = None, *, tip_angle: float = math.radians(20.0),
                        ground_gap: float = 0.01, limit_tol: float = 1e-3) -> list[str]:
    """What makes ``result`` (a planner Result, or anything with a ``q``
    array of node coordinates) an implausible posture; empty if nothing.

    Args:
        robot: the plan's robot.
        result: the plan.
        bounds: the task's coordinate bounds ``{name: (lower, upper)}``
            (those with ``lower < upper`` are checked with the robot's).
        tip_angle: rad, how near vertical a track ellipse's major axis counts
            as standing on its tip.
        ground_gap: m, how near the terrain a base rod end counts as lying on it.
        limit_tol: how near a bound (relative to max(1, |bound|)) counts as at it.

    Raises:
        ValueError: a plan without nodes, or a bound on an unknown coordinate.
    """
    Q = np.asarray(result.q, float)
    if Q.ndim != 2 or Q.shape[0] == 0 or Q.shape[1] != robot.nq:
        raise ValueError(f"implausible_posture: need node coordinates of shape (N, {robot.nq}), got {Q.shape}")
    # the posture checks on at most 9 nodes (evenly spaced, the last included)
    Qp = Q[np.unique(np.linspace(0, Q.shape[0] - 1, min(Q.shape[0], 9)).round().astype(int))]
    N = Qp.shape[0]
    P = robot.link_pose_array(Qp)  # (N, [x, y, angle], link)
    li = {ln: i for i, ln in enumerate(robot.link_names)}
    out: list[str] = []

    def often(flags: np.ndarray) -> bool:
        return bool(flags[-1] or flags.mean() >= 0.5)

    base = robot.spec.base
    for e in robot.ellipses:
        if e.link == base:
            continue
        major = 0.0 if e.a >= e.b else math.pi / 2  # the major axis in the link frame
        ang = P[:, 2, li[e.link]] + major
        # |cos| of the major axis's angle to the horizontal: 0 when it is vertical
        flags = np.abs(np.cos(ang)) <= math.sin(tip_angle)
        if often(flags):
            out.append(f"ellipse {e.name} on its tips (major axis within {math.degrees(tip_angle):.0f} deg "
                       f"of vertical at {int(flags.sum())} of {N} nodes)")
    rods = [r for r in robot.spec.rods if r.link == base]
    if rods and robot.terrain is not None:
        gaps = np.full(N, math.inf)
        for j in range(N):
            c, th = P[j, :2, li[base]], float(P[j, 2, li[base]])
            R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
            for r in rods:
                for pt in (r.start, r.end):
                    gaps[j] = min(gaps[j], _terrain_gap(robot.terrain, np.asarray(c) + R @ np.asarray(pt, float)))
        flags = gaps < ground_gap
        if often(flags):
            out.append(f"base on the ground (within {ground_gap} m at {int(flags.sum())} of {N} nodes, "
                       f"smallest gap {float(np.min(gaps)):.3f} m)")
    lo, hi = np.array(robot.q_lower, float), np.array(robot.q_upper, float)
    for c, (a, b) in (bounds or {}).items():
        i = robot.index(c)
        if a < b:
            for bnd, side, own in ((a, "lower", lo[i]), (b, "upper", hi[i])):
                # a task bound tighter than the robot's, touched anywhere
                tighter = math.isfinite(bnd) and (bnd > own if side == "lower" else bnd < own)
                near = np.abs(Q[:, i] - bnd) <= limit_tol * max(1.0, abs(bnd))
                if tighter and near.any():
                    out.append(f"{c} against the task's {side} bound {bnd:g} at {int(near.sum())} of "
                               f"{Q.shape[0]} nodes")
            lo[i], hi[i] = max(lo[i], a), min(hi[i], b)
    for i, c in enumerate(robot.coordinates):
        for bnd, side in ((lo[i], "lower"), (hi[i], "upper")):
            if not math.isfinite(bnd):
                continue
            if np.all(np.abs(Q[:, i] - bnd) <= limit_tol * max(1.0, abs(bnd))):
                out.append(f"{c} at its {side} bound {bnd:g} at every node")
    return out
