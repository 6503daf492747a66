"""Planner benchmark (issue 5): Table I solve times beside the paper's, and
the cost per IPOPT iteration as the node count grows.

    .venv/bin/python benchmarks/bench_planner.py                 # everything
    .venv/bin/python benchmarks/bench_planner.py --repeats 5 --skip-peer --skip-scaling
    .venv/bin/python benchmarks/bench_planner.py --json out/bench_planner.json
    .venv/bin/python benchmarks/bench_planner.py --skip-table        # scaling only

Part 1: each Table I task at the paper's node count, ``--repeats`` solves
from the default initial guess (the compiled NLP reused; set-up reported
apart), median solve time, beside the paper's time (i7-8550U, MATLAB) and
its 10x goal (``--eliminate none`` times the full model, with the wheel
contact coordinates and axles as variables). The peer measured in the same
run is the paper's own formulation in this code (trapezoid, full
coordinates, position/velocity constraints at the first node of each phase
only, ``constraint_level="first"``), one solve per
task with at most ``--peer-max-iter`` iterations; the ratio column is
peer time / default time.

Part 2: the tracked ellipse at N = 51 ... 801 nodes, each in a fresh
subprocess: iterations, time per iteration (and per node; the fastest of
three solves of the cached NLP), peak resident memory (VmHWM) and the set-up
time; the memory of a process that only imports the planner is printed as
the baseline, and the least-squares exponents k of time per iteration ~ N^k
and memory over the baseline ~ N^k (k = 1: linear).

Single thread: OMP/OpenBLAS/MKL threads are set to 1 before CasADi loads.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time


def _child(nodes: int) -> None:
    from planners import solve, tasks

    out = {"nodes": nodes}
    if nodes > 0:
        t0 = time.perf_counter()
        r = solve(tasks.get("tracked_ellipse"), nodes=nodes)
        setup = time.perf_counter() - t0 - r.solve_time
        # cached NLP: the solve time alone, the fastest of three (other load on the machine only adds)
        rs = [solve(tasks.get("tracked_ellipse"), nodes=nodes) for _ in range(3)]
        r = min(rs, key=lambda x: x.solve_time)
        out.update(success=bool(r.success), iterations=r.iterations, solve_time=r.solve_time,
                   setup_time=setup)
    out["maxrss_mb"] = _peak_rss_mb()
    print(json.dumps(out))


def _peak_rss_mb() -> float:
    """Peak resident memory of this process (VmHWM; ru_maxrss would include
    the parent's peak after fork + exec on Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def table1(repeats: int, peer: bool, peer_max_iter: int, only: list[str] | None = None,
           eliminate: str | None = None) -> list[dict]:
    from planners import solve, tasks
    from planners.transcription import can_eliminate

    rows = []
    print(f"{'task':<24} {'nodes':>5} {'iter':>5} {'median_s':>9} {'min_s':>8} {'setup_s':>8} {'paper_s':>8} "
          f"{'x_paper':>8} {'goal_s':>7} {'met':>4} | {'peer_s':>8} {'peer_it':>7} {'peer/ours':>9}")
    for name in tasks.table1():
        if only and name not in only:
            continue
        task = tasks.get(name)
        # an elimination the task does not admit: the default (the full model there)
        el = eliminate if eliminate is None or can_eliminate(task, eliminate)[0] else None
        times, res = [], None
        setup = None
        for _ in range(repeats):
            res = solve(task, eliminate_contacts=el)
            if setup is None:
                setup = res.setup_time
            times.append(res.solve_time)
        med = statistics.median(times)
        row = dict(task=name, nodes=task.nodes, iterations=res.iterations, success=bool(res.success),
                   objective=res.objective, median_s=med, min_s=min(times), setup_s=setup,
                   paper_s=task.paper_time, speedup=task.paper_time / med, goal_s=task.paper_time / 10)
        if peer:
            p = solve(task, constraint_level="first", max_iter=peer_max_iter, eliminate_contacts=False)
            row.update(peer_s=p.solve_time, peer_iterations=p.iterations, peer_success=bool(p.success),
                       peer_ratio=p.solve_time / med)
        rows.append(row)
        peer_s = (f"{row['peer_s']:>8.3f} {row['peer_iterations']:>6d}{'' if row['peer_success'] else '!'} "
                  f"{row['peer_ratio']:>9.2f}") if peer else ""
        print(f"{name:<24} {row['nodes']:>5} {row['iterations']:>5} {med:>9.3f} {min(times):>8.3f} {setup:>8.2f} "
              f"{task.paper_time:>8.1f} {row['speedup']:>7.1f}x {row['goal_s']:>7.3f} "
              f"{'yes' if med <= row['goal_s'] else 'no':>4} | {peer_s}", flush=True)
        if not res.success:
            print(f"  {name} FAILED: {res.status}")
    if peer:
        print("  (peer = the paper's formulation, constraint_level='first'; '!' = did not converge "
              f"within {peer_max_iter} iterations)")
    return rows


