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

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np

from wmr_symbolic.core.errors import ConfigError, NumericalFailure
from wmr_symbolic.core.progress import Prefixed, check_progress
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.robot.control import controller_parts
from wmr_symbolic.robot.outcome import convergence_time, run_outcome
from wmr_symbolic.robot.scenarios import PRESETS, ScenarioConfig, with_preset
from wmr_symbolic.studies.benchmark_problem import (
    benchmark_model,
    lqr_design,
    problem_key,
    singularity_bound,
)
from wmr_symbolic.studies.compare import RHCRun, _scored_config, closed_loop_cost
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.compare_slices import slice_arrays, slice_costs
from wmr_symbolic.studies.compare_study import HorizonStudy, cached_rhc_run, horizon_study
from wmr_symbolic.studies.designed_critic import design_critic
from wmr_symbolic.studies.optimal_cost import OptimalCostCheck, optimal_cost

__all__ = ["COMPARE_KEYS", "PRESET_TAGS", "HJBResiduals", "PoseComparison",
           "ScenarioComparison", "compare_scenario", "disturbed", "initial_poses"]

def preset_tag(preset: str) -> str:
    """Suffix of a preset's keys in the report (``J_ADP`` = paper, ``J_ADP_learned`` =
    learned)."""
    return "" if preset == "paper" else f"_{preset}"


#: Suffix of each preset's keys in the report, in the order of PRESETS.
PRESET_TAGS = tuple(preset_tag(p) for p in PRESETS)

#: Documented keys of ``compare.json`` (per scenario unless marked; settings by their flat names,
#: :data:`~wmr_symbolic.studies.compare_settings.FLAT_NAMES`).
COMPARE_KEYS = {
    "horizon_s": "T = the scenario's t_final [s]; every cost is int_0^T (x'Qx + u_r'R u_r) dt "
                 "+ x(T)' P x(T) with the LQR P",
    "interval_s": "shooting interval h of J* and sampling period of the RHC [s]",
    "lqr": "K (2x4), P (4x4), weights (quadratic basis), omega_ref [rad/s], Riccati residuals",
    "initial_states": "list, one entry per initial pose: pose0, s0 = (x, theta, t), costs "
                      "{J_star, J_ADP, J_ADP_frozen (paper preset), J_ADP_learned, "
                      "J_ADP_learned_frozen (learned preset), J_designed (the critic designed "
                      "offline, frozen), J_LQR, J_NMPC, J_LQR_quadratic, "
                      "J_star_0 = the limit h -> 0 of J_star (Richardson from h, h/2, h/4)}, "
                      "ratio_reference (J_star_0, or J_star without the gap check), ratios (cost / "
                      "the reference; J_star's own entry is J*(h) / J*_0, what holding the "
                      "inputs for h costs), ratios_sampled (cost / J_star), critic_value W'Phi(x0) of each preset's final "
                      "weights (the critic's estimate of the cost from x0; J_LQR_quadratic = "
                      "x0'Px0 is the LQR's), final_weights per preset, statuses (the outcome of "
                      "each run, wmr_symbolic.robot.outcome.run_outcome); null = not computed or "
                      "the run stopped (the reason is in 'notes' or the status). Only the "
                      "scenario's controllers have keys: every preset for a built-in scenario, "
                      "the configured one for a configuration file",
    "presets": "the controller presets compared (wmr_symbolic.robot.scenarios.PRESETS)",
    "controllers": "per preset, the ADP controller scored: name, preset, source (built-in or "
                   "the configuration file), description, the effective controller settings "
                   "(the scored run adds compensate_nominal = true), W0, d_hat0",
    "source": "built-in, or the configuration file of the scenario",
    "pose_checks": "the verification of each extra pose (wmr_symbolic.studies.pose_set): pose, "
                   "verified, status, reason and the J* values of the check; only verified "
                   "poses are in initial_states",
    "operations": "CasADi SX operations of each closed loop's controller per control sample "
                  "(controller, observer and critic update), by status key",
    "dt_s": "the control sample of the ADP and LQR closed loops [s]",
    "designed_critic": "the critic designed offline for the scenario's problem "
                       "(wmr_symbolic.studies.designed_critic: least-squares policy iteration, "
                       "polynomial basis of degrees 2-4): status, weights and labels, "
                       "iterations, condition number and residual of the regression, HJB "
                       "residuals at the points and on held-out states, the point settings; "
                       "J_designed is its frozen policy's closed loop",
    "problem": "SHA-256 of the benchmark problem's key: scenarios with the same one share J* "
               "(a disturbed twin is folded into its nominal scenario in compare.md)",
    "J_star_check": "own x0 only: J*(2T) and the relative change of the doubling; J*(h/2) and the "
                    "discretisation-gap estimate J*(h) - J*(h/2) and the Richardson "
                    "extrapolation J*(h/2) - gap/3 (O(h^2) zero-order-hold error); J*(h/4), "
                    "J_star_limit = J*(h/4) - (J*(h/2) - J*(h/4))/3 = J*_0, its error "
                    "estimate (distance from the coarser extrapolation) and the observed order "
                    "log2 of the ratio of successive differences (2 for O(h^2))",
    "rhc": "own x0 only (the NMPC runs from every pose: J_NMPC and its status per pose): "
           "status, solve-time median/max [s], mean iterations, number of failed solves (a "
           "failed solve ends the run and its cost is null)",
    "hjb_residual": "statistics of adp.hjb_residual(x, W, omega_ref) on sampled states for each "
                    "preset's final weights (own x0), for the LQR weights and (with the "
                    "designed preset's basis) for the critic designed offline ('designed "
                    "critic', its weights before any refinement): mean |r|, median "
                    "|r|, p95 |r|, max |r|, and the same relative to x'Qx + u_r'R u_r",
    "weights": "final weights of each preset (own x0) and the LQR quadratic-basis weights, and "
               "their labels (the quadratic basis'; labels_by_preset: each preset's basis, when "
               "a preset has another one)",
    "horizon_study": "study scenario only (CompareSettings.study_scenario): J_NMPC / J* of the "
                     "receding horizon (rhc mode) against its horizon H and sample time h, over "
                     "t_final_s from the own pose; J_star at the comparison's interval and "
                     "J_star_by_sample = J*(h) of controls held for h",
    "notes": "strings: what was not computed and why; caveats",
}


