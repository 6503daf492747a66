"""Planner tests (issue 5): convergence, constraint satisfaction, agreement of
the plan with a tight forward integration of the same model, convergence
order, closed-form physics (elliptic integral of the rolling ellipse, work =
potential energy, the friction needed on a slope), infeasibility reporting,
caching and warm starts, bad input.

The forward integration is scipy's DOP853 on the KKT forward dynamics
``dyn.forward`` (the simulator's own equations), with the plan's inputs
interpolated the transcription's way.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import ellipeinc

import planners
from planners import Clearance, Constraint, Phase, PlanningError, Task, solve, tasks
from planners.tasks import Coordinate, LinkPosition

G = 9.81


# ------------------------------------------------------------------ helpers
def _qdd_function(dyn):
    """qdd(q, v, u) of the KKT forward dynamics (eq. 1-3), compiled from the
    model's expressions (what dyn.forward solves numerically)."""
    import casadi as ca

    q, v = dyn.robot.symbols
    u = ca.SX.sym("u", dyn.robot.nu)
    E = dyn.expr
    n, m = dyn.robot.nq, dyn.nc
    K = ca.blockcat([[E["M"], -E["A"].T], [E["A"], ca.SX(m, m)]])
    rhs = ca.vertcat(ca.mtimes(E["B"], u) - E["h"], -E["bias"])
    return ca.Function("qdd", [q, v, u], [ca.solve(K, rhs)[:n]])


def replay(res, rtol=1e-11, atol=1e-11):
    """Integrate the plan's inputs forward (DOP853, tight tolerances) from the
    plan's state at each phase start, interval by interval with the
    transcription's input interpolant; return the largest state error at the
    nodes (coordinates and velocities)."""
    robot = res.robot
    nq = robot.nq
    hs = res.transcription == "hermite-simpson"
    err = 0.0
    for k, mode in enumerate(res.modes):
        dyn = robot.dynamics(mode)
        F = _qdd_function(dyn)
        sl = res.phase_slice(k)
        t, Q, V, U = res.t[sl], res.q[sl], res.v[sl], res.u[sl]
        x = np.concatenate([Q[0], V[0]])
        for j in range(len(t) - 1):
            h = t[j + 1] - t[j]
            u0, u1 = U[j], U[j + 1]
            um = res.mid[k]["u"][j] if hs else 0.5 * (u0 + u1)

            def f(tt, xx, u0=u0, um=um, u1=u1, h=h, F=F):
                tau = tt / h
                u = u0 * (2 * tau - 1) * (tau - 1) + um * 4 * tau * (1 - tau) + u1 * tau * (2 * tau - 1)
                qdd = np.asarray(F(xx[:nq], xx[nq:], u)).ravel()
                return np.concatenate([xx[nq:], qdd])

            sol = solve_ivp(f, (0.0, h), x, method="DOP853", rtol=rtol, atol=atol)
            assert sol.success, sol.message
            x = sol.y[:, -1]
            err = max(err, float(np.max(np.abs(x[:nq] - Q[j + 1]))), float(np.max(np.abs(x[nq:] - V[j + 1]))))
    return err


def work(res):
    """Actuator work, the integral of u . (B^T v) dt (trapezoid on the nodes)."""
    B = res.robot.B
    p = np.einsum("ij,ij->i", res.u, res.v @ B)
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(res.t)))


# --------------------------------------------------------------- wheel ramp
@pytest.fixture(scope="module")
def ramp_trap():
    return solve(tasks.get("wheel_ramp"), nodes=41, transcription="trapezoid")


def test_wheel_ramp_converges_and_meets_every_constraint(ramp_trap):
    r = ramp_trap
    assert r.success, r.summary()
    assert r.status == "Solve_Succeeded"
    assert r.max_violation < 1e-8
    robot = r.robot
    # boundary conditions: 3 m of ramp arc, at rest at both ends
    i_arc = robot.index("arc_wheel")
    assert r.q[-1, i_arc] - r.q[0, i_arc] == pytest.approx(3.0, abs=1e-9)
    assert np.all(np.abs(r.v[[0, -1]]) < 1e-9)
    assert np.all(np.abs(r.u) <= robot.effort_limits + 1e-7)
    # the contact pushes (normal force) and the wheel climbs
    fn = np.array([f["wheel"][1] for f in r.contact_forces()])
    assert np.all(fn > 0)
    # closed-form position constraints hold at every node (stabilized level)
    dyn = robot.dynamics(r.modes[0])
    assert max(np.max(np.abs(dyn.phi(q))) for q in r.q) < 1e-8


