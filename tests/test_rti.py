"""Tests of wmr_symbolic.engines.rti (real-time iteration NMPC) and rhc.benchmark_modes."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.codegen import CompileError
from wmr_symbolic.engines.lqr import check_dynamics, dynamics_function, lqr
from wmr_symbolic.engines.discretisation import Discretisation
from wmr_symbolic.engines.gauss_newton import gauss_newton_stage
from wmr_symbolic.engines.interval import interval_function
from wmr_symbolic.engines.lq_example import example_lq_system
from wmr_symbolic.engines.nmpc import NMPCSettings, solve_open_loop
from wmr_symbolic.engines.rhc import RecedingHorizonNMPC, benchmark_modes
from wmr_symbolic.engines.rti import RTI_QP_SOLVERS, RealTimeNMPC, RTISettings

Q4, R2 = np.eye(4), np.eye(2)
X0_LQ = np.array([2.0, -1.0, 1.0, 0.4])
NO_W = np.zeros(0)


def vamvoudakis_lewis():
    """dx1 = -x1 + x2, dx2 = -x1/2 - x2/2 (1 - c^2) + c u, c = cos(2 x1) + 2.

    With Q = I, R = 1 its infinite-horizon value is V(x) = x1^2 / 2 + x2^2 (Vamvoudakis and
    Lewis 2010), so P = diag(1/2, 1) is the exact tail cost.
    """
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    c = ca.cos(2 * x[0]) + 2
    xdot = ca.vertcat(-x[0] + x[1], -x[0] / 2 - x[1] / 2 * (1 - c ** 2) + c * u)
    return dynamics_function(x=x, u=u, xdot=xdot, name="vamvoudakis_lewis")


VL_P = np.diag([0.5, 1.0])
VL_X0 = np.array([1.0, -1.0])


def closed_loop(ctrl, interval, x0, steps, P, w=None):
    """Apply ``ctrl`` for ``steps`` samples on the prediction model; (cost incl. x'Px, us, xs)."""
    x, J, us, xs = np.array(x0, float), 0.0, [], [np.array(x0, float)]
    for k in range(steps):
        wk = None if w is None else w(k)
        u = ctrl.step(x=x, w=wk)
        xf, q = interval(x, u, NO_W if wk is None else np.atleast_2d(wk)[0])
        x, J = np.array(xf).reshape(-1), J + float(q)
        us.append(u)
        xs.append(x)
    return J + float(x @ P @ x), np.array(us), np.array(xs)


@pytest.fixture(scope="module")
def lq():
    F, A, B = example_lq_system()
    return F, lqr(A, B, Q4, R2).P


@pytest.fixture(scope="module")
def lq_pair(lq):
    """IPOPT receding horizon and compiled RTI on the LQ system with active control bounds."""
    F, P = lq
    s = NMPCSettings(horizon=3.0, intervals=15, substeps=2, u_lb=(-1.0, -1.0), u_ub=(1.0, 1.0))
    return (RecedingHorizonNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s),
            RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s), s)


@pytest.fixture(scope="module")
def vl():
    F = vamvoudakis_lewis()
    s = NMPCSettings(horizon=2.0, intervals=20, substeps=2)
    return F, s, RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P, settings=s)


# ------------------------------------------------------------------ Gauss-Newton structure


def test_gauss_newton_residual_is_the_rk4_quadrature():
    F = vamvoudakis_lewis()
    dyn = check_dynamics(F)
    Q, R = np.array([[2.0, 0.3], [0.3, 1.0]]), np.array([[0.5]])
    stage = gauss_newton_stage(dyn, Q, R, dt=0.1, substeps=3)
    interval = interval_function(dyn, Q, R, 0.1, 3)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 1)
        xf, A, B, H, g, q = stage(x, u, NO_W)
        xf_ref, q_ref = interval(x, u, NO_W)
        # same arithmetic reordered: rounding only
        assert float(q) == pytest.approx(float(q_ref), rel=1e-12)
        np.testing.assert_allclose(np.array(xf), np.array(xf_ref), rtol=1e-12, atol=1e-14)
        # A, B: exact Jacobians of Phi; g: exact gradient of q (first derivatives are exact)
        xs, us = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        xf_s, q_s = interval(xs, us, NO_W)
        jac = ca.Function("j", [xs, us], [ca.jacobian(xf_s, ca.vertcat(xs, us)),
                                          ca.gradient(q_s, ca.vertcat(xs, us))])
        J_ref, g_ref = jac(x, u)
        np.testing.assert_allclose(np.hstack([np.array(A), np.array(B)]), np.array(J_ref),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.array(g).ravel(), np.array(g_ref).ravel(), rtol=1e-10,
                                   atol=1e-12)
        # the Gauss-Newton Hessian is symmetric positive semidefinite, R block positive
        Hn = np.array(H)
        assert np.abs(Hn - Hn.T).max() < 1e-12 * np.abs(Hn).max()
        assert np.linalg.eigvalsh(Hn).min() > -1e-12 * np.abs(Hn).max()


