"""One record per robot, from which every layer's tables are generated.

A :class:`RobotEntry` holds, side by side, everything the package knows about
one robot: its builder and URDF asset (robots layer), its Gymnasium
environment (:class:`EnvEntry`), its planner task (:class:`PlannerEntry`) and
its expert's goal task (:class:`ExpertEntry`). The catalog's seven records are
at the end of ``robots/catalog.py``; :func:`register_robot` adds another one
(``docs/adding-a-robot.md``).

The records hold **data and names only**, so that every layer can read them
without importing a higher one. Code of a higher layer (an env ``Task``
class, a planner task builder, the expert's goal-to-task functions) is named
by a *reference*: ``"name"`` for an attribute of the layer's own module
(``trackleg_gym.envs.tasks``, ``planners.tasks``, ``training.experts``) or
``"package.module:name"`` for one elsewhere, the form of Gymnasium's entry
points. Only the layer that uses a reference resolves it (:func:`resolve`).

What is generated from :data:`ROBOTS` (each a live, read-only view: adding or
removing a record adds or removes its rows):

* robots: ``catalog.BUILDERS``, ``catalog.PARAMETER_RULES``,
  ``robots.names()``, ``robots.asset_path()``;
* envs: the ids ``TrackLeg/<env.name>-v0`` registered with Gymnasium
  (``envs.registration``; it subscribes with :func:`subscribe`), ``envs.ENV_IDS``
  and ``envs.TASKS``;
* planners: the record tasks of ``planners.tasks.names()`` and ``table1()``;
* training: ``training.experts.GOAL_TASKS``.
"""

from __future__ import annotations

import math
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ROBOTS", "EnvEntry", "ExpertEntry", "PlannerEntry", "RobotEntry", "RegistryView", "env_id",
           "register_robot", "resolve", "subscribe", "unregister_robot"]

ASSETS = Path(__file__).parent / "assets"


# ----------------------------------------------------------------------------- records
@dataclass(frozen=True)
class EnvEntry:
    """The robot's Gymnasium environment ``TrackLeg/<name>-v0``.

    Attributes:
        name: env name: the id is ``TrackLeg/<name>-v0``, the key of ``envs.TASKS``.
        task: reference to the env's :class:`~trackleg_gym.envs.task.Task`
            class (``"WheelRampTask"`` in ``trackleg_gym/envs/tasks.py``, or
            ``"module:Class"``); it is made with ``name``, the robot's name,
            ``max_episode_steps`` and ``task_options``.
        max_episode_steps: registered time limit, control steps.
        task_options: field overrides of the task (goal ranges, tolerances, ...):
            a robot whose goal is "reach x" reuses an existing task class with
            its own numbers.
        description: the first paragraph of the env's manual (the robot and
            its goal, with the catalog's numbers).
    """

    name: str
    task: str
    max_episode_steps: int = 200
    task_options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""


@dataclass(frozen=True)
class PlannerEntry:
    """The robot's planner task (``planners.tasks.get(<robot name>)``).

    Attributes:
        builder: reference to the task builder (``"_wheel_ramp"`` in
            ``planners/tasks.py``, or ``"module:function"``), called as
            ``builder(robot_overrides, robot=<robot name>, **task_parameters)``.
        parameters: names of its task parameters (goal distance, horizon, nodes, mu, ...).
        table1: the task's row in the paper's Table I (1-5), or None.
    """

    builder: str
    parameters: tuple[str, ...] = ("distance", "horizon", "nodes", "mu")
    table1: int | None = None


