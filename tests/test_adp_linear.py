"""Online ADP engine on linear systems with a known Riccati solution.

For ẋ = A x + B u and cost ∫ xᵀQx + uᵀRu, the value function is V*(x) = xᵀ P x with P the
stabilizing solution of the CARE, so with the quadratic basis the ideal critic weights are
``basis.weights_from_matrix(P)`` (off-diagonal weights carry 2 P_ij).

Choices for the convergence test (documented here because they are not the paper's values):

* alpha1 = 20 instead of 0.25: the update law is normalized by (σ̂ᵀσ̂ + 1)², so the learning
  speed is at most ~alpha1/4; with alpha1 = 0.25 convergence to 2 % would take minutes of
  simulated time.  alpha1 = 20 converges in ~20 s of simulated time.
* alpha2 = 0 (and in a second run the paper's alpha2 = 0.01 with ``stabilizing_switch``): the
  always-on α2 term of (18) is not zero at the ideal weights, so it shifts the fixed point by
  O(alpha2/alpha1) (for some systems by far more than 2 %).  For the chosen A the closed loop
  makes L_s = ½xᵀx decrease (A_cl + A_clᵀ < 0), so with the switch the α2 term never fires.
* probing (sum of 4 sinusoids, amplitude 2, until t = 25 s): persistence of excitation; without
  it x → 0 and the weights freeze before they converge.  σ̂ uses the model ẋ = f + g u_r
  (no probing), so probing does not bias the fixed point.
* A is Hurwitz so that the initial weights W0 = 0 (u = 0) are stabilizing; from a
  non-stabilizing start the gradient flow can reach a non-stabilizing CARE solution.
"""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
)
from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.adp_settings import ADPSettings
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.basis import polynomial_basis, quadratic_basis

A_STABLE = np.array([[-1.0, -2.0], [1.0, -4.0]])
B = np.array([[0.0], [1.0]])
Q = np.eye(2)
R = np.eye(1)
PROBE = dict(probe_amplitude=2.0, probe_frequencies=(1.0, 2.3, 3.7, 5.1), probe_t_end=25.0)


def linear_system(A, Bm):
    x = ca.SX.sym("x", A.shape[0])
    return ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A), x), g=ca.SX(ca.DM(Bm)))


def make_adp(A=A_STABLE, Bm=B, **kw):
    settings = ADPSettings(**{"Q": Q, "R": R, **kw})
    return OnlineADP(system=linear_system(A, Bm), basis=quadratic_basis(A.shape[0]),
                     settings=settings)


def test_basis_convention_roundtrip():
    basis = quadratic_basis(3)
    assert basis.labels == ("x1^2", "x1*x2", "x1*x3", "x2^2", "x2*x3", "x3^2")   # as the paper
    rng = np.random.default_rng(1)
    M = rng.standard_normal((3, 3))
    P = M + M.T
    W = basis.weights_from_matrix(P)
    xv = rng.standard_normal(3)
    assert float(ca.dot(ca.DM(W), basis.function(xv))) == pytest.approx(xv @ P @ xv, rel=1e-12)
    np.testing.assert_allclose(basis.matrix_from_weights(W), P, rtol=1e-14)
    cubic = polynomial_basis(2, degrees=(2, 3))
    assert cubic.size == 3 + 4
    with pytest.raises(WMRInputError):
        cubic.matrix_from_weights(np.ones(7))
    with pytest.raises(ParameterError):
        polynomial_basis(2, degrees=(3,)).weights_from_matrix(np.eye(2))


def test_riccati_residual_and_hjb_residual_zero_at_P():
    P = sla.solve_continuous_are(A_STABLE, B, Q, R)
    care = A_STABLE.T @ P + P @ A_STABLE - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    assert np.abs(care).max() < 1e-10
    adp = make_adp()
    W_star = adp.basis.weights_from_matrix(P)
    for xv in np.random.default_rng(2).standard_normal((10, 2)):
        assert abs(float(adp.hjb_residual(xv, W_star, []))) < 1e-10 * (1 + xv @ xv)
        # V̂ = xᵀPx and the (18) update vanishes at the ideal weights when alpha2 = 0.
        assert float(adp.critic_value(xv, W_star)) == pytest.approx(xv @ P @ xv, rel=1e-12)
    adp0 = make_adp(alpha2=0.0)
    assert np.abs(np.array(adp0.weight_rate([0.3, -0.7], W_star, []))).max() < 1e-12


