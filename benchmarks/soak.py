"""Soak: many random-action steps per env, counting what goes wrong.

For each registered ``TrackLeg/*-v0`` env (or ``--envs``), in a fresh child
process of its own (so that one env's memory does not show in another's),
runs ``--steps`` seeded uniform random actions through ``gym.make(id)``,
resetting at every episode end, and counts

* exceptions raised by ``step`` or ``reset`` (by type; the env is reset and
  the run goes on),
* observations or rewards that are not finite,
* named simulator failures (``info["failure"]`` starting with
  "numerical failure", by kind, as ``benchmarks/random_actions.py`` classifies
  them) and the env's normal episode ends,

and records the resident set size (RSS, ``/proc/self/status``) right after
``gym.make``, after ``--warmup`` steps and at the end, with a sample every
``--every`` steps in between (each sample also gives the compiled libraries
loaded, the compiled mode steps alive and the mode steps built so far: a
mode step evicted from its bounded cache and built again counts twice).
Goal (issue 16): zero exceptions, zero NaN, RSS growth under 10 MB after
warm-up. ``--plot FILE.png`` draws RSS against steps for every env.

Usage::

    nice -n 10 .venv/bin/python benchmarks/soak.py [--steps 1000000] [--warmup 20000]
        [--every 10000] [--envs ArticulatedUGV,TrackedBicycle] [--seed 0] [--json soak.json]
        [--plot soak.png]
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def rss_mb() -> float:
    """Resident set size of this process (MB)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # peak, where /proc is missing


def _libraries() -> int:
    """Compiled libraries this process holds open (new contact modes load new ones)."""
    from trackleg_gym.sim import compiled

    return len(getattr(compiled, "_OPENED", ()))


_BUILT = [0]


def _count_mode_steps() -> None:
    """Count every ModeStep construction (first visits and rebuilds after an eviction)."""
    from trackleg_gym.sim import modestep

    init = modestep.ModeStep.__init__

    def counted(self, *args, **kwargs):
        _BUILT[0] += 1
        init(self, *args, **kwargs)

    modestep.ModeStep.__init__ = counted


def _mode_steps_alive() -> int:
    """Compiled mode steps held by the per-robot caches."""
    from trackleg_gym.sim import modestep

    return sum(len(c) for c in modestep._STEP_CACHE.values())


def _sample(k: int) -> list:
    return [k, round(rss_mb(), 1), _libraries(), _mode_steps_alive(), _BUILT[0]]


TRACE_COLUMNS = ["step", "rss_mb", "libraries", "mode_steps_alive", "mode_steps_built"]


