"""Tests of wmr_symbolic.engines.nmpc (multiple-shooting OCP, horizon convergence) and .rhc."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.lqr import check_dynamics, dynamics_function, linearize, lqr
from wmr_symbolic.engines.convergence import converged_cost
from wmr_symbolic.engines.interval import compiled_interval, interval_function
from wmr_symbolic.engines.lq_example import example_lq_system
from wmr_symbolic.engines.nmpc import (
    AVAILABLE_SOLVERS,
    MultipleShootingOCP,
    NMPCSettings,
    solve_open_loop,
)
from wmr_symbolic.engines.rhc import RecedingHorizonNMPC, benchmark_nmpc

Q4, R2 = np.eye(4), np.eye(2)
X0 = np.array([1.0, -0.5, 0.5, 0.2])


@pytest.fixture(scope="module")
def lq():
    F, A, B = example_lq_system()
    return F, lqr(A, B, Q4, R2)


def unicycle_error_model():
    """Tracking-error model of a unicycle; w = (v_ref [m/s], omega_ref [rad/s]).

    u = (v - v_ref cos e_theta, omega - omega_ref) so that (x, u) = (0, 0) is an equilibrium.
    """
    x, u, w = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("w", 2)
    om = w[1] + u[1]
    xdot = ca.vertcat(om * x[1] - u[0], -om * x[0] + w[0] * ca.sin(x[2]), -u[1])
    return dynamics_function(x=x, u=u, w=w, xdot=xdot)


# ---------------------------------------------------------------- linear-quadratic accuracy


def test_lq_cost_matches_care_within_half_percent(lq):
    F, res = lq
    sol = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P,
                          settings=NMPCSettings(horizon=10.0, intervals=100, substeps=1))
    assert sol.success and sol.status == "Solve_Succeeded"
    ref = res.cost(X0)
    # piecewise-constant controls cannot beat the continuous optimum (up to RK4 error)
    assert sol.cost >= ref * (1 - 1e-8)
    assert abs(sol.cost - ref) / ref < 5e-3
    assert sol.cost == pytest.approx(sol.running_cost + sol.terminal_cost, rel=1e-14)
    assert sol.x.shape == (101, 4) and sol.u.shape == (100, 2) and sol.t.shape == (101,)
    np.testing.assert_allclose(sol.x[0], X0, atol=1e-12)
    assert sol.max_gap < 1e-8
    # the first (held) control is ~ the LQR control -K x(t) at the interval midpoint, O(h^2)
    F_, A, B = example_lq_system()
    u_mid = -res.K @ scipy.linalg.expm((A - B @ res.K) * 0.05) @ X0
    np.testing.assert_allclose(sol.u[0], u_mid, atol=0.01 * np.abs(u_mid).max())


@pytest.mark.parametrize("solver", AVAILABLE_SOLVERS)
def test_all_solvers_agree_on_lq(lq, solver):
    F, res = lq
    s = NMPCSettings(horizon=4.0, intervals=20, substeps=2, solver=solver)
    ref = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P,
                          settings=dataclasses.replace(s, solver="ipopt"))
    sol = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P, settings=s)
    assert sol.success and sol.solver == solver
    assert sol.cost == pytest.approx(ref.cost, rel=1e-8)


def test_unexpanded_mx_graph_gives_same_cost(lq):
    F, res = lq
    s = NMPCSettings(horizon=4.0, intervals=20, substeps=2)
    a = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P, settings=s)
    b = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P,
                        settings=dataclasses.replace(s, expand=False))
    assert b.success and b.cost == pytest.approx(a.cost, rel=1e-9)


def test_converged_cost_doubles_until_converged(lq):
    F, res = lq
    out = converged_cost(F=F, x0=X0, Q=Q4, R=R2,
                         settings=NMPCSettings(horizon=0.5, intervals=5, substeps=1))
    assert out.converged
    assert len(out.horizons) >= 3  # 0.5 s is far too short: doubling was actually needed
    assert out.horizons == tuple(0.5 * 2 ** k for k in range(len(out.horizons)))
    assert out.relative_change < 1e-3
    assert abs(out.costs[-1] - out.costs[-2]) / out.costs[-1] == pytest.approx(out.relative_change)
    # without terminal cost J*(T) increases with T
    assert all(b >= a - 1e-12 for a, b in zip(out.costs, out.costs[1:]))
    assert abs(out.cost - res.cost(X0)) / res.cost(X0) < 1e-2  # h = 0.1 s: ZOH + truncation
    assert out.result.t[-1] == pytest.approx(out.horizons[-1])


def test_converged_cost_reports_non_convergence(lq):
    F, _ = lq
    s = NMPCSettings(horizon=0.25, intervals=2, substeps=1)
    with pytest.raises(NumericalFailure, match="horizon_not_converged") as info:
        converged_cost(F=F, x0=X0, Q=Q4, R=R2, settings=s, max_doublings=1)
    assert info.value.cause == "horizon_not_converged"
    out = converged_cost(F=F, x0=X0, Q=Q4, R=R2, settings=s, max_doublings=1,
                         raise_on_failure=False)
    assert not out.converged and out.horizons == (0.25, 0.5)


# ------------------------------------------------------------------------- receding horizon


@pytest.mark.parametrize("solver", [s for s in ("ipopt", "sqpmethod") if s in AVAILABLE_SOLVERS])
def test_rhc_cannot_beat_the_optimum(lq, solver):
    F, res = lq
    s = NMPCSettings(horizon=3.0, intervals=15, substeps=2, solver=solver)
    ctrl = RecedingHorizonNMPC(F=F, Q=Q4, R=R2, P_terminal=res.P, settings=s)
    opt = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P, settings=s)
    # Simulate exactly one horizon with the same RK4 discretisation: the closed-loop control
    # sequence is feasible for the open-loop problem, so its cost (running + the same
    # terminal cost) is >= J*.  Allowed slack: solver tolerance (tol = 1e-9) times the scale.
    x, J = X0.copy(), 0.0
    for _ in range(s.intervals):
        u = ctrl.step(x=x)
        xf, q = ctrl.ocp.interval(x, u, np.zeros(0))
        x, J = np.array(xf).reshape(-1), J + float(q)
    J += float(x @ res.P @ x)
    assert J >= opt.cost - 1e-7 * opt.cost
    assert J <= opt.cost * 1.01  # and with an LQR terminal cost the RHC is near-optimal
    hist = ctrl.history
    assert len(hist) == s.intervals and all(h.success for h in hist)
    assert not hist[0].warm_started and all(h.warm_started for h in hist[1:])
    assert all(h.solve_time > 0 and h.iterations >= 0 for h in hist)
    ctrl.reset()
    assert ctrl.history == [] and ctrl.last_result is None


def test_exogenous_input_has_no_default():
    """F with a w input: leaving w out is an error that names it, not a silent w = 0 (the
    benchmark model's w selects its reference; w = 0 would be another one)."""
    F = unicycle_error_model()
    s = NMPCSettings(horizon=1.0, intervals=5, substeps=1)
    ocp = MultipleShootingOCP(F=F, Q=np.eye(3), R=0.1 * np.eye(2), settings=s)
    with pytest.raises(ShapeError, match=r"w: F has a 'w' input of size 2, .*found None"):
        ocp.solve(x0=[0.5, -0.8, 1.0])
    ctrl = RecedingHorizonNMPC(F=F, Q=np.eye(3), R=0.1 * np.eye(2), settings=s)
    with pytest.raises(ShapeError, match="w: F has a 'w' input"):
        ctrl.step(x=[0.5, -0.8, 1.0])
    res, _ = ocp.solve(x0=[0.5, -0.8, 1.0], w=[1.0, 0.2])  # with it, it solves
    assert res.success


def test_rhc_nonlinear_with_time_varying_reference():
    F = unicycle_error_model()
    N = 20
    s = NMPCSettings(horizon=4.0, intervals=N, substeps=2, u_lb=(-2.0, -2.0), u_ub=(2.0, 2.0))
    ctrl = RecedingHorizonNMPC(F=F, Q=np.eye(3), R=0.1 * np.eye(2), settings=s)
    x = np.array([0.5, -0.8, 1.0])
    t = 0.0
    for _ in range(10):
        w = np.column_stack([1.0 + 0.3 * np.sin(t + s.dt * np.arange(N)), 0.2 * np.ones(N)])
        u = ctrl.step(x=x, w=w)
        assert np.all(np.abs(u) <= 2.0 + 1e-8)
        xf, _ = ctrl.ocp.interval(x, u, w[0])
        x, t = np.array(xf).reshape(-1), t + s.dt
    assert all(h.success for h in ctrl.history)
    assert np.linalg.norm(x) < 0.5 * np.linalg.norm([0.5, -0.8, 1.0])
    # warm starts help on a nonlinear problem
    assert np.mean([h.iterations for h in ctrl.history[1:]]) <= ctrl.history[0].iterations


# ------------------------------------------------------------------------------ nonlinear


@pytest.mark.parametrize("solver", AVAILABLE_SOLVERS)
def test_nonlinear_unicycle_solves(solver):
    F = unicycle_error_model()
    A, B = linearize(F, x_eq=[0.0, 0.0, 0.0], u_eq=[0.0, 0.0], w=[1.0, 0.2])
    P = lqr(A, B, np.eye(3), 0.1 * np.eye(2)).P
    N = 30
    w = np.column_stack([1.0 + 0.3 * np.sin(0.2 * np.arange(N)), 0.2 * np.ones(N)])
    sol = solve_open_loop(F=F, x0=[0.5, -0.8, 1.0], Q=np.eye(3), R=0.1 * np.eye(2),
                          P_terminal=P, w=w,
                          settings=NMPCSettings(horizon=6.0, intervals=N, substeps=2,
                                                solver=solver, u_lb=(-2.0, -2.0),
                                                u_ub=(2.0, 2.0)))
    assert sol.success and sol.iterations > 1
    assert sol.max_gap < 1e-8
    assert np.all(np.abs(sol.u) <= 2.0 + 1e-8)
    assert np.linalg.norm(sol.x[-1]) < 1e-2


def test_mx_dynamics_function():
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    F = ca.Function("F", [x, u], [ca.vertcat(x[1], -ca.sin(x[0]) + u)], ["x", "u"], ["xdot"])
    sol = solve_open_loop(F=F, x0=[1.0, 0.0], Q=np.eye(2), R=np.eye(1),
                          settings=NMPCSettings(horizon=3.0, intervals=15))
    assert sol.success


# ---------------------------------------------------------------------- failure reporting


@pytest.mark.parametrize("solver", AVAILABLE_SOLVERS)
def test_max_iter_failure_is_reported(solver):
    F = unicycle_error_model()
    s = NMPCSettings(horizon=4.0, intervals=10, solver=solver, max_iter=1)
    kw = dict(F=F, x0=[0.5, -0.8, 1.0], Q=np.eye(3), R=0.1 * np.eye(2), w=[1.0, 0.2], settings=s)
    with pytest.raises(NumericalFailure, match="solver_failed") as info:
        solve_open_loop(**kw)
    assert info.value.cause == "solver_failed" and info.value.where == "nmpc"
    assert info.value.state == [0.5, -0.8, 1.0]
    sol = solve_open_loop(**kw, raise_on_failure=False)
    assert not sol.success and sol.status != "Solve_Succeeded"
    if solver in ("ipopt", "sqpmethod"):
        assert sol.status == "Maximum_Iterations_Exceeded"


def test_infeasible_problem_is_reported():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u))
    # moving at 5 m/s towards a wall 1 m away with |u| <= 0.1 m/s^2: cannot stop in time
    s = NMPCSettings(horizon=2.0, intervals=10, u_lb=(-0.1,), u_ub=(0.1,), x_ub=(1.0, np.inf))
    sol = solve_open_loop(F=F, x0=[0.0, 5.0], Q=np.eye(2), R=np.eye(1), settings=s,
                          raise_on_failure=False)
    assert not sol.success and sol.status == "Infeasible_Problem_Detected"
    ctrl = RecedingHorizonNMPC(F=F, Q=np.eye(2), R=np.eye(1), settings=s)
    with pytest.raises(NumericalFailure, match="Infeasible_Problem_Detected"):
        ctrl.step(x=[0.0, 5.0])
    assert ctrl.history[-1].success is False
    soft = RecedingHorizonNMPC(F=F, Q=np.eye(2), R=np.eye(1), settings=s, raise_on_failure=False)
    soft.step(x=[0.0, 5.0])
    assert soft.history[-1].status == "Infeasible_Problem_Detected"
    assert soft._raw is None  # no warm start from a failed solve


