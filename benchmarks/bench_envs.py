"""Benchmark of the TrackLeg environments beside MuJoCo's InvertedDoublePendulum-v5, same run.

For every id it measures environment steps per second and simulated seconds
per wall-clock second (= steps/s x dt; higher is better), with uniform random
actions and a reset at every episode end (as training sees it):

* ``scalar``: ``gym.make(id)`` (with Gymnasium's default wrappers);
* ``subproc``: stable-baselines3 ``SubprocVecEnv`` of ``--workers`` scalar envs
  (default 2 = the cores here);
* ``batched N``: the native vector env ``gym.make_vec(id, num_envs=N)``
  (one batched simulator call per step), N = 1, 64, 1024.

The peer, measured the same way in the same process: Gymnasium's
``InvertedDoublePendulum-v5`` (MuJoCo, dt = 0.05 s, ``gym.make``; and its
``SyncVectorEnv`` for N = 64). Ratios are of simulated seconds per second
against MuJoCo's scalar env; TrackLeg envs run at the same control period
(dt = 0.05 s).

The same-robot peer: for WheeledBicycle and ArticulatedUGV, the MuJoCo models of
the same robots in ``../shared/peers/mujoco`` (``peer_env.py`` registers
``MJPeer/WheeledBicycle-v0`` and ``MJPeer/ArticulatedUGV-v0``: masses and
inertias from the project's URDFs, the same action scaling, 0.05 s control
period, failure endings and time limit), at MuJoCo steps of 0.002 s and
0.01 s, measured in the same repetition as the row: ``gym.make`` against the
scalar env and ``SyncVectorEnv`` of 64 against ``batched 64`` (``--peer-dir``
points elsewhere; ``--no-peer`` skips it). Run::

    .venv/bin/python benchmarks/bench_envs.py [--seconds 2] [--warmup 1] [--ids TrackedEllipse,...] [--repeat 3]
                                              [--settle 20]

``--settle S`` first steps each row's envs (scalar and every batched size) with
random actions, S seconds each per round, until a round compiles no new
library into the cache (at most ``--settle-max`` seconds per row), so that the
row measures the steady state. Robots with many contact modes (the articulated
UGV) meet new mode entries, release probes and wedge steps for minutes on a
fresh cache; without settling, their rows include compile time (the row then
says how many libraries it compiled).

The machine here has 2 cores and is shared: compare the ratios of one run, not
absolute figures across runs. Each cell's ratio is against the peer measured
just before and after its row; with ``--repeat R`` every row is measured R
times and each cell shows the median (figures and ratio), so a burst of load
from other processes moves one repetition, not the result.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import trackleg_gym
from trackleg_gym.envs import ENV_IDS

BATCH_SIZES = (1, 64, 1024)


WARMUP = 1.0  # s of stepping before each measurement (set by --warmup)


def _libraries() -> int:
    """Compiled libraries in the compile cache (a row that adds some measured compiles)."""
    from trackleg_gym.sim.compiled import cache_dir

    return len(list(cache_dir().glob("tl_*.so")))


def _time_loop(step, seconds: float, min_iters: int = 2) -> tuple[int, float]:
    # warm up: the first visits of contact modes build and compile their steps (cached on
    # disk, but a fresh subprocess still derives each mode's equations once)
    t0 = time.perf_counter()
    step()
    while time.perf_counter() - t0 < WARMUP:
        step()
    n, t0 = 0, time.perf_counter()
    while True:
        step()
        n += 1
        el = time.perf_counter() - t0
        if el >= seconds and n >= min_iters:
            return n, el


def bench_scalar(make, seconds: float, seed: int = 0) -> tuple[float, float]:
    env = make()
    env.reset(seed=seed)
    env.action_space.seed(seed)
    state = {"env": env}

    def step():
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()

    n, el = _time_loop(step, seconds)
    dt = env.unwrapped.dt
    env.close()
    del state
    return n / el, n / el * dt


def settle(env_id: str, sizes: list[int], seconds: float, max_seconds: float) -> tuple[int, float, bool]:
    """Step ``env_id``'s scalar env and its vector envs of ``sizes`` with random
    actions, ``seconds`` each per round, until a round adds no library to the
    compile cache or ``max_seconds`` have passed. Returns (libraries compiled,
    seconds, settled)."""
    global WARMUP
    saved, WARMUP = WARMUP, 0.0
    t0, built, rnd = time.perf_counter(), 0, 0
    try:
        while True:
            rnd += 1
            libs0 = _libraries()
            bench_scalar(lambda: gym.make(env_id), seconds, seed=rnd)
            for n in sizes:
                bench_batched(env_id, n, seconds, seed=rnd)
            new = _libraries() - libs0
            built += new
            el = time.perf_counter() - t0
            print(f"  settling {env_id}: round {rnd}, {new} libraries compiled ({built} in {el:.0f} s)", flush=True)
            if new == 0:
                return built, el, True
            if el >= max_seconds:
                return built, el, False
    finally:
        WARMUP = saved


def bench_subproc(env_id: str, workers: int, seconds: float) -> tuple[float, float]:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv([lambda: gym.make(env_id) for _ in range(workers)])
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    shape = (workers,) + venv.action_space.shape
    dt = venv.get_attr("dt")[0]

    def step():
        venv.step(rng.uniform(-1, 1, shape).astype(np.float32))  # SB3 resets ended envs itself

    n, el = _time_loop(step, seconds)
    venv.close()
    return n * workers / el, n * workers / el * dt


def bench_batched(env_id: str, N: int, seconds: float, seed: int = 0) -> tuple[float, float]:
    venv = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point")
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = venv.action_space.shape

    def step():
        venv.step(rng.uniform(-1, 1, shape).astype(np.float32))  # autoreset inside

    n, el = _time_loop(step, seconds)
    dt = venv.unwrapped.dt
    venv.close()
    return n * N / el, n * N / el * dt


def bench_mujoco_sync(N: int, seconds: float) -> tuple[float, float]:
    venv = gym.make_vec("InvertedDoublePendulum-v5", num_envs=N, vectorization_mode="sync")
    venv.reset(seed=0)
    rng = np.random.default_rng(0)

    def step():
        venv.step(rng.uniform(-1, 1, venv.action_space.shape))

    n, el = _time_loop(step, seconds)
    return n * N / el, n * N / el * 0.05


PEER_IDS = {"WheeledBicycle": "MJPeer/WheeledBicycle-v0", "ArticulatedUGV": "MJPeer/ArticulatedUGV-v0"}
"""TrackLeg env name -> the same robot's MuJoCo peer id (registered by ``peer_env.py``)."""
PEER_STEPS = (0.002, 0.01)
"""MuJoCo time steps (s) of the same-robot peer."""


