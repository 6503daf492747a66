"""Builders and records of the catalog robots (numbers of ``shared/design/robots-and-tasks.md``).

Each builder takes the robot's named parameters as keyword arguments and returns
``(RobotSpec, default_q)``: the spec and the body coordinates of a rest pose in
the default contact mode (contact coordinates and heights are completed by
projection onto the constraints).

The end of the file holds the seven :class:`~trackleg_gym.robots.registry.RobotEntry`
records (builder, URDF asset, env, planner task, expert goal task), from
which :data:`BUILDERS`, :data:`PARAMETER_RULES` and every other layer's
per-robot table are generated.
"""

from __future__ import annotations

import functools
import inspect
import math
import numbers
from collections.abc import Callable, Mapping

from ..model.spec import TRACK_MODELS, EllipseShape, Joint, Link, RobotSpec, Rod, Wheel
from ..model.urdf import MAX_MAGNITUDE, MIN_POSITIVE
from ..terrain import ramp, step
from .registry import ROBOTS, EnvEntry, ExpertEntry, PlannerEntry, RegistryView, RobotEntry, register_robot

__all__ = ["BUILDERS", "PARAMETER_RULES", "check_parameter"]

# --------------------------------------------------------------------- parameter rules
# The rules of the URDF reader (model/urdf.py) for the numbers the builders turn
# into a spec, checked before anything is built: a zero or negative effort limit
# would silently remove an actuator, a negative length mirror a body, a NaN
# angle end in a singular projection. (low, high, low_open, high_open, unit)
_LENGTH = (0.0, math.inf, True, True, "m")
_MASS = (0.0, math.inf, True, True, "kg")
_LIMIT = (0.0, math.inf, True, True, "N m; the actuator's |effort| bound")
_COORD = (-900.0, 900.0, False, False, "m, within the terrain's +-1000 m extent")
_RULES: dict[str, tuple[float, float, bool, bool, str]] = {
    **{k: _LENGTH for k in ("wheel_radius", "semi_major", "base_length", "leg_length", "rod_length",
                            "thigh_length", "shank_length", "step_height")},
    **{k: _MASS for k in ("wheel_mass", "mass", "rod_mass", "base_mass", "leg_mass", "ellipse_mass",
                          "thigh_mass", "shank_mass")},
    "track_inertia": (0.0, math.inf, True, True, "kg, I_2 of eq. 14"),
    **{k: _LIMIT for k in ("torque_limit", "hip_limit", "ellipse_joint_limit", "axle_limit", "joint_limit")},
    "drive_limit": (0.0, math.inf, True, True, "N; the track drive's |force| bound"),
    "eccentricity": (0.0, 1.0, False, True, "dimensionless"),
    "ramp_angle_deg": (0.0, 90.0, True, True, "deg"),
    "splay_deg": (-90.0, 90.0, True, True, "deg, the legs' splay from vertical"),
    "hip_deg": (0.0, 90.0, False, False, "deg, the thigh's rise above the base"),
    "start_arc": _COORD,
    "ramp_x": _COORD,
    "step_x": _COORD,
}
"""The shared parameter rules (a robot's record may add its own)."""


class _Rules(Mapping):
    """The shared rules, then each record's own (a record's rule wins for its robot)."""

    def _merged(self) -> dict:
        out = dict(_RULES)
        for e in ROBOTS.values():
            for k, v in e.parameter_rules.items():
                out.setdefault(k, tuple(v))
        return out

    def __getitem__(self, k):
        return self._merged()[k]

    def __iter__(self):
        return iter(self._merged())

    def __len__(self):
        return len(self._merged())


def _rule(robot: str, name: str):
    entry = ROBOTS.get(robot)
    if entry is not None and name in entry.parameter_rules:
        return tuple(entry.parameter_rules[name])
    return _RULES.get(name)


def _need(rule) -> str:
    lo, hi, lo_open, hi_open, unit = rule
    if hi == math.inf:
        txt = f"a finite number {'>' if lo_open else '>='} {lo:g}"
    else:
        txt = f"a number with {lo:g} {'<' if lo_open else '<='} value {'<' if hi_open else '<='} {hi:g}"
    return f"{txt} ({unit})"