# ---------------------------------------------------------------------------- bad input


def test_bad_shapes_and_settings(lq):
    F, res = lq
    s = NMPCSettings(horizon=1.0, intervals=5)
    with pytest.raises(ShapeError, match=r"x0: expected shape \(4,\), found \(3,\)"):
        solve_open_loop(F=F, x0=[1.0, 2.0, 3.0], Q=Q4, R=R2, settings=s)
    with pytest.raises(ShapeError, match=r"Q: expected shape \(4, 4\)"):
        solve_open_loop(F=F, x0=X0, Q=np.eye(3), R=R2, settings=s)
    with pytest.raises(WMRInputError, match="R: expected a positive definite"):
        solve_open_loop(F=F, x0=X0, Q=Q4, R=-R2, settings=s)
    with pytest.raises(WMRInputError, match="P_terminal: expected a positive semidefinite"):
        solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=-np.eye(4), settings=s)
    with pytest.raises(ShapeError, match="w: F has no 'w' input"):
        solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, settings=s, w=[1.0])
    with pytest.raises(ShapeError, match=r"settings.u_lb: expected length 2, found 3"):
        MultipleShootingOCP(F=F, Q=Q4, R=R2, settings=NMPCSettings(
            horizon=1.0, intervals=5, u_lb=(0, 0, 0)))
    with pytest.raises(WMRTypeError, match="settings: expected NMPCSettings"):
        MultipleShootingOCP(F=F, Q=Q4, R=R2, settings={"horizon": 1.0})
    Fw = unicycle_error_model()
    with pytest.raises(ShapeError, match=r"w: expected shape \(2,\) or \(5, 2\), found \(4, 2\)"):
        solve_open_loop(F=Fw, x0=[0, 0, 0], Q=np.eye(3), R=np.eye(2), settings=s,
                        w=np.zeros((4, 2)))


