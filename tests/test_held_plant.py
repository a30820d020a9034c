"""The NMPC's sampled plant with the run inputs as inputs (robot/held_plant.py)."""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.batch_inputs import N_THETA, THETA_KEYS, THETA_SLICES, run_inputs
from wmr_symbolic.robot.control import control_interface, controller_parts
from wmr_symbolic.robot.held_plant import held_plant_rhs, held_theta
from wmr_symbolic.robot.plant import XP, applied_torque, measurement, plant_rates
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.compare import _scored_config, hold_function


def _direct_rhs(cfg):
    """The held plant written out with the configuration's own observer (gain k) and its plant,
    disturbance and bound as constants: what ``hold_function`` built before the run inputs."""
    _, obs = controller_parts(cfg)
    interface = control_interface(cfg, obs)
    p_true = ca.DM(cfg.plant_params.vector())
    z, ur, t = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    signals = cfg.disturbance.expression(t)
    xp, eta = z[XP], z[5:7]
    x, _, u_d, _, w_obs = interface(measurement(xp, signals[0], p_true),
                                    cfg.reference.expression(t), eta)
    tau = applied_torque(ur + u_d, actuator=cfg.controller.actuator,
                         torque_bound=cfg.controller.torque_bound)
    xp_dot, J_dot = plant_rates(xp, tau, x=x, u_r=ur, signals=signals, p_plant=p_true,
                                Q=cfg.controller.Q, R=cfg.controller.R)
    zdot = ca.vertcat(xp_dot, obs.eta_rate(x, tau, eta, w_obs), J_dot)
    return ca.Function("direct", [z, ur, t], [zdot, x, ca.mmax(ca.fabs(tau))]), obs


def _cfg(actuator="saturate"):
    c = _scored_config(BUILTIN["circle_disturbed"])
    return replace(c, plant_scale=(("m_G", 1.3), ("I_G", 0.8)),
                   controller=replace(c.controller, observer_gain=7.0, actuator=actuator))


def _points(rng, n=6):
    for _ in range(n):
        z = np.r_[rng.uniform(-0.5, 0.5, 3), rng.uniform(2, 4, 2), rng.uniform(-1, 1, 2), 0.3]
        yield z, rng.uniform(-60, 60, 2), float(rng.uniform(0, 20))


@pytest.mark.parametrize("actuator", ["saturate", "stop"])
def test_rhs_with_the_runs_theta_is_the_configured_plant(actuator, rng):
    """With ``theta = held_theta(cfg)`` the right-hand side is the one written with the
    configuration's gain-7 observer, heavier plant, disturbance and bound as constants, to
    rounding (1e-12 relative: the gain enters as k rho_1 instead of rho_k, one rounding apart);
    another mass in ``theta`` changes it (the input is not ignored)."""
    cfg = _cfg(actuator)
    plant = held_plant_rhs(cfg)
    direct, _ = _direct_rhs(cfg)
    theta = held_theta(cfg)
    heavy = theta.copy()
    heavy[THETA_SLICES["p_plant"]][2] *= 1.5          # m_G
    seen_over = False
    for z, u, t in _points(rng):
        got = [np.array(v).ravel() for v in plant.rhs(z, u, t, theta)]
        ref = [np.array(v).ravel() for v in direct(z, u, t)]
        for a, b in zip(got[:3], ref):
            assert np.all(np.isfinite(a))
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), (a, b)
        assert got[3][0] == got[2][0] - cfg.controller.torque_bound
        seen_over |= got[3][0] > 0
        other = np.array(plant.rhs(z, u, t, heavy)[0]).ravel()
        assert np.abs(other[3:5] - got[0][3:5]).max() > 1e-3
    assert seen_over == (actuator == "stop")   # saturate: never over the bound (clipped)


def test_saturated_torque_is_at_the_bound_of_the_run(rng):
    """``"saturate"`` with a large ``u_r``: the applied torque is at the run's bound exactly
    (excess 0, the count of saturated time), also for a bound given per run."""
    cfg = _cfg("saturate")
    plant = held_plant_rhs(cfg)
    theta = held_theta(cfg)
    z = np.r_[-0.5, -0.5, 0.0, 3.0, 3.0, 0.0, 0.0, 0.0]
    for bound in (100.0, 37.5):
        th = theta.copy()
        th[THETA_SLICES["torque_bound"]] = bound
        _, _, tmax, ex = (float(np.array(v).ravel()[0]) for v in plant.rhs(z, [500.0, -500.0],
                                                                          0.0, th))
        assert tmax == bound and ex == 0.0
        _, _, small, ex_small = (float(np.array(v).ravel()[0])
                                 for v in plant.rhs(z, [1.0, 1.0], 0.0, th))
        assert small < bound and ex_small < 0


def test_theta_layout_and_initial_state():
    """``held_theta`` is the batched loop's theta (same keys, same order); the initial state
    gives the configuration's ``d_hat(0)`` as its own observer's ``eta0_for`` does, and the
    error state ``hold_function`` measures."""
    cfg = replace(_cfg(), d_hat0=(0.4, -0.7))
    inputs = run_inputs([cfg])
    np.testing.assert_array_equal(held_theta(cfg), np.hstack([inputs[k] for k in THETA_KEYS])[0])
    assert held_theta(cfg).shape == (N_THETA,)
    plant = held_plant_rhs(cfg)
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    z0, x0 = (np.array(v).ravel() for v in plant.initial(xp0, cfg.d_hat0, held_theta(cfg)))
    held = hold_function(cfg, sample=0.1, dt_sim=cfg.dt)
    x_ref = np.array(held.meas_x(np.r_[xp0, 0, 0, 0], 0.0)).ravel()
    np.testing.assert_allclose(x0, x_ref, rtol=0, atol=1e-14)
    eta0 = plant.observer.eta0_for(x0=x_ref, d_hat0=np.array(cfg.d_hat0))
    np.testing.assert_allclose(z0, np.r_[xp0, eta0, 0.0], rtol=0, atol=1e-13)
    assert np.abs(eta0 - np.array(cfg.d_hat0)).max() > 1e-2     # rho(x0) is not zero here
    with pytest.raises(WMRTypeError, match="cfg"):
        held_plant_rhs("circle_disturbed")