def soak_one(env_id: str, steps: int, warmup: int, seed: int, every: int | None = None) -> dict:
    """Run one env in this process; returns the counts (see the module doc)."""
    import gc

    import gymnasium as gym
    import numpy as np

    import trackleg_gym  # noqa: F401

    _count_mode_steps()

    sys.path.insert(0, str(HERE))
    import warnings

    from random_actions import classify

    warned: collections.Counter = collections.Counter()

    def on_warning(message, category, filename, lineno, file=None, line=None):
        warned[f"{category.__name__}: {str(message)[:120]}"] += 1

    warnings.showwarning = on_warning
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    gc.collect()
    trace = [_sample(0)]
    rss_initial = trace[0][1]
    exceptions: collections.Counter = collections.Counter()
    ends: collections.Counter = collections.Counter()
    nonfinite = 0
    episodes = 0
    rss_start = None
    libs_start = 0
    every = every or max(1, steps // 100)
    t0 = time.perf_counter()
    t_warm = t0
    for k in range(steps):
        if k == warmup and k > 0:
            gc.collect()
            rss_start = rss_mb()
            libs_start = _libraries()
            t_warm = time.perf_counter()
            if trace[-1][0] != k:
                trace.append(_sample(k))
        try:
            obs, r, term, trunc, info = env.step(env.action_space.sample())
        except Exception as e:  # noqa: BLE001  (counted: the goal is zero)
            exceptions[f"{type(e).__name__}: {str(e)[:160]}"] += 1
            episodes += 1
            env.reset(seed=seed + episodes)
            continue
        if not (np.all(np.isfinite(obs)) and math.isfinite(float(r))):
            nonfinite += 1
        if term or trunc:
            ends[classify(info.get("failure")) if term else "time limit"] += 1
            episodes += 1
            try:
                env.reset(seed=seed + episodes)
            except Exception as e:  # noqa: BLE001
                exceptions[f"reset {type(e).__name__}: {str(e)[:160]}"] += 1
        if (k + 1) % every == 0 and k + 1 < steps:
            trace.append(_sample(k + 1))
    gc.collect()
    rss_end = rss_mb()
    libs_end = _libraries()
    trace.append(_sample(steps))
    wall = time.perf_counter() - t0
    if rss_start is None:
        rss_start = rss_initial
        libs_start = trace[0][2]
    sim_failures = {k: v for k, v in ends.items() if k.startswith("sim:")}
    return {
        "env": env_id, "steps": steps, "warmup": warmup, "seed": seed, "episodes": episodes,
        "exceptions": sum(exceptions.values()), "exception_kinds": dict(exceptions),
        "nonfinite": nonfinite, "sim_failures": sum(sim_failures.values()), "sim_failure_kinds": sim_failures,
        "episode_ends": dict(ends), "warnings": dict(warned),
        "rss_initial_mb": rss_initial, "rss_start_mb": round(rss_start, 1), "rss_end_mb": round(rss_end, 1),
        "rss_growth_mb": round(rss_end - rss_start, 1), "rss_peak_after_warmup_mb":
            max([r[1] for r in trace if r[0] >= warmup] + [round(rss_end, 1)]),
        "trace_columns": TRACE_COLUMNS, "rss_trace": trace,
        "compiled_libraries": [libs_start, libs_end], "mode_steps_built": _BUILT[0],
        "wall_s": round(wall, 1),
        "steps_per_s": round((steps - min(warmup, steps)) / max(1e-9, time.perf_counter() - t_warm), 1),
    }


def plot(rows: list[dict], path: str) -> None:
    """RSS against steps for every soaked env (one small PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("--plot needs matplotlib (pip install matplotlib); no figure written")
        return
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for r in rows:
        if "rss_trace" not in r:
            continue
        tr = r["rss_trace"]
        name = r["env"].split("/")[-1]
        ax.plot([t[0] for t in tr], [t[1] for t in tr], label=f"{name} ({r['rss_growth_mb']:+.1f} MB after warm-up)")
        ax.axvline(r["warmup"], color="0.8", lw=0.8)
    ax.set_xlabel("random-action steps")
    ax.set_ylabel("RSS (MB)")
    ax.set_title("soak: resident memory (grey: end of warm-up)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1_000_000, help="random-action steps per env (default 1e6)")
    p.add_argument("--warmup", type=int, default=None,
                   help="steps before the start RSS is taken (default min(20000, steps/10))")
    p.add_argument("--every", type=int, default=None, help="RSS sample period in steps (default steps/100)")
    p.add_argument("--envs", default=None, help="comma-separated env names (default: every registered env)")
    p.add_argument("--plot", default=None, help="write a PNG of RSS against steps here (needs matplotlib)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # the child process
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"--steps {a.steps}: need >= 1")
    if a.every is not None and a.every < 1:
        p.error(f"--every {a.every}: need >= 1")
    warmup = a.warmup if a.warmup is not None else min(20000, a.steps // 10)
    if not 0 <= warmup < a.steps:
        p.error(f"--warmup {warmup}: need 0 <= warmup < steps ({a.steps})")
    if a.one:
        print(json.dumps(soak_one(a.one, a.steps, warmup, a.seed, a.every)), flush=True)
        return 0
    sys.path.insert(0, str(HERE.parent))
    from trackleg_gym.envs.registration import ENV_IDS

    ids = list(ENV_IDS)
    if a.envs:
        want = [f"TrackLeg/{n.strip()}-v0" if "/" not in n else n.strip() for n in a.envs.split(",") if n.strip()]
        bad = [w for w in want if w not in ids]
        if bad:
            p.error(f"--envs: unknown {bad}; registered: {ids}")
        ids = want
    print(f"soak: {a.steps:,} random-action steps per env, warm-up {warmup:,}; load {os.getloadavg()[0]:.2f}",
          flush=True)
    print(f"{'env':<34} {'steps/s':>8} {'episodes':>8} {'exc':>4} {'NaN':>4} {'simfail':>7} "
          f"{'RSS start':>9} {'end':>7} {'growth':>7}", flush=True)
    rows = []
    for env_id in ids:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--one", env_id, "--steps", str(a.steps),
               "--warmup", str(warmup), "--seed", str(a.seed)] + (["--every", str(a.every)] if a.every else [])
        pr = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if pr.returncode != 0:
            row = {"env": env_id, "crash": pr.returncode, "stderr": pr.stderr[-2000:]}
            print(f"{env_id:<34} CRASHED (exit {pr.returncode}): {pr.stderr.strip().splitlines()[-1:]}",
                  flush=True)
        else:
            row = json.loads(pr.stdout.strip().splitlines()[-1])
            print(f"{env_id:<34} {row['steps_per_s']:>8.0f} {row['episodes']:>8} {row['exceptions']:>4} "
                  f"{row['nonfinite']:>4} {row['sim_failures']:>7} {row['rss_start_mb']:>9.1f} "
                  f"{row['rss_end_mb']:>7.1f} {row['rss_growth_mb']:>+7.1f}", flush=True)
            for k, v in row["exception_kinds"].items():
                print(f"    exception x{v}: {k}")
            for k, v in row["sim_failure_kinds"].items():
                print(f"    {k} x{v}")
            for k, v in row["warnings"].items():
                print(f"    warning x{v}: {k}")
            l0, l1 = row["compiled_libraries"]
            print(f"    RSS after gym.make {row['rss_initial_mb']:.1f} MB, peak after warm-up "
                  f"{row['rss_peak_after_warmup_mb']:.1f} MB; compiled libraries open {l0} -> {l1}; "
                  f"mode steps built {row['mode_steps_built']} (alive at the end {row['rss_trace'][-1][3]})")
        rows.append(row)
    print(f"load at the end {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
        print(f"wrote {a.json}")
    if a.plot:
        plot(rows, a.plot)
    bad = sum(r.get("exceptions", 0) + r.get("nonfinite", 0) + (1 if "crash" in r else 0) for r in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
