"""Which constraints a point violates, by name, phase, node and magnitude."""

from __future__ import annotations

import numpy as np

from .result import Violation
from .transcription import Transcription

__all__ = ["constraint_residuals", "violations"]


def constraint_residuals(g: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> np.ndarray:
    """Violation of each row of ``lbg <= g <= ubg`` (0 where it holds)."""
    g = np.asarray(g, float).ravel()
    v = np.maximum(np.maximum(lbg - g, g - ubg), 0.0)
    v[~np.isfinite(g)] = np.inf
    return v


def violations(tr: Transcription, x, g, lbx, ubx, lbg, ubg, top: int = 10) -> tuple[list[Violation], float]:
    """The ``top`` most-violated constraint rows and variable bounds, and the
    largest violation of all (bounds relative to max(1, |bound|)).

    Labels read like "dynamics of theta, phase 2, node 14: 3.1e-3".
    """
    x = np.asarray(x, float).ravel()
    vg = constraint_residuals(g, lbg, ubg)
    # bounds are judged relative to their size (IPOPT relaxes them by
    # bound_relax_factor * max(1, |bound|))
    sx = np.maximum(1.0, np.maximum(np.where(np.isfinite(lbx), np.abs(lbx), 0),
                                    np.where(np.isfinite(ubx), np.abs(ubx), 0)))
    vx = np.maximum(np.maximum(lbx - x, x - ubx), 0.0) / sx
    vx[~np.isfinite(x)] = np.inf
    worst = max(float(vg.max(initial=0.0)), float(vx.max(initial=0.0)))
    out: list[Violation] = []
    for i in np.argsort(-vg)[:top]:
        if vg[i] <= 0:
            break
        name, k, node = tr.glabel(int(i))
        out.append(Violation(name, int(k), float(node), float(vg[i])))
    for i in np.argsort(-vx)[:top]:
        if vx[i] <= 0:
            break
        lab = tr.xlabel(int(i))
        name = lab.split(", phase")[0]
        k, node = _phase_node(tr, int(i))
        out.append(Violation(f"bound on {name}", k, node, float(vx[i])))
    out.sort(key=lambda v: -v.magnitude)
    return out[:top], worst


def _phase_node(tr: Transcription, i: int) -> tuple[int, float]:
    for b in tr.xblocks:
        if b.start <= i < b.start + b.size:
            _, k, node = b.label(i - b.start)
            return k, node
    return -1, -1.0
