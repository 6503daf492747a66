"""A stable-baselines3 ``VecEnv`` over the native batched environment.

SB3 trains on :class:`~trackleg_gym.envs.vector.TrackLegVectorEnv` directly
(one batched simulator call per step, no subprocesses)::

    from trackleg_gym.envs.sb3 import make_sb3
    venv = make_sb3("TrackLeg/TrackedEllipse-v0", num_envs=64)   # VecMonitor(SB3VecEnv)
    model = stable_baselines3.PPO("MlpPolicy", venv)

SB3's conventions are kept: ``step_wait`` returns ``(obs, rewards, dones,
infos)`` with one info dict per env; an ended env is reset at once and its
last observation is ``info["terminal_observation"]``; ``info["TimeLimit.truncated"]``
marks a time-limit end; ``info["is_success"]`` feeds SB3's success-rate logging.
``info_keys`` chooses which further per-env entries (``failure``, ``mode``,
``reward_<term>``, ...) are copied into the dicts (building 1024 dicts per step
costs a little, so the default is short).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as e:  # pragma: no cover - optional dependency
    raise ImportError(
        f"the SB3 adapter needs stable-baselines3 ({e}); install it with "
        "pip install 'trackleg-gym[training]'"
    ) from e

from gymnasium.vector import AutoresetMode

from .vector import TrackLegVectorEnv

__all__ = ["SB3VecEnv", "make_sb3"]

_DEFAULT_KEYS = ("failure",)


class SB3VecEnv(VecEnv):
    """stable-baselines3 ``VecEnv`` adapter of a :class:`TrackLegVectorEnv`.

    Args:
        venv: the batched env; its autoreset mode must be ``SAME_STEP`` (use
            :func:`make_sb3`).
        info_keys: per-env info entries copied into SB3's info dicts besides
            ``is_success``, ``TimeLimit.truncated`` and ``terminal_observation``.

    Raises:
        ValueError: a vector env with another autoreset mode, or an unknown info key.
    """

    def __init__(self, venv: TrackLegVectorEnv, info_keys: Sequence[str] = _DEFAULT_KEYS):
        venv = getattr(venv, "unwrapped", venv)
        if not isinstance(venv, TrackLegVectorEnv):
            raise ValueError(f"venv {venv!r} is not a TrackLegVectorEnv (use make_sb3(env_id, num_envs))")
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"SB3VecEnv needs autoreset_mode SAME_STEP, not {venv.autoreset_mode}; "
                "make it with make_sb3(env_id, num_envs) or gym.make_vec(..., autoreset_mode='same_step')"
            )
        self.venv = venv
        self.info_keys = tuple(info_keys)
        self.render_mode = venv.render_mode
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.metadata = {**venv.metadata, "render_modes": ["rgb_array"] if venv.render_mode else []}
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ VecEnv API
    def reset(self):
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        opts = self._options
        per_env = opts if any(opts) else None
        obs, infos = self.venv.reset(seed=seeds, options={"per_env": per_env} if per_env else None)
        self.reset_infos = self._dicts(infos, None)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_async() must be called before step_wait()")
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        dicts = self._dicts(infos.get("final_info", infos) if dones.any() else infos, dones)
        for i, d in enumerate(dicts):
            d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if dones[i]:
                d["terminal_observation"] = infos["final_obs"][i]
        return obs, rewards.astype(np.float32), dones, dicts

    def _dicts(self, infos: dict, dones) -> list[dict[str, Any]]:
        N = self.num_envs
        ok = infos["is_success"]
        out = [{"is_success": bool(ok[i])} for i in range(N)]
        for k in self.info_keys:
            if k not in infos:
                raise ValueError(f"info key {k!r} is not provided; available: "
                                 f"{sorted(x for x in infos if not x.startswith('_'))}")
            v = infos[k]
            for i in range(N):
                out[i][k] = v[i]
        return out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        idx = self._get_indices(indices)
        val = getattr(self.venv, attr_name)
        return [val for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = self._get_indices(indices)
        out = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [out for _ in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        frames = self.venv.render()
        return list(frames)


def make_sb3(env_id: str, num_envs: int, *, info_keys: Sequence[str] = _DEFAULT_KEYS, monitor: bool = True,
             **kwargs):
    """The batched env ``gym.make_vec(env_id, num_envs)`` (native, same-step
    autoreset) as a stable-baselines3 ``VecEnv``.

    Args:
        env_id: a ``TrackLeg/<Name>-v0`` id.
        num_envs: batched envs.
        info_keys: per-env info entries copied into SB3's info dicts (see
            :class:`SB3VecEnv`).
        monitor: wrap the adapter in SB3's ``VecMonitor``, so that SB3 logs
            ``rollout/ep_rew_mean``, ``ep_len_mean`` (and ``success_rate``
            from ``info["is_success"]``) and ``info["episode"]`` holds each
            ended episode's return ``r``, length ``l`` and time ``t``.
            ``False`` gives the bare :class:`SB3VecEnv` (for wrappers that
            restart episodes themselves; put a ``VecMonitor`` above them).
        **kwargs: environment arguments (``reference``, ``tracking``, ``dt``, ...).

    Returns:
        ``VecMonitor(SB3VecEnv)`` or the bare :class:`SB3VecEnv`.
    """
    import gymnasium as gym

    kwargs.setdefault("autoreset_mode", AutoresetMode.SAME_STEP)
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    adapter = SB3VecEnv(venv, info_keys=info_keys)
    if not monitor:
        return adapter
    from stable_baselines3.common.vec_env import VecMonitor

    return VecMonitor(adapter)
