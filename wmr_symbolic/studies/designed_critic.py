"""A rich critic designed offline for the WMR, the reference the comparison scores beside LQR.

:func:`design_critic` is the offline design of :mod:`wmr_symbolic.robot.critic`
(:func:`~wmr_symbolic.robot.critic.designed_critic`: least-squares policy iteration at fixed
points, :class:`~wmr_symbolic.engines.critic_design.CriticDesigner`, on system (9) of a
scenario — its nominal model, Q, R and the reference's yaw rate — from the LQR weights on the
quadratic part, zero elsewhere) with the polynomial basis of :data:`DESIGN_DEGREES`, the basis
and initial weights of the ``designed`` preset.  It returns the design with its frozen policy
(19), ``(x, omega) -> u_r``, which any closed loop takes as its ``policy`` (as it takes the LQR
law), and the record the comparison reports.  The settings (:data:`DESIGN_SETTINGS`) and their
measurements are in :data:`wmr_symbolic.robot.critic.DESIGN_SETTINGS`.
"""

from __future__ import annotations

from dataclasses import dataclass

from wmr_symbolic.engines.critic_design import CriticDesign
from wmr_symbolic.robot.critic import DESIGN_SETTINGS, CriticSpec, designed_critic, reference_yaw_rate
from wmr_symbolic.robot.scenarios import DESIGNED_CRITIC, ScenarioConfig

__all__ = ["DESIGN_DEGREES", "DESIGN_SETTINGS", "DesignedCritic", "design_critic"]

#: Monomial degrees of the designed critic's basis of x (4 states): 4 + 10 + 20 + 35 = 65
#: weights with degrees 2, 3 and 4 (the constant and linear terms are not in a value function
#: that is zero with zero gradient at x = 0); the basis of the ``designed`` preset.
DESIGN_DEGREES = DESIGNED_CRITIC.degrees


@dataclass(frozen=True, kw_only=True, eq=False)
class DesignedCritic:
    """A critic designed offline for one scenario (:func:`design_critic`).

    Attributes
    ----------
    design : CriticDesign
        Status, weights, iterations, conditioning and HJB residuals of the design.
    policy : casadi.Function
        ``(x, omega) -> u_r``: policy (19) with the designed weights, frozen.
    degrees : tuple of int
    omega_ref : float
        The yaw rate the design holds ω at [rad/s].
    """

    design: CriticDesign
    policy: object
    degrees: tuple
    omega_ref: float

    @property
    def n_weights(self) -> int:
        return int(len(self.design.labels))

    def to_json(self) -> dict:
        """The ``designed_critic`` entry of ``compare.json``."""
        return {"degrees": list(self.degrees), "n_weights": self.n_weights,
                "omega_ref": self.omega_ref, **self.design.to_json()}


def design_critic(*, cfg: ScenarioConfig, design=None, degrees=DESIGN_DEGREES) -> DesignedCritic:
    """The critic of ``cfg`` designed offline (see the module docstring), kept per process.

    Parameters
    ----------
    cfg : ScenarioConfig
        Its nominal model, Q, R and reference.
    design : wmr_symbolic.studies.benchmark_problem.LQRDesign, optional
        The scenario's LQR design, checked: its ``omega_ref`` must be the yaw rate the design
        holds ω at (:func:`~wmr_symbolic.robot.critic.reference_yaw_rate`).
    degrees : tuple of int

    Returns
    -------
    DesignedCritic

    Raises
    ------
    wmr_symbolic.core.errors.NumericalFailure
        The design did not converge (its status and message say why).
    """
    omega = reference_yaw_rate(cfg)
    if design is not None and float(design.omega_ref) != omega:
        from wmr_symbolic.core.errors import ParameterError
        raise ParameterError(f"design.omega_ref: expected the reference yaw rate {omega:g} rad/s "
                             f"of {cfg.name!r}, found {design.omega_ref:g}")
    res, designer = designed_critic(cfg, CriticSpec(degrees=tuple(degrees)))
    return DesignedCritic(design=res, policy=designer.frozen_policy(res.W),
                          degrees=tuple(int(d) for d in degrees), omega_ref=float(omega))
