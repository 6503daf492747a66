"""Goal-conditioned observations: what hindsight relabelling (HER) needs.

``gym.make("TrackLeg/<Name>-v0", goal_conditioned=True)`` wraps the env in
:class:`GoalConditioned`: the observation becomes a ``Dict`` of

============== ======================================================================
key            content
============== ======================================================================
observation    the flat observation without its goal entries (``goal_* = goal - achieved``)
achieved_goal  the task's goal coordinates where the robot is now (``Task.goal_names``,
               float64, physical units)
desired_goal   this episode's goal (float64)
============== ======================================================================

and :meth:`GoalConditioned.compute_reward` ``(achieved_goal, desired_goal,
info)`` gives the step's reward for any desired goal, vectorized over a batch
(``info`` a dict, or an array/list of dicts, one per row). The step reward *is*
``compute_reward(obs["achieved_goal"], obs["desired_goal"], info)``; with the
episode's own goal it equals the flat env's reward up to rounding (the terms
are regrouped), and with a relabelled goal it equals the reward the flat env
would have given had that been the episode's goal (a test replays both).

How the reward is split into goal-dependent and goal-free parts (every task
of the package has this form):

* progress: the potential is ``-sum|goal - achieved| + psi(state)``; ``info``
  keeps the previous achieved goal and ``shaping = psi_new - psi_prev``.
* success: the flat env pays ``success_bonus`` once the goal has been
  "reached at rest" for ``hold_steps`` consecutive steps; reached means
  either a goal-free condition alone (``at_goal`` true even for a far goal,
  e.g. the UGV's two wheels on the upper level) or a goal-free condition
  and ``max|goal - achieved| < tolerance``. ``info`` keeps, for the last
  ``hold_steps`` steps, both flags and the achieved goals.
* effort and failure do not depend on the goal (``info["reward_effort"]``,
  ``info["reward_failure"]``).

SB3's ``HerReplayBuffer`` hands ``compute_reward`` the stored infos only with
``replay_buffer_kwargs=dict(copy_info_dict=True)``; without them it raises a
``ValueError`` that says so.

Tracking envs (``reference=``) are not goal-conditioned: their goal is the
reference, so ``goal_conditioned=True`` with tracking is refused.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["GoalConditioned"]

_FAR = 1.0e3  # m: a goal this far off is never "close"
_GOAL_BOUND = 1.0e3  # bounds of the goal boxes (the env fails at |x| beyond its limit well before)


class GoalConditioned(gym.Wrapper):
    """A TrackLeg env with ``Dict(observation, achieved_goal, desired_goal)``
    observations and a vectorized :meth:`compute_reward` (see the module doc).

    Args:
        env: a non-tracking ``TrackLegEnv`` (the unwrapped env, as
            ``gym.make(id, goal_conditioned=True)`` builds it).

    Raises:
        ValueError: a tracking env or not a TrackLeg env.
    """

    def __init__(self, env: gym.Env):
        core = getattr(getattr(env, "unwrapped", env), "core", None)
        if core is None or not hasattr(core, "evaluator"):
            raise ValueError(f"env {env!r} is not a TrackLeg env")
        if core.tracking:
            raise ValueError("goal_conditioned=True is not accepted for a tracking env (reference=... or "
                             "tracking=True): its goal is the reference; use one or the other")
        super().__init__(env)
        self.core = core
        task = core.task
        goal_names = {e.name for e in task.goal_obs_entries(core)}
        keep = [i for i, e in enumerate(core.entries) if e.name not in goal_names]
        self._keep = np.array(keep, int)
        self.hold_steps = int(core.hold_steps)
        self.tolerance = float(task.tolerance)
        self.success_bonus = float(task.success_bonus)
        ng = core.ng
        gbox = spaces.Box(-_GOAL_BOUND, _GOAL_BOUND, (ng,), np.float64)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(core.obs_low[self._keep], core.obs_high[self._keep], dtype=np.float32),
            "achieved_goal": gbox,
            "desired_goal": gbox,
        })
        self._window: deque = deque(maxlen=self.hold_steps)
        self._prev_ach = np.zeros(ng)
        self._prev_psi = 0.0

    def __getstate__(self):  # the env pickles itself; the rest is rebuilt from it
        return {"env": self.env, "window": list(self._window), "prev": (self._prev_ach, self._prev_psi)}

    def __setstate__(self, d):
        self.__init__(d["env"])
        self._window.extend(d["window"])
        self._prev_ach, self._prev_psi = d["prev"]

    # ------------------------------------------------------------------ probes of the state
    def _probe(self):
        """(achieved (ng,), psi, free, near, rest) at the env's current state,
        from the env's own compiled evaluator: rows for the episode goal, a
        goal at the achieved point and a far goal."""
        c = self.core
        st = self.env.unwrapped._state
        g = st.goal[0]
        Y1 = st.evaluated  # the step's own evaluation (episode goal), when the env kept it
        if Y1 is None:
            Y1 = c.evaluator(st.q, st.v, st.goal, st.feat, st.forces[:, :, 1], np.zeros((1, c.nu)))
        s = c._esl
        ach = Y1[0, s["ach"]].astype(float)
        goals = np.stack([ach, ach + _FAR])
        Y = c.evaluator(np.repeat(st.q, 2, 0), np.repeat(st.v, 2, 0), goals, np.repeat(st.feat, 2, 0),
                        np.repeat(st.forces[:, :, 1], 2, 0), np.zeros((2, c.nu)))
        at = Y[:, s["at_goal"]][:, 0] > 0.5
        rest = bool(Y1[0, s["rest"]][0] > 0.5)
        pot = float(Y1[0, s["pot"]][0])
        psi = pot + float(np.sum(np.abs(g - ach)))
        return ach, psi, pot, bool(at[1]), bool(at[0]), rest

    def _dict_obs(self, obs, ach) -> dict[str, np.ndarray]:
        g = self.env.unwrapped._state.goal[0]
        b = _GOAL_BOUND
        return {"observation": np.asarray(obs, np.float32)[self._keep],
                "achieved_goal": np.clip(np.nan_to_num(ach, nan=0.0), -b, b).astype(np.float64),
                "desired_goal": np.clip(g, -b, b).astype(np.float64)}

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        ach, psi, _, _, _, _ = self._probe()
        self._window.clear()
        self._prev_ach, self._prev_psi = ach, psi
        return self._dict_obs(obs, ach), info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        st = self.env.unwrapped._state
        ach, psi, pot, free, near, rest = self._probe()
        failed = info.get("failure") is not None
        frozen = failed and float(st.potential[0]) != pot  # a numerical failure: progress 0, potential kept
        ok = rest and not failed
        self._window.append((ok and free, ok and near, ach))
        H = self.hold_steps
        pad = H - len(self._window)
        info = dict(info)
        info["achieved_goal_prev"] = self._prev_ach.copy()
        info["shaping"] = 0.0 if frozen else psi - self._prev_psi
        info["progress_frozen"] = bool(frozen)
        info["hold_free"] = np.array([False] * pad + [w[0] for w in self._window])
        info["hold_near"] = np.array([False] * pad + [w[1] for w in self._window])
        info["hold_achieved"] = np.concatenate([np.zeros((pad, len(ach))),
                                                np.array([w[2] for w in self._window]).reshape(-1, len(ach))])
        if not frozen:
            self._prev_ach, self._prev_psi = ach, psi
        d = self._dict_obs(obs, ach)
        reward = self.compute_reward(d["achieved_goal"], d["desired_goal"], info)
        return d, float(reward), terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The reward of the last step for ``desired_goal`` (see the module doc).

        Args:
            achieved_goal: (ng,) or (B, ng) achieved goals after the step
                (``obs["achieved_goal"]``).
            desired_goal: the same shape: the goals to reward.
            info: the step's info dict, or a sequence/array of B of them.

        Returns:
            A float for one goal, else (B,) float64.
        """
        A = np.asarray(achieved_goal, float)
        single = A.ndim == 1
        A = np.atleast_2d(A)
        D = np.atleast_2d(np.asarray(desired_goal, float))
        infos = [info] if isinstance(info, dict) else list(np.asarray(info, dtype=object).ravel())
        if not (A.shape == D.shape and A.shape[0] == len(infos)):
            raise ValueError(f"achieved_goal {A.shape}, desired_goal {D.shape} and {len(infos)} info(s) "
                             "do not match: need (B, ng), (B, ng) and B infos")
        if not all(isinstance(i, dict) and "achieved_goal_prev" in i for i in infos):
            raise ValueError("compute_reward needs the step's info dicts (they carry the goal-free reward "
                             "terms); SB3's HerReplayBuffer passes them only with "
                             "replay_buffer_kwargs=dict(copy_info_dict=True)")
        if len(infos) == 1:  # one info (the step itself): the same arrays, without stacking
            i = infos[0]
            prev = np.asarray(i["achieved_goal_prev"], float).reshape(1, -1)
            shaping, frozen = np.array([i["shaping"]], float), np.array([i["progress_frozen"]], bool)
            effort, failure = np.array([i["reward_effort"]], float), np.array([i["reward_failure"]], float)
            free = np.asarray(i["hold_free"], bool).reshape(1, -1)
            near = np.asarray(i["hold_near"], bool).reshape(1, -1)
            HA = np.asarray(i["hold_achieved"], float)[None]
        else:
            prev = np.stack([np.asarray(i["achieved_goal_prev"], float) for i in infos])
            shaping = np.array([i["shaping"] for i in infos], float)
            frozen = np.array([i["progress_frozen"] for i in infos], bool)
            effort = np.array([i["reward_effort"] for i in infos], float)
            failure = np.array([i["reward_failure"] for i in infos], float)
            free = np.stack([np.asarray(i["hold_free"], bool) for i in infos])
            near = np.stack([np.asarray(i["hold_near"], bool) for i in infos])
            HA = np.stack([np.asarray(i["hold_achieved"], float) for i in infos])
        progress = -np.abs(D - A).sum(axis=1) + np.abs(D - prev).sum(axis=1) + shaping
        progress = np.where(frozen, 0.0, progress)
        with np.errstate(invalid="ignore"):
            close = np.max(np.abs(D[:, None, :] - HA), axis=2) < self.tolerance
        success = np.all(free | (near & close), axis=1)
        r = progress + effort + self.success_bonus * success + failure
        return float(r[0]) if single else r
