"""Functional core of the TrackLeg environments, and the scalar :class:`TrackLegEnv`.

Following Gymnasium's functional-env design (``gymnasium/functional.py``), an
environment is split into pure pieces that work on a *batch* of N states held
in numpy arrays:

* :meth:`Core.initial` - a start state, goal and reference from a seeded
  ``np.random.Generator`` and the reset ``options``;
* :meth:`Core.transition_one` / :meth:`Core.transition_batch` - one control
  period of the simulator (:mod:`trackleg_gym.sim`);
* :meth:`Core.evaluate` - observation, reward terms, success and failure of
  the new states.

The scalar :class:`TrackLegEnv` runs them with N = 1 (and the simulator's
single-state step), :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`
with N environments in one call of the simulator's batched step, so the two
cannot drift apart (a test checks that they produce the same trajectories).

A :class:`Task` says what one environment asks of its robot: the goal drawn
per episode, success, failure and the progress potential. The seven tasks of
``shared/design/robots-and-tasks.md`` are in :mod:`trackleg_gym.envs.tasks`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "G",
    "Task",
    "ObsEntry",
    "Kinematics",
    "KinState",
    "TerrainProfile",
    "EnvState",
    "StepResult",
    "Core",
    "TrackLegEnv",
    "build_robot_and_sim",
]

G = 9.81  # m/s^2

_OPTION_KEYS = ("goal", "state", "noise", "reference")
_SCAN_OFFSETS = (-0.5, 0.5, 1.0, 1.5, 2.0)  # m, terrain height scan ahead of the base
_X_LIMIT = 500.0  # m, |x| beyond this ends an episode ("left the terrain")


# ----------------------------------------------------------------------------- records
@dataclass(frozen=True)
class ObsEntry:
    """One entry of an observation vector.

    Attributes:
        name: entry name (unique within an environment).
        unit: physical unit (or ``"-"``).
        low, high: bounds of the observation space; values are clipped to them.
        doc: what it is.
    """

    name: str
    unit: str
    low: float
    high: float
    doc: str


class KinState:
    """World kinematics of N states (links in ``robot.spec.links`` order); the
    attributes are views into one (N, ny) array of the compiled function.

    Attributes:
        ang, omega: link frame angles (rad) and angular velocities (rad/s), (N, nl).
        sincos: sin and cos of each link angle, interleaved, (N, 2 nl).
        px, py, vx, vy: link frame origins (m) and their velocities (m/s), (N, nl).
        com, com_vel: whole-robot centre of mass (m) and its velocity (m/s), (N, 2).
        rx, ry: world positions of the rod sample points (m), (N, P).
        track_speed: track circulation speeds ds/dt (m/s), (N, n_tracks).
    """

    __slots__ = ("Y", "ang", "omega", "sincos", "px", "py", "vx", "vy", "com", "com_vel", "rx", "ry",
                 "track_speed", "memo")

    def __init__(self, Y: np.ndarray, sl: dict, track_speed: np.ndarray):
        self.Y = Y
        self.memo: dict = {}  # per-state values a task computes more than once
        for k, s in sl.items():
            setattr(self, k, Y[:, s])
        self.track_speed = track_speed


class Kinematics:
    """World kinematics of a robot, batched: one compiled function of (q, v).

    Built from the model's own symbolic expressions (``robot.link_pose_expr``,
    ``robot.com_expr``, ``robot.point_expr``; velocities by ``jtimes``) and
    compiled with the simulator's :func:`trackleg_gym.sim.compiled.compile_function`
    (generated C when a compiler is found), so an environment step pays a few
    microseconds for all of it.

    Args:
        robot: the robot.
        points: extra points fixed in links, ``[(link name, (x, y)), ...]``
            (rod samples for the terrain-contact check).
    """

    def __init__(self, robot, points: Sequence[tuple[str, Any]] = ()):
        import casadi as ca

        from ..sim.compiled import compile_function

        spec = robot.spec
        self.link_names = [lk.name for lk in spec.links]
        self.index = {n: i for i, n in enumerate(self.link_names)}
        self.base = self.index[spec.base]
        self.track_names = [e.name for e in robot.tracks]
        tn = ["s"] if len(robot.tracks) == 1 else [f"s_{e.name}" for e in robot.tracks]
        self.track_index = np.array([robot.index(n) for n in tn], int)
        self.points = [(str(ln), (float(p[0]), float(p[1]))) for ln, p in points]
        nl, P, nq = len(self.link_names), len(self.points), robot.nq
        sizes = [("ang", nl), ("omega", nl), ("sincos", 2 * nl), ("px", nl), ("py", nl), ("vx", nl),
                 ("vy", nl), ("com", 2), ("com_vel", 2), ("rx", P), ("ry", P)]
        self.slices, off = {}, 0
        for k, n in sizes:
            self.slices[k] = slice(off, off + n)
            off += n
        self.ny = off
        self.nq = nq

        def build():
            q, v = robot.symbols
            out = {k: [] for k, _ in sizes}
            for ln in self.link_names:
                p, th = robot.link_pose_expr(ln)
                pd = ca.jtimes(p, q, v)
                out["ang"].append(th)
                out["omega"].append(ca.jtimes(th, q, v))
                out["sincos"] += [ca.sin(th), ca.cos(th)]
                out["px"].append(p[0])
                out["py"].append(p[1])
                out["vx"].append(pd[0])
                out["vy"].append(pd[1])
            c = robot.com_expr()
            cd = ca.jtimes(c, q, v)
            out["com"] += [c[0], c[1]]
            out["com_vel"] += [cd[0], cd[1]]
            for ln, pt in self.points:
                w = robot.point_expr(ln, pt)
                out["rx"].append(w[0])
                out["ry"].append(w[1])
            y = ca.vertcat(*[e for k, _ in sizes for e in out[k]])
            return ca.Function("tl_env_kinematics", [ca.vertcat(q, v)], [y])

        key = "|".join(["envs.kinematics.v1", repr(dataclasses.replace(spec, parameters=())),
                        repr(self.points)])
        self.fn = compile_function(key, build, 2 * nq, self.ny)

    def __call__(self, Q: np.ndarray, V: np.ndarray) -> KinState:
        """Kinematics of states ``Q``, ``V`` of shape (N, nq)."""
        X = np.concatenate([Q, V], axis=1)
        Y = self.fn(X[0])[None] if X.shape[0] == 1 else self.fn.batch(X)
        return KinState(Y, self.slices, V[:, self.track_index])


_KIN_CACHE: dict = {}


def _kinematics(robot, points) -> Kinematics:
    key = (id(robot), points)
    k = _KIN_CACHE.get(key)
    if k is None or k[0] is not robot:
        k = _KIN_CACHE[key] = (robot, Kinematics(robot, points))
    return k[1]


class TerrainProfile:
    """Vectorized height ``y = f(x)`` of a polyline terrain (its first and last
    segments extended, as :class:`~trackleg_gym.terrain.Terrain` does)."""

    def __init__(self, terrain):
        pts = np.asarray(terrain.points, float)
        self.xs, self.ys = pts[:, 0].copy(), pts[:, 1].copy()
        d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
        self._s0 = d0[1] / d0[0] if d0[0] > 0 else 0.0
        self._s1 = d1[1] / d1[0] if d1[0] > 0 else 0.0
        self.flat = bool(np.all(self.ys == self.ys[0]))

    def height(self, x: np.ndarray) -> np.ndarray:
        """Terrain height (m) at abscissae ``x`` (any shape)."""
        if self.flat:
            return np.full(np.shape(x), self.ys[0])
        y = np.interp(x, self.xs, self.ys)
        if self._s0:
            y += self._s0 * np.minimum(x - self.xs[0], 0.0)
        if self._s1:
            y += self._s1 * np.maximum(x - self.xs[-1], 0.0)
        return y


# ----------------------------------------------------------------------------- the task
@dataclass(frozen=True)
class Task:
    """What an environment asks of its robot (a row of the task table).

    Subclasses override the goal, progress, success and fall methods; the
    methods work on a batch (N rows) of :class:`KinState`.

    Attributes:
        name: environment name (the id is ``TrackLeg/<name>-v0``).
        robot: catalog robot name (``trackleg_gym.robots.load``).
        dt: control period, s.
        max_episode_steps: registered time limit, control steps.
        goal_names: names of the goal coordinates.
        goal_units: their units.
        goal_low, goal_high: the per-episode draw, uniform (absolute, or
            relative to the start where ``goal_relative``).
        goal_relative: per goal coordinate, whether the draw adds to the
            start's achieved value.
        goal_limits: accepted range of ``options["goal"]`` (absolute).
        tolerance: success tolerance on the goal position, m.
        rest_speed: "at rest": centre-of-mass speed below this, m/s.
        rest_rate: "at rest": every link's angular rate below this, rad/s.
        hold_time: success must hold this long to end the episode, s.
        forbidden_rods: links whose rods must not touch the terrain.
        effort_weight: weight of the effort term, per s of full actuation.
        success_bonus: reward on success.
        failure_penalty: reward lost on failure.
        start_noise: default half-width of the uniform start perturbation
            (m, rad, m/s, rad/s).
    """

    name: str = ""
    robot: str = ""
    dt: float = 0.05
    max_episode_steps: int = 200
    goal_names: tuple[str, ...] = ("x",)
    goal_units: tuple[str, ...] = ("m",)
    goal_low: tuple[float, ...] = (0.0,)
    goal_high: tuple[float, ...] = (1.0,)
    goal_relative: tuple[bool, ...] = (False,)
    goal_limits: tuple[tuple[float, float], ...] = ((-100.0, 100.0),)
    tolerance: float = 0.05
    rest_speed: float = 0.05
    rest_rate: float = 0.2
    hold_time: float = 0.2
    forbidden_rods: tuple[str, ...] = ()
    effort_weight: float = 0.1
    success_bonus: float = 1.0
    failure_penalty: float = 1.0
    start_noise: float = 0.02

    # --- per-task pieces (batched; ``ach`` = ``self.achieved(core, kin)``) ------------
    def setup(self, core: "Core") -> dict[str, Any]:
        """Constants of the task for one core (stored as ``core.consts``)."""
        return {}

    def achieved(self, core: "Core", kin: KinState) -> np.ndarray:
        """Achieved goal coordinates (N, ng)."""
        raise NotImplementedError

    def sample_goal(self, core: "Core", rng: np.random.Generator, kin: KinState) -> np.ndarray:
        """The goal of one episode (ng,), uniform in [goal_low, goal_high],
        plus the start's achieved value where ``goal_relative``."""
        lo, hi = np.asarray(self.goal_low, float), np.asarray(self.goal_high, float)
        goal = lo + (hi - lo) * rng.uniform(size=lo.size)
        return goal + np.where(self.goal_relative, self.achieved(core, kin)[0], 0.0)

    def goal_obs_entries(self, core: "Core") -> list[ObsEntry]:
        """Observation entries of the goal, relative to the robot."""
        return [
            ObsEntry(f"goal_{n}", u, -100.0, 100.0, f"goal {n} minus the robot's {n}")
            for n, u in zip(self.goal_names, self.goal_units)
        ]

    def goal_obs(self, core: "Core", kin: KinState, goal: np.ndarray, ach: np.ndarray) -> np.ndarray:
        """Goal relative to the robot (N, len(goal_obs_entries))."""
        return goal - ach

    def potential(self, core: "Core", kin: KinState, goal: np.ndarray, ach: np.ndarray) -> np.ndarray:
        """Progress potential (N,): the reward's progress term is its increase."""
        return -np.abs(goal - ach).sum(axis=1)

    def at_goal(self, core: "Core", kin: KinState, goal: np.ndarray, ach: np.ndarray,
                features: np.ndarray) -> np.ndarray:
        """Goal reached (N,) bool, before the at-rest test. ``features`` is
        (N, n_contacts): each contact's terrain feature index, -1 if free."""
        return np.all(np.abs(goal - ach) < self.tolerance, axis=1)

    def fall(self, core: "Core", kin: KinState) -> tuple[np.ndarray | None, str]:
        """(N,) bool "fallen" (or None: this task has no fall), and the reason."""
        return None, ""

    def goal_marker(self, core: "Core", goal: np.ndarray):
        """What the renderer draws for one goal (ng,): an x (flag) or (x, y)."""
        return float(goal[0])

    def describe_goal(self, goal: np.ndarray) -> dict[str, float]:
        return {n: float(g) for n, g in zip(self.goal_names, goal)}