def test_gauss_newton_hessian_is_exact_for_linear_dynamics(lq):
    F, _ = lq
    dyn = check_dynamics(F)
    stage = gauss_newton_stage(dyn, Q4, R2, dt=0.2, substeps=2)
    interval = interval_function(dyn, Q4, R2, 0.2, 2)
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    H_ref = ca.Function("h", [xs, us], [ca.hessian(interval(xs, us, NO_W)[1],
                                                   ca.vertcat(xs, us))[0]])
    x, u = np.array([0.3, -1.0, 2.0, 0.5]), np.array([1.0, -0.2])
    H = np.array(stage(x, u, NO_W)[3])
    # q is quadratic in (x, u): the Gauss-Newton and the exact Hessian agree to rounding
    np.testing.assert_allclose(H, np.array(H_ref(x, u)), rtol=1e-12, atol=1e-12)


def test_gauss_newton_of_a_nonlinear_system_differs_from_the_exact_hessian():
    # the other direction of the test above: GN drops the second derivatives of the dynamics
    F = vamvoudakis_lewis()
    dyn = check_dynamics(F)
    stage = gauss_newton_stage(dyn, np.eye(2), np.eye(1), dt=0.2, substeps=2)
    interval = interval_function(dyn, np.eye(2), np.eye(1), 0.2, 2)
    xs, us = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    H_ref = ca.Function("h", [xs, us], [ca.hessian(interval(xs, us, NO_W)[1],
                                                   ca.vertcat(xs, us))[0]])
    x, u = np.array([1.0, -1.0]), np.array([2.0])
    assert np.abs(np.array(stage(x, u, NO_W)[3]) - np.array(H_ref(x, u))).max() > 1e-3


# ------------------------------------------------------------------- linear: exact in one QP


def test_lq_rti_reproduces_the_ipopt_receding_horizon(lq_pair, lq):
    ipopt, rti, s = lq_pair
    _, P = lq
    ipopt.reset()
    rti.reset()
    J_i, u_i, _ = closed_loop(ipopt, ipopt.ocp.interval, X0_LQ, 15, P)
    J_r, u_r, x_r = closed_loop(rti, rti.interval, X0_LQ, 15, P)
    # Linear dynamics + quadratic cost: the QP *is* the OCP, so one QP per sample is exact.
    # Left: IPOPT's tol (1e-9) and the QP's (1e-8) on controls of size ~1 -> 1e-6.
    np.testing.assert_allclose(u_r, u_i, atol=1e-6, rtol=0)
    assert J_r == pytest.approx(J_i, rel=1e-8)
    # the control bound is active at the start (so the bounds are part of what is compared)
    assert np.abs(u_r).max() == pytest.approx(1.0, abs=1e-7)
    assert np.all(np.abs(u_r) <= 1.0 + 1e-8)
    hist = rti.history
    assert len(hist) == 15 and all(h.success and h.status == "qp_solved" for h in hist)
    # exact in one QP: the cold first sample stops after a second QP that confirms a zero step
    assert hist[0].iterations == 2 and all(h.iterations == 1 for h in hist[1:])
    assert not hist[0].warm_started and all(h.warm_started for h in hist[1:])
    assert all(h.solve_time == pytest.approx(h.prepare_time + h.feedback_time) for h in hist)
    # the predicted (Gauss-Newton model) cost is the OCP optimum from the current state
    np.testing.assert_allclose([h.cost for h in hist], [h.cost for h in ipopt.history], rtol=1e-7)


