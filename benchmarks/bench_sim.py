"""Benchmark of the analytic simulator against MuJoCo and pymunk, same run.

Measures simulated seconds per wall-clock second (higher is better):

* ``trackleg``: every catalog robot, zero input from its default state (reset to
  it after each simulated second, so contact events recur as they would in an
  episode), at MuJoCo's control period (0.05 s, RK4 sub-steps of <= 10 ms: the
  accuracy of the physics tests), single state (``Simulator.step``) and batched
  (``Simulator.step_batch``, N = 1, 64, 1024); peak memory of the N = 1024
  run (tracemalloc over three batched steps, measured apart from the timing:
  Python and numpy allocations). Batches of >= 16 rows run on the SIMD lane
  kernel (trackleg_gym/sim/lanes.py; 8 states per instruction with AVX-512, else
  4; vector sin/cos),
  compiled in the warm-up on first use (tens of seconds per mode for the big
  robots; cached afterwards); ``TRACKLEG_LANES=0`` measures the scalar batch;
* ``mujoco``: Gymnasium's ``InvertedDoublePendulum-v5`` environment
  (``gym.make``, dt = 0.05 s = 5 x 0.01 s MuJoCo steps), zero action, reset on
  termination; and its raw ``env.unwrapped.step``;
* ``pymunk``: a wheel on a 20 degree ramp, 1 kHz steps (the rate at which it
  reaches 5e-4 relative error on the closed form, see tests/test_sim_wheel.py).

Ratios are printed against MuJoCo's environment, measured again before and after each
robot's row (``xMJ``, ``xMJ1024``: the row uses the mean, so load from other processes
on a shared machine that stays for the row affects both sides alike), and against the
same env stepped interleaved with each measurement (``xMJi``, ``xMJi1024``: ten
alternating chunks of ``seconds / 10`` each, so load that changes within seconds
affects both sides alike too). Run::

    .venv/bin/python benchmarks/bench_sim.py [--seconds 1.0] [--robots wheel_ramp,...]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
import tracemalloc

import numpy as np

from trackleg_gym import robots, sim

DT = 0.05


def _timed(fn, seconds: float, warmup: int = 1) -> tuple[int, float]:
    for _ in range(warmup):  # warm up (compiles each contact mode on first use)
        fn()
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        el = time.perf_counter() - t0
        if el >= seconds:
            return n, el


class _Peer:
    """MuJoCo's ``InvertedDoublePendulum-v5`` env (as in :func:`bench_mujoco`),
    stepped in chunks between ours by :func:`_interleaved`."""

    def __init__(self):
        import gymnasium as gym

        self.env = gym.make("InvertedDoublePendulum-v5")
        self.env.reset(seed=0)
        self.a = np.zeros(self.env.action_space.shape)
        self.dt = self.env.unwrapped.dt
        for _ in range(100):
            self.step()

    def step(self):
        _, _, term, trunc, _ = self.env.step(self.a)
        if term or trunc:
            self.env.reset()


def _interleaved(fn, seconds: float, peer: _Peer | None, rounds: int = 10):
    """(calls, elapsed) of ``fn`` over ``seconds`` and the peer's rate
    (sim-s/s), measured in ``rounds`` alternating chunks of ``seconds /
    rounds`` each: load from other processes that changes within a second
    affects both sides alike (None for the peer without one)."""
    if peer is None:
        n, el = _timed(fn, seconds, warmup=0)
        return n, el, None
    n = pn = 0
    el = pel = 0.0
    for _ in range(rounds):
        k, e = _timed(peer.step, seconds / rounds, warmup=0)
        pn, pel = pn + k, pel + e
        k, e = _timed(fn, seconds / rounds, warmup=0)
        n, el = n + k, el + e
    return n, el, pn * peer.dt / pel


def bench_mujoco(seconds: float) -> dict[str, float]:
    try:
        import gymnasium as gym

        env = gym.make("InvertedDoublePendulum-v5")
    except Exception as e:  # noqa: BLE001 - report and go on
        print(f"mujoco: unavailable ({e}); pip install mujoco")
        return {}
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape)
    dt = env.unwrapped.dt

    def step_env():
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()

    raw = env.unwrapped

    def step_raw():
        _, _, term, _, _ = raw.step(a)
        if term:
            raw.reset()

    n, el = _timed(step_env, seconds)
    n2, el2 = _timed(step_raw, seconds)
    env.close()
    return {"env": n * dt / el, "raw": n2 * dt / el2, "dt": dt}


def bench_pymunk(seconds: float) -> float | None:
    try:
        import pymunk
    except ImportError:
        print("pymunk: unavailable; pip install pymunk")
        return None
    alpha = math.radians(20)
    space = pymunk.Space()
    space.gravity = (0.0, -9.81)
    space.iterations = 50
    seg = pymunk.Segment(space.static_body, (-100 * math.cos(alpha), -100 * math.sin(alpha)),
                         (100 * math.cos(alpha), 100 * math.sin(alpha)), 0.0)
    seg.friction = 10.0
    body = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0, 0.25))
    body.position = (6 * math.cos(alpha), 6 * math.sin(alpha) + 0.25)
    c = pymunk.Circle(body, 0.25)
    c.friction = 10.0
    space.add(body, c, seg)
    p0 = body.position
    h = 1e-3

    def step():
        for _ in range(50):  # one 0.05 s control period
            space.step(h)
        if body.position.y < -20:
            body.position, body.velocity, body.angular_velocity = p0, (0, 0), 0.0

    n, el = _timed(step, seconds)
    return n * 0.05 / el


def _batch_runner(s, q0, v0, mode, N: int, per_episode: int):
    """A closure that steps N copies of (q0, v0) with zero input, resetting
    them every ``per_episode`` steps; and its counters."""
    Q0, V0 = np.tile(q0, (N, 1)), np.tile(v0, (N, 1))
    U = np.zeros((N, s.robot.nu))
    m0 = [mode] * N
    bx = {"Q": Q0, "V": V0, "m": m0, "k": 0, "events": 0}

    def batch():
        Q, V, m, info = s.step_batch(bx["Q"], bx["V"], U, bx["m"])
        bx["events"] += sum(len(e) for e in info.events)
        bx["k"] += 1
        if bx["k"] % per_episode == 0:
            Q, V, m = Q0, V0, m0
        bx["Q"], bx["V"], bx["m"] = Q, V, m

    return batch, bx


def bench_robot(name: str, seconds: float, batches=(1, 64, 1024), peer: _Peer | None = None) -> dict:
    r = robots.load(name)
    s = sim.Simulator(r, dt=DT)
    q0, v0 = r.default_state()
    u0 = np.zeros(r.nu)
    st0 = s.initial_state(q0, v0)
    box = {"st": st0, "events": 0, "fail": 0}
    per_episode = round(1.0 / DT)

    def single():
        st, info = s.step(box["st"], u0)
        box["events"] += len(info.events)
        if info.failure or round(st.t / DT) % per_episode == 0:
            box["fail"] += bool(info.failure)
            st = st0
        box["st"] = st

    for _ in range(2 * per_episode):  # warm up (compiles each contact mode on first use)
        single()
    n, el, peer_rate = _interleaved(single, seconds, peer)
    out = {"name": name, "nq": r.nq, "substeps": s.substeps, "backend": s.compiled_backend(),
           "single": n * DT / el, "single_us": el / n * 1e6, "events_single": box["events"],
           "fail_single": box["fail"], "peer_single": peer_rate}
    for N in batches:
        batch, bx = _batch_runner(s, q0, v0, st0.mode, N, per_episode)

        for _ in range(per_episode if N <= 64 else 1):
            batch()
        nb, elb, peer_rate = _interleaved(batch, seconds, peer)
        out[f"peer{N}"] = peer_rate
        tracemalloc.start()  # separately: tracing slows allocations down
        for _ in range(3):
            batch()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out[f"batch{N}"] = nb * N * DT / elb
        out[f"batch{N}_ms"] = elb / nb * 1e3
        out[f"batch{N}_peak_mb"] = peak / 2**20
        out[f"batch{N}_events"] = bx["events"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.0, help="wall time per measurement")
    ap.add_argument("--robots", default=",".join(robots.names()), help="comma-separated catalog names")
    args = ap.parse_args()
    from trackleg_gym.sim import compiled

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"control period {DT} s; batch threads {compiled._default_threads()}, "
          f"lane kernel {compiled._lane_width() or 'off'} lanes (>= {compiled.LANE_MIN_ROWS} rows)")
    mj = bench_mujoco(args.seconds)
    pm = bench_pymunk(args.seconds)
    ref = mj.get("env")
    if mj:
        print(f"mujoco InvertedDoublePendulum-v5: env.step {mj['env']:.0f} sim-s/s "
              f"({mj['dt'] / mj['env'] * 1e6:.1f} us/step); raw unwrapped.step {mj['raw']:.0f} sim-s/s")
    if pm:
        print(f"pymunk wheel on ramp (1 kHz): {pm:.0f} sim-s/s"
              + (f"  ({pm / ref:.2f}x mujoco env)" if ref else ""))
    if ref:
        print("(the peer's env.step is measured again before and after each row; the row's ratios use "
              "their mean, so load from other processes affects both sides alike)")
    peer = _Peer() if ref else None
    hdr = (f"{'robot':24s} {'nq':>3s} {'sub':>3s} {'peer':>6s} {'single':>9s} {'us/step':>8s} {'xMJ':>6s} "
           f"{'N=1':>9s} {'N=64':>9s} {'N=1024':>9s} {'xMJ1024':>8s} {'peakMB':>7s} {'events':>6s} "
           f"{'xMJi':>6s} {'xMJi1024':>8s}")
    print(hdr)
    for name in args.robots.split(","):
        before = bench_mujoco(args.seconds).get("env") if ref else None
        o = bench_robot(name.strip(), args.seconds, peer=peer)
        row_ref = 0.5 * (before + bench_mujoco(args.seconds)["env"]) if ref else None
        x = (lambda v, rr=row_ref: f"{v / rr:6.1f}") if row_ref else (lambda v: "   n/a")
        xi = ((lambda v, p: f"{v / p:6.1f}") if peer else (lambda v, p: "   n/a"))
        print(f"{o['name']:24s} {o['nq']:3d} {o['substeps']:3d} {row_ref or 0:6.0f} {o['single']:9.0f} "
              f"{o['single_us']:8.1f} "
              f"{x(o['single'])} {o['batch1']:9.0f} {o['batch64']:9.0f} {o['batch1024']:9.0f} "
              f"{x(o['batch1024']):>8s} {o['batch1024_peak_mb']:7.1f} "
              f"{o['events_single'] + o['batch1024_events']:6d} "
              f"{xi(o['single'], o['peer_single'])} {xi(o['batch1024'], o['peer1024']):>8s}", flush=True)
    print("units: simulated seconds per wall-clock second; peer = MuJoCo's env.step around the row; "
          "xMJ = ratio to it; events = contact events seen (single + N=1024 runs); xMJi = ratio to "
          "the peer measured interleaved with ours (10 alternating chunks of each measurement: "
          "robust to load that changes within seconds)")


if __name__ == "__main__":
    main()
