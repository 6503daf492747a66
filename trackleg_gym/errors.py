"""The package's named warnings (and the exceptions every layer may raise).

Bad input raises :class:`ValueError` or :class:`TypeError` naming the value and
what is accepted (see ``docs/reliability.md``). The warnings below say when
the package degrades or repairs itself; each is issued at most once per cause
and process.

This module imports nothing from the package, so every layer may use it.
"""

from __future__ import annotations

__all__ = ["CacheWarning", "DegradedWarning", "NAMED_ERRORS", "TracklegWarning"]


class TracklegWarning(RuntimeWarning):
    """Base class of the package's warnings."""


class CacheWarning(TracklegWarning):
    """A compile-cache file was damaged (size or hash differ from its manifest,
    or it failed to load in a child process) and is rebuilt."""


class DegradedWarning(TracklegWarning):
    """A slower fallback is used (e.g. the compiled C path is unavailable and
    CasADi's virtual machine evaluates the step instead); the message gives the reason."""


NAMED_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError)
"""Exceptions bad input may raise at a public boundary of the lower layers
(``planners.PlanningError`` and ``OSError`` for files are added by the layers
and the command line that raise them)."""