def test_compiled_and_uncompiled_linearisation_agree(lq_pair, lq):
    F, P = lq
    _, rti, s = lq_pair
    vm = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P,
                      settings=RTISettings.from_nmpc(s, compile=False))
    assert rti.stage_function.is_a("External") and not vm.stage_function.is_a("External")
    z = np.random.default_rng(0).standard_normal(rti.nz)
    for a, b in zip(rti.linearization(z, NO_W), vm.linearization(z, NO_W)):
        # -O1 C against the virtual machine: the same operations, contraction aside
        np.testing.assert_allclose(np.array(ca.densify(a)), np.array(ca.densify(b)),
                                   rtol=1e-12, atol=1e-12)


def test_one_compiled_stage_serves_every_horizon_and_sample_time(vl, tmp_path):
    """The compiled stage has the interval length as an input: RTIs of two sample times and
    horizons load one library from the cache, and each linearisation equals the virtual
    machine's at its own h (a stage compiled for one h and reused at another would not)."""
    from wmr_symbolic.core.cache import ResultCache
    F, _, _ = vl
    store = ResultCache(tmp_path / "cache")
    for horizon, intervals in ((2.0, 20), (1.2, 4)):
        s = NMPCSettings(horizon=horizon, intervals=intervals, substeps=2)
        rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P, settings=s,
                           build_cache=store)
        vm = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P,
                          settings=RTISettings.from_nmpc(s, compile=False))
        assert rti.stage_function.is_a("External")
        z = 0.3 * np.random.default_rng(1).standard_normal(rti.nz)
        for a, b in zip(rti.linearization(z, NO_W), vm.linearization(z, NO_W)):
            np.testing.assert_allclose(np.array(ca.densify(a)), np.array(ca.densify(b)),
                                       rtol=1e-12, atol=1e-12)
    assert len(list((tmp_path / "cache" / "lib").glob("wmr_rti_stage_*.so"))) == 1


def test_state_bound_is_respected_and_reached(lq):
    F, P = lq
    # x3 <= 0.5 is active: without it the closed loop from X0_LQ peaks at 0.71 after one sample
    s = NMPCSettings(horizon=3.0, intervals=15, substeps=2, x_ub=(np.inf, np.inf, 0.5, np.inf))
    rti = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P,
                       settings=RTISettings.from_nmpc(s, compile=False))
    ipopt = RecedingHorizonNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s)
    J_r, u_r, x_r = closed_loop(rti, rti.interval, X0_LQ, 15, P)
    J_i, u_i, _ = closed_loop(ipopt, ipopt.ocp.interval, X0_LQ, 15, P)
    # linear model: the plan's node bound is the simulated node bound; QP tolerance 1e-8
    assert x_r[1:, 2].max() <= 0.5 + 1e-7
    assert x_r[1:, 2].max() >= 0.5 - 1e-6  # ... and the bound is active
    # an active state bound conditions IPOPT's barrier less well than a free problem: 1e-5
    np.testing.assert_allclose(u_r, u_i, atol=1e-5)
    free = RecedingHorizonNMPC(F=F, Q=Q4, R=R2, P_terminal=P,
                               settings=dataclasses.replace(s, x_ub=None))
    J_free, _, _ = closed_loop(free, free.ocp.interval, X0_LQ, 15, P)
    assert J_free < J_r - 1e-3 and J_r == pytest.approx(J_i, rel=1e-7)  # the bound costs


# --------------------------------------------------------------------------- nonlinear system


def test_nonlinear_rti_matches_the_converged_receding_horizon(vl):
    F, s, rti = vl
    ipopt = RecedingHorizonNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P, settings=s)
    J_i, u_i, _ = closed_loop(ipopt, ipopt.ocp.interval, VL_X0, 40, VL_P)
    rti.reset()
    J_r, u_r, _ = closed_loop(rti, rti.interval, VL_X0, 40, VL_P)
    # the cold first sample converges (cold_start_iterations), then one QP per sample keeps
    # up: relative gap 1e-6 either way (measured ~1e-14; IPOPT and QP tolerances ~1e-8)
    assert abs(J_r - J_i) <= 1e-6 * J_i
    assert 1 < rti.history[0].iterations <= rti.settings.cold_start_iterations
    assert all(h.iterations == 1 for h in rti.history[1:])
    # the tail cost is the exact value x1^2/2 + x2^2: the loop is near the continuous optimum
    assert J_i == pytest.approx(float(VL_X0 @ VL_P @ VL_X0), rel=5e-3)


