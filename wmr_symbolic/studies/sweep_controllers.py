"""The controllers the sweeps and the region-of-attraction maps compare, by name.

:data:`CONTROLLERS` are the built-in ones (the ``controller`` sweep key; one map each in
``wmr roa`` and one arm of its paired Monte Carlo study): the paper's ADP, the learned preset,
the designed rich critic, LQR and the NMPC (real-time iteration).  A user's configuration runs
as :data:`CONFIGURED`, exactly as configured, beside the LQR and the NMPC of its robot.  Each
:class:`Controller` says how it changes a scenario and which fixed policy, if any, replaces the
critic's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

__all__ = ["Controller", "CONTROLLERS", "CONFIGURED", "CONFIG_CONTROLLERS", "controller_of",
           "OBSERVER_OFF_GAIN", "NMPC"]

#: The observer gain [1/s] of a run with ``observer = false``: gain 0 is the observer switched
#: off (``controller.observer_gain = 0``): with ρ(x) = 0 the observer's η̇ = 0, so the estimate
#: d_hat = eta stays at d_hat(0) = 0 and the compensation of d_hat is zero exactly
#: (``tests/test_paired.py`` checks the final estimate).
OBSERVER_OFF_GAIN = 0.0


#: The ``controller`` name of the NMPC: its runs are the compiled receding-horizon loop of
#: :mod:`wmr_symbolic.studies.sweep_nmpc`, not a batched ADP/LQR loop.
NMPC = "nmpc"

def _frozen_critic(cfg):
    # the critic does not act (fixed policy, W frozen): no extrapolation to build
    return replace(cfg, controller=replace(cfg.controller, learning=False, extrapolation=None))


def _learned_preset(cfg):
    from wmr_symbolic.robot.scenarios import PRESETS
    return replace(cfg, controller=replace(cfg.controller, **PRESETS["learned"][1]))


def _designed_preset(cfg):
    # another basis: the designed critic's own initial weights (as with_preset), the name kept
    from wmr_symbolic.robot.scenarios import PRESETS
    return replace(cfg, controller=replace(cfg.controller, **PRESETS["designed"][1]), W0=None)


def _nmpc(cfg):
    # the NMPC's own settings (d_nominal compensated: its prediction model is system (9));
    # its runs are not a batched closed loop (run_closed_loop_batch hands them to sweep_nmpc)
    from wmr_symbolic.studies.sweep_nmpc import nmpc_configure
    return nmpc_configure(cfg)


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
    "designed": Controller(description="the designed preset: 65-weight polynomial critic "
                                       "designed offline, refined online by Bellman-error "
                                       "extrapolation", configure=_designed_preset),
    "lqr": Controller(description="LQR of (9) linearised at x = 0, omega = omega_ref (critic "
                                  "frozen)", configure=_frozen_critic, policy=_lqr_policy),
    NMPC: Controller(description="NMPC, real-time iteration (one Gauss-Newton QP per 0.1 s "
                                 "sample, 2 s horizon, LQR tail) on the nominal model (9), "
                                 "d_nominal compensated, observer (22) and compensation (21) as "
                                 "the ADP (wmr_symbolic.studies.sweep_nmpc)", configure=_nmpc),
}

#: The controller of a user configuration: its own settings, exactly as configured.
CONFIGURED = "configured"
#: The controllers of a user configuration's maps: its own and its robot's LQR.
CONFIG_CONTROLLERS: dict[str, Controller] = {
    CONFIGURED: Controller(description="the configuration's own controller, exactly as "
                                       "configured (gains, extrapolation, observer)"),
    "lqr": CONTROLLERS["lqr"],
    NMPC: CONTROLLERS[NMPC],
}


def controller_of(name: str) -> Controller:
    """The :class:`Controller` of ``name``: :data:`CONFIGURED` or a key of :data:`CONTROLLERS`."""
    return CONFIG_CONTROLLERS[name] if name == CONFIGURED else CONTROLLERS[name]
