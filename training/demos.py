"""Expert demonstrations: seeded goal draws, planned, converted to what the env sees.

For each seed: the environment's ``reset(seed=seed)`` draws the goal and the
(perturbed) start state; the :class:`~training.experts.Expert` plans from that
exact state to that goal (warm-started from the nearest goal this worker has
solved, then from the default guess if that fails); the plan becomes

* a :class:`~trackleg_gym.envs.tracking.Reference` (times, states, controls),
* the tracking environment's observations along the plan at ``t_k = k dt``
  (the plan's own interpolant for the robot state, the env's
  :class:`~trackleg_gym.envs.tracking.ReferenceTable` for the reference part),
  continued at the final state for ``reference_hold`` s (the env's episode
  goes on that long after the reference ends),
* normalized actions: the mean planned control over each control period
  (the simulator holds an action for one period), divided by the effort limits.

Those actions are then replayed through the tracking env from the episode's
start (its reference the plan), and what the env returns is stored: its
observations, rewards, terminations, truncations and scalar infos. The
episode ends where the env ends it (on success, failure, or the reference's
end plus ``reference_hold``), so the stored observations are the env's own,
not the plan's interpolant (which :func:`plan_observations` still gives).

Episodes are stored as in :mod:`training.dataset` (one ``.npz`` per seed,
written atomically by the worker that made it), so an interrupted run resumes
without losing or duplicating an episode. Failed plans are stored with their
status. ``generate(..., executor="ray")`` runs the same worker function on Ray.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import (
    Dataset,
    DatasetMeta,
    Episode,
    clean_stale,
    episode_path,
    existing_seeds,
    load_demos,
    read_manifest,
    record_checksum,
    verify_episode,
    write_episode,
    write_meta,
)
from .executors import die_with_parent  # re-exported; the pools' initializer
from .experts import Expert, ExpertSettings, holding_control, mean_controls

__all__ = ["DemoConfig", "GenerationReport", "generate", "make_episode", "reference_from_result",
           "plan_observations", "load_demos", "Dataset", "Episode", "tracking_env_kwargs",
           "replay_episode", "env_transitions", "die_with_parent"]

DEFAULT_LOOKAHEAD = (1, 5, 10)


DEMO_ACTORS = ("tvlqr", "open-loop")


@dataclass(frozen=True)
class DemoConfig:
    """What a demonstration run makes (the same for every worker).

    Attributes:
        env_id: TrackLeg environment id.
        expert: planner settings.
        lookahead: tracking env look-ahead (control steps).
        start_noise: start perturbation of the env's reset (None = the env's).
        robot_kwargs: robot parameter overrides.
        reference_hold: s the episode goes on after the reference (the env's
            default, 1 s); the demo holds the final state and control.
        actor: what acts in the env while the episode is recorded: "tvlqr"
            (default: the plan's control plus TVLQR feedback on the env's
            true state, :class:`training.baselines.TVLQR`; the stored actions
            are the executed ones, near the plan and corrected where the
            simulated robot drifts from it) or "open-loop" (the plan's
            controls replayed; on robots whose open loop drifts off the plan,
            e.g. the double pendulum and the bicycles, those episodes fail and
            teach a policy to ignore the reference).
    """

    env_id: str
    expert: ExpertSettings = ExpertSettings()
    lookahead: tuple[int, ...] = DEFAULT_LOOKAHEAD
    start_noise: float | None = None
    robot_kwargs: Mapping[str, Any] = field(default_factory=dict)
    reference_hold: float = 1.0
    actor: str = "tvlqr"

    def __post_init__(self):
        if self.actor not in DEMO_ACTORS:
            raise ValueError(f"actor={self.actor!r}: accepted {', '.join(map(repr, DEMO_ACTORS))}")

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keyword arguments of the tracking env (without the reference)."""
        return tracking_env_kwargs(self.lookahead, self.start_noise, self.robot_kwargs, self.reference_hold)

    def key(self) -> tuple:
        return (self.env_id, self.expert, tuple(self.lookahead), self.start_noise,
                tuple(sorted(self.robot_kwargs.items())), self.reference_hold, self.actor)