def _quadratic_config(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` with the quadratic critic basis (the basis of the LQR weights)."""
    from wmr_symbolic.robot.critic import DEFAULT_W0, CriticSpec
    if cfg.controller.critic.quadratic:
        return cfg
    return replace(cfg, controller=replace(cfg.controller, critic=CriticSpec()), W0=DEFAULT_W0)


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


def _hjb_residuals(cfg, design, W_learned, *, samples, seed, controllers=None,
                   offline=None) -> HJBResiduals:
    # each preset's weights with its own critic basis; the LQR's with the quadratic one; the
    # offline design's (``offline``, its weights) with the basis of the designed preset, when
    # that preset is compared (its basis is the design's)
    adp_of = {p: controller_parts(_scored_config(cfg if controllers is None else controllers[p]))[0]
              for p in W_learned}
    adp_of["lqr"] = controller_parts(_quadratic_config(_scored_config(cfg)))[0]
    extra = []
    if offline is not None and "designed" in adp_of and (
            adp_of["designed"].basis.size == len(offline)):
        adp_of["designed critic"] = adp_of["designed"]
        extra = [("designed critic", np.asarray(offline, dtype=float))]
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.2, 0.5, samples), rng.uniform(-0.5, 0.5, samples),
                         rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.5, 0.5, samples)])
    Q, R = cfg.controller.Q, cfg.controller.R
    absolute, relative = {}, {}
    sets = [(p, np.asarray(W)) for p, W in W_learned.items()] + [("lqr", design.weights)] + extra
    for name, W in sets:
        pol = adp_of[name].policy.map(samples)
        res_f = adp_of[name].hjb_residual.map(samples)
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
        ``J_star`` (inputs held for ``h``), ``J_star_0`` (its limit ``h -> 0``,
        :attr:`OptimalCostCheck.limit`; None without the gap check), ``J_ADP<tag>``,
        ``J_ADP<tag>_frozen`` per preset, ``J_LQR``, ``J_NMPC``, ``J_LQR_quadratic`` (cost
        units; None: not computed or the run failed).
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
    def reference(self) -> str:
        """The optimum the :attr:`ratios` divide by: ``"J_star_0"`` (the limit ``h -> 0``,
        the optimum of a controller that acts continuously) where it was computed, else
        ``"J_star"`` (the optimum over inputs held for ``h``)."""
        return "J_star_0" if self.costs.get("J_star_0") is not None else "J_star"

    @property
    def ratios(self) -> dict:
        """Each closed-loop cost, and ``J_star`` itself, divided by :attr:`reference` (None
        where the cost is)."""
        J = self.costs[self.reference]
        return {k: (None if v is None else v / J) for k, v in self.costs.items()
                if k not in ("J_star_0", self.reference)}

    @property
    def ratios_sampled(self) -> dict:
        """Each closed-loop cost divided by ``J_star`` (inputs held for ``h``)."""
        J = self.costs["J_star"]
        return {k: (None if v is None else v / J) for k, v in self.costs.items()
                if k not in ("J_star", "J_star_0")}

    def to_json(self) -> dict:
        """The entry of ``initial_states`` in ``compare.json``."""
        out = {"pose0": list(self.pose0), "s0": [float(v) for v in self.s0],
               "costs": self.costs, "ratio_reference": self.reference, "ratios": self.ratios,
               "ratios_sampled": self.ratios_sampled, "critic_value": self.critic_value,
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
    controllers : dict of str to dict
        Per preset, the ADP controller scored (:func:`controller_settings`: its name, source and
        effective settings).
    pose_checks : tuple of dict
        The verification of every extra pose (:class:`~wmr_symbolic.studies.pose_set.PoseCheck`
        ``.to_json()``, or a pose beyond the singular set): verified poses are scored, the others
        are not.
    operations : dict of str to int
        CasADi operations of each closed loop's controller per control sample (its SX
        instruction count: controller, observer and critic update), by the status key
        (``ADP<tag>``, ``ADP<tag>_frozen``, ``LQR``).
    dt : float
        The control sample of those loops [s].
    designed : dict
        :meth:`~wmr_symbolic.studies.designed_critic.DesignedCritic.to_json` of the critic
        designed offline for the scenario's problem (``J_designed``).
    problem : str
        SHA-256 of the benchmark problem's key
        (:func:`~wmr_symbolic.studies.benchmark_problem.problem_key`): scenarios with the same
        one share ``J*``.
    source : str
        ``"built-in"`` or the configuration file of the scenario.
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
    controllers: dict = field(default_factory=dict)
    operations: dict = field(default_factory=dict)
    dt: float = 0.0
    designed: dict = field(default_factory=dict)
    problem: str = ""
    pose_checks: tuple = ()
    source: str = "built-in"
    notes: tuple = ()
    horizon_study: HorizonStudy | None = None
    slices: dict = field(default_factory=dict)

    def _labels(self) -> dict:
        """The labels of each preset's weights (its critic basis)."""
        from wmr_symbolic.robot.critic import critic_from_mapping
        return {p: list(critic_from_mapping(c["controller"]["critic"], where="critic").labels)
                for p, c in self.controllers.items()}

    def to_json(self) -> dict:
        """The scenario's report in ``compare.json`` (keys: :data:`COMPARE_KEYS`)."""
        out = {"scenario": self.scenario, "horizon_s": self.horizon, "interval_s": self.interval,
               "disturbed": self.disturbed, "lqr": dict(self.lqr),
               "initial_states": [e.to_json() for e in self.initial_states],
               "hjb_residual": self.hjb.to_json(),
               "weights": {"labels": list(quadratic_basis(4).labels), **self.weights,
                           "lqr": self.lqr["weights"],
                           **({"labels_by_preset": self._labels()} if any(
                               len(w) != 10 for w in self.weights.values()) else {})},
               "presets": dict(self.presets), "controllers": dict(self.controllers),
               "source": self.source, "pose_checks": list(self.pose_checks),
               "operations": dict(self.operations), "dt_s": self.dt, "problem": self.problem,
               "designed_critic": dict(self.designed),
               "model_consistency_error": self.consistency_error,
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


def rhc_outcome(rhc: RHCRun) -> str:
    """:func:`~wmr_symbolic.robot.outcome.run_outcome` of an NMPC closed loop (its error at the
    samples of the receding horizon)."""
    tc = convergence_time(rhc.t, np.hypot(rhc.x[:, 0], rhc.x[:, 1]), finished=rhc.status == "ok")
    return run_outcome(rhc.status, tc)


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


def default_controllers(cfg: ScenarioConfig) -> dict:
    """The ADP controllers a built-in scenario is compared with: every preset of it
    (:func:`~wmr_symbolic.robot.scenarios.with_preset`), ``{preset: ScenarioConfig}``."""
    return {preset: with_preset(cfg, preset) for preset in PRESETS}


def _frozen_config(ctrl: ScenarioConfig) -> ScenarioConfig:
    """The scored closed loop of ``ctrl`` with its critic frozen: no update law, hence no
    extrapolation (the policy (19) with given weights; one compiled loop serves every
    controller whose other settings agree)."""
    frozen = _scored_config(ctrl, learning=False)
    return replace(frozen, controller=replace(frozen.controller, extrapolation=None))


def _closed_loops(cfg, controllers, design, store, designed=None) -> dict:
    """One compiled loop per controller, shared by every initial pose: ``loops[preset]`` (the
    learning run), ``loops[("frozen", preset)]``, ``loops["lqr"]`` (the LQR policy in the
    scenario's loop with the critic frozen) and, when the ``designed`` preset is not among
    ``controllers``, ``loops["designed"]`` (the policy of the critic designed offline,
    ``designed``, the same way; with the preset, ``J_designed`` is its frozen loop at its
    designed W0, the same controller)."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loops: dict = {}
    frozen_of: list = []   # (config, loop): controllers that differ in the critic law only share
    for preset, ctrl in controllers.items():
        loops[preset] = WMRClosedLoop(_scored_config(ctrl), build_cache=store)
        fc = _frozen_config(ctrl)
        same = [lp for c, lp in frozen_of if replace(c, name="x", preset="paper") == replace(fc, name="x", preset="paper")]
        if same:
            loops[("frozen", preset)] = same[0]
        else:
            loops[("frozen", preset)] = WMRClosedLoop(fc, build_cache=store)
            frozen_of.append((fc, loops[("frozen", preset)]))
    loops["lqr"] = WMRClosedLoop(_quadratic_config(_frozen_config(cfg)), policy=design.policy,
                                 build_cache=store)
    if designed is not None and "designed" not in controllers:
        loops["designed"] = WMRClosedLoop(_quadratic_config(_frozen_config(cfg)),
                                          policy=designed.policy,
                                          build_cache=store)
    return loops


def _operations(loops: dict, controllers: dict) -> dict:
    """:attr:`ScenarioComparison.operations` of the loops of :func:`_closed_loops`."""
    if not loops:
        return {}
    out = {}
    for p in controllers:
        tag = preset_tag(p)
        out[f"ADP{tag}"] = int(loops[p].controller.n_instructions())
        out[f"ADP{tag}_frozen"] = int(loops[("frozen", p)].controller.n_instructions())
    out["LQR"] = int(loops["lqr"].controller.n_instructions())
    if "designed" in controllers:   # its frozen loop (loops["designed"] is the preset's run)
        out["designed"] = out["ADP_designed_frozen"]
    elif "designed" in loops:
        out["designed"] = int(loops["designed"].controller.n_instructions())
    return out


def controller_settings(ctrl: ScenarioConfig, *, source: str) -> dict:
    """What the report records of one ADP controller: its name, preset, where it comes from
    (``"built-in"`` or the configuration file) and its effective settings
    (``ScenarioConfig.to_dict()["controller"]``, the scored run adds
    ``compensate_nominal = true``), and its initial weights."""
    d = ctrl.to_dict()
    return {"name": ctrl.name, "preset": ctrl.preset, "source": source,
            "description": PRESETS[ctrl.preset][0], "controller": d["controller"],
            "W0": d["W0"], "d_hat0": d["d_hat0"]}


def compare_scenario(*, cfg: ScenarioConfig, controllers: dict | None = None,
                     source: str = "built-in", sources: dict | None = None,
                     settings: CompareSettings | None = None,
                     progress=None, with_rhc: bool = True,
                     problem_cache: dict | None = None,
                     with_study: bool = True, store=None,
                     with_slices: bool = True) -> ScenarioComparison:
    """Compare ADP, frozen ADP, LQR, NMPC and J* on one scenario.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario: reference, robot, disturbance, initial state, Q and R, observer.  Its
        ``J*``, LQR and NMPC are scored with its settings.
    controllers : dict of str to ScenarioConfig, optional
        The ADP controllers scored on it, by preset (each runs exactly as configured, with
        ``compensate_nominal = true``, learning and then frozen at its final weights).
        Default: every preset of ``cfg`` (:func:`default_controllers`), what a built-in
        scenario is compared with; a user's configuration passes ``{cfg.preset: cfg}``.
    source : str
        Where ``cfg`` comes from (``"built-in"`` or the configuration file), for the report.
    sources : dict of str to str, optional
        Where each controller comes from, by preset (default: ``source`` for every one).
    settings : CompareSettings, optional
    progress : wmr_symbolic.core.progress.Reporter, optional
        One step per unit of work, the note prefixed with the scenario's name
        (:func:`~wmr_symbolic.studies.compare_run.progress_steps` counts them).
    with_rhc : bool
        Run the receding-horizon closed loop from every initial pose scored (``J_NMPC`` and
        its outcome per pose; the ``rhc`` entry with its solver statistics is the own
        pose's).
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
    controllers = default_controllers(cfg) if controllers is None else dict(controllers)
    bad = [p for p in controllers if p not in PRESETS]
    if bad or not controllers:
        raise ConfigError(f"controllers: expected presets among {', '.join(PRESETS)}, found "
                          f"{', '.join(map(repr, bad)) or 'none'}")
    for p, ctrl in controllers.items():
        if problem_key(ctrl) != problem_key(cfg) or ctrl.preset != p:
            raise ConfigError(f"controllers[{p!r}]: expected a controller of preset {p!r} for "
                              f"the benchmark problem of {cfg.name!r}, found {ctrl.name!r} "
                              f"(preset {ctrl.preset!r})")
    tick = Prefixed(check_progress(progress), cfg.name)
    is_disturbed = disturbed(cfg)
    shared = {} if problem_cache is None else problem_cache
    if "bm" not in shared:
        shared.update(bm=benchmark_model(cfg, eps=settings.problem.eps), design=lqr_design(cfg),
                      solvers={})
    bm, design = shared["bm"], shared["design"]
    if "designed" not in shared:   # the critic designed offline for this problem
        shared["designed"] = design_critic(cfg=cfg, design=design)
    designed = shared["designed"]
    notes = []
    if is_disturbed:
        notes.append("disturbed plant: J* is the optimum of the *nominal* benchmark problem and "
                     "is no lower bound here; ratios only show how far the disturbance pushes "
                     "each controller (all use the same observer and compensation)")
    cache: dict = shared["solvers"]
    loops: dict = {}
    entries, W_own, checks = [], None, []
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
            checks.append({"pose": list(pose), "verified": False,
                           "status": "beyond_singular_set", "reason": msg})
            tick.update(1, "J* infeasible")
            tick.update(2 if with_rhc else 1, "skipped")
            continue
        if not own:   # an extra pose enters the set only where its J* is verified
            from wmr_symbolic.studies.pose_set import check_pose
            chk = check_pose(cfg=cfg, pose=pose, settings=settings, bm=bm, design=design,
                             solver_cache=cache, store=store)
            checks.append(chk.to_json())
            if not chk.verified:
                tick.update(1, f"J* {chk.status}")
                tick.update(2 if with_rhc else 1, "skipped")
                continue
        # (the solutions of the check are in the solver cache: no new solve for a verified pose)
        js = optimal_cost(cfg=cfg, s0=s0, settings=settings.problem, bm=bm, design=design,
                          check_doubling=True, solver_cache=cache, store=store)
        tick.update(1, "J*")
        if not loops:
            loops = _closed_loops(cfg, controllers, design, store, designed)
        adps, frozens, Ws = {}, {}, {}
        for preset in controllers:
            adps[preset] = closed_loop_cost(loop=loops[preset].with_initial_state(pose0=pose),
                                            design=design)
            Ws[preset] = list(adps[preset].final_weights)
            frozens[preset] = closed_loop_cost(
                loop=loops[("frozen", preset)].with_initial_state(pose0=pose, W0=Ws[preset]),
                design=design)
        lq = closed_loop_cost(loop=loops["lqr"].with_initial_state(pose0=pose), design=design)
        if "designed" in controllers:   # the designed preset's frozen loop at its design W0
            dz = closed_loop_cost(loop=loops[("frozen", "designed")].with_initial_state(
                pose0=pose, W0=controllers["designed"].W0), design=design)
        else:
            dz = closed_loop_cost(loop=loops["designed"].with_initial_state(pose0=pose),
                                  design=design)
        tick.update(1, "closed loops")
        rhc = None
        if with_rhc:   # from every pose, as the other controllers (one RTI solver for all)
            rhc = cached_rhc_run(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose,
                                 cache=shared, store=store)
            tick.update(1, "NMPC")
        if own:
            W_own = Ws

        costs = {"J_star": js.j_star.cost, "J_star_0": js.limit}
        statuses = {}
        for preset in controllers:
            tag = preset_tag(preset)
            costs[f"J_ADP{tag}"] = adps[preset].ok_cost
            costs[f"J_ADP{tag}_frozen"] = frozens[preset].ok_cost
            statuses[f"ADP{tag}"] = adps[preset].outcome
            statuses[f"ADP{tag}_frozen"] = frozens[preset].outcome
        costs.update({"J_designed": dz.ok_cost, "J_LQR": lq.ok_cost,
                      "J_NMPC": rhc.cost if rhc is not None else None,
                      "J_LQR_quadratic": float(s0[:4] @ design.P @ s0[:4])})
        statuses.update({"designed": dz.outcome, "LQR": lq.outcome,
                         "NMPC": None if rhc is None else rhc_outcome(rhc),
                         "J_star": js.j_star.status})
        adp_of = {p: controller_parts(_scored_config(c))[0] for p, c in controllers.items()}
        entries.append(PoseComparison(
            pose0=tuple(pose), s0=s0, costs=costs, statuses=statuses,
            critic_value={p: float(adp_of[p].critic_value(s0[:4], Ws[p])) for p in controllers},
            final_weights=Ws, check=js if own else None,
            rhc=None if rhc is None or not own else _rhc_entry(rhc, settings)))
    hjb = _hjb_residuals(cfg, design, W_own, samples=settings.grid.hjb_samples,
                         seed=settings.grid.seed, controllers=controllers,
                         offline=designed.design.W)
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
        slices = slice_arrays(cfg=cfg, design=design, weights=W_own, costs=costs_along,
                              controllers=controllers)
        notes.extend(costs_along.notes)
    return ScenarioComparison(
        scenario=cfg.name, horizon=cfg.t_final, interval=settings.problem.interval,
        disturbed=is_disturbed, lqr=design.to_json(), initial_states=tuple(entries), hjb=hjb,
        weights=W_own, presets={p: PRESETS[p][0] for p in controllers},
        operations=_operations(loops, controllers), dt=cfg.dt, designed=designed.to_json(),
        problem=hashlib.sha256(problem_key(cfg).encode()).hexdigest(),
        controllers={p: controller_settings(c, source=(sources or {}).get(p, source))
                     for p, c in controllers.items()},
        pose_checks=tuple(checks), source=source,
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
