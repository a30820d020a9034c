"""The nominal optimum ``J*₀`` of the initial state of the paired runs, and their cost ratio to it.

Every Monte Carlo sample of ``wmr roa`` starts from the scenario's (or the user
configuration's) own initial state and runs ``mc_t_final``; every run of the ablation on the
scenarios starts from its scenario's own state and runs that scenario's own horizon.  So the
optimum of the nominal problem (no disturbance, nominal parameters) from that state is one
optimal control problem per (scenario or configuration, horizon):
:func:`nominal_optimum` solves it with :func:`~wmr_symbolic.studies.optimal_cost.optimal_cost`
at ``h``, ``h/2`` and ``h/4`` and takes its Richardson limit ``h -> 0`` with its error
estimate, exactly as ``wmr compare`` forms ``J_star_0`` (same problem settings, so with one
:class:`~wmr_symbolic.core.cache.ResultCache` the solves are shared with the comparison's).
:func:`paired_optima` lists the optima a study needs.

The ratio (:func:`with_jstar_ratio`)
    ``cost_ratio_jstar = (cost + terminal_cost) / J*₀``.  A row's ``cost`` is the running cost
    ∫₀ᵀ xᵀQx + u_rᵀRu_r dt of the run and its ``terminal_cost`` x(T)ᵀPx(T), with the
    controller's error state at the run's last valid sample and ``P`` the terminal weight of
    the ``J*`` problem (:func:`~wmr_symbolic.robot.batch_inputs.terminal_cost`, the one
    definition for the batched loop's and the NMPC's rows).  Their sum is the functional
    ``J*₀`` is the optimum of (running cost plus the LQR terminal cost over the same ``T``) and
    ``wmr compare`` scores as ``J``: for an LQR run with d_nominal compensated the ratio is
    ``wmr compare``'s ``J_LQR`` ratio (``tests/test_mc_optimum.py``).  A run that stopped has
    no ``cost`` and no ratio.  On a disturbed plant ``J*₀`` is no lower bound: the ratio says
    how far the disturbance and the model error push each controller from the nominal optimum.
    Nor is it for a run that does not compensate d_nominal (``J*₀`` is the optimum of system
    (9), which assumes that compensation): its ``u_r`` is another input, and its ratio can be
    below 1 on the nominal plant too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ConfigError, NumericalFailure, WMRTypeError
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["NominalOptimum", "nominal_optimum", "paired_optima", "with_jstar_ratio",
           "JSTAR_TEXT"]

#: What ``cost_ratio_jstar`` is, for the reports.
JSTAR_TEXT = ("`cost_ratio_jstar` = the run's cost ∫₀ᵀ xᵀQx + u_rᵀRu_r dt plus its terminal "
              "cost x(T)ᵀPx(T) (x at the run's last valid sample, P the LQR terminal weight of "
              "J*'s problem), divided by J*₀, the optimum of the same functional for the "
              "nominal problem (no disturbance, nominal parameters) from the same initial state "
              "over the same horizon T, in the limit of a continuously acting controller "
              "(Richardson from shooting intervals h, h/2, h/4, as `wmr compare`'s J_star_0; "
              "its error estimate beside it): the functional `wmr compare` scores as J.  On a "
              "disturbed plant J*₀ is no lower bound: a ratio says how far the disturbance and "
              "the model error push the controller from the nominal optimum; nor is it for a "
              "run that does not compensate d_nominal (J*₀ is the optimum of system (9), which "
              "assumes that compensation): such a run's u_r is another input, and its ratio can "
              "be below 1 even on the nominal plant")

#: Relative tolerance of the checks that a row starts from the optimum's initial state and
#: ran its horizon (both are computed from the same inputs; rounding only).
_MATCH_RTOL = 1e-9


@dataclass(frozen=True, kw_only=True)
class NominalOptimum:
    """``J*₀`` of the nominal problem from one initial state over one horizon.

    Attributes
    ----------
    scenario : str
        The scenario or configuration name.
    horizon : float
        ``T`` [s].
    pose0 : tuple of float
        Initial pose (x_M, y_M, θ) [m, m, rad].
    wheel_speeds0 : tuple of float
        Initial wheel speeds [rad/s].
    s0 : tuple of float
        Initial state of J*'s prediction model (x, θ, t), shape (6,).
    j_lqr : float
        ``x0ᵀ P x0`` of that state with the sweeps' LQR reference
        (:func:`~wmr_symbolic.robot.batch_inputs.lqr_reference`): what every row of the group
        must have as its ``j_lqr`` (the check that it started from ``s0``).
    interval : float
        Shooting interval ``h`` of the coarsest solve [s].
    j_star : float or None
        ``J*(h)``.
    j_star_0 : float or None
        ``J*₀``, the limit h -> 0 (``OptimalCostCheck.limit``); None when the problem has no
        solution (``failure``).
    error : float or None
        Its error estimate (``OptimalCostCheck.limit_error``), cost units.
    terminal_cost : float or None
        The terminal cost x(T)ᵀPx(T) of the ``h/4`` optimum.
    failure : str or None
        Why there is no ``J*₀`` (the ``NumericalFailure`` of the solve or of the initial
        state beyond κ's singular set), else None.
    """

    scenario: str
    horizon: float
    pose0: tuple
    wheel_speeds0: tuple
    s0: tuple
    j_lqr: float
    interval: float
    j_star: float | None
    j_star_0: float | None
    error: float | None
    terminal_cost: float | None
    failure: str | None

    def as_dict(self) -> dict:
        """JSON values (tuples as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def nominal_optimum(*, cfg: ScenarioConfig, horizon: float, settings=None, store=None,
                    problem_cache: dict | None = None) -> NominalOptimum:
    """``J*₀`` of the nominal problem of ``cfg`` from its own initial state over ``horizon``.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario or configuration (its pose0, wheel_speeds0, robot, reference, Q, R; a
        disturbance in it is ignored: the nominal problem).
    horizon : float
        ``T`` [s] (> 0).
    settings : ProblemSettings, optional
        The discretisation (default ``ProblemSettings()``, that of ``wmr compare``; the gap
        check must be on: ``J*₀`` needs the ``h/2`` and ``h/4`` solves).
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep the ``J*`` solutions (and the compiled interval).
    problem_cache : dict, optional
        Shared between calls with the same benchmark problem: the prediction model, the LQR
        design and the solvers (filled here).

    Returns
    -------
    NominalOptimum
        With ``failure`` set (and no ``J*₀``) when the initial state is beyond κ's singular
        set or IPOPT fails.
    """
    from wmr_symbolic.robot.batch_inputs import lqr_reference
    from wmr_symbolic.studies.benchmark_problem import (
        benchmark_model,
        lqr_design,
        problem_key,
        singularity_bound,
    )
    from wmr_symbolic.studies.compare_settings import ProblemSettings
    from wmr_symbolic.studies.optimal_cost import optimal_cost
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected a ScenarioConfig, found {type(cfg).__name__}")
    T = check_real(horizon, "horizon", positive=True)
    settings = ProblemSettings() if settings is None else settings
    if not isinstance(settings, ProblemSettings):
        raise WMRTypeError(f"settings: expected ProblemSettings, found {type(settings).__name__}")
    if not settings.gap_check:
        raise ConfigError("settings.gap_check: expected true (J*_0 is the limit of the h, h/2, "
                          "h/4 solves), found false")
    shared = {} if problem_cache is None else problem_cache
    key = problem_key(cfg)
    if shared.get("key") != key:
        shared.clear()
        shared.update(key=key, bm=benchmark_model(cfg, eps=settings.eps), design=lqr_design(cfg),
                      solvers={})
    bm, design = shared["bm"], shared["design"]
    s0 = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    P = lqr_reference(cfg)
    common = dict(scenario=cfg.name, horizon=T, pose0=tuple(float(v) for v in cfg.pose0),
                  wheel_speeds0=tuple(float(v) for v in cfg.wheel_speeds0),
                  s0=tuple(float(v) for v in s0), j_lqr=float(s0[:4] @ P @ s0[:4]),
                  interval=settings.interval)
    if s0[0] < singularity_bound(cfg)[0]:
        return NominalOptimum(**common, j_star=None, j_star_0=None, error=None,
                              terminal_cost=None,
                              failure=f"the initial state is beyond κ's singular set (e_p1 + L "
                                      f"= {s0[0] + cfg.params.L:.3g} m): no feasible control")
    try:
        js = optimal_cost(cfg=cfg, s0=s0, settings=settings, horizon=T, bm=bm, design=design,
                          check_doubling=False, solver_cache=shared["solvers"], store=store)
    except NumericalFailure as exc:
        return NominalOptimum(**common, j_star=None, j_star_0=None, error=None,
                              terminal_cost=None, failure=f"J* solve failed: {exc}")
    return NominalOptimum(**common, j_star=js.j_star.cost, j_star_0=js.limit,
                          error=js.limit_error, terminal_cost=js.j_star_quarter_h.terminal_cost,
                          failure=None)


def paired_optima(settings, *, store=None) -> dict:
    """The optima of a ``wmr roa`` study: one per (group, horizon) its paired tables use.

    Parameters
    ----------
    settings : ROASettings
    store : wmr_symbolic.core.cache.ResultCache, optional

    Returns
    -------
    dict
        ``{(scenario, horizon): NominalOptimum}``: the Monte Carlo groups (``mc_scenario``, or
        each configuration, over ``mc_t_final``) and the scenarios of the ablation on the
        scenarios (each built-in scenario of ``ablation_scenarios``, or each configuration,
        over its own ``t_final``).
    """
    from wmr_symbolic.robot.scenarios import BUILTIN
    if settings.configs:
        cfgs = [u.config for u in settings.configs]
        wanted = [(c, settings.mc_t_final) for c in cfgs] + [(c, c.t_final) for c in cfgs]
    else:
        wanted = [(BUILTIN[settings.mc_scenario], settings.mc_t_final)]
        wanted += [(BUILTIN[s], BUILTIN[s].t_final) for s in settings.ablation_scenarios]
    out: dict = {}
    problems: dict = {}
    for cfg, T in wanted:
        k = (cfg.name, float(T))
        if k not in out:
            from wmr_symbolic.studies.benchmark_problem import problem_key
            shared = problems.setdefault(problem_key(cfg), {})
            out[k] = nominal_optimum(cfg=cfg, horizon=T, store=store, problem_cache=shared)
    return out


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=_MATCH_RTOL, abs_tol=1e-12)


def with_jstar_ratio(rows, optimum: NominalOptimum) -> list:
    """The rows with ``cost_ratio_jstar = (cost + terminal_cost) / J*₀`` (None where the run
    has no cost or there is no ``J*₀``); the module docstring says what the ratio is.

    Parameters
    ----------
    rows : sequence of dict
        Sweep rows of one group (``cost``, ``terminal_cost``, ``j_lqr``, ``t_end``,
        ``status``).
    optimum : NominalOptimum
        The optimum of their initial state and horizon.

    Returns
    -------
    list of dict
        New dicts (the rows are not changed).

    Raises
    ------
    ConfigError
        A row's ``j_lqr`` is not that of the optimum's initial state (it started elsewhere),
        a run with a cost did not end at the optimum's horizon or has no ``terminal_cost``
        (a table written before the rows carried it: run the sweep again).
    """
    if not isinstance(optimum, NominalOptimum):
        raise WMRTypeError(f"optimum: expected a NominalOptimum, found {type(optimum).__name__}")
    out = []
    j0 = optimum.j_star_0
    for r in rows:
        jl = r.get("j_lqr")
        if jl is None or not _close(float(jl), optimum.j_lqr):
            raise ConfigError(f"row {r.get('run_id')!r}: expected the initial state of "
                              f"{optimum.scenario!r} (j_lqr = {optimum.j_lqr!r}), found j_lqr = "
                              f"{jl!r}")
        cost = r.get("cost")
        if cost is not None and not _close(float(r.get("t_end", math.nan)), optimum.horizon):
            raise ConfigError(f"row {r.get('run_id')!r}: expected a run over the horizon "
                              f"{optimum.horizon:g} s of J*_0, found t_end = {r.get('t_end')!r}")
        term = r.get("terminal_cost")
        if cost is not None and term is None:
            raise ConfigError(f"row {r.get('run_id')!r}: expected the terminal cost x(T)'Px(T) "
                              "of a finished run (column terminal_cost), found none")
        ratio = (None if cost is None or j0 is None or j0 <= 0
                 else (float(cost) + float(term)) / j0)
        out.append({**r, "cost_ratio_jstar": ratio})
    return out
