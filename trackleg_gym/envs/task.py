"""What an environment asks of its robot: :class:`Task` and observation entries.

A :class:`Task` says it symbolically (so that it compiles into the env's
evaluator, :class:`~trackleg_gym.envs.compiled.Evaluator`): the goal drawn per
episode, the achieved goal, the progress potential, success and fall. The
seven tasks of ``shared/design/robots-and-tasks.md`` are in
:mod:`trackleg_gym.envs.tasks`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..model import G  # m/s^2: the model's gravity, the one constant (re-exported here)
from .compiled import SymKin

if TYPE_CHECKING:  # (annotations only: the core imports this module)
    from .core import Core

__all__ = ["G", "ObsEntry", "Task", "wrap"]


def wrap(a):
    """Angle wrapped to (-pi, pi], numeric or symbolic."""
    if isinstance(a, (ca.SX, ca.MX)):
        return ca.atan2(ca.sin(a), ca.cos(a))
    return np.arctan2(np.sin(a), np.cos(a))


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


# ----------------------------------------------------------------------------- the task
@dataclass(frozen=True)
class Task:
    """What an environment asks of its robot (a row of the task table).

    Subclasses override the symbolic methods ``sym_*`` (CasADi SX in the
    robot's symbols, compiled into the env's evaluator; ``k`` is the
    :class:`~trackleg_gym.envs.compiled.SymKin` world kinematics) and, where
    needed, the numeric goal draw.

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

    # --- constants and the goal draw (numeric) ----------------------------------------
    def setup(self, core: Core) -> dict[str, Any]:
        """Constants of the task for one core (stored as ``core.consts``)."""
        return {}

    def sample_goal(self, core: Core, u: np.ndarray, ach: np.ndarray) -> np.ndarray:
        """Goals of N episodes (N, ng) from uniform draws ``u`` in [0, 1) (N, ng),
        each env's from its own generator: uniform in [goal_low, goal_high],
        plus the start's achieved goal ``ach`` (N, ng) where ``goal_relative``."""
        lo, hi = np.asarray(self.goal_low, float), np.asarray(self.goal_high, float)
        g = lo + (hi - lo) * u
        if any(self.goal_relative):  # (adding 0.0 elsewhere changes nothing: g is never -0.0)
            g = g + np.where(self.goal_relative, ach, 0.0)
        return g

    def goal_obs_entries(self, core: Core) -> list[ObsEntry]:
        """Observation entries of the goal, relative to the robot."""
        return [
            ObsEntry(f"goal_{n}", u, -100.0, 100.0, f"goal {n} minus the robot's {n}")
            for n, u in zip(self.goal_names, self.goal_units)
        ]

    def goal_marker(self, core: Core, goal: np.ndarray):
        """What the renderer draws for one goal (ng,): an x (flag) or (x, y)."""
        return float(goal[0])

    def describe_goal(self, goal: np.ndarray) -> dict[str, float]:
        """The goal as ``{name: value}``."""
        return dict(zip(self.goal_names, goal.tolist()))

    # --- symbolic pieces (compiled) -----------------------------------------------------
    def sym_achieved(self, core: Core, k: SymKin):
        """Achieved goal coordinates, SX (ng,)."""
        raise NotImplementedError

    def sym_goal_obs(self, core: Core, k: SymKin, goal, ach):
        """Goal relative to the robot, SX (len(goal_obs_entries),)."""
        return goal - ach

    def sym_potential(self, core: Core, k: SymKin, goal, ach):
        """Progress potential (the progress reward is its increase): minus
        the L1 goal distance by default."""
        return -ca.sum1(ca.fabs(goal - ach))

    def sym_at_goal(self, core: Core, k: SymKin, goal, ach, feat):
        """1 when the goal is reached (before the at-rest test); ``feat`` is
        each contact's terrain feature index (-1 = free), SX (n_contacts,)."""
        return ca.mmax(ca.fabs(goal - ach)) < self.tolerance

    def sym_fall(self, core: Core, k: SymKin):
        """1 when the robot has fallen (see :attr:`fall_reason`)."""
        return ca.SX(0)

    fall_reason: str = ""

    # --- the manual's texts (envs/manual.py), from the fields ----------------------------
    def doc_goal(self) -> str:
        """How the goal is drawn (the manual's Starting State)."""
        parts = []
        for n, u, lo, hi, rel in zip(self.goal_names, self.goal_units, self.goal_low, self.goal_high,
                                     self.goal_relative):
            how = f"the start's plus {lo:g}-{hi:g} {u}" if rel else f"uniform in {lo:g}-{hi:g} {u}"
            parts.append(f"the goal {n} is {how}")
        text = "; ".join(parts)
        return text[:1].upper() + text[1:] + "." if text else ""

    def doc_start(self) -> str:
        """The start pose, where it is more than the rest state (the manual's Starting State)."""
        return ""

    def doc_potential(self) -> str:
        """What the progress potential adds to minus the goal distance (the manual's Rewards)."""
        return ""

    def doc_success(self) -> str:
        """The goal condition (the manual's Episode End)."""
        return f"every goal coordinate within {self.tolerance * 100:g} cm of the goal"

    def doc_goal_option(self) -> str:
        """The coordinates of ``options["goal"]`` (the manual's Arguments)."""
        units = sorted(set(self.goal_units))
        return f"({', '.join(self.goal_names)}, {', '.join(units)})"
