"""Where an env step's time goes: env layer, simulator, and of the simulator the
compiled C calls (every entry point of every compiled function timed) and the
Python around them, per env step, under random actions.

    .venv/bin/python benchmarks/profile_events.py WheeledBicycle [--steps 3000] [--envs 0|64|1024]

``--envs 0`` (default) is the scalar ``gym.make`` env (with its events per
step), N > 0 the native vector env of N (figures per env step). The same
number of steps is run once as warm-up first. Instrumentation, not a
benchmark against a peer: compare two trees in the same minutes
(``PYTHONPATH=<tree>``), and repeat (docs/simulator-events.md). It wraps the
compiled functions' C entry points, which are private to
:mod:`trackleg_gym.sim.compiled`: a measuring tool, not library code.

Its last line is a bound: the env step with the simulator's Python taken
away (env layer + compiled C, the ctypes calls included), i.e. what the
present compiled functions would allow if the whole event round ran in C.
"""
import argparse
import functools
import time

import gymnasium as gym
import numpy as np

import trackleg_gym  # noqa: F401 (registers the env ids)
from trackleg_gym.sim import compiled as C
from trackleg_gym.sim import simulator as S

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("env", help="env name without TrackLeg/ and -v0, e.g. WheeledBicycle")
ap.add_argument("--steps", type=int, default=3000, help="measured steps (after as many of warm-up)")
ap.add_argument("--envs", type=int, default=0, help="0: the scalar env; N > 0: the vector env of N")
args = ap.parse_args()
name, steps, N = args.env, args.steps, args.envs
T = {"c": 0.0, "ncalls": 0}
pc = time.perf_counter
orig_init = C.CompiledFunction.__init__
def init(self, *a, **k):
    orig_init(self, *a, **k)
    if getattr(self, "_lib", None) is not None:
        ev = self._eval
        def tev(*args, ev=ev):
            t = pc(); r = ev(*args); T["c"] += pc() - t; T["ncalls"] += 1; return r
        self._eval = tev
        if hasattr(self, "fast_eval"):
            self.fast_eval = functools.partial(tev, self._xp, self._yp)
        b = self._batch
        def tb(*args, b=b):
            t = pc(); r = b(*args); T["c"] += pc() - t; T["ncalls"] += 1; return r
        self._batch = tb
        for nm in ("_root", "_root_batch"):
            f = getattr(self, nm, None)
            if f is not None:
                def tr(*args, f=f):
                    t = pc(); r = f(*args); T["c"] += pc() - t; T["ncalls"] += 1; return r
                setattr(self, nm, tr)
        lb = self._lane_builder
        if lb is not None:
            def lb2(lb=lb):
                f = lb()
                if f is None: return None
                def tl(*args):
                    t = pc(); r = f(*args); T["c"] += pc() - t; T["ncalls"] += 1; return r
                return tl
            self._lane_builder = lb2
C.CompiledFunction.__init__ = init
acc = {"sim": 0.0}
meth = "step" if N == 0 else "step_batch"
f0 = getattr(S.Simulator, meth)
def wrapped(*a, **k):
    t = pc()
    try: return f0(*a, **k)
    finally: acc["sim"] += pc() - t
setattr(S.Simulator, meth, wrapped)
nev = [0]
if N == 0:
    env = gym.make(f"TrackLeg/{name}-v0"); env.reset(seed=0); env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(steps)]
    def run():
        for a in acts:
            _, _, te, tr, info = env.step(a); nev[0] += len(info["events"])
            if te or tr: env.reset()
else:
    env = gym.make_vec(f"TrackLeg/{name}-v0", num_envs=N, vectorization_mode="vector_entry_point"); env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, env.action_space.shape).astype(np.float32) for _ in range(steps)]
    def run():
        for a in acts: env.step(a)
run()
for k in T: T[k] = 0 if k == "ncalls" else 0.0
acc["sim"] = 0.0; nev[0] = 0
t0 = pc(); run(); tot = pc() - t0
rows = steps * max(N, 1)
u = lambda x: 1e6 * x / rows
print(f"{name} {'scalar' if N == 0 else f'batched {N}'}: {u(tot):6.1f} us per env step"
      f" | env layer {u(tot - acc['sim']):6.1f} | simulator {u(acc['sim']):6.1f}"
      f" = compiled C {u(T['c']):6.1f} + Python {u(acc['sim'] - T['c']):6.1f}"
      f" | compiled calls/step {T['ncalls']/steps:5.1f}"
      + (f" | events/step {nev[0]/steps:.2f}" if N == 0 else ""))
# the bound a compiled event round could reach: the same env layer and compiled C, no Python in the simulator
bound = tot - acc["sim"] + T["c"]
print(f"  without the simulator's Python (env layer + compiled C): {u(bound):6.1f} us per env step, "
      f"{tot / bound:.2f}x faster than now")