def test_one_cold_iteration_is_not_enough_on_the_nonlinear_system(vl):
    # the other direction: without converging the first plan the RTI is far off (it is a
    # real-time *iteration*, not a solver), so the test above does test something
    F, s, _ = vl
    rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P,
                       settings=RTISettings.from_nmpc(s, cold_start_iterations=1, compile=False))
    J_1, _, _ = closed_loop(rti, rti.interval, VL_X0, 40, VL_P)
    ipopt = RecedingHorizonNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P, settings=s)
    J_i, _, _ = closed_loop(ipopt, ipopt.ocp.interval, VL_X0, 40, VL_P)
    assert J_1 > 1.05 * J_i


def test_long_horizon_rti_reproduces_the_open_loop_optimum():
    F = vamvoudakis_lewis()
    N = 60
    s = NMPCSettings(horizon=6.0, intervals=N, substeps=2)
    opt = solve_open_loop(F=F, x0=VL_X0, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P, settings=s)
    rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=VL_P,
                       settings=RTISettings.from_nmpc(s, compile=False))
    rti.initialize(x=opt.x, u=opt.u)
    J, _, _ = closed_loop(rti, rti.interval, VL_X0, N, VL_P)
    # the closed loop over the horizon is feasible for the open-loop problem: J >= J* up to
    # the solver tolerance; and it is optimal to 1e-8 (measured 2e-13)
    assert J >= opt.cost * (1 - 1e-9)
    assert J <= opt.cost * (1 + 1e-8)
    assert rti.history[0].warm_started and rti.history[0].iterations == 1


def test_prepare_feedback_split_equals_step(vl):
    F, s, rti = vl
    rti.reset()
    u_step = [rti.step(x=x) for x in (VL_X0, 0.9 * VL_X0, 0.8 * VL_X0)]
    rti.reset()
    u_split = []
    for x in (VL_X0, 0.9 * VL_X0, 0.8 * VL_X0):
        rti.prepare()
        u_split.append(rti.feedback(x=x))
    np.testing.assert_array_equal(np.array(u_split), np.array(u_step))  # same operations
    with pytest.raises(ParameterError, match="feedback: expected a QP prepared"):
        rti.feedback(x=VL_X0)
    x_plan, u_plan = rti.plan()
    assert x_plan.shape == (21, 2) and u_plan.shape == (20, 1)
    np.testing.assert_array_equal(x_plan[0], 0.8 * VL_X0)


def test_exogenous_input_per_interval():
    # unicycle tracking error with a time-varying reference speed w = (v_ref, omega_ref)
    x, u, w = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("w", 2)
    om = w[1] + u[1]
    F = dynamics_function(x=x, u=u, w=w, xdot=ca.vertcat(om * x[1] - u[0],
                                                         -om * x[0] + w[0] * ca.sin(x[2]), -u[1]))
    N = 20
    s = NMPCSettings(horizon=4.0, intervals=N, substeps=2, u_lb=(-2.0, -2.0), u_ub=(2.0, 2.0))
    Q, R = np.eye(3), 0.1 * np.eye(2)

    def wk(k):
        t = k * s.dt + s.dt * np.arange(N)
        return np.column_stack([1.0 + 0.3 * np.sin(t), 0.2 * np.ones(N)])

    ipopt = RecedingHorizonNMPC(F=F, Q=Q, R=R, settings=s)
    rti = RealTimeNMPC(F=F, Q=Q, R=R, settings=RTISettings.from_nmpc(s, compile=False))
    J_i, u_i, _ = closed_loop(ipopt, ipopt.ocp.interval, [0.5, -0.8, 1.0], 15, np.zeros((3, 3)), wk)
    J_r, u_r, _ = closed_loop(rti, rti.interval, [0.5, -0.8, 1.0], 15, np.zeros((3, 3)), wk)
    # a moving reference changes the problem each sample: the RTI lags by one Newton step,
    # measured 3e-4 relative; 1e-2 either way is still far below the 30 % of a wrong w
    assert abs(J_r - J_i) <= 1e-2 * J_i
    assert np.all(np.abs(u_r) <= 2.0 + 1e-8)
    with pytest.raises(ShapeError, match=r"w: expected shape \(2,\) or \(20, 2\)"):
        rti.step(x=[0.0, 0.0, 0.0], w=np.zeros((3, 2)))
    with pytest.raises(ShapeError, match="w: F has a 'w' input of size 2"):  # no w = 0 default
        rti.step(x=[0.0, 0.0, 0.0])