def test_wheel_ramp_work_equals_potential_energy_gain(ramp_trap):
    """Constraint forces do no work (A v = 0): rest to rest, the actuator's
    work is m g * 3 m * sin 20 deg (closed form)."""
    r = ramp_trap
    m = r.robot.parameters["wheel_mass"]
    dV = m * G * 3.0 * math.sin(math.radians(20.0))
    assert work(r) == pytest.approx(dV, rel=2e-3)


@pytest.mark.parametrize("method, min_ratio", [("trapezoid", 2.8), ("hermite-simpson", 10.0)])
def test_replay_error_shrinks_at_the_transcription_order(method, min_ratio):
    """The plan of the (nonlinear) tracked ellipse integrated forward on the
    same model deviates by the collocation error, which falls by ~2^p when
    the intervals halve: p = 2 trapezoid (ratio 4), p = 4 Hermite-Simpson (16)."""
    task = tasks.get("tracked_ellipse")
    e1 = replay(solve(task, nodes=21, transcription=method).raise_for_failure())
    e2 = replay(solve(task, nodes=41, transcription=method).raise_for_failure())
    assert e1 / e2 > min_ratio, (e1, e2)


def test_infeasible_torque_limit_is_reported_with_the_violations():
    """Holding a 1 kg, r = 0.25 m wheel on a 20 deg ramp takes m g r sin 20 =
    0.84 N m: a 0.5 N m limit cannot climb, and the result says so."""
    res = solve(tasks.get("wheel_ramp", torque_limit=0.5), nodes=21, max_iter=300)
    assert not res.success
    assert res.status in ("Infeasible_Problem_Detected", "Restoration_Failed", "Maximum_Iterations_Exceeded",
                          "Local_Infeasibility")
    assert res.violations and res.max_violation > 1e-4
    v = res.violations[0]
    assert v.phase == 0 and v.magnitude == res.max_violation
    assert ", phase 0, node " in str(v)
    with pytest.raises(PlanningError, match="no solution"):
        res.raise_for_failure()


def test_friction_cone_needs_tan_slope():
    """Holding still on the 20 deg ramp with the friction cone is feasible iff
    mu >= tan 20 deg = 0.364 (closed form), and then takes the torque
    m g r sin 20 deg at every instant (effort = its square times 1 s)."""
    hold = dict(distance=0.0, horizon=1.0)
    ok = solve(tasks.get("wheel_ramp", mu=0.37, **hold), nodes=11)
    assert ok.success, ok.summary()
    lam_t = np.array([f["wheel"][0] for f in ok.contact_forces()])
    lam_n = np.array([f["wheel"][1] for f in ok.contact_forces()])
    assert np.all(np.abs(lam_t) <= 0.37 * lam_n + 1e-6)
    tau = 1.0 * G * 0.25 * math.sin(math.radians(20.0))
    assert ok.objective == pytest.approx(tau**2, rel=1e-6)
    bad = solve(tasks.get("wheel_ramp", mu=0.36, **hold), nodes=11, max_iter=300)
    assert not bad.success and bad.status == "Infeasible_Problem_Detected"
    assert bad.violations and bad.max_violation > 1e-3


# ---------------------------------------------------------- tracked ellipse
@pytest.fixture(scope="module")
def ellipse():
    return solve(tasks.get("tracked_ellipse"), nodes=101)


def test_tracked_ellipse_reaches_goal_and_rolls_without_slip(ellipse):
    """x = beta - s reaches 7 m at rest; the rolling part obeys the exact
    no-slip relation beta + integral sigma d theta = const, the incomplete
    elliptic integral of the second kind (eq. 9; only eq. 10 is imposed)."""
    r = ellipse
    assert r.success, r.summary()
    rob = r.robot
    a = rob.parameters["semi_major"]
    b = a * math.sqrt(1 - rob.parameters["eccentricity"] ** 2)
    beta, theta, s = r.q[:, 0], r.q[:, 2], r.q[:, 3]
    assert beta[-1] - s[-1] == pytest.approx(7.0, abs=1e-9)
    E = b * ellipeinc(theta, -(a * a - b * b) / (b * b))
    assert np.max(np.abs((beta - beta[0]) + (E - E[0]))) < 1e-3
    assert np.max(np.abs(r.q[:, 1] - np.sqrt(a**2 * np.sin(theta) ** 2 + b**2 * np.cos(theta) ** 2))) < 1e-9