def tracking_env_kwargs(lookahead=DEFAULT_LOOKAHEAD, start_noise=None, robot_kwargs=None,
                        reference_hold: float = 1.0) -> dict[str, Any]:
    kw: dict[str, Any] = {"tracking": True, "lookahead": [int(k) for k in lookahead],
                          "reference_hold": float(reference_hold)}
    if start_noise is not None:
        kw["start_noise"] = float(start_noise)
    if robot_kwargs:
        kw["robot_kwargs"] = dict(robot_kwargs)
    return kw


@dataclass(frozen=True)
class GenerationReport:
    """What :func:`generate` did.

    Attributes:
        out: the dataset directory.
        requested: seeds asked for.
        skipped: seeds that already had an episode (resume).
        written: seeds written in this run.
        failed: (seed, status) of the plans that failed in this run.
        seconds: wall time.
    """

    out: str
    requested: int
    skipped: int
    written: int
    failed: tuple[tuple[int, str], ...]
    seconds: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# ------------------------------------------------------------------ conversion
def reference_from_result(result):
    """The env :class:`Reference` of a plan: node times made strictly
    increasing (at a mode switch the repeated instant keeps the new phase's
    node), controls at the nodes, the start mode."""
    from trackleg_gym.envs.tracking import Reference

    t = np.asarray(result.t, float)
    keep = np.ones(t.size, bool)
    keep[:-1] = np.diff(t) > 1e-12
    return Reference(t=t[keep] - t[0], q=np.asarray(result.q)[keep], v=np.asarray(result.v)[keep],
                     u=np.asarray(result.u)[keep], mode=result.modes[0])


def _forces(core, robot, mode, q, v, u) -> np.ndarray:
    dyn = robot.dynamics(mode)
    if dyn.nc == 0:
        return np.zeros((len(core.contacts), 2))
    _, lam = dyn.forward(q, v, u)
    return core.forces_row(dyn.contact_forces(q, lam))


def plan_observations(core, result, reference, dt: float, hold_steps: int):
    """Observations, actions and states of the tracking env along a plan.

    Args:
        core: the tracking env's ``Core`` (``env.unwrapped.core``).
        result: the planner Result.
        reference: its :class:`Reference` (as given to the env).
        dt: control period.
        hold_steps: extra steps at the final state after the plan's end.

    Returns:
        dict of t (T+1,), observations (T+1, O), actions (T, nu), ref_q,
        ref_v (T+1, nq), ref_u (T, nu), modes (T+1,) str.
    """
    from trackleg_gym.envs.base import EnvState
    from trackleg_gym.envs.tracking import ReferenceTable

    robot = core.robot
    table = ReferenceTable.build(core, reference)
    n_plan = table.n_steps
    T = n_plan + hold_steps
    t_end = float(result.t[-1] - result.t[0])
    tk = np.arange(T + 1) * dt
    tp = np.minimum(tk, t_end) + float(result.t[0])
    s = result.interpolate(tp)
    q, v = np.array(s.q), np.array(s.v)
    v[tk >= t_end - 1e-12] = result.v[-1]  # at rest after the end
    modes = [robot.mode(result.modes[result.phase_at(float(x))]) for x in tp]
    # after the plan: the control that holds the final state at rest (the
    # plan's last node control need not; its acceleration there is free)
    u_hold = holding_control(robot, modes[-1], q[-1])
    u = mean_controls(result, tp[:-1], dt, after=u_hold)
    u[tk[:-1] >= t_end - 1e-12] = u_hold
    forces = np.zeros((T + 1, len(core.contacts), 2))
    forces[0] = _forces(core, robot, modes[0], q[0], v[0], np.zeros(robot.nu))  # as at reset
    for k in range(1, T + 1):
        forces[k] = _forces(core, robot, modes[k], q[k], v[k], u[k - 1])
    saved = list(core.tables)
    try:
        core.tables = [table]
        vals = dict(q=q, v=v, modes=modes, t=tk.copy(), steps=np.arange(T + 1),
                    goal=np.repeat(table.goal[None], T + 1, axis=0), potential=np.zeros(T + 1),
                    hold=np.zeros(T + 1, int), forces=forces, clipped=np.zeros(T + 1, int),
                    ref_ids=np.zeros(T + 1, int))
        names = {f.name for f in dataclasses.fields(EnvState)}
        if "feat" in names:  # contact feature index per contact (newer envs cache it)
            vals["feat"] = core.features(modes)
        st = EnvState(**{k: val for k, val in vals.items() if k in names})
        obs = core.observe(st)
    finally:
        core.tables = saved
    limits = np.asarray(robot.effort_limits, float)
    actions = np.clip(u / limits, -1.0, 1.0).astype(np.float32)
    return {"t": tk, "observations": obs, "actions": actions, "ref_q": q, "ref_v": v, "ref_u": u,
            "modes": [str(m) for m in modes], "goal": table.goal}


