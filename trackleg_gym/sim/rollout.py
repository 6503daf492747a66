"""Rollouts: a trajectory from an initial state under a control sequence or policy."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..model.robot import Robot
from ..terrain import Terrain
from .events import ContactEvent
from .simulator import Simulator

__all__ = ["Trajectory", "rollout"]


@dataclass(frozen=True)
class Trajectory:
    """A simulated trajectory sampled at the control period.

    With ``T`` steps taken (``T`` = ``len(u)``), sample ``k = 0..T`` is the
    state at ``t[k]``.

    Attributes:
        robot: robot name.
        coordinates, actuators, contacts: names of the columns of q/v, u and
            the contact axis.
        dt: control period (s).
        t: (T+1,) sample times (s).
        q, v: (T+1, nq) coordinates and rates.
        u: (T, nu) inputs held over [t[k], t[k+1]) (N, N m).
        contact_forces: (T+1, n_contacts, 2) tangential and normal contact
            force (N) per contact, ordered as ``contacts``; 0 where a contact
            is not in touch. Sample 0 is under u[0]; sample k >= 1 is the
            limit at the end of step k-1 (under u[k-1]).
        in_contact: (T+1, n_contacts) bool.
        mode: (T+1,) the contact mode of each sample, as strings
            (``"wheel@seg1"``, ``"flight"``).
        events: every contact change, in time order.
        failure: None, or why the rollout stopped early (the arrays then hold
            the trajectory up to the last good state).
        cone_ratio: (T+1, n_contacts) ``|tangential| / normal`` (NaN where
            not in touch) when a friction coefficient was given, else None.
    """

    robot: str
    coordinates: list[str]
    actuators: list[str]
    contacts: list[str]
    dt: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    contact_forces: np.ndarray
    in_contact: np.ndarray
    mode: list[str]
    events: list[ContactEvent] = field(default_factory=list)
    failure: str | None = None
    cone_ratio: np.ndarray | None = None

    def save(self, path) -> None:
        """Write the arrays (and names, modes, events) to a ``.npz`` file."""
        ev = np.array([(e.time, e.contact, e.feature, e.kind) for e in self.events], dtype=object)
        np.savez(path, t=self.t, q=self.q, v=self.v, u=self.u, contact_forces=self.contact_forces,
                 in_contact=self.in_contact, mode=np.array(self.mode), coordinates=np.array(self.coordinates),
                 actuators=np.array(self.actuators), contacts=np.array(self.contacts),
                 events=ev.reshape(-1, 4).astype(str), failure=np.array(self.failure or ""),
                 dt=self.dt, robot=np.array(self.robot))


def rollout(robot: Robot, q0, v0, controls=None, dt: float = 0.02, duration: float = 1.0,
            terrain: Terrain | None = None, mode=None, friction: float | None = None,
            substeps: int | None = None, backend: str = "auto",
            simulator: Simulator | None = None) -> Trajectory:
    """Simulate from (q0, v0) for ``duration`` seconds.

    Args:
        robot: the robot.
        q0, v0: initial state (nq,), consistent with ``mode``.
        controls: None (zero input), an array (steps x nu) of inputs held for
            one period each (at least as many rows as steps), a constant (nu,)
            input, or a callable ``(t, q, v) -> u``.
        dt: control period (s).
        duration: simulated time (s); ``ceil(duration / dt)`` steps.
        terrain: terrain (None = the robot's).
        mode: initial contact mode (None = the robot's default).
        friction: friction coefficient for the cone check (None = unbounded).
        substeps: RK4 sub-steps per period (None = automatic).
        backend: compiled backend (``"auto"``, ``"c"``, ``"casadi"``).
        simulator: reuse a :class:`Simulator` (then dt, terrain, friction,
            substeps and backend are its own).

    Returns:
        The :class:`Trajectory`; a numerical failure stops it early with
        ``failure`` set.

    Raises:
        ValueError: bad state, mode, dt, duration or controls.
    """
    sim = simulator or Simulator(robot, terrain, dt=dt, substeps=substeps, friction=friction, backend=backend)
    dt = sim.dt
    try:
        duration = float(duration)
    except (TypeError, ValueError):
        raise ValueError(f"duration = {duration!r} is not accepted: need a number >= 0 (s)") from None
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration = {duration!r} is not accepted: need a finite number >= 0 (s)")
    steps = max(0, math.ceil(duration / dt - 1e-9))
    nu = robot.nu
    if controls is None:
        ufun: Callable = lambda k, t, q, v: np.zeros(nu)
    elif callable(controls):
        ufun = lambda k, t, q, v: controls(t, q, v)
    else:
        C = np.asarray(controls, dtype=float)
        if C.ndim == 1 and C.size == nu:
            ufun = lambda k, t, q, v: C
        elif C.ndim == 2 and C.shape[1] == nu:
            if C.shape[0] < steps:
                raise ValueError(f"controls has {C.shape[0]} rows; {steps} steps of dt = {dt:g} s "
                                 f"over duration {duration:g} s need at least {steps}")
            ufun = lambda k, t, q, v: C[k]
        else:
            raise ValueError(f"controls has shape {C.shape}; expected (steps, {nu}), ({nu},) or a "
                             f"callable (t, q, v) -> u")
    state = sim.initial_state(q0, v0, mode)
    contacts = robot.contacts
    nc = len(contacts)
    ci = {c: k for k, c in enumerate(contacts)}
    T = steps
    ts = np.empty(T + 1)
    Qs = np.empty((T + 1, robot.nq))
    Vs = np.empty((T + 1, robot.nq))
    Us = np.empty((T, nu))
    Fs = np.zeros((T + 1, nc, 2))
    In = np.zeros((T + 1, nc), bool)
    Rs = np.full((T + 1, nc), np.nan) if sim.friction is not None else None
    modes: list[str] = []
    events: list[ContactEvent] = []
    failure = None

    def put_forces(k, cf, ratio):
        for c, (ft, fn) in cf.items():
            Fs[k, ci[c]] = (ft, fn)
            In[k, ci[c]] = True
            if Rs is not None and ratio is not None:
                Rs[k, ci[c]] = ratio[c]

    ts[0], Qs[0], Vs[0] = state.t, state.q, state.v
    modes.append(str(state.mode))
    k_done = 0
    for k in range(T):
        u = sim._control(ufun(k, state.t, state.q, state.v))
        if k == 0:
            cf0 = sim.contact_forces(state, u)
            r0 = ({c: (abs(a) / b if b > 0 else math.inf) for c, (a, b) in cf0.items()}
                  if sim.friction is not None else None)
            put_forces(0, cf0, r0)
        state, info = sim.step(state, u)
        events.extend(info.events)
        if info.failure:
            failure = info.failure
            break
        Us[k] = u
        ts[k + 1], Qs[k + 1], Vs[k + 1] = state.t, state.q, state.v
        modes.append(str(state.mode))
        put_forces(k + 1, info.contact_forces, info.cone_ratio)
        k_done = k + 1
    if T == 0:
        put_forces(0, sim.contact_forces(state, np.zeros(nu)), None)
    S = k_done + 1
    return Trajectory(
        robot=robot.name, coordinates=list(robot.coordinates), actuators=list(robot.actuators),
        contacts=list(contacts), dt=dt, t=ts[:S].copy(), q=Qs[:S].copy(), v=Vs[:S].copy(),
        u=Us[:k_done].copy(), contact_forces=Fs[:S].copy(), in_contact=In[:S].copy(), mode=modes[:S],
        events=events, failure=failure, cone_ratio=None if Rs is None else Rs[:S].copy(),
    )