def check_parameter(robot: str, name: str, value):
    """``value`` as the builder takes it, or ValueError/TypeError naming the
    parameter, the value and what is accepted."""
    if name == "track_model":
        if value not in TRACK_MODELS:
            raise ValueError(f"robot {robot!r}: track_model={value!r} is not accepted; use one of {TRACK_MODELS}")
        return value
    rule = _rule(robot, name)
    if rule is None:
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        kind = "complex number" if isinstance(value, numbers.Complex) else type(value).__name__
        raise TypeError(f"robot {robot!r}: {name}={value!r} is a {kind}, not accepted; need {_need(rule)}")
    v = float(value)
    lo, hi, lo_open, hi_open, _ = rule
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ValueError(f"robot {robot!r}: {name}={value!r} is not accepted; need {_need(rule)}")
    if abs(v) > MAX_MAGNITUDE or (lo == 0.0 and lo_open and v < MIN_POSITIVE):  # the URDF reader's range
        raise ValueError(f"robot {robot!r}: {name}={value!r} is out of range: need "
                         f"{MIN_POSITIVE:g} <= {name} <= {MAX_MAGNITUDE:g}" if lo_open else
                         f"robot {robot!r}: {name}={value!r} is out of range: need |{name}| <= {MAX_MAGNITUDE:g}")
    return v


def _checked(builder: Callable, robot: str) -> Callable:
    """The builder with every keyword argument checked by :func:`check_parameter` first."""
    sig = inspect.signature(builder)

    @functools.wraps(builder)
    def wrapped(**kw):
        unknown = [k for k in kw if k not in sig.parameters]
        if unknown:
            raise ValueError(f"robot {robot!r}: unknown parameter(s) {unknown}; "
                             f"accepted: {list(sig.parameters)}")
        return builder(**{k: check_parameter(robot, k, v) for k, v in kw.items()})

    return wrapped


_FLAT = ((-1.0, 0.0), (1.0, 0.0))


def _disc(m: float, r: float) -> float:
    return 0.5 * m * r * r


def _rod(m: float, L: float) -> float:
    return m * L * L / 12.0


def _ell(m: float, a: float, b: float) -> float:
    return m * (a * a + b * b) / 4.0


def _b(a: float, e: float) -> float:
    if not (0.0 <= e < 1.0):
        raise ValueError(f"eccentricity {e!r} is not accepted: need 0 <= e < 1")
    return a * math.sqrt(1.0 - e * e)


def wheel_ramp(wheel_radius=0.25, wheel_mass=1.0, ramp_angle_deg=20.0, torque_limit=5.0,
               start_arc=0.5, track_model="paper"):
    r = wheel_radius
    terr = ramp(ramp_angle_deg).points
    a = math.radians(ramp_angle_deg)
    p = (start_arc * math.cos(a), start_arc * math.sin(a))
    c = (p[0] - r * math.sin(a), p[1] + r * math.cos(a))
    spec = RobotSpec(
        name="wheel_ramp",
        links=(Link("wheel", wheel_mass, _disc(wheel_mass, r)),),
        wheels=(Wheel("wheel", "wheel", r),),
        base="wheel",
        base_torque_limit=torque_limit,
        terrain=terr,
        default_mode=(("wheel", "seg1"),),
        parameters=tuple(dict(wheel_radius=r, wheel_mass=wheel_mass, ramp_angle_deg=ramp_angle_deg,
                              torque_limit=torque_limit, start_arc=start_arc).items()),
    )
    return spec, {"x": c[0], "y": c[1]}


def rolling_ellipse(semi_major=0.5, eccentricity=0.7, mass=1.0, torque_limit=5.0, track_model="paper"):
    a, b = semi_major, _b(semi_major, eccentricity)
    spec = RobotSpec(
        name="rolling_ellipse",
        links=(Link("ellipse", mass, _ell(mass, a, b)),),
        ellipses=(EllipseShape("ellipse", "ellipse", a, b),),
        base="ellipse",
        base_torque_limit=torque_limit,
        terrain=_FLAT,
        default_mode=(("ellipse", "seg0"),),
        parameters=tuple(dict(semi_major=a, eccentricity=eccentricity, mass=mass,
                              torque_limit=torque_limit).items()),
    )
    return spec, {"y": b}


