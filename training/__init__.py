"""The learning layer: the planner as expert (issue 6).

* :mod:`training.demos` — demonstrations: seeded goal draws planned by the
  collocation planner, converted to env observations and normalized actions,
  stored one ``.npz`` per episode (format in :mod:`training.dataset`).
* :mod:`training.bc`, :mod:`training.dagger`, :mod:`training.rl` — behaviour
  cloning, DAgger with the planner as expert, and stable-baselines3 PPO/SAC.
* :mod:`training.baselines` — open-loop replay and time-varying LQR.
* :mod:`training.evaluate` — held-out evaluation, plots and GIFs.
* :mod:`training.policy` — the one-file policy; :func:`load_policy`.
* :mod:`training.pipeline` — plan, demos, BC, DAgger, evaluate, GIF in one call.

Heavy modules (torch, SB3, the planner) are imported lazily.
"""

from __future__ import annotations

import importlib

__all__ = ["load_policy", "Policy", "demos", "dataset", "bc", "dagger", "rl", "baselines",
           "evaluate", "experts", "policy", "linearize", "executors", "pipeline"]

_SUBMODULES = {"demos", "dataset", "bc", "dagger", "rl", "baselines", "evaluate", "experts",
               "policy", "linearize", "executors", "pipeline", "cli"}


def load_policy(path):
    """Load a policy file written by :meth:`training.policy.Policy.save`.

    Returns a :class:`~training.policy.Policy` with ``.act(obs)`` and the SB3-style
    ``.predict(obs, deterministic=True)``; ``.env_id`` and ``.make_env(reference)``
    give the environment it was trained in.
    """
    from .policy import load_policy as _load

    return _load(path)


def __getattr__(name):
    if name == "Policy":
        from .policy import Policy

        return Policy
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'training' has no attribute {name!r}")
