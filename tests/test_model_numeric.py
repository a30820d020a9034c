"""Numeric verification of the CasADi model: agreement with sympy, finite differences along a
simulated trajectory, and property-based identities over parameters and states."""

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_symbolic.robot import derivation as D
from wmr_symbolic.robot.model import numeric
from wmr_symbolic.robot.params import PARAM_NAMES, WMRParams

# ------------------------------------------------------------------ sympy <-> CasADi agreement
SYM_ARGS = list(D.PARAMS) + [D.e_p1, D.e_p2, D.x2_1, D.x2_2, D.omega, D.theta, *D.v,
                             *D.slip_rate, *D.slip_acc, *D.tau_d, *D.ref]


def _point(rng):
    p = WMRParams().vector() * rng.uniform(0.8, 1.2, 10)
    x = rng.normal(0, 0.2, 4)
    omega = rng.normal(0, 0.5)
    return p, x, omega


@pytest.mark.parametrize("name", ["M", "Q", "G", "B", "C", "B_mu", "kappa", "E1", "E", "Z", "f",
                                  "g_u", "det_kappa"])
def test_casadi_matches_sympy(model, derivation, rng, name):
    expr = getattr(derivation, name)
    lam = sp.lambdify(SYM_ARGS, expr, modules="numpy")
    fn = model.functions[name]
    for _ in range(20):
        p, x, omega = _point(rng)
        vals = dict(p=p, x=x, omega=omega)
        got = numeric(fn, **{k: vals[k] for k in fn.name_in()})
        zeros = [0.0] * (len(SYM_ARGS) - 15)
        want = np.array(lam(*p, *x, omega, *zeros), dtype=float).squeeze()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_d_matches_sympy(model, derivation, rng):
    lam = sp.lambdify(SYM_ARGS, derivation.d, modules="numpy")
    ep_fn = model.functions["error"]
    for _ in range(10):
        p = WMRParams().vector() * rng.uniform(0.8, 1.2, 10)
        xp = rng.normal(0, 1, 5)
        ref = rng.normal(0, 1, 6)
        sr, sa, td = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 2)
        e_p = numeric(ep_fn, xp=xp, ref=ref, p=p)
        omega = numeric(model.yaw_rate, xp=xp, slip_rate=sr, p=p)
        got = numeric(model.d, xp=xp, ref=ref, slip_rate=sr, slip_acc=sa, tau_d=td, p=p)
        want = np.array(lam(*p, *e_p, 0, 0, omega, xp[2], *xp[3:5], *sr, *sa, *td, *ref),
                        dtype=float).squeeze()
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ finite differences
def _signals(t):
    """Slip, disturbance, reference (a circle) and open-loop torque as CasADi expressions of t."""
    slip_pos = ca.vertcat(0.02 * ca.sin(t), 0.01 * ca.sin(2 * t), 0.01 * ca.cos(1.5 * t))
    slip_rate = ca.jacobian(slip_pos, t)
    slip_acc = ca.jacobian(slip_rate, t)
    tau_d = ca.vertcat(0.3 * ca.sin(t), 0.2 * ca.cos(0.7 * t))
    R, w = 2.0, 0.25
    pos = ca.vertcat(R * ca.sin(w * t), R - R * ca.cos(w * t))
    vel = ca.jacobian(pos, t)
    ref = ca.vertcat(pos, vel, ca.jacobian(vel, t))
    tau = ca.vertcat(1.0 + 0.3 * ca.sin(t), 0.9 - 0.2 * ca.cos(1.3 * t))
    return slip_rate, slip_acc, tau_d, ref, tau


