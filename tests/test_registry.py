"""One record per robot (trackleg_gym/robots/registry.py) is the one source.

Shown here:

* a toy robot added through one ``RobotEntry`` (a test-only record: a wheel on
  a 10 deg ramp, other numbers than the catalog's, its URDF written to a
  temporary file) gets a catalog name, an env id with a native vector env,
  an env task, a planner task and an expert goal task; Gymnasium's
  ``check_env`` passes on its env, its planner task solves, the env driven
  open loop by the plan's controls follows the plan, and the expert plans
  to an env goal;
* removing the record removes every one of them again;
* the generated tables equal the records (time limit, Table I rows);
* bad records are refused with a named error;
* no module of the package, script or benchmark but the catalog's records lists robot or env
  names (the scan is checked on a snippet that does).
"""

from __future__ import annotations

import ast
import dataclasses
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import trackleg_gym  # noqa: F401  (registers the envs)
from planners import solve
from planners import tasks as planner_tasks
from trackleg_gym import robots
from trackleg_gym.envs import ENV_IDS, TASKS, TrackLegEnv, TrackLegVectorEnv
from trackleg_gym.model.urdf import to_urdf_string
from trackleg_gym.robots import catalog
from trackleg_gym.robots.registry import (
    ROBOTS,
    EnvEntry,
    ExpertEntry,
    PlannerEntry,
    RobotEntry,
    register_robot,
    unregister_robot,
)
from training.experts import GOAL_TASKS, expert_for

ROOT = Path(__file__).resolve().parent.parent
TOY_ID = "TrackLeg/ToyWheel-v0"


def toy_wheel(wheel_radius=0.2, wheel_mass=2.0, ramp_angle_deg=10.0, torque_limit=8.0, start_arc=0.4,
              track_model="paper"):
    """A wheel on a ramp with other numbers than the catalog's wheel_ramp."""
    spec, q0 = catalog.wheel_ramp(wheel_radius, wheel_mass, ramp_angle_deg, torque_limit, start_arc)
    return dataclasses.replace(spec, name="toy_wheel"), q0


def _toy_entry(urdf) -> RobotEntry:
    return RobotEntry(
        "toy_wheel", toy_wheel, urdf,
        env=EnvEntry("ToyWheel", "WheelRampTask", 120, {"goal_low": (0.5,), "goal_high": (1.5,)},
                     description="A test-only wheel (r 0.2 m, 2 kg) on a 10 deg ramp."),
        planner=PlannerEntry("_wheel_ramp"),
        expert=ExpertEntry("_build_wheel_ramp", "_ramp_distance", (2.0, 1.0, 1.0), 21),
    )


@pytest.fixture
def toy(tmp_path):
    spec, q0 = toy_wheel()
    path = tmp_path / "toy_wheel.urdf"
    path.write_text(to_urdf_string(spec, q0), encoding="utf-8")
    entry = register_robot(_toy_entry(path))
    try:
        yield entry
    finally:
        if "toy_wheel" in ROBOTS:
            unregister_robot("toy_wheel")


def _everything_of_the_toy() -> dict[str, bool]:
    return {
        "catalog name": "toy_wheel" in robots.names(),
        "builder": "toy_wheel" in catalog.BUILDERS,
        "gym id": TOY_ID in gym.registry,
        "ENV_IDS": TOY_ID in ENV_IDS,
        "env task": "ToyWheel" in TASKS,
        "planner task": "toy_wheel" in planner_tasks.names(),
        "expert": TOY_ID in GOAL_TASKS,
    }


def test_one_record_adds_a_robot_everywhere_and_removing_it_removes_it(toy):
    assert all(_everything_of_the_toy().values()), _everything_of_the_toy()
    robot = robots.load("toy_wheel")  # from its URDF file
    assert robot.name == "toy_wheel" and robots.asset_path("toy_wheel") == toy.urdf_path
    assert robots.load("toy_wheel", wheel_mass=3.0).parameters["wheel_mass"] == 3.0  # from its builder
    spec = gym.spec(TOY_ID)
    assert spec.kwargs == {"task": "ToyWheel"} and spec.max_episode_steps == 120
    task = TASKS["ToyWheel"]
    assert (task.robot, task.max_episode_steps, task.goal_low, task.goal_high) == ("toy_wheel", 120, (0.5,), (1.5,))
    assert GOAL_TASKS[TOY_ID].robot == "toy_wheel" and GOAL_TASKS[TOY_ID].nodes == 21

    unregister_robot("toy_wheel")
    assert not any(_everything_of_the_toy().values()), _everything_of_the_toy()
    with pytest.raises(gym.error.NameNotFound):
        gym.make(TOY_ID)
    with pytest.raises(ValueError, match="unknown task 'toy_wheel'"):
        planner_tasks.get("toy_wheel")
    with pytest.raises(ValueError, match="unknown robot 'toy_wheel'"):
        robots.load("toy_wheel")


