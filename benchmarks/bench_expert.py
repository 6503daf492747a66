"""Expert benchmark (issue 11): the planner as a receding-horizon controller.

    .venv/bin/python benchmarks/bench_expert.py                      # everything, 100 episodes per env
    .venv/bin/python benchmarks/bench_expert.py --envs WheelRamp,RollingEllipse --episodes 20
    .venv/bin/python benchmarks/bench_expert.py --skip-success --json out/bench_expert.json

Per env (held-out seeds: evaluation from ``--seed``, default 100000, never
tuned on):

1. *Re-plans.* The expert (:class:`training.mpc.ExpertController`, the
   default settings) drives ``--replan-episodes`` episodes; every state it
   re-planned from is recorded with its re-plan time. On every
   ``--peer-every``-th of those states, in the same run, the present IPOPT
   expert re-plans too: its goal re-plan (:meth:`training.experts.Expert.replan`:
   the rest of the reference's horizon at the goal task's node spacing,
   warm-started from the reference's remainder, primal only) and its DAgger
   label (:meth:`~training.experts.Expert.track` warm-started from the
   previous label, the goal re-plan where the window spans a mode switch).
   Printed: median and 95th percentile wall ms of each, and the ratios of
   the medians (peer / new) on the same states.
2. *Solvers.* The NLPs the expert solved in part 1 (``--solver-windows``
   of them, spread over the episodes) are solved again by each of
   ``--solvers`` from the same warm start (primal and multipliers), one
   window after another so that every solver sees the same load: IPOPT with
   MUMPS (``ipopt``, the reference), IPOPT with the NLP functions compiled
   by CasADi's JIT (``ipopt-jit``; its compile time is printed apart, and it
   is skipped for NLPs above ``--jit-max-nx`` variables), IPOPT with the
   monotone barrier from mu = 1e-6 on primal-dual warm starts
   (``ipopt-monotone``), that with MUMPS's scaling off (``ipopt-noscale``),
   IPOPT with SPRAL
   (``ipopt-spral``), and ``sqpmethod`` with OSQP or qrqp (``sqp-osqp``,
   ``sqp-qrqp``; :data:`planners.nlp.SOLVERS`). Printed per solver: median
   and 95th percentile solve ms, the ratio of the medians (reference / it),
   windows solved, and the largest difference from the reference's solution
   (unscaled variables) and objective. fatrop and hpipm are not run: they
   need the NLP in stage order with explicit dynamics (see
   :mod:`planners.nlp`).
3. *Cold plans.* ``--cold-starts`` fresh starts (seeds ``--seed`` ...): the
   expert's plan from the start to the goal as a new process's expert makes
   it (no in-process neighbours; the shipped plan library where there is
   one): IPOPT iterations and wall seconds (median, max), solved count.
4. *Success.* ``trackleg evaluate ENV expert`` over ``--episodes`` episodes
   at each ``--noise`` level (normalized action units).

The machine's load (``os.getloadavg``) is printed beside each env's figures.
Single thread: OMP/OpenBLAS/MKL threads are set to 1 before CasADi loads.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import sys
import time

import numpy as np

import trackleg_gym  # noqa: F401  (registers the envs)
from training.experts import GOAL_TASKS

ENVS = tuple(e.split("/")[-1].rsplit("-v", 1)[0] for e in GOAL_TASKS)
"""Env names (``TrackLeg/<name>-v0``) of every robot record with an expert, in the registry's order."""


def _load() -> str:
    return "load {:.1f}/{:.1f}/{:.1f}".format(*os.getloadavg())


def _stats(ms) -> dict:
    a = np.asarray(ms, float)
    if a.size == 0:
        return {"n": 0, "median": float("nan"), "p95": float("nan")}
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


