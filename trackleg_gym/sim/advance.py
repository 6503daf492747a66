"""The event loop: control steps of any number of rows through their contact events.

:func:`advance_rows` is the one implementation of the event algorithm. It
takes K rows (a single state is a batch of one), each ``x = [q, v, u, dt]``
with its mode step, and works in rounds: per round, the rows still running
are grouped by their mode step once, and each group is handled with one
batched compiled call per stage (the mode step, the event-crossing search,
the entry into the target mode, the release probe) and numpy over its rows
(which event triggers first, where, and whether the entry is plain). Per-row
Python is left to what is rare: a projection that did not converge (the
halving retry), an entry that needs the active-set search or a wedge
(:meth:`~trackleg_gym.sim.switches.ModeSwitches.apply`, served row by row),
the release of a held contact, the event records, failures.

:meth:`~trackleg_gym.sim.Simulator.step` calls it with one row,
:meth:`~trackleg_gym.sim.Simulator.step_batch` with every row of the batch
whose first call shows an event or a failure (the rows without take one
batched call per mode and never come here).
"""

from __future__ import annotations

import math

import numpy as np

from .modestep import ModeStep
from .records import new_event, set_event_state
from .release import RELEASE_TOL
from .roots import find_crossing
from .switches import MAX_EVENTS_PER_STEP, RES_TOL, ModeSwitches

__all__ = ["MAX_HALVINGS", "RETOUCH_TIME", "advance_rows", "release_candidates"]

RETOUCH_TIME = 1e-6
"""A contact that touches the feature it lifted off within this time (s)
stays in contact for the rest of the control step (no lift-off/touch-down
chatter at one instant, which would otherwise end in the Zeno failure)."""
MAX_HALVINGS = 12
"""A step call whose projection does not converge to ``RES_TOL`` (or whose
state is not finite) is retried over half its interval, up to this many times
in one control step (down to dt / 4096 for one interval), before it counts as
a failure: under violent inputs (rates of hundreds of rad/s) the RK4 error of
a full sub-step can exceed what the projection's Gauss-Newton iterations
remove."""


_add = np.add.reduce


def _call(fn, X: np.ndarray) -> np.ndarray:
    """``fn`` at the rows of X: one batched call (a single row: the plain call)."""
    return fn.batch(X) if X.shape[0] > 1 else fn(X[0])[None]


def _serve(gens: list) -> list:
    """Run event-action generators of :class:`ModeSwitches` to their end in
    lock-step: per round, their compiled requests grouped by function, each
    group one batched call (a single request: the plain call). Returns
    their results in order."""
    out: list = [None] * len(gens)
    reqs: dict[int, tuple] = {}
    for k, gen in enumerate(gens):
        try:
            reqs[k] = next(gen)
        except StopIteration as stop:
            out[k] = stop.value
    while reqs:
        groups: dict[tuple, list[int]] = {}
        for k, (fn, _, par) in reqs.items():
            groups.setdefault((id(fn), par is None), []).append(k)
        nxt: dict[int, tuple] = {}
        for (_, plain), ks in groups.items():
            fn = reqs[ks[0]][0]
            if plain:
                res = list(_call(fn, np.array([reqs[k][1] for k in ks])))
            else:
                res = [find_crossing(fn, reqs[k][1], reqs[k][2]) for k in ks]
            for k, r in zip(ks, res):
                try:
                    nxt[k] = gens[k].send(r)
                except StopIteration as stop:
                    out[k] = stop.value
        reqs = nxt
    return out


