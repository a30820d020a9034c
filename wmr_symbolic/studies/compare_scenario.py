"""The comparison of one scenario: ADP, frozen ADP, LQR and NMPC against ``J*``.

:func:`compare_scenario` runs every controller's closed loop
(:mod:`wmr_symbolic.studies.compare`) from each initial pose, solves ``J*`` from the same
states (:mod:`wmr_symbolic.studies.optimal_cost`) and returns a :class:`ScenarioComparison`;
its :meth:`~ScenarioComparison.to_json` is the scenario's report in ``compare.json``, described
key by key by :data:`COMPARE_KEYS`.

Apples to apples
----------------
Every closed-loop cost is ``int_0^T (x^T Q x + u_r^T R u_r) dt + x(T)^T P x(T)`` with the same
``T``, ``Q``, ``R``, ``P`` and initial plant state; ``J*`` is the optimum of the same functional
over piecewise-constant ``u_r`` (intervals ``h``).  Any closed loop on the nominal plant is a
feasible control of that problem, so up to the zero-order-hold restriction (the
*discretisation gap*, estimated as ``J*(h) - J*(h/2)`` and extrapolated) and the integrator
error no closed loop can be below ``J*``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from wmr_symbolic.core.errors import NumericalFailure
from wmr_symbolic.core.progress import Prefixed, check_progress
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.robot.control import controller_parts
from wmr_symbolic.robot.scenarios import PRESETS, ScenarioConfig, with_preset
from wmr_symbolic.studies.benchmark_problem import (
    benchmark_model,
    lqr_design,
    singularity_bound,
)
from wmr_symbolic.studies.compare import RHCRun, _scored_config, closed_loop_cost
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.compare_slices import slice_arrays, slice_costs
from wmr_symbolic.studies.compare_study import HorizonStudy, cached_rhc_run, horizon_study
from wmr_symbolic.studies.optimal_cost import OptimalCostCheck, optimal_cost

__all__ = ["COMPARE_KEYS", "PRESET_TAGS", "HJBResiduals", "PoseComparison",
           "ScenarioComparison", "compare_scenario", "disturbed", "initial_poses"]

#: Suffix of each preset's keys in the report (``J_ADP`` = paper, ``J_ADP_learned`` = learned).
PRESET_TAGS = tuple("" if p == "paper" else f"_{p}" for p in PRESETS)

#: Documented keys of ``compare.json`` (per scenario unless marked; settings by their flat names,
#: :data:`~wmr_symbolic.studies.compare_settings.FLAT_NAMES`).
COMPARE_KEYS = {
    "horizon_s": "T = the scenario's t_final [s]; every cost is int_0^T (x'Qx + u_r'R u_r) dt "
                 "+ x(T)' P x(T) with the LQR P",
    "interval_s": "shooting interval h of J* and sampling period of the RHC [s]",
    "lqr": "K (2x4), P (4x4), weights (quadratic basis), omega_ref [rad/s], Riccati residuals",
    "initial_states": "list, one entry per initial pose: pose0, s0 = (x, theta, t), costs "
                      "{J_star, J_ADP, J_ADP_frozen (paper preset), J_ADP_learned, "
                      "J_ADP_learned_frozen (learned preset), J_LQR, J_NMPC, J_LQR_quadratic}, "
                      "ratios (cost / J_star), critic_value W'Phi(x0) of each preset's final "
                      "weights, final_weights per preset, statuses; null = not computed (the "
                      "reason is in 'notes')",
    "presets": "the controller presets compared (wmr_symbolic.robot.scenarios.PRESETS)",
    "J_star_check": "own x0 only: J*(2T) and the relative change of the doubling; J*(h/2) and the "
                    "discretisation-gap estimate J*(h) - J*(h/2) and the Richardson "
                    "extrapolation J*(h/2) - gap/3 (O(h^2) zero-order-hold error)",
    "rhc": "own x0 only: status, solve-time median/max [s], mean iterations, number of failed "
           "solves (a failed solve ends the run and its cost is null)",
    "hjb_residual": "statistics of adp.hjb_residual(x, W, omega_ref) on sampled states for each "
                    "preset's final weights (own x0) and for the LQR weights: mean |r|, median "
                    "|r|, p95 |r|, max |r|, and the same relative to x'Qx + u_r'R u_r",
    "weights": "final weights of each preset (own x0) and the LQR quadratic-basis weights, and "
               "their labels",
    "horizon_study": "study scenario only (CompareSettings.study_scenario): J_NMPC / J* of the "
                     "receding horizon (rhc mode) against its horizon H and sample time h, over "
                     "t_final_s from the own pose; J_star at the comparison's interval and "
                     "J_star_by_sample = J*(h) of controls held for h",
    "notes": "strings: what was not computed and why; caveats",
}


def _stats(a):
    a = np.abs(np.asarray(a, dtype=float))
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


@dataclass(frozen=True, kw_only=True, eq=False)
class HJBResiduals:
    """HJB residuals ``adp.hjb_residual(x, W, omega_ref)`` on sampled states, per weight set.

    Attributes
    ----------
    absolute : dict of str to numpy.ndarray, shape (hjb_samples,)
        Per weight set (each preset's final weights, then ``"lqr"``), in cost-rate units.
    relative : dict of str to numpy.ndarray, shape (hjb_samples,)
        The same divided by ``x'Qx + u_r'R u_r`` of the set's policy.
    """

    absolute: dict
    relative: dict

    def to_json(self) -> dict:
        """``{set: {"absolute": stats, "relative": stats}}`` with mean, median, p95 and max of
        ``|r|``."""
        return {k: {"absolute": _stats(self.absolute[k]), "relative": _stats(self.relative[k])}
                for k in self.absolute}


def _hjb_residuals(cfg, design, W_learned, *, samples, seed) -> HJBResiduals:
    adp, _ = controller_parts(_scored_config(cfg))
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.2, 0.5, samples), rng.uniform(-0.5, 0.5, samples),
                         rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.5, 0.5, samples)])
    Q, R = cfg.controller.Q, cfg.controller.R
    absolute, relative = {}, {}
    pol = adp.policy.map(samples)
    res_f = adp.hjb_residual.map(samples)
    sets = [(p, np.asarray(W)) for p, W in W_learned.items()] + [("lqr", design.weights)]
    for name, W in sets:
        r = np.array(res_f(X.T, W, design.omega_ref)).ravel()
        u = np.array(pol(X.T, W, design.omega_ref)).T
        scale = np.einsum("ij,jk,ik->i", X, Q, X) + np.einsum("ij,jk,ik->i", u, R, u)
        absolute[name] = r
        relative[name] = r / scale
    return HJBResiduals(absolute=absolute, relative=relative)


@dataclass(frozen=True, kw_only=True, eq=False)
class PoseComparison:
    """Every controller and ``J*`` from one initial pose.

    Attributes
    ----------
    pose0 : tuple of float
        ``(x_M, y_M, theta)`` [m, m, rad].
    s0 : numpy.ndarray, shape (6,)
        The benchmark problem's initial state ``(x, theta, t)``.
    costs : dict of str to float or None
        ``J_star``, ``J_ADP<tag>``, ``J_ADP<tag>_frozen`` per preset, ``J_LQR``, ``J_NMPC``,
        ``J_LQR_quadratic`` (cost units; None: not computed or the run failed).
    statuses : dict of str to str or None
        Per closed loop and ``J_star``.
    critic_value : dict of str to float
        ``W'Phi(x0)`` of each preset's final weights.
    final_weights : dict of str to list of float
        Each preset's final critic weights (10,).
    check : OptimalCostCheck or None
        Own pose only: ``J*`` with the doubling check and the discretisation gap.
    rhc : dict or None
        Own pose only, with the receding horizon: the ``rhc`` entry of the report.
    """

    pose0: tuple
    s0: np.ndarray
    costs: dict
    statuses: dict
    critic_value: dict
    final_weights: dict
    check: OptimalCostCheck | None = None
    rhc: dict | None = None

    @property
    def ratios(self) -> dict:
        """Each cost but ``J_star`` divided by ``J_star`` (None where the cost is)."""
        J = self.costs["J_star"]
        return {k: (None if v is None else v / J) for k, v in self.costs.items() if k != "J_star"}

    def to_json(self) -> dict:
        """The entry of ``initial_states`` in ``compare.json``."""
        out = {"pose0": list(self.pose0), "s0": [float(v) for v in self.s0],
               "costs": self.costs, "ratios": self.ratios, "critic_value": self.critic_value,
               "statuses": self.statuses, "final_weights": self.final_weights}
        if self.check is not None:
            out["J_star_check"] = self.check.to_report()
            if self.rhc is not None:
                out["rhc"] = self.rhc
        return out


@dataclass(frozen=True, kw_only=True, eq=False)
class ScenarioComparison:
    """The comparison of one scenario (:func:`compare_scenario`).

    Attributes
    ----------
    scenario : str
    horizon : float
        ``T`` = the scenario's ``t_final`` [s].
    interval : float
        ``h`` of ``J*`` and sampling period of the receding horizon [s].
    disturbed : bool
        The closed loops ran on a disturbed plant (``J*`` is then no lower bound).
    lqr : dict
        :meth:`~wmr_symbolic.studies.benchmark_problem.LQRDesign.to_json` of the design.
    initial_states : tuple of PoseComparison
        The scenario's own pose first.
    hjb : HJBResiduals
        With the own pose's final weights.
    weights : dict of str to list of float
        Each preset's final weights from the own pose.
    presets : dict of str to str
        The presets compared and what they are.
    consistency_error : float
        ``BenchmarkModel.consistency_error``.
    notes : tuple of str
        What was not computed and why; caveats.
    horizon_study : HorizonStudy or None
        The study scenario's horizon study.
    slices : dict
        The value-function slices of the plots
        (:func:`~wmr_symbolic.studies.compare_slices.slice_arrays`), ``{}`` without them.
    """

    scenario: str
    horizon: float
    interval: float
    disturbed: bool
    lqr: dict
    initial_states: tuple
    hjb: HJBResiduals
    weights: dict
    presets: dict
    consistency_error: float
    notes: tuple = ()
    horizon_study: HorizonStudy | None = None
    slices: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The scenario's report in ``compare.json`` (keys: :data:`COMPARE_KEYS`)."""
        out = {"scenario": self.scenario, "horizon_s": self.horizon, "interval_s": self.interval,
               "disturbed": self.disturbed, "lqr": dict(self.lqr),
               "initial_states": [e.to_json() for e in self.initial_states],
               "hjb_residual": self.hjb.to_json(),
               "weights": {"labels": list(quadratic_basis(4).labels), **self.weights,
                           "lqr": self.lqr["weights"]},
               "presets": dict(self.presets), "model_consistency_error": self.consistency_error,
               "notes": list(self.notes)}
        if self.horizon_study is not None:
            out["horizon_study"] = self.horizon_study.to_json()
        return out

    def arrays(self) -> dict:
        """The plot data of :attr:`CompareResult.arrays`: ``{"slices": ..., "hjb": relative
        residuals}``."""
        return {"slices": self.slices, "hjb": self.hjb.relative}


def disturbed(cfg: ScenarioConfig) -> bool:
    """Whether the closed loops of ``cfg`` run on a disturbed plant (slip, tau_d or scaling)."""
    return cfg.disturbance.active or bool(cfg.plant_scale)


def initial_poses(cfg: ScenarioConfig, settings: CompareSettings) -> list[tuple]:
    """The scenario's own pose first, then the extra poses that differ from it."""
    return [tuple(cfg.pose0)] + [p for p in settings.grid.extra_poses
                                 if tuple(p) != tuple(cfg.pose0)]


def _rhc_entry(rhc: RHCRun, settings: CompareSettings) -> dict:
    """The ``rhc`` entry of the own pose."""
    ok = rhc.solve_times[rhc.solve_times >= 0]
    return {"status": rhc.status, "failure": rhc.failure, "mode": settings.rhc.mode,
            "solver": "hpipm (RTI)" if settings.rhc.mode == "rti" else settings.rhc.solver,
            "horizon_s": settings.rhc.horizon, "sample_s": settings.problem.interval,
            "solve_time_median_s": float(np.median(ok[1:] if ok.size > 1 else ok)),
            "solve_time_max_s": float(ok.max()), "first_solve_time_s": float(ok[0]),
            "iterations_mean": float(rhc.iterations.mean()),
            "failed_solves": int(sum(s not in ("Solve_Succeeded", "qp_solved")
                                     for s in rhc.statuses)),
            "steps": int(len(rhc.statuses))}


def _closed_loops(cfg, design, store) -> dict:
    """One compiled loop per controller, shared by every initial pose."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loops = {preset: WMRClosedLoop(_scored_config(with_preset(cfg, preset)), build_cache=store)
             for preset in PRESETS}
    # a frozen critic has no update law: one loop serves both presets' weights
    loops["frozen"] = WMRClosedLoop(_scored_config(cfg, learning=False), build_cache=store)
    loops["lqr"] = WMRClosedLoop(_scored_config(cfg, learning=False), policy=design.policy,
                                 build_cache=store)
    return loops


def compare_scenario(*, cfg: ScenarioConfig, settings: CompareSettings | None = None,
                     progress=None, with_rhc: bool = True,
                     problem_cache: dict | None = None,
                     with_study: bool = True, store=None,
                     with_slices: bool = True) -> ScenarioComparison:
    """Compare ADP, frozen ADP, LQR, NMPC and J* on one scenario.

    Parameters
    ----------
    cfg : ScenarioConfig
    settings : CompareSettings, optional
    progress : wmr_symbolic.core.progress.Reporter, optional
        One step per unit of work, the note prefixed with the scenario's name
        (:func:`~wmr_symbolic.studies.compare_run.progress_steps` counts them).
    with_rhc : bool
        Run the receding-horizon closed loop (own initial state only).
    problem_cache : dict, optional
        Shared between scenarios with the same
        :func:`~wmr_symbolic.studies.benchmark_problem.problem_key`: the prediction model, the
        LQR design and the ``J*`` solvers (which remember their solutions per initial state).
        ``settings`` must be the same for every scenario that shares it.
    with_study : bool
        Run the horizon study here when ``cfg`` is ``settings.grid.study_scenario`` (with the
        RHC); :func:`~wmr_symbolic.studies.compare_run.run_compare` runs it as a task of its
        own instead.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse ``J*`` solutions and the NMPC closed loop of earlier runs and keep new ones, and
        keep the compiled closed loops and RTI linearisation (the report is the same either
        way).
    with_slices : bool
        Compute the value-function slices here
        (:func:`~wmr_symbolic.studies.compare_slices.slice_costs`); ``run_compare`` computes
        them as tasks of their own instead.

    Returns
    -------
    ScenarioComparison
    """
    settings = settings or CompareSettings()
    tick = Prefixed(check_progress(progress), cfg.name)
    is_disturbed = disturbed(cfg)
    shared = {} if problem_cache is None else problem_cache
    if "bm" not in shared:
        shared.update(bm=benchmark_model(cfg, eps=settings.problem.eps), design=lqr_design(cfg),
                      solvers={})
    bm, design = shared["bm"], shared["design"]
    notes = []
    if is_disturbed:
        notes.append("disturbed plant: J* is the optimum of the *nominal* benchmark problem and "
                     "is no lower bound here; ratios only show how far the disturbance pushes "
                     "each controller (all use the same observer and compensation)")
    cache: dict = shared["solvers"]
    loops: dict = {}
    entries, W_own = [], None
    for i, pose in enumerate(initial_poses(cfg, settings)):
        own = i == 0
        xp0 = np.r_[pose, cfg.wheel_speeds0]
        s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
        lo = singularity_bound(cfg)[0]
        if s0[0] < lo:
            # every path to e = 0 crosses e_p1 + L = 0, where kappa is singular: no feasible
            # control of system (9) exists from here (and no closed loop through it is valid)
            msg = (f"starts beyond kappa's singular set (e_p1 + L = {s0[0] + cfg.params.L:.3g} m "
                   f"< kappa_margin = {cfg.controller.kappa_margin:g} m): the benchmark problem "
                   "has no feasible control from it")
            if own:
                raise NumericalFailure("singular_kappa", f"own initial pose {list(pose)} {msg}",
                                       where="compare", state=s0)
            notes.append(f"pose {list(pose)}: {msg}; pose skipped")
            tick.update(1, "J* infeasible")
            tick.update(1, "skipped")
            continue
        try:
            js = optimal_cost(cfg=cfg, s0=s0,
                              settings=replace(settings.problem,
                                               gap_check=settings.problem.gap_check and own),
                              bm=bm, design=design, check_doubling=own, solver_cache=cache,
                              store=store)
        except NumericalFailure as exc:
            if own:
                raise
            notes.append(f"pose {list(pose)}: J* solve failed ({exc}); pose skipped, not used")
            tick.update(1, "J* failed")
            tick.update(1, "skipped")
            continue
        tick.update(1, "J*")
        if not loops:
            loops = _closed_loops(cfg, design, store)
        adps, frozens, Ws = {}, {}, {}
        for preset in PRESETS:
            adps[preset] = closed_loop_cost(loop=loops[preset].with_initial_state(pose0=pose),
                                            design=design)
            Ws[preset] = list(adps[preset].final_weights)
            frozens[preset] = closed_loop_cost(
                loop=loops["frozen"].with_initial_state(pose0=pose, W0=Ws[preset]), design=design)
        lq = closed_loop_cost(loop=loops["lqr"].with_initial_state(pose0=pose), design=design)
        tick.update(1, "closed loops")
        rhc = None
        if with_rhc and own:
            rhc = cached_rhc_run(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose,
                                 cache=shared, store=store)
            tick.update(1, "RHC")
        if own:
            W_own = Ws

        costs = {"J_star": js.j_star.cost}
        statuses = {}
        for preset, tag in zip(PRESETS, PRESET_TAGS):
            costs[f"J_ADP{tag}"] = adps[preset].ok_cost
            costs[f"J_ADP{tag}_frozen"] = frozens[preset].ok_cost
            statuses[f"ADP{tag}"] = adps[preset].status
            statuses[f"ADP{tag}_frozen"] = frozens[preset].status
        costs.update({"J_LQR": lq.ok_cost, "J_NMPC": rhc.cost if rhc is not None else None,
                      "J_LQR_quadratic": float(s0[:4] @ design.P @ s0[:4])})
        statuses.update({"LQR": lq.status, "NMPC": None if rhc is None else rhc.status,
                         "J_star": js.j_star.status})
        adp_parts, _ = controller_parts(_scored_config(cfg))
        entries.append(PoseComparison(
            pose0=tuple(pose), s0=s0, costs=costs, statuses=statuses,
            critic_value={p: float(adp_parts.critic_value(s0[:4], Ws[p])) for p in PRESETS},
            final_weights=Ws, check=js if own else None,
            rhc=None if rhc is None else _rhc_entry(rhc, settings)))
        if not own:
            notes.append(f"pose {list(pose)}: NMPC closed loop, J*(2T) and J*(h/2) computed for "
                         "the scenario's own initial state only (run time)")
    hjb = _hjb_residuals(cfg, design, W_own, samples=settings.grid.hjb_samples,
                         seed=settings.grid.seed)
    tick.update(1, "HJB")
    study = None
    if with_rhc and settings.grid.study_scenario == cfg.name and with_study:
        study = horizon_study(cfg=cfg, bm=bm, design=design, settings=settings,
                              solver_cache=cache, store=store)
        tick.update(1, "horizon study")
    slices = {}
    if with_slices and settings.grid.slice_points and not is_disturbed:
        costs_along = slice_costs(cfg=cfg, settings=settings, bm=bm, design=design,
                                  solver_cache=cache, store=store, progress=tick)
        slices = slice_arrays(cfg=cfg, design=design, weights=W_own, costs=costs_along)
        notes.extend(costs_along.notes)
    return ScenarioComparison(
        scenario=cfg.name, horizon=cfg.t_final, interval=settings.problem.interval,
        disturbed=is_disturbed, lqr=design.to_json(), initial_states=tuple(entries), hjb=hjb,
        weights=W_own, presets={p: PRESETS[p][0] for p in PRESETS},
        consistency_error=bm.consistency_error, notes=tuple(notes), horizon_study=study,
        slices=slices)


def with_parts(comparison: ScenarioComparison, *, slices: dict | None = None,
               notes=(), horizon_study: HorizonStudy | None = None) -> ScenarioComparison:
    """``comparison`` with the slices (and their notes) or the horizon study that
    ``run_compare`` computed in tasks of their own."""
    changes: dict = {}
    if slices is not None:
        changes.update(slices=slices, notes=comparison.notes + tuple(notes))
    if horizon_study is not None:
        changes["horizon_study"] = horizon_study
    return replace(comparison, **changes)
