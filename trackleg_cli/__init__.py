"""The ``trackleg`` command, above every layer.

Each layer contributes its subcommands through a module with a
``register(subparsers)`` function; this package, which no layer imports,
only wires them together (see :data:`trackleg_gym.layers.LAYERS`):
``trackleg_gym.cli_model`` (robots, render-robot, demo), ``trackleg_gym.sim.cli``
(simulate), ``trackleg_gym.envs.cli`` (render), ``planners.cli`` (plan, table1)
and ``training.cli`` (demos, train, evaluate).

Before a command starts, :func:`main` checks what it can without doing the
work (see ``docs/reliability.md``): every number given is finite, every output
path (``--out``, ``--json``, ``--gif``, ``--plot``, ``--save-samples``) can be
created and written, every input path (``--demos``, ``--init``, ``--bc``,
``--reference``, a policy file) exists. Every error, then or later, is one
line ``trackleg COMMAND: error: ...`` on stderr and exit status 2, never a
traceback (``TRACKLEG_TRACEBACK=1`` shows it).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import tempfile
from pathlib import Path

# numpy/scipy's OpenBLAS runs LAPACK calls on small matrices (the 26 x 26
# matrix exponentials and least squares of TVLQR, the simulator's impact
# solves) on every core; on a busy 2-core machine a 26 x 26 expm took 9.4 ms
# instead of 0.16 ms with one thread. Every matrix here is small, so one
# thread is the default; set OPENBLAS_NUM_THREADS to override. (Set before
# numpy is first imported, which the subcommand modules do.)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main", "build_parser", "check_output_path", "check_input_path"]

_MODULES = (
    "trackleg_gym.cli_model",
    "trackleg_gym.sim.cli",
    "trackleg_gym.envs.cli",
    "planners.cli",
    "training.cli",
)

# (command, option dest) -> "dir" or "file"; a dest not listed is a file.
_OUTPUTS = ("out", "json", "gif", "plot", "save_samples")
_DIR_OUTPUTS = {("demo", "out"), ("plan", "out"), ("table1", "out"), ("demos", "out"), ("pipeline", "out")}
# input option dest -> "dir" or "file"
_INPUTS = {"demos": "dir", "init": "file", "bc": "file", "reference": "file"}
# positional policy arguments: dest -> names that are not files
_POLICY_ARGS = {"controller": ("open-loop", "tvlqr", "expert", "zero", "random"),
                "policy": ("random", "zero", "pd")}


class CommandError(ValueError):
    """A command-line argument that cannot work (raised before the command starts)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trackleg",
        description="Plan, simulate and learn the motion of planar wheel-leg and track-leg robots.",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _MODULES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:  # a layer not installed/built yet
            if e.name and mod.startswith(e.name):
                continue
            raise
        m.register(sub)
    return p


