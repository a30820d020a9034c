"""Tests of wmr_symbolic.engines.lqr: linearisation by AD and the continuous-time LQR."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_symbolic.core.errors import (
    NumericalFailure,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.lqr import (
    check_dynamics,
    dynamics_function,
    is_detectable,
    is_stabilizable,
    linearize,
    lqr,
)

# Riccati residual tolerance.  scipy's solve_continuous_are is a backward-stable Schur method,
# so ||A'P + PA - PBR^-1B'P + Q|| is a few machine epsilons times the size of the terms
# (times a modest conditioning factor for these well-conditioned problems).  We therefore test
# the *relative* residual (residual / sum of term norms) against 1e-10, i.e. ~1e6 eps of slack.
RICCATI_RTOL = 1e-10


def pendulum(*, with_w=False):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1) if with_w else None
    g_over_l = w[0] if with_w else 9.81
    xdot = ca.vertcat(x[1], -g_over_l * ca.sin(x[0]) - 0.1 * x[1] + u[0])
    return dynamics_function(x=x, u=u, w=w, xdot=xdot)


def test_double_integrator_analytic():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    res = lqr(A, B, np.eye(2), np.eye(1))
    s3 = np.sqrt(3.0)
    np.testing.assert_allclose(res.P, [[s3, 1.0], [1.0, s3]], rtol=1e-12)
    np.testing.assert_allclose(res.K, [[1.0, s3]], rtol=1e-12)
    assert res.riccati_residual_relative < RICCATI_RTOL
    assert np.all(res.closed_loop_eigenvalues.real < 0)
    assert res.cost([1.0, 0.0]) == pytest.approx(s3, rel=1e-12)


def test_result_is_frozen_and_read_only():
    res = lqr(np.zeros((1, 1)), np.ones((1, 1)), np.eye(1), np.eye(1))
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.K = np.zeros((1, 1))
    with pytest.raises(ValueError):
        res.P[0, 0] = 3.0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 6), m=st.integers(1, 3))
def test_riccati_residual_random(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    M = rng.normal(size=(n, n))
    Q = M @ M.T + 0.1 * np.eye(n)
    R = np.diag(rng.uniform(0.1, 2.0, size=m))
    if not is_stabilizable(A, B):  # probability ~0 for Gaussian matrices
        return
    res = lqr(A, B, Q, R)
    # a backward-stable solve leaves a residual ~ eps x the conditioning of P, and random
    # systems can be nearly unstabilizable (seed 840, n = 4, m = 1: cond(P) = 4.3e6, relative
    # residual 8.1e-10, above the fixed 1e-10 of the well-conditioned cases); over 7,700
    # samples the ratio residual / (eps cond(P)) stayed below 460, hence 1e3
    rtol = 1e3 * np.finfo(float).eps * max(1.0, np.linalg.cond(res.P))
    assert res.riccati_residual_relative < rtol
    assert np.all(res.closed_loop_eigenvalues.real < 0)
    np.testing.assert_allclose(res.P, res.P.T, atol=1e-12 * np.abs(res.P).max())
    assert np.linalg.eigvalsh(res.P).min() > 0


def test_not_stabilizable_is_a_clear_error():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])  # the unstable mode at +1 is not actuated
    assert not is_stabilizable(A, B)
    with pytest.raises(WMRInputError, match="stabilizable.*eigenvalue 1"):
        lqr(A, B, np.eye(2), np.eye(1))


def test_stabilizable_but_uncontrollable_is_accepted():
    A = np.diag([-1.0, 1.0])
    B = np.array([[0.0], [1.0]])  # uncontrollable mode is stable
    res = lqr(A, B, np.eye(2), np.eye(1))
    assert res.riccati_residual_relative < RICCATI_RTOL


def test_detectability_check():
    A = np.diag([1.0, -1.0])
    assert not is_detectable(A, np.array([[0.0, 1.0]]))
    assert is_detectable(A, np.array([[1.0, 0.0]]))


@pytest.mark.parametrize("Q, R, exc, msg", [
    (np.eye(3), np.eye(1), ShapeError, r"Q: expected shape \(2, 2\), found \(3, 3\)"),
    (np.diag([1.0, -1.0]), np.eye(1), WMRInputError, "Q: expected a positive definite"),
    (np.eye(2), np.zeros((1, 1)), WMRInputError, "R: expected a positive definite"),
    (np.array([[1.0, 0.5], [0.0, 1.0]]), np.eye(1), WMRInputError, "Q: expected a symmetric"),
])
def test_bad_weights(Q, R, exc, msg):
    with pytest.raises(exc, match=msg):
        lqr(np.zeros((2, 2)), np.array([[0.0], [1.0]]), Q, R)


def test_bad_shapes():
    with pytest.raises(ShapeError, match="A: expected a square"):
        lqr(np.zeros((2, 3)), np.zeros((2, 1)), np.eye(2), np.eye(1))
    with pytest.raises(ShapeError, match="B: expected shape"):
        lqr(np.zeros((2, 2)), np.zeros((3, 1)), np.eye(2), np.eye(1))
    with pytest.raises(WMRInputError, match="A: expected finite"):
        lqr(np.array([[np.nan]]), np.ones((1, 1)), np.eye(1), np.eye(1))


def test_linearize_pendulum_analytic():
    A, B = linearize(pendulum(), x_eq=[0.0, 0.0], u_eq=[0.0])
    np.testing.assert_allclose(A, [[0.0, 1.0], [-9.81, -0.1]], atol=1e-14)
    np.testing.assert_allclose(B, [[0.0], [1.0]], atol=1e-14)
    # upright equilibrium: the sign of the gravity term flips
    A_up, _ = linearize(pendulum(), x_eq=[np.pi, 0.0], u_eq=[0.0])
    assert A_up[1, 0] == pytest.approx(9.81, rel=1e-12)
    res = lqr(A_up, B, np.eye(2), np.eye(1))
    assert res.riccati_residual_relative < RICCATI_RTOL


def test_linearize_with_w_and_mx_function():
    A, _ = linearize(pendulum(with_w=True), x_eq=[0.0, 0.0], u_eq=[0.0], w=[4.0])
    assert A[1, 0] == pytest.approx(-4.0)
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    F = ca.Function("F", [x, u], [ca.vertcat(x[1], ca.sin(x[0]) + u)], ["x", "u"], ["xdot"])
    A, B = linearize(F, x_eq=[0.0, 0.0], u_eq=[0.0])
    np.testing.assert_allclose(A, [[0.0, 1.0], [1.0, 0.0]])


def test_linearize_requires_equilibrium_unless_told():
    with pytest.raises(WMRInputError, match="expected an equilibrium"):
        linearize(pendulum(), x_eq=[0.0, 0.0], u_eq=[1.0])
    A, B = linearize(pendulum(), x_eq=[0.0, 0.0], u_eq=[1.0], equilibrium_atol=None)
    assert A.shape == (2, 2) and B.shape == (2, 1)


def test_linearize_bad_input():
    with pytest.raises(ShapeError, match=r"x_eq: expected shape \(2,\), found \(3,\)"):
        linearize(pendulum(), x_eq=[0.0, 0.0, 0.0], u_eq=[0.0])
    with pytest.raises(ShapeError, match="w: F has no 'w' input"):
        linearize(pendulum(), x_eq=[0.0, 0.0], u_eq=[0.0], w=[1.0])
    with pytest.raises(ShapeError, match=r"w: expected shape \(1,\)"):
        linearize(pendulum(with_w=True), x_eq=[0.0, 0.0], u_eq=[0.0], w=[1.0, 2.0])
    with pytest.raises(WMRTypeError, match="F: expected a casadi.Function"):
        linearize(lambda x, u: x, x_eq=[0.0], u_eq=[0.0])
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    bad = ca.Function("F", [x, u], [x], ["state", "u"], ["xdot"])
    with pytest.raises(WMRInputError, match="expected inputs named"):
        check_dynamics(bad)
    bad_out = ca.Function("F", [x, u], [u], ["x", "u"], ["xdot"])
    with pytest.raises(ShapeError, match=r"output xdot: expected shape \(2, 1\)"):
        check_dynamics(bad_out)


def test_non_finite_jacobian_is_numerical_failure():
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    F = dynamics_function(x=x, u=u, xdot=ca.sqrt(x) + u)
    with pytest.raises(NumericalFailure, match="non_finite_jacobian"):
        linearize(F, x_eq=[0.0], u_eq=[0.0])
