"""The controllers the sweeps and the region-of-attraction maps compare, by name.

:data:`CONTROLLERS` are the built-in ones (the ``controller`` sweep key; one map each in
``wmr roa``): the paper's ADP, the learned preset and LQR.  A user's configuration runs as
:data:`CONFIGURED`, exactly as configured, beside the LQR of its robot.  Each
:class:`Controller` says how it changes a scenario and which fixed policy, if any, replaces the
critic's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

__all__ = ["Controller", "CONTROLLERS", "CONFIGURED", "CONFIG_CONTROLLERS", "controller_of"]


def _frozen_critic(cfg):
    # the critic does not act (fixed policy, W frozen): no extrapolation to build
    return replace(cfg, controller=replace(cfg.controller, learning=False, extrapolation=None))


def _learned_preset(cfg):
    from wmr_symbolic.robot.scenarios import PRESETS
    return replace(cfg, controller=replace(cfg.controller, **PRESETS["learned"][1]))


def _lqr_policy(cfg):
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    return lqr_design(cfg).policy


@dataclass(frozen=True, kw_only=True)
class Controller:
    """A controller the sweeps and region-of-attraction maps can compare.

    Attributes
    ----------
    description : str
        One line for the reports.
    configure : callable
        ``configure(cfg) -> cfg``: the scenario's settings for this controller (e.g. a
        frozen critic, another preset of ADP settings).
    policy : callable
        ``policy(cfg) -> casadi.Function or None``: a fixed law replacing the critic's policy
        (19), as ``WMRClosedLoop(policy=...)``; None keeps the critic.
    """

    description: str
    configure: Callable = lambda cfg: cfg
    policy: Callable = lambda cfg: None


#: Controllers by name (the ``controller`` sweep key, and one map each in ``wmr roa``); all use
#: the scenario's observer (22) and compensation (21).  One more controller is one more entry
#: (the batched loop handles every ADP setting but ``weight_bound``).
CONTROLLERS: dict[str, Controller] = {
    "paper": Controller(description="the paper's online ADP, update law (18), policy (19)"),
    "learned": Controller(description="the learned preset: law (18) + Bellman-error "
                                      "extrapolation with a Gauss-Newton gain",
                          configure=_learned_preset),
    "lqr": Controller(description="LQR of (9) linearised at x = 0, omega = omega_ref (critic "
                                  "frozen)", configure=_frozen_critic, policy=_lqr_policy),
}

#: The controller of a user configuration: its own settings, exactly as configured.
CONFIGURED = "configured"
#: The controllers of a user configuration's maps: its own and its robot's LQR.
CONFIG_CONTROLLERS: dict[str, Controller] = {
    CONFIGURED: Controller(description="the configuration's own controller, exactly as "
                                       "configured (gains, extrapolation, observer)"),
    "lqr": CONTROLLERS["lqr"],
}


def controller_of(name: str) -> Controller:
    """The :class:`Controller` of ``name``: :data:`CONFIGURED` or a key of :data:`CONTROLLERS`."""
    return CONFIG_CONTROLLERS[name] if name == CONFIGURED else CONTROLLERS[name]