# ----------------------------------------------------------------------------- building
@lru_cache(maxsize=64)
def _cached_robot_and_sim(robot_name: str, robot_items: tuple, dt: float, substeps, friction):
    from .. import robots, sim

    robot = robots.load(robot_name, **dict(robot_items))
    simulator = sim.Simulator(robot, dt=dt, substeps=substeps, friction=friction)
    return robot, simulator


def build_robot_and_sim(robot_name: str, robot_kwargs: Mapping[str, Any] | None, dt: float,
                        substeps: int | None = None, friction: float | None = None):
    """(Robot, Simulator) for a catalog robot, cached per arguments (both are
    used functionally: state in, state out, so environments share them)."""
    items = tuple(sorted((robot_kwargs or {}).items()))
    try:
        hash(items)
    except TypeError as e:
        raise ValueError(f"robot_kwargs = {robot_kwargs!r}: values must be numbers or strings") from e
    return _cached_robot_and_sim(robot_name, items, float(dt), substeps, friction)


def _project(robot, q, v, mode):
    """Project a near-consistent state onto the mode's constraints."""
    from .. import sim

    proj = getattr(sim, "project_state", None)
    if proj is not None:
        out = proj(robot, q, v, mode)
        return np.asarray(out[0], float), np.asarray(out[1], float)
    dyn = robot.dynamics(mode)
    return dyn.project(dyn.init_contact_coordinates(q), v)


