"""``trackleg simulate``: roll a catalog robot out in the analytic simulator.

Examples::

    trackleg simulate wheel_ramp --duration 2 --dt 0.02 --out traj.npz
    trackleg simulate wheel_ramp --param start_arc=0.2 --control const:-5 --gif up.gif
    trackleg simulate tracked_ellipse --control sine:10,0.5 --duration 5

(On the ramp a negative wheel torque rolls the wheel up, to +x; ``const:5`` rolls it down.)

It also adds a ``simulate`` step to ``trackleg demo``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ..cli_model import parse_overrides

__all__ = ["parse_control", "register"]

_CONTROL_HELP = (
    "input: 'zero' (default), 'const:U1,U2,...' (N, N m; one value for all actuators or one "
    "each), 'sine:AMP,FREQ' (AMP sin(2 pi FREQ t) on every actuator), 'random:SEED' (uniform "
    "within the effort limits, a new draw every step)"
)


def parse_control(spec: str, robot):
    """Turn a ``--control`` string into ``rollout``'s ``controls`` argument.

    Raises:
        ValueError: an unknown or malformed specification.
    """
    nu = robot.nu
    s = (spec or "zero").strip()
    kind, _, arg = s.partition(":")
    try:
        if kind == "zero":
            return None
        if kind == "const":
            vals = [float(a) for a in arg.split(",") if a.strip()]
            if len(vals) == 1:
                vals = vals * nu
            if len(vals) != nu:
                raise ValueError
            return np.array(vals)
        if kind == "sine":
            amp, freq = (float(a) for a in arg.split(","))
            return lambda t, q, v: np.full(nu, amp * math.sin(2 * math.pi * freq * t))
        if kind == "random":
            rng = np.random.default_rng(int(arg or 0))
            lim = robot.effort_limits
            return lambda t, q, v: rng.uniform(-lim, lim)
    except ValueError:
        pass
    raise ValueError(f"--control {spec!r} is not accepted; {_CONTROL_HELP}; robot {robot.name!r} "
                     f"has {nu} actuator(s) {robot.actuators}")


MAX_STEPS = 1_000_000
"""Most control periods one ``simulate`` run may take (--duration / --dt): the
trajectory of a catalog robot at this length is a few hundred MB."""
MAX_SUBSTEPS = 100
"""Most RK4 sub-steps per period (given or implied by --dt): the compiled step unrolls them
(100 sub-steps is a C file of a few MB and minutes of compiling)."""


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .. import robots
    from .rollout import rollout

    steps = math.ceil(args.duration / args.dt - 1e-9)
    if steps > MAX_STEPS:
        raise ValueError(f"--duration {args.duration:g} / --dt {args.dt:g} is {steps:.3g} steps; at most "
                         f"{MAX_STEPS:,} are accepted (a longer --dt or a shorter --duration)")
    if args.substeps is not None and not (1 <= args.substeps <= MAX_SUBSTEPS):
        raise ValueError(f"--substeps {args.substeps} is not accepted: need 1 <= substeps <= {MAX_SUBSTEPS}")
    if args.substeps is None:
        from .simulator import MAX_SUBSTEP

        auto = math.ceil(args.dt / MAX_SUBSTEP - 1e-9)
        if auto > MAX_SUBSTEPS:
            raise ValueError(f"--dt {args.dt:g} is not accepted: it needs {auto:.3g} RK4 sub-steps of at most "
                             f"{MAX_SUBSTEP:g} s, over the {MAX_SUBSTEPS:,} accepted (need dt <= "
                             f"{MAX_SUBSTEPS * MAX_SUBSTEP:g} s)")
    robot = robots.load(args.robot, **parse_overrides(args.param, "--param"))
    q0, v0 = robot.default_state(args.mode)
    controls = parse_control(args.control, robot)
    t0 = time.perf_counter()
    traj = rollout(robot, q0, v0, controls, dt=args.dt, duration=args.duration, mode=args.mode,
                   friction=args.friction, substeps=args.substeps)
    wall = time.perf_counter() - t0
    steps = len(traj.u)
    print(f"{robot.name}: {steps} steps of {traj.dt:g} s ({traj.t[-1]:.3f} s simulated) in "
          f"{wall:.3f} s wall")
    print(f"final mode {traj.mode[-1]}; q = {np.array2string(traj.q[-1], precision=4)}")
    for e in traj.events:
        print(f"  t = {e.time:.6f} s  {e.kind:14s} {e.contact} -> {e.feature}"
              + (f" (from {e.previous})" if e.previous else ""))
    if traj.failure:
        print(f"stopped early: {traj.failure}")
    if args.out:
        traj.save(args.out)
        print(f"wrote {args.out}")
    if args.gif:
        try:
            from .. import render
        except ImportError as e:
            print(f"--gif skipped: rendering is unavailable ({e}); pip install 'trackleg-gym[render]'")
        else:
            stride = max(1, round(1.0 / (args.fps * traj.dt)))
            path = render.save_gif(robot, traj.q[::stride], args.gif, fps=1.0 / (stride * traj.dt),
                                   times=traj.t[::stride], texts=traj.mode[::stride])
            print(f"wrote {path}")
    return 1 if traj.failure else 0


def _positive(v: str) -> float:
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not a number") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"{v!r} is not accepted: need a finite number > 0")
    return x


def _demo_simulate(ctx) -> None:
    from .. import robots
    from .rollout import rollout

    robot = robots.load("wheel_ramp", start_arc=2.0)
    q0, v0 = robot.default_state()
    traj = rollout(robot, q0, v0, None, dt=0.02, duration=2.5)
    for e in traj.events:
        ctx.log(f"  wheel_ramp: t = {e.time:.4f} s {e.kind} {e.contact} -> {e.feature}")
    try:
        from .. import render
    except ImportError:
        return
    path = render.save_gif(robot, traj.q[::2], ctx.out / "simulate_wheel_ramp.gif", fps=25,
                           times=traj.t[::2], texts=traj.mode[::2])
    ctx.output(path, "wheel rolling down the 20 deg ramp onto the flat (analytic simulator)")


def register(subparsers) -> None:
    """Add ``simulate`` to the ``trackleg`` command (and a ``simulate`` demo step)."""
    p = subparsers.add_parser("simulate", help="roll a catalog robot out in the analytic simulator",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("robot", help="catalog robot name (see `trackleg robots`)")
    p.add_argument("--duration", type=_positive, default=2.0, help="simulated time, s (default 2)")
    p.add_argument("--dt", type=_positive, default=0.02, help="control period, s (default 0.02)")
    p.add_argument("--substeps", type=int, default=None, help="RK4 sub-steps per period (default: auto)")
    p.add_argument("--control", default="zero", help=_CONTROL_HELP)
    p.add_argument("--mode", default=None, help="initial contact mode, e.g. 'wheel@seg1' (default: robot's)")
    p.add_argument("--friction", type=float, default=None, help="friction coefficient for the cone check")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="robot parameter override")
    p.add_argument("--out", default=None, help="write the trajectory to this .npz file")
    p.add_argument("--gif", default=None, help="write an animation to this .gif file")
    p.add_argument("--fps", type=_positive, default=25.0, help="GIF frames per second (default 25)")
    p.set_defaults(func=_cmd_simulate)
    try:
        from ..cli_model import DemoStep, add_demo_step
    except ImportError:  # pragma: no cover
        return
    add_demo_step(DemoStep("simulate", "roll the wheel down the ramp in the analytic simulator (GIF)",
                           _demo_simulate), after="robots")