class _Rows:
    """The rows of one :func:`advance_rows` call and their records (see there)."""

    def __init__(self, sw: ModeSwitches, X: np.ndarray, mss: list, Ys: list, ts: list, budget: int):
        K = len(mss)
        self.sw = sw
        self.X = X
        self.n = mss[0].n if K else 0
        self.ms = list(mss)
        self.y = list(Ys)
        self.t = [float(t) for t in ts]
        self.rest = [0.0] * K  # time still to integrate after the current call's interval (halvings)
        self.halvings = [0] * K
        self.calls = [0] * K
        self.budget = budget
        self.events: list[list] = [[] for _ in range(K)]
        self.held: list[set | None] = [None] * K  # held (contact, kind) pairs
        self.pending: list[set | None] = [None] * K  # held pairs awaiting their release
        self.lifted: list[dict | None] = [None] * K  # contact -> (feature, time) of its last lift-off
        self.out: list = [None] * K

    # ------------------------------------------------------------------ endings
    def fail(self, k: int, xf: np.ndarray, msf: ModeStep, msg: str) -> None:
        n = self.n
        xx = xf.copy()
        xx[-1] = 0.0
        yf = msf.fn(xx)
        self.out[k] = (xf[:n].copy(), xf[n : 2 * n].copy(), self.t[k], msf, (yf if np.isfinite(yf).all() else None),
                       self.events[k], msg)

    def fail_at(self, k: int, q, v, msf: ModeStep, msg: str) -> None:
        xe = self.X[k].copy()
        xe[: self.n], xe[self.n : 2 * self.n] = q, v
        self.fail(k, xe, msf, msg)

    # ------------------------------------------------------------------ one round of one mode
    def round(self, ms: ModeStep, R: list[int]) -> list[int]:
        """One round of the rows ``R`` (all in mode step ``ms``); returns the rows still running."""
        sw, X, n = self.sw, self.X, self.n
        if any(self.calls[k] >= self.budget for k in R):
            keep = []
            for k in R:
                if self.calls[k] >= self.budget:
                    self.fail(k, X[k], ms, sw.zeno_message(self.events[k]))
                else:
                    keep.append(k)
            R = keep
            if not R:
                return []
        ys = self.y
        need = [i for i, k in enumerate(R) if ys[k] is None]
        if len(need) == len(R):
            Y = _call(ms.fn, X[R] if len(R) > 1 else X[R[0] : R[0] + 1])
        elif len(R) == 1:
            Y = ys[R[0]][None]
        else:
            Y = np.empty((len(R), ms.fn.ny))
            for i, k in enumerate(R):
                if ys[k] is not None:
                    Y[i] = ys[k]
            if need:
                Y[need] = _call(ms.fn, X[[R[i] for i in need]])
        running: list[int] = []
        # a finite sum: every value finite (a sum that overflows counts as not finite: then
        # failure_message and the halving decide, as for a non-finite value)
        rsl, resl = _add(Y, 1).tolist(), Y[:, ms.i_res].tolist()
        if math.isfinite(sum(rsl)) and max(resl) <= RES_TOL:  # the common case: every row good
            good = None  # (a finite sum of the row sums: every row sum finite)
        else:
            good = [math.isfinite(sm) and r <= RES_TOL for sm, r in zip(rsl, resl)]
        if good is not None and not all(good):
            for i in [i for i, g in enumerate(good) if not g]:
                k = R[i]
                x = X[k]
                if self.halvings[k] < MAX_HALVINGS and float(x[-1]) > 0.0:
                    # the projection did not converge (or the state is not finite): the integration
                    # error of this interval is too large for the projection's Gauss-Newton
                    # iterations; retry its first half, the rest after it
                    h = 0.5 * float(x[-1])
                    self.rest[k] += float(x[-1]) - h
                    x[-1] = h
                    self.halvings[k] += 1
                    ys[k] = None
                    running.append(k)
                else:
                    self.fail(k, x, ms, sw.failure_message(Y[i], ms) or "non-finite values")
            gi = [i for i, g in enumerate(good) if g]
            R = [R[i] for i in gi]
            Y = Y[gi]
            if not R:
                return running
        ne = ms.layout.n_events
        held, pending = self.held, self.pending
        # per row: the first triggering boundary and the event crossing first there (at boundary 0:
        # the deepest in units of its tolerance; else the earliest linear-interpolation fraction;
        # ties to the lowest column), in Python floats
        ev: dict[int, tuple[int, int, float]] = {}  # row position -> (boundary, column, score)
        rels: dict[int, tuple] = {}
        if ne:
            E = Y[:, ms.sl_e]
            ri, pi = (E < ms.tol_flat).nonzero()  # the triggering (row, boundary-major column) pairs
            tl = ms.tol_list
            by_row: dict[int, list[int]] = {}
            for i, p in zip(ri.tolist(), pi.tolist()):
                hr = by_row.get(i)
                if hr is None:
                    by_row[i] = [p]
                else:
                    hr.append(p)
            for i, hl in by_row.items():  # hl: (boundary, column) pairs, boundary-major
                hk = held[R[i]]
                if hk:
                    hc = {ms.hold_col[h] for h in hk if h in ms.hold_col}
                    if hc:
                        hl = [p for p in hl if p % ne not in hc]
                        if not hl:
                            continue
                j = hl[0] // ne
                lo = j * ne
                ye = E[i]
                best, col = math.inf, -1
                for p in hl:
                    if p >= lo + ne:
                        break
                    c = p - lo
                    if j == 0:
                        sc = ye.item(c) / tl[c]
                    else:
                        g0 = ye.item(p - ne)
                        sc = g0 / max(g0 - ye.item(p), 1e-300) if g0 > 0 else 0.0
                    if col < 0 or sc < best:
                        best, col = sc, c
                ev[i] = (j, col, best)
        pend = [(i, X[k], Y[i], pending[k]) for i, k in enumerate(R) if pending[k]]
        if pend:
            rels = release_candidates(sw, ms, pend)
        applies: list[tuple] = []  # (k, col, qe, ve, te, rem, output kept if held, from_release)
        crossing: list[tuple] = []  # (k, i, j, col)
        releasing: list[tuple] = []  # (k, i, release candidate)
        for i, k in enumerate(R):
            e = ev.get(i)
            rel = rels.get(i)
            x = X[k]
            if e is None and rel is None:
                if self.rest[k] > 0.0:  # a halved interval done: on to the rest of the step
                    y = Y[i]
                    self.t[k] += float(x[-1])
                    x[: 2 * n] = y[: 2 * n]
                    x[-1] = self.rest[k]
                    self.rest[k] = 0.0
                    ys[k] = None
                    running.append(k)
                else:
                    y = Y[i]
                    self.out[k] = (y[:n], y[n : 2 * n], self.t[k] + float(x[-1]), ms, y, self.events[k], None)
                continue
            if rel is not None and (e is None or rel[0] < e[0] or (rel[0] == e[0] and rel[1] < e[2])):
                releasing.append((k, i, rel))  # a held contact's release becomes consistent first
                continue
            j, col, _ = e
            if j == 0:  # triggered at the call's start: the event is at its state (no search)
                applies.append((k, col, x[:n].copy(), x[n : 2 * n].copy(), self.t[k], float(x[-1]) + self.rest[k],
                                Y[i] if self.rest[k] == 0.0 else None, False))
                self.rest[k] = 0.0
            else:
                crossing.append((k, i, j, col))
        if releasing:
            self._release(ms, Y, releasing, applies, running)
        if crossing:
            self._locate(ms, Y, crossing, applies)
        if applies:
            running.extend(self._apply(ms, applies))
        return running

    def _locate(self, ms: ModeStep, Y: np.ndarray, crossing: list, applies: list) -> None:
        """The event crossings of the rows ``crossing`` (k, position in Y, boundary, column) inside
        their sub-step: one batched compiled search."""
        X, n, ns, ne = self.X, self.n, ms.substeps, ms.layout.n_events
        XX = X[[k for k, *_ in crossing]] if len(crossing) > 1 else X[crossing[0][0]][None].copy()
        o = ms.layout.off_events
        pars = []
        for r, (k, i, j, col) in enumerate(crossing):
            if j > 1:
                XX[r, : 2 * n] = Y[i, ms.layout.bound(j - 1)]
            span = float(X[k, -1])
            pars.append((span / ns, j, Y.item(i, o + (j - 1) * ne + col), Y.item(i, o + j * ne + col),
                         0.1 * ms.tol_list[col], span, ms.event_index[col]))
        sub = ms.sub_fn()
        got = sub.crossing_batch(XX, np.array(pars)) if len(crossing) > 1 else None
        if got is None:
            res = [find_crossing(sub, XX[r], pars[r]) for r in range(len(crossing))]
        else:
            tau, YB, fin = got
            res = [(tv, (YB[r] if f else None)) for r, (tv, f) in enumerate(zip(tau.tolist(), fin.tolist()))]
        for (k, _, _, col), (tau, yb) in zip(crossing, res):
            if yb is None:
                self.fail(k, X[k], ms, f"numerical failure while locating a {ms.specs[col].kind} event")
                continue
            rem = max(0.0, float(X[k, -1]) - tau) + self.rest[k]
            self.rest[k] = 0.0
            applies.append((k, col, yb[:n].copy(), yb[n : 2 * n].copy(), self.t[k] + tau, rem, None, False))

    def _release(self, ms: ModeStep, Y: np.ndarray, releasing: list, applies: list, running: list) -> None:
        """The releases of held contacts inside their calls (rows ``releasing``: (k, position in Y,
        candidate of :func:`release_candidates`)): located by the compiled root search on the
        free-flight gap acceleration (one batched call per release-search function); each row
        is appended to ``applies`` (its release applied), or goes on from the release instant
        (``running``), or failed."""
        X, n, ns = self.X, self.n, ms.substeps
        groups: dict[int, list] = {}
        for it in releasing:
            groups.setdefault(id(it[2][5]), []).append(it)
        for part in groups.values():
            fn = part[0][2][5]
            XX = X[[k for k, _, _ in part]]
            pars = []
            for r, (k, i, (j, _, _, _, Er, _)) in enumerate(part):
                if j > 1:
                    XX[r, : 2 * n] = Y[i, ms.layout.bound(j - 1)]
                span = float(X[k, -1])
                pars.append((span / ns, j, float(Er[j - 1]) if j > 0 else 0.0, float(Er[j]), 0.1 * RELEASE_TOL,
                             span, fn.ny - 1))
            got = fn.crossing_batch(XX, np.array(pars)) if len(part) > 1 else None
            if got is None:
                res = [find_crossing(fn, XX[r], pars[r]) for r in range(len(part))]
            else:
                tau, YB, fin = got
                res = [(tv, (YB[r] if f else None)) for r, (tv, f) in enumerate(zip(tau.tolist(), fin.tolist()))]
            for (k, _, (_, _, key, col, _, _)), (tau, yb) in zip(part, res):
                x = X[k]
                if yb is None:
                    self.fail(k, x, ms, "numerical failure while locating a release")
                    continue
                qe, ve = yb[:n].copy(), yb[n : 2 * n].copy()
                te = self.t[k] + tau
                rem = max(0.0, float(x[-1]) - tau) + self.rest[k]
                self.rest[k] = 0.0
                self.calls[k] += 1
                self.t[k] = te
                self.pending[k].discard(key)
                self.held[k].discard(key)
                c = ms.contact_index_of.get(key[0])
                if c is not None and yb[ms.sl_f][2 * c + 1] >= 0.0:
                    # compressive again before release became consistent: no longer held (its
                    # lift-off event decides from here)
                    x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
                    self.y[k] = None
                    running.append(k)
                    continue
                applies.append((k, col, qe, ve, te, rem, None, True))

    # ------------------------------------------------------------------ applying events
    def _apply(self, ms: ModeStep, items: list) -> list[int]:
        """Apply the located events ``items`` of rows in mode step ``ms``: per event column,
        the plain entry of all its rows in one batched call, :meth:`ModeSwitches.apply`
        for the rest; then the release probes; returns the rows still running."""
        sw, X, n = self.sw, self.X, self.n
        results: dict[int, object] = {}
        gens: dict[int, object] = {}
        by_col: dict[int, list[int]] = {}
        for p, it in enumerate(items):
            by_col.setdefault(it[1], []).append(p)
        for col, ps in by_col.items():
            plain = sw.plain_target(ms, col)
            if plain is None:
                for p in ps:
                    k, _, qe, ve, te = items[p][:5]
                    gens[p] = sw.apply(ms, col, qe, ve, te, X[k, 2 * n : -1], self.held[k])
                continue
            target, prev, probe = plain
            sp = ms.specs[col]
            QV = np.empty((len(ps), 2 * n))
            for r, p in enumerate(ps):
                QV[r, :n] = items[p][2]
                QV[r, n:] = items[p][3]
            Yn = _call(target.enter_fn(), QV)
            # the plain path's test: the compiled entry converged (a finite sum: every value
            # finite) and, for a touch-down, its impact pulls on no other contact (held-in-contact
            # ones excepted); any other row takes ModeSwitches.apply from this entry on
            ok = [math.isfinite(sm) and r <= RES_TOL for sm, r in zip(_add(Yn[:, : 2 * n], 1).tolist(),
                                                                        Yn[:, -1].tolist())]
            if sp.kind == "touch-down" and target.active:
                others = [(a, c) for a, c in enumerate(target.active) if c != sp.contact]
                for r, (p, imp) in enumerate(zip(ps, Yn[:, 2 * n + 1 : -1 : 2].tolist())):
                    if not ok[r]:
                        continue
                    tol = 1e-9 * (1.0 + max(abs(b) for b in imp))
                    hk = self.held[items[p][0]]
                    if any(imp[a] < -tol and not (hk and (c, "lift-off") in hk) for a, c in others):
                        ok[r] = False
            for r, p in enumerate(ps):
                k, _, qe, ve, te = items[p][:5]
                yn = Yn[r]
                if ok[r]:
                    results[p] = (yn[:n], yn[n : 2 * n], target,
                                  [new_event(te, sp.contact, sp.feature, sp.kind, prev)], probe)
                else:  # the rest of the plain path (the numeric entry, the impact's active set)
                    first = (yn[:n], yn[n : 2 * n], yn[2 * n : -1].reshape(-1, 2), float(yn[-1]))
                    gens[p] = sw.apply(ms, col, qe, ve, te, X[k, 2 * n : -1], self.held[k], first)
        if gens:  # the rows for ModeSwitches.apply itself, in lock-step
            for p, res in zip(gens, _serve(list(gens.values()))):
                results[p] = res
        # release probes: does a released contact move away from its feature?
        sep: dict[int, bool] = {}
        probes: dict[tuple, list[int]] = {}
        for p, it in enumerate(items):
            res = results[p]
            if not isinstance(res, str) and res[4] is not None and not it[7]:
                probes.setdefault((id(res[2]), res[4]), []).append(p)
        for (_, (c, f)), ps in probes.items():
            target = results[ps[0]][2]
            XP = np.empty((len(ps), X.shape[1]))
            for r, p in enumerate(ps):
                XP[r, :n] = results[p][0]
                XP[r, n : 2 * n] = results[p][1]
                XP[r, 2 * n : -1] = X[items[p][0], 2 * n : -1]
            for p, s in zip(ps, sw.separates_batch(target, XP, c, f).tolist()):
                sep[p] = s
        running = []
        for p, (k, col, qe, ve, te, rem, ykeep, from_release) in enumerate(items):
            res = results[p]
            self.t[k] = te
            if isinstance(res, str):
                self.fail_at(k, qe, ve, ms, res)
                continue
            qn, vn, target, new_evs, _ = res
            x = X[k]
            if not from_release:
                self.calls[k] += 1
            if not sep.get(p, True):
                # released, the contact would sink back at once: held, tensile, until release
                # becomes consistent (the release search, sim.release) or the step ends
                sp = ms.specs[col]
                if self.held[k] is None:
                    self.held[k], self.pending[k] = set(), set()
                self.held[k].add((sp.contact, sp.kind))
                self.pending[k].add((sp.contact, sp.kind))
                x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
                self.y[k] = ykeep  # (at the call's start: the next call is this call again, its output kept)
                running.append(k)
                continue
            for e in new_evs:
                if e.kind == "lift-off":
                    if self.lifted[k] is None:
                        self.lifted[k] = {}
                    self.lifted[k][e.contact] = (e.feature, e.time)
                elif e.kind == "touch-down" and self.lifted[k]:
                    lf = self.lifted[k].get(e.contact)
                    if lf is not None and lf[0] == e.feature and e.time - lf[1] <= RETOUCH_TIME:
                        if self.held[k] is None:
                            self.held[k], self.pending[k] = set(), set()
                        self.held[k].add((e.contact, "lift-off"))  # back on it at once: stays in contact
                        self.pending[k].discard((e.contact, "lift-off"))
            self.events[k].extend(set_event_state(new_evs, qn, vn))
            self.ms[k] = target
            x[:n], x[n : 2 * n], x[-1] = qn, vn, rem
            self.y[k] = None
            running.append(k)
        return running


