"""The integration-error check of every control step: an energy balance.

Over one control step under a held input ``u`` (zero-order hold) the
mechanical energy may only grow by the input's work, ``W = u . B^T (q1 - q0)``
(``B`` constant): contacts are workless, and plastic impacts and the velocity
projection only remove energy. A step whose energy gain beyond ``W`` exceeds
``rtol * (1 J + |E0| + |W|)`` is an integration error (RK4 over a step too
long for the state's rates: a consistent articulated-UGV state at 1e3 rad/s
used to gain 40 % or much more in one step, in silence). Such a step is taken
again as two halves, each checked the same way, down to ``2**max_halvings``
pieces; if a piece still fails, the step ends with a named failure
(``info.failure`` starting with ``"numerical failure: integration error"``)
and the last good state, as for any other numerical failure.

The batched step checks every row the same way and hands a failing row to the
single step (the one algorithm of the halving).
"""

from __future__ import annotations

import math
import os

import casadi as ca
import numpy as np

from . import compiled as _compiled

__all__ = ["DEFAULT_RTOL", "MAX_HALVINGS", "EnergyCheck", "INTEGRATION_ERROR"]

INTEGRATION_ERROR = "numerical failure: integration error"
"""Prefix of the failure message of a step whose energy balance fails."""


def _default_rtol() -> float:
    env = os.environ.get("TRACKLEG_ENERGY_RTOL")
    if env is None or env == "":
        return 1e-3
    try:
        v = float(env)
    except ValueError:
        v = math.nan
    if not (v >= 0 and math.isfinite(v)):
        raise ValueError(f"TRACKLEG_ENERGY_RTOL = {env!r} is not accepted: need a finite number >= 0 (0 = off)")
    return v


DEFAULT_RTOL = _default_rtol()
"""Relative energy gain per step beyond the input's work that triggers the
finer step (``$TRACKLEG_ENERGY_RTOL``, default 1e-3; 0 turns the check off;
measured gains of the catalog envs in ``docs/reliability.md``)."""
MAX_HALVINGS = 6
"""A failing step is split into at most 2**6 = 64 checked pieces."""


