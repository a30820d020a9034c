"""Bellman-error extrapolation, the ``diverged`` status and the excitation diagnostics.

Systems with a known optimal value, so that "learned" is measured against the truth:

* the Vamvoudakis-Lewis benchmark (nonlinear, V* = x1²/2 + x2², W* = (0.5, 0, 1));
* a linear 3-state system with W* from the Riccati equation (``engines.lqr.lqr``).

Every "reaches the target" test is paired with one in which the paper's law (18), or the plain
gradient gain, does *not* reach it on the same system in the same time, so a comparison can fail
in both directions.  Residuals are compared with an independent numpy evaluation.
"""

from dataclasses import replace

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
from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.adp_settings import DEFAULT_DIVERGENCE_BOUND, ADPSettings
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.excitation import ExcitationDiagnostics, excitation_diagnostics
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings, bellman_error_at_point
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.lqr import lqr

# Hurwitz, so that W0 = 0 (u = 0) is stabilizing and law (18) alone stays bounded.
A_LQ = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.5, -1.0, -2.0]])
B_LQ = np.array([[0.0], [0.0], [1.0]])
VL_W_STAR = np.array([0.5, 0.0, 1.0])


def quadratic_jacobian(xv):
    """∂Φ/∂x of the quadratic basis (x_i x_j, i <= j) at xv, numpy, shape (N, n)."""
    n = xv.size
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    J = np.zeros((len(pairs), n))
    for k, (i, j) in enumerate(pairs):
        J[k, i] += xv[j]
        J[k, j] += xv[i]
    return J


def linear_adp(A=A_LQ, Bm=B_LQ, Qm=None, Rm=None, **kw):
    n, m = Bm.shape
    x = ca.SX.sym("x", n)
    sys_ = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A), x), g=ca.DM(Bm))
    settings = ADPSettings(Q=np.eye(n) if Qm is None else Qm, R=np.eye(m) if Rm is None else Rm,
                           **kw)
    return OnlineADP(system=sys_, basis=quadratic_basis(n), settings=settings)


def vl_adp(**kw):
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    g = ca.vertcat(0, c)
    return OnlineADP(system=ControlAffineSystem(x=x, f=f, g=g), basis=quadratic_basis(2),
                     settings=ADPSettings(Q=np.eye(2), R=np.eye(1), **kw))


def rel_error(W, W_ref):
    return np.linalg.norm(W - W_ref, axis=-1) / np.linalg.norm(W_ref)


def stays_below_from(t, err, level):
    """First sample time after which err stays below level (None if it never does)."""
    above = np.nonzero(err >= level)[0]
    if above.size == 0:
        return float(t[0])
    return None if above[-1] + 1 >= t.size else float(t[above[-1] + 1])


# ------------------------------------------------------------------ the law itself
def numpy_point(A, A1, Bm, Qm, Rm, xi, W, wv):
    """ω_i, δ_i at xi for ẋ = (A + w A1) x + B u, independent of the engine."""
    Phi_x = quadratic_jacobian(xi)
    u = -0.5 * np.linalg.solve(Rm, Bm.T @ Phi_x.T @ W)
    om = Phi_x @ ((A + wv * A1) @ xi + Bm @ u)
    return om, om @ W + xi @ Qm @ xi + u @ Rm @ u


@pytest.fixture(scope="module")
def w_system():
    """3 states, 2 inputs, one exogenous signal w: ẋ = (A + w A1) x + B u."""
    rng = np.random.default_rng(7)
    A, A1 = rng.standard_normal((3, 3)), rng.standard_normal((3, 3))
    Bm = rng.standard_normal((3, 2))
    Qm, Rm = np.diag([1.0, 2.0, 3.0]), np.array([[2.0, 0.3], [0.3, 1.0]])
    x, w = ca.SX.sym("x", 3), ca.SX.sym("w")
    sys_ = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A) + w * ca.DM(A1), x), g=ca.DM(Bm), w=w)
    return dict(A=A, A1=A1, B=Bm, Q=Qm, R=Rm, system=sys_)