def test_tracked_ellipse_body_counter_rotates(ellipse):
    """Fig. 7 / eq. 18: the drive pushes s one way and the body the other, so
    at the start theta_ddot and s_ddot have opposite signs."""
    r = ellipse
    assert r.a[0, 2] * r.a[0, 3] < 0
    assert np.sign(r.a[0, 3]) == np.sign(r.u[0, 0])


def test_tracked_ellipse_objective_converges_with_nodes(ellipse):
    """Effort at 51 and 101 nodes agrees within 1 %."""
    coarse = solve(tasks.get("tracked_ellipse"), nodes=51)
    assert coarse.success
    assert abs(coarse.objective - ellipse.objective) < 1e-2 * ellipse.objective


def test_tracked_ellipse_replay_within_collocation_error(ellipse):
    """At 101 nodes the trapezoid plan replays within 5 cm over the 7 m drive,
    the Hermite-Simpson plan within 0.1 mm."""
    assert replay(ellipse) < 5e-2
    hs = solve(tasks.get("tracked_ellipse"), nodes=101, transcription="hermite-simpson")
    assert hs.success
    assert replay(hs) < 1e-4


def test_cached_nlp_reused_for_a_new_goal_and_warm_start(ellipse):
    t5 = tasks.get("tracked_ellipse", distance=5.0)
    r5 = solve(t5, nodes=101)
    assert r5.success and r5.cache_hit and r5.setup_time == 0.0
    assert r5.q[-1, 0] - r5.q[-1, 3] == pytest.approx(5.0, abs=1e-9)
    warm = solve(t5, nodes=101, warm_start=r5)
    assert warm.success and warm.iterations <= 3
    assert warm.objective == pytest.approx(r5.objective, rel=1e-7)
    # a result of another node count still seeds the guess (interpolated)
    seeded = solve(t5, nodes=61, warm_start=r5)
    assert seeded.success


def test_interpolate_reproduces_nodes_and_checks_range(ellipse):
    r = ellipse
    s = r.interpolate(r.t[:-1])
    assert np.allclose(s.q, r.q[:-1]) and np.allclose(s.u, r.u[:-1])
    mid = r.interpolate(0.5 * (r.t[3] + r.t[4]))
    assert mid.q.shape == (r.robot.nq,)
    with pytest.raises(ValueError, match="outside the horizon"):
        r.interpolate(r.t[-1] + 1.0)


def test_interpolate_vectorized_equals_pointwise_and_integrates_its_rates(ellipse):
    """A time array gives, row by row, what each time gives alone; the
    trapezoid's q between nodes is the integral of its linear v (central
    differences of q match v linearly interpolated), and a 2-D time array is
    refused with the shape named."""
    r = ellipse
    ts = np.linspace(r.t[0], r.t[-1], 157)
    s = r.interpolate(ts)
    for i in (0, 1, 77, 155, 156):
        one = r.interpolate(float(ts[i]))
        for a, b in zip(s, one):
            assert np.array_equal(a[i], b)
    j = 5
    tm = 0.5 * (r.t[j] + r.t[j + 1])
    d = 1e-6
    qd = (r.interpolate(tm + d).q - r.interpolate(tm - d).q) / (2 * d)
    v_lin = 0.5 * (r.v[j] + r.v[j + 1])
    assert np.allclose(qd, v_lin, atol=1e-6)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        r.interpolate(np.zeros((2, 3)))


