"""URDF layer: the shipped catalog files load to the catalog's models, specs
round-trip through write/parse, a user's file loads to the hand-derived
Lagrangian, and each malformed file raises a ValueError that names the
element and what is accepted."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from trackleg_gym import robots
from trackleg_gym.model.robot import G
from trackleg_gym.model.urdf import load_urdf, parse_urdf, to_urdf_string, write_urdf

DOCS = Path(__file__).resolve().parents[1] / "docs" / "urdf.md"


def _same_model(a, b, seed: int = 0) -> None:
    """Same coordinates, actuators, limits, B, default state and M, h, A, bias."""
    assert a.coordinates == b.coordinates
    assert a.actuators == b.actuators
    np.testing.assert_array_equal(a.effort_limits, b.effort_limits)
    np.testing.assert_array_equal(a.B, b.B)
    np.testing.assert_array_equal(a.q_lower, b.q_lower)
    np.testing.assert_array_equal(a.q_upper, b.q_upper)
    assert a.parameters == b.parameters
    assert a.contacts == b.contacts
    assert a.terrain.points == b.terrain.points
    assert str(a.default_mode()) == str(b.default_mode())
    rng = np.random.default_rng(seed)
    q = rng.normal(size=a.nq)
    v = rng.normal(size=a.nq)
    for x, y in zip(a.dynamics().matrices(q, v), b.dynamics().matrices(q, v)):
        np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-13)
    for x, y in zip(a.default_state(), b.default_state()):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ catalog files
@pytest.mark.parametrize("name", robots.names())
def test_catalog_urdf_loads_to_catalog_model(name):
    path = robots.asset_path(name)
    assert path.is_file(), f"{path} missing: run scripts/gen_urdf_assets.py"
    spec, q0 = parse_urdf(path)
    ref_spec, ref_q0 = robots.build_spec(name)
    assert spec == ref_spec, f"{path} is stale: run scripts/gen_urdf_assets.py"
    assert q0 == ref_q0
    _same_model(robots.load_urdf(path), robots.load(name))


def test_track_model_override_on_load():
    path = robots.asset_path("tracked_ellipse")
    paper = robots.load_urdf(path)
    cons = robots.load_urdf(path, track_model="consistent")
    assert paper.spec.track_model == "paper" and cons.spec.track_model == "consistent"
    _same_model(cons, robots.load("tracked_ellipse", track_model="consistent"))
    # the two energies differ (paper eq. 14 uses beta_dot): the override is not a no-op
    q, v = np.array([0.0, 0.3, 0.2, 0.0]), np.array([0.1, 0.0, 0.5, 1.0])
    assert abs(paper.dynamics().energy(q, v) - cons.dynamics().energy(q, v)) > 1e-3
    with pytest.raises(ValueError, match="track_model 'bogus' is not accepted"):
        robots.load_urdf(path, track_model="bogus")


# ------------------------------------------------------------------- round trips
@pytest.mark.parametrize(
    "name, overrides",
    [
        (
            "tracked_bicycle",
            dict(semi_major=0.6, eccentricity=0.8, hip_limit=12.5, track_model="consistent"),
        ),
        ("articulated_ugv", dict(step_height=0.21, wheel_radius=0.17, hip_deg=40.0)),
    ],
)
def test_round_trip_with_overridden_parameters(tmp_path, name, overrides):
    spec, q0 = robots.build_spec(name, **overrides)
    path = write_urdf(spec, q0, tmp_path / f"{name}.urdf")
    spec2, q02 = parse_urdf(path)
    assert spec2 == spec and q02 == q0
    for k, v in overrides.items():
        if k != "track_model":
            assert spec2.params[k] == v
    _same_model(load_urdf(path), robots.load(name, **overrides), seed=1)


def test_round_trip_of_every_field(tmp_path):
    """Joint limits (two-sided, one-sided), passive joints with an effort bound,
    a passive track, one eccentric ellipse, rods and a polyline terrain."""
    spec, q0 = robots.build_spec("tracked_double_pendulum")
    j1, j2 = spec.joints
    ell = spec.ellipses[0]
    spec = dataclasses.replace(
        spec,
        joints=(
            dataclasses.replace(j1, lower=-1.0, upper=2.5, effort_limit=3.0),
            dataclasses.replace(j2, lower=None, upper=0.75, actuated=True, effort_limit=4.0),
        ),
        ellipses=(dataclasses.replace(ell, drive_limit=0.0),),
        terrain=((-2.0, 0.0), (0.5, 0.0), (1.5, 0.25), (3.0, 0.25)),
        default_mode=(("ellipse", "seg0"),),
        track_model="consistent",
        base_torque_limit=2.0,
    )
    text = to_urdf_string(spec, {**q0, "pivot1": 0.1})
    spec2, q02 = parse_urdf(text)
    assert spec2 == spec
    assert q02 == {**q0, "pivot1": 0.1}
    robot = load_urdf(write_urdf(spec, q0, tmp_path / "r.urdf"))
    assert robot.actuators == ["torque", "pivot2"]  # passive track: no drive
    np.testing.assert_array_equal(robot.effort_limits, [2.0, 4.0])
    i1, i2 = robot.index("pivot1"), robot.index("pivot2")
    assert (robot.q_lower[i1], robot.q_upper[i1]) == (-1.0, 2.5)
    assert (robot.q_lower[i2], robot.q_upper[i2]) == (-math.inf, 0.75)


def test_writer_rejects_actuated_joint_without_effort():
    spec, q0 = robots.build_spec("tracked_double_pendulum")
    j1 = dataclasses.replace(spec.joints[0], actuated=True, effort_limit=0.0)
    spec = dataclasses.replace(spec, joints=(j1, spec.joints[1]))
    with pytest.raises(ValueError, match="joint 'pivot1' is actuated with effort_limit 0.0"):
        to_urdf_string(spec, q0)


# ---------------------------------------------------------------- a user's file
M_BODY, L_COM, I_BODY = 2.0, 0.5, 0.04
M_WHEEL, R_WHEEL, I_WHEEL = 0.6, 0.2, 0.012

PENDULUM_ON_WHEEL = f"""<?xml version="1.0"?>
<robot name="pendulum_on_wheel">
  <link name="body">
    <inertial>
      <origin xyz="0 {L_COM} 0" rpy="0 0 0"/>
      <mass value="{M_BODY}"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="{I_BODY}"/>
    </inertial>
  </link>
  <link name="wheel">
    <inertial>
      <mass value="{M_WHEEL}"/>
      <inertia izz="{I_WHEEL}"/>
    </inertial>
    <visual><geometry><cylinder radius="{R_WHEEL}" length="0.05"/></geometry></visual>
  </link>
  <joint name="axle" type="continuous">
    <parent link="body"/>
    <child link="wheel"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="5" velocity="20"/>
  </joint>
  <transmission name="axle_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="axle"/>
    <actuator name="axle_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <trackleg version="1">
    <wheel name="wheel" link="wheel" radius="{R_WHEEL}"/>
    <rod link="body" start="0 0" end="0 {2 * L_COM}"/>
    <terrain><vertex x="-3" y="0"/><vertex x="3" y="0"/></terrain>
    <contact name="wheel" feature="seg0"/>
    <default_q name="y" value="0.3"/>
  </trackleg>