@pytest.mark.parametrize("gain", ["gauss_newton", "gradient"])
def test_extrapolation_rate_is_the_documented_law(w_system, gain):
    s = w_system
    ext = ExtrapolationSettings(region="ball", radius=0.7, centre=[0.1, 0.0, -0.2], n_points=8,
                                seed=3, points=[[0.5, -0.5, 0.2]],
                                offsets=[[0.3, 0, 0], [0, 0, -0.4]],
                                gain=gain, rate=1.7, normalization=0.6, regularization=1e-3)
    adp = OnlineADP(system=s["system"], basis=quadratic_basis(3),
                    settings=ADPSettings(Q=s["Q"], R=s["R"], alpha1=0.7, alpha2=0.3,
                                         extrapolation=ext))
    only = OnlineADP(system=s["system"], basis=quadratic_basis(3),
                     settings=ADPSettings(Q=s["Q"], R=s["R"], alpha1=0.7, alpha2=0.3,
                                          extrapolation=replace(ext, trajectory_term=False)))
    paper = OnlineADP(system=s["system"], basis=quadratic_basis(3),
                      settings=ADPSettings(Q=s["Q"], R=s["R"], alpha1=0.7, alpha2=0.3))
    rng = np.random.default_rng(8)
    xv, W, wv = rng.standard_normal(3), rng.standard_normal(6), 0.4
    pts = np.vstack([adp.extrapolation_points, xv + np.array(ext.offsets)])
    assert pts.shape == (8 + 1 + 2, 3)
    oms, des = zip(*(numpy_point(s["A"], s["A1"], s["B"], s["Q"], s["R"], p, W, wv) for p in pts))
    Om, De = np.array(oms).T, np.array(des)
    rho = 1 + 0.6 * np.sum(Om ** 2, axis=0)
    if gain == "gauss_newton":
        S = (Om / rho) @ Om.T
        expected = -1.7 * np.linalg.solve(S + 1e-3 * np.trace(S) / 6 * np.eye(6),
                                          (Om / rho) @ De)
    else:
        expected = -1.7 / pts.shape[0] * Om @ (De / rho ** 2)
    got = np.array(adp.extrapolation_rate(xv, W, wv)).ravel()
    # Cholesky in SX against LAPACK on a 6x6 SPD system: agreement to ~1e-13 relative; 1e-10
    # leaves margin and still catches any wrong term (they are O(1))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())
    np.testing.assert_allclose(np.array(only.weight_rate(xv, W, wv)).ravel(), got, rtol=1e-14)
    np.testing.assert_allclose(np.array(adp.weight_rate(xv, W, wv)).ravel(),
                               np.array(paper.weight_rate(xv, W, wv)).ravel() + got,
                               rtol=1e-12, atol=1e-12 * np.abs(got).max())
    info = np.array(adp.extrapolation_information(xv, W, wv))
    np.testing.assert_allclose(info, (Om / rho ** 2) @ Om.T, rtol=1e-12,
                               atol=1e-14 * np.abs(info).max())
    assert adp.weight_rate.name_in() == ["x", "W", "w"]
    assert adp.extrapolation_rate.name_out() == ["W_dot_ext"]
    assert adp.bellman_error.name_out() == ["sigma", "delta"]


def _instructions(f, *args):
    return ca.Function("count", list(args), f, {"cse": True}).n_instructions()


def test_fixed_point_bellman_error_folds_an_affine_drift(w_system):
    # f = (A + w A1) x / 3 is affine in w: at a fixed point it enters as f(x_i, 0) + f_w(x_i) w
    # (two numbers per state), not as the model's expression with x_i's constants in it
    s = w_system
    x, w = s["system"].x, s["system"].w
    sys3 = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(s["A"]) + w * ca.DM(s["A1"]), x) / 3.0,
                               g=ca.DM(s["B"]), w=w)
    adp = OnlineADP(system=sys3, basis=quadratic_basis(3),
                    settings=ADPSettings(Q=s["Q"], R=s["R"], extrapolation=ExtrapolationSettings(
                        n_points=4, radius=0.5)))
    W = ca.SX.sym("W", 6)
    xi = np.array([0.3, -0.2, 0.45])
    folded = bellman_error_at_point(adp.system, adp._bellman_error_f)(xi, W, w)
    plain = adp.bellman_error(ca.DM(xi), W, w)
    assert _instructions(folded, W, w) < _instructions(plain, W, w)
    f = ca.Function("f", [W, w], [*folded, *plain])
    rng = np.random.default_rng(4)
    for Wv, wv in zip(rng.standard_normal((5, 6)), rng.standard_normal(5)):
        om1, de1, om0, de0 = (np.array(v).ravel() for v in f(Wv, wv))
        # the same terms summed in another order: rounding only
        np.testing.assert_allclose(om1, om0, rtol=1e-13, atol=1e-13 * np.abs(om0).max())
        np.testing.assert_allclose(de1, de0, rtol=1e-13, atol=1e-13 * abs(de0[0]))


