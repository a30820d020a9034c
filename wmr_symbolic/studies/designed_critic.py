"""A rich critic designed offline for the WMR, the reference the comparison scores beside LQR.

:func:`design_critic` runs least-squares policy iteration at fixed points
(:class:`~wmr_symbolic.engines.critic_design.CriticDesigner`) on system (9) of a scenario —
its nominal model, Q, R and the reference's yaw rate — with the polynomial basis of
:data:`DESIGN_DEGREES`, from the LQR weights on the quadratic part (zero elsewhere), and returns
the design with its frozen policy (19), ``(x, omega) -> u_r``, which any closed loop takes as
its ``policy`` (as it takes the LQR law).

The settings (:data:`DESIGN_SETTINGS`) are those of the feasibility study: the box
|x − (0.15, 0, 0, 0)|∞ ≤ 0.3 of the learned preset's extrapolation (the error states the runs
start from and cross), 6 points per weight, seed 0.  Measured on line_nominal from the own pose
(frozen policy, the comparison's functional): degrees 2 (10 weights) 1.034 × J*(h), 2–3 (30)
1.021, 2–4 (65) 1.0001; a box of radius 0.5 with 65 weights 1.0009.  The odd degree matters
(the tracking problem is not symmetric in x); the region decides more than the number of
points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wmr_symbolic.engines.basis import polynomial_basis
from wmr_symbolic.engines.critic_design import CriticDesign, CriticDesigner, CriticDesignSettings
from wmr_symbolic.robot.control import controller_parts
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["DESIGN_DEGREES", "DESIGN_SETTINGS", "DesignedCritic", "design_critic"]

#: Monomial degrees of the designed critic's basis of x (4 states): 4 + 10 + 20 + 35 = 65
#: weights with degrees 2, 3 and 4 (the constant and linear terms are not in a value function
#: that is zero with zero gradient at x = 0).
DESIGN_DEGREES = (2, 3, 4)

#: Where and how the critic is designed (see the module docstring for the measurements).
DESIGN_SETTINGS = CriticDesignSettings(region="box", radius=0.3,
                                       centre=np.array([0.15, 0.0, 0.0, 0.0]),
                                       points_per_weight=6.0, seed=0)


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


def design_critic(*, cfg: ScenarioConfig, design, degrees=DESIGN_DEGREES,
                  settings: CriticDesignSettings = DESIGN_SETTINGS) -> DesignedCritic:
    """Design the critic of ``cfg`` offline (see the module docstring).

    Parameters
    ----------
    cfg : ScenarioConfig
        Its nominal model, Q and R.
    design : wmr_symbolic.studies.benchmark_problem.LQRDesign
        The scenario's LQR design: its P starts the iteration and its ``omega_ref`` is the yaw
        rate of the design.
    degrees : tuple of int
    settings : CriticDesignSettings

    Returns
    -------
    DesignedCritic

    Raises
    ------
    wmr_symbolic.core.errors.NumericalFailure
        The design did not converge (its status and message say why).
    """
    adp, _ = controller_parts(cfg)
    basis = polynomial_basis(4, tuple(degrees))
    designer = CriticDesigner(system=adp.system, basis=basis, Q=cfg.controller.Q,
                              R=cfg.controller.R)
    res = designer.design(settings=settings, W0=basis.weights_from_matrix(design.P),
                          w=[design.omega_ref]).raise_for_status()
    return DesignedCritic(design=res, policy=designer.frozen_policy(res.W),
                          degrees=tuple(int(d) for d in degrees),
                          omega_ref=float(design.omega_ref))
