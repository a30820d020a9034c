"""Which initial poses the comparison scores: ``J*`` verified pose by pose, and the default set.

A controller's ratio ``J / J*`` means something only where ``J*`` is the optimum of the
benchmark problem: :func:`check_pose` verifies it for one pose of one scenario and returns a
:class:`PoseCheck`.  A pose is *verified* when

1. it starts on the feasible side of κ's singular set (``e_p1 + L >= kappa_margin``, the state
   bound of :func:`~wmr_symbolic.studies.benchmark_problem.singularity_bound`; from the other
   side every path to ``e = 0`` crosses ``e_p1 + L = 0``, so no feasible control exists, and no
   solve is made);
2. IPOPT solves ``J*(T)``, ``J*(2T)`` and ``J*(h/2)``
   (:func:`~wmr_symbolic.studies.optimal_cost.optimal_cost` with its doubling check and its
   discretisation gap; the solutions are kept in ``solver_cache`` and ``store``, so the
   comparison pays for them once);
3. doubling the horizon changes ``J*`` by less than :data:`DOUBLING_TOLERANCE` (the LQR
   terminal cost is an accurate tail at ``T``), and halving the interval by less than
   :data:`REFINEMENT_TOLERANCE` (the interval ``h`` resolves the optimal control).

The default extra poses of the comparison
(:data:`~wmr_symbolic.studies.compare_settings.EXTRA_POSES`) are the candidates of
:func:`candidate_poses` that pass on the three nominal problems (:data:`NOMINAL_SCENARIOS`; a
disturbed twin shares its nominal problem's ``J*``).  Rerun the choice with::

    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.pose_set import select_poses
    selection = select_poses(settings=CompareSettings(), store=None)
    print(selection.table()); print(selection.poses)
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np

from wmr_symbolic.core.checks import as_array
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, WMRTypeError
from wmr_symbolic.core.progress import check_progress, report
from wmr_symbolic.robot.scenarios import ScenarioConfig, load_config
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    LQRDesign,
    benchmark_model,
    lqr_design,
    singularity_bound,
)
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.optimal_cost import OptimalCostCheck, optimal_cost

__all__ = ["DOUBLING_TOLERANCE", "REFINEMENT_TOLERANCE", "POSE_BOX", "NOMINAL_SCENARIOS",
           "POSE_STATUSES", "PoseCheck", "check_pose", "candidate_poses", "PoseSelection",
           "select_poses"]

#: Largest accepted ``|J*(2T) - J*(T)| / |J*(2T)|``.  A pose whose optimal trajectory has
#: reached the LQR region by ``T`` changes by rounding only (5.8e-16 from the built-in
#: scenarios' own pose, below 1e-13 from every default pose); one whose tail the LQR cost
#: misjudges changes by the size of that error (0.67 from (0.3, 0.3, 0) solved regardless of
#: the singular set; 1e-4 to 1e-2 from the default poses with ``T`` cut to 0.5-1 s).  1e-4 is a
#: tenth of the 1e-3 steps the ratios to ``J*`` are printed with, so a tail error the check
#: lets through cannot change a printed ratio by more than one unit in its last digit.
DOUBLING_TOLERANCE = 1e-4

#: Largest accepted ``|J*(h) - J*(h/2)| / |J*(h/2)|``: the zero-order-hold restriction of
#: ``J*``, by which a closed loop can lie below it.  0.17 % from the own pose, 0.10 % to 0.48 %
#: from the default poses; 1 % is the smallest difference between controllers the verdict
#: reads (the learned critic at 1.015-1.04 x J*), so a pose with a larger gap would let the
#: discretisation decide the ranking.
REFINEMENT_TOLERANCE = 1e-2

#: Box of the candidate poses ((x_M lo, hi), (y_M lo, hi), (theta lo, hi)) [m, m, rad].  At
#: ``theta = 0`` the built-in references (start (0, 0), heading 0) and ``L = 0.3`` m put the
#: tracked point's error ``e_p`` of these positions on ``[-0.15, 0.45] x [-0.3, 0.3]``, the
#: ``(e_p1, e_p2)`` range of the learned preset's extrapolation box
#: ``|x - (0.15, 0, 0, 0)|_inf <= 0.3``; the headings are those of the earlier extra pose
#: (-0.3, 0.4, -0.4).  (The error rates ``x2`` of a robot at rest are set by the reference
#: speed, not by the pose.)
POSE_BOX = ((-0.75, -0.15), (-0.3, 0.3), (-0.4, 0.4))

#: The problems every default pose is verified on (a disturbed twin shares its nominal ``J*``).
NOMINAL_SCENARIOS = ("line_nominal", "circle_nominal", "switch_nominal")

#: :attr:`PoseCheck.status` -> what it means.
POSE_STATUSES = {
    "verified": "J* solved, doubling the horizon and halving h change it less than the "
                "tolerances",
    "beyond_singular_set": "starts with e_p1 + L < kappa_margin: no feasible control, no solve",
    "solver_failed": "IPOPT failed on J*(T), J*(2T) or J*(h/2)",
    "doubling_changed": "J*(2T) differs from J*(T) by more than DOUBLING_TOLERANCE",
    "refinement_changed": "J*(h/2) differs from J*(h) by more than REFINEMENT_TOLERANCE",
}


@dataclass(frozen=True, kw_only=True, eq=False)
class PoseCheck:
    """The verification of ``J*`` from one initial pose of one scenario (:func:`check_pose`).

    Attributes
    ----------
    scenario : str
        The scenario's name.
    pose : tuple of float
        ``(x_M, y_M, theta)`` [m, m, rad].
    s0 : numpy.ndarray, shape (6,)
        The benchmark problem's initial state ``(x, theta, t)``.
    verified : bool
        ``status == "verified"``.
    status : str
        One of :data:`POSE_STATUSES`.
    j_star, j_star_doubled, j_star_half_h : float or None
        ``J*(T)``, ``J*(2T)`` and ``J*`` at ``h/2`` (cost units); None where not computed.
    doubling_change : float or None
        ``|J*(2T) - J*(T)| / |J*(2T)|``.
    refinement_change : float or None
        ``|J*(h) - J*(h/2)| / |J*(h/2)|``.
    reason : str
        One sentence for the report.
    optimal : OptimalCostCheck or None
        The three solutions, when all were solved (the comparison scores with its ``j_star``).
    """

    scenario: str
    pose: tuple
    s0: np.ndarray
    verified: bool
    status: str
    j_star: float | None = None
    j_star_doubled: float | None = None
    j_star_half_h: float | None = None
    doubling_change: float | None = None
    refinement_change: float | None = None
    reason: str
    optimal: OptimalCostCheck | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        """The check as JSON-ready values (no solutions), with the tolerances it used."""
        return {"scenario": self.scenario, "pose": list(self.pose),
                "s0": [float(v) for v in self.s0], "verified": self.verified,
                "status": self.status, "J_star": self.j_star, "J_star_2T": self.j_star_doubled,
                "J_star_half_h": self.j_star_half_h, "doubling_relative_change":
                self.doubling_change, "refinement_relative_change": self.refinement_change,
                "doubling_tolerance": DOUBLING_TOLERANCE,
                "refinement_tolerance": REFINEMENT_TOLERANCE, "reason": self.reason}


def _pct(v: float) -> str:
    return f"{100 * v:.3g} %"


def check_pose(*, cfg: ScenarioConfig, pose, settings: CompareSettings, bm: BenchmarkModel,
               design: LQRDesign, solver_cache: dict | None = None, store=None) -> PoseCheck:
    """Verify ``J*`` from ``pose`` on the benchmark problem of ``cfg`` (see the module docstring).

    Always solves ``J*(T)``, ``J*(2T)`` and ``J*(h/2)`` for a pose on the feasible side of the
    singular set (``settings.problem.gap_check`` does not apply here), and stops at the first
    solve that fails.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario (``T = t_final``; its wheel speeds complete the initial plant state).
    pose : array_like, shape (3,)
        ``(x_M, y_M, theta)`` [m, m, rad].
    settings : CompareSettings
        The comparison's settings (``settings.problem`` discretises ``J*``).
    bm : BenchmarkModel
        ``benchmark_model(cfg, eps=settings.problem.eps)``.
    design : LQRDesign
        ``lqr_design(cfg)``.
    solver_cache : dict, optional
        ``(T, h) -> OptimalCostSolver`` as :func:`optimal_cost` takes it; pass the
        comparison's, so that its later ``J*`` calls reuse these solutions.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep the solutions across runs.

    Returns
    -------
    PoseCheck
    """
    for value, cls, nm in ((cfg, ScenarioConfig, "cfg"), (settings, CompareSettings, "settings"),
                           (bm, BenchmarkModel, "bm"), (design, LQRDesign, "design")):
        if not isinstance(value, cls):
            raise WMRTypeError(f"{nm}: expected {cls.__name__}, found {type(value).__name__}")
    if solver_cache is not None and not isinstance(solver_cache, dict):
        raise WMRTypeError(f"solver_cache: expected a dict or None, found "
                           f"{type(solver_cache).__name__}")
    pose = tuple(float(v) for v in as_array(pose, "pose", (3,)))
    s0 = np.array(bm.state_from_plant(np.r_[pose, cfg.wheel_speeds0], 0.0), dtype=float).ravel()
    s0.setflags(write=False)
    head = {"scenario": cfg.name, "pose": pose, "s0": s0}
    margin = cfg.controller.kappa_margin
    if s0[0] < singularity_bound(cfg)[0]:
        return PoseCheck(**head, verified=False, status="beyond_singular_set", reason=(
            f"starts beyond kappa's singular set (e_p1 + L = {s0[0] + cfg.params.L:.3g} m < "
            f"kappa_margin = {margin:g} m): every path to e = 0 crosses it, so the benchmark "
            "problem has no feasible control and J* is not defined"))
    cache = {} if solver_cache is None else solver_cache
    problem = replace(settings.problem, gap_check=False)
    values: dict = {}
    stages = (("J*(T)", problem, False), ("J*(2T)", problem, True),
              ("J*(h/2)", replace(problem, gap_check=True), True))
    js = None
    for label, prob, doubling in stages:  # one solve more per stage, the others memoised
        try:
            js = optimal_cost(cfg=cfg, s0=s0, settings=prob, bm=bm, design=design,
                              check_doubling=doubling, solver_cache=cache, store=store)
        except NumericalFailure as exc:
            return PoseCheck(**head, **values, verified=False, status="solver_failed",
                             reason=f"the {label} solve failed ({exc}), so J* is not verified")
        values["j_star"] = js.j_star.cost
        if js.j_star_doubled is not None:
            values.update(j_star_doubled=js.j_star_doubled.cost,
                          doubling_change=js.doubling_relative_change)
    half = js.j_star_half_h.cost
    values.update(j_star_half_h=half, refinement_change=abs(js.discretization_gap) / abs(half))
    j, d, r = values["j_star"], values["doubling_change"], values["refinement_change"]
    if not d < DOUBLING_TOLERANCE:
        status, reason = "doubling_changed", (
            f"J*(2T) = {values['j_star_doubled']:.4g} differs from J*(T) = {j:.4g} by "
            f"{_pct(d)} (tolerance {DOUBLING_TOLERANCE:g}): the LQR tail at T is not accurate, "
            "so J* is not verified")
    elif not r < REFINEMENT_TOLERANCE:
        status, reason = "refinement_changed", (
            f"J*(h/2) = {half:.4g} differs from J*(h) = {j:.4g} by {_pct(r)} (tolerance "
            f"{_pct(REFINEMENT_TOLERANCE)}): the interval h does not resolve the optimal "
            "control, so J* is not verified")
    else:
        status, reason = "verified", (
            f"J* = {j:.4g} verified: doubling the horizon changes it by {d:.2g} (tolerance "
            f"{DOUBLING_TOLERANCE:g}), halving h by {_pct(r)} (tolerance "
            f"{_pct(REFINEMENT_TOLERANCE)})")
    return PoseCheck(**head, **values, verified=status == "verified", status=status,
                     reason=reason, optimal=js)


def candidate_poses(*, box=POSE_BOX) -> tuple:
    """The candidates of the default pose set: the 8 corners of ``box``, then its centre.

    Parameters
    ----------
    box : sequence of 3 (lo, hi) pairs
        Ranges of ``x_M`` [m], ``y_M`` [m] and ``theta`` [rad] (default :data:`POSE_BOX`).

    Returns
    -------
    tuple of (float, float, float)
        Corners in the order of ``itertools.product`` (x_M slowest), the centre last.
    """
    b = as_array(box, "box", (3, 2))
    if not np.all(b[:, 0] < b[:, 1]):
        raise ParameterError(f"box: expected (lo, hi) pairs with lo < hi, found {b.tolist()}")
    corners = [tuple(float(v) for v in c) for c in itertools.product(*b.tolist())]
    return tuple(corners) + (tuple(float(v) for v in b.mean(axis=1)),)


@dataclass(frozen=True, kw_only=True, eq=False)
class PoseSelection:
    """The candidates checked on each problem (:func:`select_poses`).

    Attributes
    ----------
    candidates : tuple of (float, float, float)
        The poses tried [m, m, rad].
    checks : dict of str to tuple of PoseCheck
        Per scenario name, one check per candidate (same order).
    """

    candidates: tuple
    checks: dict

    @property
    def poses(self) -> tuple:
        """The candidates verified on every scenario, in candidate order."""
        return tuple(p for i, p in enumerate(self.candidates)
                     if all(c[i].verified for c in self.checks.values()))

    def table(self) -> str:
        """Markdown table: per candidate and scenario ``J*`` with the doubling and the
        refinement changes, or the status of a rejected check."""
        names = list(self.checks)
        lines = ["| pose | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for i, p in enumerate(self.candidates):
            cells = []
            for nm in names:
                c = self.checks[nm][i]
                cells.append(f"{c.j_star:.4f} ({c.doubling_change:.1e}, "
                             f"{_pct(c.refinement_change)})" if c.verified else c.status)
            lines.append(f"| ({', '.join(f'{v:g}' for v in p)}) | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def to_json(self) -> dict:
        """Candidates, selected poses and every check (:meth:`PoseCheck.to_json`)."""
        return {"candidates": [list(p) for p in self.candidates],
                "poses": [list(p) for p in self.poses],
                "checks": {nm: [c.to_json() for c in cs] for nm, cs in self.checks.items()}}


def select_poses(*, settings: CompareSettings, candidates=None, scenarios=NOMINAL_SCENARIOS,
                 store=None, progress=None) -> PoseSelection:
    """Check every candidate on every scenario with :func:`check_pose`.

    Parameters
    ----------
    settings : CompareSettings
        The comparison's settings.
    candidates : sequence of (float, float, float), optional
        Poses [m, m, rad]; None: :func:`candidate_poses`.
    scenarios : sequence of str
        Built-in scenario names (default :data:`NOMINAL_SCENARIOS`).
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep the ``J*`` solutions.
    progress : wmr_symbolic.core.progress.Reporter, optional
        One step per check.

    Returns
    -------
    PoseSelection
        Its :attr:`~PoseSelection.poses` are the default set.
    """
    if not isinstance(settings, CompareSettings):
        raise WMRTypeError(f"settings: expected CompareSettings, found "
                           f"{type(settings).__name__}")
    progress = check_progress(progress)
    cands = candidate_poses() if candidates is None else tuple(
        tuple(float(v) for v in as_array(p, f"candidates[{i}]", (3,)))
        for i, p in enumerate(candidates))
    checks = {}
    for name in scenarios:
        cfg = load_config(scenario=name)
        bm, design, cache = benchmark_model(cfg, eps=settings.problem.eps), lqr_design(cfg), {}
        out = []
        for pose in cands:
            out.append(check_pose(cfg=cfg, pose=pose, settings=settings, bm=bm, design=design,
                                  solver_cache=cache, store=store))
            report(progress, 1, f"{name} {pose}: {out[-1].status}")
        checks[name] = tuple(out)
    return PoseSelection(candidates=cands, checks=checks)
