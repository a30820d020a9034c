"""The plant side of every WMR closed loop, and the layout of the closed-loop state.

:func:`wmr_symbolic.robot.control.control_interface` is what the controller does with a
measurement; this module is the other half of the loop, what the plant does with the torque:

* :func:`measurement`: what the controller measures of the plant state ``xp`` (the pose, its
  rate with the plant's true kinematics and slip, and the wheel speeds);
* :func:`applied_torque`: what the actuator applies of the controller's torque
  (``controller.actuator``): clipped to ±``torque_bound`` element-wise by :func:`saturate`, the
  one saturation expression of the toolkit (the guarded C controller's too), or unclipped;
* :func:`plant_rates`: the plant's rate under the applied torque (slip and τ_d included, the
  plant's true parameters) and the rate of the cost ``J = ∫ xᵀQx + u_rᵀRu_r dt`` every closed
  loop is scored with.

The single loop (:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`, and through its
``rhs_signals`` the exported step of :mod:`wmr_symbolic.studies.c_export`), the batched loop
(:class:`~wmr_symbolic.robot.batch.BatchedClosedLoop`) and the sampled plant of the NMPC
(:func:`wmr_symbolic.studies.compare.hold_function`) are built from these functions, so
their plants and actuators cannot drift apart.  They take numbers or CasADi expressions (the plant's
parameter vector is a constant of the single loop and an input of the batched one) and return
expressions: building a loop from them is the same expression graph as writing them out.

State layout
------------
``z = (xp (5), W (N), eta (2), J (1))`` (:class:`StateLayout`, :func:`state_layout` of the
number N of critic weights, the size of the critic's basis): plant state
``xp = (x_M, y_M, θ, φ̇_R, φ̇_L)``, critic weights, observer state and accumulated cost.  The
quadratic basis (N = 10) gives the 18 entries of ``z`` of the paper's controller.

Monitor layout
--------------
``monitor = (tau (2), u_r (2), x (4), d_hat (2), det_kappa (1), omega (1))``
(:data:`MONITOR_BLOCKS`, :data:`N_MONITOR`): what a closed-loop step reports of the
controller at the start of the step; ``tau`` is the applied torque (:func:`applied_torque`).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import ConfigError, ParameterError
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import ACTUATORS

__all__ = ["XP", "StateLayout", "state_layout", "MONITOR_BLOCKS", "N_MONITOR", "join_state",
           "monitor", "measurement", "saturate", "applied_torque", "saturated", "plant_rates",
           "cost_rate"]

#: Slice of the plant state ``xp`` in ``z`` (the same for every basis).
XP = slice(0, 5)


@dataclass(frozen=True)
class StateLayout:
    """Where the blocks of the closed-loop state ``z = (xp, W, eta, J)`` are, for a critic of
    ``n_weights`` weights (:func:`state_layout`).

    Attributes
    ----------
    n_weights : int
        Number of critic weights N (>= 1).
    """

    n_weights: int

    def __post_init__(self):
        n = self.n_weights
        if isinstance(n, bool) or not isinstance(n, Integral) or n < 1:
            raise ParameterError(f"n_weights: expected an integer >= 1, found {n!r}")
        object.__setattr__(self, "n_weights", int(n))

    @property
    def xp(self) -> slice:
        """Plant state (5)."""
        return XP

    @property
    def W(self) -> slice:
        """Critic weights (N)."""
        return slice(5, 5 + self.n_weights)

    @property
    def eta(self) -> slice:
        """Observer state (2)."""
        return slice(5 + self.n_weights, 7 + self.n_weights)

    @property
    def J(self) -> int:
        """Index of the accumulated cost."""
        return 7 + self.n_weights

    @property
    def nz(self) -> int:
        """Size of ``z``: N + 8."""
        return 8 + self.n_weights

    @property
    def blocks(self) -> dict:
        """name -> slice, in the order of ``z``."""
        return {"xp": self.xp, "W": self.W, "eta": self.eta, "J": slice(self.J, self.J + 1)}

    def labels(self, weight_labels) -> tuple:
        """A label per entry of ``z``: ``xp[i]``, ``W[<monomial>]`` (``weight_labels``, one per
        weight), ``eta[i]``, ``J``."""
        weight_labels = tuple(weight_labels)
        if len(weight_labels) != self.n_weights:
            raise ParameterError(f"weight_labels: expected {self.n_weights}, found "
                                 f"{len(weight_labels)}")
        return (tuple(f"xp[{i}]" for i in range(5)) + tuple(f"W[{w}]" for w in weight_labels)
                + ("eta[0]", "eta[1]", "J"))


def state_layout(n_weights: int) -> StateLayout:
    """The layout of ``z`` for a critic of ``n_weights`` weights (see :class:`StateLayout`)."""
    return StateLayout(n_weights)


#: Blocks of the monitor output of a closed-loop step: name -> slice.
MONITOR_BLOCKS: dict = {"tau": slice(0, 2), "u_r": slice(2, 4), "x": slice(4, 8),
                        "d_hat": slice(8, 10), "det_kappa": slice(10, 11),
                        "omega": slice(11, 12)}
#: Size of the monitor.
N_MONITOR: int = MONITOR_BLOCKS["omega"].stop


def join_state(xp, W, eta, J):
    """The closed-loop state (or its rate) ``z`` from its blocks, in the order of
    :class:`StateLayout`."""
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


def saturate(tau, bound):
    """``tau`` clipped to ``±bound`` element-wise: ``min(max(tau, −bound), bound)``.

    The one saturation expression of the toolkit: the simulated actuator of every closed loop
    (:func:`applied_torque`) and the exported guarded controller
    (:func:`wmr_symbolic.studies.c_export.controller_update_function`) use it, so the
    simulation clips exactly as the C code does.

    Parameters
    ----------
    tau : casadi.SX or casadi.MX, shape (2, 1)
        The controller's torque [N m].
    bound : float or casadi scalar
        The bound of each torque [N m] (> 0).

    Returns
    -------
    casadi expression, shape (2, 1)
        The applied torque [N m]; equal to ``tau`` (bit for bit) where ``|tau_i| <= bound``.
    """
    return ca.fmin(ca.fmax(tau, -bound), bound)


def applied_torque(tau, *, actuator: str, torque_bound):
    """What the actuator applies of the controller's torque ``tau`` (``controller.actuator``).

    Parameters
    ----------
    tau : casadi.SX or casadi.MX, shape (2, 1)
        The controller's torque ``u_r + u_d`` (and probing, if any) [N m].
    actuator : {"saturate", "stop"}
        ``"saturate"``: :func:`saturate` to ``±torque_bound``; ``"stop"``: ``tau`` unchanged
        (the run stops where ``max |tau_i| > torque_bound``: the loop's failure checks).
    torque_bound : float or casadi scalar
        ``controller.torque_bound`` [N m] (a run input of the batched loop).

    Returns
    -------
    casadi expression, shape (2, 1)
        The torque the plant and the observer get [N m].  A non-finite entry of ``tau`` stays
        as it is (``fmin``/``fmax`` would turn a NaN into a bound): the loop's failure checks
        then stop the run with ``non_finite_state``, where the guarded C controller rejects the
        sample (``WMR_GUARD_NONFINITE_OUTPUT``).
    """
    if actuator == "saturate":
        return ca.if_else(ca.fabs(tau) < ca.inf, saturate(tau, torque_bound), tau)
    if actuator == "stop":
        return tau
    raise ConfigError(f"controller.actuator: expected one of {', '.join(ACTUATORS)}, found "
                      f"{actuator!r}")


def saturated(tau_applied, torque_bound):
    """Whether an applied torque is at its bound: ``max |tau_i| >= torque_bound``.

    The samples where it holds are those of the ``saturation_time`` metric: with the
    ``"saturate"`` actuator exactly those whose controller torque exceeded the bound (the clip
    returns ``±torque_bound`` itself; a torque exactly at the bound counts too), with ``"stop"``
    none before the run stops.  Works on numpy arrays (``tau_applied`` of shape ``(2, K)``,
    one column per sample) and CasADi expressions (shape (2, 1)).
    """
    if isinstance(tau_applied, (ca.SX, ca.MX)):
        return ca.fmax(ca.fabs(tau_applied[0]), ca.fabs(tau_applied[1])) >= torque_bound
    return np.abs(np.asarray(tau_applied, dtype=float)).max(axis=0) >= torque_bound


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
