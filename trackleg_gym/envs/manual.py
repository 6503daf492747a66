"""The environments' manuals, generated from the env itself.

Every TrackLeg env is a :class:`~trackleg_gym.envs.base.TrackLegEnv` told its
task by name, so the manual (Gymnasium's convention: the env's docstring,
with Description, Action Space, Observation Space, Rewards, Starting State,
Episode End, Arguments and Version History) is written per env from what
defines it: the description in the robot's record
(:class:`~trackleg_gym.robots.registry.EnvEntry`), the action table from the
robot's actuators and limits, the observation table from the core's
:class:`~trackleg_gym.envs.task.ObsEntry` list (name, unit, bounds,
description), and the goal, success, failure and start texts from the task
(:meth:`~trackleg_gym.envs.task.Task.doc_goal` and its siblings, numbers
read from its fields). ``env.unwrapped.__doc__`` is that manual
(:class:`EnvManual`); :func:`manual` gives it for an id.
"""

from __future__ import annotations

import textwrap
from typing import TYPE_CHECKING, Any

from ..robots.registry import ROBOTS

if TYPE_CHECKING:
    from .core import Core

__all__ = ["EnvManual", "manual", "manual_of"]

_COMMON_REWARDS = """
    ``reward = progress + effort + success + failure``, each term in ``info``
    as ``reward_<term>``:

{progress}
    * ``effort``: ``-{effort:g} * dt * mean(a**2)`` over the normalized actions ``a``;
    * ``success``: +1 on the step that ends the episode in success;
    * ``failure``: -1 on the step that ends it in failure.

    With a reference (``gym.make(id, reference=...)``) ``progress`` is replaced
    by ``tracking = dt * exp(-E)``, ``E`` the squared tracking error of the
    base position (per 0.25 m), the non-wheel link angles (per 0.25 rad, mean)
    and the base velocity (per 1 m/s, times 0.1)."""

_COMMON_END = """
    The episode is *terminated* on success - {success}, at rest
    (centre-of-mass speed < {rest_speed:g} m/s and every link's angular rate < {rest_rate:g} rad/s),
    held for {hold:g} s - or on failure: {failures}a numerical failure of the
    simulator, or the base leaving the terrain (|x| > 500 m). ``info["failure"]``
    says which (``None`` otherwise) and ``info["is_success"]`` whether it
    succeeded. It is *truncated* by the registered time limit
    (``max_episode_steps`` = {steps}, {seconds:g} s at the default ``dt``) and,
    when tracking, ``reference_hold`` s after the reference's end."""

_COMMON_ARGS = """
    ``gym.make("TrackLeg/{name}-v0", **kwargs)`` accepts:

    * ``render_mode``: ``None``, ``"rgb_array"`` (H x W x 3 uint8 frames) or
      ``"human"`` (a matplotlib window if a display exists, otherwise the
      last 100 frames kept in ``env.unwrapped.frames``);
    * ``dt``: control period, s (default 0.05; ``metadata["render_fps"]`` is
      ``1 / dt``; the time limit counts control steps);
    * ``reference``: a planned trajectory to track - a
      :class:`~trackleg_gym.envs.tracking.Reference`, an object with ``t, q, v,
      u`` attributes (a planner result, a simulator rollout), a dict with those
      keys, a tuple ``(t, q, v, u)`` or the path of an ``.npz`` file with them
      (``q, v`` of shape (K, nq), ``u`` (K, nu) or (K-1, nu), physical units);
      ``tracking=True`` makes a tracking env whose references come from
      ``reset(options={{"reference": ...}})``;
    * ``lookahead``: reference look-ahead, control steps (default (1, 5, 10));
    * ``start_noise``: half-width of the uniform start perturbation (default 0.02);
    * ``robot_kwargs``: overrides of the robot's parameters (``robots.load``);
    * ``substeps``, ``friction``: passed to :class:`trackleg_gym.sim.Simulator`;
    * ``reference_hold``: s after the reference's end before truncation (1.0);
    * ``width``, ``height``: frame size, pixels (640 x 360).

    ``reset(seed=..., options=...)`` options: ``goal`` (absolute goal
    coordinates {goal}), ``state`` (start ``(q, v[, mode])`` used as given;
    see ``trackleg_gym.sim.project_state``), ``noise`` (start perturbation for
    this reset), ``reference`` (tracking envs). Unknown keys or bad values raise
    ``ValueError``.

    ``gym.make_vec("TrackLeg/{name}-v0", num_envs=N)`` gives the batched
    :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`."""

_COMMON_START = """
    The robot's rest state in its default contact mode ({mode}), with every
    body coordinate and velocity (not the wheel contact coordinates) perturbed
    uniformly by up to ``start_noise`` ({noise:g} m, rad, m/s, rad/s) from the
    env's ``np_random`` and projected back onto the contact constraints; with a
    reference, its first state (perturbed the same way). {goal}"""