def replans(env_id: str, episodes: int, seed: int, peer_every: int) -> dict:
    """Part 1 (see the module doc)."""
    import gymnasium as gym

    from training.demos import DEFAULT_LOOKAHEAD, reference_from_result, tracking_env_kwargs
    from training.experts import Expert
    from training.mpc import ExpertController, MPCSettings

    env = gym.make(env_id)
    tenv = gym.make(env_id, **tracking_env_kwargs(DEFAULT_LOOKAHEAD))
    robot = env.unwrapped.robot
    ex = Expert(env_id, robot=robot)
    peer = Expert(env_id, robot=robot)  # the present expert, its own caches
    new_ms, goal_ms, track_ms, new_at_peer = [], [], [], []
    peer_fail = {"goal": 0, "track": 0}
    dt = tenv.unwrapped.core.dt
    for i in range(episodes):
        s = seed + i
        env.reset(seed=s)
        st = env.unwrapped.state
        ref, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
        if not ref.success:
            continue
        ctrl = ExpertController(ex, MPCSettings())
        ctrl.start(ref, st["goal"])
        tenv.reset(seed=s, options={"reference": reference_from_result(ref), "state": (st["q"], st["v"], st["mode"])})
        prev_label = None
        k = 0
        while True:
            x = tenv.unwrapped.state
            u = ctrl.act(x["q"], x["v"], x["mode"], x["t"], dt)
            new_ms.append(1e3 * ctrl.records[-1].seconds)
            if k % peer_every == 0:
                new_at_peer.append(new_ms[-1])
                t0 = time.perf_counter()
                r = peer.replan(x["q"], x["v"], x["mode"], x["t"], st["goal"], ref)
                goal_ms.append(1e3 * (time.perf_counter() - t0))
                peer_fail["goal"] += not r.success
                t0 = time.perf_counter()
                try:
                    r = peer.track(x["q"], x["v"], x["mode"], x["t"], ref, previous=prev_label)
                except ValueError:
                    r = peer.replan(x["q"], x["v"], x["mode"], x["t"], st["goal"], ref)
                track_ms.append(1e3 * (time.perf_counter() - t0))
                peer_fail["track"] += not r.success
                prev_label = r if r.success else None
            _, _, term, trunc, _ = tenv.step(np.clip(u / robot.effort_limits, -1, 1).astype(np.float32))
            k += 1
            if term or trunc:
                break
    n, g, tr = _stats(new_at_peer), _stats(goal_ms), _stats(track_ms)
    return {"new_all": _stats(new_ms), "new": n, "present_goal": g, "present_track": tr,
            "ratio_goal": g["median"] / n["median"] if n["n"] else float("nan"),
            "ratio_track": tr["median"] / n["median"] if n["n"] else float("nan"),
            "present_failures": peer_fail}


SOLVER_NAMES = ("ipopt", "ipopt-monotone", "ipopt-noscale", "ipopt-jit", "ipopt-spral", "sqp-osqp", "sqp-qrqp")
"""Part 2's solvers; the first is the reference."""


def _solver_kwargs(name: str, kw: dict, dual: bool) -> dict:
    """The solve kwargs of solver ``name`` on a window the expert solved with
    ``kw``; ``dual``: its warm start has the window's structure (primal and
    multipliers). ``ipopt`` is the present configuration (adaptive barrier);
    ``ipopt-monotone`` the monotone barrier from mu = 1e-6 where the warm
    start is primal-dual (else the same as ``ipopt``); ``ipopt-noscale`` that
    and MUMPS without scaling (``mumps_scaling`` 0, ``mumps_permuting_scaling``
    0: on a two-iteration warm re-plan the scaling is a quarter of the solve)."""
    out = {k: v for k, v in kw.items() if k != "ipopt_options"}
    opts = {k: v for k, v in (kw.get("ipopt_options") or {}).items() if k != "mu_strategy"}
    if name in ("ipopt-monotone", "ipopt-noscale") and dual:
        opts["mu_strategy"] = "monotone"
    if name == "ipopt-noscale":  # and MUMPS without its scaling and its scaling permutation
        opts.update(mumps_scaling=0, mumps_permuting_scaling=0)
    elif name == "ipopt-jit":
        out["jit"] = True
    elif name == "ipopt-spral":
        opts["linear_solver"] = "spral"
    elif name.startswith("sqp-"):
        out["solver"] = name
        opts = {}
    if opts:
        out["ipopt_options"] = opts
    return out


def record_windows(env_id: str, episodes: int, seed: int) -> tuple:
    """(the expert, the NLPs it solves over ``episodes`` episodes: a list of
    (task, warm start, iteration limit, solve kwargs, its result))."""
    import gymnasium as gym

    from training.demos import DEFAULT_LOOKAHEAD, reference_from_result, tracking_env_kwargs
    from training.experts import Expert
    from training.mpc import ExpertController, MPCSettings

    env = gym.make(env_id)
    tenv = gym.make(env_id, **tracking_env_kwargs(DEFAULT_LOOKAHEAD))
    robot = env.unwrapped.robot
    ex = Expert(env_id, robot=robot)
    dt = tenv.unwrapped.core.dt
    wins = []
    solve = ex._solve

    def recording(task, warm, max_iter=None, **kw):
        r = solve(task, warm, max_iter=max_iter, **kw)
        wins.append((task, warm, max_iter, kw, r))
        return r
    for i in range(episodes):
        env.reset(seed=seed + i)
        st = env.unwrapped.state
        ref, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
        if not ref.success:
            continue
        ctrl = ExpertController(ex, MPCSettings())
        ctrl.start(ref, st["goal"])
        tenv.reset(seed=seed + i, options={"reference": reference_from_result(ref),
                                           "state": (st["q"], st["v"], st["mode"])})
        ex._solve = recording
        try:
            while True:
                x = tenv.unwrapped.state
                u = ctrl.act(x["q"], x["v"], x["mode"], x["t"], dt)
                _, _, term, trunc, _ = tenv.step(np.clip(u / robot.effort_limits, -1, 1).astype(np.float32))
                if term or trunc:
                    break
        finally:
            ex._solve = solve
    return ex, wins


