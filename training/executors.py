"""Run one function over many seeds: in this process, a local process pool, or Ray.

``run(fn, items, workers, executor)`` yields ``(item, result)`` as each
finishes (any order). ``fn`` must be a module-level function (picklable); it
runs in long-lived worker processes, so a worker may keep caches (the
planner's compiled NLP, solved neighbours for warm starts) in module globals.

On ``KeyboardInterrupt`` the pending work is cancelled and the workers are
stopped; what a worker had finished stays finished (demo episodes are written
by the worker itself, atomically).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

__all__ = ["EXECUTORS", "run", "WorkerPool", "die_with_parent"]

_GUARDED = False

EXECUTORS = ("local", "ray")


def _serial(fn, items) -> Iterator[tuple[Any, Any]]:
    for it in items:
        yield it, fn(it)


def die_with_parent() -> None:
    """Make this worker process end when the process that started it dies
    (SIGKILL included): Linux's parent-death signal, and a watchdog thread
    that polls the parent id (other platforms, and a parent gone before the
    signal was armed). A no-op in a main process and when armed already."""
    global _GUARDED
    import multiprocessing as mp

    if _GUARDED or mp.parent_process() is None:
        return
    _GUARDED = True
    import os
    import signal
    import sys
    import threading

    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # gone already
        os._exit(1)

    def _watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=_watch, name="die-with-parent", daemon=True).start()


def _new_pool(workers: int) -> cf.ProcessPoolExecutor:
    ctx = mp.get_context("spawn")  # no fork after torch/CasADi threads started
    # every worker ends with its parent (a SIGKILLed parent leaves no orphans
    # that go on writing episodes)
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=die_with_parent)


def _stop(ex: cf.ProcessPoolExecutor, futs) -> None:
    procs = list((getattr(ex, "_processes", None) or {}).values())
    for f in futs:
        f.cancel()
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:  # stop the running episodes too (files are atomic)
        if p.is_alive():
            p.terminate()


class WorkerPool:
    """A local process pool kept across several :meth:`run` calls (e.g. the
    rounds of DAgger), so the workers keep their caches (compiled NLPs, envs)
    from one call to the next. ``workers=1`` runs in this process. Use as a
    context manager; an exception (Ctrl-C) inside stops the workers."""

    def __init__(self, workers: int = 1):
        if int(workers) < 1:
            raise ValueError(f"workers={workers} must be >= 1")
        self.workers = int(workers)
        self._ex = _new_pool(self.workers) if self.workers > 1 else None

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """Yield ``(item, fn(item))`` as they finish."""
        items = list(items)
        if self._ex is None:
            yield from _serial(fn, items)
            return
        futs = {self._ex.submit(fn, it): it for it in items}
        try:
            for f in cf.as_completed(futs):
                yield futs[f], f.result()
        except BaseException:
            _stop(self._ex, futs)
            self._ex = None
            raise

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True)
            self._ex = None

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self._ex is not None:
            _stop(self._ex, ())
            self._ex = None
        self.close()


def _pool(fn, items, workers: int) -> Iterator[tuple[Any, Any]]:
    ex = _new_pool(workers)
    futs = {}
    try:
        futs = {ex.submit(fn, it): it for it in items}
        for f in cf.as_completed(futs):
            yield futs[f], f.result()
    except BaseException:
        _stop(ex, futs)
        raise
    ex.shutdown(wait=True)


def _ray(fn, items, workers: int) -> Iterator[tuple[Any, Any]]:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ValueError("executor 'ray' needs Ray: pip install 'trackleg-gym[ray]'") from e
    if not ray.is_initialized():
        ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(fn)
    refs = {remote.remote(it): it for it in items}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                yield refs[r], ray.get(r)
    except BaseException:
        for r in pending:
            ray.cancel(r, force=True)
        raise


def run(fn: Callable[[Any], Any], items: Iterable[Any], workers: int = 1,
        executor: str = "local") -> Iterator[tuple[Any, Any]]:
    """Apply ``fn`` to every item; yields ``(item, fn(item))`` as they finish.

    Args:
        fn: a module-level function.
        items: picklable arguments.
        workers: processes (``local``: 1 = this process, no pool; ``ray``:
            the CPUs of a Ray started here when none is running).
        executor: ``"local"`` or ``"ray"``.

    Raises:
        ValueError: unknown executor, or workers < 1.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor {executor!r}: accepted {EXECUTORS}")
    if int(workers) < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    items = list(items)
    if executor == "ray":
        return _ray(fn, items, int(workers))
    if int(workers) == 1 or len(items) <= 1:
        return _serial(fn, items)
    return _pool(fn, items, int(workers))
