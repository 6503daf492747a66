"""The event loop: a control step through its contact events.

:func:`advance_steps` is the one implementation of the event algorithm, for
one state. It is a generator that hands out its compiled mode-step calls and
event-crossing searches, ``(function, input, None)`` or ``(function, input,
crossing parameters)``, and takes their results back, so that the same
decisions can be driven for one state (:func:`advance`: each request served
at once) or for many in lock-step (:func:`advance_batch`: per round, the
requests of every row grouped by function and served by one batched
compiled call each, the SIMD lane kernel and OpenMP threads included). It is
the vmap of this loop, not a second copy of it: the single-state
:meth:`~trackleg_gym.sim.Simulator.step` and every event row of
:meth:`~trackleg_gym.sim.Simulator.step_batch` run the same generator (the
rows of a batch without events take one batched compiled call per mode and
never come here).
"""

from __future__ import annotations

import math

import numpy as np

from .modestep import ModeStep
from .records import set_event_state
from .release import RELEASE_TOL
from .roots import find_crossing
from .switches import MAX_EVENTS_PER_STEP, RES_TOL, ModeSwitches

__all__ = ["MAX_HALVINGS", "RETOUCH_TIME", "advance", "advance_batch", "advance_steps", "release_candidate"]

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


def advance_steps(sw: ModeSwitches, x: np.ndarray, ms: ModeStep, t: float, y: np.ndarray | None = None,
                  events: list | None = None, held: set[tuple[str, str]] | None = None,
                  lifted: dict[str, tuple[str, float]] | None = None, budget: int = MAX_EVENTS_PER_STEP,
                  pending: set[tuple[str, str]] | None = None):
    """Integrate one state (``x = [q, v, u, dt]``, mode step ``ms``, time
    ``t``) over its ``dt`` through its contact events.

    Per call: the mode's compiled step; if its projection failed (or the
    state is not finite), the call is retried over half its interval, then
    the rest (:data:`MAX_HALVINGS`); if an event function triggers, the first
    triggering sub-step boundary and the event crossing first there (at
    boundary 0: the deepest in units of its tolerance; else the earliest
    linear-interpolation fraction; ties to the lowest column) are located by
    :func:`~trackleg_gym.sim.roots.find_crossing`, the event is applied
    (:meth:`ModeSwitches.apply`) and the rest of the interval is the next
    call. A released contact that would sink back at once is held, tensile,
    and let go where release becomes consistent (:func:`release_candidate`,
    located by the same root search). Every row of
    :meth:`~trackleg_gym.sim.Simulator.step_batch` with an event goes through
    this same function.

    Args:
        sw: the simulator's event actions.
        x: ``[q, v, u, dt]`` (not modified).
        ms: the mode step at the start.
        t: the start time (s).
        y: ``ms.fn(x)`` if already evaluated.
        events, held, lifted, budget, pending: the row's record so far
            (events are appended to ``events``; ``held``: held (contact,
            kind) pairs; ``lifted``: contact -> (feature, time) of its last
            lift-off; ``pending``: held pairs awaiting their release).

    Returns:
        (q, v, t, mode step, y, events, failure): the end state, its time,
        the end mode's step and its output at the end state (None if that is
        not finite), the events and None or the failure message (then q, v
        are the last good state).
    """
    n = ms.n
    x = x.copy()
    events = [] if events is None else events
    held = set() if held is None else held
    lifted = {} if lifted is None else lifted
    pending = set() if pending is None else pending  # held contacts awaiting their release

    def fail(xf, msf, msg):
        xx = xf.copy()
        xx[-1] = 0.0
        yf = msf.fn(xx)
        return xf[:n].copy(), xf[n : 2 * n].copy(), t, msf, (yf if np.isfinite(yf).all() else None), events, msg

    rest = 0.0  # time still to integrate after this call's interval (halving retries)
    halvings = 0
    calls = 0
    while calls < budget:
        if y is None:
            y = yield (ms.fn, x, None)
        if not (math.isfinite(y.sum()) and y[ms.i_res] <= RES_TOL):
            if halvings < MAX_HALVINGS and float(x[-1]) > 0.0:
                # the projection did not converge (or the state is not finite): the
                # integration error of this interval is too large for the projection's
                # Gauss-Newton iterations; retry its first half, the rest after it
                h = 0.5 * float(x[-1])
                rest += float(x[-1]) - h
                x[-1] = h
                halvings += 1
                y = None
                continue
            return fail(x, ms, sw.failure_message(y, ms) or "non-finite values")
        ne = ms.layout.n_events
        if ne:
            ye = y[ms.sl_e]
            hl = np.flatnonzero(ye < ms.tol_flat).tolist()  # (boundary, column) pairs, boundary-major
            if held and hl:
                hc = {ms.hold_col[h] for h in held if h in ms.hold_col}
                if hc:
                    hl = [p for p in hl if p % ne not in hc]
        if not ne:
            hl = []
        rel = release_candidate(sw, ms, x, y, pending) if pending else None
        if not hl and rel is None:
            if rest > 0.0:  # a halved interval done: on to the rest of the step
                t += float(x[-1])
                x[:n], x[n : 2 * n], x[-1] = y[:n], y[n : 2 * n], rest
                rest = 0.0
                y = None
                continue
            return y[:n], y[n : 2 * n], t + float(x[-1]), ms, y, events, None
        col = -1
        if hl:
            # first triggering boundary and the event crossing first there (as in _advance_many;
            # in Python floats: the same divisions and comparisons, ties to the lowest column)
            j = hl[0] // ne
            lo = j * ne
            c = [p - lo for p in hl if p < lo + ne]
            el = ye.tolist()
            if j == 0:
                tl = ms.tol_list
                sc = [el[k] / tl[k] for k in c]
            else:
                o = lo - ne
                sc = [(el[o + k] / max(el[o + k] - el[lo + k], 1e-300) if el[o + k] > 0 else 0.0) for k in c]
            col = c[sc.index(min(sc))]
        if rel is not None and (col < 0 or rel[0] < j or (rel[0] == j and rel[1] < min(sc))):
            # a held contact's release becomes consistent first
            j, _, key, col, Er, value = rel
            s0 = x[: 2 * n] if j <= 1 else y[ms.layout.bound(j - 1)]
            xx = x.copy()
            xx[: 2 * n] = s0
            tau, yb = find_crossing(ms.sub_fn(), xx, (float(x[-1]) / ms.substeps, j,
                                    float(Er[j - 1]) if j > 0 else 0.0, float(Er[j]), 0.1 * RELEASE_TOL,
                                    float(x[-1]), -1), value)
            if yb is None:
                return fail(x, ms, "numerical failure while locating a release")
            qe, ve = yb[:n].copy(), yb[n : 2 * n].copy()
            te = t + tau
            rem = max(0.0, float(x[-1]) - tau) + rest
            rest = 0.0
            calls += 1
            t = te
            pending.discard(key)
            held.discard(key)
            k = ms.contact_index_of.get(key[0])
            if k is not None and yb[ms.sl_f][2 * k + 1] >= 0.0:
                # compressive again before release became consistent: no longer held (its
                # lift-off event decides from here)
                x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
                y = None
                continue
            res = yield from sw.apply(ms, col, qe, ve, te, x[2 * n : -1], held)
            if isinstance(res, str):
                xe = x.copy()
                xe[:n], xe[n : 2 * n] = qe, ve
                return fail(xe, ms, res)
            qn, vn, target, new_evs, _ = res  # (consistent by construction: no release probe)
            for e in new_evs:
                if e.kind == "lift-off":
                    lifted[e.contact] = (e.feature, e.time)
            events.extend(set_event_state(new_evs, qn, vn))
            ms = target
            x[:n], x[n : 2 * n], x[-1] = qn, vn, rem
            y = None
            continue
        if j == 0:  # triggered at the call's start: the event is at its state (no search)
            tau, qe, ve = 0.0, x[:n].copy(), x[n : 2 * n].copy()
        else:
            xx = x.copy()
            if j > 1:
                xx[: 2 * n] = y[ms.layout.bound(j - 1)]
            tau, yb = yield (ms.sub_fn(), xx, (float(x[-1]) / ms.substeps, j, el[(j - 1) * ne + col],
                                               el[j * ne + col], 0.1 * ms.tol_list[col], float(x[-1]),
                                               ms.event_index[col]))
            if yb is None:
                return fail(x, ms, f"numerical failure while locating a {ms.specs[col].kind} event")
            qe, ve = yb[:n].copy(), yb[n : 2 * n].copy()
        same = j == 0 and rest == 0.0  # held below: the next call is this call again (its y kept)
        te = t + tau
        res = yield from sw.apply(ms, col, qe, ve, te, x[2 * n : -1], held)
        t = te
        if isinstance(res, str):
            xe = x.copy()
            xe[:n], xe[n : 2 * n] = qe, ve
            return fail(xe, ms, res)
        qn, vn, target, new_evs, probe = res
        rem = max(0.0, float(x[-1]) - tau) + rest
        rest = 0.0
        calls += 1
        if probe is not None and not (yield from sw.separates(target, qn, vn, x[2 * n : -1], *probe)):
            # released, the contact would sink back at once: held, tensile, until release
            # becomes consistent (the release search, sim.release) or the step ends
            sp = ms.specs[col]
            held.add((sp.contact, sp.kind))
            pending.add((sp.contact, sp.kind))
            x[:n], x[n : 2 * n], x[-1] = qe, ve, rem
            if same:
                continue  # (y is this interval's output from this state: held, it is the next call's)
        else:
            for e in new_evs:
                if e.kind == "lift-off":
                    lifted[e.contact] = (e.feature, e.time)
                elif e.kind == "touch-down":
                    lf = lifted.get(e.contact)
                    if lf is not None and lf[0] == e.feature and e.time - lf[1] <= RETOUCH_TIME:
                        held.add((e.contact, "lift-off"))  # back on it at once: stays in contact
                        pending.discard((e.contact, "lift-off"))
            events.extend(set_event_state(new_evs, qn, vn))
            ms = target
            x[:n], x[n : 2 * n], x[-1] = qn, vn, rem
        y = None
    return fail(x, ms, sw.zeno_message(events))