# ------------------------------------------------------------------ workers
_WORKER: dict[tuple, Any] = {}
# the cold plans' IPOPT progress sink of an in-process run (generate with one
# local worker sets it to the progress bar's; worker processes have none)
_PLAN_PROGRESS: list = [None]


def _worker_state(cfg: DemoConfig):
    key = cfg.key()
    st = _WORKER.get(key)
    if st is None:
        import gymnasium as gym

        import trackleg_gym  # noqa: F401

        kw = {}
        if cfg.start_noise is not None:
            kw["start_noise"] = cfg.start_noise
        if cfg.robot_kwargs:
            kw["robot_kwargs"] = dict(cfg.robot_kwargs)
        env = gym.make(cfg.env_id, **kw)
        tenv = gym.make(cfg.env_id, **cfg.env_kwargs())
        expert = Expert(cfg.env_id, cfg.expert, robot=env.unwrapped.robot)
        st = (env, tenv, expert)
        _WORKER.clear()  # one config per worker at a time
        _WORKER[key] = st
    return st


def make_episode(cfg: DemoConfig, seed: int) -> dict[str, Any]:
    """Plan and convert one episode (the arrays of :mod:`training.dataset`)."""
    env, tenv, expert = _worker_state(cfg)
    _, _ = env.reset(seed=int(seed))
    st = env.unwrapped.state
    q0, v0, mode, goal = st["q"], st["v"], st["mode"], st["goal"]
    data: dict[str, Any] = {"seed": int(seed), "goal": goal, "start_q": q0, "start_v": v0}
    try:
        res, attempts = expert.plan(goal, q0, v0, mode, progress=_PLAN_PROGRESS[0])
    except ValueError as e:  # the task could not be built from this start (reported, not dropped)
        data.update(status=f"task error: {e}", success=False, attempts=[])
        return data
    data.update(status=res.status, success=bool(res.success), attempts=attempts,
                objective=float(res.objective))
    data.update(plan_t=res.t, plan_q=res.q, plan_v=res.v, plan_u=res.u,
                plan_mode=np.array([res.modes[int(p)] for p in res.phase]))
    if not res.success:
        if attempts:
            attempts[-1]["violations"] = [str(v) for v in res.violations[:5]]
        return data
    core = tenv.unwrapped.core
    ref = reference_from_result(res)
    hold = int(round(cfg.reference_hold / core.dt))
    conv = plan_observations(core, res, ref, core.dt, hold)
    ctrl = None
    if cfg.actor == "tvlqr":
        from .baselines import TVLQR

        ctrl = TVLQR()
    data.update(env_transitions(tenv, ref, q0, v0, str(res.modes[int(res.phase[0])]), int(seed), conv, ctrl))
    return data


def _scalar_infos(infos: list[dict]) -> dict[str, np.ndarray]:
    """The infos' scalar entries as arrays (None as ""); keys with any
    non-scalar value (dicts, arrays, lists) are left out."""
    keys = [k for k in infos[0] if all(k in d for d in infos)]
    out = {}
    for k in keys:
        vals = [d[k] for d in infos]
        if all(v is None or isinstance(v, str) for v in vals):
            out[k] = np.array(["" if v is None else v for v in vals], dtype=np.str_)
        elif all(isinstance(v, (bool, np.bool_)) for v in vals):
            out[k] = np.array(vals, bool)
        elif all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in vals):
            out[k] = np.array(vals, float if any(isinstance(v, (float, np.floating)) for v in vals) else np.int64)
    return out


