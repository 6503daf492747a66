"""Native batched TrackLeg environments: ``gym.make_vec(id, num_envs=N)``.

:class:`TrackLegVectorEnv` steps N environments of one task with a single call
of the simulator's batched step (:meth:`trackleg_gym.sim.Simulator.step_batch`,
one compiled call per contact mode present) and the same functional core as
the scalar env (:class:`~trackleg_gym.envs.core.Core`), so that env ``i`` of a
vector env reset with ``seed`` follows the scalar env reset with ``seed + i``
through the same actions (a test checks it).

Autoreset (``metadata["autoreset_mode"]``, Gymnasium's
:class:`~gymnasium.vector.AutoresetMode`): ``NEXT_STEP`` (default, as
Gymnasium's own vector envs: the step after an episode ends resets that env
and ignores its action), ``SAME_STEP`` (reset within the ending step; the last
observation and info are in ``info["final_obs"]`` and ``info["final_info"]``)
or ``DISABLED`` (reset yourself with ``options={"reset_mask": ...}``).

Infos are a dict of arrays with a leading dimension N and a boolean mask
``"_<key>"`` per key (Gymnasium's vector convention): ``t``, ``mode``,
``is_success``, ``failure``, ``goal``, ``reward_<term>``, ``action_clipped``,
``action_clipped_total``, ``events`` (the step's contact events per env, a
tuple; the empty tuple when none) and
``contact_forces`` (``{contact: (N, 2) tangential, normal}``, masked by
contact).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import Core
from .options import EnvOptions, with_env_options
from .state import EnvState, StepResult, mode_groups
from .task import Task
from .tasks import get_task
from .tracking import TRACKING

__all__ = ["TrackLegVectorEnv"]

_MODES = {
    "next_step": AutoresetMode.NEXT_STEP, "nextstep": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP, "samestep": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}


def _autoreset_mode(mode) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str) and mode.lower() in _MODES:
        return _MODES[mode.lower()]
    raise ValueError(
        f"autoreset_mode = {mode!r} is not accepted; use gymnasium.vector.AutoresetMode or one of "
        f"'next_step', 'same_step', 'disabled'"
    )


class TrackLegVectorEnv(VectorEnv):
    """N environments of one TrackLeg task stepped together.

    Args:
        num_envs: N >= 1.
        task: the task, a key of :data:`~trackleg_gym.envs.tasks.TASKS` (every
            ``TrackLeg/<Name>-v0`` id passes ``task="<Name>"``) or a
            :class:`~trackleg_gym.envs.task.Task`.
        max_episode_steps: time limit in control steps (``gym.make_vec``
            passes the registered one; default the task's).
        autoreset_mode: :class:`~gymnasium.vector.AutoresetMode` or its name.
        render_mode: None or ``"rgb_array"`` (``render()`` returns a tuple of
            frames of the envs in ``render_envs``).
        render_envs: indices of the envs :meth:`render` draws.
        dt, reference, tracking, lookahead, start_noise, robot_kwargs,
        substeps, friction, reference_hold, width, height: as for the scalar
            env (see its docstring).

    Raises:
        ValueError: bad arguments.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20,
                "autoreset_mode": AutoresetMode.NEXT_STEP}
    task: Task

    @with_env_options
    def __init__(self, num_envs: int = 1, *, task: str | Task, max_episode_steps: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, render_envs: Sequence[int] = (0,),
                 **options):  # envs/options.py: EnvOptions
        (dt, reference, tracking, lookahead, start_noise, robot_kwargs, substeps, friction, reference_hold,
         width, height) = EnvOptions.parse(options, type(self).__name__).values()
        self.task = get_task(task)
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is not accepted: need an integer >= 1")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r} is not accepted; use one of "
                f"{self.metadata['render_modes']} or None"
            )
        steps = self.task.max_episode_steps if max_episode_steps is None else max_episode_steps
        if not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"max_episode_steps = {max_episode_steps!r} is not accepted: need >= 1")
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(steps)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        tracking = (reference is not None) if tracking is None else bool(tracking)
        self.core = Core(self.task, dt=dt, robot_kwargs=robot_kwargs, substeps=substeps,
                         friction=friction, tracking=tracking, lookahead=lookahead,
                         start_noise=start_noise, reference_hold=reference_hold, extension=TRACKING)
        self._default_ref = self.core.add_reference(reference) if reference is not None else -1
        self.dt = self.core.dt
        self.robot = self.core.robot
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.dt,
                         "autoreset_mode": self.autoreset_mode}
        self.render_mode = render_mode
        bad = [i for i in render_envs if not 0 <= int(i) < self.num_envs]
        if bad:
            raise ValueError(f"render_envs {list(render_envs)} has indices outside 0..{self.num_envs - 1}")
        self.render_envs = tuple(int(i) for i in render_envs)
        self._size = (int(width), int(height))
        self._renderer = None
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.core.nu,), np.float32)
        self.single_observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._state: EnvState | None = None
        self._autoreset = np.zeros(self.num_envs, bool)
        # one env: the scalar env's one-pass step (Core.step_one)
        self._one = self.num_envs == 1

    # ------------------------------------------------------------------ reset
    def _seeds(self, seed) -> list:
        N = self.num_envs
        if seed is None:
            return [None] * N
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(N)]
        seeds = list(seed)
        if len(seeds) != N:
            raise ValueError(f"seed list has {len(seeds)} entries; need num_envs = {N}")
        return seeds

    def _rng(self, i: int, seed) -> np.random.Generator:
        if seed is not None or self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(seed)
        return self._rngs[i]

    def _initial(self, idx: np.ndarray, seeds: list, opts: list) -> EnvState:
        rngs, rids = [], []
        for k, i in enumerate(idx):
            rid = int(self._state.ref_ids[i]) if self._state is not None else self._default_ref
            rids.append(rid if rid >= 0 else self._default_ref)
            rngs.append(self._rng(int(i), seeds[k]))
        return self.core.initial_batch(rngs, opts, rids, sim_states=self._one)

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None):
        """Reset all envs, or those in ``options["reset_mask"]``.

        Args:
            seed: None (keep each env's generator), an int (env i gets
                ``seed + i``) or a list of N seeds.
            options: applied to every env being reset (see the scalar env),
                plus ``reset_mask`` (bool (N,)) and ``per_env`` (a list of N
                option dicts, merged over the shared ones).

        Raises:
            ValueError: bad seeds or options.
        """
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        seeds = self._seeds(seed)
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        per_env = opts.pop("per_env", None)
        N = self.num_envs
        if mask is None:
            mask = np.ones(N, bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (N,) or mask.dtype != bool or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({N},) with a True")
            if self._state is None and not mask.all():
                raise ValueError("the first reset must reset every env (no reset_mask)")
        if per_env is not None:
            if len(per_env) != N or not all(isinstance(o, Mapping) for o in per_env):
                raise ValueError(f"options['per_env'] must be a list of {N} dicts")
        idx = np.flatnonzero(mask)
        env_opts = [{**opts, **(dict(per_env[i]) if per_env is not None else {})} for i in idx]
        new = self._initial(idx, [seeds[i] for i in idx], env_opts)
        if self._state is None:
            self._state = new
        else:
            self._state.assign(idx, new)
        self._autoreset[idx] = False
        self._maybe_prune()
        obs = self.core.observe(self._state)
        infos = self._infos(self._state, None, np.zeros(N, int))
        return obs, infos

    def _maybe_prune(self) -> None:
        if len(self.core.tables) > 2 * self.num_envs + 8:
            keep = (self._default_ref,) if self._default_ref >= 0 else ()
            self._state.ref_ids = self.core.prune_references(self._state.ref_ids, keep)
            self._default_ref = min(0, self._default_ref)

    # ------------------------------------------------------------------ step
    def step(self, actions):
        """Step every env (see the module docstring for autoreset).

        Raises:
            ValueError: actions of the wrong shape or not finite.
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        A, clipped = self.core.check_actions(actions, self.num_envs)
        N = self.num_envs
        S = self._state
        mode = self.autoreset_mode
        if mode == AutoresetMode.NEXT_STEP:
            reset_idx = np.flatnonzero(self._autoreset)
        else:
            if mode == AutoresetMode.DISABLED and self._autoreset.any():
                raise RuntimeError(
                    f"envs {np.flatnonzero(self._autoreset)[:10].tolist()} ended; with autoreset "
                    "DISABLED reset them with options={'reset_mask': ...} first"
                )
            reset_idx = np.zeros(0, int)
        step_idx = np.flatnonzero(~self._autoreset) if reset_idx.size else None  # None: all
        n_step = N if step_idx is None else step_idx.size
        res: StepResult | None = None
        if n_step:
            prev = S if step_idx is None else S.take(step_idx)
            rows = slice(None) if step_idx is None else step_idx
            if self._one and step_idx is None and S.sim_states is not None:
                new, res = S, self._step_one(S, A, clipped)
            else:
                new, res = self.core.advance(prev, A[rows], clipped[rows])
            res.truncated |= (new.steps >= self.max_episode_steps) & ~res.terminated
        if step_idx is None:
            self._state = S = new
            obs, rewards = res.obs, res.reward
            terminated, truncated = res.terminated.copy(), res.truncated.copy()
            info_clipped = clipped
        else:
            obs = np.empty((N, self.core.n_obs), np.float32)
            rewards = np.zeros(N)
            terminated = np.zeros(N, bool)
            truncated = np.zeros(N, bool)
            if n_step:
                S.assign(step_idx, new)
                obs[step_idx] = res.obs
                rewards[step_idx] = res.reward
                terminated[step_idx] = res.terminated
                truncated[step_idx] = res.truncated
            # the ended envs reset now (their actions are ignored): state and info rows of the reset
            rnew = self._initial(reset_idx, [None] * reset_idx.size, [{}] * reset_idx.size)
            S.assign(reset_idx, rnew)
            obs[reset_idx] = self.core.observe(rnew)
            info_clipped = clipped.copy()
            info_clipped[reset_idx] = 0
        infos = self._infos(S, res, info_clipped, step_idx)
        done = terminated | truncated
        if mode == AutoresetMode.SAME_STEP and done.any():
            d = np.flatnonzero(done)
            final_obs = np.full(N, None, dtype=object)
            for i in d:
                final_obs[i] = obs[i].copy()
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"] = {k: (v.copy() if isinstance(v, np.ndarray) else v)
                                   for k, v in infos.items() if not k.startswith("final")}
            infos["final_info"] = _mask_rows(infos["final_info"], done)
            infos["_final_info"] = done.copy()
            new = self._initial(d, [None] * d.size, [{}] * d.size)
            S.assign(d, new)
            obs[d] = self.core.observe(new)
            infos = _merge_rows(infos, self._infos(new, None, np.zeros(d.size, int)), d)
            self._autoreset[:] = False
        else:
            self._autoreset = done
        self._maybe_prune()
        return obs, rewards, terminated, truncated, infos

    def _step_one(self, S: EnvState, A: np.ndarray, clipped: np.ndarray) -> StepResult:
        """One env: :meth:`Core.step_one` on ``S`` (in place; ``A`` already
        clipped, so the clip count is added here) as a StepResult."""
        o, r, te, tr, info = self.core.step_one(S, A[0])
        S.clipped[0] += clipped[0]
        terms = {k: np.array([info[f"reward_{k}"]]) for k in _term_names(self.core)}
        return StepResult(obs=o[None], reward=np.array([r]), terms=terms, terminated=np.array([te]),
                          truncated=np.array([tr]), success=np.array([info["is_success"]]),
                          failure=[info["failure"]], events=[info["events"]])

    # ------------------------------------------------------------------ infos
    def _infos(self, S: EnvState, res: StepResult | None, clipped: np.ndarray,
               idx: np.ndarray | None = None) -> dict[str, Any]:
        """Infos of the N envs in ``S``; the step's results ``res`` are of the
        rows ``idx`` (None: all rows; the other rows get a reset's values)."""
        core = self.core
        N = S.q.shape[0]
        modes = S.modes
        mrow = core.mode_row
        mode = np.empty(N, object)
        first, inv = mode_groups(modes)  # by identity: most envs share a few Mode objects
        if len(first) == 1:
            mode[:] = mrow(modes[0])[1]
        else:
            texts = np.empty(len(first), object)
            texts[:] = [mrow(modes[i])[1] for i in first]
            mode[:] = texts[inv]
        failure = np.full(N, None, dtype=object)
        events = np.empty(N, object)
        events.fill(())  # no events: the empty tuple (immutable, so shared)
        success = np.zeros(N, bool)
        d: dict[str, Any] = {
            "t": S.t.copy(), "mode": mode, "is_success": success, "failure": failure,
            "goal": S.goal.copy(), "events": events,
            "action_clipped": np.asarray(clipped, int).copy(), "action_clipped_total": S.clipped.copy(),
        }
        for k in _term_names(core):
            d[f"reward_{k}"] = np.zeros(N)
        if res is not None:
            rows = np.arange(N) if idx is None else idx
            n = rows.size
            if res.failure.count(None) != n:
                for k, f in enumerate(res.failure):
                    if f is not None:
                        failure[rows[k]] = f
            evs = res.events
            if evs and evs.count([]) != n:
                for k, e in enumerate(evs):
                    if e:
                        events[rows[k]] = tuple(e)
            success[rows] = res.success
            for k, v in res.terms.items():
                d[f"reward_{k}"][rows] = v
        out: dict[str, Any] = {}
        for k, v in d.items():
            out[k] = v
            out[f"_{k}"] = np.ones(N, bool)
        cf = {}
        feats = S.feat
        for j, c in enumerate(core.contacts):
            cf[c] = S.forces[:, j, :].copy()
            cf[f"_{c}"] = feats[:, j] >= 0
        out["contact_forces"] = cf
        out["_contact_forces"] = np.ones(N, bool)
        return out

    # ------------------------------------------------------------------ access
    @property
    def state(self) -> dict[str, Any]:
        """Current ``{"q", "v", "modes", "t", "goal"}`` of all envs (copies)."""
        S = self._state
        if S is None:
            raise RuntimeError("call reset() first")
        return {"q": S.q.copy(), "v": S.v.copy(), "modes": list(S.modes), "t": S.t.copy(),
                "goal": S.goal.copy()}

    def render(self):
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = self.core.renderer(*self._size)
        return tuple(self.core.frame(self._renderer, self._state, i) for i in self.render_envs)

    def close_extras(self, **kwargs):
        self._renderer = None


def _term_names(core: Core) -> list[str]:
    return ["tracking" if core.tracking else "progress", "effort", "success", "failure"]


def _merge_rows(dst: dict, src: dict, idx: np.ndarray) -> dict:
    """Overwrite rows ``idx`` of the info arrays in ``dst`` with ``src`` (rows 0..)."""
    for k, v in src.items():
        if isinstance(v, dict):
            _merge_rows(dst[k], v, idx)
        elif k in dst and isinstance(v, np.ndarray):
            dst[k][idx] = v
    return dst


def _mask_rows(d: dict, mask: np.ndarray) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _mask_rows(v, mask)
        elif k.startswith("_") and isinstance(v, np.ndarray) and v.dtype == bool:
            out[k] = v & mask
        else:
            out[k] = v
    return out
