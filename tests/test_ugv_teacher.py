"""The ArticulatedUGV's expert plans are ones the simulator can follow.

A plan is followed only if what happens between its nodes is what the
simulator does too: no wheel in the air passes into the step, the wheels in
contact stay on the ground (the simulator's contacts are unilateral: they lift
off where the paper's bilateral ones pull), FW1 stays on the step, not on
its edge, and FW2 lifts only after FW1 has stood on the step with all three
wheels down for a while. The shipped plan library (the warm starts of every cold plan) is
checked plan by plan; one held-out-style start is planned and tracked by TVLQR
in the env to the env's success.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_gym import robots

ENV = "TrackLeg/ArticulatedUGV-v0"
MIN_NORMAL = 1.0  # N: the expert's least normal force of a contact in its mode
EDGE_MARGIN = 0.05  # m: FW1 on the step this far past its edge, or more
MAX_DEPTH = 5e-3  # m: between nodes, no body deeper into the terrain, no contact wheel off it
LOAD_TRANSFER = 0.3  # s: FW1 on the step and FW2 on the ground before FW2 lifts


def _depth_in_step(p, step_x: float, step_h: float) -> float:
    """How deep (m) point p lies inside the ground or the step (<= 0: outside)."""
    d = -p[1]
    if p[0] > step_x:
        d = max(d, min(step_h - p[1], p[0] - step_x))
    return d


def _between_nodes(robot, res, per_interval: int = 10) -> dict[str, float]:
    """The worst depth (m) into the terrain of each wheel in the air and each
    rod, and the worst gap (m, either sign) of each wheel in contact, over
    ``per_interval`` samples of every node interval of the plan's own
    interpolant."""
    p = robot.parameters
    r, sx, sh = p["wheel_radius"], p["step_x"], p["step_height"]
    worst: dict[str, float] = {}
    for k, md in enumerate(res.modes):
        touching = robot.mode(md).as_dict()
        tk = res.t[res.phase_slice(k)]
        ts = np.concatenate([np.linspace(a, b, per_interval, endpoint=False) for a, b in zip(tk[:-1], tk[1:])])
        ts = np.clip(ts, tk[0] + 1e-9, tk[-1] - 1e-9)
        for q in res.interpolate(ts).q:
            poses = robot.link_poses(q)
            for w in robot.wheels:
                g = robot.terrain.clearance(poses[w.link][0], r)[0]
                key, val = (f"{w.name} in contact", abs(g)) if w.name in touching else (f"{w.name} in the air", -g)
                worst[key] = max(worst.get(key, 0.0), val)
            for rod in robot.spec.rods:
                o, th = poses[rod.link]
                R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
                a, b = o + R @ np.asarray(rod.start), o + R @ np.asarray(rod.end)
                d = max(_depth_in_step(a + s * (b - a), sx, sh) for s in np.linspace(0.0, 1.0, 11))
                worst[f"rod {rod.link}"] = max(worst.get(f"rod {rod.link}", 0.0), d)
    return worst


def _normal_forces(robot, res) -> dict[str, float]:
    """The least normal force (N) of each (phase, contact) at the plan's nodes."""
    out = {}
    for k, md in enumerate(res.modes):
        dyn = robot.dynamics(md)
        lam = res.lam_phases[k]
        for cr in dyn.contact_rows:
            n = np.asarray(dyn.terrain.features[cr.feature].segment.normal_vec, float)
            out[f"phase {k} {cr.contact}"] = float(np.min(lam[:, list(cr.force_rows)] @ n))
    return out


def _fw1_on_step(robot, res) -> float:
    """The least x (m) of FW1's axle over the nodes of the phases with FW1 on the upper level."""
    xs = [robot.link_poses(res.q[i])["FW1_wheel"][0][0] for i in range(len(res.t))
          if "FW1@seg2" in str(res.modes[res.phase[i]])]
    return float(min(xs))


def _check_plan(robot, res) -> None:
    depth = _between_nodes(robot, res)
    assert max(depth.values()) < MAX_DEPTH, depth
    forces = _normal_forces(robot, res)
    assert min(forces.values()) > MIN_NORMAL - 1e-6, forces
    assert _fw1_on_step(robot, res) > robot.parameters["step_x"] + EDGE_MARGIN - 1e-6


def test_shipped_ugv_plans_are_followable():
    """Every plan of the shipped UGV library (a 71-node trapezoid plan's
    interpolant cut 4.9 cm into the step between nodes before; its contacts
    kept FW1 on the edge, and lifted FW2 the instant FW1 touched)."""
    from training.library import PlanLibrary, _from_arrays

    robot = robots.load("articulated_ugv")
    lib = PlanLibrary(ENV, robot, cache=None)
    assert len(lib) >= 8
    for _, _, modes, d in lib.entries:
        res = _from_arrays(d, robot)
        assert list(modes) == ["BW1@seg0,FW2@seg0", "BW1@seg0,FW1@seg2,FW2@seg0", "BW1@seg0,FW1@seg2",
                               "BW1@seg0,FW1@seg2,FW2@seg2"]
        _check_plan(robot, res)
        a, b = res.phase_times[1]
        assert b - a >= LOAD_TRANSFER - 1e-6  # all three wheels down before FW2 lifts


@pytest.mark.slow
def test_tvlqr_climbs_the_step_on_an_expert_plan():
    """A start the library was not built from (seed 12345): the expert's plan
    is followable and TVLQR tracks it in the env to the env's success (FW1
    and FW2 on the upper level, at rest). Before, TVLQR lost the robot at
    0.55-2.9 s on every held-out start."""
    from tracking_plans import planned_tracking

    from training.baselines import TVLQR

    t = planned_tracking(ENV, 12345)
    robot = t.core.robot
    _check_plan(robot, t.result)
    ctrl = TVLQR().bind(t.tenv, t.plan)
    obs, _ = t.tenv.reset(seed=12345, options={"reference": t.reference,
                                               "state": (t.start["q"], t.start["v"], t.start["mode"])})
    for _ in range(400):
        obs, _, term, trunc, info = t.tenv.step(ctrl.act(obs))
        if term or trunc:
            break
    assert info["is_success"], (info.get("failure"), t.tenv.unwrapped.state["mode"])