def test_extrapolation_rate_with_a_drift_not_affine_in_w(w_system):
    # ẋ = (A + w² A1) x + B u: not affine in w, so the points keep the model's expression;
    # the law is still the documented one (numpy, independent of the engine)
    s = w_system
    x, w = s["system"].x, s["system"].w
    sys2 = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(s["A"]) + w ** 2 * ca.DM(s["A1"]), x),
                               g=ca.DM(s["B"]), w=w)
    ext = ExtrapolationSettings(region="box", radius=0.6, n_points=8, seed=5, rate=1.3,
                                normalization=0.8, regularization=1e-4)
    adp = OnlineADP(system=sys2, basis=quadratic_basis(3),
                    settings=ADPSettings(Q=s["Q"], R=s["R"], extrapolation=ext))
    rng = np.random.default_rng(6)
    xv, W, wv = rng.standard_normal(3), rng.standard_normal(6), -0.7
    oms, des = zip(*(numpy_point(s["A"], s["A1"], s["B"], s["Q"], s["R"], p, W, wv ** 2)
                     for p in adp.extrapolation_points))
    Om, De = np.array(oms).T, np.array(des)
    rho = 1 + 0.8 * np.sum(Om ** 2, axis=0)
    S = (Om / rho) @ Om.T
    expected = -1.3 * np.linalg.solve(S + 1e-4 * np.trace(S) / 6 * np.eye(6), (Om / rho) @ De)
    got = np.array(adp.extrapolation_rate(xv, W, wv)).ravel()
    # as in test_extrapolation_rate_is_the_documented_law: SX Cholesky against LAPACK
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())


def test_omega_is_the_exact_jacobian_of_the_bellman_error():
    # u_i minimises the Hamiltonian, so dδ/dW = ω although ω and u depend on W (nonlinear
    # system, by CasADi AD; exact up to rounding)
    adp = vl_adp()
    x, W = ca.SX.sym("x", 2), ca.SX.sym("W", 3)
    sigma, delta = adp.bellman_error(x, W, ca.SX(0, 1))
    J = ca.Function("J", [x, W], [ca.jacobian(delta, W).T - sigma])
    rng = np.random.default_rng(10)
    for xv, Wv in zip(rng.standard_normal((5, 2)), rng.standard_normal((5, 3))):
        assert np.abs(np.array(J(xv, Wv))).max() < 1e-12 * (1 + np.abs(Wv).max()) ** 2


def test_gauss_newton_step_is_exact_at_the_ideal_weights_and_zero_for_zero_omega():
    P = lqr(A_LQ, B_LQ, np.eye(3), np.eye(1)).P
    adp = linear_adp(alpha2=0.0, extrapolation=ExtrapolationSettings())
    W_star = adp.basis.weights_from_matrix(P)
    # the Bellman error vanishes at W* at every state, so does the step (relative to the O(1)
    # step at W = 0); at the origin only (all ω_i = 0) the floor keeps the solve finite
    assert np.abs(np.array(adp.extrapolation_rate([0.3, -0.2, 0.1], W_star, []))).max() < 1e-12
    assert np.abs(np.array(adp.extrapolation_rate([0.3, -0.2, 0.1], 0 * W_star, []))).max() > 0.1
    origin = linear_adp(extrapolation=ExtrapolationSettings(region=None, points=np.zeros((3, 3))))
    assert np.array_equal(np.array(origin.extrapolation_rate([1.0, 0, 0], W_star, [])),
                          np.zeros((6, 1)))