# ----------------------------------------------------------------------------- state
@dataclass
class EnvState:
    """The state of N environments (arrays have N rows).

    Attributes:
        q, v: coordinates and velocities, (N, nq), ordered as ``robot.coordinates``.
        modes: contact mode of each, list of :class:`~trackleg_gym.model.Mode`.
        t: time since reset, s, (N,).
        steps: control steps since reset, (N,).
        goal: absolute goal coordinates, (N, ng).
        potential: progress potential of the current state, (N,).
        hold: consecutive steps the success condition has held, (N,).
        forces: contact forces (tangential, normal), N, (N, n_contacts, 2);
            zero for contacts not in touch.
        clipped: action components clipped since reset, (N,).
        ref_ids: index of each env's reference table (tracking), (N,).
        sim_states: the simulator's own state objects (scalar env only).
    """

    q: np.ndarray
    v: np.ndarray
    modes: list
    t: np.ndarray
    steps: np.ndarray
    goal: np.ndarray
    potential: np.ndarray
    hold: np.ndarray
    forces: np.ndarray
    clipped: np.ndarray
    ref_ids: np.ndarray
    sim_states: list | None = None

    @staticmethod
    def concat(parts: Sequence["EnvState"]) -> "EnvState":
        def cat(name):
            return np.concatenate([getattr(p, name) for p in parts], axis=0)

        ss = [s for p in parts for s in (p.sim_states or [None] * len(p.modes))]
        return EnvState(
            q=cat("q"), v=cat("v"), modes=[m for p in parts for m in p.modes], t=cat("t"),
            steps=cat("steps"), goal=cat("goal"), potential=cat("potential"), hold=cat("hold"),
            forces=cat("forces"), clipped=cat("clipped"), ref_ids=cat("ref_ids"), sim_states=ss,
        )

    _ARRAYS = ("q", "v", "t", "steps", "goal", "potential", "hold", "forces", "clipped", "ref_ids")

    def take(self, idx: np.ndarray) -> "EnvState":
        """The rows ``idx`` (int array) as a new state."""
        kw = {k: getattr(self, k)[idx] for k in self._ARRAYS}
        ss = None if self.sim_states is None else [self.sim_states[i] for i in idx]
        return EnvState(modes=[self.modes[i] for i in idx], sim_states=ss, **kw)

    def assign(self, mask: np.ndarray, other: "EnvState") -> None:
        """Overwrite the rows in ``mask`` (bool (N,) or int indices) with ``other``'s rows."""
        idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
        for name in ("q", "v", "t", "steps", "goal", "potential", "hold", "forces", "clipped",
                     "ref_ids"):
            getattr(self, name)[idx] = getattr(other, name)
        for k, i in enumerate(idx):
            self.modes[i] = other.modes[k]


@dataclass
class StepResult:
    """What :meth:`Core.evaluate` returns for N environments.

    Attributes:
        obs: observations, float32 (N, n_obs).
        reward: rewards (N,).
        terms: reward terms, name -> (N,).
        terminated: (N,) bool.
        truncated: (N,) bool (reference tracking ran past the reference's end;
            the time limit is applied by the TimeLimit wrapper / vector env).
        success: (N,) bool.
        failure: per env, the failure reason or None.
        events: per env, the simulator's contact events of this step.
    """

    obs: np.ndarray
    reward: np.ndarray
    terms: dict[str, np.ndarray]
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    failure: list
    events: list = field(default_factory=list)


