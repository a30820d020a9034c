"""Value-function slices of the comparison: ``J*``, the critics and ``x'Px`` along two lines.

:func:`slice_states` places the initial states, :func:`slice_costs` solves ``J*`` from each
(:class:`SliceCosts`) and :func:`slice_arrays` adds each preset's critic value and the LQR
value at the same states, as the arrays of the plots
(:attr:`wmr_symbolic.studies.compare_result.CompareResult.arrays`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from wmr_symbolic.core.errors import NumericalFailure
from wmr_symbolic.core.progress import report
from wmr_symbolic.robot.control import controller_parts
from wmr_symbolic.robot.scenarios import ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import BenchmarkModel, LQRDesign
from wmr_symbolic.studies.compare import _scored_config
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.optimal_cost import optimal_cost

__all__ = ["ValueSlice", "SliceCosts", "slice_states", "slice_costs", "slice_arrays"]

#: The slices: index i of x and the range of a [m].
_SLICES = ((0, -0.2, 0.5), (1, -0.5, 0.5))


@dataclass(frozen=True, kw_only=True, eq=False)
class ValueSlice:
    """Initial states ``s0 = a e_i`` along one slice, and ``J*`` from each.

    Attributes
    ----------
    index : int
        ``i``: the component of ``x`` that varies.
    a : numpy.ndarray, shape (slice_points,)
        Its values [m].
    states : tuple of numpy.ndarray, shape (6,) each
        ``s0 = (x, theta, t)`` with ``x = a e_i``, theta the reference heading, ``t = 0``.
    j_star : numpy.ndarray, shape (slice_points,), or None
        ``J*`` from each state (cost units), NaN where a solve failed (plotted as a gap,
        never written to JSON); None before :func:`slice_costs`.
    """

    index: int
    a: np.ndarray
    states: tuple
    j_star: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class SliceCosts:
    """``J*`` along the slices of one scenario (:func:`slice_costs`).

    Attributes
    ----------
    slices : tuple of ValueSlice
        With ``j_star``.
    notes : tuple of str
        One per failed solve (for the report's notes).
    """

    slices: tuple
    notes: tuple = ()


def slice_states(cfg: ScenarioConfig, settings: CompareSettings) -> tuple:
    """Initial states of the value-function slices: ``s0 = a e_i`` (theta the reference
    heading, t = 0) for ``a`` on ``settings.grid.slice_points`` points, ``i = 0`` (a in
    [-0.2, 0.5] m) and ``i = 1`` (a in [-0.5, 0.5] m).

    Returns
    -------
    tuple of ValueSlice
        Without ``j_star``.
    """
    out = []
    for idx, lo, hi in _SLICES:
        a = np.linspace(lo, hi, settings.grid.slice_points)
        states = []
        for ai in a:
            s0 = np.zeros(6)
            s0[idx] = ai
            s0[4] = cfg.reference.heading
            states.append(s0)
        out.append(ValueSlice(index=idx, a=a, states=tuple(states)))
    return tuple(out)


def slice_costs(*, cfg: ScenarioConfig, settings: CompareSettings, bm: BenchmarkModel,
                design: LQRDesign, solver_cache: dict | None = None, store=None,
                progress=None) -> SliceCosts:
    """``J*`` along the slices of :func:`slice_states`.

    Parameters
    ----------
    cfg, settings, bm, design
        The scenario, the comparison's settings, the prediction model and the LQR design.
    solver_cache : dict, optional
        The ``J*`` solvers (:func:`~wmr_symbolic.studies.optimal_cost.optimal_cost`): one NLP
        for every point.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep the solutions.
    progress : wmr_symbolic.core.progress.Reporter, optional
        One step per slice.

    Returns
    -------
    SliceCosts
    """
    notes, out = [], []
    solver_cache = {} if solver_cache is None else solver_cache  # one NLP for every point
    problem = replace(settings.problem, gap_check=False)
    for sl in slice_states(cfg, settings):
        values = []
        for ai, s0 in zip(sl.a, sl.states):
            try:
                values.append(optimal_cost(cfg=cfg, s0=s0, settings=problem, bm=bm,
                                           design=design, check_doubling=False,
                                           solver_cache=solver_cache, store=store).j_star.cost)
            except NumericalFailure as exc:
                notes.append(f"slice x[{sl.index}] = {ai:.3g}: J* solve failed ({exc}); "
                             "plotted as gap")
                values.append(np.nan)  # plot only; never written to JSON
        out.append(replace(sl, j_star=np.array(values)))
        report(progress, 1, "slice")
    return SliceCosts(slices=tuple(out), notes=tuple(notes))


def slice_arrays(*, cfg: ScenarioConfig, design: LQRDesign, weights: dict,
                 costs: SliceCosts, controllers: dict | None = None) -> dict:
    """The slices of the plots: ``J*`` (:func:`slice_costs`), each ADP controller's critic value
    with its final ``weights`` (``{preset: weights}``) and the LQR value ``x'Px`` at the same
    states.

    Returns
    -------
    dict
        ``{i: {"a", "J_star", "ADP <preset>"..., "LQR"}}`` of arrays of shape (slice_points,).

    ``controllers`` (``{preset: ScenarioConfig}``, optional) gives each preset's critic basis
    (default: ``cfg``'s for every preset).
    """
    adp_of = {p: controller_parts(_scored_config(cfg if controllers is None else controllers[p]))[0]
              for p in weights}
    slices = {}
    for sl in costs.slices:
        pts = sl.states
        slices[sl.index] = {
            "a": sl.a, "J_star": sl.j_star,
            **{f"ADP {p}": np.array([float(adp_of[p].critic_value(s0[:4], weights[p]))
                                     for s0 in pts]) for p in weights},
            "LQR": np.array([float(s0[:4] @ design.P @ s0[:4]) for s0 in pts])}
    return slices
