"""trackleg-gym: planar wheel-leg and track-leg robots.

``import trackleg_gym`` registers the ``TrackLeg/...-v0`` Gymnasium
environments (string entry points: nothing heavy is imported until an env is
made).
"""

from __future__ import annotations

from . import geometry, robots, terrain
from .model import Mode, Robot

__all__ = ["geometry", "terrain", "robots", "Mode", "Robot", "__version__"]
__version__ = "0.1.0"


def __getattr__(name):  # lazy subpackages
    if name in ("sim", "envs", "render"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(name)


try:  # registration lives in envs/registration.py (no heavy imports there)
    from .envs.registration import register_envs as _register

    _register()
except ImportError:  # pragma: no cover - envs not built yet
    pass
