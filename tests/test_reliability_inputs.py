"""Validation at every boundary (issue 16, items 2, 3 and 9 of the report):
robot parameters in ``robots.load`` and ``tasks.get`` by the URDF reader's
rules, ``nodes`` an integer within the memory bound, NaN/inf refused, and
error messages that give no unsafe advice."""

from __future__ import annotations

import math

import pytest

from planners import solve, tasks
from trackleg_gym import robots
from trackleg_gym.robots.catalog import PARAMETER_RULES

NAN, INF = float("nan"), float("inf")

LIMITS = [("tracked_ellipse", "drive_limit"), ("wheel_ramp", "torque_limit"),
          ("tracked_bicycle", "hip_limit"), ("tracked_bicycle", "ellipse_joint_limit"),
          ("wheeled_bicycle", "axle_limit"), ("articulated_ugv", "joint_limit"),
          ("articulated_ugv", "axle_limit")]


@pytest.mark.parametrize("robot, name", LIMITS)
@pytest.mark.parametrize("value", [0.0, -1.0, NAN, INF])
def test_bad_effort_limits_are_refused_not_dropped(robot, name, value):
    """A zero/negative/NaN limit used to remove the actuator silently."""
    with pytest.raises(ValueError, match=rf"{name}={value!r}.*need a finite number > 0"):
        robots.load(robot, **{name: value})
    with pytest.raises(ValueError, match=name):
        tasks.get(robot if robot != "wheel_ramp" else "wheel_ramp", **{name: value})


@pytest.mark.parametrize("robot, name", LIMITS)
def test_good_limits_keep_every_actuator(robot, name):
    r0, r1 = robots.load(robot), robots.load(robot, **{name: 3.0})
    assert r1.actuators == r0.actuators and len(r1.actuators) > 0


@pytest.mark.parametrize("robot, name", [("tracked_bicycle", "base_length"), ("tracked_bicycle", "leg_length"),
                                         ("tracked_double_pendulum", "rod_length"),
                                         ("articulated_ugv", "shank_length"), ("wheel_ramp", "wheel_radius"),
                                         ("tracked_ellipse", "mass"), ("tracked_ellipse", "track_inertia")])
@pytest.mark.parametrize("value", [-0.5, 0.0, NAN])
def test_negative_lengths_and_masses_are_refused(robot, name, value):
    with pytest.raises(ValueError, match=rf"robot {robot!r}: {name}="):
        robots.load(robot, **{name: value})


@pytest.mark.parametrize("robot, name", [("tracked_bicycle", "splay_deg"), ("articulated_ugv", "hip_deg"),
                                         ("wheel_ramp", "start_arc"), ("wheel_ramp", "ramp_angle_deg")])
@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_nan_angles_are_refused_before_the_projection(robot, name, value):
    with pytest.raises(ValueError, match=name):
        robots.load(robot, **{name: value})


@pytest.mark.parametrize("value", ["abc", "1.0", 1 + 2j, True, None, [1.0]])
def test_non_numbers_are_a_type_error_naming_the_value(value):
    with pytest.raises(TypeError, match=r"mass=.*need a finite number > 0 \(kg\)"):
        robots.load("tracked_ellipse", mass=value)


def test_every_numeric_parameter_has_a_rule_and_its_default_passes_it():
    import inspect

    from trackleg_gym.robots.catalog import BUILDERS, check_parameter

    for name, b in BUILDERS.items():
        for p in inspect.signature(b).parameters.values():
            if p.name == "track_model":
                continue
            assert p.name in PARAMETER_RULES, (name, p.name)
            assert check_parameter(name, p.name, p.default) == p.default


@pytest.mark.parametrize("kw, exc, needle", [
    (dict(distance=NAN), ValueError, "distance=nan"),
    (dict(distance=INF), ValueError, "distance=inf"),
    (dict(distance="abc"), TypeError, "distance='abc'"),
    (dict(horizon=0.0), ValueError, "horizon=0.0"),
    (dict(horizon=NAN), ValueError, "horizon=nan"),
    (dict(mu=-1.0), ValueError, "mu=-1.0"),
    (dict(nodes=2.7), TypeError, "nodes=2.7"),
    (dict(nodes=1), ValueError, "nodes=1"),
    (dict(nodes=True), TypeError, "nodes=True"),
])
def test_task_parameters(kw, exc, needle):
    with pytest.raises(exc, match=needle.replace("(", r"\(")):
        tasks.get("tracked_ellipse", **kw)


def test_nodes_bound_comes_from_memory(monkeypatch):
    t = tasks.get("tracked_ellipse")
    with pytest.raises(ValueError, match=r"nodes=100000 .* GB, over the budget"):
        solve(t, nodes=100000) if tasks.max_nodes(t.robot) < 100000 else solve(t, nodes=10**9)
    with pytest.raises(TypeError, match="nodes=2.7"):
        solve(t, nodes=2.7)
    monkeypatch.setenv("TRACKLEG_PLAN_MEMORY_GB", "1")
    small = tasks.max_nodes(t.robot)
    ugv = tasks.max_nodes(tasks.get("articulated_ugv").robot)
    # 1 GB: (1e9 - 250 MB) / (12 kB x 4^2) for the 4 coordinates of the tracked ellipse
    assert small == int((1e9 - 250e6) / (12e3 * 16))
    assert ugv < small / 10  # 14 coordinates: (14/4)^2 = 12x the memory per node
    with pytest.raises(ValueError, match=rf"need 2 <= nodes <= {small}"):
        tasks.get("tracked_ellipse", nodes=small + 1)
    assert tasks.get("tracked_ellipse", nodes=small).nodes == small  # the bound itself is accepted
    monkeypatch.setenv("TRACKLEG_PLAN_MEMORY_GB", "nan")
    with pytest.raises(ValueError, match="TRACKLEG_PLAN_MEMORY_GB"):
        tasks.max_nodes(t.robot)


def test_policy_file_messages_give_no_unsafe_advice(tmp_path):
    torch = pytest.importorskip("torch")
    from training.policy import load_policy

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file at all")
    pickled = tmp_path / "pickled.pt"
    torch.save({"f": math.sqrt}, pickled)
    for path, needle in ((garbage, "damaged or another format"), (pickled, "pickled objects (math.sqrt)")):
        with pytest.raises(ValueError) as ei:
            load_policy(path)
        msg = str(ei.value)
        assert str(path) in msg and needle in msg
        assert "weights_only" not in msg and "False" not in msg
        assert ei.value.__cause__ is None  # torch's text is not chained into the traceback either