def solvers(env_id: str, episodes: int, seed: int, names, windows: int, jit_max_nx: int) -> dict:
    """Part 2 (see the module doc)."""
    from planners import nlp

    ex, wins = record_windows(env_id, episodes, seed)
    if not wins:
        return {}
    pick = np.unique(np.linspace(0, len(wins) - 1, min(windows, len(wins))).round().astype(int))
    out = {n: {"ms": [], "setup_s": 0.0, "solved": 0, "dx": 0.0, "df": 0.0, "skipped": 0} for n in names}
    for i in pick:
        task, warm, max_iter, kw, _ = wins[i]
        dual = warm is not None and (warm._raw.get("key") or (None,))[0] == task.structure_key()
        ref = None
        for n in names:
            kw_n = _solver_kwargs(n, kw, dual)
            if n == "ipopt-jit":
                e, _ = nlp._entry(task.with_nodes(None), ex.settings.transcription, ex.settings.constraint_level)
                if e.tr.nx > jit_max_nx:
                    out[n]["skipped"] += 1
                    continue
            try:
                r = ex._solve(task, warm, max_iter=max_iter, **kw_n)
            except RuntimeError as err:  # a QP solver that gives up
                print(f"  {n}: {str(err).splitlines()[0][:100]}", file=sys.stderr)
                continue
            o = out[n]
            o["ms"].append(1e3 * r.solve_time)
            o["setup_s"] += 0.0 if r.cache_hit else r.setup_time
            o["solved"] += bool(r.success)
            if ref is None:
                ref = r
            elif r.success and ref.success:
                o["dx"] = max(o["dx"], float(np.max(np.abs(r._raw["x"] - ref._raw["x"]))))
                o["df"] = max(o["df"], abs(r.objective - ref.objective))
    base = _stats(out[names[0]]["ms"])["median"]
    for n in names:
        st = _stats(out[n]["ms"])
        out[n].update(st, ratio=base / st["median"] if st["n"] else float("nan"), windows=len(pick))
        del out[n]["ms"]
    return out


def cold_plans(env_id: str, starts: int, seed: int) -> dict:
    """Part 3 (see the module doc)."""
    import gymnasium as gym

    from training.experts import Expert

    env = gym.make(env_id)
    its, secs, ok = [], [], 0
    for i in range(starts):
        env.reset(seed=seed + i)
        st = env.unwrapped.state
        ex = Expert(env_id, robot=env.unwrapped.robot)  # no in-process neighbours
        t0 = time.perf_counter()
        res, att = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
        secs.append(time.perf_counter() - t0)
        its.append(sum(max(a["iterations"], 0) for a in att))
        ok += bool(res.success)
    return {"starts": starts, "solved": ok, "iterations_median": float(np.median(its)),
            "iterations_max": int(max(its)), "seconds_median": float(np.median(secs)),
            "seconds_max": float(max(secs))}