@pytest.mark.parametrize("kw, exc, msg", [
    (dict(horizon=-1.0, intervals=5), ParameterError, "horizon: expected a value > 0"),
    (dict(horizon=1.0, intervals=0), ParameterError, "intervals"),
    (dict(horizon=1.0, intervals=2.5), ParameterError, "intervals: expected an integer"),
    (dict(horizon=1.0, intervals=5, solver="snopt"), ParameterError, "solver: expected one of"),
    (dict(horizon=1.0, intervals=5, u_lb=(1.0,), u_ub=(0.0,)), ParameterError, "u_lb <= u_ub"),
    (dict(horizon=1.0, intervals=5, u_lb=(1.0,), u_ub=(2.0, 3.0)), ShapeError, "equal lengths"),
    (dict(horizon=1.0, intervals=5, sqp_convexify="magic"), ParameterError, "sqp_convexify"),
    (dict(horizon=1.0, intervals=5, verbose=1), WMRTypeError, "verbose: expected a bool"),
])
def test_settings_validation(kw, exc, msg):
    with pytest.raises(exc, match=msg):
        NMPCSettings(**kw)


def test_settings_frozen_keyword_only():
    s = NMPCSettings(horizon=1.0, intervals=4)
    assert s.dt == 0.25
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.horizon = 2.0
    with pytest.raises(TypeError):
        NMPCSettings(1.0, 4)


