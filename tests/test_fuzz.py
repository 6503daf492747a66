"""Fuzz the boundaries (issue 16, item 8): URDF attributes, robot parameters,
env actions and reset options, command-line arguments.

Property: every input either works or raises one of the package's named
errors (ValueError or TypeError; PlanningError from the planner; a command
returns an exit status and prints one ``error:`` line). No other exception, no
crash, no NaN or inf in an observation or a default state.

Each property runs twice: a quick run in the default suite (a few examples
each, a few seconds in all) and a long one marked ``slow``
(``pytest -m slow tests/test_fuzz.py``); both derandomized, so a failure
repeats.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import trackleg_gym  # noqa: F401  (registers the envs)
from trackleg_gym import robots
from trackleg_gym.errors import NAMED_ERRORS
from trackleg_gym.model.urdf import load_urdf, parse_urdf

QUICK, LONG = 12, 300


def _settings(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.filter_too_much])


def _twice(strategy_args: dict, quick: int = QUICK):
    """Decorate a property into a quick test and a ``slow`` long test."""

    def deco(prop):
        fast = _settings(quick)(given(**strategy_args)(prop))
        slow = pytest.mark.slow(_settings(LONG)(given(**strategy_args)(prop)))
        return fast, slow

    return deco


# ----------------------------------------------------------------------------- values
NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(min_value=-10, max_value=10).map(lambda x: f"{x:.3g}"),
    st.integers(-10**30, 10**30).map(str),
    st.sampled_from(["1_0", "0x10", "1e400", "-1e400", "1e-400", "1e200", "-0", "", " ", "1 2", "nan",
                     "inf", "-inf", "Infinity", "1,5", "+.5", "5.", "١", "1e", "e1", "--1", "0.0"]),
    st.text(max_size=6),
)
PARAM_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-5, max_value=5),
    st.floats(min_value=1e-3, max_value=3),
    st.integers(-10**6, 10**6),
    st.text(max_size=5),
    st.complex_numbers(max_magnitude=5),
    st.sampled_from([None, True, [1.0], "paper", "consistent", 1e-300, 1e300]),
)


def _finite(*arrays):
    for a in arrays:
        a = np.asarray(a, dtype=float)
        assert np.all(np.isfinite(a)), a


# ----------------------------------------------------------------------------- URDF
_URDFS = {n: robots.asset_path(n).read_text() for n in ("tracked_bicycle", "wheel_ramp", "articulated_ugv")}
_ATTR = re.compile(r'(\w+)="([^"]*)"')
_NUMERIC = {n: [m for m in _ATTR.finditer(t) if re.fullmatch(r"[-+0-9.eE ]+", m.group(2))]
            for n, t in _URDFS.items()}


def _urdf_attribute(name, which, value):
    text = _URDFS[name]
    ms = _NUMERIC[name]
    m = ms[which % len(ms)]
    return text[:m.start(2)] + value + text[m.end(2):]


@_twice(dict(name=st.sampled_from(sorted(_URDFS)), which=st.integers(0, 10**6), value=NUMBER_TEXT))
def _prop_urdf_attribute(name, which, value):
    text = _urdf_attribute(name, which, value)
    try:
        parse_urdf(text)
    except NAMED_ERRORS:
        return
    try:
        robot = load_urdf_text(text)
        q, v = robot.default_state()
    except NAMED_ERRORS:
        return
    _finite(q, v)


def load_urdf_text(text):
    import os
    import tempfile

    fd, path = tempfile.mkstemp(suffix=".urdf")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        return load_urdf(path)
    finally:
        os.unlink(path)


test_urdf_attributes, test_urdf_attributes_long = _prop_urdf_attribute


# ----------------------------------------------------------------------------- robot parameters
_PARAMS = [(n, p) for n in robots.names() for p in robots.parameter_names(n)]


@_twice(dict(which=st.sampled_from(_PARAMS), value=PARAM_VALUE))
def _prop_robot_parameter(which, value):
    name, param = which
    try:
        robot = robots.load(name, **{param: value})
        q, v = robot.default_state()
    except NAMED_ERRORS:
        return
    _finite(q, v)
    assert robot.actuators  # a limit never removes every actuator


test_robot_parameters, test_robot_parameters_long = _prop_robot_parameter


# ----------------------------------------------------------------------------- envs
_ENVS: dict = {}


def _env(env_id):
    import gymnasium as gym

    if env_id not in _ENVS:
        _ENVS[env_id] = gym.make(env_id)
        _ENVS[env_id].reset(seed=0)
    return _ENVS[env_id]


ENV_IDS = ["TrackLeg/TrackedEllipse-v0", "TrackLeg/ArticulatedUGV-v0"]
ELEMENT = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.floats(min_value=-1.5, max_value=1.5), st.sampled_from([1e300, -1e300, 0.0, 1.0]))


def _action(nu_draw):
    return st.one_of(
        hnp.arrays(np.float64, st.sampled_from([(nu_draw,), (nu_draw,), (nu_draw + 1,), (), (1, nu_draw)]),
                   elements=ELEMENT),
        hnp.arrays(np.float32, (nu_draw,), elements=st.floats(-2, 2, width=32)),
        st.lists(st.one_of(ELEMENT, st.complex_numbers(max_magnitude=2), st.text(max_size=2), st.none()),
                 min_size=nu_draw, max_size=nu_draw),
        st.sampled_from([None, "go", 1.0, [[0.0]], np.array([0.5 + 1j] * nu_draw)]),
    )


@st.composite
def _env_and_actions(draw):
    env_id = draw(st.sampled_from(ENV_IDS))
    nu = _env(env_id).action_space.shape[0]
    return env_id, draw(st.lists(_action(nu), min_size=1, max_size=6))


@_twice(dict(case=_env_and_actions()))
def _prop_env_actions(case):
    env_id, actions = case
    env = _env(env_id)
    obs, _ = env.reset(seed=1)
    for a in actions:
        try:
            obs, r, term, trunc, info = env.step(a)
        except NAMED_ERRORS:
            continue
        _finite(obs, r)
        if term or trunc:
            obs, _ = env.reset(seed=2)
    _finite(obs)


test_env_actions, test_env_actions_long = _prop_env_actions

OPTION = st.fixed_dictionaries({}, optional={
    "goal": st.one_of(st.lists(ELEMENT, max_size=3), ELEMENT, st.text(max_size=3)),
    "noise": st.one_of(ELEMENT, st.text(max_size=2), st.none()),
    "state": st.one_of(st.tuples(st.lists(ELEMENT, min_size=0, max_size=15), st.lists(ELEMENT, max_size=15)),
                       st.dictionaries(st.sampled_from(["q", "v", "mode", "x"]), st.lists(ELEMENT, max_size=4)),
                       st.none()),
    "reference": st.none(),
    "bogus": st.integers(),
})


@_twice(dict(env_id=st.sampled_from(ENV_IDS), options=st.one_of(OPTION, st.none(), st.integers(), st.text(max_size=3)),
             seed=st.one_of(st.none(), st.integers(0, 2**32 - 1))))
def _prop_reset_options(env_id, options, seed):
    env = _env(env_id)
    try:
        obs, info = env.reset(seed=seed, options=options)
    except NAMED_ERRORS:
        env.reset(seed=0)
        return
    _finite(obs)
    try:
        obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    except NAMED_ERRORS:
        return
    _finite(obs)


test_reset_options, test_reset_options_long = _prop_reset_options


# ----------------------------------------------------------------------------- command line
ARG = st.one_of(NUMBER_TEXT, st.sampled_from(["0.02", "0.05", "1", "-1", "0", "nan", "x"]))
CONTROL = st.one_of(st.sampled_from(["zero", "const:5", "const:nan", "const:1e300", "sine:1,2", "sine:nan,1",
                                     "random:3", "random:-1", "random:x", "const:", "bogus", "sine:1"]),
                    st.text(max_size=8))
PARAM_KV = st.tuples(st.sampled_from(robots.parameter_names("tracked_ellipse") + ["nope", ""]), NUMBER_TEXT)


def _cli_ok(argv, capsys):
    import trackleg_cli as cli

    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse: usage and one error line
        assert e.code == 2
        out, err = capsys.readouterr()
        assert "error:" in err
        return
    out, err = capsys.readouterr()
    assert rc in (0, 1, 2), (argv, rc)
    assert "Traceback" not in err
    if rc == 2:
        assert sum("error:" in ln for ln in err.splitlines()) == 1, (argv, err)


# valid periods from a fixed set: each new dt is a new compiled step (seconds to build), and a
# long one an enormous one; the invalid values are fuzzed freely
DT = st.one_of(st.sampled_from(["0.02", "0.01", "1e200", "200", "1.5"]), NUMBER_TEXT.filter(lambda t: not _valid_dt(t)))


def _valid_dt(text: str) -> bool:
    try:
        x = float(text)
    except ValueError:
        return False
    return 0 < x < float("inf")


@_twice(dict(duration=st.sampled_from(["0.04", "0.1", "nan", "-1", "0", "inf", "x"]), dt=DT,
             params=st.lists(PARAM_KV, max_size=2), control=CONTROL,
             robot=st.sampled_from(["tracked_ellipse", "nonexistent", ""])))
def _prop_cli_simulate(duration, dt, params, control, robot, capsys):
    argv = ["simulate", robot, "--duration", duration, "--control", control]
    argv += ["--dt", dt]
    for k, v in params:
        argv += ["--param", f"{k}={v}"]
    _cli_ok(argv, capsys)


test_cli_simulate, test_cli_simulate_long = _prop_cli_simulate


@_twice(dict(sets=st.lists(st.tuples(st.sampled_from(["distance", "horizon", "nodes", "mu", "mass", "drive_limit",
                                                       "eccentricity", "bogus"]), NUMBER_TEXT), min_size=1,
                           max_size=2),
             nodes=st.sampled_from(["9", "2.7", "1", "-3", "x", "100000000"])), quick=8)
def _prop_cli_plan(sets, nodes, capsys):
    argv = ["plan", "tracked_ellipse", "--nodes", nodes]
    for k, v in sets:
        if k == "nodes":
            continue  # --nodes is the size here: a fuzzed --set nodes could be a valid 60,000-node plan
        argv += ["--set", f"{k}={v}"]
    _cli_ok(argv, capsys)


test_cli_plan, test_cli_plan_long = _prop_cli_plan