# ----------------------------------------------------------------------------- core
class Core:
    """The environment's pure pieces for one task, robot and control period.

    Args:
        task: the :class:`Task`.
        dt: control period, s (default ``task.dt``).
        robot_kwargs: parameter overrides for ``robots.load``.
        substeps, friction: passed to :class:`trackleg_gym.sim.Simulator`.
        tracking: observe and reward the tracking of a reference trajectory.
        lookahead: reference look-ahead offsets, control steps (tracking).
        start_noise: half-width of the start perturbation (default the task's).
        reference_hold: tracking episodes truncate this long after the
            reference's end, s.

    Raises:
        ValueError: bad arguments.
    """

    def __init__(self, task: Task, *, dt: float | None = None, robot_kwargs=None, substeps=None,
                 friction=None, tracking: bool = False, lookahead: Sequence[int] = (1, 5, 10),
                 start_noise: float | None = None, reference_hold: float = 1.0):
        self.task = task
        dt = task.dt if dt is None else dt
        if not isinstance(dt, (int, float, np.floating)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt = {dt!r} is not accepted: need a finite control period > 0 s")
        self.dt = float(dt)
        noise = task.start_noise if start_noise is None else start_noise
        if not isinstance(noise, (int, float, np.floating)) or not (0 <= noise <= 1):
            raise ValueError(f"start_noise = {start_noise!r} is not accepted: need 0 <= noise <= 1")
        self.start_noise = float(noise)
        self.robot, self.sim = build_robot_and_sim(task.robot, robot_kwargs, self.dt, substeps, friction)
        r = self.robot
        # sample points of the rods that must not touch the terrain
        points, self._rod_links = [], []
        for rod in r.spec.rods:
            if rod.link in task.forbidden_rods:
                a, b = np.asarray(rod.start, float), np.asarray(rod.end, float)
                for f in np.linspace(0.0, 1.0, 5):
                    points.append((rod.link, a + f * (b - a)))
                    self._rod_links.append(rod.link)
        self.kin = _kinematics(r, tuple((ln, tuple(p)) for ln, p in points))
        self.profile = TerrainProfile(r.terrain)
        self.contacts = list(r.contacts)
        self.nc = len(self.contacts)
        self.feature_names = list(r.terrain.features)
        self._feature_index = {f: i for i, f in enumerate(self.feature_names)}
        self.weight = r.total_mass * G
        self.limits = np.asarray(r.effort_limits, float)
        self.nu, self.nq = r.nu, r.nq
        self.ng = len(task.goal_names)
        self.hold_steps = max(1, int(round(task.hold_time / self.dt)))
        self.default_mode = r.default_mode()
        self._default_state = r.default_state(self.default_mode)
        # body coordinates (not wheel contact coordinates) get the start perturbation
        contact_coords = {f"phi_{w.name}" for w in r.wheels} | {f"arc_{w.name}" for w in r.wheels}
        self.body_index = np.array([i for i, n in enumerate(r.coordinates) if n not in contact_coords])
        wheel_links = {w.link for w in r.wheels}
        self.non_wheel_links = np.array([i for i, n in enumerate(self.kin.link_names)
                                         if n not in wheel_links], int)
        self.consts = task.setup(self)
        self._mode_rows: dict[Any, tuple[np.ndarray, str]] = {}
        # tracking
        self.tracking = bool(tracking)
        la = tuple(int(k) for k in lookahead)
        if any(k < 1 for k in la) or len(set(la)) != len(la):
            raise ValueError(f"lookahead = {lookahead!r} is not accepted: need distinct step offsets >= 1")
        self.lookahead = la
        if not (isinstance(reference_hold, (int, float)) and reference_hold >= 0):
            raise ValueError(f"reference_hold = {reference_hold!r} is not accepted: need >= 0 s")
        self.reference_hold_steps = int(round(reference_hold / self.dt))
        self.tables: list = []  # reference tables (tracking)
        self.entries = self._layout()
        self.obs_low = np.array([e.low for e in self.entries], np.float32)
        self.obs_high = np.array([e.high for e in self.entries], np.float32)
        self._lo64, self._hi64 = self.obs_low.astype(float), self.obs_high.astype(float)
        self.n_obs = len(self.entries)
        nl, nt = len(self.kin.link_names), len(self.kin.track_names)
        ngo = len(task.goal_obs_entries(self))
        o, self._osl = 0, {}
        for k, n in (("goal", ngo), ("base", 3), ("sincos", 2 * nl), ("omega", nl), ("track", nt),
                     ("contact", 2 * self.nc),
                     ("scan", 0 if self.profile.flat else len(_SCAN_OFFSETS))):
            self._osl[k] = slice(o, o + n)
            o += n
        self._osl["tracking"] = slice(o, self.n_obs)
        self._scan = np.asarray(_SCAN_OFFSETS)

    # ------------------------------------------------------------------ layout
    def _layout(self) -> list[ObsEntry]:
        r, t = self.robot, self.task
        E = list(t.goal_obs_entries(self))
        E.append(ObsEntry("base_height", "m", -20.0, 20.0,
                          f"height of the base link ({r.spec.base}) origin above the terrain under it"))
        E.append(ObsEntry("base_vx", "m/s", -50.0, 50.0, "base origin velocity, x"))
        E.append(ObsEntry("base_vy", "m/s", -50.0, 50.0, "base origin velocity, y"))
        for ln in self.kin.link_names:
            E.append(ObsEntry(f"sin_{ln}", "-", -1.0, 1.0, f"sine of the {ln} world angle"))
            E.append(ObsEntry(f"cos_{ln}", "-", -1.0, 1.0, f"cosine of the {ln} world angle"))
        for ln in self.kin.link_names:
            E.append(ObsEntry(f"omega_{ln}", "rad/s", -100.0, 100.0, f"{ln} angular velocity"))
        for tn in self.kin.track_names:
            E.append(ObsEntry(f"sdot_{tn}", "m/s", -50.0, 50.0, f"track {tn} circulation speed ds/dt"))
        for c in self.contacts:
            E.append(ObsEntry(f"contact_{c}", "-", 0.0, 1.0, f"1 if {c} touches the terrain"))
            E.append(ObsEntry(f"normal_{c}", "weight", -100.0, 100.0,
                              f"normal contact force on {c}, in robot weights (m g)"))
        if not self.profile.flat:
            for d in _SCAN_OFFSETS:
                E.append(ObsEntry(f"terrain_{d:+.1f}", "m", -20.0, 20.0,
                                  f"terrain height {d:+.1f} m from the base x, minus that under the base"))
        if self.tracking:
            from .tracking import tracking_entries

            E += tracking_entries(self)
        names = [e.name for e in E]
        assert len(set(names)) == len(names), names
        return E

    @property
    def obs_names(self) -> list[str]:
        return [e.name for e in self.entries]

    # ------------------------------------------------------------------ modes
    def mode_row(self, mode) -> tuple[np.ndarray, str]:
        """(feature index per contact, -1 = free) and the mode's text."""
        row = self._mode_rows.get(mode)
        if row is None:
            d = mode.as_dict()
            row = (np.array([self._feature_index[d[c]] if c in d else -1 for c in self.contacts]),
                   str(mode))
            self._mode_rows[mode] = row
        return row

    def features(self, modes) -> np.ndarray:
        """Feature index per contact (-1 = free), (N, n_contacts)."""
        if len(modes) == 1:
            return self.mode_row(modes[0])[0][None]
        return np.array([self.mode_row(m)[0] for m in modes]).reshape(len(modes), self.nc)

    def forces_row(self, contact_forces: Mapping[str, Any]) -> np.ndarray:
        out = np.zeros((len(self.contacts), 2))
        for k, c in enumerate(self.contacts):
            f = contact_forces.get(c)
            if f is not None:
                out[k] = (float(f[0]), float(f[1]))
        return out

    # ------------------------------------------------------------------ actions
    def check_actions(self, action, n: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Validate and clip actions. Returns (clipped actions (N, nu), number
        of clipped components per env (N,)). ``n=None``: one env, shape (nu,).

        Raises:
            ValueError: wrong shape or a non-finite entry.
        """
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action {action!r} is not a numeric array: {e}") from e
        want = (self.nu,) if n is None else (n, self.nu)
        if a.shape != want:
            raise ValueError(
                f"action has shape {a.shape}; {self.task.name} expects {want} "
                f"(actuators {self.robot.actuators}, normalized to [-1, 1])"
            )
        a = a.reshape(-1, self.nu)
        bad = ~np.isfinite(a)
        if bad.any():
            rows = sorted(set(np.nonzero(bad)[0].tolist()))
            where = "" if n is None else f" in env(s) {rows[:10]}"
            raise ValueError(f"action {a[rows[0]]} is not finite{where}: NaN/inf actions are not accepted")
        clipped = np.count_nonzero((a < -1.0) | (a > 1.0), axis=1)
        return np.clip(a, -1.0, 1.0), clipped

    # ------------------------------------------------------------------ reset
    def check_options(self, options) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise ValueError(f"options = {options!r} is not accepted: need a dict with keys {_OPTION_KEYS}")
        bad = [k for k in options if k not in _OPTION_KEYS]
        if bad:
            raise ValueError(f"unknown reset option(s) {bad}; accepted: {list(_OPTION_KEYS)}")
        out = dict(options)
        if "goal" in out and out["goal"] is not None:
            out["goal"] = self._check_goal(out["goal"])
        if "noise" in out:
            nz = out["noise"]
            if not isinstance(nz, (int, float, np.floating)) or not (0 <= nz <= 1):
                raise ValueError(f"options['noise'] = {nz!r} is not accepted: need 0 <= noise <= 1")
        if "state" in out and out["state"] is not None:
            out["state"] = self._check_state(out["state"])
        if out.get("reference") is not None and not self.tracking:
            raise ValueError(
                "options['reference'] needs a tracking environment: make it with "
                "gym.make(id, reference=...) or tracking=True"
            )
        return out

    def _check_goal(self, goal) -> np.ndarray:
        t = self.task
        try:
            g = np.atleast_1d(np.asarray(goal, dtype=float)).ravel()
        except (TypeError, ValueError) as e:
            raise ValueError(f"options['goal'] = {goal!r} is not numeric") from e
        if g.size != self.ng or not np.all(np.isfinite(g)):
            raise ValueError(
                f"options['goal'] = {goal!r} is not accepted: need {self.ng} finite number(s) "
                f"{list(t.goal_names)} ({', '.join(t.goal_units)})"
            )
        for k, ((lo, hi), n) in enumerate(zip(t.goal_limits, t.goal_names)):
            if not lo <= g[k] <= hi:
                raise ValueError(f"options['goal'] {n} = {g[k]!r} is outside the accepted range [{lo}, {hi}]")
        return g

    def _check_state(self, state):
        mode = None
        if isinstance(state, Mapping):
            bad = [k for k in state if k not in ("q", "v", "mode")]
            if bad or "q" not in state:
                raise ValueError(
                    f"options['state'] keys {sorted(state)} are not accepted: need 'q' and optionally "
                    f"'v', 'mode'"
                )
            q, v, mode = state["q"], state.get("v"), state.get("mode")
        elif isinstance(state, (tuple, list)) and len(state) in (2, 3):
            q, v = state[0], state[1]
            mode = state[2] if len(state) == 3 else None
        else:
            raise ValueError(
                f"options['state'] = {state!r} is not accepted: need (q, v), (q, v, mode) or "
                f"{{'q': ..., 'v': ..., 'mode': ...}}"
            )
        arrs = []
        for name, x in (("q", q), ("v", v if v is not None else np.zeros(self.nq))):
            try:
                a = np.asarray(x, dtype=float).ravel()
            except (TypeError, ValueError) as e:
                raise ValueError(f"options['state'] {name} = {x!r} is not numeric") from e
            if a.size != self.nq or not np.all(np.isfinite(a)):
                raise ValueError(
                    f"options['state'] {name} has {a.size} entries or is not finite; need {self.nq} "
                    f"finite numbers ordered as {self.robot.coordinates}"
                )
            arrs.append(a)
        m = self.robot.mode(mode)  # ValueError on an unknown mode
        return arrs[0], arrs[1], m

    def initial(self, rng: np.random.Generator, options=None, ref_id: int = -1) -> EnvState:
        """A start state for one environment (N = 1) from ``rng`` and ``options``.

        Keys of ``options``: ``goal`` (absolute goal coordinates), ``state``
        (start ``(q, v[, mode])``, used as given; it must satisfy the mode's
        constraints), ``noise`` (start perturbation half-width for this reset),
        ``reference`` (tracking only: the reference of this episode).

        Raises:
            ValueError: bad options or an inconsistent start state.
        """
        opts = self.check_options(options)
        r = self.robot
        table = None
        if self.tracking:
            if opts.get("reference") is not None:
                ref_id = self.add_reference(opts["reference"])
            if ref_id < 0:
                raise ValueError(
                    "this tracking environment has no reference: pass gym.make(id, reference=...) "
                    "or reset(options={'reference': ...})"
                )
            table = self.tables[ref_id]
        noise = float(opts.get("noise", self.start_noise))
        if opts.get("state") is not None:
            q, v, mode = opts["state"]
        else:
            if table is not None:
                q, v, mode = table.q[0].copy(), table.v[0].copy(), table.mode
            else:
                mode = self.default_mode
                q, v = self._default_state[0].copy(), self._default_state[1].copy()
            if noise > 0:
                bi = self.body_index
                q[bi] += noise * rng.uniform(-1.0, 1.0, bi.size)
                v[bi] += noise * rng.uniform(-1.0, 1.0, bi.size)
                q, v = _project(r, q, v, mode)
        try:
            s0 = self.sim.initial_state(q, v, mode)
        except ValueError as e:
            raise ValueError(f"start state rejected by the simulator: {e}") from e
        q, v, mode = np.asarray(s0.q, float), np.asarray(s0.v, float), s0.mode
        kin = self.kin(q[None], v[None])
        if opts.get("goal") is not None:
            goal = opts["goal"]
        elif table is not None:
            goal = table.goal.copy()
        else:
            goal = self.task.sample_goal(self, rng, kin)
        goal = np.asarray(goal, float)[None]
        pot = self.task.potential(self, kin, goal, self.task.achieved(self, kin))
        forces = self.forces_row(self.sim.contact_forces(s0, np.zeros(self.nu)))[None]
        return EnvState(
            q=q[None].copy(), v=v[None].copy(), modes=[mode], t=np.zeros(1), steps=np.zeros(1, int),
            goal=goal, potential=pot, hold=np.zeros(1, int), forces=forces,
            clipped=np.zeros(1, int), ref_ids=np.array([ref_id if table is not None else -1]),
            sim_states=[s0],
        )

    def add_reference(self, reference) -> int:
        """Register a reference trajectory; returns its table index."""
        from .tracking import Reference, ReferenceTable

        if isinstance(reference, ReferenceTable):
            table = reference
        else:
            table = ReferenceTable.build(self, Reference.coerce(reference, self.robot))
        for i, t in enumerate(self.tables):
            if t is table:
                return i
        self.tables.append(table)
        return len(self.tables) - 1

    def prune_references(self, in_use: np.ndarray, keep: Sequence[int] = ()) -> np.ndarray:
        """Drop reference tables no env uses; returns remapped ``in_use`` ids."""
        used = sorted(set(int(i) for i in in_use if i >= 0) | set(keep))
        remap = {old: new for new, old in enumerate(used)}
        self.tables = [self.tables[i] for i in used]
        return np.array([remap.get(int(i), -1) for i in in_use])

    # ------------------------------------------------------------------ transition
    def _scaled(self, a: np.ndarray) -> np.ndarray:
        return a * self.limits  # actions in [-1, 1] -> N or N m

    def transition_one(self, state: EnvState, a: np.ndarray):
        """One control period of one env with the simulator's single step.

        Returns (q2, v2, modes2, forces, failures, events, sim_states)."""
        s = state.sim_states[0]
        try:
            s2, info = self.sim.step(s, self._scaled(a[0]))
        except (np.linalg.LinAlgError, FloatingPointError) as e:  # reported, not swallowed
            return (state.q.copy(), state.v.copy(), list(state.modes), state.forces.copy(),
                    [f"numerical failure: {type(e).__name__}: {e}"], [[]], [s])
        fail = getattr(info, "failure", None)
        q2, v2 = np.asarray(s2.q, float)[None], np.asarray(s2.v, float)[None]
        if fail is None and not (np.all(np.isfinite(q2)) and np.all(np.isfinite(v2))):
            fail = "numerical failure: non-finite state"
        if fail is not None:
            return (state.q.copy(), state.v.copy(), list(state.modes), state.forces.copy(),
                    [_numerical(fail)],
                    [list(getattr(info, "events", []) or [])], [s])
        forces = self.forces_row(info.contact_forces or {})[None]
        return q2, v2, [s2.mode], forces, [None], [list(info.events or [])], [s2]

    def transition_batch(self, state: EnvState, a: np.ndarray):
        """One control period of N envs in one batched simulator call.

        Returns (q2, v2, modes2, forces, failures, events, None)."""
        N = state.q.shape[0]
        Q2, V2, modes2, infos = self.sim.step_batch(state.q, state.v, self._scaled(a), list(state.modes))
        Q2, V2 = np.array(Q2, float), np.array(V2, float)
        modes2 = list(modes2)
        forces = np.array(infos.contact_forces, float).reshape(N, len(self.contacts), 2)
        failures: list = list(infos.failure)
        events: list = [[] for _ in range(N)]
        finite = np.all(np.isfinite(Q2), axis=1) & np.all(np.isfinite(V2), axis=1)
        for i in np.flatnonzero(~finite):
            if failures[i] is None:
                failures[i] = "non-finite state"
        for i, ev in enumerate(infos.events):
            if ev:  # the batch's event times start at 0: put them on the env's clock
                t0 = float(state.t[i])
                events[i] = [dataclasses.replace(e, time=t0 + e.time) for e in ev]
        for i, f in enumerate(failures):
            if f is not None:
                failures[i] = _numerical(f)
                Q2[i], V2[i], modes2[i] = state.q[i], state.v[i], state.modes[i]
                forces[i] = state.forces[i]
        return Q2, V2, modes2, forces, failures, events, None

    # ------------------------------------------------------------------ evaluation
    def observe(self, state: EnvState, kin: KinState | None = None, features=None,
                ach: np.ndarray | None = None) -> np.ndarray:
        """Observations (N, n_obs) float32, clipped to the space's bounds."""
        kin = self.kin(state.q, state.v) if kin is None else kin
        features = self.features(state.modes) if features is None else features
        ach = self.task.achieved(self, kin) if ach is None else ach
        N, b, o = state.q.shape[0], self.kin.base, self._osl
        obs = np.empty((N, self.n_obs))
        obs[:, o["goal"]] = self.task.goal_obs(self, kin, state.goal, ach)
        bx = kin.px[:, b]
        hb = self.profile.height(bx)
        base = obs[:, o["base"]]
        base[:, 0] = kin.py[:, b] - hb
        base[:, 1] = kin.vx[:, b]
        base[:, 2] = kin.vy[:, b]
        obs[:, o["sincos"]] = kin.sincos
        obs[:, o["omega"]] = kin.omega
        obs[:, o["track"]] = kin.track_speed
        con = obs[:, o["contact"]]
        con[:, 0::2] = features >= 0
        con[:, 1::2] = state.forces[:, :, 1] * (1.0 / self.weight)
        if not self.profile.flat:
            obs[:, o["scan"]] = self.profile.height(bx[:, None] + self._scan) - hb[:, None]
        if self.tracking:
            from .tracking import tracking_obs

            obs[:, o["tracking"]] = tracking_obs(self, state, kin)
        np.minimum(np.maximum(obs, self._lo64, out=obs), self._hi64, out=obs)
        return obs.astype(np.float32)

    def rest(self, kin: KinState) -> np.ndarray:
        """At rest (N,): centre-of-mass speed and every link's angular rate small."""
        t = self.task
        cv = kin.com_vel
        slow = cv[:, 0] ** 2 + cv[:, 1] ** 2 < t.rest_speed**2
        return slow & (np.abs(kin.omega).max(axis=1) < t.rest_rate)

    def evaluate(self, prev: EnvState, new: EnvState, a: np.ndarray, failures: list,
                 events: list) -> StepResult:
        """Observation, reward, success and failure after a transition
        ``prev -> new`` driven by the clipped actions ``a`` (N, nu)."""
        t = self.task
        N = new.q.shape[0]
        kin = self.kin(new.q, new.v)
        features = self.features(new.modes)
        ach = t.achieved(self, kin)
        pot = t.potential(self, kin, new.goal, ach)
        failure = list(failures)
        numeric = np.array([f is not None for f in failures]) if N > 1 else \
            np.array([failures[0] is not None])
        # forbidden contact: a rod's centre line below the terrain
        if self._rod_links:
            touch = kin.ry < self.profile.height(kin.rx)
            if touch.any():
                for i in np.flatnonzero(touch.any(axis=1)):
                    if failure[i] is None:
                        k = int(np.argmax(touch[i]))
                        failure[i] = f"forbidden contact: the {self._rod_links[k]} rod touches the terrain"
        fallen, why = t.fall(self, kin)
        if fallen is not None and fallen.any():
            for i in np.flatnonzero(fallen):
                if failure[i] is None:
                    failure[i] = f"fall: {why}"
        away = np.abs(kin.px[:, self.kin.base]) > _X_LIMIT
        if away.any():
            for i in np.flatnonzero(away):
                if failure[i] is None:
                    failure[i] = f"left the terrain: |x| > {_X_LIMIT:g} m"
        failed = np.array([f is not None for f in failure]) if N > 1 else \
            np.array([failure[0] is not None])
        ok = t.at_goal(self, kin, new.goal, ach, features) & self.rest(kin) & ~failed
        new.hold = np.where(ok, prev.hold + 1, 0)
        success = new.hold >= self.hold_steps
        terms: dict[str, np.ndarray] = {}
        if self.tracking:
            from .tracking import tracking_reward

            terms["tracking"] = np.where(numeric, 0.0, tracking_reward(self, new, kin))
        else:
            terms["progress"] = np.where(numeric, 0.0, pot - prev.potential)
        terms["effort"] = (-t.effort_weight * self.dt / max(self.nu, 1)) * (a * a).sum(axis=1)
        terms["success"] = t.success_bonus * success
        terms["failure"] = -t.failure_penalty * failed
        new.potential = np.where(numeric, prev.potential, pot)
        reward = sum(terms.values())
        terminated = success | failed
        if self.tracking:
            ends = np.array([self.tables[i].n_steps if i >= 0 else 0 for i in new.ref_ids])
            truncated = (new.steps >= ends + self.reference_hold_steps) & ~terminated
        else:
            truncated = np.zeros(N, bool)
        obs = self.observe(new, kin, features, ach)
        return StepResult(obs=obs, reward=reward, terms=terms, terminated=terminated,
                          truncated=truncated, success=success, failure=failure, events=events)

    def advance(self, prev: EnvState, a: np.ndarray, clipped: np.ndarray, batched: bool):
        """transition + evaluate. Returns (new state, StepResult)."""
        fn = self.transition_batch if batched else self.transition_one
        q2, v2, modes2, forces, failures, events, sim_states = fn(prev, a)
        new = EnvState(q=q2, v=v2, modes=modes2, t=prev.t + self.dt, steps=prev.steps + 1,
                       goal=prev.goal, potential=prev.potential, hold=prev.hold, forces=forces,
                       clipped=prev.clipped + clipped, ref_ids=prev.ref_ids, sim_states=sim_states)
        return new, self.evaluate(prev, new, a, failures, events)

    # ------------------------------------------------------------------ rendering
    def renderer(self, width: int, height: int):
        """A :class:`trackleg_gym.render.Renderer` that follows the robot,
        at least 5 m wide."""
        try:
            from ..render import Renderer
        except ImportError as e:  # pragma: no cover - optional dependency
            raise ImportError(
                f"rendering needs the 'render' extra ({e}); install it with "
                "pip install 'trackleg-gym[render]'"
            ) from e
        r = Renderer(self.robot, width=int(width), height=int(height), follow=True, supersample=1)
        x0, x1, y0 = r.view
        if x1 - x0 < 5.0:
            c, w = 0.5 * (x0 + x1), 5.0
            y0 -= 0.5 * (w - (x1 - x0)) * height / width
            r.view = (c - w / 2, c + w / 2, y0)
        return r

    def frame(self, renderer, state: EnvState, i: int) -> np.ndarray:
        """The picture of env ``i``: terrain, robot (tracks circulating with
        ``s``), goal, the reference's ghost when tracking, time and mode."""
        q = state.q[i]
        ghost = None
        if self.tracking and state.ref_ids[i] >= 0:
            tb = self.tables[int(state.ref_ids[i])]
            ghost = tb.q[min(int(state.steps[i]), tb.n_steps)]
        kin = self.kin(state.q[i : i + 1], state.v[i : i + 1])
        err = state.goal[i] - self.task.achieved(self, kin)[0]
        text = (f"{self.task.name}  t = {state.t[i]:.2f} s\nmode {self.mode_row(state.modes[i])[1]}\n"
                f"goal error {np.abs(err).max():.2f} m")
        return renderer.frame(q, ghost_q=ghost, goal=self.task.goal_marker(self, state.goal[i]), text=text)

    # ------------------------------------------------------------------ info
    def info_one(self, state: EnvState, res: StepResult | None = None, clipped: int = 0) -> dict:
        """The info dict of one env (row 0)."""
        mode = state.modes[0]
        feat, mode_text = self.mode_row(mode)
        info: dict[str, Any] = {
            "t": float(state.t[0]),
            "mode": mode_text,
            "contact_forces": {c: (float(state.forces[0, k, 0]), float(state.forces[0, k, 1]))
                               for k, c in enumerate(self.contacts) if feat[k] >= 0},
            "events": list(res.events[0]) if res is not None else [],
            "is_success": bool(res.success[0]) if res is not None else False,
            "failure": res.failure[0] if res is not None else None,
            "goal": state.goal[0].copy(),
            "action_clipped": int(clipped),
            "action_clipped_total": int(state.clipped[0]),
        }
        if res is not None:
            for k, val in res.terms.items():
                info[f"reward_{k}"] = float(val[0])
        return info


def _numerical(msg) -> str:
    msg = str(msg)
    return msg if msg.startswith("numerical failure") else f"numerical failure: {msg}"


# ----------------------------------------------------------------------------- scalar env
def _has_display() -> bool:
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class TrackLegEnv(gym.Env):
    """Base class of the TrackLeg environments (see each task's docstring).

    Subclasses set the class attribute ``task``. Constructor arguments are
    documented in the task classes ("Arguments").
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    task: Task = Task()

    def __init__(self, render_mode: str | None = None, *, dt: float | None = None,
                 reference=None, tracking: bool | None = None, lookahead: Sequence[int] = (1, 5, 10),
                 start_noise: float | None = None, robot_kwargs: Mapping[str, Any] | None = None,
                 substeps: int | None = None, friction: float | None = None,
                 reference_hold: float = 1.0, width: int = 640, height: int = 360):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r} is not accepted; use one of {self.metadata['render_modes']} or None"
            )
        self._kwargs = dict(render_mode=render_mode, dt=dt, reference=reference, tracking=tracking,
                            lookahead=tuple(lookahead), start_noise=start_noise,
                            robot_kwargs=dict(robot_kwargs or {}), substeps=substeps,
                            friction=friction, reference_hold=reference_hold, width=width,
                            height=height)
        tracking = (reference is not None) if tracking is None else bool(tracking)
        self.core = Core(self.task, dt=dt, robot_kwargs=robot_kwargs, substeps=substeps,
                         friction=friction, tracking=tracking, lookahead=lookahead,
                         start_noise=start_noise, reference_hold=reference_hold)
        self._ref_id = self.core.add_reference(reference) if reference is not None else -1
        self.dt = self.core.dt
        self.robot = self.core.robot
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.dt}
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (self.core.nu,), np.float32)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self._state: EnvState | None = None
        self._renderer = None
        self._size = (int(width), int(height))
        self.frames: deque = deque(maxlen=10000)  # "human" mode without a display keeps frames
        self._figure = None

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = self.core.initial(self.np_random, options, self._ref_id)
        if self.core.tracking:
            self._ref_id = int(state.ref_ids[0])
            self.core.tables = [self.core.tables[self._ref_id]]  # keep only the one in use
            self._ref_id = state.ref_ids[0] = 0
        self._state = state
        obs = self.core.observe(state)[0]
        info = self.core.info_one(state)
        info["goal_named"] = self.task.describe_goal(state.goal[0])
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a, clipped = self.core.check_actions(action, None)
        self._state, res = self.core.advance(self._state, a, clipped, batched=False)
        info = self.core.info_one(self._state, res, int(clipped[0]))
        if self.render_mode == "human":
            self.render()
        return (res.obs[0], float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]), info)

    # ------------------------------------------------------------------ state access
    @property
    def state(self) -> dict[str, Any]:
        """Current ``{"q", "v", "mode", "t", "goal"}`` (copies)."""
        s = self._require_state()
        return {"q": s.q[0].copy(), "v": s.v[0].copy(), "mode": s.modes[0], "t": float(s.t[0]),
                "goal": s.goal[0].copy()}

    @property
    def reference(self):
        """The current reference table (tracking) or None."""
        if not self.core.tracking or self._ref_id < 0:
            return None
        return self.core.tables[self._ref_id]

    def _require_state(self) -> EnvState:
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._state

    # ------------------------------------------------------------------ rendering
    def _frame(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = self.core.renderer(*self._size)
        return self.core.frame(self._renderer, self._require_state(), 0)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; make the env with render_mode='rgb_array' or 'human'"
            )
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def _show(self, frame: np.ndarray) -> None:
        """'human' mode: a matplotlib window when a display exists, otherwise
        the frame is appended to :attr:`frames` (headless CI)."""
        if self._figure is None and _has_display():
            try:
                import matplotlib

                if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo", "template"):
                    import matplotlib.pyplot as plt

                    plt.ion()
                    fig, ax = plt.subplots()
                    ax.axis("off")
                    self._figure = (plt, fig, ax.imshow(frame))
            except Exception:  # noqa: BLE001 - no usable GUI backend: keep frames instead
                self._figure = None
        if self._figure is not None:
            plt, fig, im = self._figure
            im.set_data(frame)
            fig.canvas.draw_idle()
            plt.pause(1.0 / self.metadata["render_fps"])
        else:
            self.frames.append(frame)

    def close(self):
        if self._figure is not None:
            plt, fig, _ = self._figure
            plt.close(fig)
            self._figure = None
        self._renderer = None

    # ------------------------------------------------------------------ pickling
    def __getstate__(self):
        s = self._state
        snap = None
        if s is not None:
            snap = {k: getattr(s, k) for k in ("q", "v", "t", "steps", "goal", "potential", "hold",
                                                "forces", "clipped", "ref_ids")}
            snap["modes"] = [str(m) for m in s.modes]
            snap["sim_states"] = list(s.sim_states)
        tables = self.core.tables if self.core.tracking else []
        return {"kwargs": self._kwargs, "state": snap, "np_random": self._np_random,
                "np_random_seed": self._np_random_seed, "spec": self.spec, "tables": tables,
                "ref_id": self._ref_id, "frames": list(self.frames)}

    def __setstate__(self, d):
        kw = dict(d["kwargs"])
        self.__init__(**kw)
        self._np_random, self._np_random_seed = d["np_random"], d["np_random_seed"]
        self.spec = d["spec"]
        self.core.tables = list(d["tables"])
        self._ref_id = d["ref_id"]
        self.frames.extend(d["frames"])
        snap = d["state"]
        if snap is not None:
            snap = dict(snap)
            snap["modes"] = [self.robot.mode(m) for m in snap["modes"]]
            self._state = EnvState(**snap)