def test_frozen_P_weights_give_lqr_policy_exactly():
    P = sla.solve_continuous_are(A_STABLE, B, Q, R)
    adp = make_adp()
    W_star = adp.basis.weights_from_matrix(P)
    K = np.linalg.solve(R, B.T @ P)
    for xv in np.random.default_rng(3).standard_normal((10, 2)):
        u = np.array(adp.policy(xv, W_star, [])).reshape(-1)
        np.testing.assert_allclose(u, -K @ xv, rtol=1e-13, atol=1e-14)


def test_weight_rate_is_update_law_18_exactly():
    """Independent numpy evaluation of (18) for a 2-input, 3-state linear system."""
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 3))
    Bm = rng.standard_normal((3, 2))
    Qm = np.diag([1.0, 2.0, 3.0])
    Rm = np.array([[2.0, 0.3], [0.3, 1.0]])
    x = ca.SX.sym("x", 3)
    adp = OnlineADP(system=ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A), x), g=ca.DM(Bm)),
                    basis=quadratic_basis(3),
                    settings=ADPSettings(Q=Qm, R=Rm, alpha1=0.7, alpha2=0.3))
    xv, W = rng.standard_normal(3), rng.standard_normal(6)
    pairs = [(i, j) for i in range(3) for j in range(i, 3)]
    Phi_x = np.zeros((6, 3))
    for k, (i, j) in enumerate(pairs):
        Phi_x[k, i] += xv[j]
        Phi_x[k, j] += xv[i]
    Rinv = np.linalg.inv(Rm)
    u_r = -0.5 * Rinv @ Bm.T @ Phi_x.T @ W
    sigma = Phi_x @ (A @ xv + Bm @ u_r)
    W_dot = (-0.7 * sigma / (sigma @ sigma + 1) ** 2 * (sigma @ W + xv @ Qm @ xv + u_r @ Rm @ u_r)
             + 0.5 * 0.3 * Phi_x @ Bm @ Rinv @ Bm.T @ xv)
    np.testing.assert_allclose(np.array(adp.policy(xv, W, [])).reshape(-1), u_r, rtol=1e-12)
    np.testing.assert_allclose(np.array(adp.weight_rate(xv, W, [])).reshape(-1), W_dot,
                               rtol=1e-12, atol=1e-14)
    assert adp.weight_rate.name_in() == ["x", "W", "w"]
    assert adp.weight_rate.name_out() == ["W_dot"]


@pytest.mark.parametrize("alpha2, switch", [(0.0, False), (0.01, True)])
def test_online_weights_converge_to_riccati(alpha2, switch):
    P = sla.solve_continuous_are(A_STABLE, B, Q, R)
    A_cl = A_STABLE - B @ np.linalg.solve(R, B.T @ P)
    assert np.linalg.eigvalsh(A_cl + A_cl.T).max() < 0      # the switch stays off near W*
    adp = make_adp(alpha1=20.0, alpha2=alpha2, stabilizing_switch=switch, **PROBE)
    W_star = adp.basis.weights_from_matrix(P)
    sim = adp.simulate(x0=[1.0, 0.0], W0=np.zeros(3), t_final=30.0, dt=0.02)
    # the time loop is folded inside CasADi (mapaccum), not unrolled: the horizon function's
    # graph does not grow with the number of steps (unrolled, 1500 steps would be ~150 times
    # the 10-step graph).  Speed itself is measured by the benchmarks, never asserted in a test.
    assert adp.horizon_function(1500).n_nodes() < 2 * adp.horizon_function(10).n_nodes()
    assert sim.ok and sim.failure is None
    assert sim.x.shape == (1501, 2) and sim.W.shape == (1501, 3) and sim.u.shape == (1501, 1)
    rel = np.abs(sim.W[-1] - W_star) / np.abs(W_star)
    assert rel.max() < 0.02, (sim.W[-1], W_star)
    np.testing.assert_allclose(adp.basis.matrix_from_weights(sim.W[-1]), P, rtol=0.02)


