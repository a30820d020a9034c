"""Affordable online refinement: the normalised least-mean-squares gain and the critic step.

* ``gain = "nlms"`` is −α b / tr S (checked against an independent numpy evaluation); its
  fastest direction converges at α whatever the scale of the points, so it learns over points
  a thousand times closer to the origin as it does over the unit box, where the plain gradient
  gain stalls (the pair: the same set-up with ``"gradient"`` does not learn);
* ``OnlineADP.critic_step`` is one explicit Euler step of the full law (clipped to the weight
  bound), the multi-rate critic's update; with the nlms gain it is stable for α h < 2 and
  unstable above (single point: the step is a Kaczmarz projection, δ ← (1 − α h) δ).

Systems with a known optimal value (the Riccati weights of a linear system), so that "learned"
is measured against the truth.
"""

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import ParameterError
from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.adp_settings import ADPSettings
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings
from wmr_symbolic.engines.lqr import lqr

# Hurwitz, so that W0 = 0 (u = 0) is stabilizing.
A_LQ = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.5, -1.0, -2.0]])
B_LQ = np.array([[0.0], [0.0], [1.0]])


def quadratic_jacobian(xv):
    """∂Φ/∂x of the quadratic basis (x_i x_j, i <= j) at xv, numpy, shape (N, n)."""
    n = xv.size
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    J = np.zeros((len(pairs), n))
    for k, (i, j) in enumerate(pairs):
        J[k, i] += xv[j]
        J[k, j] += xv[i]
    return J


def linear_adp(**kw):
    n, m = B_LQ.shape
    x = ca.SX.sym("x", n)
    sys_ = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A_LQ), x), g=ca.DM(B_LQ))
    return OnlineADP(system=sys_, basis=quadratic_basis(n),
                     settings=ADPSettings(Q=np.eye(n), R=np.eye(m), **kw))


def riccati_weights(adp):
    return adp.basis.weights_from_matrix(lqr(A_LQ, B_LQ, np.eye(3), np.eye(1)).P)


def rel_error(W, W_ref):
    return np.linalg.norm(W - W_ref, axis=-1) / np.linalg.norm(W_ref)


def test_nlms_rate_is_the_documented_law():
    rng = np.random.default_rng(7)
    A, A1 = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
    Bm = rng.standard_normal((3, 2))
    Qm, Rm = np.diag([1.0, 2.0, 3.0]), np.array([[2.0, 0.3], [0.3, 1.0]])
    x, w = ca.SX.sym("x", 3), ca.SX.sym("w")
    sys_ = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A) + w * ca.DM(A1), x), g=ca.DM(Bm), w=w)
    ext = ExtrapolationSettings(region="ball", radius=0.7, centre=[0.1, 0.0, -0.2], n_points=8,
                                seed=3, offsets=[[0.3, 0, 0], [0, 0, -0.4]], gain="nlms",
                                rate=1.7, normalization=0.6, trajectory_term=False)
    adp = OnlineADP(system=sys_, basis=quadratic_basis(3),
                    settings=ADPSettings(Q=Qm, R=Rm, extrapolation=ext))
    xv, W, wv = rng.standard_normal(3), rng.standard_normal(6), 0.4
    pts = np.vstack([adp.extrapolation_points, xv + np.array(ext.offsets)])
    oms, des = [], []
    for p in pts:                                  # independent of the engine
        Phi_x = quadratic_jacobian(p)
        u = -0.5 * np.linalg.solve(Rm, Bm.T @ Phi_x.T @ W)
        om = Phi_x @ ((A + wv * A1) @ p + Bm @ u)
        oms.append(om)
        des.append(om @ W + p @ Qm @ p + u @ Rm @ u)
    Om, De = np.array(oms).T, np.array(des)
    rho = 1 + 0.6 * np.sum(Om ** 2, axis=0)
    expected = -1.7 * ((Om / rho) @ De) / np.sum(np.sum(Om ** 2, axis=0) / rho)
    got = np.array(adp.extrapolation_rate(xv, W, wv)).ravel()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_allclose(np.array(adp.weight_rate(xv, W, wv)).ravel(), got, rtol=1e-14)
    assert "least-mean-squares" in adp.law_markdown
    # all ω_i = 0 (every point at the origin of a system with f(0) = 0): a zero step, no 0/0
    zero = OnlineADP(system=sys_, basis=quadratic_basis(3), settings=ADPSettings(
        Q=Qm, R=Rm, extrapolation=ExtrapolationSettings(region=None, points=[[0.0, 0.0, 0.0]],
                                                        gain="nlms", trajectory_term=False)))
    assert np.array_equal(np.array(zero.extrapolation_rate(xv, W, wv)).ravel(), np.zeros(6))