def test_benchmark_smoke():
    out = benchmark_nmpc(horizon=1.0, intervals=5, long_horizon=2.0, steps=3,
                         solvers=("ipopt", "sqpmethod"))
    for key in ("long_horizon_solve_time_s", "rhc_ipopt_step_time_mean_s",
                "rhc_sqpmethod_step_time_mean_s", "lqr_cost", "long_horizon_cost"):
        assert key in out and np.isfinite(out[key])


# ------------------------------------------------------------- strict bounds, compiled NLP


def _braking_problem(strict):
    """Double integrator at 1 m moving at -2.8 m/s towards a bound x >= 0, |u| <= 4.

    Without the bound the optimum dips to x = -4.6e-3, so the bound is active.
    """
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u))
    s = NMPCSettings(horizon=3.0, intervals=15, substeps=1, x_lb=(0.0, -np.inf), u_lb=(-4.0,),
                     u_ub=(4.0,), strict_bounds=strict)
    return solve_open_loop(F=F, x0=[1.0, -2.8], Q=np.eye(2), R=0.01 * np.eye(1), settings=s)


def test_strict_bounds_keep_the_iterates_inside():
    strict = _braking_problem(True)
    default = _braking_problem(False)
    assert strict.success and default.success
    # strict: never below the bound, and the bound is reached (IPOPT tol 1e-9)
    assert strict.x[1:, 0].min() >= 0.0
    assert strict.x[1:, 0].min() <= 1e-8
    # IPOPT's default relaxes the bound by 1e-8: its solution lies (slightly) outside
    assert -1e-8 <= default.x[1:, 0].min() < 0.0
    assert strict.cost == pytest.approx(default.cost, rel=1e-8)