def load_peer(peer_dir: str) -> bool:
    """Import ``peer_env`` from ``peer_dir`` (registers the MJPeer ids); False if unavailable."""
    import importlib
    import sys

    path = os.path.abspath(peer_dir)
    if not os.path.exists(os.path.join(path, "peer_env.py")):
        print(f"same-robot peer: {path}/peer_env.py not found (--peer-dir)")
        return False
    if path not in sys.path:
        sys.path.insert(0, path)
    try:
        importlib.import_module("peer_env")
    except Exception as e:  # noqa: BLE001 - report and go on
        print(f"same-robot peer: unavailable ({e}); pip install 'trackleg-gym[bench]'")
        return False
    return True


def bench_peer(peer_id: str, timestep: float, N: int, seconds: float) -> tuple[float, float]:
    """The same-robot MuJoCo peer: ``gym.make`` (N = 0) or a SyncVectorEnv of N."""
    if N == 0:
        return bench_scalar(lambda: gym.make(peer_id, timestep=timestep), seconds)
    venv = gym.make_vec(peer_id, num_envs=N, vectorization_mode="sync", timestep=timestep)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)

    def step():
        venv.step(rng.uniform(-1, 1, venv.action_space.shape))

    n, el = _time_loop(step, seconds)
    venv.close()
    return n * N / el, n * N / el * 0.05


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement (s)")
    ap.add_argument("--ids", default=",".join(i.split("/")[1][:-3] for i in ENV_IDS),
                    help="comma-separated env names (without TrackLeg/ and -v0)")
    ap.add_argument("--workers", type=int, default=2, help="SubprocVecEnv workers")
    ap.add_argument("--batch", default=",".join(map(str, BATCH_SIZES)), help="batched sizes N")
    ap.add_argument("--warmup", type=float, default=1.0, help="s of stepping before each measurement")
    ap.add_argument("--repeat", type=int, default=1, help="measure each row this many times; print medians")
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--peer-dir", default=os.path.join(here, "..", "..", "shared", "peers", "mujoco"),
                    help="directory of the same-robot MuJoCo peer (peer_env.py)")
    ap.add_argument("--no-peer", action="store_true", help="skip the same-robot MuJoCo peer")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="before each row, step its envs in rounds of this many s each until a round compiles "
                         "no new library (0: off)")
    ap.add_argument("--settle-max", type=float, default=900.0, help="at most this many s of settling per row")
    args, _ = ap.parse_known_args(argv)  # run_all.py passes every benchmark the same flags
    global WARMUP
    WARMUP = args.warmup
    sizes = [int(x) for x in args.batch.split(",") if x]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, trackleg-gym {trackleg_gym.__version__}, "
          f"{args.seconds:g} s per measurement")
    def mj_make():
        return gym.make("InvertedDoublePendulum-v5")

    try:
        mj_steps, mj_sim = bench_scalar(mj_make, args.seconds)
        mj64_steps, mj64_sim = bench_mujoco_sync(64, args.seconds)
    except Exception as e:  # noqa: BLE001 - report and go on
        print(f"mujoco: unavailable ({e}); pip install 'trackleg-gym[bench]'")
        mj_steps = mj_sim = None
    if mj_sim:
        print(f"\npeer  InvertedDoublePendulum-v5 (MuJoCo, dt 0.05 s): gym.make {mj_steps:9.0f} steps/s "
              f"{mj_sim:8.1f} sim-s/s | SyncVectorEnv N=64 {mj64_steps:9.0f} steps/s {mj64_sim:8.1f} sim-s/s")
        print("(the peer is measured again before and after each row; the row's ratios use their mean, "
              "so load from other processes affects both sides alike)")
    peer_ok = bool(mj_sim) and not args.no_peer and load_peer(args.peer_dir)
    if peer_ok:
        print("same-robot peer (MuJoCo models of the same robots, ../shared/peers/mujoco) at "
              + " and ".join(f"{ts:g} s" for ts in PEER_STEPS)
              + ": measured in each repetition of its robot's row; ratios TrackLeg / peer")
    peer_rows: list[str] = []
    cols = ["scalar", f"subproc x{args.workers}"] + [f"batched {n}" for n in sizes]
    print(f"\n{'env':24s} {'peer sim-s/s':>12s} " + " ".join(f"{c:>22s}" for c in cols))
    print(f"{'':24s} {'':>12s} " + " ".join(f"{'steps/s  sim-s/s (x mj)':>22s}" for _ in cols))
    for name in args.ids.split(","):
        env_id = f"TrackLeg/{name}-v0"
        reps = []  # per repetition: (peer sim-s/s, [(steps/s, sim-s/s) per column])
        if args.settle > 0:
            built, el, ok = settle(env_id, sizes, args.settle, args.settle_max)
            if not ok:
                print(f"  (not settled: {built} libraries compiled in {el:.0f} s, the last round still compiled; "
                      "the row may include compile time)", flush=True)
        libs0 = _libraries()
        for _ in range(max(1, args.repeat)):
            peer = [bench_scalar(mj_make, args.seconds)[1]] if mj_sim else []
            row = [bench_scalar(lambda env_id=env_id: gym.make(env_id), args.seconds)]
            row.append(bench_subproc(env_id, args.workers, args.seconds))
            for n in sizes:
                row.append(bench_batched(env_id, n, args.seconds))
            same = {}
            if peer_ok and name in PEER_IDS:
                for ts in PEER_STEPS:
                    same[ts] = (bench_peer(PEER_IDS[name], ts, 0, args.seconds)[1],
                                bench_peer(PEER_IDS[name], ts, 64, args.seconds)[1] if 64 in sizes else None)
            if mj_sim:
                peer.append(bench_scalar(mj_make, args.seconds)[1])
            reps.append((float(np.mean(peer)) if peer else None, row, same))
        ref = float(np.median([r for r, *_ in reps])) if mj_sim else None
        cells = []
        for c in range(len(cols)):
            steps = float(np.median([row[c][0] for _, row, _ in reps]))
            simss = float(np.median([row[c][1] for _, row, _ in reps]))
            ratio = f"{np.median([row[c][1] / r for r, row, _ in reps]):5.2f}x" if ref else "  -  "
            cells.append(f"{steps:8.0f} {simss:7.1f} {ratio}")
        print(f"{name:24s} {ref or 0:12.1f} " + " ".join(f"{c:>22s}" for c in cells), flush=True)
        if len(reps) > 1 and ref:
            spread = [f"{min(row[c][1] / r for r, row, _ in reps):.2f}-{max(row[c][1] / r for r, row, _ in reps):.2f}x"
                      for c in range(len(cols))]
            print(f"{'  (range over repeats)':37s} " + " ".join(f"{x:>22s}" for x in spread), flush=True)
        built = _libraries() - libs0
        if built:
            print(f"  ({built} libraries compiled into the cache during this row: its figures include compile "
                  "time; run it again)", flush=True)
        if reps[0][2]:
            i64 = cols.index("batched 64") if "batched 64" in cols else None
            for ts in PEER_STEPS:
                p1 = float(np.median([sm[ts][0] for _, _, sm in reps]))
                r1 = float(np.median([row[0][1] / sm[ts][0] for _, row, sm in reps]))
                line = (f"  vs {PEER_IDS[name]} at {ts:g} s: gym.make {p1:7.1f} sim-s/s ({p1 / ref:5.2f}x mj), "
                        f"TrackLeg scalar / peer {r1:5.2f}x")
                if i64 is not None:
                    p64 = float(np.median([sm[ts][1] for _, _, sm in reps]))
                    r64 = float(np.median([row[i64][1] / sm[ts][1] for _, row, sm in reps]))
                    line += f"; SyncVectorEnv 64 {p64:7.1f} sim-s/s, TrackLeg batched 64 / peer {r64:5.2f}x"
                print(line, flush=True)
                peer_rows.append(f"{name} {ts:g} s: scalar {r1:.2f}x"
                                 + (f", 64 envs {r64:.2f}x" if i64 is not None else ""))
    if peer_rows:
        print("\nTrackLeg env / same-robot MuJoCo peer (same run): " + "; ".join(peer_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
