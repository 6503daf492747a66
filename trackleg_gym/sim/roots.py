"""The root search of contact events: where an event function crosses zero
inside one RK4 sub-step.

An event function sampled at the sub-step boundaries of a control step
(``E`` of :mod:`trackleg_gym.sim.integrator`) changes sign inside sub-step
``j`` (between boundaries ``j - 1`` and ``j``). :func:`find_crossing` locates
the crossing by the Illinois method (modified regula falsi): every trial
time ``c`` is one sub-step call of length ``c - t_{j-1}`` from the boundary
state, so the search stays on the discrete trajectory the event functions
were sampled on. It returns the first trial on the crossed side (``g < 0``,
or within a tenth of the event's tolerance of zero) and that call's output.
Where the event value is an output of the function (every event column),
the search runs compiled: the step library's ``tl_root`` (the driver of
:mod:`trackleg_gym.sim.compiled`) is this loop in C, the same arithmetic in
the same order, one call instead of one per trial; the loop here serves an
event value computed from the output (a release) and the casadi backend.
The same search locates touch-downs, lift-offs, feature changes and the
release of a held contact (:mod:`trackleg_gym.sim.release`).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable

import numpy as np

from .compiled import CompiledFunction

__all__ = ["find_crossing"]

_MAX_ITER = 100


def find_crossing(fn: CompiledFunction, x: np.ndarray, par, value: Callable[[np.ndarray], float] | None = None
                  ) -> tuple[float, np.ndarray | None]:
    """The crossing of an event function inside sub-step ``j``.

    Args:
        fn: the one-sub-step function of the mode (``x = [q, v, u, h]``).
        x: its input with ``[q; v]`` at boundary ``j - 1`` (the call's start
            for ``j <= 1``); modified (the last entry).
        par: ``(h, j, fa, fb, g, span, index)``: the sub-step length (s);
            the first boundary where the event triggers (0: at the start);
            the event function at boundaries ``j - 1`` and ``j``; a tenth of
            the event's tolerance (it fires once ``g < -tol``); the length of
            the control-step call searched (s; the time tolerance is
            ``1e-12 * max(1, span)``); the event value's position in the
            output (-1 with ``value``).
        value: the event function of a one-sub-step output ``y``, where it is
            not an output (a release); None: the output at ``index``, and the
            search runs compiled (``fn.crossing``, the same arithmetic and
            decisions in C, one call) where the backend has it.

    Returns:
        (tau, y): the crossing time from the call's start (s) and the
        one-sub-step output there (None if not finite: a numerical failure).
    """
    h, j, fa, fb, g, span, index = par
    j = int(j)
    if value is None:
        got = fn.crossing(x, par)
        if got is not None:
            return got
        value = operator.itemgetter(int(index))
    a, b = max(j - 1, 0) * h, j * h
    t0 = a  # the boundary the one-sub-step calls start from
    if j == 0 or fa <= 0:  # immediate, or already crossed at the bracket start: take it
        x[-1] = 0.0
        y = fn(x)
        return (0.0 if j == 0 else a), (y if np.isfinite(y).all() else None)
    tol_t = 1e-12 * max(1.0, span)
    side = 0
    yb = None
    for _ in range(_MAX_ITER):
        c = (a * fb - b * fa) / (fb - fa)
        if not (a < c < b):
            c = 0.5 * (a + b)
        x[-1] = c - t0
        y = fn(x)
        fc = value(y)
        if not math.isfinite(y.sum()):
            return c, None
        if fc < 0:
            b, fb, yb = c, fc, y
            if side == -1:
                fa *= 0.5  # Illinois: the stale end's value is halved
            side = -1
            if -fc <= g:
                break
        elif fc <= g:
            b, fb, yb = c, fc, y
            break
        else:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        if b - a <= tol_t:
            break
    if yb is None:  # the b side was never evaluated afresh
        x[-1] = b - t0
        y = fn(x)
        return b, (y if np.isfinite(y).all() else None)
    return b, yb
