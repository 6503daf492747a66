"""The planner as a receding-horizon controller (model-predictive control).

:class:`ExpertController` turns an :class:`~training.experts.Expert` into a
controller: at the start of an episode the expert plans from the start to
the goal (the *reference*, a cold plan); at every control step it re-plans
from the state the env is in and acts on the re-plan's first control (its
mean over the control period). What it re-plans (``MPCSettings.kind``):

* ``"goal"`` (default): the goal task over the rest of the reference's
  horizon (at least ``MPCSettings.min_horizon``), from the
  env's mode through the rest of the schedule, with a fixed node count: a
  shrinking-horizon plan. From a state on the reference it is the
  reference's own remainder (up to the coarser mesh), so it neither lags
  nor puts the stop off.
  From ``min_horizon`` before the arrival (``MPCSettings.hold``), in the
  reference's last mode, it re-plans a *hold* instead: a window of the
  reference (:meth:`~training.experts.Expert.window`) that ends on the
  reference's final state at rest. The goal task's end (the goal, at rest,
  in equilibrium) leaves the posture free, and a receding end at rest let
  the posture drift along the robot's equilibria towards less holding
  effort, never at rest (the wheeled bicycle's hips turned at 0.8 rad/s
  for the last second of its episodes, at the goal x).
* ``"track"``: a short window of the reference
  (:meth:`~training.experts.Expert.window`: minimum effort, ending on the
  reference; a window over a mode switch has one phase per mode), shrinking
  to end at the reference's end. A minimum-effort window that only pins its
  end lags the reference (it defers effort), so it is not the default.

Warm start of a re-plan: the previous re-plan's solution shifted by one
control period, primal and multipliers (:func:`planners.warmstart.shifted`,
IPOPT's warm-start point), where the two NLPs have one structure; else the
reference on the window (primal). A re-plan that fails (or lands in an
implausible posture, :mod:`training.posture`) is tried once more from the
reference window; if that fails too, the controller falls back to the last
good re-plan's control at this time, counts the fallback, and records the
failure's status and its most violated constraint (phase, node). A failed
re-plan is never used as a solution nor as the next warm start.

The reference clock: the window starts at ``t`` clamped into the
reference's phase of the env's mode (a robot that reaches a mode switch
late follows the reference from the switch; one in a mode the reference
does not have falls back).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from trackleg_gym.sim.wedge import concave_neighbours

from .experts import Expert, mean_controls
from .experts import result_tail as _result_tail

__all__ = ["MPCSettings", "ReplanRecord", "ExpertController"]


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the receding-horizon expert.

    Attributes:
        kind: ``"goal"`` or ``"track"`` (see the module doc).
        min_horizon: ``"goal"``: the shortest re-plan horizon (s); the
            horizon shrinks to it at the reference's end and stays there (a
            receding end at rest; with ``hold``, on the reference's final
            state). None = the goal task's ``mpc_min_horizon`` (the robot's
            ``ExpertEntry``; 0.3 s unless it says otherwise). A long one
            costs arrival: a minimum-effort window whose end recedes defers
            the last approach (the rolling ellipse at 1 s: 0 of 3 tuning
            seeds 90000-90002, 8 cm short; at 0.3 s 3 of 3). The double
            pendulum comes to rest with its rods balanced only on a long,
            fine one (tuning seeds 90000-90005: 3/6 at 0.3 s and 16 nodes,
            0/6 at 1 s and 16, 6/6 at 1 s and 31): its entry says 1 s.
        extend: ``"goal"``: a failed re-plan is tried again with the arrival
            postponed by this much (s); later re-plans keep the new arrival.
            0 = never.
        max_extension: ``"goal"``: the arrival is postponed at most this
            long past the reference's end (s), all extensions together. The
            evaluation's episode ends ``reference_hold`` (1 s) after the
            reference and success must hold 0.2 s at rest; unbounded, the
            wheeled bicycle's failures at its first switch postponed it by
            1-3 s (tuning seeds 90001, 90007), past the episode's end.
        horizon: ``"track"``: window length (s); None = the goal task's
            ``track_horizon`` (shrinking to end at the reference's end, at
            least ``track_min_horizon``). Not used by ``"goal"``.
        nodes: nodes of a re-plan (``"goal"``: the whole re-plan, split over
            its phases; ``"track"``: a one-phase window); None = the goal
            task's ``mpc_nodes`` or 31 (``"goal"``), the goal task's
            ``track_nodes`` (``"track"``).
        max_iter: IPOPT iteration limit of a re-plan warm-started from the
            previous solution and its multipliers.
        primal_max_iter: IPOPT iteration limit of a re-plan from a primal
            guess only (a new NLP structure: the first re-plan after a mode
            switch or of a hold, a retry from the reference). IPOPT starts
            such a re-plan from its default barrier parameter and needs more
            iterations; at 30 the wheeled bicycle's first re-plan after its
            first switch failed, and the retry's postponed arrival left the
            robot 0.65 s behind its reference to the end.
        warm: ``"shift"`` (the previous solution shifted by one period, primal
            and multipliers; the default), ``"previous"`` (the previous
            solution and multipliers unshifted, the present DAgger labels'
            warm start) or ``"reference"`` (the reference window, primal only).
        retry: re-plan a failed warm-started window once from the reference window.
        hold: ``"goal"``: from ``min_horizon`` before the arrival, in the
            reference's last mode, hold the reference's final state (see
            the module doc) instead of re-planning to the goal.
        hold_nodes: nodes of a hold window (over at least ``min_horizon``).
        hold_speed_weight: the hold window's objective is the effort plus
            this weight times the squared rates of every coordinate
            (``Expert.window``'s ``speed_weight``); 0 (default): the effort
            alone. A minimum-effort hold whose pinned end recedes with the
            window lets a disturbed robot swing on towards an end it never
            reaches: the
            double pendulum, noise during its motion only, rocked at
            ±1 rad/s through the whole noise-free hold (10 % of tuning seeds
            90000-90019 came to rest). Measured there at 3.0: 25 % under that
            noise, but 50 % noise-free (100 % at 0), so no robot uses it; an
            experiment's knob, not a fix.
        hold_controller: what acts in the hold (from ``min_horizon`` before
            the arrival, in the reference's last mode, with ``hold``):
            ``"replan"`` (the hold window above) or ``"lqr"``: the
            time-varying LQR of the reference (:class:`training.baselines.TVLQR`,
            the discrete linearization of the simulator's step; past the
            reference's end its final state's DARE gain), a dual-mode
            controller: re-plans through the motion, a linear feedback near
            the end. Needs :meth:`ExpertController.bind` (the evaluation
            binds it; without, the hold re-plans). None: the robot's
            (``ExpertEntry.mpc_hold_controller``: the double pendulum's
            ``"lqr"``, the others' ``"replan"``).
        warm_mu_strategy: IPOPT's barrier strategy of a re-plan warm-started
            from a solution and its multipliers (IPOPT's warm-start point and
            mu = 1e-6): ``"monotone"`` (one factorization per iteration) or
            ``"adaptive"`` (the planner's default: a probing step per
            iteration costs extra solves; the same iterations, ~2x the time
            on the wheeled bicycle's windows, ``benchmarks/bench_expert.py``).
            None = the robot's (``ExpertEntry.mpc_warm_mu_strategy``:
            monotone; the UGV's adaptive: 2.6x faster on its windows, 60.6
            against 160.2 ms median, the same objectives within 4e-9).
        warm_mumps_scaling: whether MUMPS scales (and permutes for scaling)
            the KKT matrix of a primal-dual warm re-plan; None = the robot's
            (``ExpertEntry.mpc_mumps_scaling``: off, the UGV's on). On the
            two-to-four-iteration warm re-plans the scaling is 10-25 % of the
            solve; without it the recorded windows give the same solutions
            (objectives within 3e-9) 1.14-1.35x faster on five of six robots
            (WheelRamp 0.87x; ``bench_expert.py --solvers
            ipopt-monotone,ipopt-noscale``), but the UGV's re-plans failed
            44 of 355 times and 1 of 3 held-out episodes fell. Cold and
            primal-only re-plans keep IPOPT's defaults.
        warm_tol: IPOPT's ``tol`` and ``constr_viol_tol`` of a re-plan
            warm-started from a solution and its multipliers; None = the
            robot's (``ExpertEntry.mpc_warm_tol``: the double pendulum's
            1e-6, the others' None, i.e. the expert's ``tol``, 1e-8). At
            1e-6 the double pendulum's warm re-plans stop after 2 IPOPT
            iterations instead of 3 on about half of its windows, 1.2x
            faster on the same 40 recorded windows (16.8 against 20.6 ms
            median), first controls within 7e-8 of the 1e-8 solutions; the
            bicycles' windows gain nothing (1.01x and 0.99x). The result
            must still meet ``planners.nlp.SUCCESS_TOL`` (1e-6) on every
            constraint to count as solved.
        ipopt_options: extra IPOPT options of the re-plans, ``((name, value), ...)``.
        wedge_gap: a wheel wedged in a concave corner (touching the feature
            its next reference phase rolls on within this distance, m) is
            re-planned in that next mode (see ``ExpertController._past_wedge``).
    """

    kind: str = "goal"
    min_horizon: float | None = None
    extend: float = 0.5
    horizon: float | None = None
    nodes: int | None = None
    max_iter: int = 30
    primal_max_iter: int = 100
    warm: str = "shift"
    retry: bool = True
    hold: bool = True
    hold_nodes: int = 31
    hold_speed_weight: float = 0.0
    hold_controller: str | None = None
    warm_mu_strategy: str | None = None
    warm_mumps_scaling: bool | None = None
    warm_tol: float | None = None
    ipopt_options: tuple = ()
    max_extension: float = 0.5
    wedge_gap: float = 1e-5

    def __post_init__(self):
        if self.kind not in ("goal", "track"):
            raise ValueError(f"kind={self.kind!r}: one of 'goal', 'track'")
        if self.nodes is not None and self.nodes < 5:
            raise ValueError(f"nodes={self.nodes} must be >= 5 or None")
        if self.warm not in ("shift", "previous", "reference"):
            raise ValueError(f"warm={self.warm!r}: one of 'shift', 'previous', 'reference'")
        if self.max_iter < 1 or self.primal_max_iter < 1:
            raise ValueError(f"max_iter={self.max_iter}, primal_max_iter={self.primal_max_iter} must be >= 1")
        if self.horizon is not None and not self.horizon > 0:
            raise ValueError(f"horizon={self.horizon} must be > 0 (s) or None")
        if self.warm_mu_strategy not in (None, "monotone", "adaptive"):
            raise ValueError(f"warm_mu_strategy={self.warm_mu_strategy!r}: one of 'monotone', 'adaptive'")
        if self.warm_tol is not None and not (np.isfinite(self.warm_tol) and 0 < self.warm_tol <= 1e-3):
            raise ValueError(f"warm_tol={self.warm_tol!r} must be in (0, 1e-3] or None (the robot's)")
        if self.hold_nodes < 5:
            raise ValueError(f"hold_nodes={self.hold_nodes} must be >= 5")
        if self.hold_controller not in (None, "replan", "lqr"):
            raise ValueError(f"hold_controller={self.hold_controller!r} is not accepted: one of 'replan', 'lqr'")
        if not (np.isfinite(self.hold_speed_weight) and self.hold_speed_weight >= 0):
            raise ValueError(f"hold_speed_weight={self.hold_speed_weight} must be finite and >= 0")
        if not (np.isfinite(self.wedge_gap) and self.wedge_gap >= 0):
            raise ValueError(f"wedge_gap={self.wedge_gap} must be finite and >= 0 (m)")
        if not (np.isfinite(self.max_extension) and self.max_extension >= 0):
            raise ValueError(f"max_extension={self.max_extension} must be finite and >= 0 (s)")
        if self.min_horizon is not None and not self.min_horizon > 0:
            raise ValueError(f"min_horizon={self.min_horizon} must be > 0 (s) or None")


