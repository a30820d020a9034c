"""Disturbance observer (22) and compensation (21) on a WMR-like error model.

Test system (n = 4, m = l = 2, exogenous w = omega, the structure of the WMR error model):
x = (x1, x2), ẋ1 = x2 − λx1 + ω J x1, ẋ2 = E(ω) x2 + nonlinear terms + Z(x) u + d,
g_u = [0; Z(x)], g_d = [0; I₂].
"""

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from wmr_symbolic.core.errors import ParameterError, ShapeError, WMRInputError
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.observer import (
    DisturbanceObserver,
    UnmatchedDisturbanceError,
    linear_rho,
)

LAM = 1.5
K_OBS = np.array([[3.0, 1.0], [0.0, 1.5]])       # h g_d = K_OBS, eigenvalues 3 and 1.5 [1/s]
G_D = np.vstack([np.zeros((2, 2)), np.eye(2)])


def wmr_like_system():
    x = ca.SX.sym("x", 4)
    om = ca.SX.sym("omega")
    x1, x2 = x[:2], x[2:]
    J = ca.SX(ca.DM([[0.0, 1.0], [-1.0, 0.0]]))
    f = ca.vertcat(x2 - LAM * x1 + om * ca.mtimes(J, x1),
                   -0.5 * x2 + om * ca.mtimes(J, x2) + 0.2 * ca.sin(x1))
    Z = ca.vertcat(ca.horzcat(2.0 + ca.sin(x[0]), 0.3),
                   ca.horzcat(0.1, 1.5 + x[1] ** 2 / (1 + x[1] ** 2)))
    g_u = ca.vertcat(ca.SX.zeros(2, 2), Z)
    return ControlAffineSystem(x=x, f=f, g=g_u, w=om, w_name="omega"), Z


def simulate_observer(obs, sysm, d, x0, d_hat0, t_end=4.0):
    """Plant with constant d, input u(t, x) = −x2 + sin t, omega(t) = 0.5 sin(0.7 t)."""
    fd = ca.Function("fd", [sysm.x, sysm.w], [sysm.f, sysm.g])

    def rhs(t, s):
        xv, eta = s[:4], s[4:]
        om = 0.5 * np.sin(0.7 * t)
        u = -xv[2:] + np.sin(t)
        fv, gv = (np.array(a) for a in fd(xv, om))
        xdot = fv.ravel() + gv @ u + G_D @ d
        etadot = np.array(obs.eta_rate(xv, u, eta, om)).ravel()
        return np.concatenate([xdot, etadot])

    eta0 = obs.eta0_for(x0=x0, d_hat0=d_hat0)
    t_eval = np.linspace(0.0, t_end, 81)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([x0, eta0]), t_eval=t_eval,
                    rtol=1e-11, atol=1e-13, method="DOP853")
    assert sol.success
    d_hat = np.array([np.array(obs.d_hat(s[:4], s[4:])).ravel() for s in sol.y.T])
    return sol.t, d_hat


def test_error_decays_at_eigenvalues_of_h_gd():
    sysm, _ = wmr_like_system()
    L = np.hstack([np.zeros((2, 2)), K_OBS])
    obs = DisturbanceObserver(system=sysm, g_d=G_D, rho=linear_rho(sysm.x, L))
    H = np.array(obs.error_gain(np.zeros(4), 0.0))
    np.testing.assert_allclose(H, K_OBS, rtol=1e-14)
    lam, V = np.linalg.eig(H)
    d = np.array([0.8, -0.5])
    t, d_hat = simulate_observer(obs, sysm, d, x0=np.array([0.5, -0.3, 0.2, 0.1]),
                                 d_hat0=np.zeros(2))
    y = np.linalg.solve(V, (d - d_hat).T)          # modal coordinates: y_i ∝ exp(−λ_i t)
    for i in range(2):
        slope = np.polyfit(t, np.log(np.abs(y[i])), 1)[0]
        # Tolerance 1e-4 relative: d̃̇ = −h g_d d̃ holds exactly for constant d whatever x, u
        # and omega do, so only the integrator (rtol 1e-11) errs; the fit gives ~1e-11.
        assert -slope == pytest.approx(lam[i].real, rel=1e-4)