def _option(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _nearest_existing(p: Path) -> Path:
    a = p
    while not os.path.lexists(a):
        if a.parent == a:
            break
        a = a.parent
    return a


def _probe_dir(d: Path) -> str | None:
    """None if a file can be created in the directory ``d``, else why not."""
    try:
        with tempfile.TemporaryFile(dir=d, prefix=".trackleg-probe-"):
            pass
    except OSError as e:
        return e.strerror or str(e)
    return None


def check_output_path(path, kind: str = "file", option: str = "--out") -> Path:
    """Raise :class:`CommandError` unless ``path`` can be written as a ``kind``
    (``"file"`` or ``"dir"``): an existing one must be of that kind and
    writable, a new one's nearest existing ancestor a directory in which a file
    can be created (a real probe: a read-only mount, ``/proc`` or a path under
    a regular file all fail it, also for root, whom permission bits do not stop)."""
    p = Path(os.path.expanduser(str(path)))
    if str(path) == "":
        raise CommandError(f"{option} is empty; need a path")
    if p.exists():
        if kind == "dir":
            if not p.is_dir():
                raise CommandError(f"{option} {str(path)!r} is not accepted: it exists and is not a directory")
            why = _probe_dir(p)
            if why:
                raise CommandError(f"{option} {str(path)!r} is not writable ({why})")
            return p
        if p.is_dir():
            raise CommandError(f"{option} {str(path)!r} is not accepted: it is a directory; need a file name")
        try:
            with open(p, "ab"):
                pass
        except OSError as e:
            raise CommandError(f"{option} {str(path)!r} is not writable ({e.strerror or e})") from None
        why = _probe_dir(p.parent)  # results are written next to it and renamed over it
        if why:
            raise CommandError(f"{option} {str(path)!r}: its directory is not writable ({why})")
        return p
    anc = _nearest_existing(p)
    if not anc.is_dir():
        raise CommandError(f"{option} {str(path)!r} cannot be created: {str(anc)!r} is not a directory")
    why = _probe_dir(anc)
    if why:
        raise CommandError(f"{option} {str(path)!r} cannot be created: no file can be created in "
                           f"{str(anc)!r} ({why})")
    return p


def check_input_path(path, kind: str = "file", option: str = "--in") -> Path:
    """Raise :class:`CommandError` unless ``path`` exists as a ``kind`` and can be read."""
    p = Path(os.path.expanduser(str(path)))
    if not p.exists():
        raise CommandError(f"{option} {str(path)!r}: no such {'directory' if kind == 'dir' else 'file'}")
    if kind == "dir" and not p.is_dir():
        raise CommandError(f"{option} {str(path)!r} is not a directory")
    if kind == "file" and p.is_dir():
        raise CommandError(f"{option} {str(path)!r} is a directory; need a file")
    if not os.access(p, os.R_OK):
        raise CommandError(f"{option} {str(path)!r} is not readable")
    return p


def _looks_like_path(s: str) -> bool:
    return os.sep in s or "." in os.path.basename(s)


def check_arguments(args: argparse.Namespace) -> None:
    """The checks :func:`main` runs before a command (see the module doc)."""
    for dest, v in vars(args).items():
        if isinstance(v, float) and not math.isfinite(v):
            raise CommandError(f"{_option(dest)} {v!r} is not accepted: need a finite number")
        if isinstance(v, list):
            for x in v:
                if isinstance(x, float) and not math.isfinite(x):
                    raise CommandError(f"{_option(dest)} {x!r} is not accepted: need finite numbers")
    for dest, kind in _INPUTS.items():
        v = getattr(args, dest, None)
        if isinstance(v, str) and v:
            check_input_path(v, kind, _option(dest))
    for dest, names in _POLICY_ARGS.items():
        v = getattr(args, dest, None)
        if isinstance(v, str) and v not in names and (_looks_like_path(v) or os.path.exists(v)):
            check_input_path(v, "file", dest if dest == "controller" else _option(dest))
    for dest in _OUTPUTS:
        v = getattr(args, dest, None)
        if isinstance(v, (str, os.PathLike)) and not isinstance(v, bool):
            kind = "dir" if (args.command, dest) in _DIR_OUTPUTS else "file"
            check_output_path(v, kind, _option(dest))


def _message(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        where = f"{e.filename}: " if e.filename else ""
        to = f" -> {e.filename2}" if getattr(e, "filename2", None) else ""
        text = f"{where}{e.strerror}{to}"
    else:
        text = str(e) or type(e).__name__
        if isinstance(e, KeyError) and e.args:
            text = f"missing key {e.args[0]!r}"
    text = "; ".join(line.strip() for line in text.splitlines() if line.strip())
    named = (ValueError, TypeError, OSError, RuntimeError, LookupError, ArithmeticError)
    if not isinstance(e, named):
        text = f"{type(e).__name__}: {text}"
    return text


def _caused_by_interrupt(e: BaseException) -> bool:
    """Whether a Ctrl-C is in the exception's chain: an interrupt that lands
    inside a C extension's conversion (CasADi's ``DM.__array__``) surfaces as
    ``SystemError: ... returned a result with an exception set`` caused by
    the KeyboardInterrupt; that run was interrupted, not failed."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    name = " ".join(x for x in (args.command, getattr(args, "algo", None)) if isinstance(x, str))
    try:
        check_arguments(args)
        rc = args.func(args)
    except KeyboardInterrupt:
        print(f"trackleg {name}: error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # every error is one line; TRACKLEG_TRACEBACK=1 for the traceback
        if _caused_by_interrupt(e):
            print(f"trackleg {name}: error: interrupted", file=sys.stderr)
            return 130
        if os.environ.get("TRACKLEG_TRACEBACK"):
            raise
        print(f"trackleg {name}: error: {_message(e)}", file=sys.stderr)
        return 2
    return int(rc or 0)
