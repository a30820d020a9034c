"""Offline critic design by least-squares policy iteration, on systems with known answers.

* the Vamvoudakis-Lewis benchmark (nonlinear, V* = x1²/2 + x2², W* = (0.5, 0, 1));
* seeded random linear-quadratic systems, where the iteration is Kleinman's and W* are the
  Riccati weights (``engines.lqr.lqr``), also inside a richer polynomial basis;
* the failure statuses (destabilising start, too few points, no convergence in the allowed
  iterations, a model that is not finite), each paired with a run that succeeds, so that every
  status check can fail both ways.
"""

import json
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from wmr_symbolic.core.errors import NumericalFailure, ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.engines.basis import polynomial_basis, quadratic_basis
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.critic_design import (
    STATUSES,
    CriticDesigner,
    CriticDesignSettings,
)
from wmr_symbolic.engines.lqr import is_stabilizable, lqr

VL_W_STAR = np.array([0.5, 0.0, 1.0])
# policy u = -(cos 2x1 + 2)(0.25 x1 + 2 x2): stabilising, not optimal (W* gives -(c) x2)
VL_W0 = np.array([1.0, 0.5, 2.0])


def vl_designer(basis=None):
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    system = ControlAffineSystem(x=x, f=f, g=ca.vertcat(0, c))
    return CriticDesigner(system=system, basis=basis or quadratic_basis(2), Q=np.eye(2),
                          R=np.eye(1))


def random_lq(seed, n, m):
    """A seeded stabilisable (A, B) with an unstable A, and a stabilising, non-optimal gain."""
    rng = np.random.default_rng(seed)
    while True:
        A, B = rng.standard_normal((n, n)), rng.standard_normal((n, m))
        if np.linalg.eigvals(A).real.max() > 0.1 and is_stabilizable(A, B):
            break
    K0 = lqr(A, B, 10 * np.eye(n), 0.1 * np.eye(m)).K     # another LQR: stabilising
    return A, B, K0


def lq_designer(A, B, basis):
    x = ca.SX.sym("x", A.shape[0])
    system = ControlAffineSystem(x=x, f=ca.mtimes(ca.DM(A), x), g=ca.DM(B))
    return CriticDesigner(system=system, basis=basis, Q=np.eye(A.shape[0]), R=np.eye(B.shape[1]))


def gain_policy(K):
    x = ca.SX.sym("x", K.shape[1])
    return ca.Function("gain", [x], [-ca.mtimes(ca.DM(K), x)], ["x"], ["u"])


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - b) / np.linalg.norm(b))


# ---------------------------------------------------------------------------------------------
# Vamvoudakis-Lewis: W* exact
# ---------------------------------------------------------------------------------------------
def test_vl_reaches_the_exact_weights_and_a_zero_hjb_residual_on_held_out_states():
    res = vl_designer().design(settings=CriticDesignSettings(), W0=VL_W0)
    assert res.status == "converged" and res.converged, res.message
    assert rel(VL_W0, VL_W_STAR) > 0.5 and len(res.iterations) >= 4    # the iteration did work
    assert rel(res.W, VL_W_STAR) < 1e-6
    assert res.labels == ("x1^2", "x1*x2", "x2^2")
    h = res.hjb_held_out
    assert h.count == 200 and h.median_rel < 1e-9 and h.p95_rel < 1e-8 and h.max_abs < 1e-8
    # the held-out states are not the fitting points, and both are recorded
    assert res.points.shape == (18, 2) and res.held_out.shape == (200, 2)
    assert not np.isin(res.held_out[:, 0], res.points[:, 0]).any()
    # the start's HJB residual is not small: the test can fail
    start = vl_designer().hjb_summary(W=VL_W0, states=res.held_out)
    assert start.median_rel > 1e-2
    out = json.loads(json.dumps(res.to_json(), allow_nan=False))
    assert out["status"] == "converged" and out["hjb_held_out"]["median_rel"] < 1e-9
    assert out["points"] == {"source": "region", "region": "box", "seed": 0, "symmetric": False,
                             "held_out_source": "region", "held_out_seed": 1, "count": 18,
                             "held_out": 200}
    assert len(out["iterations"]) == len(res.iterations)
    assert out["iterations"][-1]["weight_change"] <= 1e-9 < out["iterations"][0]["weight_change"]
    assert out["settings"]["points_per_weight"] == 6.0


