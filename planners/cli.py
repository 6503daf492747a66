"""``trackleg plan`` and ``trackleg table1``.

::

    trackleg plan tracked_ellipse --nodes 101 --out out/plan --gif
    trackleg table1 --json table1.json --out out/table1           # the paper's Table I
    trackleg table1 --nodes-scale 0.3                              # quicker, coarser

``table1`` prints (and with ``--json`` writes) one row per Table I task:
task, nodes, objective, status, iterations, solve_time_s, paper_time_s and
ratio = paper_time_s / solve_time_s (how many times faster than the paper).
With ``--out`` it writes, per task, a PNG of the solution (states, controls,
contact forces over time), a GIF of the motion (``--gif``) and the
trajectories (``.npz``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from trackleg_gym.cli_model import parse_overrides

from . import tasks
from .nlp import solve
from .result import Result
from .transcription import CONSTRAINT_LEVELS, ELIMINATIONS, TRANSCRIPTIONS

__all__ = ["register", "table1_rows", "write_outputs"]

_DEFAULT_TR = "trapezoid"
_DEFAULT_LEVEL = "all"


def register(subparsers) -> None:
    """Add the ``plan`` and ``table1`` subcommands."""
    p = subparsers.add_parser("plan", help="plan one task by direct collocation (IPOPT)",
                              description="Plan one task; prints the result, writes PNG/GIF/NPZ with --out.")
    p.add_argument("task", help=f"task name: {', '.join(tasks.names())}")
    _common(p)
    p.add_argument("--nodes", type=int, default=None, help="total collocation nodes (default: the task's)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="task or robot parameter override, e.g. --set distance=5 (repeatable)")
    p.add_argument("--eliminate", choices=("auto",) + ELIMINATIONS, default="auto",
                   help="coordinates substituted by closed forms (planners.reduction): the wheel contact "
                        "coordinates, also the wheel axles (rolling), none; auto = the deepest that applies")
    p.set_defaults(func=_plan)

    t = subparsers.add_parser("table1", help="solve the paper's Table I tasks and compare times",
                              description="Solve the five Table I tasks; one row each.")
    _common(t)
    t.add_argument("--nodes-scale", type=float, default=1.0,
                   help="multiply the paper's node counts (e.g. 0.3 for a quick run)")
    t.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")
    t.add_argument("--tasks", default=",".join(tasks.table1()), help="comma-separated subset")
    t.set_defaults(func=_table1)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--transcription", choices=TRANSCRIPTIONS, default=_DEFAULT_TR,
                   help="collocation rule (default %(default)s)")
    p.add_argument("--constraint-level", choices=CONSTRAINT_LEVELS, default=_DEFAULT_LEVEL,
                   help="hold phi and A v at the first node of each phase (paper) or at all nodes")
    p.add_argument("--out", default=None, metavar="DIR", help="write PNG (and GIF, NPZ) here")
    p.add_argument("--gif", action="store_true", help="also write a GIF of the motion (needs --out)")
    p.add_argument("--verbose", action="store_true", help="print IPOPT's log")


def _progress_line(d) -> None:
    """Every 10th IPOPT iteration of a long plan on stderr (``--verbose`` prints IPOPT's own log)."""
    if d["iteration"] and d["iteration"] % 10 == 0:
        print(f"  IPOPT iteration {d['iteration']}: objective {d['objective']:.6g}, "
              f"infeasibility {d['infeasibility']:.2e}", file=sys.stderr, flush=True)


def _plan(args) -> int:
    if args.gif and not args.out:
        raise ValueError("--gif needs --out DIR (the GIF is written there, beside the PNG and NPZ)")
    kw = parse_overrides(args.set, "--set", ints=True)
    task = tasks.get(args.task, **kw)
    res = solve(task, nodes=args.nodes, transcription=args.transcription,
                constraint_level=args.constraint_level, verbose=args.verbose,
                eliminate_contacts=None if args.eliminate == "auto" else args.eliminate,
                progress=None if args.verbose else _progress_line)
    print(res.summary())
    if args.out:
        for path in write_outputs(res, args.out, gif=args.gif):
            print(f"wrote {path}")
    return 0 if res.success else 1


def table1_rows(nodes_scale: float = 1.0, transcription: str = _DEFAULT_TR,
                constraint_level: str = _DEFAULT_LEVEL, names=None, out=None, gif: bool = False,
                verbose: bool = False) -> list[dict[str, Any]]:
    """Solve the Table I tasks; one dict per task (see the module docstring)."""
    if not (nodes_scale > 0):
        raise ValueError(f"nodes_scale={nodes_scale!r} must be > 0")
    rows = []
    for name in names or tasks.table1():
        task = tasks.get(name)
        nodes = max(2 * len(task.phases), int(round(task.nodes * nodes_scale)))
        res = solve(task, nodes=nodes, transcription=transcription, constraint_level=constraint_level,
                    verbose=verbose)
        pt = task.paper_time
        row = dict(task=name, nodes=int(nodes), objective=float(res.objective), status=res.status,
                   success=bool(res.success), iterations=int(res.iterations),
                   solve_time_s=float(res.solve_time), setup_time_s=float(res.setup_time),
                   paper_time_s=pt, ratio=(pt / res.solve_time) if (pt and res.solve_time > 0) else None,
                   transcription=transcription, constraint_level=constraint_level,
                   max_violation=float(res.max_violation))
        if not res.success:
            row["violations"] = [str(v) for v in res.violations[:5]]
        if out:
            row["files"] = [str(p) for p in write_outputs(res, out, gif=gif)]
        rows.append(row)
        print(_fmt_row(row), flush=True)
    return rows


def _fmt_row(r: dict) -> str:
    ratio = f"{r['ratio']:.1f}x" if r["ratio"] else "-"
    pt = f"{r['paper_time_s']:.1f}" if r["paper_time_s"] else "-"
    return (f"{r['task']:<24} {r['nodes']:>5} {r['objective']:>12.6g} {r['status']:<28} {r['iterations']:>5} "
            f"{r['solve_time_s']:>9.3f} {pt:>8} {ratio:>8}")


def _table1(args) -> int:
    if args.gif and not args.out:
        raise ValueError("--gif needs --out DIR (the GIFs are written there, beside the PNGs and NPZs)")
    names = [n.strip() for n in args.tasks.split(",") if n.strip()]
    for n in names:
        if n not in tasks.names():
            raise ValueError(f"--tasks: unknown task {n!r}; registered: {tasks.names()}")
    print(f"{'task':<24} {'nodes':>5} {'objective':>12} {'status':<28} {'iter':>5} {'solve_s':>9} "
          f"{'paper_s':>8} {'ratio':>8}")
    rows = table1_rows(args.nodes_scale, args.transcription, args.constraint_level, names, args.out,
                       args.gif, args.verbose)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))
        print(f"wrote {args.json}")
    return 0 if all(r["success"] for r in rows) else 1