def test_extrapolation_points_are_seeded_in_the_region_and_mirrored():
    box = ExtrapolationSettings(radius=0.5, centre=[1.0, -1.0], n_points=10, seed=4)
    pts = box.fixed_points(2)
    assert pts.shape == (10, 2)
    np.testing.assert_array_equal(pts, box.fixed_points(2))                 # deterministic
    assert np.abs(pts - [1.0, -1.0]).max() <= 0.5
    np.testing.assert_allclose(pts[:5] + pts[5:], 2 * np.array([[1.0, -1.0]] * 5), rtol=1e-15)
    other = ExtrapolationSettings(radius=0.5, centre=[1.0, -1.0], n_points=10, seed=5)
    assert np.abs(other.fixed_points(2) - pts).max() > 0.1                  # seed matters
    ball = ExtrapolationSettings(region="ball", radius=2.0, n_points=400, symmetric=False)
    r = np.linalg.norm(ball.fixed_points(3), axis=1)
    # uniform in the 3-ball: P(r <= R/2) = 1/8; 400 draws give 50 ± 7
    assert r.max() <= 2.0 and 25 < np.sum(r <= 1.0) < 75
    both = ExtrapolationSettings(n_points=4, points=[[9.0, 9.0]], offsets=[[0.1, 0.0]])
    adp = vl_adp(extrapolation=both)
    assert adp.extrapolation_points.shape == (5, 2) and adp.extrapolation_offsets.shape == (1, 2)
    np.testing.assert_array_equal(adp.extrapolation_points[-1], [9.0, 9.0])


# ------------------------------------------------------------------ learning: exact targets
def test_vamvoudakis_lewis_weights_within_0p1_percent_in_10_s():
    adp = vl_adp(alpha1=20.0, alpha2=0.0, extrapolation=ExtrapolationSettings())
    sim = adp.simulate(x0=[1.0, -1.0], W0=[1.0, 0.0, 1.0], t_final=10.0, dt=0.01)
    assert sim.ok
    err = rel_error(sim.W, VL_W_STAR)
    t01 = stays_below_from(sim.t, err, 1e-3)
    # the 0.1 % target, and the error really starts above it (0.45 at t = 0, > 1 % at 1 s)
    assert t01 is not None and t01 <= 10.0, err[-1]
    assert err[0] > 0.4 and err[100] > 1e-2
    # V* is in the basis, so the residual at 10 s is only the e^{-αt} decay (α = 2 1/s)
    assert err[-1] < 1e-6


def test_paper_law_alone_does_not_reach_the_vl_target_in_10_s():
    adp = vl_adp(alpha1=20.0, alpha2=0.0)
    sim = adp.simulate(x0=[1.0, -1.0], W0=[1.0, 0.0, 1.0], t_final=10.0, dt=0.01)
    assert sim.ok
    err = rel_error(sim.W, VL_W_STAR)
    assert stays_below_from(sim.t, err, 1e-3) is None and err[-1] > 0.1


@pytest.mark.parametrize("law", ["extrapolation", "paper"])
def test_linear_quadratic_riccati_weights(law):
    P = lqr(A_LQ, B_LQ, np.eye(3), np.eye(1)).P
    ext = ExtrapolationSettings() if law == "extrapolation" else None
    adp = linear_adp(alpha1=20.0, alpha2=0.0, extrapolation=ext)
    W_star = adp.basis.weights_from_matrix(P)
    sim = adp.simulate(x0=[1.0, 0.0, -1.0], W0=np.zeros(6), t_final=10.0, dt=0.01)
    assert sim.ok
    err = rel_error(sim.W, W_star)
    assert err[0] == pytest.approx(1.0)
    if law == "extrapolation":
        assert stays_below_from(sim.t, err, 1e-3) <= 10.0 and err[-1] < 1e-6
        np.testing.assert_allclose(adp.basis.matrix_from_weights(sim.W[-1]), P, rtol=1e-5)
    else:
        # same system, same time, same α1: without excitation (18) stalls far from W*
        assert err[-1] > 0.1