def scaling(sizes: list[int]) -> list[dict]:
    rows = []

    def run(n):
        out = subprocess.run([sys.executable, __file__, "--child", str(n)], capture_output=True, text=True,
                             check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    base = run(0)
    print(f"\ntracked ellipse scaling (baseline process after import: {base['maxrss_mb']:.0f} MB)")
    print(f"{'nodes':>6} {'iter':>5} {'solve_s':>8} {'ms/iter':>8} {'us/iter/node':>12} {'peak_MB':>8} "
          f"{'over_base_MB':>12} {'setup_s':>8}")
    for n in sizes:
        r = run(n)
        r["ms_per_iter"] = 1000 * r["solve_time"] / r["iterations"]
        r["us_per_iter_node"] = 1000 * r["ms_per_iter"] / n
        r["over_base_mb"] = r["maxrss_mb"] - base["maxrss_mb"]
        rows.append(r)
        print(f"{n:>6} {r['iterations']:>5} {r['solve_time']:>8.3f} {r['ms_per_iter']:>8.2f} "
              f"{r['us_per_iter_node']:>12.1f} {r['maxrss_mb']:>8.0f} {r['over_base_mb']:>12.0f} "
              f"{r['setup_time']:>8.2f}", flush=True)
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        print(f"  time per iteration grew {b['ms_per_iter'] / a['ms_per_iter']:.1f}x for "
              f"{b['nodes'] / a['nodes']:.1f}x the nodes")
        # least-squares exponent of ms/iter ~ nodes^k and of the memory over the baseline (k = 1: linear)
        import numpy as np

        ln = np.log([r["nodes"] for r in rows])
        k_t = np.polyfit(ln, np.log([r["ms_per_iter"] for r in rows]), 1)[0]
        over = [max(r["over_base_mb"], 1e-3) for r in rows]
        k_m = np.polyfit(ln, np.log(over), 1)[0]
        print(f"  fitted exponent: time per iteration ~ nodes^{k_t:.2f}, peak memory over baseline ~ nodes^{k_m:.2f}")
        for r in rows:
            r["fit_exponent_time"], r["fit_exponent_memory"] = float(k_t), float(k_m)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-peer", action="store_true")
    ap.add_argument("--peer-max-iter", type=int, default=500)
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--skip-table", action="store_true", help="only the scaling part")
    ap.add_argument("--tasks", default=None, help="comma-separated Table I tasks (default: all five)")
    ap.add_argument("--sizes", default="51,101,201,401,801")
    ap.add_argument("--json", default=None)
    ap.add_argument("--eliminate", default=None, choices=("none", "contacts", "rolling"),
                    help="solve(eliminate_contacts=...) of the timed solves (default: the deepest that applies)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child is not None:
        _child(a.child)
        return 0
    only = a.tasks.split(",") if a.tasks else None
    if only:
        from planners import tasks

        bad = [t for t in only if t not in tasks.table1()]
        if bad:
            raise SystemExit(f"--tasks: {bad} not among the Table I tasks {tasks.table1()}")
    out = {} if a.skip_table else {"table1": table1(a.repeats, not a.skip_peer, a.peer_max_iter, only,
                                                    a.eliminate)}
    if not a.skip_scaling:
        out["scaling"] = scaling([int(s) for s in a.sizes.split(",")])
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
