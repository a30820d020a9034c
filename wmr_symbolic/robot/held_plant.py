"""The plant of the NMPC closed loop: plant + observer + cost under a held ``u_r``, per run.

The receding-horizon NMPC holds its control ``u_r`` over a sample while the plant, the
observer (22) and the compensation (21) run continuously.  :func:`held_plant_rhs` is the
right-hand side of that sampled plant, built from the same functions as every other closed
loop (:func:`~wmr_symbolic.robot.plant.measurement`,
:func:`~wmr_symbolic.robot.control.control_interface`,
:func:`~wmr_symbolic.robot.plant.applied_torque`, :func:`~wmr_symbolic.robot.plant.plant_rates`),
with what a Monte Carlo draw changes as a **run input**: the parameter vector ``theta`` of the
batched loop (:data:`~wmr_symbolic.robot.batch_inputs.THETA_KEYS`, layout
:data:`~wmr_symbolic.robot.batch_inputs.THETA_SLICES`).  Of it the held plant reads

* ``p_plant``: the plant's true parameter vector (10; model error),
* the disturbance settings ``tau_d``, ``tau_d_frequency``, ``slip_long``, ``slip_lat``,
  ``slip_frequency``, ``onset`` (:func:`~wmr_symbolic.robot.scenarios.disturbance_signals`),
* ``observer_gain``: the gain k of the observer, ``rho(x) = k rho_1(x)``,
* ``torque_bound``: the actuator's bound (``controller.actuator``), and
* ``compensate_nominal``: 1 compensates ``d_nominal`` as well as ``d_hat``, 0 ``d_hat``
  alone (as in the batched loop: the observer of ``compensate_nominal = true``, ``d_nominal``
  or exact zeros selected per run, :func:`~wmr_symbolic.robot.control.control_interface`);

``alpha1``, ``alpha2`` (no critic) and ``kappa_margin`` (the NMPC keeps ``e_p1`` away from the
singular set by a bound of its OCP, a compile-time setting) are not used.  So one compiled NMPC
loop (:mod:`wmr_symbolic.robot.nmpc_loop`) serves every plant draw of a scenario.

Compile time (from the configuration): the reference, the controller's nominal parameters (λ,
L), ``Q``, ``R`` and ``actuator`` (``compensate_nominal`` of the configuration is not used:
the run input is).

The observer gain as an input
    As in the batched loop (:mod:`wmr_symbolic.robot.batch`): the observer's default design is
    linear in its gain, so with the unit-gain observer (``rho_1``) the state ``eta`` of the
    gain-k observer enters as ``eta + (k - 1) rho_1(x)`` (the shared interface then forms
    ``d_hat = eta + k rho_1(x)`` and the compensation from it) and ``eta_dot = k eta_dot_1``.
    ``tests/test_held_plant.py`` checks the right-hand side against the one written with the
    gain-k observer of the configuration.

State ``z = (xp (5), eta (2), J (1))``: the plant state, the (gain-k) observer state and the
accumulated cost ``J = int x^T Q x + u_r^T R u_r dt``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.batch_inputs import N_THETA, THETA_KEYS, THETA_SLICES, run_inputs
from wmr_symbolic.robot.control import control_interface, controller_parts
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.plant import XP, applied_torque, measurement, plant_rates
from wmr_symbolic.robot.scenarios import ScenarioConfig, disturbance_signals

__all__ = ["NZ_HELD", "HeldPlantRHS", "held_plant_rhs", "held_theta", "unit_interface"]

#: Size of the held plant's state ``z = (xp (5), eta (2), J (1))``.
NZ_HELD = 8

_DISTURBANCE = ("tau_d", "tau_d_frequency", "slip_long", "slip_lat", "slip_frequency", "onset")


def held_theta(cfg: ScenarioConfig) -> np.ndarray:
    """The run input ``theta`` (N_THETA,) of ``cfg``: its plant, disturbance and gains in the
    layout of :data:`~wmr_symbolic.robot.batch_inputs.THETA_SLICES`."""
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    inputs = run_inputs([cfg])
    return np.hstack([inputs[k] for k in THETA_KEYS])[0]


@dataclass(frozen=True, kw_only=True, eq=False)
class HeldPlantRHS:
    """The sampled plant of the NMPC of one configuration (:func:`held_plant_rhs`).

    Attributes
    ----------
    rhs : casadi.Function
        ``held_rhs(z (8), u_r (2), t, theta (N_THETA)) -> (z_dot (8), x (4), tau_max,
        tau_excess)``: the rate of ``z`` at time ``t`` [s] under the held ``u_r`` [N m], the
        error state the controller measures, the largest applied torque magnitude
        ``max |tau_i|`` [N m] and ``max |tau_i| - torque_bound`` [N m] (>= 0: at the bound,
        i.e. saturated with ``"saturate"``; > 0: over it, a stop with ``"stop"``).
    initial : casadi.Function
        ``held_initial(xp0 (5), d_hat0 (2), theta) -> (z0 (8), x0 (4))``: the state at t = 0
        giving the initial estimate ``d_hat0`` [N m] (``eta0 = d_hat0 - k rho_1(x0)``, as
        ``DisturbanceObserver.eta0_for``), and the controller's error state ``x0``.
    observer : DisturbanceObserver
        The observer of the configuration (its own gain).
    actuator : str
        ``controller.actuator`` (``"saturate"`` or ``"stop"``).
    config : ScenarioConfig
        The configuration the compile-time settings come from.
    """

    rhs: ca.Function
    initial: ca.Function
    observer: object
    actuator: str
    config: ScenarioConfig


def unit_interface(cfg: ScenarioConfig) -> tuple:
    """The observer of ``cfg`` with gain 1 and the input ``d_nominal``, and the control
    interface with nominal compensation as its input ``compensate_nominal``
    (:func:`~wmr_symbolic.robot.control.control_interface`): what a loop whose observer gain
    and compensation are run inputs is built from.

    Returns
    -------
    (DisturbanceObserver, casadi.Function)
    """
    unit = replace(cfg, controller=replace(cfg.controller, observer_gain=1.0,
                                           compensate_nominal=True))
    _, obs1 = controller_parts(unit)
    return obs1, control_interface(unit, obs1, compensation_input=True)


def held_plant_rhs(cfg: ScenarioConfig) -> HeldPlantRHS:
    """The right-hand side of the NMPC's sampled plant, with ``theta`` as a run input.

    ``u_r`` is held while the measurement and the compensation ``u_d`` are continuous (so with
    ``compensate_nominal``, ``u_d = -Z^{-1}(d_nominal + d_hat)`` and the nominal plant is system
    (9); whether it is compensated is the run input ``compensate_nominal`` of ``theta``).
    The plant and the observer get the torque ``u_r + u_d`` as the actuator applies it
    (:func:`~wmr_symbolic.robot.plant.applied_torque` with the run's ``torque_bound``), and
    ``tau_max`` is of that torque.

    Parameters
    ----------
    cfg : ScenarioConfig
        The compile-time settings (see the module docstring); its ``compensate_nominal`` is
        not used (the run input of ``theta`` is).

    Returns
    -------
    HeldPlantRHS
    """
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    _, obs = controller_parts(cfg)
    obs1, interface = unit_interface(cfg)
    z, ur, t = ca.SX.sym("z", NZ_HELD), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    th = ca.SX.sym("theta", N_THETA)
    p_true = th[THETA_SLICES["p_plant"]]
    k_obs = th[THETA_SLICES["observer_gain"]]
    bound = th[THETA_SLICES["torque_bound"]]
    comp = th[THETA_SLICES["compensate_nominal"]]
    ref = cfg.reference.expression(t)
    signals = disturbance_signals(t, **{k: th[THETA_SLICES[k]] for k in _DISTURBANCE})
    xp, eta = z[XP], z[5:7]
    meas = measurement(xp, signals[0], p_true)
    x_pre = interface(meas, ref, ca.DM.zeros(2), comp)[0]
    eta_in = eta + (k_obs - 1) * obs1.rho_function(x_pre)
    x, _, u_d, _, w_obs = interface(meas, ref, eta_in, comp)
    tau = applied_torque(ur + u_d, actuator=cfg.controller.actuator, torque_bound=bound)
    xp_dot, J_dot = plant_rates(xp, tau, x=x, u_r=ur, signals=signals, p_plant=p_true,
                                Q=cfg.controller.Q, R=cfg.controller.R)
    zdot = ca.vertcat(xp_dot, k_obs * obs1.eta_rate(x, tau, eta_in, w_obs), J_dot)
    tmax = ca.mmax(ca.fabs(tau))
    rhs = ca.Function("held_rhs", [z, ur, t, th], [zdot, x, tmax, tmax - bound],
                      ["z", "u_r", "t", "theta"], ["z_dot", "x", "tau_max", "tau_excess"])
    # the initial state, as the batched loop's (eta0 from d_hat0 and the run's gain)
    m = build_model()
    xp0, d0 = ca.SX.sym("xp0", 5), ca.SX.sym("d_hat0", 2)
    sr0, ref0 = (ca.substitute(e, t, ca.SX(0.0)) for e in (signals[0], ref))
    x0 = m.error_state_from_pose(xp0[0:3], m.pose_rate(xp0, sr0, p_true), ref0,
                                 ca.DM(cfg.params.vector()))
    eta0 = d0 - k_obs * obs1.rho_function(x0)
    initial = ca.Function("held_initial", [xp0, d0, th], [ca.vertcat(xp0, eta0, 0.0), x0],
                          ["xp0", "d_hat0", "theta"], ["z0", "x0"])
    return HeldPlantRHS(rhs=rhs, initial=initial, observer=obs, actuator=cfg.controller.actuator,
                        config=cfg)
