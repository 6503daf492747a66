"""The package's named warnings (and the exceptions every layer may raise).

Bad input raises :class:`ValueError` or :class:`TypeError` naming the value and
what is accepted (see ``docs/reliability.md``). The warnings below say when
the package degrades or repairs itself; each is issued at most once per cause
and process.

This module imports nothing from the package, so every layer may use it.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["CacheWarning", "DegradedWarning", "NAMED_ERRORS", "TracklegWarning", "interruptible"]


@contextlib.contextmanager
def interruptible():
    """Turn a Ctrl-C during long CasADi calls back into ``KeyboardInterrupt``.

    CasADi catches an interrupt inside its C++ code (IPOPT's callbacks,
    ``nlpsol`` construction, code generation) and returns a failed status or
    raises a ``RuntimeError`` that a fallback would take for a solver or
    compiler failure; the caller (a demo run, a table) must stop instead. In
    the main thread only (signal handlers live there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit = []
    prev = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        hit.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    except KeyboardInterrupt:
        raise
    except BaseException as e:
        # CasADi turned the interrupt into its own error (a RuntimeError, a
        # failed status's exception): that is the interrupt, not a failure a
        # fallback may take (a demo run went on to its end and exited 0)
        if hit:
            raise KeyboardInterrupt("interrupted during a CasADi call") from e
        raise
    finally:
        signal.signal(signal.SIGINT, prev)
    if hit:
        raise KeyboardInterrupt("interrupted during a CasADi call")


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
