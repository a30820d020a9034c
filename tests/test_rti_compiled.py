"""The real-time iteration as one Function (engines/rti_compiled.py) against RealTimeNMPC."""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.engines.lqr import dynamics_function
from wmr_symbolic.engines.rti import RealTimeNMPC, RTISettings
from wmr_symbolic.engines.rti_compiled import RTI_STATUS, CompiledRTI, CompiledRTISettings


def _double_integrator():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    # a mild nonlinearity, so that the Gauss-Newton linearisation changes along the plan
    return dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u - 0.1 * ca.sin(x[0])),
                             name="di")


def _sample(rti, z, x, w=()):
    u, zn, code = rti.sample(z, x, np.asarray(w, dtype=float))
    return np.array(u).ravel(), np.array(zn).ravel(), RTI_STATUS[int(code)]


def _pair(settings):
    F = _double_integrator()
    kw = dict(F=F, Q=np.diag([1.0, 0.1]), R=np.array([[0.01]]), P_terminal=np.eye(2))
    return RealTimeNMPC(settings=settings, **kw), CompiledRTI(settings=settings, **kw)


SET = RTISettings(horizon=1.0, intervals=10, substeps=2, compile=False)


def test_controls_equal_realtime_nmpc_without_active_bounds():
    """Same iterate, same measured states: the controls of the Riccati sample are HPIPM's.

    Tolerance 1e-7 on u (|u| ~ 1): HPIPM stops at residuals of qp_tol = 1e-8; the step of an
    equality-constrained QP is unique, so only that tolerance separates the two."""
    py, cc = _pair(SET)
    N = SET.intervals
    X = np.zeros((N + 1, 2))
    U = np.zeros((N, 1))
    py.initialize(x=X, u=U)
    z = cc.iterate(x=X, u=U)
    x = np.array([1.0, 0.0])
    err, moved = 0.0, 0.0
    for _ in range(12):
        u1 = py.step(x=x)
        u2, z, status = _sample(cc, z, x)
        assert status == "qp_solved" and py.history[-1].success
        err = max(err, float(np.abs(u1 - u2).max()))
        moved = max(moved, float(np.abs(u1).max()))
        x = np.array(py.interval(x, u1, np.zeros(0))[0]).ravel() + np.array([0.01, -0.02])
    assert err < 1e-7, err
    assert moved > 0.5          # the controls are not trivially zero


def test_active_bound_is_a_failure_and_keeps_the_shifted_plan():
    """With u_ub the unconstrained step violates, the sample reports ``bound_active`` and returns
    the previous plan (its first control, the plan shifted), never the unconstrained answer;
    HPIPM's bounded answer differs from the unconstrained one (so returning it would be wrong),
    and with the bound loosened the same sample succeeds."""
    tight = replace(SET, u_ub=(0.5,))
    py, cc = _pair(tight)
    N = tight.intervals
    X, U = np.zeros((N + 1, 2)), np.full((N, 1), 0.25)
    z = cc.iterate(x=X, u=U)
    x = np.array([-1.0, 0.0])                      # wants a large positive u
    u, zn, status = _sample(cc, z, x)
    assert status == "bound_active"
    assert u[0] == 0.25
    k = 3                                           # n + m
    np.testing.assert_array_equal(zn[:(N - 1) * k], z[k:N * k])  # (x_k, u_k) <- (x_k+1, u_k+1)
    np.testing.assert_array_equal(zn[(N - 1) * k:], np.r_[z[N * k:], z[N * k - 1], z[N * k:]])
    py.initialize(x=X, u=U)
    u_py = py.step(x=x)
    _, loose = _pair(SET)
    u_free, _, st_free = _sample(loose, z, x)
    assert st_free == "qp_solved"
    assert u_py[0] <= 0.5 + 1e-6 < u_free[0]       # the bound binds in HPIPM's solution


def test_non_finite_and_artificially_bounded_steps_fail():
    _, cc = _pair(SET)
    N = SET.intervals
    z = cc.iterate(x=np.zeros((N + 1, 2)), u=np.zeros((N, 1)))
    assert _sample(cc, z, np.array([np.nan, 0.0]))[2] == "qp_non_finite_data"
    assert _sample(cc, z, np.array([np.inf, 0.0]))[2] == "qp_non_finite_data"
    bad = z.copy()
    bad[-1] = np.nan                                # a NaN node: NaN linearisation and defect
    assert _sample(cc, bad, np.array([0.01, 0.0]))[2] == "qp_non_finite_data"
    small = CompiledRTI(F=_double_integrator(), Q=np.diag([1.0, 0.1]), R=np.array([[0.01]]),
                        settings=CompiledRTISettings.from_rti(replace(SET, qp_inf=1.0)))
    assert _sample(small, z, np.array([0.01, 0.0]))[2] == "qp_solved"
    assert _sample(small, z, np.array([5.0, 0.0]))[2] == "qp_step_at_artificial_bound"


