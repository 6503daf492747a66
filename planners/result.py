"""The planner's result object.

A :class:`Result` is frozen: trajectories at the nodes, solver statistics and,
when the solve failed, the constraints that are violated most (with phase,
node and magnitude). A failed solve is never a solution: ``success`` is False
and :meth:`Result.raise_for_failure` raises :class:`PlanningError` naming the
violations; the arrays are kept for diagnosis and warm starts.

Nodes: phases do not share nodes, so at a mode switch the time ``t`` repeats
(the last node of one phase and the first of the next); ``phase`` gives each
node's phase. Node numbers in messages are phase-local and 0-based, phases
are 0-based; Hermite-Simpson midpoints are numbered ``k + 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

__all__ = ["PlanningError", "Result", "Sample", "Violation"]


class PlanningError(RuntimeError):
    """A solve did not produce a solution (see ``Result.violations``)."""


@dataclass(frozen=True)
class Violation:
    """One violated constraint (or variable bound).

    Attributes:
        name: what is violated, e.g. "dynamics of theta".
        phase: phase index (0-based; -1 for task-level rows).
        node: phase-local node (0-based; midpoints k + 0.5).
        magnitude: by how much (units of the constraint).
    """

    name: str
    phase: int
    node: float
    magnitude: float

    def __str__(self) -> str:
        where = f", phase {self.phase}, node {self.node:g}" if self.phase >= 0 else ""
        return f"{self.name}{where}: {self.magnitude:.1e}"


class Sample(NamedTuple):
    """Interpolated trajectory values: q, v, a (nq,), u (nu,) per time."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray


@dataclass(frozen=True, eq=False)
class Result:
    """The outcome of :func:`planners.solve`.

    Attributes:
        task: task name.
        success: the solver converged and every constraint holds to 1e-6.
        status: IPOPT's return status (e.g. "Solve_Succeeded", "Infeasible_Problem_Detected").
        objective: objective value (J of eq. 19).
        iterations: IPOPT iterations.
        solve_time: IPOPT wall time (s), function evaluations included, set-up excluded.
        setup_time: building and compiling the NLP (s); ~0 when the cached NLP was reused.
        cache_hit: whether the compiled NLP came from the cache.
        transcription: "trapezoid" or "hermite-simpson".
        constraint_level: "first" or "all" (see planners.transcription).
        t: node times (N,), s, with repeats at mode switches.
        q, v, a: coordinates, velocities, accelerations at the nodes, (N, nq).
        u: inputs (N, nu), N or N m.
        lam: multipliers padded with NaN to the largest mode, (N, max nc).
        lam_phases: per phase the multipliers (N_k, nc_k).
        phase: phase index of each node (N,).
        modes: contact mode of each phase.
        phase_times: (start, end) of each phase (s).
        coordinates, actuators: names of the columns of q and u.
        violations: the most-violated constraints, largest first.
        max_violation: the largest violation of any constraint or bound.
        mid: Hermite-Simpson midpoint values per phase (dicts of arrays), else empty.
    """

    task: str
    success: bool
    status: str
    objective: float
    iterations: int
    solve_time: float
    setup_time: float
    cache_hit: bool
    transcription: str
    constraint_level: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    lam_phases: tuple
    phase: np.ndarray
    modes: tuple
    phase_times: tuple
    coordinates: tuple
    actuators: tuple
    violations: tuple
    max_violation: float
    mid: tuple = ()
    robot: Any = field(default=None, repr=False)
    _raw: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        for name in ("t", "q", "v", "a", "u", "lam", "phase"):
            arr = np.asarray(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        return (f"Result({self.task!r}, success={self.success}, status={self.status!r}, "
                f"objective={self.objective:.6g}, iterations={self.iterations}, "
                f"solve_time={self.solve_time:.3f}, nodes={len(self.t)}, modes={list(self.modes)})")

    # ----------------------------------------------------------------- checks
    def raise_for_failure(self) -> Result:
        """Return self if the solve succeeded, else raise :class:`PlanningError`."""
        if not self.success:
            lines = "\n  ".join(str(v) for v in self.violations[:8]) or "(no constraint violated)"
            raise PlanningError(f"{self.task}: no solution ({self.status}); most violated:\n  {lines}")
        return self

    def summary(self) -> str:
        head = "solved" if self.success else "FAILED"
        s = (f"{self.task}: {head} [{self.status}] objective {self.objective:.6g}, {self.iterations} iterations, "
             f"solve {self.solve_time:.3f} s (setup {self.setup_time:.2f} s), max violation {self.max_violation:.1e}")
        if not self.success and self.violations:
            s += "\n  " + "\n  ".join(str(v) for v in self.violations[:5])
        return s

    # ------------------------------------------------------------- trajectory
    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def node_modes(self) -> list[str]:
        """The contact mode of each node."""
        return [self.modes[int(k)] for k in self.phase]

    def phase_slice(self, k: int) -> slice:
        idx = np.nonzero(self.phase == k)[0]
        return slice(int(idx[0]), int(idx[-1]) + 1)

    def phase_at(self, t: float) -> int:
        """Phase in force at time t (the later one at a switch)."""
        for k, (_t0, t1) in enumerate(self.phase_times):
            if t < t1 or k == len(self.phase_times) - 1:
                return k
        return len(self.phase_times) - 1  # pragma: no cover

    def contact_forces(self) -> list[dict]:
        """Per node ``{contact: (tangential, normal)}`` (N), from lam."""
        if self.robot is None:
            raise ValueError("this result carries no robot")
        out = []
        for i in range(len(self.t)):
            k = int(self.phase[i])
            dyn = self.robot.dynamics(self.modes[k])
            j = i - self.phase_slice(k).start
            out.append(dyn.contact_forces(self.q[i], self.lam_phases[k][j]))
        return out

    def interpolate(self, t) -> Sample:
        """Trajectory at time(s) t with the transcription's own interpolant.

        Trapezoid: u, a (and lam) linear, v and q quadratic between nodes;
        Hermite-Simpson: u, a quadratic through the midpoint, v and q cubic.

        Args:
            t: a time or an array of times within [t[0], t[-1]] (s).

        Returns:
            :class:`Sample` with arrays of shape (n,) for a scalar t, else (len(t), n).

        Raises:
            ValueError: a time outside the horizon or not finite.
        """
        ts = np.atleast_1d(np.asarray(t, float))
        if ts.ndim != 1:
            raise ValueError(f"interpolate: t has shape {np.shape(t)}: a time or a 1-D array of times")
        if not np.all(np.isfinite(ts)):
            raise ValueError(f"interpolate: t = {t!r} is not finite")
        t0, t1 = float(self.t[0]), float(self.t[-1])
        if np.any(ts < t0 - 1e-9) or np.any(ts > t1 + 1e-9):
            raise ValueError(f"interpolate: t = {t!r} outside the horizon [{t0}, {t1}] s")
        tc = np.clip(ts, t0, t1)
        # the phase in force (phase_at: the first phase whose end is after t, else the last)
        ends = np.array([float(b) for _, b in self.phase_times])
        ks = np.minimum(np.searchsorted(ends, tc, side="right"), len(ends) - 1)
        arrs = [np.empty((len(tc),) + x.shape[1:]) for x in (self.q, self.v, self.a, self.u)]
        for k in np.unique(ks).tolist():
            rows = np.flatnonzero(ks == k) if len(ends) > 1 else slice(None)
            for a, val in zip(arrs, self._interp_phase(k, tc[rows])):
                a[rows] = val
        if np.ndim(t) == 0:
            arrs = [a[0] for a in arrs]
        return Sample(*arrs)

    def _interp_phase(self, k: int, t: np.ndarray):
        """(q, v, a, u) of phase ``k`` at the times ``t`` (within it), one row per time."""
        sl = self.phase_slice(k)
        tk = self.t[sl]
        N = len(tk)
        j = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, N - 2)
        h = tk[j + 1] - tk[j]
        tau = np.divide(t - tk[j], h, out=np.zeros_like(t), where=h > 0)[:, None]
        h = h[:, None]
        q, v, a, u = (x[sl] for x in (self.q, self.v, self.a, self.u))
        if self.transcription == "hermite-simpson" and self.mid:
            m = self.mid[k]
            vm, am, um = m["v"][j], m["a"][j], m["u"][j]

            def quad(f0, fm, f1):  # quadratic through 0, 1/2, 1
                return (f0 * (2 * tau - 1) * (tau - 1) + fm * 4 * tau * (1 - tau) + f1 * tau * (2 * tau - 1))

            def cubic(x0, f0, fm, f1):  # integral of quad from 0 to tau
                return x0 + h * (f0 * tau + (-3 * f0 + 4 * fm - f1) * tau**2 / 2
                                 + (2 * f0 - 4 * fm + 2 * f1) * tau**3 / 3)

            return (cubic(q[j], v[j], vm, v[j + 1]), cubic(v[j], a[j], am, a[j + 1]),
                    quad(a[j], am, a[j + 1]), quad(u[j], um, u[j + 1]))
        # trapezoid: derivatives linear, states quadratic
        qq = q[j] + h * (v[j] * tau + (v[j + 1] - v[j]) * tau**2 / 2)
        vv = v[j] + h * (a[j] * tau + (a[j + 1] - a[j]) * tau**2 / 2)
        return qq, vv, a[j] + (a[j + 1] - a[j]) * tau, u[j] + (u[j + 1] - u[j]) * tau

    # ----------------------------------------------------------------- saving
    def to_dict(self) -> dict[str, Any]:
        """Plain arrays and numbers (for ``np.savez``)."""
        return dict(task=self.task, success=self.success, status=self.status, objective=self.objective,
                    iterations=self.iterations, solve_time=self.solve_time, setup_time=self.setup_time,
                    transcription=self.transcription, t=self.t, q=self.q, v=self.v, a=self.a, u=self.u,
                    lam=self.lam, phase=self.phase, modes=np.array(self.modes),
                    coordinates=np.array(self.coordinates), actuators=np.array(self.actuators),
                    max_violation=self.max_violation)

    def save(self, path) -> None:
        """Write the trajectories and statistics to an ``.npz`` file."""
        np.savez(path, **self.to_dict())