def test_mx_only_dynamics():
    # a linear solve by LAPACK cannot be evaluated in SX: the stage Function stays MX
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    M = ca.vertcat(ca.horzcat(2 + ca.cos(x[0]), 0.1), ca.horzcat(0.1, 1.0))
    acc = ca.solve(M, ca.vertcat(u, -x[0]), "lapackqr")[0]
    F = ca.Function("F", [x, u], [ca.vertcat(x[1], acc)], ["x", "u"], ["xdot"])
    s = NMPCSettings(horizon=2.0, intervals=10, substeps=2)
    rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1),
                       settings=RTISettings.from_nmpc(s, compile=False))
    ipopt = RecedingHorizonNMPC(F=F, Q=np.eye(2), R=np.eye(1), settings=s)
    J_r, _, _ = closed_loop(rti, rti.interval, [1.0, 0.0], 10, np.zeros((2, 2)))
    J_i, _, _ = closed_loop(ipopt, ipopt.ocp.interval, [1.0, 0.0], 10, np.zeros((2, 2)))
    assert rti.stage.is_a("MXFunction")
    # no terminal cost: the shifted plan is not optimal for the next horizon, and the one QP
    # per sample lags by a Newton step (measured 2.6e-5 relative); 1e-3 either way
    assert abs(J_r - J_i) <= 1e-3 * J_i


# ---------------------------------------------------------------------------- failure paths


def wall_problem():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u))
    # 5 m/s towards a wall 1 m away with |u| <= 0.1 m/s^2: cannot stop in time
    s = NMPCSettings(horizon=2.0, intervals=10, u_lb=(-0.1,), u_ub=(0.1,), x_ub=(1.0, np.inf))
    return F, s


def test_infeasible_qp_raises_naming_the_step():
    F, s = wall_problem()
    rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1),
                       settings=RTISettings.from_nmpc(s, compile=False))
    rti.step(x=[0.0, 0.0])  # feasible from rest
    with pytest.raises(NumericalFailure, match=r"step 1: qp_failed: hpipm return status") as e:
        rti.step(x=[0.0, 5.0])
    assert e.value.cause == "solver_failed" and e.value.where == "rti"
    assert e.value.state == [0.0, 5.0]
    rec = rti.history[-1]
    assert rec.success is False and rec.cost is None and rec.status.startswith("qp_failed")


def test_failure_without_raising_is_recorded_and_not_applied():
    F, s = wall_problem()
    rti = RealTimeNMPC(F=F, Q=np.eye(2), R=np.eye(1),
                       settings=RTISettings.from_nmpc(s, compile=False), raise_on_failure=False)
    u_ok = rti.step(x=[0.0, 0.5])
    assert rti.history[-1].success
    x_before, u_before = rti.plan()
    u = rti.step(x=[0.0, 5.0])
    rec = rti.history[-1]
    assert not rec.success and "qp_failed" in rec.status
    # the failed QP's step is discarded: the control is the shifted previous plan's
    assert u == pytest.approx(u_before[1])
    assert u_ok.shape == u.shape == (1,)
    x_after, _ = rti.plan()
    np.testing.assert_array_equal(x_after[:-2], x_before[1:-1])  # only shifted


def test_step_at_the_artificial_bound_is_a_failure(lq):
    F, P = lq
    # HPIPM replaces the infinite bounds of the step by +-qp_inf = +-10
    s = RTISettings(horizon=1.0, intervals=5, substeps=1, qp_inf=10.0, compile=False)
    rti = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s, raise_on_failure=False)
    rti.step(x=10 * X0_LQ)  # the cold guess (x0 at every node) is ~20 off: step clipped at 10
    assert not rti.history[-1].success
    assert rti.history[-1].status.startswith("qp_step_at_artificial_bound: |dz| = 10")
    rti.reset()
    rti.step(x=0.1 * X0_LQ)  # ... while small steps are fine with the same setting
    assert rti.history[-1].success


