"""Elimination of the wheel contact coordinates and axle angles
(``planners.reduction``, issue 5): the reduced models against the full
model's own KKT forward dynamics, the reconstruction of the eliminated
coordinates and multipliers, and plans of the three formulations of the
wheeled bicycle against each other and against the full model's constraints
and equations of motion.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from planners import solve, tasks
from planners.reduction import ContactElimination, RollingElimination, eliminable, rolling_eliminable
from planners.transcription import can_eliminate, resolve_elimination

NODES = 19  # the three phases of the wheeled bicycle at 19 nodes in all


@pytest.fixture(scope="module")
def bicycle():
    return tasks.get("wheeled_bicycle")


def _consistent_state(red, q_guess, rng):
    """A reduced (q, v) on the mode's manifold: Gauss-Newton on phi_r, then
    v projected onto A_r v = 0."""
    qs, vs = red.symbols
    E = red.expr
    f_phi = ca.Function("phi", [qs], [E["phi"], E["phi_q"]])
    f_A = ca.Function("A", [qs], [E["A"]])
    q = q_guess.copy()
    for _ in range(30):
        p, J = (np.asarray(x) for x in f_phi(q))
        q -= np.linalg.lstsq(J, p.ravel(), rcond=None)[0]
    A = np.asarray(f_A(q))
    v = rng.normal(size=q.size)
    v -= np.linalg.lstsq(A, A @ v, rcond=None)[0]
    return q, v


@pytest.mark.parametrize("kind", [ContactElimination, RollingElimination])
def test_reduced_dynamics_equal_the_full_kkt_solution(bicycle, kind):
    """In each of the three modes, at a random state on the reduced manifold
    and random inputs: the embedded coordinates satisfy every closed-form
    constraint of the full model (phi = 0 to 1e-9, incl. the eliminated
    tangent and contact-point rows) and its velocity rows; the reduced KKT
    solution embedded equals the full model's forward dynamics (qdd and the
    multipliers, reconstructed) to 1e-9; the rolling constants are those of
    the embedded state."""
    r = bicycle.robot
    rng = np.random.default_rng(7)
    for ph in bicycle.phases:
        red = kind(r, ph.mode, bicycle.terrain)
        dyn = red.dyn
        q0, _ = r.default_state()
        q0[r.index("x")] += 6.0 if ph.mode.startswith("rear@seg1") else (3.0 if "front@seg1" in ph.mode else 0.0)
        qb, vb = _consistent_state(red, q0[red.body_idx] + 0.05 * rng.normal(size=red.nb), rng)
        u = rng.normal(size=r.nu) * r.effort_limits / 3
        C = rng.normal(size=red.nconst)
        qs, vs = red.symbols
        E = red.expr
        M, h, A, b, B = (np.asarray(x) for x in ca.Function("E", [qs, vs], [E["M"], E["h"], E["A"], E["bias"],
                                                                                E["B"]])(qb, vb))
        n, m = red.nb, red.nc
        K = np.block([[M, -A.T], [A, np.zeros((m, m))]])
        sol = np.linalg.solve(K, np.concatenate([B @ u - h.ravel(), -b.ravel()]))
        ab, lr = sol[:n], sol[n:]
        q, v, a, lam = (np.asarray(x).ravel() for x in red.to_full(qb, vb, ab, u, lr, C, 1))
        assert np.max(np.abs(dyn.phi(q))) < 1e-9
        assert np.max(np.abs(dyn.A(q) @ v)) < 1e-9
        qdd, lam_full = dyn.forward(q, v, u)
        assert np.max(np.abs(qdd - a)) < 1e-9
        assert np.max(np.abs(lam_full - lam)) < 1e-9
        # the guess's map back: body rows, the reduced multipliers, the constants
        qb2, vb2, ab2, lr2, C2 = red.from_full(q[:, None], v[:, None], a[:, None], lam_full[:, None])
        assert np.allclose(qb2.ravel(), qb, atol=1e-12) and np.allclose(lr2.ravel(), lr, atol=1e-9)
        assert np.allclose(C2, C, atol=1e-9)


def test_which_tasks_admit_elimination(bicycle):
    """The bicycle admits both; the wheel ramp (its goal names arc_wheel) and
    the UGV (a wheel in the air, a wheel on the step's edge) admit none, and
    asking for one there names the reason; a bad value is refused."""
    assert can_eliminate(bicycle, "rolling") == (True, "")
    assert resolve_elimination(bicycle, None) == "rolling"
    assert resolve_elimination(bicycle, True) == "rolling"
    assert resolve_elimination(bicycle, False) == "none"
    ramp = tasks.get("wheel_ramp")
    ok, why = can_eliminate(ramp, "contacts")
    assert not ok and "arc_wheel" in why
    assert resolve_elimination(ramp, None) == "none"
    ugv = tasks.get("articulated_ugv")
    assert not eliminable(ugv.robot, ugv.phases[0].mode, ugv.terrain)
    assert not rolling_eliminable(ugv.robot, ugv.phases[1].mode, ugv.terrain)
    with pytest.raises(ValueError, match="articulated_ugv"):
        solve(ugv, nodes=8, eliminate_contacts="rolling")
    with pytest.raises(ValueError, match="eliminate_contacts"):
        solve(bicycle, nodes=8, eliminate_contacts="axles")
    with pytest.raises(ValueError, match="FW1 .in the air"):
        ContactElimination(ugv.robot, ugv.phases[0].mode, ugv.terrain)
    # a start that pins a contact coordinate but leaves a body coordinate free:
    # eliminating would drop that pin, so the default keeps the full model
    initial = {c: v for c, v in bicycle.initial.items() if c != "theta"}
    loose = dataclasses.replace(bicycle, initial=initial)
    ok, why = can_eliminate(loose, "contacts")
    assert not ok and "arc_front" in why and "body coordinate" in why
    assert resolve_elimination(loose, None) == "none"


@pytest.fixture(scope="module")
def plans(bicycle):
    out = {}
    for method in ("trapezoid", "hermite-simpson"):
        for elim in ("none", "contacts", "rolling"):
            out[method, elim] = solve(bicycle, nodes=NODES, transcription=method, eliminate_contacts=elim)
    return out


def _full_model_residuals(task, res):
    r = task.robot
    worst = dict(phi=0.0, Av=0.0, dyn=0.0, arc=0.0)
    for j in range(len(res.t)):
        mode = res.modes[res.phase[j]]
        dyn = r.dynamics(mode, task.terrain)
        q, v, a, u = res.q[j], res.v[j], res.a[j], res.u[j]
        lam = res.lam[j][:dyn.nc]
        M, h, B, A, b = dyn.matrices(q, v)
        worst["phi"] = max(worst["phi"], float(np.max(np.abs(dyn.phi(q)))))
        worst["Av"] = max(worst["Av"], float(np.max(np.abs(A @ v))))
        worst["dyn"] = max(worst["dyn"], float(np.max(np.abs(M @ a + h - B @ u - A.T @ lam))),
                           float(np.max(np.abs(A @ a + b))))
        for w, f in dyn.mode.as_dict().items():
            seg = task.terrain.features[f].segment
            arc = q[r.index(f"arc_{w}")]
            worst["arc"] = max(worst["arc"], -arc, arc - seg.length)
    return worst


def test_eliminated_plans_are_plans_of_the_full_model(bicycle, plans):
    """Both transcriptions, all three formulations: success; the full
    coordinates and multipliers of the result satisfy the full model's
    closed-form constraints, velocity rows and equations of motion at every
    node (1e-8: the eliminated ones are exact functions of the others), and
    every contact point lies on its real segment (the arc bounds the
    elimination leaves to the clearances hold)."""
    for key, res in plans.items():
        assert res.success, (key, res.status, res.violations[:3])
        w = _full_model_residuals(bicycle, res)
        assert w["phi"] < 1e-8 and w["Av"] < 1e-8 and w["dyn"] < 1e-8, (key, w)
        assert w["arc"] <= 1e-8, (key, w)


def test_eliminated_plans_agree_with_the_full_one(bicycle, plans):
    """The three formulations discretize the same problem: per transcription
    the objectives agree to within the discretization error (measured here as
    the trapezoid-vs-Hermite-Simpson gap of the full model) and, with the
    4th-order Hermite-Simpson (the trapezoid's coarse grid has several local
    optima), the switches happen at nearly the same times."""
    gap = abs(plans["trapezoid", "none"].objective - plans["hermite-simpson", "none"].objective)
    for method in ("trapezoid", "hermite-simpson"):
        full = plans[method, "none"]
        for elim in ("contacts", "rolling"):
            res = plans[method, elim]
            assert abs(res.objective - full.objective) < gap, (method, elim)
            if method == "hermite-simpson":
                for (_a0, a1), (b0, b1) in zip(res.phase_times, full.phase_times):
                    assert abs(a1 - b1) < 0.1 * (b1 - b0), elim


def test_rolling_plan_rolls_without_slip_and_warm_starts(bicycle, plans):
    """Per phase, each wheel's r * theta_W + t . c_W (the integrated rolling
    row) is constant along the rolling plan to 1e-9; a full-model plan warm
    starts the eliminated NLP (interpolated) and that plan warm starts itself
    (primal-dual) in at most 3 iterations."""
    res = plans["trapezoid", "rolling"]
    r = bicycle.robot
    for k, mode in enumerate(res.modes):
        sl = res.phase_slice(k)
        for w in r.wheels:
            seg = bicycle.terrain.features[r.mode(mode, bicycle.terrain).as_dict()[w.name]].segment
            vals = []
            for q in res.q[sl]:
                c, th = r.link_poses(q)[w.link]
                vals.append(w.radius * th + float(seg.tangent_vec @ c))
            assert np.ptp(vals) < 1e-9
    warm = solve(bicycle, nodes=NODES, eliminate_contacts="rolling", warm_start=plans["trapezoid", "none"])
    assert warm.success
    again = solve(bicycle, nodes=NODES, eliminate_contacts="rolling", warm_start=res)
    assert again.success and again.iterations <= 3


def test_plan_command_takes_the_elimination(capsys):
    """``trackleg plan --eliminate`` reaches solve (a level the task does not
    admit is refused by name, exit status 2; argparse refuses unknown levels)."""
    from trackleg_cli import main

    assert main(["plan", "wheeled_bicycle", "--nodes", "13", "--eliminate", "contacts"]) == 0
    assert "wheeled_bicycle: solved" in capsys.readouterr().out
    assert main(["plan", "wheel_ramp", "--nodes", "9", "--eliminate", "rolling"]) == 2
    assert "wheel_ramp" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plan", "wheeled_bicycle", "--eliminate", "axles"])
