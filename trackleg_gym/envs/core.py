"""The functional core of the TrackLeg environments (:class:`Core`).

Following Gymnasium's functional-env design (``gymnasium/functional.py``), an
environment is split into pure pieces that work on a *batch* of N states held
in numpy arrays:

* :meth:`Core.initial` - a start state, goal and reference from a seeded
  ``np.random.Generator`` and the reset ``options``;
* :meth:`Core.transition_batch` - one control period of the simulator
  (:mod:`trackleg_gym.sim`) for N envs;
* :meth:`Core.evaluate` - observation, reward terms, success and failure of
  the new states: the verdict of one compiled function of the state
  (:class:`~trackleg_gym.envs.compiled.Evaluator`);
* :meth:`Core.step_one` - the same for one env in one pass (the simulator's
  single-state step, the same evaluator's verdict read in place).

The scalar :class:`~trackleg_gym.envs.base.TrackLegEnv` steps with
:meth:`Core.step_one`, :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`
with N environments in one call of the simulator's batched step; reward,
success and failure are the evaluator's outputs on both, and a test checks
that they produce the same trajectories.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from .compiled import VERDICT, Evaluator, Kinematics, Projector, SymKin, TerrainHeight
from .state import Current, EnvState, StepResult, mode_groups
from .task import G, ObsEntry, Task

__all__ = ["Core", "X_LIMIT", "build_robot_and_sim"]

_OPTION_KEYS = ("goal", "state", "noise", "reference")
_ZERO_CLIPPED = np.zeros(1, int)  # never written to
_NO_FORCE = (0.0, 0.0)
_SCAN_OFFSETS = (-0.5, 0.5, 1.0, 1.5, 2.0)  # m, terrain height scan around the base
X_LIMIT = 500.0  # m, |x| beyond this ends an episode ("left the terrain")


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


_SHARED: dict = {}


def _shared(kind: str, robot, *key):
    """Compiled helpers shared by every core of one robot object."""
    k = (kind, id(robot)) + key
    hit = _SHARED.get(k)
    if hit is None or hit[0] is not robot:
        if kind == "kin":
            obj = Kinematics(robot)
        elif kind == "proj":
            obj = Projector(robot, key[0])
        else:
            raise KeyError(kind)
        hit = _SHARED[k] = (robot, obj)
    return hit[1]


# ----------------------------------------------------------------------------- state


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

    x_limit = X_LIMIT

    def __init__(self, task: Task, *, dt: float | None = None, robot_kwargs=None, substeps=None,
                 friction=None, tracking: bool = False, lookahead: Sequence[int] = (1, 5, 10),
                 start_noise: float | None = None, reference_hold: float = 1.0, extension=None):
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
        self.kin = _shared("kin", r)
        self.link_names = self.kin.link_names
        self.link_index = self.kin.index
        self.base_index = self.kin.base
        self.track_names = self.kin.track_names
        self.height = TerrainHeight(r.terrain)
        self.contacts = list(r.contacts)
        self.nc = len(self.contacts)
        self._contact_index = {c: i for i, c in enumerate(self.contacts)}
        self.feature_names = list(r.terrain.features)
        self._feature_index = {f: i for i, f in enumerate(self.feature_names)}
        self.weight = r.total_mass * G
        self.limits = np.asarray(r.effort_limits, float)
        self.nu, self.nq = r.nu, r.nq
        self.ng = len(task.goal_names)
        self.hold_steps = max(1, int(round(task.hold_time / self.dt)))
        # the simulator's own (normalized) object: its batched step groups rows by identity first
        self.default_mode = self.sim.mode(r.default_mode())
        self._default_state = r.default_state(self.default_mode)
        # body coordinates (not wheel contact coordinates) get the start perturbation
        contact_coords = {f"phi_{w.name}" for w in r.wheels} | {f"arc_{w.name}" for w in r.wheels}
        self.body_index = np.array([i for i, n in enumerate(r.coordinates) if n not in contact_coords])
        self._body_all = self.body_index.size == r.nq  # every coordinate is a body coordinate
        wheel_links = {w.link for w in r.wheels}
        self.non_wheel_links = np.array([i for i, n in enumerate(self.link_names)
                                         if n not in wheel_links], int)
        # sample points of the rods that must not touch the terrain
        self.rod_points, self._rod_links = [], []
        for rod in r.spec.rods:
            if rod.link in task.forbidden_rods:
                a, b = np.asarray(rod.start, float), np.asarray(rod.end, float)
                for f in np.linspace(0.0, 1.0, 5):
                    p = a + f * (b - a)
                    self.rod_points.append((rod.link, (float(p[0]), float(p[1]))))
                    self._rod_links.append(rod.link)
        self.consts = task.setup(self)
        self._mode_rows: dict[Any, tuple[np.ndarray, str]] = {}
        self._mode_ids: dict[int, tuple[Any, tuple[np.ndarray, str]]] = {}
        # tracking
        self.tracking = bool(tracking)
        self._first_term = "reward_tracking" if self.tracking else "reward_progress"  # the info's first reward
        # what tracking adds (envs.tracking.TRACKING, passed in by the gym classes above this module)
        self.extension = extension
        if self.tracking and extension is None:
            raise ValueError("tracking = True needs the tracking extension: "
                             "Core(..., extension=trackleg_gym.envs.tracking.TRACKING)")
        la = tuple(int(k) for k in lookahead)
        if any(k < 1 for k in la) or len(set(la)) != len(la):
            raise ValueError(f"lookahead = {lookahead!r} is not accepted: need distinct step offsets >= 1")
        self.lookahead = la
        if not (isinstance(reference_hold, (int, float)) and reference_hold >= 0):
            raise ValueError(f"reference_hold = {reference_hold!r} is not accepted: need >= 0 s")
        self.reference_hold_steps = int(round(reference_hold / self.dt))
        self.tables: list = []  # reference tables (tracking)
        # observation layout and the compiled evaluator
        base_entries = self._base_layout()
        self.n_base_obs = len(base_entries)
        self.layout_key = tuple(e.name for e in base_entries)
        self.entries = list(base_entries)
        if self.tracking:
            self.entries += self.extension.entries(self)
        names = [e.name for e in self.entries]
        assert len(set(names)) == len(names), names
        self.obs_low = np.array([e.low for e in self.entries], np.float32)
        self.obs_high = np.array([e.high for e in self.entries], np.float32)
        self._lo64, self._hi64 = self.obs_low.astype(float), self.obs_high.astype(float)
        self.n_obs = len(self.entries)
        lo, hi = self._lo64[: self.n_base_obs], self._hi64[: self.n_base_obs]
        self.evaluator = _evaluator(self, lo, hi)
        self._esl = self.evaluator.sl
        # the evaluator's input after (q, v) for current(): no goal, free contacts, no force, no action
        self._limits_list = self.limits.tolist()
        sl = self._esl
        self._i_kind, self._sl_below, self._sl_obs = sl["kind"].start, sl["below"], sl["obs"]
        if [sl[k].start - self._i_kind for k in VERDICT] != list(range(len(VERDICT))):
            raise RuntimeError("evaluator layout changed: step_one reads the verdict as one slice")
        self._projector = None  # the default mode's start-state projection (_initial_plain)
        self._default_lists = (self._default_state[0].tolist(), self._default_state[1].tolist())
        self._body_list = self.body_index.tolist()
        # the goal draw needs the start's achieved goal (else _initial_plain skips computing it)
        self._goal_needs_ach = type(task).sample_goal is not Task.sample_goal or any(task.goal_relative)
        self._no_ach = np.zeros((1, self.ng))
        self._mode_one_ids: dict[int, tuple] = {}
        self._current_pad = np.concatenate([np.zeros(self.ng), -np.ones(self.nc), np.zeros(self.nc),
                                            np.zeros(self.nu), np.zeros(3)])

    # ------------------------------------------------------------------ layout
    def _base_layout(self) -> list[ObsEntry]:
        r, t = self.robot, self.task
        E = list(t.goal_obs_entries(self))
        E.append(ObsEntry("base_height", "m", -20.0, 20.0,
                          f"height of the base link ({r.spec.base}) origin above the terrain under it"))
        E.append(ObsEntry("base_vx", "m/s", -50.0, 50.0, "base origin velocity, x"))
        E.append(ObsEntry("base_vy", "m/s", -50.0, 50.0, "base origin velocity, y"))
        for ln in self.link_names:
            E.append(ObsEntry(f"sin_{ln}", "-", -1.0, 1.0, f"sine of the {ln} world angle"))
            E.append(ObsEntry(f"cos_{ln}", "-", -1.0, 1.0, f"cosine of the {ln} world angle"))
        for ln in self.link_names:
            E.append(ObsEntry(f"omega_{ln}", "rad/s", -100.0, 100.0, f"{ln} angular velocity"))
        for tn in self.track_names:
            E.append(ObsEntry(f"sdot_{tn}", "m/s", -50.0, 50.0, f"track {tn} circulation speed ds/dt"))
        for c in self.contacts:
            E.append(ObsEntry(f"contact_{c}", "-", 0.0, 1.0, f"1 if {c} touches the terrain"))
            E.append(ObsEntry(f"normal_{c}", "weight", -100.0, 100.0,
                              f"normal contact force on {c}, in robot weights (m g)"))
        if not self.height.flat:
            for d in _SCAN_OFFSETS:
                E.append(ObsEntry(f"terrain_{d:+.1f}", "m", -20.0, 20.0,
                                  f"terrain height {d:+.1f} m from the base x, minus that under the base"))
        return E

    @staticmethod
    def _sym_obs(core: Core, k: SymKin, inp, ach) -> list:
        """The non-tracking observation, symbolically, in :meth:`_base_layout` order."""
        b = core.base_index
        hb = core.height.sym(k.px[b])
        g = core.task.sym_goal_obs(core, k, inp.goal, ach)
        out = [g[i] for i in range(g.numel())]
        out += [k.py[b] - hb, k.vx[b], k.vy[b]]
        for th in k.ang:
            out += [ca.sin(th), ca.cos(th)]
        out += list(k.omega) + list(k.track_speed)
        for j in range(core.nc):
            out += [inp.feat[j] >= 0, inp.normal[j] / core.weight]
        if not core.height.flat:
            out += [core.height.sym(k.px[b] + d) - hb for d in _SCAN_OFFSETS]
        return out

    @property
    def obs_names(self) -> list[str]:
        return [e.name for e in self.entries]

    # ------------------------------------------------------------------ modes
    def mode_row(self, mode) -> tuple[np.ndarray, str]:
        """(feature index per contact, -1 = free) and the mode's text."""
        hit = self._mode_ids.get(id(mode))  # by identity first: hashing a Mode costs more
        if hit is not None and hit[0] is mode:
            return hit[1]
        row = self._mode_rows.get(mode)
        if row is None:
            d = mode.as_dict()
            row = (np.array([self._feature_index[d[c]] if c in d else -1 for c in self.contacts], float),
                   str(mode))
            self._mode_rows[mode] = row
        if len(self._mode_ids) < 4096:
            self._mode_ids[id(mode)] = (mode, row)  # keeps the mode alive, so its id stays unique
        return row

    def features(self, modes) -> np.ndarray:
        """Feature index per contact (-1 = free), (N, n_contacts), float."""
        N = len(modes)
        if N == 1:
            return self.mode_row(modes[0])[0][None]
        first, inv = mode_groups(modes)
        rows = np.array([self.mode_row(modes[i])[0] for i in first]).reshape(len(first), self.nc)
        return rows[inv]

    def forces_row(self, contact_forces: Mapping[str, Any]) -> np.ndarray:
        """(n_contacts, 2) tangential and normal forces from ``{contact: (t, n)}``."""
        out = np.zeros((self.nc, 2))
        idx = self._contact_index
        for c, f in contact_forces.items():
            out[idx[c]] = f
        return out

    def current(self, q, v, goal=None, modes=None) -> Current:
        """Achieved goal, base motion and link angles of states (N rows)."""
        q, v = np.atleast_2d(q), np.atleast_2d(v)
        N = q.shape[0]
        if N == 1 and goal is None and modes is None:  # one state: the common case, kept cheap
            Y = self.evaluator.fn(np.concatenate((q[0], v[0], self._current_pad)))[None]
            s = self._esl
            return Current(Y[:, s["ach"]], Y[:, s["base"]], Y[:, s["ang"]])
        goal = np.zeros((N, self.ng)) if goal is None else np.atleast_2d(goal)
        feat = -np.ones((N, self.nc)) if modes is None else self.features(list(modes))
        Y = self.evaluator(q, v, goal, feat, np.zeros((N, self.nc)), np.zeros((N, self.nu)))
        s = self._esl
        return Current(Y[:, s["ach"]], Y[:, s["base"]], Y[:, s["ang"]])

    def at_goal(self, q, v, goal, modes) -> np.ndarray:
        """The task's goal condition (success without its rest and hold
        requirements: position tolerance, and e.g. rods upright or base
        level) of states (N rows) in ``modes``, from the compiled evaluator: (N,) bool."""
        q, v = np.atleast_2d(q), np.atleast_2d(v)
        N = q.shape[0]
        Y = self.evaluator(q, v, np.atleast_2d(goal), self.features(list(modes)), np.zeros((N, self.nc)),
                           np.zeros((N, self.nu)))
        return Y[:, self._esl["at_goal"]][:, 0] > 0.5

    def at_rest(self, q, v) -> np.ndarray:
        """The task's "at rest" (centre-of-mass speed below ``rest_speed``
        and every link's angular rate below ``rest_rate``) of states (N
        rows), from the compiled evaluator: (N,) bool."""
        q, v = np.atleast_2d(q), np.atleast_2d(v)
        N = q.shape[0]
        Y = self.evaluator(q, v, np.zeros((N, self.ng)), -np.ones((N, self.nc)), np.zeros((N, self.nc)),
                           np.zeros((N, self.nu)))
        return Y[:, self._esl["rest"]][:, 0] > 0.5

    # ------------------------------------------------------------------ actions
    def check_actions(self, action, n: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Validate and clip actions. Returns (clipped actions (N, nu), number
        of clipped components per env (N,)). ``n=None``: one env, shape (nu,).

        Raises:
            ValueError: wrong shape or a non-finite entry.
        """
        try:
            a = np.asarray(action)
            kind = a.dtype.kind
            if kind != "c":  # float() would drop an imaginary part with only a warning
                a = a.astype(float, copy=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action {action!r} is not a numeric array: {e}") from None
        if kind == "c":
            raise ValueError(f"action {action!r} is complex: need real numbers in [-1, 1]")
        want = (self.nu,) if n is None else (n, self.nu)
        if n is None and a.shape == want:  # one env: the common case, kept cheap
            lo, hi = float(a.min()), float(a.max()) if self.nu else (0.0, 0.0)
            if -1.0 <= lo and hi <= 1.0:
                return a[None], _ZERO_CLIPPED
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"action {a} is not finite: NaN/inf actions are not accepted")
            return np.clip(a, -1.0, 1.0)[None], np.array([np.count_nonzero((a < -1.0) | (a > 1.0))])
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
        """A start state for one environment (N = 1): :meth:`initial_batch` of one."""
        if not options and not self.tracking:  # the common case, kept cheap
            return self._initial_plain([rng], True)
        return self.initial_batch([rng], [options], [ref_id], sim_states=True)

    def _initial_plain(self, rngs: Sequence[np.random.Generator], sim_states: bool) -> EnvState:
        """:meth:`initial_batch` of N envs without options or reference: the
        same draws (each generator's uniform draws of the start perturbation
        and the goal in one call: the same stream, bitwise) and arithmetic,
        vectorized over the rows."""
        from ..sim import SimState

        N = len(rngs)
        mode = self.default_mode
        nb, ng = self.body_index.size, self.ng
        noise = self.start_noise
        one = r = None
        if N == 1 and noise > 0:  # one env: the same draws and arithmetic in Python floats
            r = rngs[0].random(2 * nb + ng).tolist()
            q0, v0 = self._default_lists
            x = list(q0) + list(v0)
            n = self.nq
            for k, j in enumerate(self._body_list):
                x[j] = q0[j] + noise * (-1.0 + 2.0 * r[k])
                x[n + j] = v0[j] + noise * (-1.0 + 2.0 * r[nb + k])
            if self._projector is None:
                self._projector = _shared("proj", self.robot, mode)
            one = self._projector.one(x)
            if one is not None:
                Q, V = one
                U = np.array([r[2 * nb :]])
        if one is not None:  # done above
            pass
        elif noise > 0:  # = noise * uniform(-1, 1, 2 nb), then uniform(size=ng), of each generator
            Q = np.repeat(self._default_state[0][None], N, axis=0)
            V = np.repeat(self._default_state[1][None], N, axis=0)
            n = 2 * nb + ng
            if r is not None:  # one env whose one-call projection did not converge: the same draws
                R = np.array([r])
            else:
                R = rngs[0].random(n)[None] if N == 1 else np.array([g.random(n) for g in rngs])
            D = noise * (-1.0 + 2.0 * R[:, : 2 * nb])
            U = R[:, 2 * nb :]
            if self._body_all:
                Q += D[:, :nb]
                V += D[:, nb:]
            else:
                Q[:, self.body_index] += D[:, :nb]
                V[:, self.body_index] += D[:, nb:]
            if self._projector is None:
                self._projector = _shared("proj", self.robot, mode)
            Q, V = self._projector(Q, V)
        else:
            Q = np.repeat(self._default_state[0][None], N, axis=0)
            V = np.repeat(self._default_state[1][None], N, axis=0)
            U = np.array([g.uniform(size=ng) for g in rngs]).reshape(N, ng)
        if self._goal_needs_ach:
            ach = self.current(Q, V).ach
        else:
            ach = self._no_ach if N == 1 else np.zeros((N, ng))
        goal = self.task.sample_goal(self, U, ach)
        zu = np.zeros((N, self.nu))
        modes = [mode] * N
        forces = self.sim.contact_forces_batch(Q, V, zu, mode)
        feat = self.mode_row(mode)[0][None]
        state = EnvState(
            q=Q, v=V, modes=modes, t=np.zeros(N), steps=np.zeros(N, int), goal=goal,
            potential=np.zeros(N), hold=np.zeros(N, int), forces=forces, clipped=np.zeros(N, int),
            ref_ids=np.full(N, -1), feat=feat if N == 1 else np.repeat(feat, N, axis=0),
            sim_states=[SimState(0.0, Q[i].copy(), V[i].copy(), mode) for i in range(N)] if sim_states else None,
        )
        Y = self._eval(state, zu)
        state.potential = Y[:, self._esl["pot"]][:, 0].copy()
        state.evaluated = Y
        return state

    def initial_batch(self, rngs: Sequence[np.random.Generator], options: Sequence, ref_ids: Sequence[int],
                      sim_states: bool = False) -> EnvState:
        """Start states of N environments, env i from its own generator ``rngs[i]``.

        Keys of each ``options[i]``: ``goal`` (absolute goal coordinates),
        ``state`` (start ``(q, v[, mode])``, used as given; it must satisfy the
        mode's constraints), ``noise`` (start perturbation half-width for this
        reset), ``reference`` (tracking only: the reference of this episode).
        Each generator is drawn in the same order as for a single env (start
        perturbation of q, then of v, then the goal), so a batch of resets
        equals the same resets one by one.

        Raises:
            ValueError: bad options or an inconsistent start state.
        """
        from ..sim import SimState

        N = len(rngs)
        if not self.tracking and not any(options):  # the common case (autoresets), vectorized
            return self._initial_plain(rngs, sim_states)
        opts = [self.check_options(o) if o else {} for o in options]
        ref_ids = list(ref_ids)
        tables: list = [None] * N
        if self.tracking:
            for i, o in enumerate(opts):
                if o.get("reference") is not None:
                    ref_ids[i] = self.add_reference(o["reference"])
                if ref_ids[i] < 0:
                    raise ValueError(
                        "this tracking environment has no reference: pass gym.make(id, reference=...) "
                        "or reset(options={'reference': ...})"
                    )
                tables[i] = self.tables[ref_ids[i]]
        Q = np.empty((N, self.nq))
        Q[:] = self._default_state[0]
        V = np.empty((N, self.nq))
        V[:] = self._default_state[1]
        modes: list = [self.default_mode] * N
        project: dict = {}  # mode -> env indices to project
        bi = self.body_index
        nb = bi.size
        DQ, DV = np.zeros((N, nb)), np.zeros((N, nb))
        for i, o in enumerate(opts):
            if o and o.get("state") is not None:
                q, v, mode = o["state"]
                try:
                    s0 = self.sim.initial_state(q, v, mode)
                except ValueError as e:
                    raise ValueError(f"options['state'] rejected by the simulator: {e}") from e
                Q[i], V[i], modes[i] = s0.q, s0.v, s0.mode
                continue
            if tables[i] is not None:
                Q[i], V[i], modes[i] = tables[i].q[0], tables[i].v[0], tables[i].mode
            noise = float(o.get("noise", self.start_noise)) if o else self.start_noise
            if noise > 0:  # drawn in this order for every env: q, then v, then the goal
                # one draw of 2 nb numbers = the draws of q then v (the same stream, bitwise)
                d = noise * rngs[i].uniform(-1.0, 1.0, 2 * nb)
                DQ[i] = d[:nb]
                DV[i] = d[nb:]
            if noise > 0 or tables[i] is not None:
                project.setdefault(modes[i], []).append(i)
        if self._body_all:
            Q += DQ
            V += DV
        else:
            Q[:, bi] += DQ
            V[:, bi] += DV
        for mode, idx in project.items():  # onto the constraints (a test checks the simulator accepts it)
            idx = np.asarray(idx)
            Q[idx], V[idx] = _shared("proj", self.robot, mode)(Q[idx], V[idx])
        ach = self.current(Q, V).ach
        U = np.zeros((N, self.ng))
        for i, o in enumerate(opts):
            if (not o or o.get("goal") is None) and tables[i] is None:
                U[i] = rngs[i].uniform(size=self.ng)
        goal = self.task.sample_goal(self, U, ach)  # rows with a fixed goal are set below
        for i, o in enumerate(opts):
            if o and o.get("goal") is not None:
                goal[i] = o["goal"]
            elif tables[i] is not None:
                goal[i] = tables[i].goal
        # the contact forces at rest input, for the first observation
        forces = self.sim.contact_forces_batch(Q, V, np.zeros((N, self.nu)), modes)
        states = [SimState(0.0, Q[i].copy(), V[i].copy(), modes[i]) for i in range(N)] if sim_states else []
        state = EnvState(
            q=Q, v=V, modes=modes, t=np.zeros(N), steps=np.zeros(N, int), goal=goal,
            potential=np.zeros(N), hold=np.zeros(N, int), forces=forces, clipped=np.zeros(N, int),
            ref_ids=np.array([r if tables[i] is not None else -1 for i, r in enumerate(ref_ids)]),
            feat=self.features(modes), sim_states=states if sim_states else None,
        )
        Y = self._eval(state, np.zeros((N, self.nu)))
        state.potential = Y[:, self._esl["pot"]][:, 0].copy()
        state.evaluated = Y
        return state

    def add_reference(self, reference) -> int:
        """Register a reference trajectory; returns its table index."""
        if self.extension is None:
            raise ValueError("a reference needs the tracking extension: "
                             "Core(..., extension=trackleg_gym.envs.tracking.TRACKING)")
        table = self.extension.table(self, reference)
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
    # ------------------------------------------------------------------ transition
    def _scaled(self, a: np.ndarray) -> np.ndarray:
        return a * self.limits  # actions in [-1, 1] -> N or N m

    def transition_batch(self, state: EnvState, a: np.ndarray):
        """One control period of N envs in one batched simulator call.

        Returns (q2, v2, modes2, forces, failures, events, None)."""
        N = state.q.shape[0]
        Q2, V2, modes2, infos = self.sim.step_batch(state.q, state.v, self._scaled(a), list(state.modes))
        Q2, V2 = np.array(Q2, float), np.array(V2, float)
        modes2 = list(modes2)
        forces = np.array(infos.contact_forces, float).reshape(N, len(self.contacts), 2)
        failures: list = list(infos.failure)
        # the simulator's per-row event lists are fresh lists: kept, except where events happened
        events: list = list(infos.events)
        finite = np.isfinite(Q2).all(axis=1) & np.isfinite(V2).all(axis=1)
        if not finite.all():
            for i in np.flatnonzero(~finite):
                if failures[i] is None:
                    failures[i] = "non-finite state"
        if events.count([]) != N:
            for i in [i for i, ev in enumerate(events) if ev]:
                # the batch's event times start at 0: put them on the env's clock
                t0 = float(state.t[i])
                events[i] = [_at_time(e, t0 + e.time) for e in events[i]]
        if failures.count(None) != N:
            for i in [i for i, f in enumerate(failures) if f is not None]:
                failures[i] = _numerical(failures[i])
                Q2[i], V2[i], modes2[i] = state.q[i], state.v[i], state.modes[i]
                forces[i] = state.forces[i]
        return Q2, V2, modes2, forces, failures, events, None

    # ------------------------------------------------------------------ evaluation
    def _eval(self, state: EnvState, a: np.ndarray, prev: np.ndarray | None = None) -> np.ndarray:
        return self.evaluator(state.q, state.v, state.goal, state.feat, state.forces[:, :, 1], a, prev)

    def failure_text(self, kind: int, below) -> str | None:
        """The message of the evaluator's failure ``kind`` (2-4; ``below``: its
        forbidden-contact flags); None for 0 and 1 (a numerical failure keeps
        the simulator's message)."""
        if kind == 2:
            rod = self._rod_links[int(np.argmax(np.asarray(below) > 0.5))]
            return f"forbidden contact: the {rod} rod touches the terrain"
        if kind == 3:
            return f"fall: {self.task.fall_reason}"
        if kind == 4:
            return f"left the terrain: |x| > {X_LIMIT:g} m"
        return None

    def observe(self, state: EnvState, Y: np.ndarray | None = None) -> np.ndarray:
        """Observations (N, n_obs) float32, clipped to the space's bounds."""
        if Y is None:
            Y = state.evaluated if state.evaluated is not None else \
                self._eval(state, np.zeros((state.q.shape[0], self.nu)))
        s = self._esl
        if not self.tracking:
            return Y[:, s["obs"]].astype(np.float32)
        cur = Current(Y[:, s["ach"]], Y[:, s["base"]], Y[:, s["ang"]])
        extra = self.extension.obs(self, state, cur)
        np.minimum(np.maximum(extra, self._lo64[self.n_base_obs:], out=extra),
                   self._hi64[self.n_base_obs:], out=extra)
        return np.concatenate([Y[:, s["obs"]], extra], axis=1).astype(np.float32)

    def evaluate(self, prev: EnvState, new: EnvState, a: np.ndarray, failures: list,
                 events: list) -> StepResult:
        """Observation, reward, success and failure after a transition
        ``prev -> new`` driven by the clipped actions ``a`` (N, nu): the
        compiled evaluator's verdict (:class:`~trackleg_gym.envs.compiled.Evaluator`,
        the one computation of them; the scalar env's :meth:`step_one` reads
        the same outputs). A tracking task's reward replaces the progress
        term by its tracking term."""
        N = new.q.shape[0]
        if failures.count(None) == N:
            numeric = np.zeros(N, bool)
        else:
            numeric = np.fromiter((f is not None for f in failures), bool, N)
        J = np.empty((N, 3))
        J[:, 0], J[:, 1], J[:, 2] = prev.potential, prev.hold, numeric
        Y = self._eval(new, a, J)
        s = self._esl
        V = Y[:, self._i_kind : self._i_kind + len(VERDICT)]
        kind, hold, success, r_prog, r_eff, r_succ, r_fail, reward, pot = V.T
        failure = list(failures)
        for i in np.flatnonzero(kind > 1.5).tolist():
            failure[i] = self.failure_text(int(kind[i]), Y[i, s["below"]])
        failed = kind > 0.5
        success = success > 0.5
        new.hold = hold.astype(int)
        new.potential = pot.copy()
        terms: dict[str, np.ndarray] = {}
        if self.tracking:
            cur = Current(Y[:, s["ach"]], Y[:, s["base"]], Y[:, s["ang"]])
            terms["tracking"] = np.where(numeric, 0.0, self.extension.reward(self, new, cur))
        else:
            terms["progress"] = r_prog.copy()
        terms["effort"], terms["success"], terms["failure"] = r_eff.copy(), r_succ.copy(), r_fail.copy()
        if self.tracking:
            reward = terms["tracking"] + terms["effort"] + terms["success"] + terms["failure"]
        else:
            reward = reward.copy()
        terminated = success | failed
        if self.tracking:
            ends = np.array([self.tables[i].n_steps if i >= 0 else 0 for i in new.ref_ids])
            truncated = (new.steps >= ends + self.reference_hold_steps) & ~terminated
        else:
            truncated = np.zeros(N, bool)
        return StepResult(obs=self.observe(new, Y), reward=reward, terms=terms, terminated=terminated,
                          truncated=truncated, success=success, failure=failure, events=events)

    def advance(self, prev: EnvState, a: np.ndarray, clipped: np.ndarray):
        """:meth:`transition_batch` + :meth:`evaluate` of N envs. Returns (new state, StepResult)."""
        q2, v2, modes2, forces, failures, events, sim_states = self.transition_batch(prev, a)
        feat = self.features(modes2)
        new = EnvState(q=q2, v=v2, modes=modes2, t=prev.t + self.dt, steps=prev.steps + 1,
                       goal=prev.goal, potential=prev.potential, hold=prev.hold, forces=forces,
                       clipped=prev.clipped + clipped, ref_ids=prev.ref_ids, feat=feat,
                       sim_states=sim_states)
        return new, self.evaluate(prev, new, a, failures, events)

    # ------------------------------------------------------------------ one env, fast
    def _mode_one(self, mode) -> tuple:
        """(feature row (n_contacts,), mode text, contacts in touch, feature row as a list) of a mode,
        cached by identity (as :meth:`mode_row`)."""
        hit = self._mode_one_ids.get(id(mode))
        if hit is not None and hit[0] is mode:
            return hit[1]
        feat, text = self.mode_row(mode)
        out = (feat, text, tuple(c for k, c in enumerate(self.contacts) if feat[k] >= 0), feat.tolist())
        if len(self._mode_one_ids) < 4096:
            self._mode_one_ids[id(mode)] = (mode, out)  # keeps the mode alive: its id stays unique
        return out

    def _action_list(self, action) -> tuple[list, int]:
        """One env's action as Python floats, clipped to [-1, 1], and the
        number of components clipped (:meth:`check_actions` where the input
        is not already an in-range float vector of the right shape)."""
        nu = self.nu
        if type(action) is np.ndarray and action.shape == (nu,) and action.dtype.kind == "f":
            al = action.tolist()  # Python floats (float32 -> float64 is exact)
        else:
            try:
                a = np.asarray(action)
                al = a.astype(float).tolist() if a.shape == (nu,) and a.dtype.kind in "fiub" else None
            except (TypeError, ValueError):
                al = None
        if al is None or not all(-1.0 <= x <= 1.0 for x in al):  # NaN fails the test too
            A, cl = self.check_actions(action, None)  # raises on bad input; clips
            return A[0].tolist(), int(cl[0])
        return al, 0

    def step_one(self, state: EnvState, action) -> tuple:
        """One step of one env (row 0 of ``state``, updated in place): the
        scalar env's step, tracking or not, and the vector env's with one
        env. The action check, the simulator's single-state step, the
        compiled evaluator's verdict (reward terms, success, failure: the
        outputs :meth:`evaluate` reads for a batch, not a second
        computation) and the info dict, in one pass.

        A simulator failure (its failure message, a singular system it
        raises, a non-finite state) keeps the state, as
        :meth:`transition_batch` does for a row, and sets the evaluator's
        numerical-failure input: the episode ends with that message.

        Returns:
            (observation (n_obs,) float32, reward, terminated, truncated, info).

        Raises:
            ValueError: a wrong-shaped or non-finite action.
        """
        al, nclip = self._action_list(action)
        s = state.sim_states[0]
        events: list = []
        try:
            s2, info = self.sim.step(s, np.array([x * lim for x, lim in zip(al, self._limits_list)]))
        except (np.linalg.LinAlgError, FloatingPointError) as e:  # reported, not swallowed
            fail = f"numerical failure: {type(e).__name__}: {e}"
        else:
            fail = info.failure
            if info.events:
                events = list(info.events)
        if fail is None:
            ql, vl = s2.q.tolist(), s2.v.tolist()
            if not math.isfinite(sum(ql) + sum(vl)):
                fail = "numerical failure: non-finite state"
        if fail is None:
            mode = s2.mode
            cf = info.contact_forces
            fl = [cf.get(c, _NO_FORCE) for c in self.contacts]
        else:  # the state before the step, kept
            fail = _numerical(fail)
            mode = state.modes[0]
            ql, vl = state.q[0].tolist(), state.v[0].tolist()
            fl = state.forces[0].tolist()
        feat, mode_text, touching, feat_list = self._mode_one(mode)
        fn = self.evaluator.fn  # its input buffer written in place, one call, its output copied once
        fn.x_buffer[:] = (ql + vl + state.goal[0].tolist() + feat_list + [f[1] for f in fl] + al
                          + [float(state.potential[0]), float(state.hold[0]), 0.0 if fail is None else 1.0])
        fn.fast_eval()
        y = fn.y_buffer.copy()
        i = self._i_kind  # the verdict (Evaluator), consecutive outputs
        kind, hold, success, progress, effort, r_success, r_failure, reward, pot = y[i : i + len(VERDICT)].tolist()
        failure = self.failure_text(int(kind), y[self._sl_below].tolist()) if kind > 1.5 else fail
        terminated = failure is not None or success > 0.5
        success = success > 0.5
        # --- the new state (in place: the env holds the only reference)
        if fail is None:
            state.q, state.v = s2.q[None], s2.v[None]
            state.modes = [mode]
            state.sim_states = [s2]
            state.forces[0] = fl  # (n_contacts, 2); the array is this state's own
            state.feat = feat[None]
        state.t[0] += self.dt
        state.steps[0] += 1
        state.clipped[0] += nclip
        state.hold[0] = int(hold)
        state.potential[0] = pot
        Y = y[None]
        state.evaluated = Y
        truncated = False
        if self.tracking:
            sl = self._esl
            cur = Current(Y[:, sl["ach"]], Y[:, sl["base"]], Y[:, sl["ang"]])
            first = 0.0 if fail is not None else float(self.extension.reward(self, state, cur)[0])
            reward = first + effort + r_success + r_failure
            obs = self.observe(state, Y)[0]
            ref = int(state.ref_ids[0])
            end = self.tables[ref].n_steps if ref >= 0 else 0
            truncated = bool(state.steps[0] >= end + self.reference_hold_steps) and not terminated
        else:
            first = progress
            obs = y[self._sl_obs].astype(np.float32)
        info_out = self._info(state, mode_text, touching, fl, events, success, failure, nclip,
                              (first, effort, r_success, r_failure))
        return obs, reward, terminated, truncated, info_out

    def _info(self, state: EnvState, mode_text: str, touching, forces, events: list, success: bool, failure,
              clipped: int, terms: tuple) -> dict:
        """The info dict of one env (row 0) after a reset or a step; ``terms``:
        (progress or tracking, effort, success, failure) rewards."""
        k = self._contact_index
        return {
            "t": float(state.t[0]),
            "mode": mode_text,
            "contact_forces": {c: tuple(forces[k[c]]) for c in touching},
            "events": events,
            "is_success": bool(success),
            "failure": failure,
            "goal": state.goal[0].copy(),
            "action_clipped": int(clipped),
            "action_clipped_total": int(state.clipped[0]),
            self._first_term: float(terms[0]), "reward_effort": float(terms[1]),
            "reward_success": float(terms[2]), "reward_failure": float(terms[3]),
        }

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
        err = state.goal[i] - self.current(state.q[i], state.v[i]).ach[0]
        text = (f"{self.task.name}  t = {state.t[i]:.2f} s\nmode {self.mode_row(state.modes[i])[1]}\n"
                f"goal error {np.abs(err).max():.2f} m")
        return renderer.frame(q, ghost_q=ghost, goal=self.task.goal_marker(self, state.goal[i]), text=text)

    # ------------------------------------------------------------------ info
    def info_one(self, state: EnvState) -> dict:
        """The info dict of one env (row 0) at its reset: no events, no reward."""
        _, mode_text, touching, _ = self._mode_one(state.modes[0])
        return self._info(state, mode_text, touching, state.forces[0].tolist(), [], False, None, 0,
                          (0.0, 0.0, 0.0, 0.0))


_EVALUATORS: dict = {}


def _evaluator(core: Core, lo: np.ndarray, hi: np.ndarray) -> Evaluator:
    key = (id(core.robot), core.task, tuple(core.rod_points), core.layout_key, core.dt, core.hold_steps)
    hit = _EVALUATORS.get(key)
    if hit is None or hit[0] is not core.robot:
        hit = _EVALUATORS[key] = (core.robot, Evaluator(core, Core._sym_obs, lo, hi))
    return hit[1]


def _at_time(e, t: float):
    """A copy of the (frozen dataclass) event ``e`` at time ``t``
    (``dataclasses.replace`` without its per-call field introspection)."""
    d = getattr(e, "__dict__", None)
    if d is None:
        return dataclasses.replace(e, time=t)
    c = object.__new__(type(e))
    c.__dict__.update(d)
    c.__dict__["time"] = t
    return c


def _numerical(msg) -> str:
    msg = str(msg)
    return msg if msg.startswith("numerical failure") else f"numerical failure: {msg}"