def test_finite_differences_along_trajectory(model, p_table1):
    t = ca.SX.sym("t")
    xp = ca.SX.sym("xp", 5)
    sr, sa, td, ref, tau = _signals(t)
    p = ca.DM(p_table1)
    rhs = model.plant_rhs(xp, tau, td, sr, sa, p)
    dae = {"x": ca.vertcat(xp, t), "ode": ca.vertcat(rhs, 1)}
    h = 1e-3
    centers = np.arange(0.5, 4.01, 0.5)
    grid = np.sort(np.concatenate([centers + k * h for k in (-2, -1, 0, 1, 2)]))
    integ = ca.integrator("sim", "cvodes", dae, 0.0, grid,
                          {"abstol": 1e-13, "reltol": 1e-13, "max_num_steps": 100000})
    xp0 = [0.1, -0.2, 0.05, 6.0, 5.5]
    traj = np.array(integ(x0=xp0 + [0.0])["xf"])
    sig = ca.Function("sig", [t], [sr, sa, td, ref, tau])
    xs = {}
    for k, tk in enumerate(grid):
        s_r, _, _, rf, _ = sig(tk)
        xs[round(tk, 9)] = (np.array(model.error_state(traj[:5, k], rf, s_r, p)).ravel(),
                            np.array(model.error(traj[:5, k], rf, p)).ravel())
    for tc in centers:
        pts = [xs[round(tc + k * h, 9)][0] for k in (-2, -1, 1, 2)]
        fd = (pts[0] - 8 * pts[1] + 8 * pts[2] - pts[3]) / (12 * h)
        k0 = int(np.argmin(np.abs(grid - tc)))
        s_r, s_a, t_d, rf, tq = sig(tc)
        xpk = traj[:5, k0]
        model_rate = np.array(model.error_rate(xpk, tq, rf, s_r, s_a, t_d, p)).ravel()
        rel = np.linalg.norm(fd - model_rate) / np.linalg.norm(model_rate)
        assert rel <= 1e-6, (tc, rel)
        # (4)/(5): ė_p = κ v + ξ1
        xk = xs[round(tc, 9)][0]
        kap = np.array(model.kappa(xk, p))
        xi1 = np.array(model.xi1(xk, xpk, rf, s_r, p)).ravel()
        epts = [xs[round(tc + k * h, 9)][1] for k in (-2, -1, 1, 2)]
        fd_e = (epts[0] - 8 * epts[1] + 8 * epts[2] - epts[3]) / (12 * h)
        pred = kap @ xpk[3:5] + xi1
        assert np.linalg.norm(fd_e - pred) / np.linalg.norm(pred) <= 1e-6


# ------------------------------------------------------------------ property-based identities
scale = st.floats(min_value=0.5, max_value=2.0, allow_nan=False)
small = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)


def _params(scales):
    base = WMRParams()
    return base.replace(**{n: getattr(base, n) * s for n, s in zip(PARAM_NAMES, scales)}).vector()


@settings(max_examples=60, deadline=None)
@given(scales=st.lists(scale, min_size=10, max_size=10), x=st.lists(small, min_size=4, max_size=4))
def test_det_kappa_identity_property(model, scales, x):
    p = _params(scales)
    r, b, L = p[7], p[6], p[9]
    det = float(np.linalg.det(np.array(model.kappa(x, p))))
    expected = -r ** 2 * (x[0] + L) / (2 * b)
    assert abs(det - expected) <= 1e-12 * max(1.0, abs(expected))
    assert abs(float(model.det_kappa(x, p)) - expected) <= 1e-14


@settings(max_examples=60, deadline=None)
@given(scales=st.lists(scale, min_size=10, max_size=10), x=st.lists(small, min_size=4, max_size=4))
def test_g_d_identity_property(model, scales, x):
    p = _params(scales)
    if abs(x[0] + p[9]) < 1e-3:  # κ (and Z) singular: identity undefined there
        return
    gu = np.array(model.g_u(x, p))
    Z = np.array(model.Z(x, p))
    np.testing.assert_allclose(gu @ np.linalg.inv(Z), np.array(model.g_d(x, p)), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(scales=st.lists(scale, min_size=10, max_size=10),
       xp=st.lists(small, min_size=5, max_size=5), tau=st.lists(small, min_size=2, max_size=2))
def test_energy_rate_property(model, scales, xp, tau):
    """No slip, no τ_d: dT/dt along the plant equals the power τᵀv (B is skew)."""
    p = _params(scales)
    xs = ca.SX.sym("xs", 5)
    zero3 = ca.DM.zeros(3)
    grad = ca.Function("g", [xs], [ca.jacobian(model.kinetic_energy(xs, zero3, p), xs)])
    xdot = np.array(model.plant_rhs(xp, tau, [0, 0], zero3, zero3, p)).ravel()
    dT = float(np.array(grad(xp)).ravel() @ xdot)
    power = float(np.dot(tau, xp[3:5]))
    assert abs(dT - power) <= 1e-10 * max(1.0, abs(power))


@settings(max_examples=40, deadline=None)
@given(scales=st.lists(scale, min_size=10, max_size=10))
def test_mass_matrix_spd_property(model, scales):
    Mm = np.array(model.M(_params(scales)))
    np.testing.assert_allclose(Mm, Mm.T, atol=0)
    assert np.linalg.eigvalsh(Mm).min() > 0


# ------------------------------------------------------------------ bad input
def test_numeric_rejects_bad_inputs(model, p_table1):
    from wmr_symbolic.core.errors import ShapeError, WMRInputError
    with pytest.raises(ShapeError, match=r"kappa.x: expected shape \(4,\), found \(3,\)"):
        numeric(model.kappa, x=[0, 0, 0], p=p_table1)
    with pytest.raises(WMRInputError, match="missing"):
        numeric(model.kappa, x=[0, 0, 0, 0])
    with pytest.raises(WMRInputError, match="finite"):
        numeric(model.kappa, x=[0, np.nan, 0, 0], p=p_table1)
