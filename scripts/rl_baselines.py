#!/usr/bin/env python3
"""RL baselines from scratch: PPO and SAC (stable-baselines3) on the plain goal envs.

    python scripts/rl_baselines.py --out runs/rl [--envs TrackedEllipse,...] [--algos ppo,sac]
        [--timesteps 50000] [--episodes 100] [--seed 0]

For each env and algorithm: ``training.rl.train_rl`` with no demos (the env's
own goals, rewards and endings; ``trackleg train ALGO ENV_ID`` does the same),
the same step budget for every env and algorithm, then the learned policy
(the actor's mean) on the plain env over held-out seeds (from 100000, the
pipeline's evaluation seeds): success is the env's ``info["is_success"]``.
Each run writes ``OUT/<env>-<algo>/summary.json`` with ``"kind": "rl"``, which
``scripts/learning_table.py`` lists beside the learned tracking policies. These
are baselines: they are reported whatever they reach, 0 % included.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

from trackleg_gym.envs import ENV_IDS

ENVS = [e.split("/")[-1].rsplit("-v", 1)[0] for e in ENV_IDS]
"""Env names (``TrackLeg/<name>-v0``) of every robot record with an env, in the registry's order."""
HELD_OUT_SEED = 100_000


def evaluate_plain(env_id: str, policy, episodes: int, seed: int = HELD_OUT_SEED) -> dict:
    """The policy on the plain env over seeds ``seed ..``: success rate, mean return and length."""
    import gymnasium as gym
    import numpy as np

    import trackleg_gym  # noqa: F401

    env = gym.make(env_id, **policy.env_kwargs)
    succ, rets, lens, fails = [], [], [], {}
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        ret, n = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(policy.act(obs))
            ret += float(r)
            n += 1
            if term or trunc:
                break
        succ.append(bool(info.get("is_success", False)))
        f = info.get("failure")
        if f:
            fails[str(f)] = fails.get(str(f), 0) + 1
        rets.append(ret)
        lens.append(n)
    return {"success_rate": float(np.mean(succ)), "return_mean": float(np.mean(rets)),
            "length_mean": float(np.mean(lens)), "failures": fails, "episodes": episodes, "seed": seed}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="PPO and SAC from scratch on the plain goal envs")
    ap.add_argument("--out", required=True, help="output directory (one folder per env and algorithm)")
    ap.add_argument("--envs", default=",".join(ENVS), help=f"comma-separated env names (default: all {len(ENVS)})")
    ap.add_argument("--algos", default="ppo,sac", help="comma-separated: ppo, sac")
    ap.add_argument("--timesteps", type=int, default=50_000, help="env steps per run (default %(default)s)")
    ap.add_argument("--num-envs", type=int, default=16, help="batched envs (default %(default)s)")
    ap.add_argument("--episodes", type=int, default=100, help="held-out evaluation episodes")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    args = ap.parse_args(argv)
    envs = [e for e in args.envs.split(",") if e]
    bad = [e for e in envs if e not in ENVS]
    algos = [a for a in args.algos.split(",") if a]
    if bad or any(a not in ("ppo", "sac") for a in algos) or args.timesteps < 1 or args.episodes < 1:
        print(f"error: envs {envs} (accepted {ENVS}), algos {algos} (accepted ppo, sac), "
              f"timesteps {args.timesteps} and episodes {args.episodes} (>= 1)", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from training.rl import RLConfig, train_rl

    for e in envs:
        env_id = f"TrackLeg/{e}-v0"
        for algo in algos:
            d = out / f"{e}-{algo}"
            if (d / "summary.json").is_file():
                print(f"{d}: done already")
                continue
            d.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            cfg = RLConfig(algo=algo, timesteps=args.timesteps, num_envs=args.num_envs, init="none",
                           seed=args.seed)
            pol, info = train_rl(env_id, None, cfg, save_sb3=d / f"{algo}.zip", log_every=0,
                                 echo=lambda line: None)
            train_s = time.perf_counter() - t0
            pol.save(d / f"{algo}.pt")
            ev = evaluate_plain(env_id, pol, args.episodes)
            summary = {"kind": "rl", "env_id": env_id, "algo": algo.upper(), "timesteps": info["timesteps"],
                       "num_envs": args.num_envs, "seed": args.seed, "train_seconds": round(train_s, 1),
                       "training": info, "success_rate": ev["success_rate"], "evaluation": ev,
                       "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                       "command": " ".join(["python scripts/rl_baselines.py"] + (argv or sys.argv[1:]))}
            tmp = d / "summary.json.tmp"
            tmp.write_text(json.dumps(summary, indent=2, default=str))
            tmp.replace(d / "summary.json")
            print(f"{env_id} {algo.upper()} {info['timesteps']} steps ({train_s:.0f} s): held-out success "
                  f"{100 * ev['success_rate']:.0f} % over {args.episodes}, return {ev['return_mean']:.2f}, "
                  f"failures {ev['failures']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