def test_nlms_learns_near_the_origin_where_the_gradient_stalls():
    errs = {}
    for gain in ("nlms", "gradient"):
        for radius in (1.0, 1e-3):
            # α = 200: the slowest direction of S/tr S here is 0.0056, i.e. 1.1 1/s
            # (ν = 0 for nlms: exactly scale invariant; the gradient with its own ν = 1, without
            # which it is unstable at this rate)
            ext = ExtrapolationSettings(radius=radius, gain=gain, rate=200.0,
                                        normalization=0.0 if gain == "nlms" else 1.0,
                                        trajectory_term=False)
            adp = linear_adp(extrapolation=ext)
            # x0 = 0 stays 0: a pure weight-ODE experiment over the fixed points
            sim = adp.simulate(x0=np.zeros(3), W0=np.zeros(6), t_final=10.0, dt=0.01)
            assert sim.ok
            errs[gain, radius] = rel_error(sim.W, riccati_weights(adp))
    for radius in (1.0, 1e-3):
        assert errs["nlms", radius][0] == pytest.approx(1.0)
        assert errs["nlms", radius][-1] < 1e-4
    # ν = 0 and a linear system: S scales like radius⁴ and so does b, the nlms law not at all
    np.testing.assert_allclose(errs["nlms", 1e-3], errs["nlms", 1.0], rtol=1e-6, atol=1e-12)
    # the same rate with the plain gradient: learns over the unit box, not near the origin
    assert errs["gradient", 1.0][-1] < 0.5
    assert errs["gradient", 1e-3][-1] > 0.99


def test_critic_step_is_one_euler_step_of_the_law():
    ext = ExtrapolationSettings(radius=0.5, n_points=10, gain="nlms", rate=3.0)
    adp = linear_adp(extrapolation=ext)
    rng = np.random.default_rng(2)
    xv, W = rng.standard_normal(3), rng.standard_normal(6)
    W_dot = np.array(adp.weight_rate(xv, W, [])).ravel()
    for h in (1e-3, 0.05):
        np.testing.assert_allclose(np.array(adp.critic_step(xv, W, [], h)).ravel(),
                                   W + h * W_dot, rtol=1e-15, atol=1e-15)
    assert adp.critic_step.name_in() == ["x", "W", "w", "h"]
    assert adp.critic_step.name_out() == ["W_next"]
    # with a weight bound the step is clipped to the box, as the RK4 step is
    bounded = linear_adp(extrapolation=ext, weight_bound=1.0)
    W_in = np.clip(W, -1.0, 1.0)
    step = np.array(bounded.critic_step(xv, W_in, [], 10.0)).ravel()
    assert np.abs(step).max() == 1.0
    free = np.array(linear_adp(extrapolation=ext).critic_step(xv, W_in, [], 10.0)).ravel()
    assert np.abs(free).max() > 1.0


@pytest.mark.parametrize("alpha_h, converges", [(1.5, True), (2.5, False)])
def test_nlms_critic_step_is_stable_below_alpha_h_two(alpha_h, converges):
    # one point: S = ω ωᵀ has tr S = λ_max, so δ ← (1 − α h) δ to first order
    ext = ExtrapolationSettings(region=None, points=[[0.4, -0.3, 0.2]], gain="nlms", rate=10.0,
                                normalization=0.0, trajectory_term=False)
    adp = linear_adp(extrapolation=ext)
    h = alpha_h / ext.rate
    W = riccati_weights(adp) * (1 + 1e-6 * np.arange(1, 7))
    x0 = np.zeros(3)
    delta0 = abs(float(adp.bellman_error(ext.points[0], W, [])[1]))
    assert delta0 > 0
    for _ in range(20):
        W = np.array(adp.critic_step(x0, W, [], h)).ravel()
    delta = abs(float(adp.bellman_error(ext.points[0], W, [])[1]))
    if converges:
        assert delta < 1e-6 * delta0            # 0.5**20 ≈ 1e-6
    else:
        assert delta > 1e3 * delta0             # 1.5**20 ≈ 3e3


def test_nlms_is_a_known_gain():
    with pytest.raises(ParameterError, match="gain"):
        ExtrapolationSettings(gain="rls")


def test_looped_export_form_of_the_nlms_gain_equals_the_sx_rate():
    from wmr_symbolic.engines.extrapolation import looped_extrapolation_rate
    ext = ExtrapolationSettings(radius=0.5, n_points=10, gain="nlms", rate=3.0,
                                normalization=0.7, trajectory_term=False)
    adp = linear_adp(extrapolation=ext)
    F = looped_extrapolation_rate(ext, system=adp.system, bellman_error_f=adp.bellman_error_f)
    grad = linear_adp(extrapolation=ExtrapolationSettings(
        radius=0.5, n_points=10, gain="gradient", rate=3.0, normalization=0.7,
        trajectory_term=False))
    rng = np.random.default_rng(5)
    for _ in range(10):
        xv, W = rng.standard_normal(3), rng.standard_normal(6)
        sx = np.array(adp.extrapolation_rate(xv, W, [])).ravel()
        np.testing.assert_allclose(np.array(F(xv, W, [])).ravel(), sx, rtol=1e-12,
                                   atol=1e-13 * np.abs(sx).max())
        # not the gradient law under another name
        assert not np.allclose(np.array(grad.extrapolation_rate(xv, W, [])).ravel(), sx)