def env_transitions(tenv, reference, q0, v0, mode: str, seed: int, conv: Mapping[str, Any],
                    controller=None) -> dict[str, Any]:
    """Run a plan through the tracking env and record what it returns.

    The actions are the plan's (``conv["actions"]``), or, with
    ``controller`` (a baseline bound to ``tenv`` after the reset, e.g.
    :class:`training.baselines.TVLQR`), the controller's at each visited
    state; the stored actions are the executed ones either way.

    Args:
        tenv: the tracking env (the dataset's kwargs).
        reference: the plan's :class:`Reference`.
        q0, v0, mode: the episode's start state and mode.
        seed: the reset seed.
        conv: :func:`plan_observations` of the plan (actions, ref_q, ...).

    Returns:
        t, observations (T+1), actions (T), ref_q, ref_v (T+1), ref_u (T),
        rewards, terminations, truncations (T) and infos (T+1 arrays), T
        being where the env ends the episode (at most the plan's length).
    """
    obs, info = tenv.reset(seed=int(seed), options={
        "reference": reference, "state": {"q": q0, "v": v0, "mode": mode}, "noise": 0.0})
    actions = np.asarray(conv["actions"], np.float32)
    if controller is not None:
        from .baselines import PlanSamples

        controller.bind(tenv, PlanSamples.from_observations(tenv.unwrapped.core.dt, conv))
    O, R, TE, TR, I, A = [obs], [], [], [], [info], []
    for k in range(len(actions)):
        a = actions[k] if controller is None else np.asarray(controller.act(obs), np.float32)
        A.append(a)
        obs, r, te, tr, info = tenv.step(a)
        O.append(obs)
        R.append(r)
        TE.append(te)
        TR.append(tr)
        I.append(info)
        if te or tr:
            break
    T = len(R)
    return {"t": np.asarray(conv["t"])[: T + 1], "observations": np.array(O, np.float32),
            "actions": np.array(A, np.float32).reshape(T, -1), "ref_q": np.asarray(conv["ref_q"])[: T + 1],
            "ref_v": np.asarray(conv["ref_v"])[: T + 1], "ref_u": np.asarray(conv["ref_u"])[:T],
            "rewards": np.array(R, float), "terminations": np.array(TE, bool),
            "truncations": np.array(TR, bool), "infos": _scalar_infos(I)}




def _demo_worker(args) -> tuple[int, str, bool, str, str]:
    """Module-level worker: make one episode, write it atomically; returns
    (seed, status, success, file, sha256)."""
    from .dataset import file_sha256

    die_with_parent()
    cfg, seed, out = args
    t0 = time.perf_counter()
    data = make_episode(cfg, seed)
    data.setdefault("attempts", [])
    data["attempts"] = list(data["attempts"]) + [{"wall_time": time.perf_counter() - t0}]
    path = write_episode(out, data)
    return int(seed), str(data["status"]), bool(data["success"]), str(path), file_sha256(path)


def _meta(cfg: DemoConfig) -> DatasetMeta:
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    env = gym.make(cfg.env_id, **cfg.env_kwargs())
    core = env.unwrapped.core
    r = core.robot
    meta = DatasetMeta(
        env_id=cfg.env_id, dt=float(core.dt), obs_dim=int(env.observation_space.shape[0]),
        act_dim=int(env.action_space.shape[0]), coordinates=tuple(r.coordinates),
        actuators=tuple(r.actuators), effort_limits=tuple(float(x) for x in r.effort_limits),
        env_kwargs=cfg.env_kwargs(), planner=cfg.expert.as_dict(),
        extra={"obs_names": core.obs_names, "reference_hold": cfg.reference_hold, "actor": cfg.actor},
    )
    env.close()
    return meta


