"""The WMR controller's interface to the plant: one source for measurement and compensation.

Every closed loop of the toolkit applies its control through the functions here, so that the
ADP and LQR loops (:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`), the receding-horizon
NMPC loop and the sampled plant that ``J*``'s prediction model must reproduce
(:func:`wmr_symbolic.studies.compare.hold_function`) cannot drift apart.  The other half of
every loop (what the controller measures of the plant, what the plant does with the torque) is
:mod:`wmr_symbolic.robot.plant`.

What the controller does with a measurement
-------------------------------------------
From ``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)`` and the reference it forms the error
state ``x`` and the yaw rate ``ω`` (nominal ``L`` and ``λ``), the observer estimate
``d̂ = η + ρ(x)`` and the compensation

    u_d = −Z⁻¹ (d_nominal + d̂)     (``compensate_nominal = true``; system (9) exactly)
    u_d = −Z⁻¹ d̂                   (``compensate_nominal = false``; the paper's (21) alone)

so that the applied torque is ``τ = u + u_d`` for whatever ``u`` the controller commands (the
critic's policy (19), an LQR law, an NMPC control held over a sample, plus probing if any).
``d_nominal`` is the known part of ``d`` (model facts); with it compensated, the nominal plant
*is* system (9), ``ẋ = f(x, ω) + g_u(x) u``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.observer import DisturbanceObserver
from wmr_symbolic.robot.critic import basis_of, nominal_system
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["nominal_system", "controller_parts", "control_interface", "nominal_switched",
           "estimated_disturbance", "check_policy",
           "policy_control"]


def controller_parts(cfg: ScenarioConfig):
    """ADP engine and observer of the nominal model for ``cfg`` (built from CasADi symbols).

    Returns
    -------
    (OnlineADP, DisturbanceObserver)
        The critic of system (9) with the scenario's gains and basis
        (``controller.critic``, :func:`wmr_symbolic.robot.critic.basis_of`), and the observer;
        with ``compensate_nominal`` the observer's model is
        ``ẋ = f + g_d d_nominal + g_u u + g_d d`` with ``d_nominal`` a measured signal, so that
        it estimates the unknown rest only.
    """
    system = nominal_system(cfg.params.vector())
    x, omega, f, g_u = system.x, system.w, system.f, system.g
    c = cfg.controller
    adp = OnlineADP(system=system, basis=basis_of(c.critic), settings=c.adp_settings())
    g_d = np.vstack([np.zeros((2, 2)), np.eye(2)])
    if c.compensate_nominal:
        w_obs = ca.SX.sym("w_obs", 3)
        f_obs = ca.substitute(f, omega, w_obs[0]) + ca.mtimes(ca.DM(g_d), w_obs[1:3])
        obs_system = ControlAffineSystem(x=x, f=f_obs, g=g_u, w=w_obs, w_name="w_obs")
    else:
        obs_system = system
    observer = DisturbanceObserver(system=obs_system, g_d=g_d, gain=c.observer_gain)
    return adp, observer


def nominal_switched(d_nominal, switch):
    """``d_nominal`` where the run input ``switch`` (``compensate_nominal``) is 1, exact zeros
    where it is 0: what compensation off means in a loop that has it as a run input
    (``if_else``, not a product: a non-finite ``d_nominal`` does not reach the run, and
    ``x + 0 = x``, so the run has the bits of a loop built without it).

    Parameters
    ----------
    d_nominal : casadi.SX, shape (2, 1)
    switch : casadi.SX scalar
        1 or 0.

    Returns
    -------
    casadi.SX, shape (2, 1)
    """
    return ca.if_else(switch, d_nominal, ca.SX.zeros(d_nominal.sparsity()))


def estimated_disturbance(model, xp, ref, signals, p_plant, p_nominal, switch):
    """The disturbance the observer of a run estimates: the true ``d`` of the plant, minus
    ``d_nominal`` where the run compensates it (:func:`nominal_switched`).

    Parameters
    ----------
    model : wmr_symbolic.robot.model.WMRModel
    xp : casadi.SX, shape (5, 1)
        Plant state (pose, wheel speeds).
    ref : casadi.SX, shape (6, 1)
    signals : tuple of casadi.SX
        ``(slip_rate (3), slip_acc (3), tau_d (2))``.
    p_plant, p_nominal : casadi.SX or casadi.DM
        True and nominal parameters.
    switch : casadi.SX scalar
        The run input ``compensate_nominal``.

    Returns
    -------
    casadi.SX, shape (2, 1)
    """
    sr, sa, td = signals
    return model.d(xp, ref, sr, sa, td, p_plant) - nominal_switched(
        model.d_nominal(xp, ref, p_nominal), switch)


def control_interface(cfg: ScenarioConfig, observer: DisturbanceObserver, *,
                      compensation_input: bool = False) -> ca.Function:
    """Measurement and compensation of the controller of ``cfg`` (see the module docstring).

    Parameters
    ----------
    cfg : ScenarioConfig
        Nominal parameters and ``controller.compensate_nominal``.
    observer : DisturbanceObserver
        The observer of ``controller_parts(cfg)``.
    compensation_input : bool
        False (default): ``compensate_nominal`` as configured.  True: whether ``d_nominal`` is
        compensated is a fourth input ``compensate_nominal`` (1: compensated, 0: not; the
        compiled loops' run input), with ``cfg.controller.compensate_nominal = true`` (its
        observer has the input ``d_nominal``).  Where the input is 0, ``d_nominal`` is replaced
        by exact zeros (``if_else``, not a product: a non-finite ``d_nominal`` does not reach
        the run), so ``u_d`` and the observer's model are the uncompensated ones: ``d_hat + 0
        = d_hat`` and ``f + 0 = f`` in floating point; where it is 1, ``d_nominal`` itself.

    Returns
    -------
    casadi.Function
        ``control_interface(meas (8), ref (6), eta (2)[, compensate_nominal]) -> (x (4), omega,
        u_d (2), d_hat (2), w_obs)``; ``w_obs`` is the observer's exogenous input (``omega``,
        and ``d_nominal`` with compensation), to be passed to
        ``observer.eta_rate(x, tau, eta, w_obs)`` with the applied ``tau = u + u_d``.

    Raises
    ------
    ConfigError
        ``compensation_input`` with ``compensate_nominal = false``.
    """
    if not isinstance(compensation_input, bool):
        raise WMRTypeError(f"compensation_input: expected true or false, found "
                           f"{compensation_input!r}")
    if compensation_input and not cfg.controller.compensate_nominal:
        raise ConfigError("compensation_input: expected controller.compensate_nominal = true "
                          "(the observer with the input d_nominal), found false")
    m = build_model()
    p_nom = ca.DM(cfg.params.vector())
    meas = ca.SX.sym("meas", 8)
    ref = ca.SX.sym("ref", 6)
    eta = ca.SX.sym("eta", 2)
    x = m.error_state_from_pose(meas[0:3], meas[3:6], ref, p_nom)
    omega = meas[5]
    d_hat = observer.d_hat(x, eta)
    ins, names = [meas, ref, eta], ["meas", "ref", "eta"]
    if cfg.controller.compensate_nominal:
        d_nom = m.d_nominal(ca.vertcat(meas[0:3], meas[6:8]), ref, p_nom)
        if compensation_input:
            c = ca.SX.sym("compensate_nominal")
            d_nom = nominal_switched(d_nom, c)
            ins, names = ins + [c], names + ["compensate_nominal"]
        w_obs = ca.vertcat(omega, d_nom)
        d_comp = d_hat + d_nom
    else:
        w_obs, d_comp = omega, d_hat
    u_d = observer.compensation(x, d_comp, w_obs)
    return ca.Function("control_interface", ins, [x, omega, u_d, d_hat, w_obs],
                       names, ["x", "omega", "u_d", "d_hat", "w_obs"])


def check_policy(policy):
    """A replacement of the critic's policy (19), checked: None, or a ``casadi.Function``
    ``(x) -> u_r`` or ``(x, omega) -> u_r`` with ``u_r`` of shape (2, 1) (e.g. an LQR law).

    Raises
    ------
    WMRTypeError
        ``policy`` is something else.
    """
    if policy is not None and (not isinstance(policy, ca.Function) or policy.n_in() not in (1, 2)
                               or policy.size_out(0) != (2, 1)):
        raise WMRTypeError("policy: expected a casadi.Function (x) or (x, omega) -> u_r (2x1), "
                           f"found {policy!r}")
    return policy


def policy_control(policy: ca.Function, x, omega):
    """``u_r`` of a replacement policy (:func:`check_policy`) at the error state ``x`` and yaw
    rate ``omega`` (a policy of ``x`` alone ignores ``omega``)."""
    return policy(x, omega) if policy.n_in() == 2 else policy(x)