def _tracked_ellipse_parts(a, b, mass, track_inertia, drive_limit):
    link = Link("ellipse", mass, _ell(mass, a, b))
    shape = EllipseShape("ellipse", "ellipse", a, b, tracked=True, track_inertia=track_inertia,
                         drive_limit=drive_limit)
    return link, shape


def tracked_ellipse(semi_major=0.5, eccentricity=0.7, mass=1.0, track_inertia=0.2, drive_limit=10.0,
                    track_model="paper"):
    a, b = semi_major, _b(semi_major, eccentricity)
    link, shape = _tracked_ellipse_parts(a, b, mass, track_inertia, drive_limit)
    spec = RobotSpec(
        name="tracked_ellipse",
        links=(link,),
        ellipses=(shape,),
        base="ellipse",
        track_model=track_model,
        terrain=_FLAT,
        default_mode=(("ellipse", "seg0"),),
        parameters=tuple(dict(semi_major=a, eccentricity=eccentricity, mass=mass,
                              track_inertia=track_inertia, drive_limit=drive_limit).items()),
    )
    return spec, {"y": b}


def tracked_double_pendulum(semi_major=0.5, eccentricity=0.7, mass=1.0, track_inertia=0.2,
                            drive_limit=10.0, rod_length=0.5, rod_mass=0.5, track_model="paper"):
    a, b = semi_major, _b(semi_major, eccentricity)
    link, shape = _tracked_ellipse_parts(a, b, mass, track_inertia, drive_limit)
    L, m = rod_length, rod_mass
    rods = (Link("rod1", m, _rod(m, L), (L / 2, 0.0)), Link("rod2", m, _rod(m, L), (L / 2, 0.0)))
    spec = RobotSpec(
        name="tracked_double_pendulum",
        links=(link,) + rods,
        joints=(
            Joint("pivot1", "ellipse", "rod1", (0.0, 0.0), math.pi / 2),
            Joint("pivot2", "rod1", "rod2", (L, 0.0), 0.0),
        ),
        ellipses=(shape,),
        rods=(Rod("rod1", (0.0, 0.0), (L, 0.0)), Rod("rod2", (0.0, 0.0), (L, 0.0))),
        base="ellipse",
        track_model=track_model,
        terrain=_FLAT,
        default_mode=(("ellipse", "seg0"),),
        parameters=tuple(dict(semi_major=a, eccentricity=eccentricity, mass=mass,
                              track_inertia=track_inertia, drive_limit=drive_limit,
                              rod_length=L, rod_mass=m).items()),
    )
    return spec, {"y": b}


def tracked_bicycle(base_length=2.0, base_mass=1.0, leg_length=1.4, leg_mass=0.5, semi_major=0.75,
                    eccentricity=0.9, ellipse_mass=1.0, track_inertia=0.2, hip_limit=30.0,
                    ellipse_joint_limit=10.0, drive_limit=10.0, splay_deg=60.0, track_model="paper"):
    a, b = semi_major, _b(semi_major, eccentricity)
    Lb, Ll = base_length, leg_length
    links = [Link("base", base_mass, _rod(base_mass, Lb))]
    joints, ellipses, rods = [], [], [Rod("base", (-Lb / 2, 0.0), (Lb / 2, 0.0))]
    q0 = {}
    sp = math.radians(splay_deg)
    for side, hx, sgn in (("rear", -Lb / 2, -1.0), ("front", Lb / 2, 1.0)):
        links.append(Link(f"{side}_leg", leg_mass, _rod(leg_mass, Ll), (Ll / 2, 0.0)))
        links.append(Link(f"{side}_ellipse", ellipse_mass, _ell(ellipse_mass, a, b)))
        joints.append(Joint(f"{side}_hip", "base", f"{side}_leg", (hx, 0.0), -math.pi / 2,
                            actuated=True, effort_limit=hip_limit))
        joints.append(Joint(f"{side}_ellipse_joint", f"{side}_leg", f"{side}_ellipse", (Ll, 0.0),
                            math.pi / 2, actuated=True, effort_limit=ellipse_joint_limit))
        ellipses.append(EllipseShape(side, f"{side}_ellipse", a, b, tracked=True,
                                     track_inertia=track_inertia, drive_limit=drive_limit))
        rods.append(Rod(f"{side}_leg", (0.0, 0.0), (Ll, 0.0)))
        q0[f"{side}_hip"] = sgn * sp
        q0[f"{side}_ellipse_joint"] = -sgn * sp
    q0["y"] = b + Ll * math.cos(sp)
    spec = RobotSpec(
        name="tracked_bicycle",
        links=tuple(links),
        joints=tuple(joints),
        ellipses=tuple(ellipses),
        rods=tuple(rods),
        base="base",
        track_model=track_model,
        terrain=_FLAT,
        default_mode=(("rear", "seg0"), ("front", "seg0")),
        parameters=tuple(dict(base_length=Lb, base_mass=base_mass, leg_length=Ll, leg_mass=leg_mass,
                              semi_major=a, eccentricity=eccentricity, ellipse_mass=ellipse_mass,
                              track_inertia=track_inertia, hip_limit=hip_limit,
                              ellipse_joint_limit=ellipse_joint_limit, drive_limit=drive_limit,
                              splay_deg=splay_deg).items()),
    )
    return spec, q0


