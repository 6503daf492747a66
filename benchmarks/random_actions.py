"""Failure census of the simulator under random actions.

For every registered ``TrackLeg/*-v0`` env (``gym.make``) and its batched
vector env (``gym.make_vec``), runs seeded uniform random actions and counts
how episodes end: a simulator failure (``info["failure"]`` starting with
"numerical failure", by kind), the env's normal termination (success, fall,
forbidden contact, ...), or the time limit.

Usage::

    .venv/bin/python benchmarks/random_actions.py [--episodes 64] [--steps 200]
        [--envs WheelRamp,ArticulatedUGV] [--no-vector] [--no-scalar] [--dump DIR]
        [--sim | --only-sim] [--bang] [--seed 0]

``--sim`` adds (``--only-sim``: only) the raw simulator census: the env's
simulator, terrain and start states, uniform random inputs within the effort
limits (``--bang``: at +-1 x the limits), no env termination (falls and rod
contacts go on), so the states reach joint rates of hundreds of rad/s; an
episode ends only by a simulator failure or after ``--steps`` steps.

``--dump DIR`` saves, for each simulator failure of a scalar episode, the
simulator state before the failing step and the action (``.npz``), to be
replayed by a test.
"""

from __future__ import annotations

import argparse
import collections
import re
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import trackleg_gym  # noqa: F401  (registers the envs)
from trackleg_gym.envs.registration import ENV_IDS

__all__ = ["classify", "main"]

_KINDS = (
    ("projection", "constraint projection did not converge"),
    ("zeno", "(Zeno)"),
    ("locating", "while locating"),
    ("non-finite", "non-finite"),
    ("ran-off", "ran off the modelled terrain"),
    ("impact", "impact active set did not settle"),
    ("switch", "could not switch to mode"),
)


def classify(failure: str | None) -> str:
    """Outcome class of an episode end: 'sim:<kind>' or 'env:<reason>'."""
    if failure is None:
        return "none"
    f = str(failure)
    if f.startswith("numerical failure"):
        for k, key in _KINDS:
            if key in f:
                return f"sim:{k}"
        return "sim:other"
    return "env:" + re.split(r"[:(]", f, maxsplit=1)[0].strip()


def _scalar(env_id: str, episodes: int, steps: int, seed: int, dump: Path | None, examples: dict):
    env = gym.make(env_id, max_episode_steps=steps)
    counts: collections.Counter = collections.Counter()
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        env.action_space.seed(seed + 1000 + ep)
        core = env.unwrapped
        for k in range(steps):
            a = env.action_space.sample()
            st = core._state.sim_states[0] if hasattr(core, "_state") else None
            _, _, term, trunc, info = env.step(a)
            if term or trunc:
                c = classify(info["failure"]) if term else "time limit"
                if term and c == "none":
                    c = "env:success"
                counts[c] += 1
                if c.startswith("sim:"):
                    examples.setdefault((env_id, c), f"ep {ep} step {k}: {info['failure']}")
                    if dump is not None and st is not None:
                        dump.mkdir(parents=True, exist_ok=True)
                        name = env_id.split("/")[1].replace("-v0", "")
                        np.savez(dump / f"{name}_ep{ep}_step{k}.npz", t=st.t, q=st.q, v=st.v,
                                 mode=str(st.mode), u=np.asarray(a, float) * core.core.limits
                                 if hasattr(core, "core") else np.asarray(a, float),
                                 failure=str(info["failure"]))
                break
    env.close()
    return counts


def _vector(env_id: str, episodes: int, steps: int, seed: int, examples: dict):
    venv = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                        max_episode_steps=steps)
    venv.reset(seed=seed)
    venv.action_space.seed(seed + 1000)
    counts: collections.Counter = collections.Counter()
    done = np.zeros(episodes, bool)
    for k in range(steps):
        _, _, term, trunc, info = venv.step(venv.action_space.sample())
        for i in np.flatnonzero((term | trunc) & ~done):
            if term[i]:
                c = classify(info["failure"][i])
                c = "env:success" if c == "none" else c
            else:
                c = "time limit"
            counts[c] += 1
            if c.startswith("sim:"):
                examples.setdefault((env_id + " (vector)", c), f"env {i} step {k}: {info['failure'][i]}")
        done |= term | trunc
        if done.all():
            break
    venv.close()
    return counts


_BANG = False  # --bang: inputs at +-1 x the effort limits (the most violent random inputs)


def _draw(rng, shape):
    a = rng.uniform(-1.0, 1.0, shape)
    return np.sign(a) if _BANG else a