def write_outputs(res: Result, out, gif: bool = False, fps: float = 20.0) -> list[Path]:
    """PNG (states, controls, contact forces), NPZ and optionally a GIF of a result."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    npz = out / f"{res.task}.npz"
    res.save(npz)
    paths.append(npz)
    try:
        from trackleg_gym import render
    except ImportError as e:  # the render module is optional
        print(f"trackleg: no plots ({e}); install the 'render' extra", file=sys.stderr)
        return paths
    forces = _forces(res)
    png = out / f"{res.task}.png"
    title = f"{res.task}: {'solved' if res.success else 'FAILED'} ({res.status}), J = {res.objective:.4g}"
    render.plot_trajectory(res.t, res.q, u=res.u, forces=forces, path=png, v=res.v, robot=res.robot,
                           title=title)
    paths.append(png)
    if gif:
        T0, T1 = float(res.t[0]), float(res.t[-1])
        ts = np.linspace(T0, T1, max(2, int(round((T1 - T0) * fps)) + 1))
        qs = res.interpolate(ts).q
        texts = [res.modes[res.phase_at(t)] for t in ts] if len(res.modes) > 1 else None
        g = out / f"{res.task}.gif"
        # long drives: a camera that follows the robot, else the whole motion in view
        c0, c1 = res.robot.com(qs[0]), res.robot.com(qs[-1])
        follow = bool(abs(c1[0] - c0[0]) > 4.0)
        render.save_gif(res.robot, qs, g, fps=fps, times=ts, texts=texts, follow=follow)
        paths.append(g)
    return paths


def _forces(res: Result) -> dict[str, np.ndarray]:
    """{contact: (N, 2)} tangential and normal force per node (0 when not in contact)."""
    cf = res.contact_forces()
    names = sorted({c for d in cf for c in d})
    out = {}
    for c in names:
        out[c] = np.array([d.get(c, (0.0, 0.0)) for d in cf], float)
    return out