def wheeled_bicycle(base_length=1.5, base_mass=1.0, leg_length=0.8, leg_mass=0.5, wheel_radius=0.3,
                    wheel_mass=0.5, hip_limit=30.0, axle_limit=10.0, ramp_x=4.0, ramp_angle_deg=15.0,
                    track_model="paper"):
    Lb, Ll, r = base_length, leg_length, wheel_radius
    links = [Link("base", base_mass, _rod(base_mass, Lb))]
    joints, wheels, rods = [], [], [Rod("base", (-Lb / 2, 0.0), (Lb / 2, 0.0))]
    for side, hx in (("rear", -Lb / 2), ("front", Lb / 2)):
        links.append(Link(f"{side}_leg", leg_mass, _rod(leg_mass, Ll), (Ll / 2, 0.0)))
        links.append(Link(f"{side}_wheel", wheel_mass, _disc(wheel_mass, r)))
        joints.append(Joint(f"{side}_hip", "base", f"{side}_leg", (hx, 0.0), -math.pi / 2,
                            actuated=True, effort_limit=hip_limit))
        joints.append(Joint(f"{side}_axle", f"{side}_leg", f"{side}_wheel", (Ll, 0.0), 0.0,
                            actuated=True, effort_limit=axle_limit))
        wheels.append(Wheel(side, f"{side}_wheel", r))
        rods.append(Rod(f"{side}_leg", (0.0, 0.0), (Ll, 0.0)))
    spec = RobotSpec(
        name="wheeled_bicycle",
        links=tuple(links),
        joints=tuple(joints),
        wheels=tuple(wheels),
        rods=tuple(rods),
        base="base",
        terrain=ramp(ramp_angle_deg, foot_x=ramp_x).points,
        default_mode=(("rear", "seg0"), ("front", "seg0")),
        parameters=tuple(dict(base_length=Lb, base_mass=base_mass, leg_length=Ll, leg_mass=leg_mass,
                              wheel_radius=r, wheel_mass=wheel_mass, hip_limit=hip_limit,
                              axle_limit=axle_limit, ramp_x=ramp_x,
                              ramp_angle_deg=ramp_angle_deg).items()),
    )
    return spec, {"y": r + Ll}


