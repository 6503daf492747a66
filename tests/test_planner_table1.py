"""``trackleg table1`` at reduced node counts, and the multiphase solutions it
writes checked against the terrain's exact geometry (issue 5, Fig. 10-11).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planners import solve, tasks
from trackleg_cli import main
from trackleg_gym import robots


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    d = tmp_path_factory.mktemp("table1")
    js = d / "table1.json"
    rc = main(["table1", "--nodes-scale", "0.25", "--json", str(js), "--out", str(d)])
    rows = json.loads(js.read_text())
    return rc, rows, d


def test_table1_rows(table):
    rc, rows, d = table
    assert rc == 0
    assert [r["task"] for r in rows] == tasks.table1()
    for r in rows:
        for key in ("task", "nodes", "objective", "status", "iterations", "solve_time_s", "paper_time_s", "ratio"):
            assert key in r
        assert r["success"], r
        assert r["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        assert r["ratio"] == pytest.approx(r["paper_time_s"] / r["solve_time_s"])
        assert (d / f"{r['task']}.png").stat().st_size > 0
    obj = {r["task"]: r["objective"] for r in rows}
    assert obj["tracked_double_pendulum"] == 0.0 and obj["articulated_ugv"] == 0.0


def _load(d, name):
    z = np.load(d / f"{name}.npz")
    return {k: z[k] for k in z.files}


def _segments_gap(center, r, seg):
    n = seg.normal_vec
    return float(n @ (np.asarray(center) - np.asarray(seg.start))) - r


def test_wheeled_bicycle_switches_at_rest_where_the_wheels_touch_both_lines(table):
    """Three modes in order; all velocities zero at each switch; at the first
    switch the front wheel touches the flat and the ramp line (it sits in the
    valley), at the second the rear wheel does; base x +10 m; no wheel below
    the terrain (exact distance)."""
    _, _, d = table
    z = _load(d, "wheeled_bicycle")
    robot = robots.load("wheeled_bicycle")
    assert list(z["modes"]) == ["rear@seg0,front@seg0", "rear@seg0,front@seg1", "rear@seg1,front@seg1"]
    ph = z["phase"]
    seg0, seg1 = robot.terrain.segments[0], robot.terrain.segments[1]
    r = robot.parameters["wheel_radius"]
    for k, wheel in ((0, "front_wheel"), (1, "rear_wheel")):
        last = np.nonzero(ph == k)[0][-1]
        assert np.max(np.abs(z["v"][last])) < 1e-8 and np.max(np.abs(z["v"][last + 1])) < 1e-8
        c = robot.link_poses(z["q"][last])[wheel][0]
        assert abs(_segments_gap(c, r, seg0)) < 1e-6
        assert abs(_segments_gap(c, r, seg1)) < 1e-6
    assert z["q"][-1, robot.index("x")] - z["q"][0, robot.index("x")] == pytest.approx(10.0, abs=1e-9)
    for q in z["q"]:
        for w in ("rear_wheel", "front_wheel"):
            c = robot.link_poses(q)[w][0]
            assert robot.terrain.clearance(c, r)[0] > -1e-6


def _inside_step(p, step_x, step_h):
    return p[1] < -1e-6 or (p[0] > step_x + 1e-6 and p[1] < step_h - 1e-6)


def test_articulated_ugv_climbs_without_penetration(table):
    """Mode 1 ends with FW1 on top of the step, mode 2 at rest with FW2 >= 0.3 m
    ahead of FW1; no wheel (exact terrain distance) and no point of a rod
    enters the ground or the step at any node."""
    _, _, d = table
    z = _load(d, "articulated_ugv")
    robot = robots.load("articulated_ugv")
    p = robot.parameters
    r, sx, sh = p["wheel_radius"], p["step_x"], p["step_height"]
    ph = z["phase"]
    last0 = np.nonzero(ph == 0)[0][-1]
    fw1 = robot.link_poses(z["q"][last0])["FW1_wheel"][0]
    assert fw1[1] == pytest.approx(sh + r, abs=1e-6) and fw1[0] >= sx - 1e-6
    poses = robot.link_poses(z["q"][-1])
    assert poses["FW2_wheel"][0][0] - poses["FW1_wheel"][0][0] >= 0.3 - 1e-6
    assert np.max(np.abs(z["v"][-1])) < 1e-8
    for q in z["q"]:
        P = robot.link_poses(q)
        for w in ("BW1_wheel", "FW1_wheel", "FW2_wheel"):
            assert robot.terrain.clearance(P[w][0], r)[0] > -1e-6
        for rod in robot.spec.rods:
            o, th = P[rod.link]
            R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
            a, b = o + R @ np.asarray(rod.start), o + R @ np.asarray(rod.end)
            for s in np.linspace(0, 1, 21):
                assert not _inside_step(a + s * (b - a), sx, sh)


def test_tracked_bicycle_base_level_and_lifted(table):
    """Fig. 9: the base stays level at every node and ends 10 m on, 0.6 m up."""
    _, _, d = table
    z = _load(d, "tracked_bicycle")
    robot = robots.load("tracked_bicycle")
    q = z["q"]
    assert np.max(np.abs(q[:, robot.index("theta")])) == 0.0
    assert q[-1, robot.index("x")] - q[0, robot.index("x")] == pytest.approx(10.0, abs=1e-9)
    assert q[-1, robot.index("y")] - q[0, robot.index("y")] == pytest.approx(0.6, abs=1e-9)


def test_double_pendulum_rods_upright_at_both_ends(table):
    _, _, d = table
    z = _load(d, "tracked_double_pendulum")
    robot = robots.load("tracked_double_pendulum")
    for q in (z["q"][0], z["q"][-1]):
        P = robot.link_poses(q)
        assert P["rod1"][1] == pytest.approx(math.pi / 2, abs=1e-7)
        assert P["rod2"][1] == pytest.approx(math.pi / 2, abs=1e-7)
    x = [robot.link_poses(q)["ellipse"][0][0] for q in (z["q"][0], z["q"][-1])]
    assert x[1] - x[0] == pytest.approx(2.0, abs=1e-9)


def test_plan_command(tmp_path, capsys):
    rc = main(["plan", "wheel_ramp", "--nodes", "21", "--set", "distance=2", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "wheel_ramp: solved" in out
    assert (tmp_path / "wheel_ramp.npz").exists()
    assert main(["plan", "wheel_ramp", "--set", "warp=1"]) == 2
    # the failure path: exit code 1 and the violations printed
    rc = main(["plan", "wheel_ramp", "--nodes", "15", "--set", "torque_limit=0.5"])
    assert rc == 1
    assert "FAILED" in capsys.readouterr().out


def test_solve_direct_same_as_cli_row(table):
    """The CLI rows are plain solves: the tracked ellipse re-solved here gives the same objective."""
    _, rows, _ = table
    row = next(r for r in rows if r["task"] == "tracked_ellipse")
    res = solve(tasks.get("tracked_ellipse"), nodes=row["nodes"])
    assert res.objective == pytest.approx(row["objective"], rel=1e-8)
