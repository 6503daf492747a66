"""An upper bound on success under action noise that holds for every controller.

An env's success is the goal reached *at rest* (centre-of-mass speed below
``rest_speed``, every link's angular rate below ``rest_rate``) for
``hold_steps`` consecutive control steps. Under Gaussian action noise of std
``sigma`` (normalized units, added to whatever the controller commands, held
over the control period, fresh every step: the setting of ``trackleg
evaluate --noise``), the state at the end of a step is what the commanded
action makes of the state at its start plus the effect of that step's noise,
which the controller cannot see. Near the rest state at the goal the effect
is, to first order, ``B delta``: zero-mean Gaussian, the same whatever the
controller does. The rest set is convex and symmetric in the velocities, and
a zero-mean Gaussian puts the most mass on a symmetric convex set when it is
centred on it (Anderson's theorem). So no controller ends a noisy step at
rest with a probability above ``p``: what the ideal controller (one that has
cancelled every earlier deviation and commands the holding control) reaches
in one step from the rest state itself. :func:`step_rest_probability`
estimates ``p`` by Monte Carlo over the simulator's true step from the
reference's final state.

The steps' noises are independent, so success within the ``H`` steps an
episode has at the goal needs a run of ``hold_steps`` at-rest steps among
``H`` Bernoulli trials of probability at most ``p``:
:func:`run_probability` (exact, by recursion over the current run length).
``H`` is the evaluation's ``reference_hold`` (1 s: the steps after the
reference's end); a controller that arrived earlier would have more.

The bound is first order in the noise (``sigma`` = 0.02 moves the state far
less than the rest thresholds' scale of the dynamics) and ignores that a
controller may not be able to cancel a deviation at all (then it does worse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["NoiseBound", "noise_bound", "run_probability", "step_rest_probability", "wilson_upper"]


def run_probability(n: int, m: int, p: float) -> float:
    """Probability of at least one run of ``m`` consecutive successes in
    ``n`` independent Bernoulli(``p``) trials (exact: a recursion over the
    length of the current run)."""
    if n < 0 or m < 1:
        raise ValueError(f"run_probability: n={n} must be >= 0 and m={m} >= 1")
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"run_probability: p={p!r} must be in [0, 1]")
    state = np.zeros(m)  # probability of no run yet, by the length of the current run
    state[0] = 1.0
    done = 0.0
    for _ in range(n):
        nxt = np.zeros(m)
        nxt[0] = (1.0 - p) * state.sum()
        nxt[1:] = p * state[:-1]
        done += p * state[-1]
        state = nxt
    return float(done)


def wilson_upper(k: int, n: int, z: float = 1.96) -> float:
    """The Wilson score interval's upper end of a proportion ``k`` of ``n`` (95 % for z = 1.96)."""
    if n <= 0:
        raise ValueError(f"wilson_upper: n={n} must be > 0")
    ph = k / n
    d = 1 + z * z / n
    c = ph + z * z / (2 * n)
    r = z * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n))
    return min(1.0, (c + r) / d)


def step_rest_probability(env, q, v, mode, u_hold, noise: float, draws: int,
                          rng: np.random.Generator) -> tuple[int, int, bool]:
    """One control step of ``env`` (a TrackLeg env, unwrapped) from the rest
    state ``(q, v, mode)`` with the holding control ``u_hold`` (physical
    units) plus N(0, noise^2) in normalized units, ``draws`` times: (steps
    that end at rest, draws, whether the noise-free step ends at rest)."""
    core = env.core
    lim = core.robot.effort_limits
    a0 = np.clip(np.asarray(u_hold, float) / lim, -1.0, 1.0)

    def rest_after(a) -> bool:
        env.reset(options={"state": (q, v, mode), "noise": 0.0})
        env.step(np.asarray(a, dtype=np.float32))
        st = env.state
        return bool(core.at_rest(st["q"], st["v"])[0])

    clean = rest_after(a0)
    k = sum(rest_after(np.clip(a0 + rng.normal(0.0, noise, a0.size), -1.0, 1.0)) for _ in range(int(draws)))
    return k, int(draws), clean


@dataclass
class NoiseBound:
    """The bound of one env (see the module doc).

    Attributes:
        env_id, noise: the env and the action-noise std.
        at_rest, draws: noisy steps from the goal's rest state that ended at rest, of ``draws``.
        p, p_upper: their fraction and its 95 % Wilson upper end.
        hold_steps, window: the success's run length and the steps at the goal.
        bound, bound_upper: the success bound at ``p`` and at ``p_upper``.
        clean: per start, whether the noise-free step stayed at rest (the check that the
            reference's final state is a rest state).
        seeds: the episodes' seeds whose references gave the rest states.
    """

    env_id: str
    noise: float
    at_rest: int
    draws: int
    p: float
    p_upper: float
    hold_steps: int
    window: int
    bound: float
    bound_upper: float
    clean: list = field(default_factory=list)
    seeds: list = field(default_factory=list)

    def line(self) -> str:
        return (f"{self.env_id}: noise {self.noise:g}: at rest after one noisy step {self.at_rest}/{self.draws} "
                f"(p = {self.p:.3f}, 95 % upper {self.p_upper:.3f}); success needs {self.hold_steps} in a row "
                f"within {self.window} steps: any controller <= {100 * self.bound:.1f} % "
                f"(<= {100 * self.bound_upper:.1f} % at the upper p); noise-free step at rest: "
                f"{sum(self.clean)}/{len(self.clean)} starts")


def noise_bound(env_id: str, noise: float = 0.02, seeds=range(100_000, 100_005), draws: int = 200,
                reference_hold: float = 1.0, rng_seed: int = 0, progress=None) -> NoiseBound:
    """The bound of ``env_id`` under action noise ``noise``: per seed, the
    expert's reference plan from that episode's start to its goal (as
    ``trackleg evaluate`` plans it), its final state and holding control,
    ``draws`` noisy steps from there (:func:`step_rest_probability`)."""
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    from .experts import Expert, ExpertSettings, holding_control

    if not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"noise={noise!r} must be finite and > 0 (normalized action units)")
    if int(draws) < 1:
        raise ValueError(f"draws={draws} must be >= 1")
    env = gym.make(env_id).unwrapped
    core = env.core
    robot = core.robot
    ex = Expert(env_id, ExpertSettings(), robot=robot)
    rng = np.random.default_rng(rng_seed)
    k_all = n_all = 0
    clean, used = [], []
    for s in seeds:
        env.reset(seed=int(s))
        st = env.state
        res, _ = ex.plan(st["goal"], st["q"], st["v"], st["mode"])
        if not res.success:
            raise RuntimeError(f"{env_id}: the reference plan of seed {s} failed ({res.status}); pick other seeds")
        qT = np.asarray(res.q[-1], float)
        mode = robot.mode(res.modes[-1])
        vT = np.zeros(robot.nq)
        u = holding_control(robot, mode, qT)
        k, n, ok = step_rest_probability(env, qT, vT, mode, u, noise, draws, rng)
        k_all += k
        n_all += n
        clean.append(ok)
        used.append(int(s))
        if progress is not None:
            progress(s, k, n)
    m = int(core.hold_steps)
    H = int(round(reference_hold / core.dt))
    p = k_all / n_all
    pu = wilson_upper(k_all, n_all)
    return NoiseBound(env_id, float(noise), k_all, n_all, p, pu, m, H, run_probability(H, m, p),
                      run_probability(H, m, pu), clean, used)