def test_task_ipopt_options_reach_ipopt_under_the_callers():
    """A task's own IPOPT options solve it as if passed to solve; the caller's win;
    solve's own arguments and non-scalar values are refused, naming the option."""
    base = tasks.get("tracked_ellipse")
    mono = dataclasses.replace(base, ipopt_options={"mu_strategy": "monotone"})
    r_explicit = solve(base, ipopt_options={"mu_strategy": "monotone"})
    r_adaptive = solve(base, ipopt_options={"mu_strategy": "adaptive"})
    assert r_explicit.iterations != r_adaptive.iterations  # else this test could not tell them apart
    r_task = solve(mono)
    assert r_task.success and r_task.iterations == r_explicit.iterations
    assert r_task.objective == r_explicit.objective
    r_over = solve(mono, ipopt_options={"mu_strategy": "adaptive"})
    assert r_over.iterations == r_adaptive.iterations
    with pytest.raises(ValueError, match="'max_iter' is set by planners.solve"):
        dataclasses.replace(base, ipopt_options={"max_iter": 3})
    with pytest.raises(TypeError, match=r"ipopt_options\['mu_init'\] = \[1\]"):
        dataclasses.replace(base, ipopt_options={"mu_init": [1]})
    with pytest.raises(TypeError, match="mapping"):
        dataclasses.replace(base, ipopt_options=[("mu_init", 1e-3)])
    assert tasks.get("tracked_bicycle").ipopt_options == {"mu_strategy": "monotone"}


# ----------------------------------------------------------- user tasks, API
def test_user_task_with_callable_objective_and_path_constraint():
    """A Task built from the classes: roll the rolling ellipse 1 m with a
    custom objective (effort plus angular speed) and a path bound on y."""
    robot = planners.tasks._robots.load("rolling_ellipse")
    q0, _ = robot.default_state()
    init = dict(zip(robot.coordinates, q0))

    def objective(node):
        return node.u[0] ** 2 + 0.1 * node.v[2] ** 2

    task = Task(
        name="roll_1m", robot=robot, phases=(Phase(None, 31),), horizon=2.0, initial=init,
        constraints=(Constraint("final x", Coordinate("x"), 1.0, 1.0, "end"),
                     Constraint("height", LinkPosition("ellipse", 1), 0.0, 0.6, "all")),
        objective=objective,
    )
    r = solve(task)
    assert r.success, r.summary()
    assert r.q[-1, 0] == pytest.approx(1.0, abs=1e-9)
    assert "roll_1m" in repr(task) or "roll_1m" == task.name


def test_names_and_bad_input():
    names = tasks.names()
    for n in ("tracked_ellipse", "tracked_double_pendulum", "tracked_bicycle", "wheeled_bicycle",
              "articulated_ugv", "wheel_ramp"):
        assert n in names
    with pytest.raises(ValueError, match="unknown task"):
        tasks.get("no_such_task")
    with pytest.raises(ValueError, match="unknown parameter"):
        tasks.get("tracked_ellipse", warp_speed=9)
    task = tasks.get("wheel_ramp")
    with pytest.raises(ValueError, match="transcription"):
        solve(task, transcription="euler")
    with pytest.raises(ValueError, match="constraint_level"):
        solve(task, constraint_level="sometimes")
    with pytest.raises(ValueError, match="nodes"):
        solve(tasks.get("wheeled_bicycle"), nodes=4)
    with pytest.raises(TypeError):
        solve("wheel_ramp")
    with pytest.raises(ValueError, match="nodes"):
        dataclasses.replace(task, phases=(Phase(None, 1),))
    with pytest.raises(ValueError, match="objective"):
        dataclasses.replace(task, objective="fastest")
    with pytest.raises(ValueError, match="feature"):
        dataclasses.replace(task, clearances=(Clearance("wheel", ("seg7",)),))


def test_proximal_term_picks_the_feasible_point_nearest_the_guess():
    """A feasibility task (objective "zero"): with the default proximal term
    the plan is feasible, its task objective is 0, and it is no farther from
    the initial guess (NLP scaling) than the plan without the term; a
    negative weight is refused."""
    from planners import nlp as _nlp

    task = dataclasses.replace(tasks.get("wheel_ramp", nodes=21), objective="zero")
    r_prox = solve(task)
    r_flat = solve(task, proximal=0.0)
    assert r_prox.success and r_flat.success, (r_prox.summary(), r_flat.summary())
    assert r_prox.objective == 0.0
    e, _ = _nlp._entry(task, "trapezoid", "all")
    lbx, ubx, _, _ = e.tr.bounds(task)
    x0 = np.clip(_nlp.initial_guess(task, e.tr), lbx, ubx) / e.tr.S
    d_prox = np.linalg.norm(r_prox._raw["x"] / e.tr.S - x0)
    d_flat = np.linalg.norm(r_flat._raw["x"] / e.tr.S - x0)
    assert d_prox <= d_flat * (1 + 1e-9)
    with pytest.raises(ValueError, match="proximal"):
        solve(task, proximal=-1.0)