def _serve(fn, x: np.ndarray, par):
    """One request of :func:`advance_steps`: a compiled call or a crossing search."""
    if par is None:
        return fn(x)
    return find_crossing(fn, x, par)


def advance(sw: ModeSwitches, x: np.ndarray, ms: ModeStep, t: float, y: np.ndarray | None = None):
    """:func:`advance_steps` of one state, its requests served one at a time;
    returns its result."""
    gen = advance_steps(sw, x, ms, t, y)
    try:
        req = next(gen)
        while True:
            req = gen.send(_serve(*req))
    except StopIteration as stop:
        return stop.value


def advance_batch(gens: list) -> list:
    """Drive the :func:`advance_steps` generators of many states in lock-step:
    per round, the pending requests grouped by (function, kind), each group
    one batched compiled call (``fn.batch`` or ``fn.crossing_batch``; a
    single request served alone). Returns the results in order."""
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
            if len(ks) == 1:
                res = [_serve(*reqs[ks[0]])]
            elif plain:
                res = fn.batch(np.array([reqs[k][1] for k in ks]))
            else:
                got = fn.crossing_batch(np.array([reqs[k][1] for k in ks]), np.array([reqs[k][2] for k in ks]))
                if got is None:
                    res = [_serve(*reqs[k]) for k in ks]
                else:
                    tau, Y, fin = got
                    res = [(tv, (Y[i] if f else None)) for i, (tv, f) in enumerate(zip(tau.tolist(), fin.tolist()))]
            for k, r in zip(ks, res):
                try:
                    nxt[k] = gens[k].send(r)
                except StopIteration as stop:
                    out[k] = stop.value
        reqs = nxt
    return out