def test_wmr_receding_horizon_controls_equal_realtime_nmpc():
    """On the comparison's problem (circle, 2 s horizon, 10 Hz, the singularity bound inactive)
    over 15 samples of a perturbed model plant: controls within 1e-6 N m of HPIPM's (seen:
    ~4e-8; |u| up to ~25 N m)."""
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import (
        benchmark_model,
        lqr_design,
        lqr_guess,
        lqr_rollout_function,
        singularity_bound,
    )
    from wmr_symbolic.studies.compare import _scored_config, rhc_controller
    from wmr_symbolic.studies.compare_settings import CompareSettings
    cfg = _scored_config(BUILTIN["circle_disturbed"])
    bm, design, st = benchmark_model(cfg), lqr_design(cfg), CompareSettings()
    py = rhc_controller(cfg=cfg, bm=bm, design=design, settings=st, compile=False)
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    cc = CompiledRTI(F=bm.F_w, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                     settings=py.settings)
    s = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    rollout = lqr_rollout_function(bm, design, N=20, h=0.1, substeps=2)
    X, U = lqr_guess(rollout, s, h=0.1, lower=singularity_bound(cfg)[0])
    py.initialize(x=X, u=U)
    z, w = cc.iterate(x=X, u=U), cc.w_vector(bm.w)
    rng = np.random.default_rng(3)
    err, peak = 0.0, 0.0
    for _ in range(15):
        u1 = py.step(x=s, w=bm.w)
        u2, z, status = _sample(cc, z, s, w)
        assert status == "qp_solved"
        err, peak = max(err, float(np.abs(u1 - u2).max())), max(peak, float(np.abs(u1).max()))
        s = (np.array(py.interval(s, u1, bm.w)[0]).ravel()
             + 1e-3 * rng.standard_normal(6) * np.r_[1, 1, 1, 1, 0, 0])
    assert err < 1e-6, err
    assert peak > 10.0


def test_settings_are_checked():
    with pytest.raises(WMRTypeError, match="settings"):
        CompiledRTISettings.from_rti("rti")
    with pytest.raises(WMRTypeError, match="settings"):
        CompiledRTI(F=_double_integrator(), Q=np.eye(2), R=np.eye(1), settings={"horizon": 1})


def test_python_rti_reports_non_finite_qp_data_as_a_failure():
    """RealTimeNMPC linearised where the model is not finite (here log of a negative number,
    as the WMR model at a singular pose): a failed sample with the status
    ``qp_non_finite_data`` (HPIPM's interface raised a RuntimeError on such data), the iterate
    kept; with ``raise_on_failure`` the NumericalFailure names it.  The compiled sample reports
    the same status; from a finite iterate both solve."""
    from wmr_symbolic.core.errors import NumericalFailure
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.vertcat(x[1], u + ca.log(10.0 - x[0])), name="lg")
    kw = dict(F=F, Q=np.diag([1.0, 0.1]), R=np.array([[0.01]]), P_terminal=np.eye(2),
              settings=SET)
    N = SET.intervals
    good, bad = np.zeros((N + 1, 2)), np.full((N + 1, 2), 11.0)
    U = np.zeros((N, 1))
    py = RealTimeNMPC(raise_on_failure=False, **kw)
    py.initialize(x=bad, u=U)
    py.step(x=np.array([0.1, 0.0]))
    rec = py.history[-1]
    assert not rec.success and rec.status == "qp_non_finite_data"
    np.testing.assert_array_equal(py.plan()[0], bad)
    py.initialize(x=good, u=U)
    py.step(x=np.array([0.1, 0.0]))
    assert py.history[-1].success
    cc = CompiledRTI(**kw)
    assert _sample(cc, cc.iterate(x=bad, u=U), np.array([0.1, 0.0]))[2] == "qp_non_finite_data"
    assert _sample(cc, cc.iterate(x=good, u=U), np.array([0.1, 0.0]))[2] == "qp_solved"
    strict = RealTimeNMPC(raise_on_failure=True, **kw)
    strict.initialize(x=bad, u=U)
    with pytest.raises(NumericalFailure, match="qp_non_finite_data"):
        strict.step(x=np.array([0.1, 0.0]))