def test_converges_for_unstable_drift_from_stabilizing_guess():
    """Double integrator (not Hurwitz): start from the P-weights of another LQR design."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    P = sla.solve_continuous_are(A, B, Q, R)
    P_guess = sla.solve_continuous_are(A, B, 10 * Q, R)
    adp = make_adp(A=A, alpha1=20.0, alpha2=0.0, **PROBE)
    sim = adp.simulate(x0=[1.0, 0.0], W0=adp.basis.weights_from_matrix(P_guess), t_final=30.0,
                       dt=0.02)
    W_star = adp.basis.weights_from_matrix(P)
    assert sim.ok
    assert (np.abs(sim.W[-1] - W_star) / np.abs(W_star)).max() < 0.02


def test_stabilizing_switch_gates_alpha2_term():
    """Double integrator, W = 0: L̇_s = x0 x1, so the α2 term acts at (1, 1) but not at (1, -1)."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    on = make_adp(A=A, alpha2=0.5, stabilizing_switch=True)
    always = make_adp(A=A, alpha2=0.5)
    W0 = np.zeros(3)
    np.testing.assert_allclose(np.array(on.weight_rate([1.0, 1.0], W0, [])),
                               np.array(always.weight_rate([1.0, 1.0], W0, [])), rtol=1e-15)
    alpha1_only = make_adp(A=A, alpha2=0.0)
    np.testing.assert_allclose(np.array(on.weight_rate([1.0, -1.0], W0, [])),
                               np.array(alpha1_only.weight_rate([1.0, -1.0], W0, [])), rtol=1e-15)
    assert np.abs(np.array(always.weight_rate([1.0, -1.0], W0, []))
                  - np.array(alpha1_only.weight_rate([1.0, -1.0], W0, []))).max() > 0.1


def test_weight_bound_and_probe_off():
    adp = make_adp(alpha1=20.0, weight_bound=0.1, **PROBE)
    sim = adp.simulate(x0=[1.0, 0.0], W0=np.zeros(3), t_final=10.0, dt=0.02)
    assert np.abs(sim.W).max() <= 0.1 + 1e-15
    assert float(make_adp().probe(3.0)) == 0.0
    assert float(adp.probe(30.0)) == 0.0 and float(adp.probe(3.0)) != 0.0


def test_non_finite_state_reports_status():
    # Finite-escape dynamics ẋ = x² + u blow up from x0 = 1 at t = 1 s.
    x = ca.SX.sym("x", 1)
    adp = OnlineADP(system=ControlAffineSystem(x=x, f=x ** 2, g=ca.DM([[1.0]])),
                    basis=quadratic_basis(1), settings=ADPSettings(Q=[[1.0]], R=[[1.0]]))
    sim = adp.simulate(x0=[1.0], W0=[0.0], t_final=3.0, dt=0.01)
    assert not sim.ok and sim.status == "non_finite_state"
    assert np.all(np.isfinite(sim.x)) and np.all(np.isfinite(sim.W)) and np.all(np.isfinite(sim.u))
    assert 0.9 < sim.failure.time < 1.1 and sim.failure.where == "adp.simulate"
    with pytest.raises(NumericalFailure):
        sim.raise_for_status()


@pytest.mark.parametrize("kw, err", [
    (dict(Q=np.eye(3), R=np.eye(1)), ShapeError),            # Q of the wrong size for n = 2
    (dict(Q=np.eye(2), R=np.eye(2)), ShapeError),            # R of the wrong size for m = 1
    (dict(Q=np.ones((2, 3)), R=np.eye(1)), ShapeError),      # not square
    (dict(Q=np.diag([1.0, -1.0]), R=np.eye(1)), WMRInputError),   # indefinite
    (dict(Q=np.array([[1.0, 0.5], [0.0, 1.0]]), R=np.eye(1)), WMRInputError),  # not symmetric
    (dict(Q=np.eye(2), R=[[0.0]]), WMRInputError),           # R not positive definite
    (dict(Q=np.eye(2), R=[[np.nan]]), WMRInputError),        # not finite
])
def test_bad_Q_R(kw, err):
    with pytest.raises(err):
        OnlineADP(system=linear_system(A_STABLE, B), basis=quadratic_basis(2),
                  settings=ADPSettings(**kw))


def test_bad_settings_and_system():
    with pytest.raises(TypeError):
        ADPSettings(np.eye(2), np.eye(1))                    # keyword-only
    with pytest.raises(ParameterError):
        ADPSettings(Q=Q, R=R, alpha1=0.0)
    with pytest.raises(ParameterError):
        ADPSettings(Q=Q, R=R, probe_amplitude=1.0)           # no frequencies
    x, y = ca.SX.sym("x", 2), ca.SX.sym("y")
    with pytest.raises(WMRInputError):
        ControlAffineSystem(x=x, f=x * y, g=ca.DM(B))        # foreign symbol
    with pytest.raises(ShapeError):
        ControlAffineSystem(x=x, f=x[0], g=ca.DM(B))
    with pytest.raises(ShapeError):
        make_adp().simulate(x0=[1.0, 0.0, 0.0], W0=np.zeros(3), t_final=1.0, dt=0.1)
    with pytest.raises(ParameterError):
        make_adp().simulate(x0=[1.0, 0.0], W0=np.zeros(3), t_final=1.05, dt=0.1)
