"""Registration of the ``TrackLeg/<Name>-v0`` environments.

Called by ``import trackleg_gym``. It imports only Gymnasium's registry: the
entry points are strings (``module:Class``), so nothing heavy is built until
an environment is made, specs serialize and subprocess vector envs work.
Calling :func:`register_envs` again is a no-op.
"""

from __future__ import annotations

__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "register_envs"]

#: name -> registered time limit (control steps of the default dt = 0.05 s)
MAX_EPISODE_STEPS = {
    "WheelRamp": 200,
    "RollingEllipse": 200,
    "TrackedEllipse": 200,
    "TrackedDoublePendulum": 200,
    "TrackedBicycle": 400,
    "WheeledBicycle": 400,
    "ArticulatedUGV": 400,
}

ENV_IDS = tuple(f"TrackLeg/{name}-v0" for name in MAX_EPISODE_STEPS)


def register_envs() -> None:
    """Register every TrackLeg environment (idempotent)."""
    from gymnasium.envs.registration import register, registry

    for name, steps in MAX_EPISODE_STEPS.items():
        env_id = f"TrackLeg/{name}-v0"
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point=f"trackleg_gym.envs.tasks:{name}Env",
            vector_entry_point=f"trackleg_gym.envs.vector:{name}VectorEnv",
            max_episode_steps=steps,
        )