@dataclass(frozen=True)
class ReplanRecord:
    """One control step of the expert.

    Attributes:
        t: episode time (s); t_ref: the reference time tracked (s).
        success: the re-plan gave the control (False: a fallback).
        status: solver status of the last attempt.
        iterations: IPOPT iterations (all attempts).
        seconds: wall time of the step (task, solve(s), control).
        warm: the warm start of the first attempt ("shift", "previous", "reference").
        attempts: solves made (1 or 2).
        worst: the failure's most violated constraint ("" on success).
    """

    t: float
    t_ref: float
    success: bool
    status: str
    iterations: int
    seconds: float
    warm: str
    attempts: int
    worst: str = ""


@dataclass
class ExpertController:
    """The expert as a receding-horizon controller (see the module doc).

    Args:
        expert: the :class:`~training.experts.Expert` of the env.
        settings: :class:`MPCSettings`.

    Use: :meth:`start` with the episode's reference plan, then :meth:`act`
    on each state; :attr:`records` holds one :class:`ReplanRecord` per step.
    """

    expert: Expert
    settings: MPCSettings = MPCSettings()
    records: list = field(default_factory=list)

    def __post_init__(self):
        self.reference = None
        self._last = None      # last good re-plan
        self._last_tref = 0.0
        self._tref = None
        self._mode, self._mode_since = None, 0.0
        self._hold_sets = {}
        self._lqr = None          # the hold's LQR of this episode (hold_controller "lqr")
        self._lqr_bound = None    # bound for the next start()

    def bind(self, env, plan) -> ExpertController:
        """Before :meth:`start`: the tracking env and the reference's plan
        samples (:class:`training.baselines.PlanSamples`), for the LQR of
        ``hold_controller="lqr"`` (its gains are computed here; nothing is
        done for ``"replan"``). An episode started without a bind before it
        holds by re-planning."""
        if self.hold_controller() == "lqr":
            from .baselines import TVLQR

            self._lqr_bound = TVLQR().bind(env, plan)
        return self

    def hold_controller(self) -> str:
        """``settings.hold_controller``, else the robot's."""
        s = self.settings
        return s.hold_controller if s.hold_controller is not None else self.expert.spec.mpc_hold_controller

    def _in_hold(self, mode, t: float) -> bool:
        """Whether (mode, t) is in the hold: from ``min_horizon`` before the
        arrival on, in the reference's last mode."""
        s, ex = self.settings, self.expert
        lo = s.min_horizon if s.min_horizon is not None else ex.spec.mpc_min_horizon
        return float(t) >= self._t_end - lo - 1e-9 and self._in_last_phase(mode)

    def start(self, reference, goal) -> None:
        """Begin an episode on ``reference`` (a successful planner Result from
        t = 0) to ``goal`` (the env's goal vector)."""
        if reference is None or not getattr(reference, "success", False):
            raise ValueError("ExpertController.start: need a successful reference plan")
        self.reference = reference
        self.goal = np.asarray(goal, float)
        self._hold_sets = {}  # pinned index sets of the hold windows (per episode: its final pose)
        # the reference is the first "last good plan": the first re-plan starts
        # from its solution and multipliers where the structures agree, and a
        # failure before any good re-plan falls back to it
        self._last, self._last_tref, self._last_t = reference, 0.0, 0.0
        self._tref = None
        self._t_end = float(reference.t[-1])
        self.records = []
        self._mode, self._mode_since = None, 0.0  # the env's mode, and since when (episode time)
        self._lqr, self._lqr_bound = self._lqr_bound, None

    def act(self, q, v, mode, t: float, dt: float) -> np.ndarray:
        """The control (physical units, N or N m) at state (q, v) in ``mode``
        at episode time ``t`` for a control period ``dt`` (s)."""
        if self.reference is None:
            raise RuntimeError("ExpertController.act before start()")
        t0 = time.perf_counter()
        ex, s, ref = self.expert, self.settings, self.reference
        mode, q = self._past_wedge(q, mode)
        self._note_mode(mode, t)
        if self._lqr is not None and s.kind == "goal" and s.hold and self._in_hold(mode, t):
            # dual mode: near the end the reference's LQR acts, no re-plan
            a = self._lqr.act_state(q, v, mode, int(round(float(t) / float(dt))))
            return np.asarray(a, float) * np.asarray(ex.robot.effort_limits, float)
        tau = float(t) if self._tref is None else self._tref + float(dt)
        clock = ex.reference_clock(ref, mode, tau)
        iters, attempts, status, worst, warm_kind = 0, 0, "mode not in the reference", "", "none"
        res = None
        if clock is not None:
            tau = clock
            # attempts: (horizon extension, warm start); a goal re-plan that
            # fails is tried with its end postponed by `extend` (a short
            # horizon from a perturbed state can be infeasible within the
            # effort limits), a window from the reference as the last resort
            plan = [(False, "warm"), (False, "reference")] if s.kind == "track" or s.extend <= 0 else \
                [(False, "warm"), (True, "warm"), (True, "reference")]
            if not s.retry:
                plan = plan[:1]
            task = None
            tried = set()  # (arrival, warm start kind) of this step's attempts
            for extend, how in plan:
                if extend and task is not None:
                    # postponed at most max_extension past the reference's
                    # end (the episode ends reference_hold after it)
                    end = min(max(self._t_end, float(t) + float(task.horizon) + s.extend),
                              float(ref.t[-1]) + s.max_extension)
                    if end > self._t_end + 1e-9:
                        self._t_end = end
                        task = None
                if task is None:
                    try:
                        task, window = self._task(q, v, mode, tau, float(t))
                    except ValueError as err:
                        status = f"no re-plan task: {err}"
                        break
                w, kind = self._warm(task, tau, float(t)) if how == "warm" else (None, "reference")
                if w is None:
                    if how == "warm" and attempts and s.retry:
                        continue  # the reference window comes next anyway
                    w, kind = window(), "reference"
                    if w is None:
                        kind = "default guess"
                if (self._t_end, kind) in tried:
                    continue  # the same NLP from the same start: it would fail again
                tried.add((self._t_end, kind))
                if not attempts:
                    warm_kind = kind
                dual = kind in ("shift", "previous")
                mu = s.warm_mu_strategy if s.warm_mu_strategy is not None else ex.spec.mpc_warm_mu_strategy
                opts = {"mu_strategy": mu} if dual else {}
                scaling = s.warm_mumps_scaling if s.warm_mumps_scaling is not None else ex.spec.mpc_mumps_scaling
                if dual and not scaling:
                    opts.update(mumps_scaling=0, mumps_permuting_scaling=0)
                wtol = s.warm_tol if s.warm_tol is not None else ex.spec.mpc_warm_tol
                opts.update(dict(s.ipopt_options))
                r = ex._guarded(task, ex._solve(task, w, max_iter=s.max_iter if dual else s.primal_max_iter,
                                                tol=wtol if dual else None, ipopt_options=opts or None))
                attempts += 1
                iters += max(int(r.iterations), 0)
                status = r.status
                if r.success:
                    res = r
                    break
                worst = str(r.violations[0]) if r.violations else ""
        self._tref = tau
        if res is not None:
            self._last, self._last_tref, self._last_t = res, tau, float(t)
            u = mean_controls(res, np.array([0.0]), float(dt))[0]
            worst = ""
        else:
            u = mean_controls(self._last, np.array([float(t) - self._last_t]), float(dt))[0]
        self.records.append(ReplanRecord(float(t), float(tau), res is not None, status, iters,
                                         time.perf_counter() - t0, warm_kind, attempts, worst))
        return np.asarray(u, float)

    def _past_wedge(self, q, mode):
        """(mode, q) to re-plan from: the reference's next mode (q with its
        contact coordinates) where the state is in a mode of the reference
        whose next phase moves a wheel onto the concave neighbour of its
        feature and the wheel touches that feature already (within
        ``MPCSettings.wedge_gap``): the simulator's wedge
        (:mod:`trackleg_gym.sim.wedge`), the wheel held in the corner by its
        no-slip contact on the first feature until that one's normal force
        turns tensile. A re-plan in the wedge's mode plans the switch "now",
        at rest, and a gentle start on the next feature, whose first control
        did not unload the first one: the wheeled bicycle's front wheel sat
        in the ramp's corner 0.5-1.8 s (tuning seeds 90001, 90007). Planned
        in the next mode, the control pushes the wheel up the ramp.
        Otherwise (mode, q) unchanged."""
        r = self.expert.robot
        m = r.mode(mode)
        modes = [r.mode(md) for md in self.reference.modes]
        for k in range(len(modes) - 1):
            if str(modes[k]) != str(m):
                continue
            a, b = m.as_dict(), modes[k + 1].as_dict()
            if set(a) != set(b):
                continue
            moved = [c for c in a if a[c] != b[c]]
            wheels = {w.name: w for w in r.wheels}
            if not moved or any(c not in wheels or not concave_neighbours(r.terrain, a[c], b[c]) for c in moved):
                continue
            poses = r.link_poses(np.asarray(q, float))
            for c in moved:
                seg = r.terrain.features[b[c]].segment
                centre = np.asarray(poses[wheels[c].link][0], float)
                gap = float(np.dot(seg.normal_vec, centre - np.asarray(seg.start, float))) - wheels[c].radius
                if abs(gap) > self.settings.wedge_gap:
                    break
            else:
                nxt = modes[k + 1]
                return nxt, r.dynamics(nxt).init_contact_coordinates(q)
        return mode, q

    def _note_mode(self, mode, t: float) -> None:
        """Keep the env's mode and the episode time it was entered (a goal
        re-plan's first phase keeps what is left of its minimum duration,
        :meth:`~training.experts.Expert.task`)."""
        if str(mode) != self._mode:
            self._mode, self._mode_since = str(mode), float(t)

    def _task(self, q, v, mode, tau: float, t: float | None = None):
        """(re-plan task, a function giving its primal warm start from the
        reference, or None). ``tau``: the reference clock; ``t``: the episode
        time (default tau), which sets a goal re-plan's horizon: the arrival
        stays put in episode time when the robot reaches a switch late (a
        clamped clock would let it recede and the plan put the climb off)."""
        t = tau if t is None else t
        ex, s, ref = self.expert, self.settings, self.reference
        t_end = float(ref.t[-1])
        if s.kind == "track":
            H = s.horizon if s.horizon is not None else min(ex.spec.track_horizon,
                                                            max(t_end - tau, ex.spec.track_min_horizon))
            task, window = ex.window(q, v, mode, tau, ref, H, s.nodes, multiphase=True, keep=ex._keep)
            return task, lambda: window
        lo = s.min_horizon if s.min_horizon is not None else ex.spec.mpc_min_horizon
        H = max(self._t_end - t, lo)
        if s.hold and t >= self._t_end - lo - 1e-9 and self._in_last_phase(mode):
            # the window ends on the reference's final state even where the
            # reference clock lags the episode (a robot that reached a switch
            # late: a window from tau would end on the reference's state
            # tau + H, before its end, and pull the arrived robot back to it)
            a = float(ref.phase_times[-1][0])
            task, window = ex.window(q, v, mode, max(tau, t_end - H, a), ref, H, s.hold_nodes,
                                     multiphase=False, keep=self._hold_keep(mode),
                                     speed_weight=s.hold_speed_weight)
            return task, lambda: window
        task = ex.task(self.goal, q, v, mode, horizon=H, nodes=self._nodes(H), in_mode=t - self._mode_since)

        def window():
            if tau >= t_end - 1e-6:
                return None
            try:
                tail = _result_tail(ref, tau)
            except ValueError:
                return None
            return tail if tuple(tail.modes) == tuple(task.modes()) else None
        return task, window

    def _hold_keep(self, mode) -> dict:
        """The pinned index sets of a hold window (``Expert.window``'s
        ``keep``): the start's as the goal re-plans', the end's with the
        wheel axles among the dependent coordinates, so that the end pins
        the body's pose (a pinned axle angle puts the base wherever the
        wheel's rolling takes it: 5 cm off the reference's final x on the
        wheeled bicycle)."""
        from .experts import _contact_columns, _dependent

        ex, m = self.expert, str(self.expert.robot.mode(mode))
        keep = self._hold_sets
        if ("end", m) not in keep:
            r = ex.robot
            wheel_links = {w.link for w in r.wheels}
            axles = [r.index(j.name) for j in r.spec.joints if j.child in wheel_links and j.name in r.coordinates]
            prefer = _contact_columns(r) + axles
            dyn = r.dynamics(mode)
            qf = np.asarray(self.reference.q[-1], float)
            _, Jphi = dyn.functions["phi"](qf)
            Jphi = np.asarray(Jphi).reshape(-1, r.nq)
            keep[("end", m)] = (frozenset(_dependent(Jphi, prefer)), frozenset(_dependent(dyn.A(qf), prefer)))
        if m in ex._keep:
            keep[m] = ex._keep[m]
        return keep

    def _in_last_phase(self, mode) -> bool:
        r = self.expert.robot
        return str(r.mode(mode)) == str(r.mode(self.reference.modes[-1]))

    def _nodes(self, H: float) -> int:
        """Nodes of a goal re-plan: ``MPCSettings.nodes``, else the goal
        task's ``mpc_nodes``, else 31 (fixed: one NLP structure per mode
        sequence; the spacing shrinks with the horizon)."""
        s, ex = self.settings, self.expert
        if s.nodes is not None:
            return int(s.nodes)
        if ex.spec.mpc_nodes is not None:
            return int(ex.spec.mpc_nodes) if ex.settings.nodes is None else int(ex.nodes)
        return 31

    def _elapsed(self, tau: float, t: float | None) -> float:
        """Time since the last good re-plan: on the episode clock for goal
        re-plans (anchored in episode time), on the reference clock for
        tracking windows (anchored to the reference)."""
        if self.settings.kind == "goal" and t is not None:
            return t - self._last_t
        return tau - self._last_tref

    def _warm(self, task, tau: float, t: float | None = None):
        """The warm start from the last good re-plan and its kind, or
        (None, "reference") where it has another structure."""
        last, s = self._last, self.settings
        if last is None or s.warm == "reference":
            return None, "reference"
        key = last._raw.get("key")
        if key is None or key[0] != task.structure_key():
            # another structure (the pinned start's coordinates changed, or
            # the robot entered a later mode of the last plan): the last
            # plan's remainder, interpolated (primal)
            w = self._last_tail(last, task, tau, t) if s.warm == "shift" else None
            return w if w is not None else (None, "reference")
        if s.warm == "previous":
            return last, "previous"
        from planners.warmstart import shifted

        ex = self.expert
        w = shifted(last, task, self._shift(last, task, tau, t), ex.settings.transcription,
                    ex.settings.constraint_level)
        if w is not None:
            return w, "shift"
        # no shift (the first phase would vanish: a robot late to a switch
        # the last plan made): that plan's first phase, from as far as it goes
        w = self._last_tail(last, task, tau, t) if s.warm == "shift" else None
        return w if w is not None else (None, "reference")

    def _last_tail(self, last, task, tau: float, t: float | None):
        """The last good plan from its phase of ``task``'s first mode on, at
        the time since it clamped into that phase (primal): ``(result,
        "previous remainder")`` from its own first phase, ``(result,
        "previous next phase")`` from a later one (the robot entered a later
        mode of that plan, early or late), None if ``task``'s modes are no
        tail of the plan's. The reference's window instead is as far off as
        the reference clock lags: the UGV's FW1 touching the step 0.19 s
        behind the reference, the re-plans from that window ended
        Infeasible and the robot fell."""
        modes, elapsed = tuple(task.modes()), max(self._elapsed(tau, t), 0.0)
        for k in range(len(last.modes)):
            if tuple(last.modes[k:]) == modes:
                a, b = (float(x) for x in last.phase_times[k])
                lo = a + 1e-6 if k else 0.0
                hi = b - 1e-6 if k + 1 < len(last.modes) else np.inf  # (the last phase: unclamped)
                try:
                    return _result_tail(last, min(max(elapsed, lo), hi)), \
                        ("previous next phase" if k else "previous remainder")
                except ValueError:
                    return None
        return None

    def _shift(self, last, task, tau: float, t: float | None) -> float:
        """How far to shift the last good re-plan: the time since it, but
        no further than its first phase's end less the new first phase's
        minimum duration. A robot that reaches a mode switch later than its
        plan said (the wheeled bicycle's wheel creeps the last millimetres
        to the ramp at rest) is still in the first phase when the plan's
        switch time has passed; shifted past it, the first phase would
        vanish (``planners.warmstart.shifted`` gives None) and every
        re-plan until the switch started from the reference window, primal
        only (40-200 IPOPT iterations, 3-30 s each; the failures postponed
        the arrival). Shifted to the switch, the plan says "switch now"."""
        dt = max(self._elapsed(tau, t), 0.0)
        if len(task.phases) > 1 and len(last.phase_times) == len(task.phases):
            a, b = (float(x) for x in last.phase_times[0])
            dt = min(dt, max(b - a - float(task.phases[0].min_duration), 0.0))
        return dt
