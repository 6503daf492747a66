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

and records the resident set size (RSS, ``/proc/self/status``) after
``--warmup`` steps and at the end, with samples in between. Goal (issue 16):
zero exceptions, zero NaN, RSS growth under 10 MB after warm-up.

Usage::

    nice -n 10 .venv/bin/python benchmarks/soak.py [--steps 1000000] [--warmup 20000]
        [--envs ArticulatedUGV,TrackedBicycle] [--seed 0] [--json soak.json]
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
    """Compiled libraries this process has loaded (new contact modes load new ones; a
    library cannot be unloaded, so their number explains RSS growth)."""
    from trackleg_gym.sim import compiled

    return len(getattr(compiled, "_OPENED", ()))


def soak_one(env_id: str, steps: int, warmup: int, seed: int, samples: int = 10) -> dict:
    """Run one env in this process; returns the counts (see the module doc)."""
    import gymnasium as gym
    import numpy as np

    import trackleg_gym  # noqa: F401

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
    exceptions: collections.Counter = collections.Counter()
    ends: collections.Counter = collections.Counter()
    nonfinite = 0
    episodes = 0
    rss_start = None
    libs_start = 0
    trace = []
    every = max(1, (steps - warmup) // max(1, samples))
    t0 = time.perf_counter()
    t_warm = t0
    for k in range(steps):
        if k == warmup:
            import gc

            gc.collect()
            rss_start = rss_mb()
            libs_start = _libraries()
            t_warm = time.perf_counter()
            trace.append((k, round(rss_start, 1)))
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
        if k > warmup and (k - warmup) % every == 0:
            trace.append((k, round(rss_mb(), 1)))
    import gc

    gc.collect()
    rss_end = rss_mb()
    libs_end = _libraries()
    wall = time.perf_counter() - t0
    if rss_start is None:
        rss_start = trace[0][1] if trace else rss_end
        libs_start = libs_end
    sim_failures = {k: v for k, v in ends.items() if k.startswith("sim:")}
    return {
        "env": env_id, "steps": steps, "warmup": warmup, "seed": seed, "episodes": episodes,
        "exceptions": sum(exceptions.values()), "exception_kinds": dict(exceptions),
        "nonfinite": nonfinite, "sim_failures": sum(sim_failures.values()), "sim_failure_kinds": sim_failures,
        "episode_ends": dict(ends), "warnings": dict(warned),
        "rss_start_mb": round(rss_start, 1), "rss_end_mb": round(rss_end, 1),
        "rss_growth_mb": round(rss_end - rss_start, 1), "rss_trace": trace,
        "compiled_libraries": [libs_start, libs_end],
        "wall_s": round(wall, 1),
        "steps_per_s": round((steps - min(warmup, steps)) / max(1e-9, time.perf_counter() - t_warm), 1),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1_000_000, help="random-action steps per env (default 1e6)")
    p.add_argument("--warmup", type=int, default=None,
                   help="steps before the start RSS is taken (default min(20000, steps/10))")
    p.add_argument("--envs", default=None, help="comma-separated env names (default: every registered env)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # the child process
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"--steps {a.steps}: need >= 1")
    warmup = a.warmup if a.warmup is not None else min(20000, a.steps // 10)
    if a.one:
        print(json.dumps(soak_one(a.one, a.steps, warmup, a.seed)), flush=True)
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
               "--warmup", str(warmup), "--seed", str(a.seed)]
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
            if l1 != l0:
                print(f"    compiled libraries loaded after warm-up: {l0} -> {l1} (contact modes first visited)")
        rows.append(row)
    print(f"load at the end {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
        print(f"wrote {a.json}")
    bad = sum(r.get("exceptions", 0) + r.get("nonfinite", 0) + (1 if "crash" in r else 0) for r in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