_VERSIONS = """
    * v0: initial version."""


def _fill(paragraph: str) -> str:
    """One paragraph, re-wrapped at 80 columns with the manual's indent."""
    return "\n" + textwrap.fill(" ".join(paragraph.split()), 80, initial_indent="    ", subsequent_indent="    ")


def _refill_last(text: str) -> str:
    """``text`` with its plain paragraphs re-wrapped (lists kept as they are)."""
    return "\n\n".join(p if p.lstrip().startswith("* ") else _fill(p).lstrip("\n")
                       for p in text.split("\n\n"))


def _progress(task) -> str:
    item = (f"* ``progress``: the increase of the task's potential this step (m; the potential is minus "
            f"the goal distance{task.doc_potential()});")
    return textwrap.fill(item, 80, initial_indent="    ", subsequent_indent="      ")


def _description(core: Core) -> str:
    task = core.task
    text = next((e.env.description for e in ROBOTS.values()
                 if e.env is not None and e.env.name == task.name and e.env.description), "")
    text = text or (type(task).__doc__ or task.name).strip()
    return textwrap.fill(" ".join(text.split()), 76, subsequent_indent="    ")


def _actions(core: Core) -> str:
    spec = core.robot.spec
    n_torque = 1 if spec.base_torque_limit > 0 else 0
    n_track = sum(1 for e in spec.ellipses if e.tracked and e.drive_limit > 0)
    units = ["N m"] * n_torque + ["N"] * n_track
    rows = []
    for i, (name, lim) in enumerate(zip(core.robot.actuators, core.robot.effort_limits)):
        unit = units[i] if i < len(units) else "N m"
        rows.append(f"    | {i} | {name} | {float(lim):g} {unit} |\n")
    return "".join(rows)


def _observations(core: Core) -> str:
    rows = ["    | index | name | unit | bounds | description |\n", "    |---|---|---|---|---|\n"]
    for i, e in enumerate(core.entries):
        rows.append(f"    | {i} | {e.name} | {e.unit} | {e.low:g} .. {e.high:g} | {e.doc} |\n")
    return "".join(rows)


def _failures(core: Core) -> str:
    task = core.task
    out = ""
    if task.fall_reason:
        out += f"{task.fall_reason} (a fall), "
    if task.forbidden_rods:
        rods = ", ".join(task.forbidden_rods)
        out += f"a link of {rods} touching the terrain, " if len(task.forbidden_rods) > 1 else \
            f"the {rods} touching the terrain, "
    return out


def manual_of(core: Core) -> str:
    """The manual of the env whose core is ``core``."""
    task = core.task
    steps = task.max_episode_steps
    return f"""{_description(core)}

    ## Action Space

    ``Box(-1, 1, ({core.nu},), float32)``; action ``a`` is scaled by the
    actuator limits, ``u = a * robot.effort_limits`` (out-of-range values are
    clipped and counted in ``info["action_clipped"]``; NaN or a wrong shape
    raises ``ValueError``):

    | index | actuator | limit |
    |---|---|---|
{_actions(core)}
    ## Observation Space

    ``Box(low, high, float32)`` with these finite bounds; values are clipped to
    them. Angles are world angles of the link frames, given as sine and
    cosine; normal forces are in robot weights; zero for a contact not in touch.

{_observations(core)}
    With a reference, the tracking entries follow (see
    :func:`~trackleg_gym.envs.tracking.tracking_entries`): the reference's
    base position relative to the robot's, link angles (sin, cos), angular
    rates, base velocity and track speeds at the current step and at each
    look-ahead step, the reference's normalized control now, and the time left
    in the reference.

    ## Rewards
{_COMMON_REWARDS.format(progress=_progress(task), effort=task.effort_weight)}

    ## Starting State
{_fill(_COMMON_START.format(mode=str(core.robot.mode(None)), noise=task.start_noise,
                            goal=" ".join(filter(None, (task.doc_start(), task.doc_goal())))))}

    ## Episode End
{_fill(_COMMON_END.format(success=task.doc_success(), rest_speed=task.rest_speed, rest_rate=task.rest_rate,
                          hold=task.hold_time, failures=_failures(core), steps=steps, seconds=steps * task.dt))}

    ## Arguments
{_refill_last(_COMMON_ARGS.format(name=task.name, goal=task.doc_goal_option()))}

    ## Version History
{_VERSIONS}
    """


def manual(env_id: str) -> str:
    """The manual of a registered env (``gym.make(env_id).unwrapped.__doc__``)."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return manual_of(env.unwrapped.core)
    finally:
        env.close()


class EnvManual:
    """The ``__doc__`` of the env class: the generic text on the class, the
    env's manual (:func:`manual_of`) on an instance."""

    def __init__(self, text: str):
        self.text = text

    def __get__(self, obj: Any, cls=None) -> str:
        core = None if obj is None else getattr(obj, "__dict__", {}).get("core")
        return self.text if core is None else manual_of(core)
