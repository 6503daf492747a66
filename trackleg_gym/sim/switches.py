"""Mode switches and impacts: what a contact event does to the state.

:class:`ModeSwitches` applies one located event (:mod:`trackleg_gym.sim.events`)
of a mode step: the target mode, the mode entry (compiled projection and
plastic impact, with the numeric path of :func:`enter_mode` as a fallback), the
impact's active set (an impact may not pull on another contact), the wedge of
a concave corner (:mod:`trackleg_gym.sim.wedge`) and the release probe that
says whether a released contact moves away from its feature. The state
helpers :func:`impact` and :func:`project_state` are public.
"""

from __future__ import annotations

import math
import weakref
from itertools import combinations

import numpy as np

from ..model.robot import Dynamics, Mode, Robot
from ..terrain import Terrain
from .events import ContactEvent
from .modestep import ModeStep, mode_step
from .records import new_event
from .wedge import concave_neighbours

__all__ = ["MAX_EVENTS_PER_STEP", "RES_TOL", "ModeSwitches", "check_vector", "enter_mode", "impact", "project_state",
           "separated", "terrain_features"]

RES_TOL = 1e-8
"""Max ``|phi|`` after a projection before it counts as a failure (m, rad)."""
MAX_EVENTS_PER_STEP = 32
"""Contact events (and held releases) in one control step before the Zeno failure."""


def _pack(q, v, u, dt) -> np.ndarray:
    return np.concatenate([q, v, u, [dt]])


def _entered(target: ModeStep, q, v):
    """The compiled entry into ``target``'s mode as a request of the event loop
    (:mod:`trackleg_gym.sim.advance`): (q1, v1, impulses (n_active, 2), res)."""
    n = len(q)
    y = yield (target.enter_fn(), np.concatenate([q, v]), None)
    return y[:n], y[n : 2 * n], y[2 * n : -1].reshape(-1, 2), float(y[-1])


