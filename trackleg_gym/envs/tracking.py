"""Reference tracking: a planned trajectory the environment rewards following.

``gym.make("TrackLeg/<Name>-v0", reference=ref)`` (or ``tracking=True`` and
``reset(options={"reference": ref})``) turns an environment into a tracking
environment: the episode starts at the reference's first state (perturbed),
the observation adds the reference at the current step and at
``lookahead`` steps ahead, and the reward's progress term becomes a tracking
term. This is the environment the learning layer trains in.

A reference is resampled once onto the environment's control grid
``t_k = k * dt`` (linear interpolation of q and v; the control of step k is
the reference's control at the middle of the period) into a
:class:`ReferenceTable`, so each step only indexes arrays.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .compiled import KinState
from .core import Core
from .state import Current, EnvState
from .task import ObsEntry

__all__ = [
    "TRACKING",
    "Reference",
    "ReferenceTable",
    "observations_along",
    "plain_spec",
    "reference_data",
    "tracking_entries",
    "tracking_error",
    "tracking_obs",
    "tracking_reward",
]

_POS_SCALE = 0.25   # m
_ANG_SCALE = 0.25   # rad
_VEL_SCALE = 1.0    # m/s
_VEL_WEIGHT = 0.1


@dataclass(frozen=True)
class Reference:
    """A planned trajectory as plain arrays, in the robot's coordinates and
    physical units. It pickles, and :meth:`to_data` makes it JSON.

    Attributes:
        t: times, s, (K,), strictly increasing (shifted to start at 0).
        q: coordinates, (K, nq), ordered as ``robot.coordinates``.
        v: velocities, (K, nq).
        u: controls, N or N m, (K, nu) or (K - 1, nu) (one per interval).
        mode: contact mode name at the start (str; None = the robot's default).
        modes: contact mode name of each sample, (K,) strings, or None
            (the start mode throughout).
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    mode: str | None = None
    modes: tuple[str, ...] | None = None

    def __post_init__(self):
        if self.mode is not None and not isinstance(self.mode, str):
            object.__setattr__(self, "mode", str(self.mode))
        if self.modes is not None:
            object.__setattr__(self, "modes", tuple(str(m) for m in self.modes))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def to_data(self) -> dict[str, Any]:
        """Plain JSON values (lists, floats, strings) that :meth:`coerce`
        reads back exactly (floats round-trip through ``repr``)."""
        return {"t": np.asarray(self.t, float).tolist(), "q": np.asarray(self.q, float).tolist(),
                "v": np.asarray(self.v, float).tolist(), "u": np.asarray(self.u, float).tolist(),
                "mode": self.mode, "modes": list(self.modes) if self.modes is not None else None}

    def save(self, path) -> None:
        """Write an ``.npz`` file that :meth:`coerce` reads back."""
        extra = {"modes": np.array(list(self.modes))} if self.modes is not None else {}
        np.savez(path, t=self.t, q=self.q, v=self.v, u=self.u,
                 mode=np.array("" if self.mode is None else str(self.mode)), **extra)

    @classmethod
    def coerce(cls, obj, robot) -> Reference:
        """A :class:`Reference` from ``obj``: a Reference, a planner result
        (an object with ``t, q, v, u`` and per-node ``phase`` and per-phase
        ``modes``; the repeated instant at a mode switch keeps the new
        phase's node), an object with ``t, q, v, u`` attributes, a mapping
        with those keys (and optionally ``mode``, ``modes``), a tuple
        ``(t, q, v, u)`` or ``(t, (q, v), u)``, or an ``.npz`` path.

        Raises:
            ValueError: missing parts, wrong shapes, non-finite values, an
                unknown mode or times that do not increase.
        """
        t, q, v, u, mode, modes = _extract(obj)
        t = np.asarray(t, float).ravel()
        q = np.asarray(q, float)
        v = np.asarray(v, float)
        u = np.asarray(u, float)
        K, nq, nu = t.size, robot.nq, robot.nu
        if K < 2:
            raise ValueError(f"reference has {K} sample(s); need at least 2")
        if not np.all(np.diff(t) > 0):
            raise ValueError("reference times must increase strictly")
        if q.shape != (K, nq) or v.shape != (K, nq):
            raise ValueError(
                f"reference q {q.shape} and v {v.shape} must be ({K}, {nq}) for {robot.name} "
                f"(coordinates {robot.coordinates})"
            )
        if u.ndim == 1 and nu == 1:
            u = u[:, None]
        if u.shape not in ((K, nu), (K - 1, nu)):
            raise ValueError(f"reference u {u.shape} must be ({K}, {nu}) or ({K - 1}, {nu})")
        for name, a in (("t", t), ("q", q), ("v", v), ("u", u)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"reference {name} is not finite")
        if modes is not None:
            modes = [str(m) for m in modes]
            if len(modes) != K:
                raise ValueError(f"reference modes has {len(modes)} entries; need one per sample ({K})")
            for m in set(modes):
                robot.mode(m)  # raises on an unknown mode
            if mode is None:
                mode = modes[0]
        if mode is not None:
            mode = str(robot.mode(mode))
        return cls(t=t - t[0], q=q, v=v, u=u, mode=mode, modes=tuple(modes) if modes is not None else None)


def reference_data(obj):
    """``obj`` (anything :meth:`Reference.coerce` accepts) as plain JSON data
    (a dict of lists and strings, see :meth:`Reference.to_data`), without
    validating it against a robot; a path and plain data pass through.

    This is what an env keeps of ``reference=`` in its constructor
    arguments and its ``spec.kwargs``: a planner result (which holds CasADi
    expressions) is converted on the way in, so the env pickles, runs in
    subprocess vector envs and its spec serializes to JSON.
    """
    if obj is None or isinstance(obj, (str, os.PathLike)):
        return None if obj is None else str(obj)
    if isinstance(obj, ReferenceTable):
        obj = obj.reference
    t, q, v, u, mode, modes = _extract(obj)
    mode = None if mode is None or (isinstance(mode, str) and not mode) else str(mode)
    ref = Reference(t=np.asarray(t, float).ravel(), q=np.asarray(q, float), v=np.asarray(v, float),
                    u=np.asarray(u, float), mode=mode, modes=None if modes is None else tuple(modes))
    return ref.to_data()


def plain_spec(spec):
    """``spec`` with ``kwargs["reference"]`` as :func:`reference_data` (or
    ``spec`` itself when it has no reference)."""
    kw = getattr(spec, "kwargs", None)
    if not kw or kw.get("reference") is None:
        return spec
    import dataclasses

    return dataclasses.replace(spec, kwargs={**kw, "reference": reference_data(kw["reference"])})


def _extract(obj):
    """(t, q, v, u, mode, modes) of anything :meth:`Reference.coerce` accepts."""
    # (the branches below return their own mode and per-sample modes)
    if isinstance(obj, (str, os.PathLike)):
        try:
            with np.load(obj, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise ValueError(f"reference file {str(obj)!r} could not be read: {e}") from e
        if "mode" in d:
            d["mode"] = str(d["mode"]) or None
        if "modes" in d:
            d["modes"] = [str(m) for m in d["modes"]]
        obj = d
    if isinstance(obj, Reference):
        return obj.t, obj.q, obj.v, obj.u, obj.mode, obj.modes
    if isinstance(obj, dict):
        missing = [k for k in ("t", "q", "v", "u") if k not in obj]
        if missing:
            raise ValueError(f"reference dict lacks {missing}; need keys t, q, v, u")
        mode = obj.get("mode")
        if isinstance(mode, np.ndarray):  # a name, or one per sample: the first is the start mode
            mode = (str(mode) if mode.ndim == 0 else str(mode.ravel()[0]) if mode.size else "") or None
        return obj["t"], obj["q"], obj["v"], obj["u"], mode, obj.get("modes")
    if isinstance(obj, (tuple, list)):
        if len(obj) == 4:
            t, q, v, u = obj
        elif len(obj) == 3 and isinstance(obj[1], (tuple, list)) and len(obj[1]) == 2:
            t, (q, v), u = obj
        else:
            raise ValueError("reference tuple must be (t, q, v, u) or (t, (q, v), u)")
        return t, q, v, u, None, None
    if all(hasattr(obj, k) for k in ("t", "q", "v", "u")):
        t, q, v, u = (np.asarray(getattr(obj, k)) for k in ("t", "q", "v", "u"))
        phase, pmodes = getattr(obj, "phase", None), getattr(obj, "modes", None)
        if phase is not None and pmodes is not None and not isinstance(pmodes, str):
            # a planner result: phases do not share nodes, so a mode switch
            # repeats its instant; keep the new phase's node
            tt = np.asarray(t, float).ravel()
            keep = np.ones(tt.size, bool)
            keep[:-1] = np.diff(tt) > 1e-12
            ph = np.asarray(phase).astype(int).ravel()
            names = [str(pmodes[int(k)]) for k in ph[keep]]
            return tt[keep], q[keep], v[keep], u[keep], names[0] if names else None, names
        m = getattr(obj, "mode", None)
        if m is not None and not isinstance(m, str) and hasattr(m, "__len__") and not hasattr(m, "as_dict"):
            m = m[0] if len(m) else None  # a mode per sample: take the first
        return t, q, v, u, m, None
    raise ValueError(
        f"reference {type(obj).__name__} is not accepted: need a Reference, a planner result, an object "
        "or dict with t, q, v, u, a tuple (t, q, v, u) or an .npz path"
    )


@dataclass(frozen=True)
class ReferenceTable:
    """A reference resampled on the env's control grid ``k * dt``, k = 0..n_steps.

    Attributes:
        reference: the source.
        q, v: (n_steps + 1, nq).
        u_norm: controls normalized by the effort limits, (n_steps + 1, nu).
        pos: base position, m, (n_steps + 1, 2).
        feat: reference features (sin/cos of link angles, rates, base velocity,
            track speeds), (n_steps + 1, nf).
        ang: link angles, (n_steps + 1, nl); vel: base velocity (n_steps + 1, 2).
        goal: the task's goal at the reference's last state, (ng,).
        mode: start mode.
        n_steps: control steps the reference lasts.
    """

    reference: Reference
    q: np.ndarray
    v: np.ndarray
    u_norm: np.ndarray
    pos: np.ndarray
    feat: np.ndarray
    ang: np.ndarray
    omega: np.ndarray
    vel: np.ndarray
    goal: np.ndarray
    mode: Any
    n_steps: int

    @classmethod
    def build(cls, core: Core, ref: Reference) -> ReferenceTable:
        dt = core.dt
        n = max(1, int(np.ceil(ref.duration / dt - 1e-9)))
        tk = np.minimum(np.arange(n + 1) * dt, ref.t[-1])
        q = np.stack([np.interp(tk, ref.t, ref.q[:, j]) for j in range(core.nq)], axis=1)
        v = np.stack([np.interp(tk, ref.t, ref.v[:, j]) for j in range(core.nq)], axis=1)
        tm = np.minimum(tk + 0.5 * dt, ref.t[-1])
        if ref.u.shape[0] == ref.t.size:
            u = np.stack([np.interp(tm, ref.t, ref.u[:, j]) for j in range(core.nu)], axis=1)
        else:  # one control per interval: zero-order hold
            idx = np.clip(np.searchsorted(ref.t, tm, side="right") - 1, 0, ref.u.shape[0] - 1)
            u = ref.u[idx]
        u_norm = np.clip(u / core.limits, -1.0, 1.0) if core.nu else np.zeros((n + 1, 0))
        kin = core.kin(q, v)
        b = core.base_index
        feat = _features(kin)
        mode = core.robot.mode(ref.mode) if ref.mode is not None else core.default_mode
        goal = core.current(ref.q[-1], ref.v[-1]).ach[0].copy()
        return cls(reference=ref, q=q, v=v, u_norm=u_norm,
                   pos=np.stack([kin.px[:, b], kin.py[:, b]], axis=1), feat=feat,
                   ang=kin.ang.copy(), omega=kin.omega.copy(),
                   vel=np.stack([kin.vx[:, b], kin.vy[:, b]], axis=1), goal=goal, mode=mode,
                   n_steps=n)


def _features(kin: KinState) -> np.ndarray:
    """sin/cos of link angles (interleaved), link rates, track speeds: (N, 3 nl + nt)."""
    return np.concatenate([kin.sincos, kin.omega, kin.track_speed], axis=1)


def tracking_entries(core: Core) -> list[ObsEntry]:
    """Observation entries added by tracking, in order."""
    E: list[ObsEntry] = []
    for k in (0,) + core.lookahead:
        p = f"ref{k}_"
        when = "now" if k == 0 else f"{k} step(s) ahead"
        E.append(ObsEntry(p + "dx", "m", -100.0, 100.0, f"reference base x minus the base x, {when}"))
        E.append(ObsEntry(p + "dy", "m", -100.0, 100.0, f"reference base y minus the base y, {when}"))
        E.append(ObsEntry(p + "vx", "m/s", -50.0, 50.0, f"reference base velocity x, {when}"))
        E.append(ObsEntry(p + "vy", "m/s", -50.0, 50.0, f"reference base velocity y, {when}"))
        for ln in core.link_names:
            E.append(ObsEntry(p + f"sin_{ln}", "-", -1.0, 1.0, f"reference {ln} angle sine, {when}"))
            E.append(ObsEntry(p + f"cos_{ln}", "-", -1.0, 1.0, f"reference {ln} angle cosine, {when}"))
        for ln in core.link_names:
            E.append(ObsEntry(p + f"omega_{ln}", "rad/s", -100.0, 100.0, f"reference {ln} rate, {when}"))
        for tn in core.track_names:
            E.append(ObsEntry(p + f"sdot_{tn}", "m/s", -50.0, 50.0, f"reference track {tn} speed, {when}"))
    for a in core.robot.actuators:
        E.append(ObsEntry(f"ref_u_{a}", "-", -1.0, 1.0, f"reference control {a} now, normalized"))
    E.append(ObsEntry("ref_time_left", "s", 0.0, 1000.0, "time to the reference's end"))
    return E


def _gather(core: Core, state: EnvState, offset: int):
    """Per env: (table rows at step + offset) as arrays (N, ...)."""
    N = state.q.shape[0]
    out_pos = np.zeros((N, 2))
    out_vel = np.zeros((N, 2))
    out_feat = None
    out_ang = None
    out_u = np.zeros((N, core.nu))
    out_left = np.zeros(N)
    for rid in np.unique(state.ref_ids):
        m = state.ref_ids == rid
        if rid < 0:
            continue
        tb = core.tables[int(rid)]
        idx = np.minimum(state.steps[m] + offset, tb.n_steps)
        if out_feat is None:
            out_feat = np.zeros((N, tb.feat.shape[1]))
            out_ang = np.zeros((N, tb.ang.shape[1]))
        out_pos[m] = tb.pos[idx]
        out_vel[m] = tb.vel[idx]
        out_feat[m] = tb.feat[idx]
        out_ang[m] = tb.ang[idx]
        out_u[m] = tb.u_norm[np.minimum(state.steps[m], tb.n_steps)]
        out_left[m] = np.maximum(tb.n_steps - state.steps[m], 0) * core.dt
    if out_feat is None:
        nl = len(core.link_names)
        out_feat = np.zeros((N, 3 * nl + len(core.track_names)))
        out_ang = np.zeros((N, nl))
    return out_pos, out_vel, out_feat, out_ang, out_u, out_left


def tracking_obs(core: Core, state: EnvState, cur: Current) -> np.ndarray:
    """The tracking part of the observation (N, len(tracking_entries)), unclipped."""
    parts = []
    u = left = None
    for k in (0,) + core.lookahead:
        pos, vel, feat, _, u_k, left_k = _gather(core, state, k)
        if k == 0:
            u, left = u_k, left_k
        parts += [pos - cur.base[:, :2], vel, feat]
    parts += [u, left[:, None]]
    return np.concatenate(parts, axis=1)


def tracking_error(core: Core, state: EnvState, cur: Current) -> np.ndarray:
    """Squared, scaled tracking error E (N,) against the reference now."""
    pos, vel, _, ang, _, _ = _gather(core, state, 0)
    ep = np.sum((cur.base[:, :2] - pos) ** 2, axis=1) / _POS_SCALE**2
    keep = core.non_wheel_links
    if keep.size:
        da = (cur.ang[:, keep] - ang[:, keep] + np.pi) % (2 * np.pi) - np.pi
        ea = np.mean(da**2, axis=1) / _ANG_SCALE**2
    else:
        ea = 0.0
    ev = np.sum((cur.base[:, 2:] - vel) ** 2, axis=1) / _VEL_SCALE**2
    return ep + ea + _VEL_WEIGHT * ev


def tracking_reward(core: Core, state: EnvState, cur: Current) -> np.ndarray:
    """``dt * exp(-E)`` (N,)."""
    return core.dt * np.exp(-tracking_error(core, state, cur))


def _tracking_core(env) -> Core:
    if isinstance(env, str):
        import gymnasium as gym

        env = gym.make(env, tracking=True)
    core = env if isinstance(env, Core) else getattr(getattr(env, "unwrapped", env), "core", None)
    if not isinstance(core, Core):
        raise ValueError(f"env = {env!r} is not accepted: need a TrackLeg env (wrapped or not), its Core, or an env id")
    if not core.tracking:
        raise ValueError("observations_along needs a tracking env: gym.make(id, reference=...) or tracking=True")
    return core


def observations_along(env, reference, q, v, modes=None, u=None) -> np.ndarray:
    """The tracking env's observations along a given trajectory.

    Row k is the observation the env returns at control step k of an episode
    that follows ``reference`` (from its reset, k = 0) when its state is
    ``(q[k], v[k])`` in contact mode ``modes[k]``: the same compiled
    evaluator and reference features as stepping the env. The contact
    forces observed are those at each state under the input of the step that
    led to it (``u[k - 1]``; zero at k = 0, as at a reset), as the simulator
    reports them.

    Args:
        env: a tracking env (``gym.make(id, reference=...)`` or
            ``tracking=True``, wrapped or not), its ``Core``, or an env id
            (made with ``tracking=True``).
        reference: a :class:`Reference` (anything :meth:`Reference.coerce`
            accepts) or a :class:`ReferenceTable` of this env.
        q, v: (T, nq) states at steps 0..T-1, ordered as ``robot.coordinates``.
        modes: T contact modes (anything ``robot.mode`` accepts), one mode
            for all, or None (the reference's start mode).
        u: (T - 1, nu) controls, N or N m (row k drives step k -> k + 1), or
            None (zero).

    Returns:
        (T, n_obs) float32 observations, clipped to the observation space.

    Raises:
        ValueError: a non-tracking env, or arrays of the wrong shape or not finite.
    """
    core = _tracking_core(env)
    r = core.robot
    Q, V = np.asarray(q, float), np.asarray(v, float)
    if Q.ndim != 2 or Q.shape[1] != core.nq or V.shape != Q.shape or Q.shape[0] < 1:
        raise ValueError(f"q {Q.shape} and v {V.shape} must both be (T, {core.nq}) with T >= 1, "
                         f"ordered as {r.coordinates}")
    if not (np.isfinite(Q).all() and np.isfinite(V).all()):
        raise ValueError("q and v must be finite")
    T = Q.shape[0]
    table = reference if isinstance(reference, ReferenceTable) else ReferenceTable.build(
        core, Reference.coerce(reference, r))
    if modes is None or not isinstance(modes, (list, tuple)):
        m = table.mode if modes is None else r.mode(modes)
        mlist = [core.sim.mode(m)] * T
    else:
        if len(modes) != T:
            raise ValueError(f"modes has {len(modes)} entries; need T = {T}")
        mlist = [core.sim.mode(m) for m in modes]
    U = np.zeros((T, core.nu))
    if u is not None:
        ua = np.asarray(u, float)
        if ua.shape != (T - 1, core.nu) or not np.isfinite(ua).all():
            raise ValueError(f"u {ua.shape} must be ({T - 1}, {core.nu}) and finite, ordered as {r.actuators}")
        U[1:] = ua
    forces = core.sim.contact_forces_batch(Q, V, U, mlist)
    state = EnvState(q=Q, v=V, modes=mlist, t=np.arange(T) * core.dt, steps=np.arange(T),
                     goal=np.repeat(table.goal[None], T, axis=0), potential=np.zeros(T),
                     hold=np.zeros(T, int), forces=forces, clipped=np.zeros(T, int),
                     ref_ids=np.zeros(T, int), feat=core.features(mlist))
    saved = core.tables
    try:
        core.tables = [table]
        return core.observe(state)
    finally:
        core.tables = saved


class Tracking:
    """The tracking extension of the env :class:`~trackleg_gym.envs.core.Core`.

    The core knows nothing of references: the gym classes (``TrackLegEnv``,
    the VectorEnv) pass this object in as ``Core(..., extension=TRACKING)``,
    and the core calls it for what tracking adds: observation entries, a
    reference's table, the reference observation and the tracking reward.
    (The core is below this module; this module imports the core, never the
    other way.)
    """

    def entries(self, core: Core) -> list[ObsEntry]:
        return tracking_entries(core)

    def table(self, core: Core, reference) -> ReferenceTable:
        if isinstance(reference, ReferenceTable):
            return reference
        return ReferenceTable.build(core, Reference.coerce(reference, core.robot))

    def obs(self, core: Core, state: EnvState, cur: Current) -> np.ndarray:
        return tracking_obs(core, state, cur)

    def reward(self, core: Core, state: EnvState, cur: Current) -> np.ndarray:
        return tracking_reward(core, state, cur)


TRACKING = Tracking()
