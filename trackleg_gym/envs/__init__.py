"""Gymnasium environments of the TrackLeg robots, scalar and batched.

``import trackleg_gym`` registers ``TrackLeg/<Name>-v0`` for every robot record
with an env (:data:`ENV_IDS`; see :mod:`trackleg_gym.robots.registry`);
``gym.make(id)`` builds a :class:`TrackLegEnv` with ``task="<Name>"``,
``gym.make_vec(id, num_envs=N)`` the batched
:class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`, and
:class:`~trackleg_gym.envs.sb3.SB3VecEnv` adapts the latter to
stable-baselines3. Submodules load lazily.
"""

from __future__ import annotations

import importlib

from .registration import ENV_IDS, register_envs

__all__ = [
    "ENV_IDS",
    "TASKS",
    "GoalPD",
    "Reference",
    "ReferenceTable",
    "SB3VecEnv",
    "Task",
    "TrackLegEnv",
    "TrackLegVectorEnv",
    "get_task",
    "make_sb3",
    "manual",
    "observations_along",
    "register_envs",
]

_LAZY = {
    "TrackLegEnv": "base",
    "Task": "base",
    "TASKS": "tasks",
    "get_task": "tasks",
    "manual": "manual",
    "TrackLegVectorEnv": "vector",
    "SB3VecEnv": "sb3",
    "make_sb3": "sb3",
    "Reference": "tracking",
    "ReferenceTable": "tracking",
    "observations_along": "tracking",
    "GoalPD": "controllers",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