def articulated_ugv(base_length=1.0, base_mass=1.0, thigh_length=0.6, thigh_mass=0.3,
                    shank_length=0.6, shank_mass=0.3, wheel_radius=0.2, wheel_mass=0.5,
                    joint_limit=30.0, axle_limit=10.0, step_x=2.0, step_height=0.3,
                    hip_deg=45.0, track_model="paper"):
    Lb, Lt, Ls, r = base_length, thigh_length, shank_length, wheel_radius
    links = [
        Link("base", base_mass, _rod(base_mass, Lb)),
        Link("BW1_wheel", wheel_mass, _disc(wheel_mass, r)),
        Link("thigh", thigh_mass, _rod(thigh_mass, Lt), (Lt / 2, 0.0)),
        Link("FW1_wheel", wheel_mass, _disc(wheel_mass, r)),
        Link("shank", shank_mass, _rod(shank_mass, Ls), (Ls / 2, 0.0)),
        Link("FW2_wheel", wheel_mass, _disc(wheel_mass, r)),
    ]
    joints = (
        Joint("BW1_axle", "base", "BW1_wheel", (-Lb / 2, 0.0), 0.0, True, axle_limit),
        Joint("hip", "base", "thigh", (Lb / 2, 0.0), 0.0, True, joint_limit),
        Joint("FW1_axle", "thigh", "FW1_wheel", (Lt, 0.0), 0.0, True, axle_limit),
        Joint("knee", "thigh", "shank", (Lt, 0.0), 0.0, True, joint_limit),
        Joint("FW2_axle", "shank", "FW2_wheel", (Ls, 0.0), 0.0, True, axle_limit),
    )
    wheels = (Wheel("BW1", "BW1_wheel", r), Wheel("FW1", "FW1_wheel", r), Wheel("FW2", "FW2_wheel", r))
    rods = (Rod("base", (-Lb / 2, 0.0), (Lb / 2, 0.0)), Rod("thigh", (0.0, 0.0), (Lt, 0.0)),
            Rod("shank", (0.0, 0.0), (Ls, 0.0)))
    h = math.radians(hip_deg)
    knee_y = Lt * math.sin(h)
    shank_abs = -math.asin(min(1.0, knee_y / Ls))
    spec = RobotSpec(
        name="articulated_ugv",
        links=tuple(links),
        joints=joints,
        wheels=wheels,
        rods=rods,
        base="base",
        terrain=step(step_height, step_x).points,
        default_mode=(("BW1", "seg0"), ("FW2", "seg0")),
        parameters=tuple(dict(base_length=Lb, base_mass=base_mass, thigh_length=Lt,
                              thigh_mass=thigh_mass, shank_length=Ls, shank_mass=shank_mass,
                              wheel_radius=r, wheel_mass=wheel_mass, joint_limit=joint_limit,
                              axle_limit=axle_limit, step_x=step_x, step_height=step_height,
                              hip_deg=hip_deg).items()),
    )
    return spec, {"y": r, "hip": h, "knee": shank_abs - h}


