"""The env tasks (``shared/design/robots-and-tasks.md``, "Environment tasks"):
one :class:`~trackleg_gym.envs.task.Task` class per kind of goal, and
:data:`TASKS`, the task of every env, generated from the robot records
(:mod:`trackleg_gym.robots.registry`: a record's ``env.task`` names its class
here, and the record gives its name, robot, time limit and option overrides).

A task class holds what the env asks of its robot and its numbers; the
manuals' texts come from its ``doc_*`` methods (see
:mod:`trackleg_gym.envs.manual`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..robots.registry import RegistryView, RobotEntry, resolve
from .compiled import SymKin
from .core import Core
from .task import ObsEntry, Task, wrap

__all__ = [
    "TASKS",
    "ArticulatedUGVTask",
    "RollingEllipseTask",
    "TrackedBicycleTask",
    "TrackedDoublePendulumTask",
    "TrackedEllipseTask",
    "WheelRampTask",
    "WheeledBicycleTask",
    "get_task",
]


# ----------------------------------------------------------------------------- tasks
# The sym_* methods build CasADi expressions of the world kinematics ``k``
# (compiled into the env's evaluator); comparisons give 0/1, products are "and".


def _tilt(core: Core, k: SymKin):
    """|base angle|, rad."""
    return ca.fabs(wrap(k.ang[core.base_index]))


@dataclass(frozen=True)
class WheelRampTask(Task):
    """Roll up the 20 deg ramp and stop 1-4 m further up (distance along the ramp)."""

    goal_names: tuple = ("arc",)
    goal_units: tuple = ("m",)
    goal_low: tuple = (1.0,)
    goal_high: tuple = (4.0,)
    goal_relative: tuple = (True,)
    goal_limits: tuple = ((-5.0, 100.0),)

    def setup(self, core):
        seg = core.robot.terrain.features["seg1"].segment
        return {"p0": tuple(map(float, seg.start)), "t": tuple(map(float, seg.tangent_vec)),
                "wheel": core.link_index["wheel"]}

    def sym_achieved(self, core, k):
        c = core.consts
        i, (x0, y0), (tx, ty) = c["wheel"], c["p0"], c["t"]
        # arc length of the contact point from the ramp foot = projection of the centre
        return ca.vertcat((k.px[i] - x0) * tx + (k.py[i] - y0) * ty)

    def goal_obs_entries(self, core):
        return [ObsEntry("goal_arc", "m", -100.0, 100.0,
                         "goal distance along the ramp minus the wheel's")]

    def goal_marker(self, core, goal):
        c = core.consts
        return float(c["p0"][0] + c["t"][0] * goal[0])

    def doc_goal(self):
        return (f"The goal: the start's distance along the ramp (from its foot) plus "
                f"{self.goal_low[0]:g}-{self.goal_high[0]:g} m.")

    def doc_start(self):
        return "The wheel starts on the ramp."

    def doc_potential(self):
        return " along the ramp"

    def doc_goal_option(self):
        return "(arc length from the ramp foot, m)"


@dataclass(frozen=True)
class RollingEllipseTask(Task):
    """Roll the ellipse (torque on its angle) to x in 1-5 m and stop."""

    goal_low: tuple = (1.0,)
    goal_high: tuple = (5.0,)

    def sym_achieved(self, core, k):
        return ca.vertcat(k.px[core.base_index])


@dataclass(frozen=True)
class TrackedEllipseTask(RollingEllipseTask):
    """Drive the tracked ellipse by its track to x in 2-10 m and stop."""

    goal_low: tuple = (2.0,)
    goal_high: tuple = (10.0,)


@dataclass(frozen=True)
class TrackedDoublePendulumTask(RollingEllipseTask):
    """Carry two passive upright rods on the tracked ellipse to x in 1-3 m."""

    goal_low: tuple = (1.0,)
    goal_high: tuple = (3.0,)
    forbidden_rods: tuple = ("rod1", "rod2")
    upright_tolerance_deg: float = 5.0
    fall_deg: float = 60.0
    upright_weight: float = 0.5  # m of potential per rad of rod deviation
    fall_reason: str = "a rod is more than 60 deg from upright"

    def _dev(self, core, k):
        """|angle from upright| of rod 1 and rod 2, rad."""
        return [ca.fabs(wrap(k.ang[core.link_index[r]] - math.pi / 2)) for r in ("rod1", "rod2")]

    def sym_potential(self, core, k, goal, ach):
        d1, d2 = self._dev(core, k)
        return -ca.fabs(goal[0] - ach[0]) - self.upright_weight * (d1 + d2)

    def sym_at_goal(self, core, k, goal, ach, feat):
        d1, d2 = self._dev(core, k)
        up = ca.fmax(d1, d2) < math.radians(self.upright_tolerance_deg)
        return up * (ca.fabs(goal[0] - ach[0]) < self.tolerance)

    def sym_fall(self, core, k):
        d1, d2 = self._dev(core, k)
        return ca.fmax(d1, d2) > math.radians(self.fall_deg)

    def doc_start(self):
        return "The rods start upright (then perturbed)."

    def doc_potential(self):
        return f" minus {self.upright_weight:g} m per rad of each rod's deviation from upright"

    def doc_success(self):
        return (f"x within {self.tolerance * 100:g} cm of the goal and both rods within "
                f"{self.upright_tolerance_deg:g} deg of upright")


@dataclass(frozen=True)
class TrackedBicycleTask(Task):
    """Move the base to x in 3-10 m, 0.2-0.6 m above its start height, level."""

    goal_names: tuple = ("x", "y")
    goal_units: tuple = ("m", "m")
    goal_low: tuple = (3.0, 0.2)
    goal_high: tuple = (10.0, 0.6)
    goal_relative: tuple = (False, True)
    goal_limits: tuple = ((-100.0, 100.0), (0.0, 10.0))
    forbidden_rods: tuple = ("base", "rear_leg", "front_leg")
    level_tolerance_deg: float = 3.0
    fall_deg: float = 60.0
    level_weight: float = 0.5
    fall_reason: str = "the base is tilted more than 60 deg"

    def sym_achieved(self, core, k):
        b = core.base_index
        return ca.vertcat(k.px[b], k.py[b])

    def sym_potential(self, core, k, goal, ach):
        return -ca.sum1(ca.fabs(goal - ach)) - self.level_weight * _tilt(core, k)

    def sym_at_goal(self, core, k, goal, ach, feat):
        level = _tilt(core, k) < math.radians(self.level_tolerance_deg)
        return level * super().sym_at_goal(core, k, goal, ach, feat)

    def sym_fall(self, core, k):
        return _tilt(core, k) > math.radians(self.fall_deg)

    def goal_marker(self, core, goal):
        return (float(goal[0]), float(goal[1]))

    def doc_start(self):
        return "The legs start splayed outward (``splay_deg`` from vertical, 60 deg by default)."

    def doc_potential(self):
        return f" minus {self.level_weight:g} m per rad of base tilt"

    def doc_success(self):
        return (f"both goal coordinates within {self.tolerance * 100:g} cm and the base within "
                f"{self.level_tolerance_deg:g} deg of level")

    def doc_goal_option(self):
        return "(x, y of the base centre, m)"


@dataclass(frozen=True)
class WheeledBicycleTask(Task):
    """Climb onto the 15 deg ramp and stop with the base at x in 6-10 m."""

    goal_low: tuple = (6.0,)
    goal_high: tuple = (10.0,)
    tolerance: float = 0.10
    forbidden_rods: tuple = ("base", "rear_leg", "front_leg")
    fall_deg: float = 60.0
    fall_reason: str = "the base is tilted more than 60 deg"

    def setup(self, core):
        return {"ramp": core.feature_names.index("seg1")}

    def sym_achieved(self, core, k):
        return ca.vertcat(k.px[core.base_index])

    def sym_at_goal(self, core, k, goal, ach, feat):
        ramp = core.consts["ramp"]
        on_ramp = (feat[0] == ramp) * (feat[1] == ramp)  # both wheels on the ramp
        return on_ramp * super().sym_at_goal(core, k, goal, ach, feat)

    def sym_fall(self, core, k):
        return _tilt(core, k) > math.radians(self.fall_deg)

    def doc_success(self):
        return f"the base within {self.tolerance * 100:g} cm of the goal x and both wheels in contact with the ramp"

    def doc_goal_option(self):
        return "(x of the base centre, m)"


@dataclass(frozen=True)
class ArticulatedUGVTask(Task):
    """Climb the 0.3 m step: FW1 and FW2 on the upper level (BW1 may stay below).

    The goal drawn per episode is a point for FW2's axle on the upper level,
    0.5-1.0 m past the step edge; it shapes the progress reward, success is the
    contact condition at rest.
    """

    goal_names: tuple = ("x", "y")
    goal_units: tuple = ("m", "m")
    goal_low: tuple = (0.5, 0.0)   # past the step edge; y: at axle height on the upper level
    goal_high: tuple = (1.0, 0.0)
    goal_limits: tuple = ((-100.0, 100.0), (-10.0, 10.0))
    forbidden_rods: tuple = ("base", "thigh", "shank")
    fall_deg: float = 75.0
    fall_reason: str = "the base is tilted more than 75 deg"

    def setup(self, core):
        p = core.robot.parameters
        c = core.contacts
        return {"step_x": float(p["step_x"]),
                "axle_y": float(p["step_height"]) + float(p["wheel_radius"]),
                "upper": core.feature_names.index("seg2"), "FW1": c.index("FW1"), "FW2": c.index("FW2"),
                "fw1": core.link_index["FW1_wheel"], "fw2": core.link_index["FW2_wheel"]}

    def sample_goal(self, core, u, ach):
        c = core.consts
        x = c["step_x"] + self.goal_low[0] + (self.goal_high[0] - self.goal_low[0]) * u[:, 0]
        return np.stack([x, np.full_like(x, c["axle_y"])], axis=1)

    def sym_achieved(self, core, k):
        i = core.consts["fw2"]
        return ca.vertcat(k.px[i], k.py[i])

    def goal_obs_entries(self, core):
        return [ObsEntry("goal_x", "m", -100.0, 100.0, "goal x minus the FW2 axle x"),
                ObsEntry("goal_y", "m", -100.0, 100.0, "goal y minus the FW2 axle y")]

    def sym_potential(self, core, k, goal, ach):
        c = core.consts
        return -ca.sum1(ca.fabs(goal - ach)) - ca.fabs(c["axle_y"] - k.py[c["fw1"]])

    def sym_at_goal(self, core, k, goal, ach, feat):
        c = core.consts
        return (feat[c["FW1"]] == c["upper"]) * (feat[c["FW2"]] == c["upper"])

    def sym_fall(self, core, k):
        return _tilt(core, k) > math.radians(self.fall_deg)

    def goal_marker(self, core, goal):
        return (float(goal[0]), float(goal[1]))

    def doc_goal(self):
        return (f"The goal: a point for FW2's axle on the upper level, {self.goal_low[0]:g}-"
                f"{self.goal_high[0]:g} m past the step edge (it shapes the progress reward; success is "
                "the contact condition).")

    def doc_start(self):
        return ("BW1 and FW2 on the lower ground, FW1 in the air (hip ``hip_deg``, 45 deg by default), "
                "FW2's axle before the step face.")

    def doc_potential(self):
        return " of FW2's axle to the goal point, minus FW1's axle height below the upper level"

    def doc_success(self):
        return "FW1 and FW2 in contact with the upper level (``seg2``)"

    def doc_goal_option(self):
        return "(x, y of FW2's axle, m)"


# ----------------------------------------------------------------------------- the table
def _task_of(entry: RobotEntry) -> Task:
    cls = resolve(entry.env.task, __name__)
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise TypeError(f"robot {entry.name!r}: env task {entry.env.task!r} is {cls!r}, not a Task class")
    return cls(name=entry.env.name, robot=entry.name, max_episode_steps=entry.env.max_episode_steps,
               **dict(entry.env.task_options))


TASKS: Mapping[str, Task] = RegistryView(lambda e: None if e.env is None else e.env.name, _task_of)
"""env name -> its :class:`Task`, one per robot record with an env (live)."""


def get_task(task: str | Task) -> Task:
    """A task: a key of :data:`TASKS` or a :class:`Task` (returned as is).

    Raises:
        ValueError: an unknown name (naming the registered ones).
        TypeError: neither.
    """
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        if task not in TASKS:
            raise ValueError(f"unknown env task {task!r}; registered: {list(TASKS)}")
        return TASKS[task]
    raise TypeError(f"task={task!r} is not accepted: need an env task name {list(TASKS)} or a Task")