def advance_rows(sw: ModeSwitches, X: np.ndarray, mss: list, Ys: list | None = None, ts: list | None = None,
                 budget: int = MAX_EVENTS_PER_STEP) -> list:
    """Integrate K rows (``X[k] = [q, v, u, dt]``, mode step ``mss[k]``,
    start time ``ts[k]``) over their ``dt`` through their contact events.

    Per row, as for one state: the mode's compiled step; if its projection
    failed (or the state is not finite), the call is retried over half its
    interval, then the rest (:data:`MAX_HALVINGS`); if an event function
    triggers, the first triggering sub-step boundary and the event crossing
    first there (at boundary 0: the deepest in units of its tolerance; else
    the earliest linear-interpolation fraction; ties to the lowest column)
    are located by the root search of :mod:`trackleg_gym.sim.roots`, the
    event is applied (:class:`ModeSwitches`) and the rest of the interval is
    the next call. A released contact that would sink back at once is held,
    tensile, and let go where release becomes consistent
    (:func:`release_candidates`, located by the same root search); a contact
    back on the feature it left within :data:`RETOUCH_TIME` stays on it. More
    than ``budget`` events in one step end the row with the Zeno failure.
    The rows are grouped by mode step once per round and each stage is one
    batched call per group (module doc), so a row's decisions do not depend
    on the other rows (to the SIMD lane kernel's ~1e-13 rounding).

    Args:
        sw: the simulator's event actions.
        X: (K, nx) float64 ``[q, v, u, dt]`` per row (the rows' working
            copy: modified).
        mss: the K mode steps at the start.
        Ys: per row ``ms.fn(x)`` if already evaluated, else None.
        ts: the K start times (s; default 0).
        budget: events per step before the Zeno failure.

    Returns:
        Per row (q, v, t, mode step, y, events, failure): the end state, its
        time, the end mode's step and its output at the end state (None if
        that is not finite), the events and None or the failure message (then
        q, v are the last good state).
    """
    K = len(mss)
    rows = _Rows(sw, X, mss, list(Ys) if Ys is not None else [None] * K, list(ts) if ts is not None else [0.0] * K,
                 budget)
    active = list(range(K))
    while active:
        groups: dict[int, list[int]] = {}
        for k in active:
            groups.setdefault(id(rows.ms[k]), []).append(k)
        nxt: list[int] = []
        for R in groups.values():
            nxt.extend(rows.round(rows.ms[R[0]], R))
        active = nxt
    return rows.out