def test_default_gain_design_and_initial_estimate():
    sysm, _ = wmr_like_system()
    obs = DisturbanceObserver(system=sysm, g_d=G_D, gain=2.0)
    np.testing.assert_allclose(np.array(obs.h(np.ones(4))), np.hstack([np.zeros((2, 2)), 2 * np.eye(2)]))
    np.testing.assert_allclose(np.array(obs.error_gain(np.ones(4), 0.3)), 2 * np.eye(2))
    x0 = np.array([0.4, 0.1, -0.7, 0.9])
    for d0 in (None, [0.3, -1.2]):
        eta0 = obs.eta0_for(x0=x0, d_hat0=d0)
        want = np.zeros(2) if d0 is None else np.array(d0)
        np.testing.assert_allclose(np.array(obs.d_hat(x0, eta0)).ravel(), want, atol=1e-15)
    d = np.array([-0.4, 0.6])
    t, d_hat = simulate_observer(obs, sysm, d, x0=x0, d_hat0=[0.3, -1.2], t_end=3.0)
    np.testing.assert_allclose(d_hat[0], [0.3, -1.2], atol=1e-15)
    err = np.linalg.norm(d - d_hat, axis=1)
    np.testing.assert_allclose(err, err[0] * np.exp(-2.0 * t), rtol=1e-5)
    assert obs.eta_rate.name_in() == ["x", "u", "eta", "omega"]
    assert obs.compensation.name_out() == ["u_d"]


def test_compensation_is_minus_Z_inverse_d_hat():
    sysm, Z = wmr_like_system()
    obs = DisturbanceObserver(system=sysm, g_d=G_D, gain=1.0)
    Zf = ca.Function("Z", [sysm.x], [Z])
    rng = np.random.default_rng(5)
    for _ in range(5):
        xv, dh = rng.standard_normal(4), rng.standard_normal(2)
        u_d = np.array(obs.compensation(xv, dh, 0.2)).ravel()
        np.testing.assert_allclose(u_d, -np.linalg.solve(np.array(Zf(xv)), dh), rtol=1e-12)


def test_compensation_general_matched():
    x = ca.SX.sym("x", 3)
    Gu = ca.vertcat(ca.horzcat(1.0, x[0]), ca.horzcat(0.0, 2.0), ca.horzcat(1.0, 1.0))
    sysm = ControlAffineSystem(x=x, f=-x, g=Gu)
    Gd = ca.mtimes(Gu, ca.DM([[1.0], [-0.5]]))        # matched by construction
    obs = DisturbanceObserver(system=sysm, g_d=Gd, rho=linear_rho(x, [[0.0, 0.0, 4.0]]))
    xv = np.array([0.3, -1.0, 2.0])
    u_d = np.array(obs.compensation(xv, [0.7], [])).ravel()
    np.testing.assert_allclose(u_d, [-0.7, 0.35], rtol=1e-12)


def test_unmatched_disturbance_raises():
    sysm, _ = wmr_like_system()
    with pytest.raises(UnmatchedDisturbanceError, match="matched"):
        DisturbanceObserver(system=sysm, g_d=np.vstack([np.eye(2), np.zeros((2, 2))]), gain=1.0)
    assert issubclass(UnmatchedDisturbanceError, WMRInputError)
    x = ca.SX.sym("x", 2)
    one_input = ControlAffineSystem(x=x, f=-x, g=ca.DM([[0.0], [1.0]]))
    with pytest.raises(UnmatchedDisturbanceError):
        DisturbanceObserver(system=one_input, g_d=np.eye(2), gain=1.0)


def test_bad_inputs():
    sysm, _ = wmr_like_system()
    with pytest.raises(ShapeError):
        DisturbanceObserver(system=sysm, g_d=np.zeros((3, 2)), gain=1.0)
    with pytest.raises(ShapeError):
        DisturbanceObserver(system=sysm, g_d=G_D, rho=sysm.x[:3])
    with pytest.raises(WMRInputError):
        DisturbanceObserver(system=sysm, g_d=G_D, rho=sysm.w * sysm.x[2:])   # rho(x) only
    with pytest.raises(ParameterError):
        DisturbanceObserver(system=sysm, g_d=G_D)                               # neither
    with pytest.raises(ParameterError):
        DisturbanceObserver(system=sysm, g_d=G_D, gain=-1.0)
    obs = DisturbanceObserver(system=sysm, g_d=G_D, gain=1.0)
    with pytest.raises(ShapeError):
        obs.eta0_for(x0=np.zeros(4), d_hat0=np.zeros(3))
    with pytest.raises(ShapeError):
        linear_rho(sysm.x, np.ones((2, 3)))
