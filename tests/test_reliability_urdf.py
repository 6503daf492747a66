"""Strict URDF numbers and terrain polylines (issue 16, item 7 of "What to build")."""

from __future__ import annotations

import re

import pytest

from trackleg_gym import robots, terrain
from trackleg_gym.model.urdf import MAX_MAGNITUDE, parse_urdf

TEXT = robots.asset_path("tracked_ellipse").read_text()
MASS = re.search(r'<mass value="([^"]*)"', TEXT).group(0)


@pytest.mark.parametrize("value, needle", [
    ("1_0", "is not a number"),           # Python's float() reads it as 10.0
    ("0x10", "is not a number"),
    (" 1 0", "is not a number"),
    ("1.0f", "is not a number"),
    ("nan", "is not a finite number"),
    ("inf", "is not a finite number"),
    ("-Infinity", "is not a finite number"),
    ("1e200", "out of range"),             # used to overflow later with a raw OverflowError
    ("1e-300", "at least 1e-09"),
    ("", "is empty"),
])
def test_mass_must_be_a_plain_finite_decimal(value, needle):
    with pytest.raises(ValueError, match=re.escape(needle)) as ei:
        parse_urdf(TEXT.replace(MASS, f'<mass value="{value}"'))
    assert "line " in str(ei.value) and "<mass>" in str(ei.value)


@pytest.mark.parametrize("value", ["1", "1.", ".5", "+2.5", "2.5e-1", "2.5E+1", "  3.0  "])
def test_plain_decimals_are_read(value):
    spec, _ = parse_urdf(TEXT.replace(MASS, f'<mass value="{value}"'))
    assert spec.links[0].mass == float(value)


def test_ellipse_axis_of_1e200_is_a_named_error():
    bad = re.sub(r' a="[^"]*"', ' a="1e200"', TEXT, count=1)
    with pytest.raises(ValueError, match=re.escape(f"a='1e200' is out of range: need |a| <= {MAX_MAGNITUDE:g}")):
        parse_urdf(bad)


def _with_terrain(points):
    verts = "".join(f'<vertex x="{x}" y="{y}"/>' for x, y in points)
    return re.sub(r"<terrain>.*?</terrain>", f"<terrain>{verts}</terrain>", TEXT, flags=re.S)


@pytest.mark.parametrize("points, needle", [
    (((1, 0), (1, 1), (1, 0.5)), "folds back"),
    (((0, 0), (1, 0), (1, 1), (1, 0.2), (2, 0.2)), "folds back"),
    (((0, 0), (1, 0), (0.5, 0)), "x not decreasing"),
    (((0, 0), (0, 0)), "none repeated"),
    (((0, 0), (1500, 0)), "out of range"),
])
def test_terrain_polylines_do_not_go_back_or_fold(points, needle):
    with pytest.raises(ValueError, match=needle):
        parse_urdf(_with_terrain(points))
    with pytest.raises(ValueError):
        terrain.polyline(points)


def test_a_step_face_is_still_a_polyline():
    """Vertical segments that go on (a step face, a cliff) are fine; only a retrace is not."""
    pts = ((0, 0), (1, 0), (1, 0.3), (1, 0.5), (2, 0.5))
    assert terrain.polyline_problem(pts) is None
    spec, _ = parse_urdf(_with_terrain(pts))
    assert spec.terrain == tuple((float(x), float(y)) for x, y in pts)
    terrain.step(0.3, 2.0)  # the catalog's own step