def test_the_toy_robot_checks_plans_and_rolls_out(toy):
    env = gym.make(TOY_ID, start_noise=0.0)
    assert isinstance(env.unwrapped, TrackLegEnv) and env.unwrapped.task is TASKS["ToyWheel"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    venv = gym.make_vec(TOY_ID, num_envs=2)
    assert isinstance(venv, TrackLegVectorEnv) and venv.max_episode_steps == 120
    assert venv.reset(seed=0)[0].shape == (2,) + env.observation_space.shape

    # a plan of the toy's planner task, then the env driven open loop by its controls
    distance = 1.0
    result = solve(planner_tasks.get("toy_wheel", distance=distance, horizon=2.0, nodes=41))
    assert result.success, result.status
    core = env.unwrapped.core
    obs, _ = env.reset(seed=0)
    arc0 = -obs[0] + env.unwrapped.state["goal"][0]  # goal_arc = goal - achieved
    limit = env.unwrapped.robot.effort_limits
    t = 0.0
    while t < result.t[-1] - 1e-9:
        u = np.array([np.interp(t + 0.5 * core.dt, result.t, result.u[:, j]) for j in range(result.u.shape[1])])
        obs, *_ = env.step((u / limit).astype(np.float32))
        t += core.dt
    arc1 = -obs[0] + env.unwrapped.state["goal"][0]
    assert arc1 - arc0 == pytest.approx(distance, abs=0.1)

    # the expert plans to an env goal
    ex = expert_for(TOY_ID)
    st = env.unwrapped.state
    res, _ = ex.plan(np.array([arc0 + 0.8]), *robots.load("toy_wheel").default_state(), st["mode"])
    assert res.success and res.q.shape[1] == len(env.unwrapped.robot.coordinates)


def test_generated_tables_equal_the_records():
    for e in ROBOTS.values():
        if e.env is not None:
            eid = f"TrackLeg/{e.env.name}-v0"
            assert gym.spec(eid).max_episode_steps == e.env.max_episode_steps == TASKS[e.env.name].max_episode_steps
            assert TASKS[e.env.name].robot == e.name
        if e.expert is not None:
            assert GOAL_TASKS[f"TrackLeg/{e.env.name}-v0"].robot == e.name
    assert planner_tasks.table1() == ["tracked_ellipse", "tracked_double_pendulum", "tracked_bicycle",
                                      "wheeled_bicycle", "articulated_ugv"]
    assert list(ENV_IDS) == [f"TrackLeg/{e.env.name}-v0" for e in ROBOTS.values() if e.env is not None]


def test_bad_records_are_refused(toy):
    with pytest.raises(ValueError, match="registered already"):
        register_robot(_toy_entry(None))
    with pytest.raises(ValueError, match="env name 'WheelRamp' is taken by robot 'wheel_ramp'"):
        register_robot(dataclasses.replace(_toy_entry(None), name="toy2",
                                           env=EnvEntry("WheelRamp", "WheelRampTask")))
    with pytest.raises(ValueError, match="needs an env entry"):
        register_robot(dataclasses.replace(_toy_entry(None), name="toy3", env=None))
    with pytest.raises(TypeError, match="takes a RobotEntry"):
        register_robot({"name": "toy4"})
    assert "toy2" not in ROBOTS and "toy3" not in ROBOTS
    register_robot(dataclasses.replace(_toy_entry(None), name="toy5",
                                       env=EnvEntry("Toy5", "NoSuchTask"), planner=None, expert=None))
    try:
        with pytest.raises(ValueError, match="reference 'NoSuchTask'"):
            TASKS["Toy5"]
        with pytest.raises(ValueError, match="ships no URDF"):
            robots.asset_path("toy5")
    finally:
        unregister_robot("toy5")


# ------------------------------------------------------------------ the one source
PACKAGES = ("trackleg_gym", "planners", "training", "trackleg_cli")
SCRIPTS = ("scripts", "benchmarks")  # read the registry too (tests pick their robots: not scanned)
RECORDS = ROOT / "trackleg_gym" / "robots" / "catalog.py"
ALLOWED = {
    # a controller written for three particular robots (its branches are their code, not a table of robots)
    ("trackleg_gym/envs/controllers.py", "SUPPORTED"),
    # the robots an outside MuJoCo peer (../shared/peers/mujoco) models: a fact about the peer
    ("benchmarks/bench_envs.py", "PEER_IDS"),
}


def _names() -> set[str]:
    out = set()
    for e in ROBOTS.values():
        out.add(e.name)
        if e.env is not None:
            out |= {e.env.name, f"TrackLeg/{e.env.name}-v0"}
    return out


def name_lists(source: str, names: set[str]) -> list[tuple[int, str, list[str]]]:
    """(line, assigned name, names) of every literal list/tuple/set/dict-keys
    holding two or more of ``names``."""
    tree = ast.parse(source)
    owner: dict[int, str] = {}  # collection node -> the name it is assigned to
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
            for sub in ast.walk(node.value):
                owner.setdefault(id(sub), ast.unparse(target))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.List, ast.Tuple, ast.Set)):
            elts = node.elts
        elif isinstance(node, ast.Dict):
            elts = [k for k in node.keys if k is not None]
        else:
            continue
        hit = sorted({e.value for e in elts if isinstance(e, ast.Constant) and e.value in names})
        if len(hit) >= 2:
            out.append((node.lineno, owner.get(id(node), ""), hit))
    return sorted(out)


def test_the_scan_finds_a_list_of_robots():
    src = ('X = 1\nTABLE = {"wheel_ramp": 1, "tracked_ellipse": 2}\n'
           'def f():\n    return ["TrackedEllipse", "WheelRamp"]\n')
    found = name_lists(src, _names())
    assert [(line, hit) for line, _, hit in found] == [(2, ["tracked_ellipse", "wheel_ramp"]),
                                                       (4, ["TrackedEllipse", "WheelRamp"])]


def test_no_module_script_or_benchmark_but_the_records_lists_robots():
    names = _names()
    bad = []
    for pkg in PACKAGES + SCRIPTS:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if f == RECORDS:
                continue
            rel = f.relative_to(ROOT).as_posix()
            for line, who, hit in name_lists(f.read_text(encoding="utf-8"), names):
                if (rel, who.split(".")[-1]) not in ALLOWED:
                    bad.append(f"{rel}:{line} {who} lists {hit}")
    assert not bad, "robot tables outside the records (generate them from trackleg_gym.robots.registry):\n" + \
        "\n".join(bad)