def test_gauss_newton_rate_does_not_vanish_near_the_origin_but_the_gradient_does():
    P = lqr(A_LQ, B_LQ, np.eye(3), np.eye(1)).P
    times = {}
    for gain in ("gauss_newton", "gradient"):
        for radius in (1.0, 1e-3):
            ext = ExtrapolationSettings(radius=radius, gain=gain, trajectory_term=False)
            adp = linear_adp(extrapolation=ext)
            W_star = adp.basis.weights_from_matrix(P)
            # x0 = 0 stays 0: a pure weight-ODE experiment over fixed points
            sim = adp.simulate(x0=np.zeros(3), W0=np.zeros(6), t_final=8.0, dt=0.01)
            err = rel_error(sim.W, W_star)
            times[gain, radius] = (stays_below_from(sim.t, err, 1e-3), err[-1])
    t_big, t_small = times["gauss_newton", 1.0][0], times["gauss_newton", 1e-3][0]
    # Gauss-Newton is scale invariant: the same settling time (to a few steps, the ρ_i weighting
    # differs) for points a thousand times closer to the origin
    assert t_big is not None and t_small is not None and abs(t_big - t_small) < 0.2
    # the plain gradient learns over the unit box, but its step scales like radius⁴ near 0
    assert times["gradient", 1e-3][1] > 0.99
    assert times["gradient", 1.0][1] < 0.9


# ------------------------------------------------------------------ diverged status
def random_unstable_problem(**kw):
    """A random 3-state linear-quadratic problem with alpha1 = 100 (law (18) diverges)."""
    rng = np.random.default_rng(2)
    A, Bm = rng.standard_normal((3, 3)), rng.standard_normal((3, 1))
    return linear_adp(A=A, Bm=Bm, alpha1=100.0, alpha2=0.0, **kw)


def test_random_problem_with_large_alpha1_ends_diverged_not_ok():
    sim = random_unstable_problem().simulate(x0=[1.0, 0.5, -0.5], W0=np.zeros(6), t_final=20.0,
                                             dt=0.01)
    assert sim.status == "diverged" and not sim.ok
    f = sim.failure
    assert f.cause == "diverged" and f.where == "adp.simulate" and f.time == sim.t[-1]
    assert np.abs(f.state).max() > DEFAULT_DIVERGENCE_BOUND
    np.testing.assert_array_equal(f.state, sim.x[-1])
    # the arrays stop at the first sample outside the bound; all before are inside
    assert np.abs(sim.x[:-1]).max() <= DEFAULT_DIVERGENCE_BOUND
    assert all(np.all(np.isfinite(a)) for a in (sim.x, sim.W, sim.u))
    with pytest.raises(NumericalFailure, match="diverged"):
        sim.raise_for_status()
    # a larger bound lets the same run go further before it is stopped
    later = random_unstable_problem(divergence_bound=1e20).simulate(
        x0=[1.0, 0.5, -0.5], W0=np.zeros(6), t_final=20.0, dt=0.01)
    assert later.status == "diverged" and later.failure.time > f.time + 1.0


def test_divergence_bound_is_sharp_in_both_directions():
    # a run whose largest value (a weight, on its way to W*) is reached after t = 0
    def make(**kw):
        return linear_adp(extrapolation=ExtrapolationSettings(), **kw)
    run = dict(x0=[0.1, 0.0, -0.1], W0=np.zeros(6), t_final=5.0, dt=0.01)
    sim = make().simulate(**run)
    size = np.maximum(np.abs(sim.x).max(axis=1), np.abs(sim.W).max(axis=1))
    peak = size.max()
    assert size[0] < 0.5 * peak
    assert make(divergence_bound=peak * (1 + 1e-12)).simulate(**run).ok
    cut = make(divergence_bound=0.9 * peak).simulate(**run)
    k = int(np.argmax(size > 0.9 * peak))
    assert cut.status == "diverged" and cut.failure.time == pytest.approx(sim.t[k])
    assert cut.t.size == k + 1
    with pytest.raises(ParameterError, match="x0"):
        make(divergence_bound=0.05).simulate(**run)


def test_non_finite_keeps_its_status_and_names_the_bound():
    # ẋ = x² + u escapes at t = 1 s: it leaves the bound (1e3 here) before turning non-finite
    x = ca.SX.sym("x", 1)
    adp = OnlineADP(system=ControlAffineSystem(x=x, f=x ** 2, g=ca.DM([[1.0]])),
                    basis=quadratic_basis(1),
                    settings=ADPSettings(Q=[[1.0]], R=[[1.0]], divergence_bound=1e3))
    sim = adp.simulate(x0=[1.0], W0=[0.0], t_final=3.0, dt=0.01)
    assert sim.status == "non_finite_state"
    assert "exceeded divergence_bound = 1000 first at" in str(sim.failure)