def success(env_id: str, episodes: int, seed: int, noise: float) -> dict:
    """Part 4 (see the module doc)."""
    from training.evaluate import evaluate

    rep = evaluate(env_id, "expert", episodes=episodes, seed=seed, noise=noise)
    return {"noise": noise, "episodes": episodes, "seed": seed, "success_rate": rep.success_rate,
            "arrived_rate": rep.arrived_rate, "plan_failures": rep.plan_failures, "expert": rep.expert,
            "cold_plan": rep.cold_plan,
            "seconds": rep.seconds}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", default=",".join(ENVS), help=f"comma-separated env names (default: all {len(ENVS)})")
    ap.add_argument("--seed", type=int, default=100_000, help="first held-out seed (default %(default)s)")
    ap.add_argument("--episodes", type=int, default=100, help="success episodes per noise level")
    ap.add_argument("--noise", default="0,0.02", help="comma-separated action-noise levels")
    ap.add_argument("--replan-episodes", type=int, default=2)
    ap.add_argument("--peer-every", type=int, default=4, help="the present expert on every k-th state")
    ap.add_argument("--solvers", default=",".join(SOLVER_NAMES),
                    help="part 2's solvers, the reference first (default %(default)s)")
    ap.add_argument("--solver-windows", type=int, default=30, help="re-plan NLPs each solver solves")
    ap.add_argument("--solver-episodes", type=int, default=1, help="episodes the NLPs are recorded from")
    ap.add_argument("--jit-max-nx", type=int, default=1500,
                    help="ipopt-jit only on NLPs of at most this many variables (compile time)")
    ap.add_argument("--cold-starts", type=int, default=20)
    ap.add_argument("--skip-replans", action="store_true")
    ap.add_argument("--skip-solvers", action="store_true")
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--skip-success", action="store_true")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if min(a.peer_every, a.episodes, a.cold_starts, a.replan_episodes, a.solver_windows, a.solver_episodes) < 1:
        ap.error("--peer-every, --episodes, --cold-starts, --replan-episodes, --solver-windows and "
                 "--solver-episodes must be >= 1")
    out = {}
    for name in [e.strip() for e in a.envs.split(",") if e.strip()]:
        env_id = name if "/" in name else f"TrackLeg/{name}-v0"
        row = {}
        if not a.skip_replans:
            t0 = time.perf_counter()
            r = replans(env_id, a.replan_episodes, a.seed, a.peer_every)
            row["replans"] = r
            print(f"{env_id} re-plans ({_load()}, {time.perf_counter() - t0:.0f} s): new median "
                  f"{r['new']['median']:.1f} ms p95 {r['new']['p95']:.1f} ms ({r['new']['n']} states; all "
                  f"{r['new_all']['n']}: median {r['new_all']['median']:.1f} p95 {r['new_all']['p95']:.1f}) | "
                  f"present goal re-plan {r['present_goal']['median']:.1f} / {r['present_goal']['p95']:.1f} ms "
                  f"(x{r['ratio_goal']:.1f}) | present track label {r['present_track']['median']:.1f} / "
                  f"{r['present_track']['p95']:.1f} ms (x{r['ratio_track']:.1f}); present failures "
                  f"{r['present_failures']}", flush=True)
        if not a.skip_solvers:
            t0 = time.perf_counter()
            names = tuple(n.strip() for n in a.solvers.split(",") if n.strip())
            bad = [n for n in names if n not in SOLVER_NAMES]
            if bad:
                ap.error(f"--solvers: {bad} not in {SOLVER_NAMES}")
            r = solvers(env_id, a.solver_episodes, a.seed, names, a.solver_windows, a.jit_max_nx)
            row["solvers"] = r
            for n, o in r.items():
                if not o.get("n"):
                    print(f"{env_id} solver {n}: not run ({o.get('skipped', 0)} windows skipped)", flush=True)
                    continue
                print(f"{env_id} solver {n:12s} ({_load()}): median {o['median']:7.1f} ms p95 {o['p95']:7.1f} ms "
                      f"(x{o['ratio']:.2f} vs {names[0]}), solved {o['solved']}/{o['n']}, max |dx| {o['dx']:.1e} "
                      f"|df| {o['df']:.1e}, setup {o['setup_s']:.1f} s", flush=True)
            print(f"{env_id} solvers: {time.perf_counter() - t0:.0f} s", flush=True)
        if not a.skip_cold:
            t0 = time.perf_counter()
            c = cold_plans(env_id, a.cold_starts, a.seed)
            row["cold"] = c
            print(f"{env_id} cold plans ({_load()}): {c['solved']}/{c['starts']} solved, iterations median "
                  f"{c['iterations_median']:g} (max {c['iterations_max']}), {c['seconds_median']:.2f} s median "
                  f"(max {c['seconds_max']:.2f} s)", flush=True)
        if not a.skip_success:
            row["success"] = []
            for nz in [float(x) for x in a.noise.split(",")]:
                s = success(env_id, a.episodes, a.seed, nz)
                row["success"].append(s)
                e = s["expert"]
                print(f"{env_id} expert noise {nz:g} ({_load()}): success {100 * s['success_rate']:.1f}% "
                      f"(arrived {100 * s['arrived_rate']:.0f}%) of {a.episodes - s['plan_failures']} planned "
                      f"({s['plan_failures']} plan failures; seeds "
                      f"{a.seed}..{a.seed + a.episodes - 1}); re-plan median {e['ms_median']:.1f} ms p95 "
                      f"{e['ms_p95']:.1f} ms; fallbacks {e['fallbacks']} of {e['replans']}; {s['seconds']:.0f} s",
                      flush=True)
        out[env_id] = row
        if a.json:
            with open(a.json, "w") as f:
                json.dump(out, f, indent=2, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