def impact(dyn: Dynamics, q: np.ndarray, v_minus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plastic impact into ``dyn``'s mode: ``[[M, -A^T], [A, 0]] [v+; Lambda]
    = [M v-; 0]`` (the M-weighted projection of ``v-`` onto ``A v = 0``; M is
    singular in the massless wheel contact coordinates, the KKT matrix is not).

    Returns:
        (v+, Lambda) with Lambda the constraint impulses (N s, per row of A).

    Raises:
        numpy.linalg.LinAlgError: singular KKT matrix.
    """
    M, _, _, A, _ = dyn.matrices(q, v_minus)
    n, m = M.shape[0], A.shape[0]
    if m == 0:
        return np.array(v_minus, float), np.zeros(0)
    K = np.zeros((n + m, n + m))
    K[:n, :n] = M
    K[:n, n:] = -A.T
    K[n:, :n] = A
    sol = np.linalg.solve(K, np.concatenate([M @ v_minus, np.zeros(m)]))
    return sol[:n], sol[n:]


def _wrap_like(robot: Robot, q_new: np.ndarray, q_old: np.ndarray) -> np.ndarray:
    """Keep each wheel's contact angle within pi of its previous value."""
    for w in robot.wheels:
        i = robot.index(f"phi_{w.name}")
        q_new[i] += 2 * math.pi * round((q_old[i] - q_new[i]) / (2 * math.pi))
    return q_new


_FEATURES: dict[Terrain, dict] = {}


def terrain_features(terrain: Terrain) -> dict:
    f = _FEATURES.get(terrain)
    if f is None:
        f = _FEATURES[terrain] = {
            k: (ft, None if ft.segment is None else
                (np.asarray(ft.segment.start, float), ft.segment.tangent_vec, ft.segment.normal_vec))
            for k, ft in terrain.features.items()}
    return f


def enter_mode(robot: Robot, terrain: Terrain, mode: Mode, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, Dynamics]:
    """Contact coordinates, position projection and plastic impact into ``mode``."""
    dyn = robot.dynamics(mode, terrain)
    q1 = _wrap_like(robot, dyn.init_contact_coordinates(q), np.asarray(q, float))
    q1, _ = dyn.project(q1, np.zeros(robot.nq))
    v1, lam = impact(dyn, q1, np.asarray(v, float))
    return q1, v1, lam, dyn


def project_state(robot: Robot, q, v, mode=None, terrain: Terrain | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project a near-consistent state onto a contact mode's constraints.

    Sets the wheel contact coordinates from the wheel poses, moves ``q`` onto
    ``phi(q) = 0`` (minimum-norm Gauss-Newton) and ``v`` onto ``A(q) v = 0``
    (M-weighted, i.e. the plastic-impact velocity).

    Args:
        robot: the robot.
        q, v: coordinates and rates (nq,).
        mode: contact mode (anything ``robot.mode`` accepts; None = default).
        terrain: terrain (None = the robot's).

    Returns:
        (q, v) consistent with the mode.

    Raises:
        ValueError: bad shapes, non-finite values, unknown mode, or a state too
            far from the constraints to project.
    """
    terrain = terrain or robot.terrain
    m = robot.mode(mode, terrain)
    q = check_vector("q", q, robot.nq)
    v = check_vector("v", v, robot.nq)
    try:
        q1, v1, _, _ = enter_mode(robot, terrain, m, q, v)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"cannot project onto mode {m}: singular constraint matrix ({e})") from None
    return q1, v1


def check_vector(name: str, x, size: int) -> np.ndarray:
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {x!r} is not a numeric vector of length {size}") from None
    if a.shape != (size,):
        raise ValueError(f"{name} has shape {a.shape}; expected ({size},)")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {a} is not finite")
    return a


def separated(ms: ModeStep, col: int, Y: np.ndarray) -> np.ndarray:
    """The release probe's verdict from its one-sub-step outputs ``Y`` (K,
    ny) of ``ms``: the gap of touch-down column ``col`` did not shrink (or the
    probe is not finite)."""
    o, ne = ms.layout.off_events, ms.layout.n_events
    sep = Y[:, o + ne + col] >= Y[:, o + col]
    if math.isfinite(Y.sum()):  # every value finite (the common case: one sum)
        return sep
    return ~np.logical_and.reduce(np.isfinite(Y), 1) | sep


class ModeSwitches:
    """The actions of contact events for one simulator configuration: which
    mode an event switches to, the mode entry (projection, plastic impact and
    its active set, a wedge in a concave corner) and the release probes.

    Args:
        robot, terrain, substeps, backend: as the :class:`~trackleg_gym.sim.Simulator`'s.
        dt: the control period (s; the release probe runs over 1 % of it).
    """

    def __init__(self, robot: Robot, terrain: Terrain, substeps: int, backend: str, dt: float):
        self.robot, self.terrain, self.substeps, self.backend, self.dt = robot, terrain, substeps, backend, dt
        self._ms_last: tuple = (None, None)
        self._concave: dict[tuple[str, str], bool] = {}
        self._release_targets: dict[tuple, tuple] = {}  # (mode, wedge, column) -> (target mode, probe)
        self._contacts = list(robot.contacts)
        self._first_modes: dict[tuple, Mode] = {}  # (mode, wedge, event column) -> the mode a plain event switches to
        self._plain: dict[tuple, tuple] = {}  # (mode, wedge, event column) -> plain_target's (mode, prev, probe)
        # mode -> its step, held weakly (by identity; only the robot's one cache keeps steps alive):
        # the event targets' steps without the cache lookup, which hashes the mode and terrain
        self._targets: dict[int, tuple] = {}

    def ms(self, mode: Mode) -> ModeStep:
        """The compiled step of a (normalized) mode, from the robot's one bounded
        cache (:func:`~trackleg_gym.sim.modestep.mode_step`; a second cache here
        would keep other mode steps alive than that one's bound, and its hits
        would not count as uses there)."""
        last = self._ms_last  # by identity first: hashing a Mode costs more than the lookup
        if last[0] is mode:
            return last[1]
        ms = mode_step(self.robot, self.terrain, mode, self.substeps, self.backend)
        self._ms_last = (mode, ms)
        return ms

    def target(self, mode: Mode) -> ModeStep:
        """:meth:`ms` of an event's target mode: the step held weakly since its last
        lookup, while it is alive (the cache's bound decides that: a dropped step is looked
        up, and made, again)."""
        hit = self._targets.get(id(mode))
        if hit is not None and hit[0] is mode:
            ms = hit[1]()
            if ms is not None:
                return ms
        ms = self.ms(mode)
        if len(self._targets) >= 4096:
            self._targets.clear()
        self._targets[id(mode)] = (mode, weakref.ref(ms))  # (the mode kept alive: its id stays unique)
        return ms

    def failure_message(self, y: np.ndarray, ms: ModeStep) -> str | None:
        if not math.isfinite(y.sum()) and not np.isfinite(y).all():
            return (f"non-finite state or force in mode {ms.mode} (singular or indefinite KKT "
                    f"system, or the state blew up)")
        if y[ms.i_res] > RES_TOL:
            return f"constraint projection did not converge in mode {ms.mode}: |phi| = {y[ms.i_res]:.3e}"
        return None

    def plain_target(self, ms: ModeStep, col: int) -> tuple[ModeStep, str | None, tuple[str, str] | None] | None:
        """Where event ``col`` of ``ms`` goes on the plain path of
        :meth:`apply` (a lift-off, a feature change, a touch-down that is
        not into a concave corner): (target mode step of the first try, the
        contact's previous feature, release probe (contact, feature) or
        None); None for the other kinds (wedges, the terrain's end), which
        only :meth:`apply` itself handles. The event loop enters the target
        for all its rows at once and hands :meth:`apply` (``first=``) only
        the rows whose entry needs more than the plain path (a projection
        that did not converge, an impact that pulls on another contact)."""
        key = (ms.mode, ms.wedge, col)
        got = self._plain.get(key)
        if got is None:
            sp = ms.specs[col]
            md = ms.mode.as_dict()
            prev = md.get(sp.contact)
            if sp.kind in ("terrain-end", "wedge-release", "wedge-slide") or (
                    sp.kind == "touch-down" and prev is not None and self._is_concave(prev, sp.feature)):
                got = (None, None, None)
            else:
                if sp.kind == "lift-off":
                    md.pop(sp.contact, None)
                else:
                    md[sp.contact] = sp.feature
                mode = self._first_modes.get(key)
                if mode is None:
                    mode = self._first_modes[key] = Mode(tuple((c, md[c]) for c in self._contacts if c in md))
                got = (mode, prev, (sp.contact, sp.feature) if sp.kind == "lift-off" else None)
            self._plain[key] = got
        if got[0] is None:
            return None
        return self.target(got[0]), got[1], got[2]

    def apply(self, ms: ModeStep, col: int, q, v, te: float, u: np.ndarray | None = None,
               held: set | None = None, first: tuple | None = None):
        """Apply event ``col`` of ``ms`` at (q, v). Returns (q, v, target
        mode step, events, probe) or a failure message; ``probe`` is None or
        the (contact, feature) just released, to check that it separates.
        ``first``: the entry ``(q1, v1, impulses, res)`` into the plain
        path's first target (:meth:`plain_target`), already evaluated.
        ``u``: the step's input (with it, a touch-down whose impact pulls on
        other contacts takes a consistent active set, see
        :meth:`_impact_active_set`). ``held``: the row's held (contact, kind)
        pairs; a contact held in contact (``(c, "lift-off")``: it touched the
        feature it had just left again) is not released by an impact's
        active set either, it stays, tensile if need be, for the rest of the
        step (else a cascade of touch-downs and impact lift-offs at one
        instant can go on without end)."""
        sp = ms.specs[col]
        stay = {c for c, k in held if k == "lift-off"} if held else set()
        md = ms.mode.as_dict()
        prev = md.get(sp.contact)
        contacts = self._contacts
        if sp.kind == "terrain-end":
            return (f"contact {sp.contact!r} ran off the modelled terrain at the end of feature "
                    f"{sp.feature!r} at t = {te:.6g} s")
        if sp.kind == "wedge-release":  # B lets go: roll on A
            target = self.ms(ms.mode)
            qn, vn, _, _ = (yield from _entered(target, q, v))
            return qn, vn, target, [new_event(te, sp.contact, sp.feature, "lift-off", sp.feature)], \
                (sp.contact, sp.feature)
        if sp.kind == "wedge-slide":  # A lets go: roll on B
            md[sp.contact] = sp.feature
            target = self.ms(Mode(tuple((c, md[c]) for c in contacts if c in md)))
            qn, vn, _, _ = (yield from _entered(target, q, v))
            return qn, vn, target, [new_event(te, sp.contact, sp.feature, "feature-change", prev)], \
                (sp.contact, prev)
        if sp.kind == "touch-down" and prev is not None and self._is_concave(prev, sp.feature):
            out = yield from self._try_wedge(ms, sp, q, v, te, prev)
            if out is not None:
                return out
        evs = []
        if sp.kind == "lift-off":
            md.pop(sp.contact, None)
            evs.append(new_event(te, sp.contact, sp.feature, "lift-off", prev))
        else:
            md[sp.contact] = sp.feature
            evs.append(new_event(te, sp.contact, sp.feature, sp.kind, prev))
        probe = (sp.contact, sp.feature) if sp.kind == "lift-off" else None
        for it in range(len(contacts) + 1):
            mode = self._first_modes.get((ms.mode, ms.wedge, col)) if it == 0 else None
            if mode is None:
                mode = Mode(tuple((c, md[c]) for c in contacts if c in md))  # valid by construction
                if it == 0:
                    self._first_modes[(ms.mode, ms.wedge, col)] = mode
            target = self.ms(mode)  # (the bounded cache of mode steps decides what stays built)
            if it == 0 and first is not None:
                qn, vn, imp_a, res = first
            else:
                qn, vn, imp_a, res = (yield from _entered(target, q, v))
            if res > RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                try:  # far from the new constraints: the iterative numeric path
                    qn, vn, lam, dyn = enter_mode(self.robot, self.terrain, mode, q, v)
                except (ValueError, np.linalg.LinAlgError) as e:
                    return f"could not switch to mode {mode} at t = {te:.6g} s ({sp.kind} of {sp.contact!r}): {e}"
                imp = dyn.contact_forces(qn, lam)
            else:
                imp = {c: (float(imp_a[k, 0]), float(imp_a[k, 1])) for k, c in enumerate(target.active)}
            if sp.kind != "touch-down" or not imp:
                return qn, vn, target, evs, probe
            # active set: an impact may not pull on another contact
            tol = 1e-9 * (1.0 + max(abs(b) for _, b in imp.values()))
            pulling = [c for c, (_, fn) in imp.items() if fn < -tol and c != sp.contact and c not in stay]
            if not pulling:
                return qn, vn, target, evs, probe
            if u is not None and len(evs) == 1:
                found = yield from self._impact_active_set(sp, md, q, v, te, u, stay)
                if found is not None:
                    return (*found[:3], evs + found[3], probe)
            for c in pulling:
                evs.append(new_event(te, c, md[c], "lift-off", md[c]))
                md.pop(c)
        return f"impact active set did not settle at t = {te:.6g} s"

    def _impact_active_set(self, sp, md: dict, q, v, te: float, u: np.ndarray, stay: set):
        """A touch-down of ``sp.contact`` whose plastic impact with every
        current contact kept pulls on some of them: the largest set ``S`` of
        the other contacts (in contact order) such that the impact onto ``S``
        plus the touching contact pulls on none of them and every contact
        left out separates from its feature afterwards (the release probe of
        :meth:`_separates`). Both conditions together are the complementarity
        of a simultaneous plastic impact (impulse >= 0, separating velocity
        >= 0, one of them zero); dropping every pulled contact at once, the
        rule without ``u``, can leave a dropped contact approaching its
        feature, which touches down again at the same instant, pulls on
        another, and so on (an event cascade at one instant that ends in the
        Zeno failure). The contacts in ``stay`` are kept whatever their
        impulse. Returns (q, v, target mode step, lift-off events) or None if
        no such set exists (then the caller's rule applies)."""
        contacts = self._contacts
        others = [c for c in contacts if c in md and c != sp.contact and c not in stay]
        fixed = tuple(c for c in contacts if c in md and c in stay and c != sp.contact)
        for size in range(len(others) - 1, -1, -1):
            for keep in combinations(others, size):
                md2 = {c: md[c] for c in (*keep, *fixed, sp.contact)}
                mode = Mode(tuple((c, md2[c]) for c in contacts if c in md2))
                target = self.ms(mode)
                qn, vn, imp_a, res = (yield from _entered(target, q, v))
                if res > RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                    continue
                tol = 1e-9 * (1.0 + float(np.abs(imp_a[:, 1]).max(initial=0.0)))
                if any(imp_a[k, 1] < -tol for k, c in enumerate(target.active) if c != sp.contact and c not in stay):
                    continue
                dropped = [c for c in others if c not in keep]
                sep = True
                for c in dropped:
                    if not (yield from self.separates(target, qn, vn, u, c, md[c])):
                        sep = False
                        break
                if sep:
                    return qn, vn, target, [new_event(te, c, md[c], "lift-off", md[c]) for c in dropped]
        return None

    def _is_concave(self, a: str, b: str) -> bool:
        key = (a, b)
        c = self._concave.get(key)
        if c is None:
            c = self._concave[key] = concave_neighbours(self.terrain, a, b)
        return c

    def _try_wedge(self, ms: ModeStep, sp, q, v, te: float, prev: str):
        """A wheel rolling on segment A touches its concave neighbour B: the
        plastic impact into the wedge (A no-slip, B normal; sim.wedge). Taken
        if no contact's normal impulse comes out tensile; else None (then A
        is released as for any touch-down)."""
        contacts = self._contacts
        md = ms.mode.as_dict()
        lifts: list[ContactEvent] = []
        for _ in range(len(contacts)):
            mode = Mode(tuple((c, md[c]) for c in contacts if c in md))
            target = mode_step(self.robot, self.terrain, mode, self.substeps, self.backend,
                                (sp.contact, sp.feature))
            qn, vn, imp_a, res = (yield from _entered(target, q, v))
            if res > RES_TOL or not (np.isfinite(qn).all() and np.isfinite(vn).all()):
                return None
            tol = 1e-9 * (1.0 + float(np.abs(imp_a).max(initial=0.0)))
            pulling = [c for k, c in enumerate(target.active) if imp_a[k, 1] < -tol]
            if not pulling:
                break
            if sp.contact in pulling:  # A itself lets go: not a wedge
                return None
            # active set: the impact may not pull on another contact; that one lifts off and the
            # wedge is tried again without it (else the wheel chatters between A and B while the
            # other contact lifts off and touches down in between)
            for c in pulling:
                lifts.append(new_event(te, c, md[c], "lift-off", md[c]))
                md.pop(c)
        else:
            return None
        # a new contact only if the impact changed the velocity (else: re-entered at a step start)
        jolt = float(np.abs(vn - v).max(initial=0.0)) > 1e-9 * (1.0 + float(np.abs(v).max(initial=0.0)))
        evs = [new_event(te, sp.contact, sp.feature, "touch-down", prev)] if jolt or lifts else []
        return qn, vn, target, evs + lifts, None

    def separates(self, ms: ModeStep, q, v, u, contact: str, feature: str) -> bool:
        """Whether a released contact moves away from its feature: probe the
        motion in the new mode over 1 % of a control period."""
        col = ms.touch_col.get((contact, feature))
        if col is None:
            return True
        y = yield (ms.sub_fn(), _pack(q, v, u, 0.01 * self.dt), None)  # one sub-step of 1 % of dt
        return bool(separated(ms, col, y[None])[0])

    def separates_batch(self, ms: ModeStep, X: np.ndarray, contact: str, feature: str) -> np.ndarray:
        """:meth:`separates` of K states at once (one batched probe call):
        ``X`` (K, nx) holds ``[q, v, u]`` per row (its last column is
        overwritten with the probe's interval); returns (K,) bool."""
        col = ms.touch_col.get((contact, feature))
        K = X.shape[0]
        if col is None:
            return np.ones(K, bool)
        X[:, -1] = 0.01 * self.dt
        fn = ms.sub_fn()
        return separated(ms, col, fn.batch(X) if K > 1 else fn(X[0])[None])

    def release_target(self, ms: ModeStep, col: int):
        """The mode step that event ``col`` of ``ms`` switches to and the
        release function of its probe (``ModeStep.release_fn``; None if the
        probe has no gap), cached."""
        # keyed by mode, not by the ModeStep, and holding the target's mode, not
        # its ModeStep: an entry must not keep an evicted mode step alive
        key = (ms.mode, ms.wedge, col)
        got = self._release_targets.get(key)
        if got is None:
            sp = ms.specs[col]
            md = ms.mode.as_dict()
            prev = md.get(sp.contact)
            if sp.kind == "wedge-release":
                got = ms.mode, (sp.contact, sp.feature)
            elif sp.kind == "wedge-slide":
                md[sp.contact] = sp.feature
                got = Mode(tuple((c, md[c]) for c in self._contacts if c in md)), (sp.contact, prev)
            else:  # lift-off
                md.pop(sp.contact, None)
                got = Mode(tuple((c, md[c]) for c in self._contacts if c in md)), (sp.contact, sp.feature)
            self._release_targets[key] = got
        target = self.target(got[0])
        return target, target.release_fn(*got[1])

    def release_search(self, ms: ModeStep, col: int):
        """The one-sub-step function of ``ms`` with the release value of
        event ``col``'s probe appended (``ModeStep.release_search_fn``; None
        if the probe has no gap): the function the release of a held
        contact is located on."""
        target, _ = self.release_target(ms, col)
        return ms.release_search_fn(target, *self._release_targets[(ms.mode, ms.wedge, col)][1])

    def zeno_message(self, evs: list) -> str:
        msg = f"more than {MAX_EVENTS_PER_STEP} contact events in one step (Zeno)"
        last = [e for e in evs[-6:] if e.kind == "touch-down"]
        pair = {e.feature for e in last}
        if len(last) >= 4 and len({e.contact for e in last}) == 1 and len(pair) == 2:
            feats = terrain_features(self.terrain)
            for name, (f, _) in feats.items():
                if f.kind == "vertex" and not f.convex and pair == {f"seg{f.index - 1}", f"seg{f.index}"}:
                    return (f"{msg}: contact {last[0].contact!r} is wedged in the concave corner {name} "
                            f"between {min(pair)} and {max(pair)}, and neither wedge is consistent "
                            f"(no-slip on one face with a normal contact on the other: the impact pulls "
                            f"on the no-slip face); this model has no mode with both faces slipping, so "
                            f"the contact cannot rest in that corner")
        return msg
