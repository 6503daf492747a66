"""The keyword arguments every TrackLeg env takes, declared once.

The scalar env (:class:`~trackleg_gym.envs.base.TrackLegEnv`) and the batched
one (:class:`~trackleg_gym.envs.vector.TrackLegVectorEnv`) accept the same
options; their constructors take ``**options`` and read them through
:meth:`EnvOptions.parse`, and :func:`with_env_options` gives each constructor
the signature with the options as keyword-only parameters (for ``help()``,
``inspect`` and editors). Their meaning is documented in the envs' manuals
("Arguments", ``envs/tasks.py``).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["EnvOptions", "with_env_options"]


@dataclass(frozen=True)
class EnvOptions:
    """The env options and their defaults (see the envs' "Arguments")."""

    dt: float | None = None
    reference: Any = None
    tracking: bool | None = None
    lookahead: Sequence[int] = (1, 5, 10)
    start_noise: float | None = None
    robot_kwargs: Mapping[str, Any] | None = None
    substeps: int | None = None
    friction: float | None = None
    reference_hold: float = 1.0
    width: int = 640
    height: int = 360

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def parse(cls, options: Mapping[str, Any], who: str = "env") -> EnvOptions:
        """The options from a constructor's ``**options``; an unknown name is
        a TypeError naming it and the accepted ones."""
        unknown = sorted(set(options) - set(cls.names()))
        if unknown:
            raise TypeError(f"{who}: unexpected keyword argument(s) {', '.join(map(repr, unknown))}; "
                            f"accepted: {', '.join(cls.names())}")
        return cls(**options)

    def values(self) -> tuple:
        """The options in declaration order (no copies: a reference stays the object given)."""
        return tuple(getattr(self, n) for n in self.names())


def with_env_options(init):
    """Decorate ``__init__(self, ..., **options)``: its signature shows the
    :class:`EnvOptions` fields as keyword-only parameters in place of ``**options``."""
    sig = inspect.signature(init)
    params = [p for p in sig.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    taken = {p.name for p in params}
    extra = [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=f.type)
             for f in dataclasses.fields(EnvOptions) if f.name not in taken]
    init.__signature__ = sig.replace(parameters=params + extra)
    return init
