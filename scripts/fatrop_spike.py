"""Spike: does fatrop (CasADi's structure-exploiting interior-point solver)
pay against IPOPT + MUMPS on optimal-control problems of this project's size,
and what does lifting an implicit (collocation-style) transcription cost it?

Not the project's NLP: a generic fully actuated chain of ``--nq`` coupled
pendulums (``nx = 2 nq`` states, ``nq`` inputs), ``--N`` intervals of RK4,
minimum effort from rest to rest. Two stage-wise forms of the same problem:

* ``explicit``: the gap rows ``x[k+1] = F(x[k], u[k])`` (multiple shooting,
  the form fatrop wants);
* ``lifted``: the next state copied into the stage's controls
  (``u[k] = (w[k], z[k])``, gaps ``x[k+1] = z[k]``, path rows
  ``z[k] - F(x[k], w[k]) = 0``): how an implicit rule such as the
  stabilized trapezoid of ``planners.transcription`` (whose rows couple
  both ends of an interval nonlinearly) would have to be laid out for
  fatrop; ``nu`` grows by ``nx``.

Prints, per form and solver, iterations, objective and the median wall time
of the solver call over ``--repeats`` solves, split into function
evaluations and the rest (the solver's own work: factorizations, linear
algebra). Run::

    .venv/bin/python scripts/fatrop_spike.py [--nq 6] [--N 30] [--repeats 7]
"""
from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np


def problem(nq: int, N: int, T: float):
    nx, nu = 2 * nq, nq
    q, v, u = ca.SX.sym("q", nq), ca.SX.sym("v", nq), ca.SX.sym("u", nu)
    acc = u - ca.vertcat(*[4.9 * ca.sin(q[i]) + 0.1 * v[i] ** 2 * ca.sin(q[i] - q[(i + 1) % nq]) for i in range(nq)])
    acc += 0.3 * ca.vertcat(*[ca.cos(q[i] - q[(i + 1) % nq]) * v[(i + 1) % nq] for i in range(nq)])
    f = ca.Function("f", [ca.vertcat(q, v), u], [ca.vertcat(v, acc)])
    x, h = ca.SX.sym("x", nx), T / N
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    F = ca.Function("F", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    x0 = np.zeros(nx)
    x0[:nq] = 0.1
    xf = np.zeros(nx)
    xf[0] = 0.2
    return nx, nu, F, x0, xf


def build(form: str, solver: str, nq: int, N: int, T: float):
    nx, nu, F, x0, xf = problem(nq, N, T)
    opti = ca.Opti()  # (used to lay the NLP out stage by stage; solved through nlpsol, timed directly)
    X, W, Z = [], [], []
    for k in range(N + 1):  # stage order: x0, u0, x1, u1, ... (what fatrop's detection reads)
        X.append(opti.variable(nx))
        if k < N:
            W.append(opti.variable(nu))
            if form == "lifted":
                Z.append(opti.variable(nx))
    J = 0
    for k in range(N):
        if form == "explicit":
            opti.subject_to(X[k + 1] == F(X[k], W[k]))
        else:
            opti.subject_to(X[k + 1] == Z[k])
        if k == 0:
            opti.subject_to(X[0] == x0)
        if form == "lifted":
            opti.subject_to(Z[k] - F(X[k], W[k]) == 0)
        opti.subject_to(opti.bounded(-50, W[k], 50))
        J += ca.sumsqr(W[k])
    opti.subject_to(X[N] == xf)
    opti.minimize(J)
    nlp = {"x": opti.x, "f": opti.f, "g": opti.g}
    lbg, ubg = np.array(ca.evalf(opti.lbg)).ravel(), np.array(ca.evalf(opti.ubg)).ravel()
    common = {"expand": True, "print_time": False}
    if solver == "ipopt":
        s = ca.nlpsol("s", "ipopt", nlp, {**common, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-8,
                                            "ipopt.linear_solver": "mumps"})
    else:
        s = ca.nlpsol("s", "fatrop", nlp, {**common, "structure_detection": "auto",
                                             "equality": [bool(e) for e in lbg == ubg],
                                             "fatrop.print_level": 0, "fatrop.tol": 1e-8})
    return s, lbg, ubg, int(opti.nx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--nq", type=int, default=6)
    ap.add_argument("--N", type=int, default=30)
    ap.add_argument("--T", type=float, default=1.5)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    print(f"chain of {a.nq} pendulums, nx {2 * a.nq}, nu {a.nq}, N {a.N}, T {a.T} s; median of {a.repeats} solves")
    res = {}
    for form in ("explicit", "lifted"):
        for solver in ("ipopt", "fatrop"):
            solver_fn, lbg, ubg, nx = build(form, solver, a.nq, a.N, a.T)
            tot, fun = [], []
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                sol = solver_fn(x0=np.zeros(nx), lbg=lbg, ubg=ubg)
                tot.append(time.perf_counter() - t0)
                st = solver_fn.stats()
                if not st["success"]:
                    raise SystemExit(f"{form} {solver}: the solve failed ({st['return_status']})")
                fun.append(sum(v for k, v in st.items() if k.startswith("t_wall_nlp_")))
            t, fe = float(np.median(tot)), float(np.median(fun))
            res[(form, solver)] = t - fe
            print(f"{form:8s} {solver:6s} iterations {st['iter_count']:3d}  objective {float(sol['f']):.9f}  "
                  f"solver call {1e3 * t:6.1f} ms = functions {1e3 * fe:5.1f} + solver's own {1e3 * (t - fe):5.1f} ms",
                  flush=True)
    for form in ("explicit", "lifted"):
        print(f"{form}: IPOPT / fatrop, the solver's own work: {res[(form, 'ipopt')] / res[(form, 'fatrop')]:.2f}x")
    print(f"fatrop lifted / fatrop explicit: {res[('lifted', 'fatrop')] / res[('explicit', 'fatrop')]:.2f}x")


if __name__ == "__main__":
    main()
