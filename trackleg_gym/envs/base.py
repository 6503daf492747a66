"""The scalar Gymnasium env :class:`TrackLegEnv` (and the env layer's public names).

The env is split, following Gymnasium's functional-env design, into the task
(:mod:`trackleg_gym.envs.task`), the state records
(:mod:`trackleg_gym.envs.state`), the functional core that steps and evaluates
a batch of N states (:mod:`trackleg_gym.envs.core`) and this gym class, which
runs the core with N = 1. The names of those modules are re-exported here.
"""

from __future__ import annotations

import os
import sys
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .core import Core, build_robot_and_sim
from .manual import EnvManual
from .options import EnvOptions, with_env_options
from .state import Current, EnvState, StepResult, mode_groups, pick, scatter_list
from .task import G, ObsEntry, Task, wrap
from .tasks import get_task
from .tracking import TRACKING, plain_spec, reference_data

__all__ = ["Core", "Current", "EnvState", "G", "ObsEntry", "StepResult", "Task", "TrackLegEnv", "build_robot_and_sim",
           "mode_groups", "pick", "scatter_list", "wrap"]


# ----------------------------------------------------------------------------- scalar env
def _has_display() -> bool:
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class TrackLegEnv(gym.Env):
    __doc__ = EnvManual("""A TrackLeg environment: one robot and its task (``TrackLegEnv(task=...)``).

    Every ``TrackLeg/<Name>-v0`` id makes this class with ``task="<Name>"``
    (a key of :data:`~trackleg_gym.envs.tasks.TASKS`, or a
    :class:`~trackleg_gym.envs.task.Task`). An env's ``__doc__`` is its
    manual, generated from the robot's record, the task and the observation
    entries (``trackleg_gym.envs.manual.manual(env_id)``); its "Arguments"
    section documents the constructor's options.
    """)

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    task: Task

    def __new__(cls, *args, goal_conditioned: bool = False, **kwargs):
        if not goal_conditioned:
            return super().__new__(cls)
        from .goal import GoalConditioned  # Dict observations and compute_reward (HER)

        return GoalConditioned(cls(*args, **kwargs))

    @with_env_options
    def __init__(self, render_mode: str | None = None, *, task: str | Task,
                 goal_conditioned: bool = False,  # True: see __new__ and envs/goal.py
                 **options):  # envs/options.py: EnvOptions
        self.task = get_task(task)
        (dt, reference, tracking, lookahead, start_noise, robot_kwargs, substeps, friction, reference_hold,
         width, height) = EnvOptions.parse(options, type(self).__name__).values()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r} is not accepted; use one of {self.metadata['render_modes']} or None"
            )
        # reference_data: a planner result becomes plain arrays (picklable)
        self._kwargs = dict(render_mode=render_mode, task=task, dt=dt, reference=reference_data(reference),
                            tracking=tracking,
                            lookahead=tuple(lookahead), start_noise=start_noise,
                            robot_kwargs=dict(robot_kwargs or {}), substeps=substeps,
                            friction=friction, reference_hold=reference_hold, width=width,
                            height=height)
        tracking = (reference is not None) if tracking is None else bool(tracking)
        self.core = Core(self.task, dt=dt, robot_kwargs=robot_kwargs, substeps=substeps,
                         friction=friction, tracking=tracking, lookahead=lookahead,
                         start_noise=start_noise, reference_hold=reference_hold, extension=TRACKING)
        self._ref_id = self.core.add_reference(reference) if reference is not None else -1
        self.dt = self.core.dt
        self.robot = self.core.robot
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.dt}
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (self.core.nu,), np.float32)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self._state: EnvState | None = None
        self._renderer = None
        self._size = (int(width), int(height))
        self.frames: deque = deque(maxlen=100)  # "human" mode without a display: the last 100 frames
        self._figure = None

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = self.core.initial(self.np_random, options, self._ref_id)
        if self.core.tracking:
            self._ref_id = int(state.ref_ids[0])
            self.core.tables = [self.core.tables[self._ref_id]]  # keep only the one in use
            self._ref_id = state.ref_ids[0] = 0
        self._state = state
        obs = self.core.observe(state)[0]
        info = self.core.info_one(state)
        info["goal_named"] = self.task.describe_goal(state.goal[0])
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        out = self.core.step_one(self._state, action)
        if self.render_mode == "human":
            self.render()
        return out

    @property
    def spec(self):
        return self.__dict__.get("_spec")

    @spec.setter
    def spec(self, spec) -> None:  # spec.kwargs keep the reference as plain data (JSON, picklable)
        self.__dict__["_spec"] = plain_spec(spec)

    # ------------------------------------------------------------------ state access
    @property
    def state(self) -> dict[str, Any]:
        """Current ``{"q", "v", "mode", "t", "goal"}`` (copies)."""
        s = self._require_state()
        return {"q": s.q[0].copy(), "v": s.v[0].copy(), "mode": s.modes[0], "t": float(s.t[0]),
                "goal": s.goal[0].copy()}

    @property
    def reference(self):
        """The current reference table (tracking) or None."""
        if not self.core.tracking or self._ref_id < 0:
            return None
        return self.core.tables[self._ref_id]

    def _require_state(self) -> EnvState:
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._state

    # ------------------------------------------------------------------ rendering
    def _frame(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = self.core.renderer(*self._size)
        return self.core.frame(self._renderer, self._require_state(), 0)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; make the env with render_mode='rgb_array' or 'human'"
            )
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def _show(self, frame: np.ndarray) -> None:
        """'human' mode: a matplotlib window when a display exists, otherwise
        the frame is appended to :attr:`frames` (headless CI)."""
        if self._figure is None and _has_display():
            try:
                import matplotlib

                if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo", "template"):
                    import matplotlib.pyplot as plt

                    plt.ion()
                    fig, ax = plt.subplots()
                    ax.axis("off")
                    self._figure = (plt, fig, ax.imshow(frame))
            except Exception:  # noqa: BLE001 - no usable GUI backend: keep frames instead
                self._figure = None
        if self._figure is not None:
            plt, fig, im = self._figure
            im.set_data(frame)
            fig.canvas.draw_idle()
            plt.pause(1.0 / self.metadata["render_fps"])
        else:
            self.frames.append(frame)

    def close(self):
        if self._figure is not None:
            plt, fig, _ = self._figure
            plt.close(fig)
            self._figure = None
        self._renderer = None

    # ------------------------------------------------------------------ pickling
    def __getstate__(self):
        s = self._state
        snap = None
        if s is not None:
            snap = {k: getattr(s, k) for k in EnvState.ARRAYS}
            snap["modes"] = [str(m) for m in s.modes]
            snap["sim_states"] = list(s.sim_states)
        tables = self.core.tables if self.core.tracking else []
        return {"kwargs": self._kwargs, "state": snap, "np_random": self._np_random,
                "np_random_seed": self._np_random_seed, "spec": self.spec, "tables": tables,
                "ref_id": self._ref_id, "frames": list(self.frames)}

    def __setstate__(self, d):
        kw = dict(d["kwargs"])
        self.__init__(**kw)
        self._np_random, self._np_random_seed = d["np_random"], d["np_random_seed"]
        self.spec = d["spec"]
        self.core.tables = list(d["tables"])
        self._ref_id = d["ref_id"]
        self.frames.extend(d["frames"])
        snap = d["state"]
        if snap is not None:
            snap = dict(snap)
            snap["modes"] = [self.robot.mode(m) for m in snap["modes"]]
            self._state = EnvState(**snap)