def test_missing_compiler_is_an_error(lq, monkeypatch):
    F, P = lq
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(CompileError, match="expected the program 'cc' on PATH"):
        RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=RTISettings(horizon=1.0, intervals=5))


# -------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("kw, exc, msg", [
    (dict(horizon=0.0, intervals=5), ParameterError, "horizon: expected a value > 0"),
    (dict(horizon=1.0, intervals=0), ParameterError, "intervals"),
    (dict(horizon=1.0, intervals=5, qp_solver="gurobi"), ParameterError, "qp_solver: expected"),
    (dict(horizon=1.0, intervals=5, qp_tol=-1.0), ParameterError, "qp_tol: expected a value > 0"),
    (dict(horizon=1.0, intervals=5, iterations_per_sample=1.5), ParameterError,
     "iterations_per_sample: expected an integer"),
    (dict(horizon=1.0, intervals=5, compile=1), WMRTypeError, "compile: expected a bool"),
    (dict(horizon=1.0, intervals=5, u_lb=(1.0,), u_ub=(0.0,)), ParameterError, "u_lb <= u_ub"),
    (dict(horizon=1.0, intervals=5, x_lb=(1.0,), x_ub=(2.0, 3.0)), ShapeError, "equal lengths"),
])
def test_settings_validation(kw, exc, msg):
    with pytest.raises(exc, match=msg):
        RTISettings(**kw)


def test_settings_frozen_keyword_only_and_from_nmpc():
    s = RTISettings.from_nmpc(NMPCSettings(horizon=2.0, intervals=10, substeps=3,
                                           u_lb=(-1.0,), u_ub=(1.0,)), qp_solver="qrqp")
    assert (s.horizon, s.intervals, s.substeps, s.u_lb, s.qp_solver) == (2.0, 10, 3, (-1.0,),
                                                                        "qrqp")
    assert s.dt == 0.2 and s.iterations_per_sample == 1 and s.compile is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.horizon = 3.0
    with pytest.raises(TypeError):
        RTISettings(1.0, 5)
    with pytest.raises(ParameterError, match=r"changes: expected RTISettings fields, found \['tol'\]"):
        RTISettings.from_nmpc(NMPCSettings(horizon=1.0, intervals=5), tol=1e-3)
    with pytest.raises(WMRTypeError, match="settings: expected NMPCSettings"):
        RTISettings.from_nmpc({"horizon": 1.0})


@pytest.mark.parametrize("kw", [
    dict(horizon=-1.0, intervals=5), dict(horizon=1.0, intervals=0),
    dict(horizon=1.0, intervals=5, substeps=1.5), dict(horizon=1.0, intervals=5, x_lb=(np.nan,)),
    dict(horizon=1.0, intervals=5, u_lb=(1.0,), u_ub=(0.0,)),
    dict(horizon=1.0, intervals=5, x_lb=(1.0,), x_ub=(2.0, 3.0)),
    dict(horizon=1.0, intervals=5, u_lb="ab"),
])
def test_the_ocp_and_the_rti_check_one_discretisation_alike(kw):
    found = []
    for cls in (Discretisation, NMPCSettings, RTISettings):
        with pytest.raises((WMRInputError, WMRTypeError)) as info:
            cls(**kw)
        found.append((type(info.value), str(info.value)))
    assert found[0] == found[1] == found[2]


def test_nmpc_and_rti_settings_share_the_discretisation_fields():
    names = [f.name for f in dataclasses.fields(Discretisation)]
    assert names == ["horizon", "intervals", "substeps", "u_lb", "u_ub", "x_lb", "x_ub"]
    for cls in (NMPCSettings, RTISettings):
        assert issubclass(cls, Discretisation)
        assert [f.name for f in dataclasses.fields(cls)][:len(names)] == names
    s = NMPCSettings(horizon=2, intervals=8, substeps=3, u_lb=[-1, -2], u_ub=(1, 2),
                     x_lb=(-5,) * 4, x_ub=(5,) * 4)
    r = RTISettings.from_nmpc(s)
    assert [getattr(r, nm) for nm in names] == [getattr(s, nm) for nm in names]
    assert isinstance(s.horizon, float) and s.u_lb == (-1.0, -2.0) and r.dt == s.dt == 0.25
    with pytest.raises(ShapeError, match=r"settings.x_lb: expected length 3, found 4"):
        s.check_bound_lengths(nx=3, nu=2)
    r.check_bound_lengths(nx=4, nu=2)


