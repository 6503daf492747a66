"""The ``trackleg`` command.

Each layer contributes its subcommands through a module with a
``register(subparsers)`` function, so this file only wires them together:
``trackleg_gym.cli_model`` (robots, render-robot, demo), ``trackleg_gym.sim.cli``
(simulate), ``trackleg_gym.envs.cli`` (render), ``planners.cli`` (plan, table1)
and ``training.cli`` (demos, train, evaluate).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

_MODULES = (
    "trackleg_gym.cli_model",
    "trackleg_gym.sim.cli",
    "trackleg_gym.envs.cli",
    "planners.cli",
    "training.cli",
)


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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        rc = args.func(args)
    except ValueError as e:
        print(f"trackleg {args.command}: error: {e}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