# ------------------------------------------------------------------ settings
@pytest.mark.parametrize("kw, err", [
    (dict(region="cube"), ParameterError),
    (dict(radius=0.0), ParameterError),
    (dict(n_points=0), ParameterError),
    (dict(n_points=5), ParameterError),                    # odd with mirror pairs
    (dict(n_points=2.5), ParameterError),
    (dict(seed=-1), ParameterError),
    (dict(symmetric=1), WMRTypeError),
    (dict(gain="rls"), ParameterError),
    (dict(rate=-1.0), ParameterError),
    (dict(normalization=-0.1), ParameterError),
    (dict(regularization=1e-15), ParameterError),
    (dict(regularization=0.0), ParameterError),
    (dict(trajectory_term="yes"), WMRTypeError),
    (dict(region=None), ParameterError),                   # no states at all
    (dict(points=[1.0, 2.0]), ShapeError),                 # not (P, n)
    (dict(points=[[np.nan, 0.0]]), WMRInputError),
    (dict(centre=[0.0, 0.0], offsets=[[0.1, 0.0, 0.0]]), ShapeError),   # n differs
])
def test_bad_extrapolation_settings(kw, err):
    with pytest.raises(err):
        ExtrapolationSettings(**kw)


def test_bad_settings_against_the_system():
    with pytest.raises(TypeError):
        ExtrapolationSettings("box")                       # keyword-only
    with pytest.raises(WMRTypeError):
        ADPSettings(Q=np.eye(2), R=np.eye(1), extrapolation={"region": "box"})
    for bound in (0.0, np.inf, None):
        with pytest.raises((ParameterError, WMRTypeError)):
            ADPSettings(Q=np.eye(2), R=np.eye(1), divergence_bound=bound)
    with pytest.raises(ShapeError, match="points"):
        vl_adp(extrapolation=ExtrapolationSettings(points=[[0.1, 0.2, 0.3]]))   # n = 2 system
    with pytest.raises(ShapeError, match="centre"):
        vl_adp(extrapolation=ExtrapolationSettings(centre=[0.0, 0.0, 0.0]))
    assert ADPSettings(Q=np.eye(2), R=np.eye(1)).extrapolation is None       # off by default
    assert vl_adp().extrapolation_rate is None and vl_adp().extrapolation_information is None


def test_law_markdown_names_the_active_law():
    paper = vl_adp().law_markdown
    assert "(18)" in paper and "extrapolation" not in paper and "$$" in paper
    gn = vl_adp(extrapolation=ExtrapolationSettings(offsets=[[0.1, 0.0]])).law_markdown
    assert "Gauss–Newton" in gn and "P = 41 states" in gn and "following the state" in gn
    assert "(18)" in gn
    alone = vl_adp(extrapolation=ExtrapolationSettings(gain="gradient", trajectory_term=False))
    assert "gradient" in alone.law_markdown and "(18)" not in alone.law_markdown


# ------------------------------------------------------------------ diagnostics
def test_diagnostics_match_a_per_sample_evaluation(w_system):
    s = w_system
    adp = OnlineADP(system=s["system"], basis=quadratic_basis(3),
                    settings=ADPSettings(Q=s["Q"], R=s["R"],
                                         extrapolation=ExtrapolationSettings(n_points=20)))
    rng = np.random.default_rng(9)
    K = 7
    t = np.cumsum(rng.uniform(0.05, 0.2, K)) - 0.05
    x, W, w = rng.standard_normal((K, 3)), rng.standard_normal((K, 6)), rng.standard_normal((K, 1))
    W_ref = rng.standard_normal(6)
    d = excitation_diagnostics(adp, t=t, x=x, W=W, w=w, W_ref=W_ref)
    assert isinstance(d, ExcitationDiagnostics)
    sig = [numpy_point(s["A"], s["A1"], s["B"], s["Q"], s["R"], x[k], W[k], w[k, 0])[0]
           for k in range(K)]
    Ms = [np.outer(v, v) / (1 + v @ v) ** 2 for v in sig]
    I_end = sum(0.5 * (Ms[k] + Ms[k + 1]) * (t[k + 1] - t[k]) for k in range(K - 1))
    # eigenvalues of a 6x6 symmetric matrix: ~1e-15 relative to its norm; 1e-10 leaves margin
    assert d.trajectory_min_eig[-1] == pytest.approx(np.linalg.eigvalsh(I_end)[0],
                                                     abs=1e-10 * np.abs(I_end).max())
    assert d.trajectory_min_eig[0] == 0.0
    k = 4
    Om = np.array([numpy_point(s["A"], s["A1"], s["B"], s["Q"], s["R"], p, W[k], w[k, 0])[0]
                   for p in adp.extrapolation_points]).T
    rho = 1 + np.sum(Om ** 2, axis=0)
    Me = (Om / rho ** 2) @ Om.T
    assert d.extrapolation_min_eig[k] == pytest.approx(np.linalg.eigvalsh(Me)[0],
                                                       abs=1e-10 * np.abs(Me).max())
    np.testing.assert_allclose(d.weight_error, rel_error(W, W_ref), rtol=1e-14)
    assert set(d.arrays()) == {"t", "trajectory_min_eig", "extrapolation_min_eig", "weight_error"}
    with pytest.raises(ValueError):
        d.weight_error[0] = 1.0                            # read-only