def test_strict_bounds_project_the_initial_guess():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u))
    s = NMPCSettings(horizon=1.0, intervals=5, x_lb=(0.0, -np.inf), strict_bounds=True,
                     max_iter=1)
    ocp = MultipleShootingOCP(F=F, Q=np.eye(2), R=np.eye(1), settings=s)
    z0 = ocp.pack(np.tile([-1.0, 0.0], (6, 1)), np.zeros((5, 1)))  # every node violates x >= 0
    res, _ = ocp.solve(x0=[0.5, 0.0], z0=z0, raise_on_failure=False)
    assert res.x[1:, 0].min() >= 0.0  # one iteration from the projected guess stays inside


def test_compiled_nlp_gives_the_same_solution(lq):
    F, res = lq
    s = NMPCSettings(horizon=2.0, intervals=4, substeps=1, expand=False)
    ref = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P, settings=s)
    for kw in (dict(jit=True), dict(jit=True, solver="sqpmethod")):
        sol = solve_open_loop(F=F, x0=X0, Q=Q4, R=R2, P_terminal=res.P,
                              settings=dataclasses.replace(s, **kw))
        # compiled C against the virtual machine: same iterates up to rounding
        assert sol.success and sol.cost == pytest.approx(ref.cost, rel=1e-9)
        np.testing.assert_allclose(sol.u, ref.u, atol=1e-7)


def test_compiled_nlp_needs_a_compiler(lq, monkeypatch):
    from wmr_symbolic.engines.codegen import CompileError
    F, res = lq
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(CompileError, match="expected the program 'cc' on PATH"):
        MultipleShootingOCP(F=F, Q=Q4, R=R2, settings=NMPCSettings(horizon=1.0, intervals=5,
                                                                    jit=True))


@pytest.mark.parametrize("kw, msg", [
    (dict(jit=True, solver="fatrop"), "jit: expected solver 'ipopt' or 'sqpmethod'"),
    (dict(strict_bounds=True, solver="fatrop"), "strict_bounds: expected solver 'ipopt'"),
    (dict(jit="yes"), "jit: expected a bool"),
    (dict(compile_interval=True), "compile_interval: expected expand=False"),
    (dict(compile_interval=True, expand=False, solver="fatrop"),
     "compile_interval: expected expand=False and solver 'ipopt'"),
    (dict(compile_interval="yes", expand=False), "compile_interval: expected a bool"),
    (dict(strict_bounds=1), "strict_bounds: expected a bool"),
])
def test_jit_and_strict_bounds_validation(kw, msg):
    if kw.get("solver", "ipopt") not in AVAILABLE_SOLVERS:
        pytest.skip("solver not in this CasADi build")
    with pytest.raises((ParameterError, WMRTypeError), match=msg):
        NMPCSettings(horizon=1.0, intervals=5, **kw)


def test_rhc_initialize_warm_starts_the_next_solve():
    F = unicycle_error_model()
    s = NMPCSettings(horizon=4.0, intervals=20, substeps=2)
    kw = dict(F=F, Q=np.eye(3), R=0.1 * np.eye(2), settings=s)
    x0, w = [0.5, -0.8, 1.0], [1.0, 0.2]
    opt = solve_open_loop(x0=x0, w=w, **kw)
    ctrl = RecedingHorizonNMPC(**kw)
    ctrl.step(x=x0, w=w)
    cold = ctrl.history[-1]
    ctrl.reset()
    ctrl.initialize(x=opt.x, u=opt.u)
    u = ctrl.step(x=x0, w=w)
    warm = ctrl.history[-1]
    assert warm.warm_started and not cold.warm_started
    assert warm.iterations < cold.iterations  # the optimum as the guess: fewer iterations
    np.testing.assert_allclose(u, opt.u[0], atol=1e-6)
    with pytest.raises(ShapeError, match=r"initial x guess: expected shape \(21, 3\)"):
        ctrl.initialize(x=opt.x[:-1], u=opt.u)