def release_candidates(sw: ModeSwitches, ms: ModeStep, rows: list) -> dict:
    """Per row ``(key, x, y, pending)`` of calls ``x -> y`` of ``ms``: the
    held contact (of ``pending``) whose release becomes consistent first in
    the call: its free-flight gap acceleration (:mod:`trackleg_gym.sim.release`)
    at the sub-step boundaries (one batched call per release function for
    all rows), the first boundary where it exceeds
    :data:`~trackleg_gym.sim.release.RELEASE_TOL` and the score there (as
    for the event columns: at boundary 0 the depth in units of the
    tolerance, else the linear-interpolation fraction). Returns ``{key:
    (boundary, score, hold key, event column, event values (substeps + 1,),
    release-search function (``ModeSwitches.release_search``: the value at
    its last output))}`` for the rows that have one."""
    n, ns = ms.n, ms.substeps
    want: dict[int, list] = {}  # id(release function) -> [(row, hold key, column, function)]
    for r, (_, _, _, pending) in enumerate(rows):
        for key in sorted(pending):
            col = ms.hold_col.get(key)
            if col is None:
                continue
            _, fnr = sw.release_target(ms, col)
            if fnr is not None:
                want.setdefault(id(fnr), []).append((r, key, col, fnr))
    found: dict[int, list] = {}
    for items in want.values():
        fnr = items[0][3]
        X = np.empty((len(items), ns + 1, fnr.nx))
        ob = ms.layout.off_bounds  # the inner boundaries' [q; v], consecutive in y
        for m, (r, _, _, _) in enumerate(items):
            _, x, y, _ = rows[r]
            X[m, 0, : 2 * n] = x[: 2 * n]
            X[m, 1:ns, : 2 * n] = y[ob : ob + (ns - 1) * 2 * n].reshape(ns - 1, 2 * n)
            X[m, ns, : 2 * n] = y[: 2 * n]
            X[m, :, 2 * n :] = x[2 * n : -1]
        RR = -fnr.batch(X.reshape(-1, fnr.nx))[:, 0].reshape(len(items), ns + 1)
        for m, (r, key, col, _) in enumerate(items):
            R = RR[m]
            trig = np.flatnonzero(R < -RELEASE_TOL)
            if trig.size == 0:
                continue
            j = int(trig[0])
            if j == 0:
                score = float(R[0]) / RELEASE_TOL
            else:
                g0, g1 = float(R[j - 1]), float(R[j])
                score = g0 / max(g0 - g1, 1e-300) if g0 > 0 else 0.0
            found.setdefault(r, []).append((j, score, key, col, R, fnr))
    out = {}
    for r, cands in found.items():
        best = None
        for j, score, key, col, R, _ in sorted(cands, key=lambda c: c[2]):  # (in the order of the keys)
            if best is None or (j, score) < (best[0], best[1]):
                best = (j, score, key, col, R, sw.release_search(ms, col))
        out[rows[r][0]] = best
    return out
