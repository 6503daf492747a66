"""Model-level subcommands of ``trackleg``: ``robots``, ``render-robot``, ``demo``.

``trackleg demo --out DIR`` is the README's main job. It runs a list of steps,
:data:`DEMO_STEPS`; this module contributes the first one (``robots``: build
every catalog robot, print its coordinates, actuators and parameters, draw its
default state to ``DIR/<name>.png``). Later layers append their own steps from
their ``register(subparsers)`` with :func:`add_demo_step`, e.g.::

    from trackleg_gym.cli_model import DemoStep, add_demo_step

    def _simulate(ctx):            # ctx: DemoContext
        path = ctx.out / "rollout.gif"
        ...
        ctx.output(path, "wheel on the ramp, 3 s rollout")

    add_demo_step(DemoStep("simulate", "roll every robot out for 2 s", _simulate))

Each step gets a :class:`DemoContext` (output directory, parsed arguments, a
dict for results shared between steps, ``log`` and ``output``). The demo prints
``[k/N] name: description`` before each step, its time after, and at the end
every file written; it also writes ``DIR/demo_summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["register", "DemoStep", "DemoContext", "DEMO_STEPS", "add_demo_step", "run_demo", "parse_overrides"]


# ------------------------------------------------------------------ demo steps
@dataclass
class DemoContext:
    """What a demo step works with.

    Attributes:
        out: output directory (exists).
        args: the parsed ``trackleg demo`` arguments.
        results: free-form results shared between steps (e.g. built robots).
        outputs: ``(path, description)`` of every file written, in order.
    """

    out: Path
    args: argparse.Namespace
    results: dict[str, Any] = field(default_factory=dict)
    outputs: list[tuple[Path, str]] = field(default_factory=list)

    def log(self, message: str) -> None:
        """Print a progress line (flushed at once)."""
        print(message, flush=True)

    def output(self, path, description: str = "") -> Path:
        """Record a written file (listed at the end of the demo)."""
        p = Path(path)
        self.outputs.append((p, description))
        return p


@dataclass(frozen=True)
class DemoStep:
    """One step of ``trackleg demo``.

    Attributes:
        name: short name (also used by ``--steps``).
        description: one line printed before the step runs.
        run: ``run(ctx: DemoContext) -> None``; raise to fail the demo.
        add_arguments: optional ``f(parser)`` adding the step's own options to
            the ``demo`` subcommand.
    """

    name: str
    description: str
    run: Callable[[DemoContext], None]
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


DEMO_STEPS: list[DemoStep] = []
_DEMO_PARSER: argparse.ArgumentParser | None = None


def add_demo_step(step: DemoStep, after: str | None = None) -> None:
    """Append ``step`` to :data:`DEMO_STEPS` (or insert it after the step
    named ``after``). Adding a step whose name is already there replaces it
    (so that registering twice is harmless).

    Raises:
        ValueError: ``after`` names no step.
    """
    names = [s.name for s in DEMO_STEPS]
    if step.name in names:
        DEMO_STEPS[names.index(step.name)] = step
    elif after is None:
        DEMO_STEPS.append(step)
    else:
        if after not in names:
            raise ValueError(f"add_demo_step: no step {after!r} to insert after; steps: {names}")
        DEMO_STEPS.insert(names.index(after) + 1, step)
    if _DEMO_PARSER is not None and step.add_arguments is not None:
        try:
            step.add_arguments(_DEMO_PARSER)
        except argparse.ArgumentError:  # options already added (re-registration)
            pass


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _step_robots(ctx: DemoContext) -> None:
    """Build every catalog robot, describe it and draw its default state."""
    from . import render, robots

    built = {}
    names = robots.names()
    for k, name in enumerate(names, 1):
        t0 = time.perf_counter()
        robot = robots.load(name)
        q0, _ = robot.default_state()
        built[name] = robot
        ctx.log(f"  ({k}/{len(names)}) {name}: {robot.nq} coordinates, {robot.nu} actuator(s), "
                f"default mode {robot.default_mode()}")
        ctx.log(f"      coordinates: {', '.join(robot.coordinates)}")
        lim = ", ".join(f"{a} (±{_fmt(float(l))})" for a, l in zip(robot.actuators,
                                                                  robot.effort_limits))
        ctx.log(f"      actuators:   {lim or '(none)'}")
        ctx.log("      parameters:  " + ", ".join(f"{p}={_fmt(v)}"
                                                 for p, v in robot.parameters.items()))
        ctx.log("      default q:   " + ", ".join(f"{c}={q0[i]:.4g}"
                                                 for i, c in enumerate(robot.coordinates)))
        path = render.save_png(robot, q0, ctx.out / f"{name}.png", width=ctx.args.width,
                               height=ctx.args.height, text=f"{name}  (default state)")
        ctx.output(path, f"{name} at its default state")
        ctx.log(f"      drawn to {path}  ({time.perf_counter() - t0:.2f} s)")
    ctx.results["robots"] = built


add_demo_step(DemoStep("robots", "build every catalog robot, print it and draw it", _step_robots))


def run_demo(out, args: argparse.Namespace, steps: list[str] | None = None) -> DemoContext:
    """Run the demo steps (all, or those named in ``steps``, in catalog
    order) into directory ``out``.

    Raises:
        ValueError: an unknown step name.
    """
    known = [s.name for s in DEMO_STEPS]
    if steps:
        bad = [s for s in steps if s not in known]
        if bad:
            raise ValueError(f"unknown demo step(s) {bad}; steps: {known}")
    todo = [s for s in DEMO_STEPS if not steps or s.name in steps]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = DemoContext(out=out, args=args)
    timings = []
    t_all = time.perf_counter()
    for k, step in enumerate(todo, 1):
        ctx.log(f"[{k}/{len(todo)}] {step.name}: {step.description}")
        t0 = time.perf_counter()
        try:
            step.run(ctx)
        except Exception as e:
            ctx.log(f"[{k}/{len(todo)}] {step.name}: FAILED after "
                    f"{time.perf_counter() - t0:.1f} s: {type(e).__name__}: {e}")
            raise
        dt = time.perf_counter() - t0
        timings.append({"step": step.name, "seconds": round(dt, 3)})
        ctx.log(f"[{k}/{len(todo)}] {step.name}: done in {dt:.1f} s")
    summary = ctx.out / "demo_summary.json"
    summary.write_text(json.dumps({
        "steps": timings,
        "outputs": [{"path": str(p), "description": d} for p, d in ctx.outputs],
        "total_seconds": round(time.perf_counter() - t_all, 3),
    }, indent=2))
    ctx.log(f"demo finished in {time.perf_counter() - t_all:.1f} s; files written:")
    for p, d in ctx.outputs:
        ctx.log(f"  {p}" + (f"  - {d}" if d else ""))
    ctx.log(f"  {summary}  - summary (JSON)")
    return ctx


# ------------------------------------------------------------------ commands
def parse_overrides(items: list[str] | None, option: str = "--param", *, ints: bool = False,
                    words: tuple[str, ...] | None = None) -> dict[str, Any]:
    """``NAME=VALUE`` items (``--param``, ``--set``) as a dict, the one parser of them.

    A value is a number (an ``int`` for an integer literal when ``ints``, else
    a ``float``; it must be finite) or, if it is not a number, a word: any word
    when ``words`` is None, else one of ``words``. A later item overrides an
    earlier one of the same name. Raises ValueError naming the item."""
    out: dict[str, Any] = {}
    for it in items or []:
        if not isinstance(it, str) or "=" not in it:
            raise ValueError(f"{option} {it!r} is not accepted: use NAME=VALUE")
        k, v = (x.strip() for x in it.split("=", 1))
        if not k:
            raise ValueError(f"{option} {it!r} is not accepted: the NAME before '=' is empty")
        val: Any = None
        if ints:
            try:
                val = int(v)
            except ValueError:
                pass
        if val is None:
            try:
                val = float(v)
            except ValueError:
                if words is not None and v not in words:
                    raise ValueError(f"{option} {it!r}: value {v!r} is not a number"
                                     + (f" or one of {list(words)}" if words else "")) from None
                val = v
            else:
                if not math.isfinite(val):
                    raise ValueError(f"{option} {it!r}: value must be finite")
        out[k] = val
    return out


def _cmd_robots(args: argparse.Namespace) -> int:
    from . import robots

    rows = []
    for name in robots.names():
        r = robots.load(name)
        rows.append((name, str(r.nq), str(r.nu), ", ".join(r.actuators)))
    head = ("name", "coordinates", "actuators", "actuator names")
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)).rstrip())
    print("  ".join("-" * w[i] for i in range(len(head))))
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip())
    if args.verbose:
        for name in robots.names():
            r = robots.load(name)
            print(f"\n{name}: coordinates {r.coordinates}")
    return 0


def _cmd_render_robot(args: argparse.Namespace) -> int:
    from . import render, robots

    robot = robots.load(args.name, **parse_overrides(args.param, "--param", words=("paper", "consistent")))
    q, _ = robot.default_state(args.mode)
    path = render.save_png(robot, q, args.out, width=args.width, height=args.height,
                           text=args.text if args.text is not None else robot.name)
    print(path)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.list_steps:
        for s in DEMO_STEPS:
            print(f"{s.name}: {s.description}")
        return 0
    steps = [s.strip() for s in args.steps.split(",") if s.strip()] if args.steps else None
    run_demo(args.out, args, steps)
    return 0


def _size(v: str) -> int:
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer number of pixels") from None
    if not 16 <= n <= 8192:
        raise argparse.ArgumentTypeError(f"{n} pixels is not accepted: use 16..8192")
    return n


def register(subparsers) -> None:
    """Add ``robots``, ``render-robot`` and ``demo`` to the ``trackleg`` command."""
    global _DEMO_PARSER
    p = subparsers.add_parser("robots", help="list the robot catalog",
                              description="List the catalog robots with their numbers of "
                                          "coordinates and actuators.")
    p.add_argument("-v", "--verbose", action="store_true", help="also list coordinate names")
    p.set_defaults(func=_cmd_robots)

    p = subparsers.add_parser("render-robot", help="draw a catalog robot to a PNG",
                              description="Draw a catalog robot at its default (rest) state on "
                                          "its default terrain.")
    p.add_argument("name", help="catalog robot name (see `trackleg robots`)")
    p.add_argument("--out", required=True, help="output .png file")
    p.add_argument("--width", type=_size, default=640, help="pixels (default 640)")
    p.add_argument("--height", type=_size, default=360, help="pixels (default 360)")
    p.add_argument("--mode", default=None,
                   help="contact mode, e.g. 'rear@seg0,front@seg0' (default: the robot's)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="override a robot parameter (repeatable), e.g. --param wheel_radius=0.3")
    p.add_argument("--text", default=None, help="caption (default: the robot's name)")
    p.set_defaults(func=_cmd_render_robot)

    p = subparsers.add_parser("demo", help="the main job: run every demo step into a directory",
                              description="Run the demo steps in order and print progress; "
                                          "--list-steps shows them.")
    p.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    p.add_argument("--steps", default=None,
                   help="comma-separated subset of steps to run (default: all)")
    p.add_argument("--list-steps", action="store_true", help="list the steps and exit")
    p.add_argument("--width", type=_size, default=640, help="image width (default 640)")
    p.add_argument("--height", type=_size, default=360, help="image height (default 360)")
    for s in DEMO_STEPS:
        if s.add_arguments is not None:
            s.add_arguments(p)
    p.set_defaults(func=_cmd_demo)
    _DEMO_PARSER = p