def test_nlp_has_the_documented_layout_of_z_g_and_cost():
    """The NLP (one mapped call of the interval) against its documented layout written out
    interval by interval: z = [x_0, u_0, ..., x_N], g = [x_0 - x0, x_{k+1} - Phi(x_k, u_k, w_k)],
    f = sum_k q_k + x_N' P x_N, with a parameter w per interval."""
    x, u, w = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("w", 1)
    F = dynamics_function(x=x, u=u, w=w, xdot=ca.vertcat(x[1] * w, u - ca.sin(x[0])))
    N, P = 4, np.array([[2.0, 0.3], [0.3, 1.0]])
    rng = np.random.default_rng(3)
    for expand in (True, False):  # an SX and an MX graph
        ocp = MultipleShootingOCP(F=F, Q=np.eye(2), R=np.eye(1), P_terminal=P,
                                  settings=NMPCSettings(horizon=1.0, intervals=N, expand=expand))
        z, x0, ws = rng.normal(size=ocp.nz), rng.normal(size=2), rng.normal(size=N)
        f, g = (np.array(v).ravel() for v in ocp.solver.oracle()(z, np.r_[x0, ws]))
        xs, us = ocp.unpack(z)
        g_ref, f_ref = [xs[0] - x0], xs[N] @ P @ xs[N]
        for k in range(N):
            xf, q = (np.array(v).ravel() for v in ocp.interval(xs[k], us[k], ws[k]))
            g_ref.append(xs[k + 1] - xf)
            f_ref += float(q[0])
        np.testing.assert_allclose(g, np.concatenate(g_ref), rtol=1e-14, atol=1e-14)
        assert float(f[0]) == pytest.approx(f_ref, rel=1e-14)


def _interval_derivatives(interval, n, m, nw):
    """Values, Jacobian and Hessian of lam' xf + sigma q of an interval Function (MX)."""
    x, u, w = ca.MX.sym("x", n), ca.MX.sym("u", m), ca.MX.sym("w", nw)
    lam, sig = ca.MX.sym("lam", n), ca.MX.sym("sig")
    xf, q = interval(x, u, w)
    v = ca.vertcat(x, u)
    H = ca.hessian(ca.dot(lam, xf) + sig * q, v)[0]
    return ca.Function("d", [x, u, w, lam, sig],
                       [xf, q, ca.jacobian(ca.vertcat(xf, q), v), H])


def test_compiled_interval_equals_the_virtual_machine_interval(tmp_path):
    """The compiled interval (the length h an input of the library) against the SX interval of
    the virtual machine: values and the first and second derivatives IPOPT evaluates, at two
    interval lengths served by one library.  Tolerance 1e-13 relative: the same operations,
    but the derivatives are built from the stage function's instead of the whole interval's,
    so they are summed in another order."""
    from wmr_symbolic.core.cache import ResultCache
    dyn = check_dynamics(unicycle_error_model())
    Q, R = np.diag([1.0, 2.0, 0.5]), np.diag([0.1, 0.2])
    store = ResultCache(tmp_path / "cache")
    rng = np.random.default_rng(4)
    for dt in (0.1, 0.037):
        comp = _interval_derivatives(compiled_interval(dyn, Q, R, dt=dt, substeps=2,
                                                       build_cache=store), 3, 2, 2)
        vm = _interval_derivatives(interval_function(dyn, Q, R, dt, 2), 3, 2, 2)
        for _ in range(10):
            args = [rng.normal(size=3), rng.normal(size=2), rng.normal(size=2),
                    rng.normal(size=3), rng.uniform(0.5, 2.0)]
            for a, b in zip(comp(*args), vm(*args)):
                a, b = np.array(a), np.array(b)
                np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())
    # one library for both lengths, kept in the cache folder
    assert len(list((tmp_path / "cache" / "lib").glob("wmr_ms_interval_*.so"))) == 1


def test_ocp_with_the_compiled_interval_gives_the_same_solution():
    F = unicycle_error_model()
    base = NMPCSettings(horizon=3.0, intervals=30, substeps=2, expand=False, tol=1e-10)
    x0, w = np.array([0.4, -0.3, 0.5]), np.array([0.5, 0.2])
    # the weights of the test above: with $WMR_BUILD_CACHE both use one compiled library
    Q, R = np.diag([1.0, 2.0, 0.5]), np.diag([0.1, 0.2])
    ref = solve_open_loop(F=F, x0=x0, w=w, Q=Q, R=R, settings=base)
    sol = solve_open_loop(F=F, x0=x0, w=w, Q=Q, R=R,
                          settings=dataclasses.replace(base, compile_interval=True))
    assert sol.success and sol.iterations == ref.iterations
    assert sol.cost == pytest.approx(ref.cost, rel=1e-12)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-10)
