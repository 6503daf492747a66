"""Registration of the ``TrackLeg/<Name>-v0`` environments, from the robot records.

Called by ``import trackleg_gym``. For every record of
:data:`trackleg_gym.robots.registry.ROBOTS` with an env it calls
``gym.register(id, entry_point="trackleg_gym.envs.base:TrackLegEnv",
vector_entry_point="trackleg_gym.envs.vector:TrackLegVectorEnv",
kwargs={"task": name}, max_episode_steps=...)``: one env class and one vector
env class for every robot, told their task by name. It imports only
Gymnasium's registry and the records (the entry points are strings), so
nothing heavy is built until an environment is made, specs serialize and
subprocess vector envs work. Calling :func:`register_envs` again is a no-op;
a record registered or removed later registers or removes its id.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..robots.registry import ROBOTS, RobotEntry, env_id, subscribe

__all__ = ["ENV_IDS", "register_envs"]

_ENTRY_POINT = "trackleg_gym.envs.base:TrackLegEnv"


class _EnvIds(Sequence):
    """The registered TrackLeg ids, in record order (live: follows the records)."""

    def _ids(self) -> tuple[str, ...]:
        return tuple(i for i in map(env_id, ROBOTS.values()) if i is not None)

    def __getitem__(self, i):
        return self._ids()[i]

    def __len__(self) -> int:
        return len(self._ids())

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and tuple(self) == tuple(other)

    __hash__ = None

    def __repr__(self) -> str:
        return repr(self._ids())


ENV_IDS: Sequence[str] = _EnvIds()


def _register_one(entry: RobotEntry) -> None:
    from gymnasium.envs.registration import register, registry

    eid = env_id(entry)
    if eid is None or eid in registry:
        return
    # (literal entry points: tests/test_layers.py reads them as imports)
    register(id=eid, entry_point="trackleg_gym.envs.base:TrackLegEnv",
             vector_entry_point="trackleg_gym.envs.vector:TrackLegVectorEnv",
             kwargs={"task": entry.env.name}, max_episode_steps=entry.env.max_episode_steps)


def _on_change(event: str, entry: RobotEntry) -> None:
    from gymnasium.envs.registration import registry

    eid = env_id(entry)
    if eid is None:
        return
    if event == "removed":
        spec = registry.get(eid)
        if spec is not None and spec.entry_point == _ENTRY_POINT:
            del registry[eid]
    else:
        _register_one(entry)


def register_envs() -> None:
    """Register every TrackLeg environment (idempotent), and follow later records."""
    for entry in ROBOTS.values():
        _register_one(entry)
    subscribe(_on_change)
