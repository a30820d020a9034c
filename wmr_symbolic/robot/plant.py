"""The plant side of every WMR closed loop, and the layout of the closed-loop state.

:func:`wmr_symbolic.robot.control.control_interface` is what the controller does with a
measurement; this module is the other half of the loop, what the plant does with the torque:

* :func:`measurement`: what the controller measures of the plant state ``xp`` (the pose, its
  rate with the plant's true kinematics and slip, and the wheel speeds);
* :func:`plant_rates`: the plant's rate under the applied torque (slip and τ_d included, the
  plant's true parameters) and the rate of the cost ``J = ∫ xᵀQx + u_rᵀRu_r dt`` every closed
  loop is scored with.

The single loop (:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`, and through its
``rhs_signals`` the exported step of :mod:`wmr_symbolic.studies.c_export`), the batched loop
(:class:`~wmr_symbolic.robot.batch.BatchedClosedLoop`) and the sampled plant of the NMPC
(:func:`wmr_symbolic.studies.compare.hold_function`) are built from these two functions, so
their plants cannot drift apart.  They take numbers or CasADi expressions (the plant's
parameter vector is a constant of the single loop and an input of the batched one) and return
expressions: building a loop from them is the same expression graph as writing them out.

State layout
------------
``z = (xp (5), W (10), eta (2), J (1))`` (:data:`STATE_BLOCKS`, :data:`NZ`): plant state
``xp = (x_M, y_M, θ, φ̇_R, φ̇_L)``, critic weights, observer state and accumulated cost.

Monitor layout
--------------
``monitor = (tau (2), u_r (2), x (4), d_hat (2), det_kappa (1), omega (1))``
(:data:`MONITOR_BLOCKS`, :data:`N_MONITOR`): what a closed-loop step reports of the
controller at the start of the step.
"""

from __future__ import annotations

import casadi as ca

from wmr_symbolic.robot.model import build_model

__all__ = ["STATE_BLOCKS", "NZ", "XP", "WEIGHTS", "ETA", "J_INDEX", "MONITOR_BLOCKS",
           "N_MONITOR", "join_state", "monitor", "measurement", "plant_rates", "cost_rate"]

#: Blocks of the closed-loop state ``z``: name -> slice.
STATE_BLOCKS: dict = {"xp": slice(0, 5), "W": slice(5, 15), "eta": slice(15, 17),
                      "J": slice(17, 18)}
#: Size of the closed-loop state.
NZ: int = STATE_BLOCKS["J"].stop
#: Slices of the plant state, the critic weights and the observer state in ``z``.
XP, WEIGHTS, ETA = STATE_BLOCKS["xp"], STATE_BLOCKS["W"], STATE_BLOCKS["eta"]
#: Index of the accumulated cost ``J`` in ``z``.
J_INDEX: int = STATE_BLOCKS["J"].start

#: Blocks of the monitor output of a closed-loop step: name -> slice.
MONITOR_BLOCKS: dict = {"tau": slice(0, 2), "u_r": slice(2, 4), "x": slice(4, 8),
                        "d_hat": slice(8, 10), "det_kappa": slice(10, 11),
                        "omega": slice(11, 12)}
#: Size of the monitor.
N_MONITOR: int = MONITOR_BLOCKS["omega"].stop


def join_state(xp, W, eta, J):
    """The closed-loop state (or its rate) ``z`` from its blocks, in :data:`STATE_BLOCKS` order."""
    return ca.vertcat(xp, W, eta, J)


def monitor(*, tau, u_r, x, d_hat, det_kappa, omega):
    """The monitor vector from its blocks, in :data:`MONITOR_BLOCKS` order."""
    return ca.vertcat(tau, u_r, x, d_hat, det_kappa, omega)


def measurement(xp, slip_rate, p_plant):
    """What the controller measures of the plant: ``meas (8)``.

    Parameters
    ----------
    xp : casadi.SX, shape (5, 1)
        Plant state ``(x_M, y_M, θ, φ̇_R, φ̇_L)``.
    slip_rate : casadi.SX, shape (3, 1)
        Slip rates ``(μ̇_R, μ̇_L, δ̇)`` [m/s].
    p_plant : casadi.DM or casadi.SX, shape (10, 1)
        The plant's true parameter vector (``WMRParams.vector()`` order).

    Returns
    -------
    casadi.SX
        ``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)``: pose, pose rate (true kinematics
        and slip) and wheel speeds, the input of ``control_interface``.
    """
    m = build_model()
    return ca.vertcat(xp[0:3], m.pose_rate(xp, slip_rate, p_plant), xp[3:5])


def cost_rate(x, u_r, *, Q, R):
    """The running cost ``xᵀQx + u_rᵀRu_r`` of every closed loop (the rate of ``J``)."""
    return ca.bilin(ca.DM(Q), x, x) + ca.bilin(ca.DM(R), u_r, u_r)


def plant_rates(xp, tau, *, x, u_r, signals, p_plant, Q, R):
    """The plant's rate under the applied torque and the rate of the cost.

    Parameters
    ----------
    xp : casadi.SX, shape (5, 1)
        Plant state.
    tau : casadi.SX, shape (2, 1)
        Applied torque (the controller's ``u_r + u_d`` and probing, if any) [N m].
    x, u_r : casadi.SX
        The controller's error state (4) and optimal control (2), scored by the cost.
    signals : (slip_rate (3), slip_acc (3), tau_d (2))
        The exogenous signals at the time of the call (``DisturbanceSpec.expression``).
    p_plant : casadi.DM or casadi.SX, shape (10, 1)
        The plant's true parameter vector.
    Q, R : array_like
        Weights of the running cost.

    Returns
    -------
    (xp_dot, J_dot) : casadi.SX
        ``ẋp`` of the plant (equation of motion (2) with slip and τ_d) and
        :func:`cost_rate`.
    """
    slip_rate, slip_acc, tau_d = signals
    m = build_model()
    xp_dot = m.plant_rhs(xp, tau, tau_d, slip_rate, slip_acc, p_plant)
    return xp_dot, cost_rate(x, u_r, Q=Q, R=R)
