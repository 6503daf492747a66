"""Warm starts for receding-horizon re-plans: a solution shifted in time.

A model-predictive controller re-plans every control period from the state
the system reached, over a window that has moved on by that period. The
previous solution, shifted by the period, is a good initial point for the
next one, and when the two NLPs have the same structure
(:meth:`planners.Task.structure_key`) its multipliers are too: IPOPT then
starts from the shifted primal-dual point (``warm_start_init_point``).

:func:`shifted` moves every per-node block of the NLP vector (variables
``x``, their bound multipliers ``lam_x`` and the constraint multipliers
``lam_g``) by interpolating each block's columns at the new node times; past
the old window's end the last column is held. Phase durations follow: the
first phase is shortened by the shift, the last one lengthened, so that the
phase switches stay at the same absolute times.
"""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np

from .result import Result
from .tasks import Task

__all__ = ["shifted"]


@dataclasses.dataclass(frozen=True)
class _Group:
    """The blocks of one phase with one node list, flattened for one gather:
    per destination entry ``dst`` (block start + p * m + r) its node position
    ``pos`` (p), its block's row count ``m`` and ``base`` (block start + r)."""

    block: object  # the first block (its phase and nodes)
    dst: np.ndarray
    pos: np.ndarray
    m: np.ndarray
    base: np.ndarray


_GROUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _groups(tr, which: str) -> list[_Group]:
    """The shift's gather plan of ``tr``'s x (``"x"``) or g (``"g"``) blocks
    (phase blocks of at least two nodes, grouped by phase and node list), once
    per transcription."""
    per = _GROUPS.setdefault(tr, {})
    if which in per:
        return per[which]
    by: dict[tuple, list] = {}
    for b in (tr.xblocks if which == "x" else tr.gblocks):
        if b.phase < 0 or len(b.nodes) < 2:
            continue
        by.setdefault((b.phase, tuple(b.nodes)), []).append(b)
    out = []
    for blocks in by.values():
        dst, pos, m, base = [], [], [], []
        for b in blocks:
            mb, L = len(b.rows), len(b.nodes)
            p, r = np.divmod(np.arange(mb * L), mb)
            dst.append(b.start + np.arange(mb * L))
            pos.append(p)
            m.append(np.full(mb * L, mb))
            base.append(b.start + r)
        out.append(_Group(blocks[0], *(np.concatenate(a) for a in (dst, pos, m, base))))
    per[which] = out
    return out


def shifted(result: Result, task: Task, shift: float, transcription: str = "trapezoid",
            constraint_level: str = "all", trajectories: bool = False) -> Result | None:
    """``result`` (a solution of an NLP with ``task``'s structure) moved
    ``shift`` s forward in time, as a primal-dual warm start for ``task``.

    ``task`` is the next window: the same structure, its horizon possibly
    shorter (a window that shrinks to end at a reference's end). The phases
    keep their absolute switch times (the first phase is ``shift`` shorter,
    the last one fills the horizon).

    Args:
        trajectories: also give the returned Result the shifted point's
            trajectories (``t, q, v, a, u``; by default they are the old
            result's and only the raw NLP point, which ``solve`` reads, and
            ``phase_times`` are shifted: the conversion costs more than the
            shift).

    Returns:
        A :class:`Result` whose raw NLP point is the shifted one (usable as
        ``solve(task, warm_start=...)``), or None where the structures differ,
        the result carries no NLP point, or the first phase would vanish.

    Raises:
        ValueError: ``shift`` negative or not finite.
    """
    from .nlp import _entry

    if not (np.isfinite(shift) and shift >= 0):
        raise ValueError(f"shift={shift!r} must be finite and >= 0 (s)")
    raw = getattr(result, "_raw", None) or {}
    key = raw.get("key")
    if key is None or "x" not in raw or key[0] != task.structure_key() or key[1] != transcription \
            or key[2] != constraint_level:
        return None
    e, _ = _entry(task, transcription, constraint_level, key[3])
    tr = e.tr
    if tr.elimination != key[3] or raw["x"].size != tr.nx or raw["lam_g"].size != tr.ng:
        return None
    K = len(task.phases)
    old = [float(b) - float(a) for a, b in result.phase_times]
    old_start = [float(a) for a, _ in result.phase_times]
    H = float(task.horizon)
    if K == 1:
        new = [H]
    else:
        new = list(old)
        # (a duration at its lower bound may sit a rounding error below it)
        new[0] = old[0] - shift
        if new[0] < task.phases[0].min_duration - 1e-6:
            return None
        new[-1] = H - sum(new[:-1])
        if new[-1] < task.phases[-1].min_duration - 1e-6:
            return None
        new = [max(d, p.min_duration) for d, p in zip(new, task.phases)]
    new_start = [old_start[0] + shift + sum(new[:k]) for k in range(K)]
    S = tr.S
    x = np.array(raw["x"], float) / S       # the NLP's (scaled) variables
    lam_x = np.array(raw["lam_x"], float)
    lam_g = np.array(raw["lam_g"], float)
    x_new, lx_new, lg_new = x.copy(), lam_x.copy(), lam_g.copy()

    def positions(b):
        k = b.phase
        N = tr.phases[k].N
        nodes = np.asarray(b.nodes, float)
        h_old = old[k] / (N - 1)
        h_new = new[k] / (N - 1)
        t_new = new_start[k] + nodes * h_new
        return nodes, (t_new - old_start[k]) / h_old

    for groups, vecs in ((_groups(tr, "x"), ((x, x_new), (lam_x, lx_new))), (_groups(tr, "g"), ((lam_g, lg_new),))):
        for g in groups:
            nodes, sp = positions(g.block)
            # every block of the group at once: entry (node position p, row r) of a block
            # from its columns j(p) and j(p) + 1, linearly (clipped to the block's node range)
            sp = np.clip(sp, nodes[0], nodes[-1])
            j = np.clip(np.searchsorted(nodes, sp, side="right") - 1, 0, len(nodes) - 2)
            w = (sp - nodes[j]) / (nodes[j + 1] - nodes[j])
            src0 = g.base + j[g.pos] * g.m
            wf = w[g.pos]
            for src, dst in vecs:
                dst[g.dst] = src[src0] * (1.0 - wf) + src[src0 + g.m] * wf
    for pv in tr.phases:
        if pv.free:
            b = tr.xblock("duration", pv.k)
            x_new[b.start] = new[pv.k] / S[b.start]
    t = np.concatenate([new_start[k] - new_start[0] + np.linspace(0.0, new[k], tr.phases[k].N)
                        for k in range(K)])
    times = tuple((new_start[k] - new_start[0], new_start[k] - new_start[0] + new[k]) for k in range(K))
    out_raw = dict(raw, x=x_new * S, lam_x=lx_new, lam_g=lg_new)
    if trajectories:
        q = np.vstack([tr.view_full(x_new * S, "q", k).T for k in range(K)])
        v = np.vstack([tr.view_full(x_new * S, "v", k).T for k in range(K)])
        a = np.vstack([tr.view_full(x_new * S, "a", k).T for k in range(K)])
        u = np.vstack([tr.view_full(x_new * S, "u", k).T for k in range(K)])
        return dataclasses.replace(result, t=t, q=q, v=v, a=a, u=u, phase_times=times, status="shifted",
                                   success=False, mid=(), _raw=out_raw)
    return dataclasses.replace(result, phase_times=times, status="shifted (NLP point only)", success=False,
                               mid=(), _raw=out_raw)
