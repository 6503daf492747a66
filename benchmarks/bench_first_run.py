"""The first run on an empty compile cache: compiled on demand
(``TRACKLEG_COMPILE_AFTER=256``) against every function compiled at once
(``TRACKLEG_COMPILE_AFTER=0``, the default), same env, same actions, same run.

    .venv/bin/python benchmarks/bench_first_run.py [--ids ArticulatedUGV,WheeledBicycle] [--envs 64] [--steps 200]

Each side is a child process on its own empty cache directory (deleted
after); printed per env: wall time of the steps (env creation and reset
included), libraries in the cache at the end, the ratio, and whether the two
sides' observations are equal bit for bit (the virtual machine and the
compiled C compute the same).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = r"""
import hashlib, json, sys, time
t0 = time.perf_counter()
import numpy as np, gymnasium as gym, trackleg_gym
env_id, N, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env = (gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point") if N > 0 else gym.make(env_id))
obs, _ = env.reset(seed=0)
rng = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(steps):
    a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
    obs, r, term, trunc, info = env.step(a)
    h.update(np.ascontiguousarray(obs).tobytes())
    if N == 0 and (term or trunc):
        obs, _ = env.reset()
print(json.dumps({"seconds": time.perf_counter() - t0, "obs": h.hexdigest()}))
"""


def _side(env_id: str, n: int, steps: int, compile_after: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="tl-first-run-") as cache:
        env = dict(os.environ, TRACKLEG_CACHE_DIR=cache)
        env["TRACKLEG_COMPILE_AFTER"] = compile_after
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", _CHILD, f"TrackLeg/{env_id}-v0", str(n), str(steps)],
                           capture_output=True, text=True, env=env, check=False)
        wall = time.perf_counter() - t
        if p.returncode != 0:
            raise SystemExit(f"{env_id}: the child process failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
        out = json.loads(p.stdout.strip().splitlines()[-1])
        out["wall"] = wall
        out["libraries"] = len(list(Path(cache).glob("tl_*.so")))
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ids", default="ArticulatedUGV,WheeledBicycle", help="env names (without TrackLeg/ and -v0)")
    ap.add_argument("--envs", type=int, default=64, help="0: the scalar env; N > 0: the vector env of N")
    ap.add_argument("--steps", type=int, default=200, help="env steps per side")
    ap.add_argument("--after", type=int, default=256, help="TRACKLEG_COMPILE_AFTER of the on-demand side")
    args = ap.parse_args()
    if args.envs < 0 or args.steps < 1 or args.after < 1:
        raise SystemExit(f"--envs {args.envs} / --steps {args.steps} / --after {args.after}: need --envs >= 0, "
                         "--steps >= 1 and --after >= 1")
    what = "scalar env" if args.envs == 0 else f"vector env of {args.envs}"
    print(f"first run on an empty compile cache, {what}, {args.steps} random-action steps, "
          f"{os.cpu_count()} cores")
    print(f"on demand: TRACKLEG_COMPILE_AFTER={args.after}")
    print(f"{'env':16s} {'at once (s)':>12s} {'libs':>5s} {'on demand (s)':>14s} {'libs':>5s} {'ratio':>6s}  same obs")
    for env_id in [s.strip() for s in args.ids.split(",") if s.strip()]:
        eager = _side(env_id, args.envs, args.steps, "0")
        lazy = _side(env_id, args.envs, args.steps, str(args.after))
        print(f"{env_id:16s} {eager['seconds']:12.1f} {eager['libraries']:5d} {lazy['seconds']:14.1f} "
              f"{lazy['libraries']:5d} {eager['seconds'] / lazy['seconds']:5.1f}x  "
              f"{'yes' if eager['obs'] == lazy['obs'] else 'NO'}", flush=True)


if __name__ == "__main__":
    main()