@dataclass(frozen=True)
class ExpertEntry:
    """How the env's goal becomes a planner task for the planner expert
    (``training.experts.GoalTask``, whose attributes these are).

    Attributes:
        build: reference to the goal-task builder in ``training/experts.py``
            (``build(robot, start_mode, goal, horizon, nodes)``).
        distance: reference to the move's size ``distance(goal, q0, robot)``, m.
        horizon: the plan's horizon rule: a number (s), or ``(T0, d0, lowest)``
            for ``max(lowest, T0 * sqrt(distance / d0))`` (the time of a
            rest-to-rest move at bounded effort grows like sqrt(distance)).
        nodes: node count of a full (cold) plan.
        node_spacing: target spacing of re-plan nodes, s.
        min_replan_horizon: shortest re-plan horizon, s.
        track_horizon: horizon of a tracking re-plan, s.
        track_nodes: its node count.
        track_min_horizon: shortest tracking horizon near the reference's end, s.
        guess: reference to ``guess(robot, start_mode, horizon)``, or None.
        mpc_nodes: node count of the receding-horizon expert's goal re-plans
            (None: 31).
        mpc_min_horizon: shortest goal re-plan horizon of the receding-horizon
            expert, s (``training.mpc.MPCSettings.min_horizon``).
        mpc_hold_controller: what acts in the receding-horizon expert's hold,
            ``"replan"`` or ``"lqr"`` (``training.mpc.MPCSettings.hold_controller``).
        mpc_mumps_scaling: whether MUMPS scales the KKT matrix of the
            receding-horizon expert's warm re-plans
            (``training.mpc.MPCSettings.warm_mumps_scaling``).
        mpc_warm_mu_strategy: IPOPT's barrier strategy of those warm re-plans,
            ``"monotone"`` or ``"adaptive"``
            (``training.mpc.MPCSettings.warm_mu_strategy``).
        mpc_warm_tol: IPOPT's ``tol`` and ``constr_viol_tol`` of those warm
            re-plans; None = the expert's planner tolerance (1e-8)
            (``training.mpc.MPCSettings.warm_tol``).
    """

    build: str
    distance: str
    horizon: float | tuple[float, float, float]
    nodes: int
    node_spacing: float = 0.1
    min_replan_horizon: float = 1.0
    track_horizon: float = 3.0
    track_nodes: int = 31
    track_min_horizon: float = 2.0
    guess: str | None = None
    mpc_nodes: int | None = None
    mpc_min_horizon: float = 0.3
    mpc_mumps_scaling: bool = False
    mpc_hold_controller: str = "replan"
    mpc_warm_mu_strategy: str = "monotone"
    mpc_warm_tol: float | None = None

    def __post_init__(self):
        t = self.mpc_warm_tol
        if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t) and 0 < t <= 1e-3):
            raise ValueError(f"ExpertEntry: mpc_warm_tol={t!r} must be in (0, 1e-3] or None (the planner's)")


@dataclass(frozen=True)
class RobotEntry:
    """Everything about one robot, in one place.

    Attributes:
        name: catalog name (``robots.load(name)``); also the planner task's name.
        builder: ``builder(**parameters) -> (RobotSpec, default body
            coordinates)`` (see ``robots/catalog.py``); every numeric
            parameter needs a rule (``catalog.PARAMETER_RULES`` or
            ``parameter_rules`` here).
        urdf: the shipped URDF: a file name in ``robots/assets``, a path, or
            None (``robots.load(name)`` then builds the robot from ``builder``).
        parameter_rules: the robot's own parameter rules,
            ``{name: (low, high, low_open, high_open, unit)}``, for parameters
            the catalog's shared table lacks (or to differ from it).
        env: the Gymnasium environment, or None.
        planner: the planner task, or None.
        expert: the expert's goal task, or None (needs ``env``: it plans to the env's goals).
    """

    name: str
    builder: Callable
    urdf: str | Path | None = None
    parameter_rules: Mapping[str, tuple] = field(default_factory=dict)
    env: EnvEntry | None = None
    planner: PlannerEntry | None = None
    expert: ExpertEntry | None = None

    @property
    def urdf_path(self) -> Path | None:
        """Path of the shipped URDF file, or None."""
        if self.urdf is None:
            return None
        p = Path(self.urdf)
        return p if p.is_absolute() else ASSETS / p


ROBOTS: dict[str, RobotEntry] = {}
"""name -> record, in registration order (the catalog's order). Change it
only through :func:`register_robot` and :func:`unregister_robot`."""

_LISTENERS: list[Callable[[str, RobotEntry], None]] = []