</robot>
"""


def test_user_pendulum_on_wheel_matches_hand_lagrangian(tmp_path):
    path = tmp_path / "pow.urdf"
    path.write_text(PENDULUM_ON_WHEEL)
    robot = robots.load_urdf(path)
    assert robot.coordinates == ["x", "y", "theta", "axle", "phi_wheel", "arc_wheel"]
    assert robot.actuators == ["axle"]
    np.testing.assert_array_equal(robot.effort_limits, [5.0])
    np.testing.assert_array_equal(robot.B[:, 0], [0, 0, 0, 1, 0, 0])
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, robot.nq)
    M, h, _, _, _ = robot.dynamics("flight").matrices(q, np.zeros(robot.nq))
    np.testing.assert_allclose(M, M.T, atol=1e-14)
    # T = 1/2 m_b |d/dt (x - l sin th, y + l cos th)|^2 + 1/2 I_b th'^2
    #   + 1/2 m_w (x'^2 + y'^2) + 1/2 I_w (th' + axle')^2 ;  V = g (m_b (y + l cos th) + m_w y)
    th, m, l = q[2], M_BODY + M_WHEEL, L_COM
    Mh = np.zeros((6, 6))
    Mh[0, 0] = Mh[1, 1] = m
    Mh[0, 2] = Mh[2, 0] = -M_BODY * l * math.cos(th)
    Mh[1, 2] = Mh[2, 1] = -M_BODY * l * math.sin(th)
    Mh[2, 2] = I_BODY + M_BODY * l * l + I_WHEEL
    Mh[2, 3] = Mh[3, 2] = Mh[3, 3] = I_WHEEL
    np.testing.assert_allclose(M, Mh, atol=1e-12)
    np.testing.assert_allclose(h, [0, m * G, -M_BODY * G * l * math.sin(th), 0, 0, 0], atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M[:4, :4]) > 0)
    # in flight with no torque the whole robot falls at g
    qdd, _ = robot.dynamics("flight").forward(q, np.zeros(robot.nq), [0.0])
    com_acc = (
        M_BODY * np.array([qdd[0] - l * math.cos(th) * qdd[2], qdd[1] - l * math.sin(th) * qdd[2]])
        + M_WHEEL * qdd[:2]
    ) / m  # at zero velocity
    np.testing.assert_allclose(com_acc, [0.0, -G], atol=1e-10)
    # the default state stands on the ground
    q0, v0 = robot.default_state()
    assert q0[robot.index("y")] == pytest.approx(R_WHEEL, abs=1e-10)
    assert np.all(v0 == 0)


def test_docs_example_loads():
    text = DOCS.read_text()
    block = re.search(r"```xml\n(.*?)```", text, re.DOTALL).group(1)
    robot = robots.load_urdf(block)
    assert robot.coordinates == ["beta", "y", "theta", "s", "shoulder"]
    assert robot.actuators == ["track", "shoulder"]
    np.testing.assert_array_equal(robot.effort_limits, [12.0, 8.0])
    q0, _ = robot.default_state()
    assert q0[1] == pytest.approx(0.4 * math.sqrt(1 - 0.78**2), abs=1e-10)
    assert robot.spec.ellipses[0].eccentricity == pytest.approx(0.78)


# -------------------------------------------------------------- malformed files
def _ellipse(attrs: str) -> tuple[str, str, int]:
    return (
        '<wheel name="wheel"',
        f'<ellipse name="e" link="body" {attrs}/>\n    <wheel name="wheel"',
        1,
    )


EXTRA_LINK = (
    '<link name="extra"><inertial><mass value="1"/><inertia izz="1"/></inertial></link>\n  '
)

MALFORMED = {
    "broken xml": (("</link>", "", 1), r"not well-formed XML: .* at line \d+"),
    "not a robot": (
        ("robot", "model", -1),
        r"<model name=\"pendulum_on_wheel\">: the root element must be <robot",
    ),
    "missing inertial": (
        (
            f'<inertial>\n      <mass value="{M_WHEEL}"/>\n      <inertia izz="{I_WHEEL}"/>\n'
            "    </inertial>",
            "",
            1,
        ),
        r'<link name="wheel">: missing <inertial> element',
    ),
    "missing mass": (
        (f'<mass value="{M_WHEEL}"/>', "", 1),
        r"missing <mass> element; need <mass value",
    ),
    "negative mass": (
        (f'<mass value="{M_BODY}"/>', '<mass value="-2.0"/>', 1),
        r'<mass> in <inertial> in <link name="body">: value=-2.0 is not accepted; '
        r"need a number > 0 \(kg\)",
    ),
    "zero mass": (
        (f'<mass value="{M_BODY}"/>', '<mass value="0"/>', 1),
        r"value=0.0 is not accepted",
    ),
    "missing inertia": ((f'<inertia izz="{I_WHEEL}"/>', "", 1), r"missing <inertia> element"),
    "missing izz": (
        (f'<inertia izz="{I_WHEEL}"/>', '<inertia ixx="1"/>', 1),
        r"<inertia> .*missing required attribute 'izz'",
    ),
    "zero inertia": (
        (f'izz="{I_WHEEL}"', 'izz="0"', 1),
        r"izz=0.0 is not accepted; need a number > 0",
    ),
    "negative inertia": ((f'izz="{I_BODY}"', 'izz="-1e-3"', 1), r"izz=-0.001 is not accepted"),
    "non-number": (
        (f'<mass value="{M_BODY}"/>', '<mass value="heavy"/>', 1),
        r"value='heavy' is not a number",
    ),
    "nan": (
        (f'<mass value="{M_BODY}"/>', '<mass value="nan"/>', 1),
        r"value='nan' is not a finite number",
    ),
    "unknown link": (
        ('<child link="wheel"/>', '<child link="whel"/>', 1),
        r"<child> in <joint name=\"axle\">: child link 'whel' is not a <link> of this robot; "
        r"known links: \['body', 'wheel'\]",
    ),
    "cycle": (
        (
            "<transmission",
            '<joint name="back" type="continuous"><parent link="wheel"/>'
            '<child link="body"/><axis xyz="0 0 1"/></joint>\n  <transmission',
            1,
        ),
        r"the joints form a cycle",
    ),
    "two parents": (
        (
            '<joint name="axle"',
            EXTRA_LINK + '<joint name="j2" type="continuous">'
            '<parent link="extra"/><child link="wheel"/><axis xyz="0 0 1"/></joint>\n  '
            '<joint name="axle"',
            1,
        ),
        r"link 'wheel' already has a parent through joint 'j2'",
    ),
    "two roots": (
        ('<joint name="axle"', EXTRA_LINK + '<joint name="axle"', 1),
        r"links \['body', 'extra'\] have no parent joint",
    ),
    "non-planar axis": (
        ('<axis xyz="0 0 1"/>', '<axis xyz="1 0 0"/>', 1),
        r'<axis> in <joint name="axle">: xyz="1 0 0" is not accepted: a planar joint',
    ),
    "clockwise axis": (
        ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 -1"/>', 1),
        r"clockwise\) is not accepted",
    ),
    "missing axis": (
        ('<axis xyz="0 0 1"/>', "", 1),
        r"missing <axis> element; need <axis xyz=\"0 0 1\"/>",
    ),
    "non-planar origin": (
        (
            '<origin xyz="0 0 0" rpy="0 0 0"/>\n    <axis',
            '<origin xyz="0 0 0.1" rpy="0 0 0"/>\n    <axis',
            1,
        ),
        r"need z = 0",
    ),
    "roll": (
        (
            '<origin xyz="0 0 0" rpy="0 0 0"/>\n    <axis',
            '<origin xyz="0 0 0" rpy="0.2 0 0"/>\n    <axis',
            1,
        ),
        r"only a yaw about z",
    ),
    "fixed joint": (
        ('type="continuous"', 'type="fixed"', 1),
        r"type='fixed' is not accepted; accepted: \('revolute', 'continuous'\)",
    ),
    "revolute without limits": (
        ('type="continuous"', 'type="revolute"', 1),
        r"missing required attribute 'lower'",
    ),
    "eccentricity 1": (
        _ellipse('a="0.3" eccentricity="1.0"'),
        r'<ellipse name="e"> in <trackleg>: eccentricity=1.0 is not accepted; '
        r"need 0 <= eccentricity < 1",
    ),
    "eccentricity > 1": (
        _ellipse('a="0.3" eccentricity="1.5"'),
        r"eccentricity=1.5 is not accepted",
    ),
    "b > a": (_ellipse('a="0.3" b="0.4"'), r"b=0.4 > a=0.3 is not accepted; need 0 < b <= a"),
    "b and e": (
        _ellipse('a="0.3" b="0.2" eccentricity="0.5"'),
        r"exactly one of b .* and eccentricity",
    ),
    "zero semi-axis": (_ellipse('a="0" b="0.2"'), r"a=0.0 is not accepted; need a number > 0"),
    "track without inertia": (
        _ellipse('a="0.3" b="0.2" tracked="true"'),
        r"missing required attribute 'track_inertia'",
    ),
    "bad boolean": (
        _ellipse('a="0.3" b="0.2" tracked="yes"'),
        r"tracked='yes' is not accepted; use true",
    ),
    "zero radius": (
        (f'link="wheel" radius="{R_WHEEL}"', 'link="wheel" radius="0"', 1),
        r'<wheel name="wheel"> in <trackleg>: radius=0.0 is not accepted; need a number > 0 \(m\)',
    ),
    "negative radius": (
        (f'link="wheel" radius="{R_WHEEL}"', 'link="wheel" radius="-0.2"', 1),
        r"radius=-0.2 is not accepted",
    ),
    "missing attribute": (
        ('<wheel name="wheel" link="wheel"', '<wheel name="wheel"', 1),
        r'<wheel name="wheel"> in <trackleg>: missing required attribute \'link\'',
    ),
    "joint without name": (
        ('<joint name="axle" type', "<joint type", 1),
        r"<joint>: missing required attribute 'name'",
    ),
    "unknown contact link": (
        ('<wheel name="wheel" link="wheel"', '<wheel name="wheel" link="hub"', 1),
        r"link 'hub' is not a <link> of this robot",
    ),
    "unknown extension element": (
        ("<rod ", "<rods ", 1),
        r"unknown element <rods>; <trackleg> accepts \['base_torque'",
    ),
    "transmission unknown joint": (
        ('<joint name="axle"/>', '<joint name="axel"/>', 1),
        r"joint 'axel' is not a <joint> of this robot",
    ),
    "transmission without effort": (
        ('<limit effort="5" velocity="20"/>', "", 1),
        r"drives joint 'axle' whose <limit effort> is 0.0",
    ),
    "reduction": (
        ("<mechanicalReduction>1<", "<mechanicalReduction>2<", 1),
        r"2.0 is not accepted; need 1",
    ),
    "terrain order": (
        ('<vertex x="3" y="0"/>', '<vertex x="-4" y="0"/>', 1),
        r"vertices go left to right",
    ),
    "mode of unknown contact": (
        ('<contact name="wheel"', '<contact name="tyre"', 1),
        r"contact 'tyre' is not a <wheel> or <ellipse>",
    ),
    "damping": (
        (
            '<axis xyz="0 0 1"/>\n    <limit',
            '<axis xyz="0 0 1"/><dynamics damping="0.1"/>\n    <limit',
            1,
        ),
        r"damping is not modelled",
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_file_raises_clear_error(tmp_path, case):
    (old, new, count), pattern = MALFORMED[case]
    assert PENDULUM_ON_WHEEL.count(old) >= 1, f"test case {case!r} does not apply"
    text = PENDULUM_ON_WHEEL.replace(old, new, count)
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern) as info:
        robots.load_urdf(path)
    assert str(path) in str(info.value)  # the message names the file
    with pytest.raises(ValueError, match=pattern):
        parse_urdf(path)


def test_error_names_the_line(tmp_path):
    path = tmp_path / "bad.urdf"
    path.write_text(PENDULUM_ON_WHEEL.replace(f'<mass value="{M_BODY}"/>', '<mass value="-1"/>'))
    line = 1 + PENDULUM_ON_WHEEL.splitlines().index(f'      <mass value="{M_BODY}"/>')
    with pytest.raises(ValueError, match=rf"bad.urdf: line {line}: <mass>"):
        parse_urdf(path)


@pytest.mark.parametrize(
    "old, new, pattern",
    [
        ('<default_q name="y"', '<default_q name="z"', r"coordinate 'z' is not one of the robot's"),
        ('feature="seg0"', 'feature="seg7"', r"unknown terrain feature 'seg7'"),
    ],
)
def test_load_checks_pose_and_mode_against_the_model(tmp_path, old, new, pattern):
    path = tmp_path / "bad.urdf"
    path.write_text(PENDULUM_ON_WHEEL.replace(old, new))
    parse_urdf(path)  # structurally valid
    with pytest.raises(ValueError, match=pattern):
        robots.load_urdf(path)
