"""The seven TrackLeg environments (``shared/design/robots-and-tasks.md``,
"Environment tasks"): one :class:`~trackleg_gym.envs.base.Task` and one env
class per catalog robot. The class docstrings are the environments' manuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .base import Core, ObsEntry, Task, TrackLegEnv, wrap
from .compiled import SymKin

__all__ = [
    "TASKS",
    "ArticulatedUGVEnv",
    "ArticulatedUGVTask",
    "RollingEllipseEnv",
    "RollingEllipseTask",
    "TrackedBicycleEnv",
    "TrackedBicycleTask",
    "TrackedDoublePendulumEnv",
    "TrackedDoublePendulumTask",
    "TrackedEllipseEnv",
    "TrackedEllipseTask",
    "WheelRampEnv",
    "WheelRampTask",
    "WheeledBicycleEnv",
    "WheeledBicycleTask",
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

    name: str = "WheelRamp"
    robot: str = "wheel_ramp"
    max_episode_steps: int = 200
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


@dataclass(frozen=True)
class RollingEllipseTask(Task):
    """Roll the ellipse (torque on its angle) to x in 1-5 m and stop."""

    name: str = "RollingEllipse"
    robot: str = "rolling_ellipse"
    max_episode_steps: int = 200
    goal_low: tuple = (1.0,)
    goal_high: tuple = (5.0,)

    def sym_achieved(self, core, k):
        return ca.vertcat(k.px[core.base_index])


@dataclass(frozen=True)
class TrackedEllipseTask(RollingEllipseTask):
    """Drive the tracked ellipse by its track to x in 2-10 m and stop."""

    name: str = "TrackedEllipse"
    robot: str = "tracked_ellipse"
    goal_low: tuple = (2.0,)
    goal_high: tuple = (10.0,)


@dataclass(frozen=True)
class TrackedDoublePendulumTask(RollingEllipseTask):
    """Carry two passive upright rods on the tracked ellipse to x in 1-3 m."""

    name: str = "TrackedDoublePendulum"
    robot: str = "tracked_double_pendulum"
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


@dataclass(frozen=True)
class TrackedBicycleTask(Task):
    """Move the base to x in 3-10 m, 0.2-0.6 m above its start height, level."""

    name: str = "TrackedBicycle"
    robot: str = "tracked_bicycle"
    max_episode_steps: int = 400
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


@dataclass(frozen=True)
class WheeledBicycleTask(Task):
    """Climb onto the 15 deg ramp and stop with the base at x in 6-10 m."""

    name: str = "WheeledBicycle"
    robot: str = "wheeled_bicycle"
    max_episode_steps: int = 400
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


@dataclass(frozen=True)
class ArticulatedUGVTask(Task):
    """Climb the 0.3 m step: FW1 and FW2 on the upper level (BW1 may stay below).

    The goal drawn per episode is a point for FW2's axle on the upper level,
    0.5-1.0 m past the step edge; it shapes the progress reward, success is the
    contact condition at rest.
    """

    name: str = "ArticulatedUGV"
    robot: str = "articulated_ugv"
    max_episode_steps: int = 400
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


TASKS: dict[str, Task] = {
    t.name: t
    for t in (WheelRampTask(), RollingEllipseTask(), TrackedEllipseTask(), TrackedDoublePendulumTask(),
              TrackedBicycleTask(), WheeledBicycleTask(), ArticulatedUGVTask())
}


# ----------------------------------------------------------------------------- docs
_COMMON_REWARDS = """
    ``reward = progress + effort + success + failure``, each term in ``info``
    as ``reward_<term>``:

    * ``progress``: the increase of the task's potential this step (m; the
      potential is minus the goal distance{extra});
    * ``effort``: ``-0.1 * dt * mean(a**2)`` over the normalized actions ``a``;
    * ``success``: +1 on the step that ends the episode in success;
    * ``failure``: -1 on the step that ends it in failure.

    With a reference (``gym.make(id, reference=...)``) ``progress`` is replaced
    by ``tracking = dt * exp(-E)``, ``E`` the squared tracking error of the
    base position (per 0.25 m), the non-wheel link angles (per 0.25 rad, mean)
    and the base velocity (per 1 m/s, times 0.1)."""

_COMMON_END = """
    The episode is *terminated* on success - the goal condition above, at rest
    (centre-of-mass speed < 0.05 m/s and every link's angular rate < 0.2 rad/s),
    held for 0.2 s - or on failure: {failures}a numerical failure of the
    simulator, or the base leaving the terrain (|x| > 500 m). ``info["failure"]``
    says which (``None`` otherwise) and ``info["is_success"]`` whether it
    succeeded. It is *truncated* by the registered time limit
    (``max_episode_steps`` = {steps}, {seconds:g} s at the default ``dt``) and,
    when tracking, ``reference_hold`` s after the reference's end."""

_COMMON_ARGS = """
    ``gym.make("TrackLeg/{name}-v0", **kwargs)`` accepts:

    * ``render_mode``: ``None``, ``"rgb_array"`` (H x W x 3 uint8 frames) or
      ``"human"`` (a matplotlib window if a display exists, otherwise the
      last 100 frames kept in ``env.unwrapped.frames``);
    * ``dt``: control period, s (default 0.05; ``metadata["render_fps"]`` is
      ``1 / dt``; the time limit counts control steps);
    * ``reference``: a planned trajectory to track - a
      :class:`~trackleg_gym.envs.tracking.Reference`, an object with ``t, q, v,
      u`` attributes (a planner result, a simulator rollout), a dict with those
      keys, a tuple ``(t, q, v, u)`` or the path of an ``.npz`` file with them
      (``q, v`` of shape (K, nq), ``u`` (K, nu) or (K-1, nu), physical units);
      ``tracking=True`` makes a tracking env whose references come from
      ``reset(options={{"reference": ...}})``;
    * ``lookahead``: reference look-ahead, control steps (default (1, 5, 10));
    * ``start_noise``: half-width of the uniform start perturbation (default 0.02);
    * ``robot_kwargs``: overrides of the robot's parameters (``robots.load``);
    * ``substeps``, ``friction``: passed to :class:`trackleg_gym.sim.Simulator`;
    * ``reference_hold``: s after the reference's end before truncation (1.0);
    * ``width``, ``height``: frame size, pixels (640 x 360).

    ``reset(seed=..., options=...)`` options: ``goal`` (absolute goal
    coordinates {goal}), ``state`` (start ``(q, v[, mode])`` used as given;
    see ``trackleg_gym.sim.project_state``), ``noise`` (start perturbation for
    this reset), ``reference`` (tracking envs). Unknown keys or bad values raise
    ``ValueError``.

    ``gym.make_vec("TrackLeg/{name}-v0", num_envs=N)`` gives the batched
    :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`."""

_COMMON_START = """
    The robot's rest state in its default contact mode ({mode}), with every
    body coordinate and velocity (not the wheel contact coordinates) perturbed
    uniformly by up to ``start_noise`` (0.02 m, rad, m/s, rad/s) from the
    env's ``np_random`` and projected back onto the contact constraints; with a
    reference, its first state (perturbed the same way). {goal}"""

_VERSIONS = """
    * v0: initial version."""


def _doc(description, action, obs_table, rewards_extra, start_goal, failures, task, mode, goal_opt):
    return f"""{description}

    ## Action Space

    ``Box(-1, 1, ({len(action)},), float32)``; action ``a`` is scaled by the
    actuator limits, ``u = a * robot.effort_limits`` (out-of-range values are
    clipped and counted in ``info["action_clipped"]``; NaN or a wrong shape
    raises ``ValueError``):

    | index | actuator | limit |
    |---|---|---|
""" + "".join(f"    | {i} | {n} | {lim} |\n" for i, (n, lim) in enumerate(action)) + f"""
    ## Observation Space

    ``Box(low, high, float32)`` with finite bounds; values are clipped to them.
    Angles are world angles of the link frames, given as sine and cosine;
    normal forces are in robot weights; zero for a contact not in touch.

{obs_table}
    With a reference, the tracking entries follow (see
    :func:`~trackleg_gym.envs.tracking.tracking_entries`): the reference's
    base position relative to the robot's, link angles (sin, cos), angular
    rates, base velocity and track speeds at the current step and at each
    look-ahead step, the reference's normalized control now, and the time left
    in the reference.

    ## Rewards
{_COMMON_REWARDS.format(extra=rewards_extra)}

    ## Starting State
{_COMMON_START.format(mode=mode, goal=start_goal)}

    ## Episode End
{_COMMON_END.format(failures=failures, steps=task.max_episode_steps, seconds=task.max_episode_steps * task.dt)}

    ## Arguments
{_COMMON_ARGS.format(name=task.name, goal=goal_opt)}

    ## Version History
{_VERSIONS}
    """


# ----------------------------------------------------------------------------- envs
class WheelRampEnv(TrackLegEnv):
    task = TASKS["WheelRamp"]
    __doc__ = _doc(
        """A disc wheel (r 0.25 m, 1 kg) on a ramp rising at 20 deg, driven by a
    torque on its angle (paper Sec. II-B, Fig. 3-4). Roll up the ramp and stop
    at the goal distance, 1-4 m further up.""",
        [("torque", "5 N m")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_arc | m | goal distance along the ramp minus the wheel's |
    | 1 | base_height | m | wheel centre height above the terrain under it |
    | 2 | base_vx | m/s | wheel centre velocity, x |
    | 3 | base_vy | m/s | wheel centre velocity, y |
    | 4 | sin_wheel | - | sine of the wheel angle |
    | 5 | cos_wheel | - | cosine of the wheel angle |
    | 6 | omega_wheel | rad/s | wheel angular velocity |
    | 7 | contact_wheel | - | 1 if the wheel touches the terrain |
    | 8 | normal_wheel | weight | normal contact force on the wheel |
    | 9-13 | terrain_-0.5, terrain_+0.5, terrain_+1.0, terrain_+1.5, terrain_+2.0 | m | terrain height 0.5 m behind and 0.5-2 m ahead of the wheel centre's x, minus that under it |
""",
        " along the ramp",
        "The goal: the start's distance along the ramp (from its foot) plus 1-4 m.",
        "", TASKS["WheelRamp"], "wheel@seg1, on the ramp, 0.5 m from its foot", "(arc length from the ramp foot, m)",
    )


class RollingEllipseEnv(TrackLegEnv):
    task = TASKS["RollingEllipse"]
    __doc__ = _doc(
        """A rolling ellipse (a 0.5 m, e 0.7, 1 kg) on flat ground, driven by a
    torque on its angle (paper Sec. II-C, Fig. 5). Roll to the goal x, 1-5 m,
    and stop there.""",
        [("torque", "5 N m")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the ellipse centre x |
    | 1 | base_height | m | ellipse centre height above the ground |
    | 2 | base_vx | m/s | ellipse centre velocity, x |
    | 3 | base_vy | m/s | ellipse centre velocity, y |
    | 4 | sin_ellipse | - | sine of the ellipse angle (major axis) |
    | 5 | cos_ellipse | - | cosine of the ellipse angle |
    | 6 | omega_ellipse | rad/s | ellipse angular velocity |
    | 7 | contact_ellipse | - | 1 if the ellipse touches the ground |
    | 8 | normal_ellipse | weight | normal contact force |
""",
        "",
        "The goal x is uniform in 1-5 m.",
        "", TASKS["RollingEllipse"], "ellipse@seg0", "(x, m)",
    )


class TrackedEllipseEnv(TrackLegEnv):
    task = TASKS["TrackedEllipse"]
    __doc__ = _doc(
        """A tracked ellipse (a 0.5 m, e 0.7, 1 kg, track inertia 0.2 kg) on flat
    ground, driven only by its track: the drive ``u`` acts on the track
    circulation ``s`` and ``-u`` on the body angle (paper Sec. II-D, eq. 14-18,
    Fig. 6-7), so the body counter-rotates as the track accelerates. Drive to
    the goal x, 2-10 m, and stop there. Coordinates ``[beta, y, theta, s]``,
    centre ``x = beta - s``.""",
        [("track", "10 N")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the ellipse centre x (= beta - s) |
    | 1 | base_height | m | ellipse centre height above the ground |
    | 2 | base_vx | m/s | ellipse centre velocity, x |
    | 3 | base_vy | m/s | ellipse centre velocity, y |
    | 4 | sin_ellipse | - | sine of the body angle |
    | 5 | cos_ellipse | - | cosine of the body angle |
    | 6 | omega_ellipse | rad/s | body angular velocity |
    | 7 | sdot_ellipse | m/s | track circulation speed ds/dt |
    | 8 | contact_ellipse | - | 1 if the track touches the ground |
    | 9 | normal_ellipse | weight | normal contact force |
""",
        "",
        "The goal x is uniform in 2-10 m.",
        "", TASKS["TrackedEllipse"], "ellipse@seg0", "(x, m)",
    )


class TrackedDoublePendulumEnv(TrackLegEnv):
    task = TASKS["TrackedDoublePendulum"]
    __doc__ = _doc(
        """The tracked ellipse carrying a passive double pendulum: rod 1 (0.5 m,
    0.5 kg) pivots at the ellipse centre, rod 2 at rod 1's tip (paper Fig. 8).
    Only the track is driven. Reach the goal x, 1-3 m, with both rods upright
    (an inverted double pendulum on a tracked cart).""",
        [("track", "10 N")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the ellipse centre x |
    | 1 | base_height | m | ellipse centre height above the ground |
    | 2 | base_vx | m/s | ellipse centre velocity, x |
    | 3 | base_vy | m/s | ellipse centre velocity, y |
    | 4 | sin_ellipse | - | sine of the body angle |
    | 5 | cos_ellipse | - | cosine of the body angle |
    | 6 | sin_rod1 | - | sine of rod 1's angle (upright: pi/2) |
    | 7 | cos_rod1 | - | cosine of rod 1's angle |
    | 8 | sin_rod2 | - | sine of rod 2's angle |
    | 9 | cos_rod2 | - | cosine of rod 2's angle |
    | 10 | omega_ellipse | rad/s | body angular velocity |
    | 11 | omega_rod1 | rad/s | rod 1 angular velocity |
    | 12 | omega_rod2 | rad/s | rod 2 angular velocity |
    | 13 | sdot_ellipse | m/s | track circulation speed |
    | 14 | contact_ellipse | - | 1 if the track touches the ground |
    | 15 | normal_ellipse | weight | normal contact force |
""",
        " minus 0.5 m per rad of each rod's deviation from upright",
        "The goal x is uniform in 1-3 m; the rods start upright (then perturbed).",
        "a rod more than 60 deg from upright (a fall), a rod touching the ground, ",
        TASKS["TrackedDoublePendulum"], "ellipse@seg0", "(x, m)",
    )
    __doc__ = __doc__.replace("## Episode End",
                              "Success also needs both rods within 5 deg of upright.\n\n"
                              "    ## Episode End", 1)


class TrackedBicycleEnv(TrackLegEnv):
    task = TASKS["TrackedBicycle"]
    __doc__ = _doc(
        """A base rod (2 m, 1 kg) on two legs (1.4 m, 0.5 kg, hips at the base's
    ends) that each end in a tracked ellipse (a 0.75 m, e 0.9, 1 kg, track
    inertia 0.2 kg) on a revolute joint (paper Fig. 9). Move the base to the
    goal x, 3-10 m, and height, 0.2-0.6 m above its start, and keep it level.""",
        [("track_rear", "10 N"), ("track_front", "10 N"), ("rear_hip", "30 N m"),
         ("rear_ellipse_joint", "10 N m"), ("front_hip", "30 N m"), ("front_ellipse_joint", "10 N m")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the base centre x |
    | 1 | goal_y | m | goal y minus the base centre y |
    | 2 | base_height | m | base centre height above the ground |
    | 3 | base_vx | m/s | base centre velocity, x |
    | 4 | base_vy | m/s | base centre velocity, y |
    | 5-14 | sin_/cos_ of base, rear_leg, rear_ellipse, front_leg, front_ellipse | - | link angles |
    | 15-19 | omega_ of the same links | rad/s | link angular velocities |
    | 20 | sdot_rear | m/s | rear track circulation speed |
    | 21 | sdot_front | m/s | front track circulation speed |
    | 22 | contact_rear | - | 1 if the rear track touches the ground |
    | 23 | normal_rear | weight | normal force on the rear track |
    | 24 | contact_front | - | 1 if the front track touches the ground |
    | 25 | normal_front | weight | normal force on the front track |
""",
        " minus 0.5 m per rad of base tilt",
        "The legs start 60 deg from vertical, splayed outward. The goal x is uniform "
        "in 3-10 m, the goal y the start base height plus 0.2-0.6 m.",
        "the base tilted more than 60 deg (a fall), the base or a leg touching the ground, ",
        TASKS["TrackedBicycle"], "rear@seg0,front@seg0", "(x, y of the base centre, m)",
    )
    __doc__ = __doc__.replace("## Episode End",
                              "Success needs both goal coordinates within 5 cm and the base within 3 deg of level.\n\n"
                              "    ## Episode End", 1)


class WheeledBicycleEnv(TrackLegEnv):
    task = TASKS["WheeledBicycle"]
    __doc__ = _doc(
        """A base rod (1.5 m, 1 kg) on two legs (0.8 m, 0.5 kg) with driven disc
    wheels (r 0.3 m, 0.5 kg); the ground is flat up to x = 4 m, then a ramp
    rises at 15 deg (paper Fig. 10). Climb onto the ramp and stop with the base
    at the goal x, 6-10 m, both wheels on the ramp.""",
        [("rear_hip", "30 N m"), ("rear_axle", "10 N m"), ("front_hip", "30 N m"),
         ("front_axle", "10 N m")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the base centre x |
    | 1 | base_height | m | base centre height above the terrain under it |
    | 2 | base_vx | m/s | base centre velocity, x |
    | 3 | base_vy | m/s | base centre velocity, y |
    | 4-13 | sin_/cos_ of base, rear_leg, rear_wheel, front_leg, front_wheel | - | link angles |
    | 14-18 | omega_ of the same links | rad/s | link angular velocities |
    | 19 | contact_rear | - | 1 if the rear wheel touches the terrain |
    | 20 | normal_rear | weight | normal force on the rear wheel |
    | 21 | contact_front | - | 1 if the front wheel touches the terrain |
    | 22 | normal_front | weight | normal force on the front wheel |
    | 23-27 | terrain_-0.5, terrain_+0.5, terrain_+1.0, terrain_+1.5, terrain_+2.0 | m | terrain height 0.5 m behind and 0.5-2 m ahead of the base centre's x, minus that under it |
""",
        "",
        "The goal x is uniform in 6-10 m (on the ramp).",
        "the base tilted more than 60 deg (a fall), the base or a leg touching the terrain, ",
        TASKS["WheeledBicycle"], "rear@seg0,front@seg0", "(x of the base centre, m)",
    )
    __doc__ = __doc__.replace("## Episode End",
                              "Success needs the base within 10 cm of the goal and both wheels in contact "
                              "with the ramp.\n\n"
                              "    ## Episode End", 1)


class ArticulatedUGVEnv(TrackLegEnv):
    task = TASKS["ArticulatedUGV"]
    __doc__ = _doc(
        """An articulated UGV (paper Fig. 11): a base rod (1 m, 1 kg) with the back
    wheel BW1 at its rear; a front leg of thigh (0.6 m, 0.3 kg, hip at the
    base's front) and shank (0.6 m, 0.3 kg) with wheel FW1 on the knee axle and
    FW2 at the shank tip; every wheel r 0.2 m, 0.5 kg, driven. The ground steps
    up 0.3 m at x = 2 m. Climb the step: FW1 and FW2 on the upper level (BW1
    may stay below).""",
        [("BW1_axle", "10 N m"), ("hip", "30 N m"), ("FW1_axle", "10 N m"), ("knee", "30 N m"),
         ("FW2_axle", "10 N m")],
        """    | index | name | unit | description |
    |---|---|---|---|
    | 0 | goal_x | m | goal x minus the FW2 axle x |
    | 1 | goal_y | m | goal y minus the FW2 axle y |
    | 2 | base_height | m | base centre height above the terrain under it |
    | 3 | base_vx | m/s | base centre velocity, x |
    | 4 | base_vy | m/s | base centre velocity, y |
    | 5-16 | sin_/cos_ of base, BW1_wheel, thigh, FW1_wheel, shank, FW2_wheel | - | link angles |
    | 17-22 | omega_ of the same links | rad/s | link angular velocities |
    | 23-28 | contact_/normal_ of BW1, FW1, FW2 | -, weight | contact flags and normal forces |
    | 29-33 | terrain_-0.5, terrain_+0.5, terrain_+1.0, terrain_+1.5, terrain_+2.0 | m | terrain height 0.5 m behind and 0.5-2 m ahead of the base centre's x, minus that under it |
""",
        " of FW2's axle to the goal point, minus FW1's axle height below the upper level",
        "BW1 and FW2 on the lower ground, FW1 in the air (hip 45 deg), FW2's axle "
        "0.65 m before the step face. The goal: a point for FW2's axle on the upper level, "
        "0.5-1.0 m past the step edge (it shapes the progress reward; success "
        "is FW1 and FW2 in contact with the upper level, at rest).",
        "the base tilted more than 75 deg (a fall), the base, thigh or shank touching the terrain, ",
        TASKS["ArticulatedUGV"], "BW1@seg0,FW2@seg0", "(x, y of FW2's axle, m)",
    )
    __doc__ = __doc__.replace("## Episode End",
                              "Success needs FW1 and FW2 in contact with the upper level (``seg2``).\n\n"
                              "    ## Episode End", 1)