def test_rank_condition_general_position_versus_degenerate_points():
    P = lqr(A_LQ, B_LQ, np.eye(3), np.eye(1)).P
    W_star = quadratic_basis(3).weights_from_matrix(P)
    xs, Ws = np.zeros((3, 3)), np.vstack([np.zeros(6), W_star, 2 * W_star])
    good = linear_adp(extrapolation=ExtrapolationSettings())
    lam = excitation_diagnostics(good, t=[0.0, 1.0, 2.0], x=xs, W=Ws).extrapolation_min_eig
    info = np.array(good.extrapolation_information(np.zeros(3), W_star, []))
    # points in general position: well away from 0 relative to the largest eigenvalue
    assert lam.min() > 1e-6 * np.linalg.eigvalsh(info)[-1]
    # points on one line through the origin: for a linear system and a quadratic basis all ω_i
    # are parallel (ω(s v) = s² ω(v)), rank 1, λ_min = 0 up to rounding
    line = np.outer(np.linspace(-1, 1, 9), [1.0, -2.0, 0.5])
    bad = linear_adp(extrapolation=ExtrapolationSettings(region=None, points=line))
    lam_bad = excitation_diagnostics(bad, t=[0.0, 1.0, 2.0], x=xs, W=Ws).extrapolation_min_eig
    info_bad = np.array(bad.extrapolation_information(np.zeros(3), W_star, []))
    assert lam_bad.max() < 1e-12 * np.linalg.eigvalsh(info_bad)[-1]


def test_trajectory_information_stalls_without_excitation():
    """Law (18) on the LQ system: the information along the trajectory stops growing as x → 0,
    probing keeps it growing (the diagnostic shows why the paper's critic stops learning)."""
    kw = dict(alpha1=20.0, alpha2=0.0)
    probe = dict(probe_amplitude=2.0, probe_frequencies=(1.0, 2.3, 3.7, 5.1), probe_t_end=20.0)
    lam = {}
    for name, extra in (("plain", {}), ("probing", probe)):
        adp = linear_adp(**kw, **extra)
        sim = adp.simulate(x0=[1.0, 0.0, -1.0], W0=np.zeros(6), t_final=10.0, dt=0.02)
        d = excitation_diagnostics(adp, t=sim.t, x=sim.x, W=sim.W)
        assert d.extrapolation_min_eig is None and d.weight_error is None
        lam[name] = d.trajectory_min_eig[[250, 500]]          # t = 5 s, 10 s
    assert lam["plain"][1] < 1.01 * lam["plain"][0]
    assert lam["probing"][1] > 1.5 * lam["probing"][0]


def test_bad_diagnostics_input():
    adp = linear_adp()
    with pytest.raises(ShapeError):
        excitation_diagnostics(adp, t=[0.0, 1.0], x=np.zeros((2, 2)), W=np.zeros((2, 6)))
    with pytest.raises(WMRInputError):
        excitation_diagnostics(adp, t=[1.0, 0.0], x=np.zeros((2, 3)), W=np.zeros((2, 6)))
    with pytest.raises(WMRInputError):
        excitation_diagnostics(adp, t=[0.0, 1.0], x=np.zeros((2, 3)), W=np.zeros((2, 6)),
                               W_ref=np.zeros(6))
    with pytest.raises(WMRTypeError):
        excitation_diagnostics("adp", t=[0.0], x=np.zeros((1, 3)), W=np.zeros((1, 6)))
