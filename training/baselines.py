"""Baselines from the same model: open-loop replay and time-varying LQR.

Both are *controllers*: besides ``act(obs)`` they are bound to one episode
with :meth:`bind` (``training.evaluate`` does it after each reset), because
they read the env's step count (open loop) and its true state (TVLQR)
rather than the observation.

* :class:`OpenLoop` replays the planned controls: the normalized action of
  step k is the mean planned control over ``[k dt, (k + 1) dt]``; after the
  plan, its final control.
* :class:`TVLQR` linearizes the constrained dynamics (:mod:`training.linearize`)
  along the plan sampled at the env's control grid, discretizes them with a
  zero-order hold over ``dt``, and runs the finite-horizon Riccati recursion;
  ``u_k = u_ref_k - K_k (x_k - x_ref_k)``. The terminal cost is the
  time-invariant LQR cost of the final (rest) state, whose gain is used after
  the plan's end. The cost is on the links' world poses (see
  :class:`TVLQRWeights`), time-varying through their Jacobians along the plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .linearize import consistent_basis, dare_iterate, discrete_jacobians, in_mode, riccati_gains

__all__ = ["PlanSamples", "OpenLoop", "TVLQR", "TVLQRWeights", "BASELINES"]


@dataclass(frozen=True)
class PlanSamples:
    """A plan sampled on the env's control grid (what the baselines need).

    Attributes:
        dt: control period, s.
        q, v: (T+1, nq) planned states at ``k dt``.
        u: (T, nu) planned controls (mean over each period), N or N m.
        modes: (T+1,) contact mode text at each step.
    """

    dt: float
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    modes: tuple[str, ...]

    @property
    def steps(self) -> int:
        return int(self.u.shape[0])

    @classmethod
    def from_observations(cls, dt: float, conv: dict) -> PlanSamples:
        """From :func:`training.demos.plan_observations` (``ref_q``, ``ref_v``,
        ``ref_u``, ``modes``)."""
        return cls(float(dt), np.asarray(conv["ref_q"]), np.asarray(conv["ref_v"]), np.asarray(conv["ref_u"]),
                   tuple(conv["modes"]))

    @classmethod
    def from_episode(cls, ep, dt: float) -> PlanSamples:
        """From a dataset :class:`~training.dataset.Episode` (modes from its plan)."""
        tp = np.asarray(ep.plan_t, float)
        modes = []
        for t in ep.t:
            i = int(np.clip(np.searchsorted(tp, min(t, tp[-1]) + tp[0], side="right") - 1, 0, tp.size - 1))
            modes.append(str(ep.plan_mode[i]))
        return cls(dt, np.asarray(ep.ref_q), np.asarray(ep.ref_v), np.asarray(ep.ref_u), tuple(modes))


class _Bound:
    def __init__(self):
        self._env = None
        self._plan: PlanSamples | None = None

    def reset(self) -> None:
        """Start of an episode (a new :meth:`bind` must follow)."""

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        return self.act(observation), None

    def _step(self) -> int:
        st = self._env.unwrapped.state
        return int(round(st["t"] / self._plan.dt))

    def _need(self):
        if self._env is None or self._plan is None:
            raise ValueError(f"{type(self).__name__}: call bind(env, plan) after each reset")


class OpenLoop(_Bound):
    """Replay the planned controls (no feedback)."""

    name = "open-loop"

    def bind(self, env, plan: PlanSamples) -> OpenLoop:
        self._env, self._plan = env, plan
        self._limits = np.asarray(env.unwrapped.robot.effort_limits, float)
        return self

    def act(self, obs) -> np.ndarray:
        self._need()
        k = min(self._step(), self._plan.steps - 1)
        return np.clip(self._plan.u[k] / self._limits, -1, 1).astype(np.float32)


@dataclass(frozen=True)
class TVLQRWeights:
    """LQR weights, per unit of error.

    The state cost is on the world poses of the links (their frame origins,
    and the angles of the links that are not wheels), not on the raw
    coordinates: a track's circulation or a wheel's rotation is free, and the
    rolling-coupled coordinates are not fought over separately.

    Attributes:
        position: cost ``1 / position**2`` per m of link origin error.
        angle: cost ``1 / angle**2`` per rad of link angle error.
        velocity: velocities weighted as positions, scaled by ``(position / velocity)**2``.
        effort: ``1 / (effort * limit)**2`` per actuator (fraction of its limit).
        terminal_iterations: Riccati iterations of the terminal (rest) LQR.
    """

    position: float = 0.1
    angle: float = 0.2
    velocity: float = 0.5
    effort: float = 1.0
    terminal_iterations: int = 400


class TVLQR(_Bound):
    """Time-varying LQR tracking of the plan, on the true env state."""

    name = "tvlqr"

    def __init__(self, weights: TVLQRWeights = TVLQRWeights()):
        super().__init__()
        self.weights = weights

    def _pose_jacobian(self, q) -> np.ndarray:
        """d(link world poses)/dq: rows (x, y, angle) per link (wheel links:
        position only; a wheel's rotation is free). Exact (CasADi), the
        function built at :meth:`bind`."""
        return np.asarray(self._f_pose_jac(np.asarray(q, float)))

    @staticmethod
    def _pose_jacobian_function(robot, links, wheel_links) -> ca.Function:
        q, _ = robot.symbols
        rows = []
        for ln in links:
            p, a = robot.link_pose_expr(ln)
            rows += [p[0], p[1]] + ([] if ln in wheel_links else [a])
        return ca.Function("pose_jacobian", [q], [ca.jacobian(ca.vertcat(*rows), q)])

    def _weights(self, q) -> np.ndarray:
        J = self._pose_jacobian(q)
        w = self.weights
        rows = []
        for ln in self._links:
            rows += [1.0 / w.position**2] * 2 + ([] if ln in self._wheel_links else [1.0 / w.angle**2])
        Wp = np.diag(rows)
        Wv = Wp * (w.position / w.velocity) ** 2
        n = self._robot.nq
        Q = np.zeros((2 * n, 2 * n))
        Q[:n, :n] = J.T @ Wp @ J
        Q[n:, n:] = J.T @ Wv @ J
        return Q + 1e-6 * np.eye(2 * n)

    def bind(self, env, plan: PlanSamples) -> TVLQR:
        self._env, self._plan = env, plan
        robot = env.unwrapped.robot
        self._robot = robot
        self._limits = np.asarray(robot.effort_limits, float)
        self._links = [lk.name for lk in robot.spec.links]
        self._wheel_links = {w.link for w in robot.wheels}
        self._f_pose_jac = self._pose_jacobian_function(robot, self._links, self._wheel_links)
        self._phis = [i for i, c in enumerate(robot.coordinates) if c.startswith("phi_")]
        self._free_cols: dict[str, list[int]] = {}
        n = robot.nq
        w = self.weights
        R = np.diag(1.0 / (w.effort * self._limits) ** 2)
        T = plan.steps
        # the design is on each step's consistent basis E_k (the state
        # perturbations the mode's constraints allow, training.linearize
        # .consistent_basis): z_k = E_k^T dx_k, z_{k+1} = E_{k+1}^T A_k E_k z_k
        # + E_{k+1}^T B_k du_k, cost E_k^T Q_k E_k; the gain on the full
        # error is K_k E_k^T. On all 2 nq redundant directions the Riccati
        # recursion puts gains on errors no state has (the closed loop of a
        # rolling ellipse then left the plan where open loop followed it).
        E = [consistent_basis(robot.dynamics(plan.modes[k]), plan.q[k], plan.v[k]) for k in range(T + 1)]
        Ad, Bd, Qs = [], [], []
        for k in range(T):
            dyn = robot.dynamics(plan.modes[k])
            A, B = discrete_jacobians(dyn, plan.q[k], plan.v[k], plan.u[k], plan.dt)
            Ad.append(E[k + 1].T @ A @ E[k])
            Bd.append(E[k + 1].T @ B)
            Qs.append(E[k].T @ self._weights(plan.q[k]) @ E[k])
        dyn = robot.dynamics(plan.modes[T])
        Af, Bf = discrete_jacobians(dyn, plan.q[T], plan.v[T], plan.u[T - 1], plan.dt)
        Ef = E[T]
        Qf = Ef.T @ self._weights(plan.q[T]) @ Ef
        Kf, Pf = dare_iterate(Ef.T @ Af @ Ef, Ef.T @ Bf, Qf, R, iterations=w.terminal_iterations)
        K, _ = riccati_gains(Ad, Bd, Qs, R, Pf)
        self._K = [K[k] @ E[k].T for k in range(T)]
        self._Kf = Kf @ Ef.T
        self._n = n
        return self

    def _free_contact_columns(self, mode) -> list[int]:
        """The contact coordinates (``phi_W``, ``arc_W``) of the wheels not in
        contact in ``mode``."""
        key = str(mode)
        if key not in self._free_cols:
            touching = set(self._robot.mode(mode).as_dict())
            self._free_cols[key] = [i for i, c in enumerate(self._robot.coordinates)
                                    if c.startswith(("phi_", "arc_")) and c.split("_", 1)[1] not in touching]
        return self._free_cols[key]

    def act(self, obs) -> np.ndarray:
        self._need()
        st = self._env.unwrapped.state
        return self.act_state(st["q"], st["v"], st["mode"], self._step())

    def act_state(self, q, v, mode, k: int) -> np.ndarray:
        """The normalized action at state (q, v) in ``mode`` at plan step
        ``k`` (past the plan's end: its final state's gain, the DARE's)."""
        self._need()
        st = {"q": q, "v": v, "mode": mode}
        p = self._plan
        if k < p.steps:
            K, kr, uref = self._K[k], k, p.u[k]
        else:
            K, kr, uref = self._Kf, p.steps, p.u[-1]
        q, v = st["q"], st["v"]
        if str(st["mode"]) != str(p.modes[kr]):
            # the env is in another contact mode than the plan at this step
            # (a wheel meets the ramp a step before or after the plan):
            # compare in the plan mode's contact coordinates, not the arc
            # length of another segment
            q, v = in_mode(self._robot.dynamics(p.modes[kr]), q, v, like=p.q[kr])
        dq = q - p.q[kr]
        # a wheel's contact angle is an angle: the simulator sets it at a
        # touch-down within pi of the geometry, the plan carries it on from
        # its own start (the UGV's FW1 met the step 4 turns, 25.1 rad, off
        # the plan's value, and the gain on that "error" saturated every axle)
        dq[self._phis] = (dq[self._phis] + np.pi) % (2 * np.pi) - np.pi
        # a wheel in the air has contact coordinates that mean nothing (held
        # constant, each side at its own value: 1000 m apart on the UGV's FW2)
        dq[self._free_contact_columns(p.modes[kr])] = 0.0
        e = np.concatenate([dq, v - p.v[kr]])
        u = uref - K @ e
        return np.clip(u / self._limits, -1.0, 1.0).astype(np.float32)


BASELINES = {"open-loop": OpenLoop, "tvlqr": TVLQR}
