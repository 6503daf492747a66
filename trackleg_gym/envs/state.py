"""The records of the functional env core: a batch of env states and a step's result.

:class:`EnvState` holds N environment states as numpy arrays (the scalar env
is N = 1); :class:`StepResult` is what :meth:`~trackleg_gym.envs.core.Core.evaluate`
returns; :class:`Current` the evaluator's numeric views of N states; and the
list helpers the vector env uses to group rows by mode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from operator import itemgetter

import numpy as np

__all__ = ["Current", "EnvState", "StepResult", "mode_groups", "pick", "scatter_list"]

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
        feat: each contact's terrain feature index in its mode (-1 = free),
            (N, n_contacts), float (see :meth:`Core.features`).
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
    feat: np.ndarray
    sim_states: list | None = None
    evaluated: np.ndarray | None = None  # the evaluator's outputs at this state, when known

    ARRAYS = ("q", "v", "t", "steps", "goal", "potential", "hold", "forces", "clipped", "ref_ids",
               "feat")

    def take(self, idx: np.ndarray) -> EnvState:
        """The rows ``idx`` (int array) as a new state."""
        kw = {k: getattr(self, k)[idx] for k in self.ARRAYS}
        il = np.asarray(idx).tolist()
        ss = None if self.sim_states is None else pick(self.sim_states, il)
        return EnvState(modes=pick(self.modes, il), sim_states=ss, **kw)

    def assign(self, mask: np.ndarray, other: EnvState) -> None:
        """Overwrite the rows in ``mask`` (bool (N,) or int indices) with ``other``'s rows."""
        idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
        for name in self.ARRAYS:
            getattr(self, name)[idx] = getattr(other, name)
        self.modes = scatter_list(self.modes, idx, other.modes)
        if self.sim_states is not None and other.sim_states is not None:
            self.sim_states = scatter_list(self.sim_states, idx, other.sim_states)
        self.evaluated = None


def mode_groups(modes: Sequence) -> tuple[list, np.ndarray]:
    """Rows of ``modes`` grouped by object identity, at C speed: (index of the
    first row of each distinct object, (N,) group of each row)."""
    N = len(modes)
    if N == 0:
        return [], np.zeros(0, int)
    ids = np.fromiter(map(id, modes), np.int64, N)
    if (ids == ids[0]).all():  # the common case: one object for all
        return [0], np.zeros(N, int)
    _, first, inv = np.unique(ids, return_index=True, return_inverse=True)
    return first.tolist(), inv.reshape(N)


def pick(items: Sequence, idx: list) -> list:
    """``[items[i] for i in idx]`` at C speed."""
    if len(idx) > 1:
        return list(itemgetter(*idx)(items))
    return [items[i] for i in idx]


def scatter_list(items: Sequence, idx, values: Sequence) -> list:
    """A copy of the list ``items`` with ``items[idx[k]] = values[k]`` (at C speed)."""
    n, idx = len(items), np.asarray(idx)
    if idx.size == n and (n == 0 or (idx[0] == 0 and idx[-1] == n - 1 and np.all(np.diff(idx) == 1))):
        return list(values)
    perm = np.arange(n)
    perm[idx] = n + np.arange(idx.size)
    return pick(list(items) + list(values), perm.tolist())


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


@dataclass
class Current:
    """Numeric quantities of N current states from the evaluator (views).

    Attributes:
        ach: achieved goal (N, ng); base: base x, y, vx, vy (N, 4);
        ang: link angles (N, nl).
    """

    ach: np.ndarray
    base: np.ndarray
    ang: np.ndarray