def generate(
    env_id: str,
    episodes: int,
    out: str | Path,
    seed: int = 0,
    workers: int = 1,
    executor: str = "local",
    progress: bool = True,
    config: DemoConfig | None = None,
) -> GenerationReport:
    """Make (or complete) a demos dataset: seeds ``seed .. seed + episodes - 1``.

    Seeds that already have an episode file are skipped (resume); stale
    temporary files are removed first. Interrupting (Ctrl-C) keeps every
    episode already written.

    Args:
        env_id: a TrackLeg id with a planner expert.
        episodes: number of episodes (seeds).
        out: dataset directory.
        seed: first seed.
        workers: processes (local pool, or Ray CPUs).
        executor: "local" or "ray".
        progress: show a tqdm bar.
        config: demo settings (default: ``DemoConfig(env_id)``).

    Raises:
        ValueError: bad arguments, or ``out`` holds another env's dataset.
    """
    from . import executors

    if int(episodes) < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    if int(seed) < 0:
        raise ValueError(f"seed={seed} must be >= 0")
    if executor not in executors.EXECUTORS:
        raise ValueError(f"executor {executor!r}: accepted {executors.EXECUTORS}")
    cfg = config or DemoConfig(env_id)
    if cfg.env_id != env_id:
        raise ValueError(f"config is for {cfg.env_id!r}, not {env_id!r}")
    from .experts import GOAL_TASKS

    if env_id not in GOAL_TASKS:
        raise ValueError(f"no planner expert for {env_id!r}; available: {sorted(GOAL_TASKS)}")
    out = Path(out)
    t0 = time.perf_counter()
    write_meta(out, _meta(cfg))
    clean_stale(out)
    want = list(range(int(seed), int(seed) + int(episodes)))
    have = set(existing_seeds(out))
    manifest = read_manifest(out)
    for sd in sorted(have & set(want)):  # resume trusts only files that check out
        problem = verify_episode(out, sd, manifest)
        if problem is not None:
            bad = episode_path(out, sd)
            warnings.warn(f"{bad}: {problem}; making it again", stacklevel=2)
            bad.unlink(missing_ok=True)
            have.discard(sd)
    todo = [s for s in want if s not in have]
    written, failed = [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(want), initial=len(want) - len(todo), desc=f"demos {env_id}", unit="ep")
        if int(workers) == 1 and executor == "local":
            def _sink(d, bar=bar):
                if d["iteration"] % 5 == 0:
                    bar.set_postfix_str(f"plan it {d['iteration']} obj {d['objective']:.3g} "
                                        f"inf {d['infeasibility']:.1e}", refresh=True)
            _PLAN_PROGRESS[0] = _sink
    try:
        for (_, _s, _o), (sd, status, ok, path, sha) in executors.run(
                _demo_worker, [(cfg, s, str(out)) for s in todo], workers, executor):
            record_checksum(out, path, sha)
            written.append(sd)
            if not ok:
                failed.append((sd, status))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(failed=len(failed))
    finally:
        _PLAN_PROGRESS[0] = None
        if bar is not None:
            bar.close()
    return GenerationReport(out=str(out), requested=len(want), skipped=len(want) - len(todo),
                            written=len(written), failed=tuple(failed),
                            seconds=time.perf_counter() - t0)


def replay_episode(episode: Episode, env, steps: int | None = None):
    """Step a tracking env with an episode's actions from its start.

    ``env`` is a tracking env of the dataset's id and kwargs; it is reset with
    the episode's reference and exact start state (no noise). Returns
    (observations (k+1, O), infos) of the replay.
    """
    ref = {"t": _strict(episode.plan_t)[0], "q": episode.plan_q[_strict(episode.plan_t)[1]],
           "v": episode.plan_v[_strict(episode.plan_t)[1]], "u": episode.plan_u[_strict(episode.plan_t)[1]],
           "mode": str(episode.plan_mode[0])}
    obs, info = env.reset(seed=episode.seed, options={
        "reference": ref, "state": (episode.start_q, episode.start_v, str(episode.plan_mode[0])),
        "noise": 0.0})
    out, infos = [obs], [info]
    n = episode.steps if steps is None else min(int(steps), episode.steps)
    for k in range(n):
        obs, _, term, trunc, info = env.step(episode.actions[k])
        out.append(obs)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), infos


def _strict(t):
    t = np.asarray(t, float)
    keep = np.ones(t.size, bool)
    keep[:-1] = np.diff(t) > 1e-12
    return t[keep] - t[0], keep
