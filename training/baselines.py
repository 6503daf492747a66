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
  the plan's end. The wheel contact coordinates (``phi_*``, ``arc_*``) carry
  no cost (the constraints fix them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .linearize import dare_iterate, discrete_jacobians, riccati_gains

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
    def from_episode(cls, ep, dt: float) -> "PlanSamples":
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

    def bind(self, env, plan: PlanSamples) -> "OpenLoop":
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

    Attributes:
        position: cost weight is ``1 / position**2`` per coordinate (m or rad).
        velocity: ``1 / velocity**2`` per velocity (m/s or rad/s).
        effort: ``1 / (effort * limit)**2`` per actuator (fraction of its limit).
        terminal_iterations: Riccati iterations of the terminal (rest) LQR.
    """

    position: float = 0.05
    velocity: float = 0.5
    effort: float = 0.5
    terminal_iterations: int = 400


class TVLQR(_Bound):
    """Time-varying LQR tracking of the plan, on the true env state."""

    name = "tvlqr"

    def __init__(self, weights: TVLQRWeights = TVLQRWeights()):
        super().__init__()
        self.weights = weights

    def bind(self, env, plan: PlanSamples) -> "TVLQR":
        self._env, self._plan = env, plan
        robot = env.unwrapped.robot
        self._robot = robot
        self._limits = np.asarray(robot.effort_limits, float)
        n = robot.nq
        w = self.weights
        qw = np.array([0.0 if (c.startswith("phi_") or c.startswith("arc_")) else 1.0 / w.position**2
                       for c in robot.coordinates])
        vw = np.array([0.0 if (c.startswith("phi_") or c.startswith("arc_")) else 1.0 / w.velocity**2
                       for c in robot.coordinates])
        Q = np.diag(np.concatenate([qw, vw]))
        R = np.diag(1.0 / (w.effort * self._limits) ** 2)
        T = plan.steps
        Ad, Bd = [], []
        for k in range(T):
            dyn = robot.dynamics(plan.modes[k])
            A, B = discrete_jacobians(dyn, plan.q[k], plan.v[k], plan.u[k], plan.dt)
            Ad.append(A)
            Bd.append(B)
        dyn = robot.dynamics(plan.modes[T])
        Af, Bf = discrete_jacobians(dyn, plan.q[T], plan.v[T], plan.u[T - 1], plan.dt)
        Kf, Pf = dare_iterate(Af, Bf, Q, R, iterations=w.terminal_iterations)
        self._K, _ = riccati_gains(Ad, Bd, Q, R, Pf)
        self._Kf = Kf
        self._n = n
        return self

    def act(self, obs) -> np.ndarray:
        self._need()
        st = self._env.unwrapped.state
        k = self._step()
        p = self._plan
        if k < p.steps:
            K, kr, uref = self._K[k], k, p.u[k]
        else:
            K, kr, uref = self._Kf, p.steps, p.u[-1]
        e = np.concatenate([st["q"] - p.q[kr], st["v"] - p.v[kr]])
        u = uref - K @ e
        return np.clip(u / self._limits, -1.0, 1.0).astype(np.float32)


BASELINES = {"open-loop": OpenLoop, "tvlqr": TVLQR}