def test_bad_shapes(lq):
    F, P = lq
    s = RTISettings(horizon=1.0, intervals=5, compile=False)
    with pytest.raises(ShapeError, match=r"settings.u_lb: expected length 2, found 1"):
        RealTimeNMPC(F=F, Q=Q4, R=R2, settings=dataclasses.replace(s, u_lb=(0.0,)))
    with pytest.raises(ShapeError, match=r"Q: expected shape \(4, 4\)"):
        RealTimeNMPC(F=F, Q=np.eye(3), R=R2, settings=s)
    with pytest.raises(WMRInputError, match="P_terminal: expected a positive semidefinite"):
        RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=-np.eye(4), settings=s)
    with pytest.raises(WMRTypeError, match="settings: expected RTISettings or NMPCSettings"):
        RealTimeNMPC(F=F, Q=Q4, R=R2, settings={"horizon": 1.0})
    rti = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s)
    with pytest.raises(ShapeError, match=r"x: expected shape \(4,\), found \(3,\)"):
        rti.step(x=[1.0, 2.0, 3.0])
    with pytest.raises(WMRInputError, match="x: expected finite values"):
        rti.step(x=[1.0, np.nan, 0.0, 0.0])
    with pytest.raises(ShapeError, match=r"x: expected shape \(6, 4\), found \(5, 4\)"):
        rti.initialize(x=np.zeros((5, 4)), u=np.zeros((5, 2)))
    with pytest.raises(ShapeError, match=r"u: expected shape \(5, 2\), found \(5, 1\)"):
        rti.initialize(x=np.zeros((6, 4)), u=np.zeros((5, 1)))
    with pytest.raises(ShapeError, match="w: F has no 'w' input"):
        rti.step(x=X0_LQ, w=[1.0])
    assert rti.history == []  # nothing was recorded by the rejected calls


@pytest.mark.parametrize("solver", [s for s in ("osqp", "qrqp") if s in RTI_QP_SOLVERS])
def test_other_qp_solvers_agree_on_lq(lq, solver):
    F, P = lq
    s = RTISettings(horizon=1.0, intervals=5, substeps=1, u_lb=(-1.0, -1.0), u_ub=(1.0, 1.0),
                    compile=False)
    ref = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P, settings=s)
    other = RealTimeNMPC(F=F, Q=Q4, R=R2, P_terminal=P,
                         settings=dataclasses.replace(s, qp_solver=solver))
    # both QPs are solved to 1e-8; the controls are O(1)
    np.testing.assert_allclose(other.step(x=X0_LQ), ref.step(x=X0_LQ), atol=1e-6)


# ------------------------------------------------------------------------------- benchmark


def test_benchmark_modes_reports_both_modes(lq):
    F, P = lq
    s = NMPCSettings(horizon=1.0, intervals=5, substeps=1)
    out = benchmark_modes(F=F, Q=Q4, R=R2, P_terminal=P, settings=s, x0=X0_LQ, steps=4,
                          rti_settings=RTISettings.from_nmpc(s, compile=False))
    for mode in ("ipopt", "rti"):
        for key in ("step_median_s", "step_p95_s", "first_step_s", "closed_loop_cost",
                    "build_s"):
            assert np.isfinite(out[f"{mode}_{key}"]) and out[f"{mode}_{key}"] >= 0
        assert out[f"{mode}_failures"] == 0
        assert out[f"{mode}_step_p95_s"] >= out[f"{mode}_step_median_s"]
    assert out["rti_ratio_median"] == pytest.approx(out["rti_step_median_s"]
                                                    / out["ipopt_step_median_s"])
    # linear problem: the two closed loops are the same (see the exactness test)
    assert out["rti_cost_ratio"] == pytest.approx(1.0, abs=1e-8)
    with pytest.raises(ParameterError, match="rti_settings: expected the horizon and intervals"):
        benchmark_modes(F=F, Q=Q4, R=R2, settings=s, x0=X0_LQ, steps=3,
                        rti_settings=RTISettings(horizon=2.0, intervals=5))
    with pytest.raises(ParameterError, match="steps: expected an integer >= 2"):
        benchmark_modes(F=F, Q=Q4, R=R2, settings=s, x0=X0_LQ, steps=1)