def _sim_scalar(env_id: str, episodes: int, steps: int, seed: int, dump: Path | None, examples: dict):
    """Raw simulator (no env termination): the env's simulator and start states."""
    env = gym.make(env_id)
    core = env.unwrapped.core
    counts: collections.Counter = collections.Counter()
    vmax = 0.0
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        s = env.unwrapped._state.sim_states[0]
        rng = np.random.default_rng(seed + 1000 + ep)
        for k in range(steps):
            u = _draw(rng, core.nu) * core.limits
            try:
                s2, info = core.sim.step(s, u)
                fail = info.failure
            except (np.linalg.LinAlgError, FloatingPointError) as e:
                fail = f"numerical failure: {type(e).__name__}: {e}"
            if fail is not None:
                c = classify("numerical failure: " + fail)
                counts[c] += 1
                examples.setdefault((env_id + " sim", c), f"ep {ep} step {k}: {fail}")
                if dump is not None:
                    dump.mkdir(parents=True, exist_ok=True)
                    name = env_id.split("/")[1].replace("-v0", "")
                    np.savez(dump / f"sim_{name}_ep{ep}_step{k}.npz", t=s.t, q=s.q, v=s.v,
                             mode=str(s.mode), u=u, failure=str(fail))
                break
            s = s2
            vmax = max(vmax, float(np.max(np.abs(s.v))))
        else:
            counts["completed"] += 1
    env.close()
    counts["max |v|"] = round(vmax)
    return counts


def _sim_batch(env_id: str, episodes: int, steps: int, seed: int, examples: dict):
    """Raw batched simulator (no env termination) from the vector env's starts."""
    venv = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point")
    venv.reset(seed=seed)
    core = venv.unwrapped.core
    S = venv.unwrapped._state
    Q, V, modes = S.q.copy(), S.v.copy(), list(S.modes)
    rng = np.random.default_rng(seed + 1000)
    alive = np.arange(episodes)
    counts: collections.Counter = collections.Counter()
    for k in range(steps):
        U = _draw(rng, (episodes, core.nu))[alive] * core.limits
        Q2, V2, m2, infos = core.sim.step_batch(Q, V, U, modes)
        keep = []
        for j, f in enumerate(infos.failure):
            if f is None:
                keep.append(j)
                continue
            c = classify("numerical failure: " + f)
            counts[c] += 1
            examples.setdefault((env_id + " sim batch", c), f"row {alive[j]} step {k}: {f}")
        keep = np.array(keep, int)
        alive = alive[keep]
        Q, V, modes = np.asarray(Q2)[keep], np.asarray(V2)[keep], [m2[j] for j in keep]
        if not alive.size:
            break
    counts["completed"] += int(alive.size)
    venv.close()
    return counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", default="", help="comma-separated env names (default: all)")
    p.add_argument("--no-vector", action="store_true")
    p.add_argument("--no-scalar", action="store_true")
    p.add_argument("--dump", type=Path, default=None)
    p.add_argument("--sim", action="store_true",
                   help="also the raw simulator (no env termination: falls, rod contacts go on)")
    p.add_argument("--only-sim", action="store_true", help="only the raw simulator census")
    p.add_argument("--bang", action="store_true", help="raw simulator inputs at +-1 x the effort limits")
    a = p.parse_args(argv)
    global _BANG
    _BANG = a.bang
    ids = [i for i in ENV_IDS if not a.envs or i.split("/")[1].replace("-v0", "") in a.envs.split(",")]
    examples: dict = {}
    total_sim = 0
    print(f"random actions: {a.episodes} episodes x <= {a.steps} steps, seed {a.seed}"
          + (" (raw simulator: bang-bang inputs)" if a.bang else ""))
    print(f"{'env':<40} {'sim fail':>8} {'env end/ok':>8} {'limit':>6}  s   detail")
    for env_id in ids:
        kinds = () if a.only_sim else ("scalar", "vector")
        if a.sim or a.only_sim:
            kinds += ("sim", "sim-batch")
        for kind in kinds:
            if (kind in ("scalar", "sim") and a.no_scalar) or (kind in ("vector", "sim-batch") and a.no_vector):
                continue
            t0 = time.perf_counter()
            if kind == "scalar":
                c = _scalar(env_id, a.episodes, a.steps, a.seed, a.dump, examples)
            elif kind == "vector":
                c = _vector(env_id, a.episodes, a.steps, a.seed, examples)
            elif kind == "sim":
                c = _sim_scalar(env_id, a.episodes, a.steps, a.seed, a.dump, examples)
            else:
                c = _sim_batch(env_id, a.episodes, a.steps, a.seed, examples)
            sim = sum(v for k, v in c.items() if k.startswith("sim:"))
            envn = sum(v for k, v in c.items() if k.startswith("env:") or k == "completed")
            total_sim += sim
            detail = ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
            print(f"{env_id + ' ' + kind:<40} {sim:>8} {envn:>8} {c['time limit']:>6} "
                  f"{time.perf_counter() - t0:4.0f}  {detail}", flush=True)
    if examples:
        print("\nfirst simulator failure of each kind:")
        for (e, c), msg in examples.items():
            print(f"  {e} {c}: {msg}")
    print(f"\ntotal simulator failures: {total_sim}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