def release_candidate(sw: ModeSwitches, ms: ModeStep, x: np.ndarray, y: np.ndarray, pending: set):
    """The held contact (of ``pending``) whose release becomes consistent
    first in the call ``x -> y`` of ``ms``: its free-flight gap
    acceleration (:mod:`trackleg_gym.sim.release`) at the sub-step
    boundaries, the first boundary where it exceeds
    :data:`~trackleg_gym.sim.release.RELEASE_TOL` and the score there (as
    for the event columns: at boundary 0 the depth in units of the
    tolerance, else the linear-interpolation fraction). Returns (boundary,
    score, hold key, event column, event values (substeps + 1,),
    value function of a one-sub-step output) or None."""
    n, ns = ms.n, ms.substeps
    u = x[2 * n : -1]
    best = None
    for key in sorted(pending):
        col = ms.hold_col.get(key)
        if col is None:
            continue
        _, fnr = sw.release_target(ms, col)
        if fnr is None:
            continue
        X = np.empty((ns + 1, fnr.nx))
        X[0, : 2 * n] = x[: 2 * n]
        for j in range(1, ns):
            X[j, : 2 * n] = y[ms.layout.bound(j)]
        X[ns, : 2 * n] = y[: 2 * n]
        X[:, 2 * n :] = u
        R = -fnr.batch(X)[:, 0]  # (one call for the ns + 1 boundaries)
        trig = np.flatnonzero(R < -RELEASE_TOL)
        if trig.size == 0:
            continue
        j = int(trig[0])
        if j == 0:
            score = float(R[0]) / RELEASE_TOL
        else:
            g0, g1 = float(R[j - 1]), float(R[j])
            score = g0 / max(g0 - g1, 1e-300) if g0 > 0 else 0.0
        if best is None or (j, score) < (best[0], best[1]):
            def value(yy, fnr=fnr, u=u):
                xr = np.concatenate([yy[: 2 * n], u])
                return -float(fnr(xr)[0])

            best = (j, score, key, col, R, value)
    return best