class EnergyCheck:
    """The compiled energy ``E(q, v)`` of a robot and the balance test.

    Attributes:
        rtol: the relative tolerance (see the module doc).
        max_halvings: how often a failing step may be halved.
    """

    def __init__(self, robot, backend: str = "auto", rtol: float = DEFAULT_RTOL,
                 max_halvings: int = MAX_HALVINGS):
        self.rtol = float(rtol)
        self.max_halvings = int(max_halvings)
        n = robot.nq
        self.n = n
        self.B = np.asarray(robot.B, dtype=float).reshape(n, robot.nu)

        def build():
            q, v = robot.symbols
            T, V = robot.energy_expr()
            return ca.Function("tl_energy", [ca.vertcat(q, v)], [T + V])

        key = "energy.v1|" + repr(robot.spec)
        self.fn = _compiled.compile_function(key, build, 2 * n, 1, backend)
        # the input's work u . B^T dq as sums over B's nonzero entries (B selects coordinates)
        self._work = [[(int(j), float(self.B[j, i])) for j in np.flatnonzero(self.B[:, i])]
                      for i in range(robot.nu)]
        self._work_any = bool(self._work)

    def energy(self, q, v) -> float:
        """Kinetic plus potential energy (J)."""
        # (through the function's buffers and its current fast_eval: compiled on demand, it changes)
        fn = self.fn
        x = fn.x_buffer
        x[: self.n] = q
        x[self.n :] = v
        fn.fast_eval()
        return float(fn.y_buffer[0])

    def energy_batch(self, Q: np.ndarray, V: np.ndarray) -> np.ndarray:
        return self.fn.batch(np.hstack([Q, V]))[:, 0]

    def excess(self, e0: float, q0, q1, v1, u) -> tuple[float, float, float]:
        """``(gain beyond the input's work, allowed gain, e1)`` of one step (J)."""
        e1 = self.energy(q1, v1)
        w = 0.0
        if self._work:
            ul = u.tolist()
            for i, col in enumerate(self._work):
                ui = ul[i]
                if ui:
                    for j, b in col:
                        w += ui * b * (float(q1[j]) - float(q0[j]))
        return e1 - e0 - w, self.rtol * (1.0 + abs(e0) + abs(w)), e1

    def excess_batch(self, Q0, Q1, V1, U, E0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(gain beyond the input's work, allowed gain, E1)`` of N steps (J)."""
        E1 = self.energy_batch(Q1, V1)
        W = np.einsum("ij,ij->i", U, (Q1 - Q0) @ self.B) if self.B.size else np.zeros(len(Q0))
        return E1 - E0 - W, self.rtol * (1.0 + np.abs(E0) + np.abs(W)), E1

    def energy_start(self, sim, Q: np.ndarray, V: np.ndarray) -> np.ndarray:
        """The energies of the start states of a batched step: those of the
        rows equal to the last batched step's end states are taken from it
        (a vector env steps on from them), the others evaluated."""
        last = sim.__dict__.get("_energy_last_batch")
        if last is None or last[0].shape != Q.shape:
            return self.energy_batch(Q, V)
        Qc, Vc, Ec = last
        same = (Q == Qc).all(axis=1) & (V == Vc).all(axis=1)
        if same.all():
            return Ec
        E0 = Ec.copy()
        new = np.flatnonzero(~same)
        E0[new] = self.energy_batch(Q[new], V[new])
        return E0


def failure_message(gain: float, e0: float, pieces: int, dt: float) -> str:
    rel = gain / max(1.0, abs(e0))
    return (f"{INTEGRATION_ERROR}: the step gained {gain:.4g} J beyond the input's work "
            f"({rel:.3g} of the energy {e0:.4g} J) even over {pieces} pieces of {dt / pieces:.3g} s; the "
            "state moves too fast for the step (a smaller dt or more substeps)")


def _checker(sim) -> EnergyCheck | None:
    chk = sim.__dict__.get("_energy_check", False)
    if chk is False:
        chk = EnergyCheck(sim.robot, sim.backend) if DEFAULT_RTOL > 0 else None
        sim._energy_check = chk
        sim._energy_last = None
    return chk


def _control(sim, u) -> np.ndarray:
    if type(u) is np.ndarray and u.dtype == np.float64 and u.shape == (sim.robot.nu,):
        return u
    return sim._control(u)


def checked_step(sim, state, u):
    """``sim._step_once`` with the energy balance (see the module doc)."""
    s1, info = sim._step_once(state, u)
    chk = sim.__dict__.get("_energy_check", False)
    if chk is False:
        chk = _checker(sim)
    if chk is None:
        return s1, info
    q0, v0, q1, v1 = state.q, state.v, s1.q, s1.v
    last = sim._energy_last
    if last is not None and last[0] is q0 and last[1] is v0:
        e0 = last[2]
    else:
        e0 = chk.energy(q0, v0)
    if type(u) is np.ndarray and u.dtype == np.float64:  # the common case, inlined
        n, fn = chk.n, chk.fn
        xb = fn.x_buffer
        xb[:n] = q1
        xb[n:] = v1
        fn.fast_eval()
        e1 = fn.y_buffer.item(0)
        w = 0.0
        ul = u.tolist()
        for i, col in enumerate(chk._work):
            ui = ul[i]
            if ui:
                for j, b in col:
                    w += ui * b * (q1.item(j) - q0.item(j))
        gain, allowed = e1 - e0 - w, chk.rtol * (1.0 + abs(e0) + abs(w))
    else:
        ua = _control(sim, u)
        gain, allowed, e1 = chk.excess(e0, q0, q1, v1, ua)
    if not (gain <= allowed):  # NaN too; a failed step's last state is checked as well
        s1, info, e1 = _halves(sim, chk, state, u, _control(sim, u), e0, 1)
    sim._energy_last = (s1.q, s1.v, e1) if info.failure is None else None
    return s1, info


def _halves(sim, chk, state, u, ua, e0, depth):
    """The step from ``state`` as two checked halves of ``sim.dt``
    (recursively, down to ``2**max_halvings`` pieces). A piece that still
    gains too much ends the step at the last checked state, with the
    integration-error failure (or the piece's own failure)."""
    from .records import StepInfo

    dt = sim.dt
    sim.dt = dt / 2
    try:
        parts = []
        st, e = state, e0
        for _ in range(2):
            s1, info = sim._step_once(st, u)
            gain, allowed, e1 = chk.excess(e, st.q, s1.q, s1.v, ua)
            if not (gain <= allowed):
                if depth < chk.max_halvings:
                    s1, info, e1 = _halves(sim, chk, st, u, ua, e, depth + 1)
                else:
                    msg = info.failure or failure_message(gain, e, 2**depth, dt * 2 ** (depth - 1))
                    info = StepInfo({}, [], msg, None, ())
                    s1, e1 = st, e  # the last checked state
            parts.append(info)
            st, e = s1, e1
            if info.failure is not None:
                break
    finally:
        sim.dt = dt
    last = parts[-1]
    events = [ev for p in parts for ev in p.events]
    return st, StepInfo(last.contact_forces, events, last.failure, last.cone_ratio, last.cone_violated), e


def checked_batch(sim, Q, V, U, modes=None):
    """``sim._step_batch_once`` with the energy balance of every row; a
    failing row is stepped again by :func:`checked_step` (its halves)."""
    Q2, V2, modes2, info = sim._step_batch_once(Q, V, U, modes)
    chk = _checker(sim)
    if chk is None or len(Q2) == 0:
        return Q2, V2, modes2, info
    Q = np.asarray(Q, dtype=float)
    V = np.asarray(V, dtype=float)
    U = np.asarray(U, dtype=float).reshape(len(Q), sim.robot.nu)
    E0 = chk.energy_start(sim, Q, V)
    gain, allowed, E1 = chk.excess_batch(Q, Q2, V2, U, E0)
    fails = info.failure
    redo = np.flatnonzero(~(gain <= allowed))
    if redo.size and fails.count(None) != len(fails):
        redo = np.array([i for i in redo.tolist() if fails[i] is None], int)
    if not redo.size:
        sim._energy_last_batch = (Q2.copy(), V2.copy(), E1)
        return Q2, V2, modes2, info
    from .records import SimState

    start = [None] * len(Q)
    for m, ix in sim._groups(modes, len(Q)).items():
        for i in ix.tolist():
            start[i] = m
    contacts = list(sim.robot.contacts)
    for i in redo.tolist():
        s1, inf1 = checked_step(sim, SimState(0.0, Q[i].copy(), V[i].copy(), start[i]), U[i].copy())
        Q2[i], V2[i], modes2[i] = s1.q, s1.v, s1.mode
        info.events[i] = list(inf1.events)
        info.failure[i] = inf1.failure
        info.contact_forces[i] = 0.0
        info.in_contact[i] = False
        for c, (ft, fn) in inf1.contact_forces.items():
            k = contacts.index(c)
            info.contact_forces[i, k] = (ft, fn)
            info.in_contact[i, k] = True
        if info.cone_ratio is not None:
            info.cone_ratio[i] = np.nan
            info.cone_violated[i] = False
            for c, rr in (inf1.cone_ratio or {}).items():
                k = contacts.index(c)
                info.cone_ratio[i, k] = rr
                info.cone_violated[i, k] = c in inf1.cone_violated
    sim._energy_last = None
    sim._energy_last_batch = None
    return Q2, V2, modes2, info