# ----------------------------------------------------------------------------- the records
# One record per robot (robots/registry.py): its builder and URDF, env, planner
# task (Table I row) and expert goal task, side by side. Every per-robot table
# of the package is generated from these.
_REACH = ("distance", "horizon", "nodes", "mu")
for _entry in (
    RobotEntry(
        "wheel_ramp", wheel_ramp, "wheel_ramp.urdf",
        env=EnvEntry("WheelRamp", "WheelRampTask", 200, description=(
            "A disc wheel (r 0.25 m, 1 kg) on a ramp rising at 20 deg, driven by a torque on its angle "
            "(paper Sec. II-B, Fig. 3-4). Roll up the ramp and stop at the goal distance, 1-4 m further up.")),
        planner=PlannerEntry("_wheel_ramp", _REACH),
        expert=ExpertEntry("_build_wheel_ramp", "_ramp_distance", (3.0, 3.0, 1.5), 41),
    ),
    RobotEntry(
        "rolling_ellipse", rolling_ellipse, "rolling_ellipse.urdf",
        env=EnvEntry("RollingEllipse", "RollingEllipseTask", 200, description=(
            "A rolling ellipse (a 0.5 m, e 0.7, 1 kg) on flat ground, driven by a torque on its angle "
            "(paper Sec. II-C, Fig. 5). Roll to the goal x, 1-5 m, and stop there.")),
        planner=None,  # no fixed planner task (the expert builds its tasks from the env's goals)
        expert=ExpertEntry("_build_x_goal", "_x_distance", (4.0, 3.0, 2.0), 51),
    ),
    RobotEntry(
        "tracked_ellipse", tracked_ellipse, "tracked_ellipse.urdf",
        env=EnvEntry("TrackedEllipse", "TrackedEllipseTask", 200, description=(
            "A tracked ellipse (a 0.5 m, e 0.7, 1 kg, track inertia 0.2 kg) on flat ground, driven only by "
            "its track: the drive ``u`` acts on the track circulation ``s`` and ``-u`` on the body angle "
            "(paper Sec. II-D, eq. 14-18, Fig. 6-7), so the body counter-rotates as the track accelerates. "
            "Drive to the goal x, 2-10 m, and stop there. Coordinates ``[beta, y, theta, s]``, centre "
            "``x = beta - s``.")),
        planner=PlannerEntry("_tracked_ellipse", _REACH, table1=1),
        # mpc_min_horizon 1 s: under action noise 0.02 the expert at 0.3 s reached
        # 5 of 10 tuning seeds (90000-90009), at 1 s 10 of 10
        expert=ExpertEntry("_build_x_goal", "_x_distance", (5.0, 7.0, 2.5), 61, mpc_min_horizon=1.0),
    ),
    RobotEntry(
        "tracked_double_pendulum", tracked_double_pendulum, "tracked_double_pendulum.urdf",
        env=EnvEntry("TrackedDoublePendulum", "TrackedDoublePendulumTask", 200, description=(
            "The tracked ellipse carrying a passive double pendulum: rod 1 (0.5 m, 0.5 kg) pivots at the "
            "ellipse centre, rod 2 at rod 1's tip (paper Fig. 8). Only the track is driven. Reach the goal "
            "x, 1-3 m, with both rods upright (an inverted double pendulum on a tracked cart).")),
        planner=PlannerEntry("_tracked_double_pendulum", _REACH, table1=2),
        # (before the LQR hold, mpc_nodes was 51: balancing the rods at rest on 31
        # nodes, 0.15 s apart, the re-planned hold left them swaying past the
        # episode's end in 3 of 4 rollouts, seeds 10000-10003, at 51 in 1 of 4)
        # mpc_min_horizon 1 s: the rods come to rest balanced only on a long
        # re-plan (training.mpc.MPCSettings.min_horizon)
        # mpc_hold_controller "lqr": disturbed (action noise 0.02 during the
        # motion only), the re-planned hold rocked the rods at +-1 rad/s to the
        # episode's end (10 % of tuning seeds 90000-90019 at rest); with the
        # reference's LQR in the hold 20/20, also with the noise throughout
        # mpc_nodes 31 and mpc_warm_mu_strategy "adaptive" (with the LQR hold the
        # re-plans no longer balance the rods at rest): tuning seeds 90000-90019
        # 20/20 noise-free and 20/20 under noise 0.02, 29.1 ms median re-plan
        # (51 nodes, monotone: 20/20, 44.6 ms, same session); 21 nodes 15/20 under noise
        # mpc_warm_tol 1e-6: 2 instead of 3 IPOPT iterations on about half of the warm
        # re-plans, 1.2x on 40 recorded windows (tuning seeds 90010-90011, the same
        # windows re-solved 5 times each), first controls within 7e-8 of the 1e-8 ones
        expert=ExpertEntry("_build_double_pendulum", "_x_distance", (5.0, 2.0, 3.0), 51, mpc_nodes=31,
                           mpc_min_horizon=1.0, mpc_hold_controller="lqr", mpc_warm_mu_strategy="adaptive",
                           mpc_warm_tol=1e-6),
    ),
    RobotEntry(
        "tracked_bicycle", tracked_bicycle, "tracked_bicycle.urdf",
        env=EnvEntry("TrackedBicycle", "TrackedBicycleTask", 400, description=(
            "A base rod (2 m, 1 kg) on two legs (1.4 m, 0.5 kg, hips at the base's ends) that each end in a "
            "tracked ellipse (a 0.75 m, e 0.9, 1 kg, track inertia 0.2 kg) on a revolute joint (paper "
            "Fig. 9). Move the base to the goal x, 3-10 m, and height, 0.2-0.6 m above its start, and keep "
            "it level.")),
        planner=PlannerEntry("_tracked_bicycle", ("distance", "lift", "horizon", "nodes", "mu"), table1=3),
        # track_min_horizon 0.5 s: straight legs hold the base up at no effort, so
        # a minimum-effort window that recedes past the reference's end (2 s)
        # keeps putting the final lowering off (the expert ended 0.10-0.47 m high
        # in 8 of 8 rollouts); a window shrinking to 0.5 s lowers in time (8 of 8)
        expert=ExpertEntry("_build_tracked_bicycle", "_x_distance", (10.0, 10.0, 5.0), 61, 0.2, 2.0,
                           track_min_horizon=0.5, mpc_nodes=61),
    ),
    RobotEntry(
        "wheeled_bicycle", wheeled_bicycle, "wheeled_bicycle.urdf",
        env=EnvEntry("WheeledBicycle", "WheeledBicycleTask", 400, description=(
            "A base rod (1.5 m, 1 kg) on two legs (0.8 m, 0.5 kg) with driven disc wheels (r 0.3 m, "
            "0.5 kg); the ground is flat up to x = 4 m, then a ramp rises at 15 deg (paper Fig. 10). Climb "
            "onto the ramp and stop with the base at the goal x, 6-10 m, both wheels on the ramp.")),
        planner=PlannerEntry("_wheeled_bicycle", _REACH, table1=4),
        # mpc_nodes 31 (was 61, the plan's): tuning seeds 90000-90009 10/10 at 31, 41
        # and 61 nodes, 0 failed re-plans each, 56.1 / 73.6 / 106.4 ms median re-plan
        # (one session), tracking RMS 0.107 / 0.102 / 0.088 m; the adaptive barrier
        # at 31 nodes 57.8 ms (no gain)
        expert=ExpertEntry("_build_wheeled_bicycle", "_x_distance", (10.0, 10.0, 7.0), 61, 0.2, 2.0,
                           mpc_nodes=31),
    ),
    RobotEntry(
        "articulated_ugv", articulated_ugv, "articulated_ugv.urdf",
        env=EnvEntry("ArticulatedUGV", "ArticulatedUGVTask", 400, description=(
            "An articulated UGV (paper Fig. 11): a base rod (1 m, 1 kg) with the back wheel BW1 at its rear; "
            "a front leg of thigh (0.6 m, 0.3 kg, hip at the base's front) and shank (0.6 m, 0.3 kg) with "
            "wheel FW1 on the knee axle and FW2 at the shank tip; every wheel r 0.2 m, 0.5 kg, driven. The "
            "ground steps up 0.3 m at x = 2 m. Climb the step: FW1 and FW2 on the upper level (BW1 may stay "
            "below).")),
        planner=PlannerEntry("_articulated_ugv", ("ahead", "horizon", "nodes", "mu"), table1=5),
        # the env's goal is FW2's axle 0.5-1 m past the step edge: the climb, not
        # the distance, sets the time (Table I: 4 s for its two phases, + 2 s)
        # mpc_mumps_scaling: without MUMPS's scaling the UGV's warm re-plans
        # failed 44 of 355 times (infeasible, iteration limit) and 1 of 3
        # held-out episodes fell (seeds 100000-100002); with it 0 of 388, 3/3
        # mpc_nodes 31 (was 71, the plan's): once the first re-plan in a new
        # mode started from the last plan's phase of that mode (80518a3), 31
        # nodes gave 15/15 tuning episodes (seeds 90000-90014), 30 of 2050
        # re-plans failed, 163-181 ms median; 71 nodes 369-506 ms (before
        # 80518a3, 31 nodes failed 34 of 420 re-plans)
        # mpc_warm_mu_strategy "adaptive": on 20 recorded UGV windows
        # (bench_expert.py --envs ArticulatedUGV --seed 200000 --solvers
        # ipopt,ipopt-monotone) 60.6 against 160.2 ms median, the same
        # objectives within 4e-9; tuning seeds 90000-90009: 10/10, 11 of 1360
        # re-plans failed, 3 iterations median (monotone: 13), 86-98 ms
        expert=ExpertEntry("_build_articulated_ugv", "_x_distance", 6.0, 71, 0.2, 2.0, guess="_ugv_guess_of",
                           mpc_nodes=31, mpc_mumps_scaling=True, mpc_warm_mu_strategy="adaptive"),
    ),
):
    register_robot(_entry)
del _entry

BUILDERS: Mapping[str, Callable] = RegistryView(lambda e: e.name, lambda e: _checked(e.builder, e.name))
"""name -> the checked builder of every registered robot (generated from the records)."""

PARAMETER_RULES: Mapping[str, tuple[float, float, bool, bool, str]] = _Rules()
"""Accepted range of every numeric catalog parameter: ``(low, high,
low_open, high_open, unit)``; NaN and inf are never accepted. The shared table
and the records' own ``parameter_rules``."""
