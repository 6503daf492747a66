"""Build the shipped plan library of an env (training/data/plans/<Name>-v0.npz).

    .venv/bin/python scripts/build_plan_library.py TrackLeg/ArticulatedUGV-v0 --seeds 0-15

Plans the expert's cold plan from the env's start to its goal for each
training seed (never an evaluation seed: those start at 100000, the
benchmarks' at 10000 and 100000), the first from the default guess and each
later one warm-started from its nearest solved neighbour, and writes every
solved plan that passes the posture guard into one compressed file that
:class:`training.library.PlanLibrary` reads.
"""

from __future__ import annotations

import argparse
import sys
import time


def _seeds(spec: str) -> list[int]:
    out: list[int] = []
    for part in spec.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part.strip():
            out.append(int(part))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("env_id")
    ap.add_argument("--seeds", default="0-7", help="training seeds, e.g. 0-7 or 0,3,5 (default %(default)s)")
    ap.add_argument("--out", default=None, help="file (default: the shipped path of the env)")
    a = ap.parse_args(argv)
    import gymnasium as gym

    import trackleg_gym  # noqa: F401
    from training.experts import Expert, ExpertSettings
    from training.library import PlanLibrary, shipped_path

    seeds = _seeds(a.seeds)
    if any(s >= 10_000 for s in seeds):
        ap.error("--seeds: use training seeds (< 10000); 10000 and up are held out")
    env = gym.make(a.env_id)
    ex = Expert(a.env_id, ExpertSettings(library=False), robot=env.unwrapped.robot)
    lib = PlanLibrary(a.env_id, ex.robot, shipped=None, cache=None)
    for s in seeds:
        env.reset(seed=s)
        st = env.unwrapped.state
        t0 = time.perf_counter()
        res, att = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
        print(f"seed {s}: {res.status} {sum(max(x['iterations'], 0) for x in att)} iterations "
              f"{time.perf_counter() - t0:.1f} s ({[x['warm_start'] for x in att]})", flush=True)
        if res.success:
            lib.add(st["goal"], st["q"], res)
    path = lib.save_shipped(a.out or shipped_path(a.env_id))
    print(f"{path}: {len(lib)} plans")
    return 0


if __name__ == "__main__":
    sys.exit(main())
