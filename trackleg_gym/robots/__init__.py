"""The robot catalog: ``names()``, ``load(name, **overrides)``, ``load_urdf(path)``.

The robots are the records of :mod:`trackleg_gym.robots.registry` (one
:class:`RobotEntry` per robot; the catalog's are at the end of
``robots/catalog.py``, :func:`register_robot` adds one). Every catalog robot
ships as a URDF file (with the trackleg extension, see
:mod:`trackleg_gym.model.urdf` and ``docs/urdf.md``) in ``robots/assets``;
``load(name)`` reads it, ``load(name, **overrides)`` rebuilds it from its
parametric builder (``robots/catalog.py``), and a test checks that the shipped
files equal the builders' output (regenerate with ``scripts/gen_urdf_assets.py``).
"""

from __future__ import annotations

import inspect
from pathlib import Path

from ..model.robot import Robot
from .catalog import BUILDERS
from .registry import ASSETS, ROBOTS, EnvEntry, ExpertEntry, PlannerEntry, RobotEntry, register_robot, unregister_robot

__all__ = ["ASSETS", "names", "load", "load_urdf", "build_spec", "asset_path", "parameter_names", "ROBOTS",
           "RobotEntry",
           "EnvEntry", "PlannerEntry", "ExpertEntry", "register_robot", "unregister_robot"]


def names() -> list[str]:
    """Catalog robot names (the registered records, in order)."""
    return list(ROBOTS)


def parameter_names(name: str) -> list[str]:
    _check(name)
    return [p for p in inspect.signature(BUILDERS[name]).parameters]


def _check(name: str) -> None:
    if name not in BUILDERS:
        raise ValueError(f"unknown robot {name!r}; catalog: {names()}")


def build_spec(name: str, **overrides):
    """(RobotSpec, default body coordinates) of a catalog robot."""
    _check(name)
    allowed = parameter_names(name)
    bad = [k for k in overrides if k not in allowed]
    if bad:
        raise ValueError(f"robot {name!r}: unknown parameter(s) {bad}; accepted: {allowed}")
    return BUILDERS[name](**overrides)


def load(name: str, **overrides) -> Robot:
    """Build a catalog robot; keyword arguments override its parameters
    (``robots.parameter_names(name)`` lists them; ``track_model="consistent"``
    selects the energy-consistent track variant)."""
    _check(name)
    if not overrides and ROBOTS[name].urdf is not None:  # the shipped URDF file is the catalog robot
        return load_urdf(asset_path(name))
    spec, q0 = build_spec(name, **overrides)
    return Robot(spec, q0)


def asset_path(name: str) -> Path:
    """Path of the shipped URDF of a catalog robot.

    Raises:
        ValueError: unknown robot, or one whose record ships no URDF file.
    """
    _check(name)
    path = ROBOTS[name].urdf_path
    if path is None:
        raise ValueError(f"robot {name!r} ships no URDF file (its record's urdf is None)")
    return path


def load_urdf(path, track_model: str | None = None) -> Robot:
    """Load a robot from a URDF file with the trackleg extension."""
    from ..model.urdf import load_urdf as _load

    return _load(path, track_model=track_model)