def env_id(entry: RobotEntry) -> str | None:
    """The Gymnasium id of a record's env, or None."""
    return None if entry.env is None else f"TrackLeg/{entry.env.name}-v0"


def _check(entry: RobotEntry) -> None:
    if not isinstance(entry, RobotEntry):
        raise TypeError(f"register_robot takes a RobotEntry, not {type(entry).__name__}")
    if not entry.name.isidentifier():
        raise ValueError(f"robot name {entry.name!r} is not accepted: need a Python identifier (e.g. 'crawler')")
    if not callable(entry.builder):
        raise TypeError(f"robot {entry.name!r}: builder {entry.builder!r} is not callable")
    if entry.expert is not None and entry.env is None:
        raise ValueError(f"robot {entry.name!r}: an expert entry needs an env entry (its goals)")
    for other in ROBOTS.values():
        if other.name == entry.name:
            continue
        if entry.env is not None and other.env is not None and other.env.name == entry.env.name:
            raise ValueError(f"robot {entry.name!r}: env name {entry.env.name!r} is taken by robot {other.name!r}")


def register_robot(entry: RobotEntry, *, replace: bool = False) -> RobotEntry:
    """Add a record (every generated table follows it).

    Raises:
        ValueError: the name (or its env name) is taken and not ``replace``,
            or the record is inconsistent.
        TypeError: not a RobotEntry.
    """
    _check(entry)
    if entry.name in ROBOTS and not replace:
        raise ValueError(f"robot {entry.name!r} is registered already (pass replace=True to replace it)")
    old = ROBOTS.pop(entry.name, None)
    if old is not None:
        _notify("removed", old)
    ROBOTS[entry.name] = entry
    _notify("added", entry)
    return entry


def unregister_robot(name: str) -> RobotEntry:
    """Remove a record (and with it its env id, planner task and expert).

    Raises:
        ValueError: no such robot.
    """
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; registered: {list(ROBOTS)}")
    entry = ROBOTS.pop(name)
    _notify("removed", entry)
    return entry


def subscribe(listener: Callable[[str, RobotEntry], None]) -> None:
    """Call ``listener("added" | "removed", entry)`` on every later change
    (for a layer that keeps state outside these views: Gymnasium's registry)."""
    if listener not in _LISTENERS:
        _LISTENERS.append(listener)


def _notify(event: str, entry: RobotEntry) -> None:
    for f in _LISTENERS:
        f(event, entry)


def resolve(reference: str, module: str) -> Any:
    """The object a record's reference names: ``"name"`` in ``module``, or
    ``"package.module:name"``.

    Raises:
        ValueError: nothing of that name (naming the reference).
    """
    target = reference if ":" in reference else f"{module}:{reference}"
    try:
        return pkgutil.resolve_name(target)
    except (ImportError, AttributeError, ValueError) as e:
        raise ValueError(f"robot registry: reference {reference!r} ({target}) names nothing: {e}") from e


class RegistryView(Mapping):
    """A read-only mapping generated from :data:`ROBOTS`: ``key(entry) ->
    make(entry)`` for every record whose ``key`` is not None, in registration
    order. Values are made on first use, once per record (a replaced record
    makes a new value)."""

    def __init__(self, key: Callable[[RobotEntry], Any], make: Callable[[RobotEntry], Any]):
        self._key, self._make = key, make
        self._cache: dict[Any, tuple[RobotEntry, Any]] = {}

    def _entries(self) -> dict[Any, RobotEntry]:
        out = {}
        for e in ROBOTS.values():
            k = self._key(e)
            if k is not None:
                out[k] = e
        return out

    def __getitem__(self, k):
        e = self._entries().get(k)
        if e is None:
            raise KeyError(k)
        hit = self._cache.get(k)
        if hit is None or hit[0] is not e:
            hit = self._cache[k] = (e, self._make(e))
        return hit[1]

    def __iter__(self) -> Iterator:
        return iter(self._entries())

    def __len__(self) -> int:
        return len(self._entries())

    def __contains__(self, k) -> bool:
        return k in self._entries()

    def __repr__(self) -> str:
        return f"RegistryView({list(self)})"