def test_vl_with_a_richer_basis_has_zero_weights_beyond_the_value_function():
    basis = polynomial_basis(2, (2, 3, 4))
    W0 = np.zeros(basis.size)
    W0[:3] = VL_W0
    res = vl_designer(basis).design(settings=CriticDesignSettings(), W0=W0)
    assert res.converged, res.message
    assert rel(res.W[:3], VL_W_STAR) < 1e-6 and np.abs(res.W[3:]).max() < 1e-6


def test_vl_frozen_policy_is_the_optimal_feedback():
    d = vl_designer()
    res = d.design(settings=CriticDesignSettings(), W0=VL_W0).raise_for_status()
    pol = d.frozen_policy(res.W)
    assert pol.name_in() == ["x"] and pol.name_out() == ["u_r"]
    for xv in ([0.3, -0.7], [-1.0, 0.4]):
        u_star = -(np.cos(2 * xv[0]) + 2) * xv[1]
        assert float(pol(xv)) == pytest.approx(u_star, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# linear-quadratic systems: Kleinman's iteration, the Riccati weights
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed, n, m", [(0, 3, 1), (1, 4, 2), (2, 4, 1), (3, 5, 2)])
def test_random_lq_quadratic_basis_reaches_the_riccati_weights(seed, n, m):
    A, B, K0 = random_lq(seed, n, m)
    basis = quadratic_basis(n)
    d = lq_designer(A, B, basis)
    res = d.design(settings=CriticDesignSettings(), policy=gain_policy(K0))
    assert res.converged, res.message
    W_ric = basis.weights_from_matrix(lqr(A, B, np.eye(n), np.eye(m)).P)
    assert rel(res.W, W_ric) < 1e-8
    assert len(res.iterations) <= 12                      # quadratic convergence
    assert res.iterations[0].weight_change is None        # started from a policy function
    # the first evaluation is the Lyapunov solution of the initial gain (exact, not fitted)
    Acl = A - B @ K0
    P0 = scipy.linalg.solve_continuous_lyapunov(Acl.T, -(np.eye(n) + K0.T @ K0))
    first = d.design(settings=CriticDesignSettings(max_iterations=1), policy=gain_policy(K0))
    assert first.status == "max_iterations"
    assert rel(first.W, basis.weights_from_matrix(P0)) < 1e-9
    assert rel(first.W, W_ric) > 1e-3
    assert res.residual < 1e-10 and 1 <= res.condition_number < 1e8


def test_random_lq_richer_basis_gives_riccati_on_the_quadratic_part_and_zero_elsewhere():
    A, B, K0 = random_lq(4, 3, 1)
    basis = polynomial_basis(3, (2, 3, 4))                # 6 + 10 + 15 weights
    res = lq_designer(A, B, basis).design(settings=CriticDesignSettings(),
                                          policy=gain_policy(K0))
    assert res.converged, res.message
    W_ric = basis.weights_from_matrix(lqr(A, B, np.eye(3), np.eye(1)).P)
    quad = np.array([len(mono) == 2 for mono in basis.monomials])
    assert rel(res.W[quad], W_ric[quad]) < 1e-8
    assert np.abs(res.W[~quad]).max() < 1e-8 * np.linalg.norm(W_ric)
    assert res.hjb_held_out.median_rel < 1e-9


# ---------------------------------------------------------------------------------------------
# failure statuses, each beside a run that succeeds
# ---------------------------------------------------------------------------------------------
def test_a_destabilising_initial_policy_is_reported():
    d = vl_designer()
    ok = d.design(settings=CriticDesignSettings(), W0=VL_W0)
    bad = d.design(settings=CriticDesignSettings(), W0=[0.5, 0.0, -1.0])   # u = +c x2
    assert ok.status == "converged"
    assert bad.status == "unstable_policy" and len(bad.iterations) == 1
    assert bad.iterations[0].nonpositive_values > 0 and "not positive" in bad.message
    with pytest.raises(NumericalFailure) as exc:
        bad.raise_for_status()
    assert exc.value.cause == "unstable_policy" and exc.value.where == "critic_design"
    # linear: positive feedback with the LQR gain
    A, B, K0 = random_lq(1, 4, 2)
    d = lq_designer(A, B, quadratic_basis(4))
    assert d.design(settings=CriticDesignSettings(), policy=gain_policy(K0)).converged
    bad = d.design(settings=CriticDesignSettings(), policy=gain_policy(-K0))
    assert bad.status == "unstable_policy" and bad.iterations[0].iteration == 1


def test_too_few_points_are_reported_as_rank_deficient():
    A, B, K0 = random_lq(0, 3, 1)
    d = lq_designer(A, B, quadratic_basis(3))              # N = 6
    pol = gain_policy(K0)
    few = d.design(settings=CriticDesignSettings(points_per_weight=0.5), policy=pol)
    assert few.status == "rank_deficient" and few.W is None
    assert few.points.shape[0] == 3 and few.iterations[0].rank == 3
    assert few.condition_number == np.inf and few.to_json()["condition_number"] is None
    # mirror pairs give a linear system the same row twice: 6 points, rank 3
    pairs = d.design(settings=CriticDesignSettings(points_per_weight=1, symmetric=True),
                     policy=pol)
    assert pairs.status == "rank_deficient" and pairs.iterations[0].rank == 3
    assert d.design(settings=CriticDesignSettings(points_per_weight=1), policy=pol).converged


def test_no_convergence_within_max_iterations_is_reported():
    d = vl_designer()
    short = d.design(settings=CriticDesignSettings(max_iterations=2), W0=VL_W0)
    assert short.status == "max_iterations" and len(short.iterations) == 2
    assert short.W is not None and "after 2 evaluations" in short.message
    assert d.design(settings=CriticDesignSettings(max_iterations=20), W0=VL_W0).converged


def test_a_model_that_is_not_finite_at_a_point_is_reported():
    x = ca.SX.sym("x", 2)
    # ẋ2 = -x2 (|x1|/x1)²: -x2 except at x1 = 0, where it is 0/0
    system = ControlAffineSystem(x=x, f=ca.vertcat(-x[0], -x[1] * (ca.fabs(x[0]) / x[0]) ** 2),
                                 g=ca.vertcat(0, 1))
    d = CriticDesigner(system=system, basis=quadratic_basis(2), Q=np.eye(2), R=np.eye(1))
    s = CriticDesignSettings(held_out=0)
    pts = np.array([[1.0, 0.5], [0.5, -1.0], [-0.7, 0.2], [0.3, 0.9]])
    assert d.design(settings=s, W0=[1, 0, 1], points=pts).converged
    bad = d.design(settings=s, W0=[1, 0, 1], points=np.vstack([pts, [0.0, 1.0]]))
    assert bad.status == "non_finite" and bad.iterations == () and bad.hjb_points is None


# ---------------------------------------------------------------------------------------------
# points and the exogenous signal
# ---------------------------------------------------------------------------------------------
def w_system():
    """ẋ = (A + w J) x + B u with a skew J: the signal w enters the drift (like ω in the WMR)."""
    x, w = ca.SX.sym("x", 2), ca.SX.sym("w")
    A = np.array([[0.2, 1.0], [-1.0, -0.5]])
    J = np.array([[0.0, 1.0], [-1.0, 0.0]])
    f = ca.mtimes(ca.DM(A), x) + w * ca.mtimes(ca.DM(J), x)
    system = ControlAffineSystem(x=x, f=f, g=ca.DM([[0.0], [1.0]]), w=w, w_name="omega")
    return CriticDesigner(system=system, basis=quadratic_basis(2), Q=np.eye(2), R=np.eye(1)), A, J


def test_an_exogenous_signal_per_point_and_held_out_given_points():
    d, A, J = w_system()
    B = np.array([[0.0], [1.0]])
    s = CriticDesignSettings(held_out=30)
    W0 = quadratic_basis(2).weights_from_matrix(lqr(A, B, np.eye(2), np.eye(1)).P)
    pts = np.random.default_rng(5).uniform(-1, 1, (100, 2))
    const = d.design(settings=s, W0=W0, points=pts, w=[0.4])
    per_point = d.design(settings=s, W0=W0, points=pts, w=np.full((100, 1), 0.4))
    assert const.converged and per_point.converged
    np.testing.assert_allclose(per_point.W, const.W, rtol=1e-12)
    # a signal per point with no held-out states: nothing to tile over the empty held-out set
    none_out = d.design(settings=CriticDesignSettings(held_out=0), W0=W0, points=pts,
                        w=np.full((100, 1), 0.4))
    assert none_out.converged and none_out.held_out.shape == (0, 2)
    W_ric = quadratic_basis(2).weights_from_matrix(lqr(A + 0.4 * J, B, np.eye(2), np.eye(1)).P)
    assert rel(const.W, W_ric) < 1e-8
    assert rel(W0, W_ric) > 1e-2                          # the signal matters
    # 30 of the given points are held out of the fit, chosen with held_out_seed
    assert const.points.shape == (70, 2) and const.held_out.shape == (30, 2)
    together = np.vstack([const.points, const.held_out])
    assert sorted(map(tuple, together)) == sorted(map(tuple, pts))
    assert const.to_json()["points"]["held_out_source"] == "given points"
    pol = d.frozen_policy(const.W)
    assert pol.name_in() == ["x", "omega"] and pol.name_out() == ["u_r"]
    with pytest.raises(ParameterError, match="omega"):
        d.design(settings=s, W0=W0, points=pts)           # a signal is required
    with pytest.raises(ShapeError, match="held_out_w"):  # per point, no signal for held-out
        d.design(settings=s, W0=W0, points=pts, w=np.full((100, 1), 0.4),
                 held_out_points=pts[:5])


def test_settings_and_inputs_are_checked():
    assert STATUSES == ("converged", "max_iterations", "rank_deficient", "unstable_policy",
                        "non_finite")
    for kw in ({"region": "disc"}, {"radius": 0.0}, {"points_per_weight": 0},
               {"tolerance": 1.0}, {"rank_tolerance": 0.0}, {"max_iterations": 0},
               {"held_out": -1}, {"seed": 1.5}):
        with pytest.raises(ParameterError):
            CriticDesignSettings(**kw)
    with pytest.raises(WMRTypeError):
        CriticDesignSettings(symmetric=1)
    assert CriticDesignSettings(symmetric=True).n_points(3) == 18
    assert CriticDesignSettings(points_per_weight=0.5, symmetric=True).n_points(3) == 2
    d = vl_designer()
    with pytest.raises(ParameterError, match="exactly one"):
        d.design(settings=CriticDesignSettings(), W0=VL_W0, policy=gain_policy(np.ones((1, 2))))
    with pytest.raises(ParameterError, match="exactly one"):
        d.design(settings=CriticDesignSettings())
    with pytest.raises(ShapeError, match="centre"):
        d.design(settings=CriticDesignSettings(centre=[0.0, 0.0, 0.0]), W0=VL_W0)
    with pytest.raises(ShapeError, match="policy"):
        d.design(settings=CriticDesignSettings(), policy=gain_policy(np.ones((1, 3))))
    with pytest.raises(WMRTypeError):
        d.design(settings={"tolerance": 1e-9}, W0=VL_W0)


# ---------------------------------------------------------------------------------------------
# row weights: the relative HJB residual in the regression
# ---------------------------------------------------------------------------------------------
def test_relative_row_weights_reach_the_exact_weights_of_vl():
    """Where the basis represents the value function the residual is 0 at every point, so the
    weighting does not move the fixed point: W* to 1e-6 (it changes the regression, seen in
    its condition number)."""
    d = vl_designer()
    res = d.design(settings=CriticDesignSettings(row_weights="relative"), W0=VL_W0)
    plain = d.design(settings=CriticDesignSettings(), W0=VL_W0)
    assert res.converged and plain.converged, res.message
    assert rel(res.W, VL_W_STAR) < 1e-6 and res.hjb_held_out.median_rel < 1e-9
    assert abs(res.iterations[0].condition_number / plain.iterations[0].condition_number
               - 1) > 1e-3
    assert res.to_json()["settings"]["row_weights"] == "relative"
    assert plain.to_json()["settings"]["row_weights"] == "none"


@pytest.mark.parametrize("seed, n, m", [(0, 3, 1), (3, 5, 2)])
def test_relative_row_weights_reach_the_riccati_weights(seed, n, m):
    A, B, K0 = random_lq(seed, n, m)
    basis = polynomial_basis(n, (2, 3))
    res = lq_designer(A, B, basis).design(settings=CriticDesignSettings(row_weights="relative"),
                                          policy=gain_policy(K0))
    assert res.converged, res.message
    W_ric = basis.weights_from_matrix(lqr(A, B, np.eye(n), np.eye(m)).P)
    assert rel(res.W, W_ric) < 1e-8


def test_relative_row_weights_minimise_the_relative_residual():
    """A basis that cannot represent the value function (VL with Q = diag(1, 3)): one policy
    evaluation from the same policy gives two different W, each the least-squares optimum of
    its own measure of the residual at the fitting points."""
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    d = CriticDesigner(system=ControlAffineSystem(x=x, f=f, g=ca.vertcat(0, c)),
                       basis=quadratic_basis(2), Q=np.diag([1.0, 3.0]), R=np.eye(1))
    one = {rw: d.design(settings=CriticDesignSettings(row_weights=rw, max_iterations=1,
                                                      radius=2.0), W0=VL_W0)
           for rw in ("none", "relative")}
    X = one["none"].points
    np.testing.assert_array_equal(one["relative"].points, X)
    data = d._data(X, np.zeros((X.shape[0], 0)))
    A, r = d._rows(data, d._policy_at(data, VL_W0))          # the evaluated policy's rows

    def sums(W):
        delta = A @ W + r
        return float(np.sum(delta ** 2)), float(np.sum((delta / r) ** 2))

    abs_none, rel_none = sums(one["none"].W)
    abs_rel, rel_rel = sums(one["relative"].W)
    assert abs_none < abs_rel * (1 - 1e-3) and rel_rel < rel_none * (1 - 1e-3)


def test_relative_row_weights_are_checked():
    with pytest.raises(ParameterError, match="row_weights"):
        CriticDesignSettings(row_weights="abs")
    d = vl_designer()
    pts = np.array([[1.0, 0.5], [0.5, -1.0], [-0.7, 0.2], [0.3, 0.9], [0.0, 0.0]])
    s = CriticDesignSettings(held_out=0)
    assert d.design(settings=s, W0=VL_W0, points=pts).converged       # x = 0 is fine unweighted
    with pytest.raises(ParameterError, match="x != 0"):
        d.design(settings=CriticDesignSettings(held_out=0, row_weights="relative"), W0=VL_W0,
                 points=pts)
    assert d.design(settings=CriticDesignSettings(held_out=0, row_weights="relative"),
                    W0=VL_W0, points=pts[:4]).converged


def test_a_box_with_one_half_side_per_component():
    """``radius`` per component: the box centre ± radius, filled to its sides, the same seeded
    draw as a scalar radius (equal half sides give the same points)."""
    c, r = np.array([0.15, 0.0]), np.array([0.35, 0.5])
    s = CriticDesignSettings(centre=c, radius=r, points_per_weight=200)
    X = s.region_points(2, 3)
    assert X.shape == (600, 2)
    assert np.all(np.abs(X - c) <= r) and np.all(np.abs(X - c).max(axis=0) > 0.98 * r)
    same = CriticDesignSettings(centre=c, radius=[0.5, 0.5], points_per_weight=200)
    scalar = CriticDesignSettings(centre=c, radius=0.5, points_per_weight=200)
    np.testing.assert_array_equal(same.region_points(2, 3), scalar.region_points(2, 3))
    assert s.held_out_states(2).shape == (200, 2)
    assert s.to_json()["radius"] == [0.35, 0.5]
    res = vl_designer().design(settings=replace(s, points_per_weight=6), W0=VL_W0)
    assert res.converged and rel(res.W, VL_W_STAR) < 1e-6
    for kw in ({"radius": [0.3, 0.0]}, {"region": "ball", "radius": [0.3, 0.3]}):
        with pytest.raises(ParameterError, match="radius"):
            CriticDesignSettings(**kw)
    with pytest.raises(ShapeError, match="radius"):
        vl_designer().design(settings=CriticDesignSettings(radius=[0.3, 0.3, 0.3]), W0=VL_W0)


def test_also_regions_add_their_points_after_the_own_region():
    inner = CriticDesignSettings(radius=0.3, points_per_weight=2, seed=4)
    s = CriticDesignSettings(radius=[1.0, 2.0], points_per_weight=6, also_regions=(inner,))
    X = s.region_points(2, 3)
    np.testing.assert_array_equal(X[:18], replace(s, also_regions=()).region_points(2, 3))
    np.testing.assert_array_equal(X[18:], inner.region_points(2, 3))
    assert X.shape == (24, 2) and np.abs(X[18:]).max() <= 0.3 < np.abs(X[:18]).max()
    res = vl_designer().design(settings=s, W0=VL_W0)
    assert res.converged and res.points.shape == (24, 2) and rel(res.W, VL_W_STAR) < 1e-6
    out = res.to_json()
    assert out["points"]["also_regions"] == 1
    assert out["settings"]["also_regions"][0]["points_per_weight"] == 2.0
    with pytest.raises(WMRTypeError, match="also_regions"):
        CriticDesignSettings(also_regions=inner)
    with pytest.raises(ParameterError, match="also_regions"):
        CriticDesignSettings(also_regions=(s,))
    with pytest.raises(ShapeError, match="also_regions"):
        vl_designer().design(settings=CriticDesignSettings(
            also_regions=(CriticDesignSettings(centre=[0.0, 0.0, 0.0]),)), W0=VL_W0)
