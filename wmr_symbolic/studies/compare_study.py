"""The receding-horizon runs of the comparison that are kept in the result cache.

:func:`cached_rhc_run` is the NMPC closed loop of a scenario's comparison
(:func:`wmr_symbolic.studies.compare.rhc_closed_loop`) and :func:`horizon_study` the study of
the NMPC against its horizon and sample time (:class:`HorizonStudy`).  Neither depends on the
critic, so :func:`_study_inputs` keys them by the plant, the observer and compensation, the
benchmark problem and the receding horizon's settings only: after a change of a critic gain
they are taken from the cache instead of run again.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.robot.scenarios import ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import BenchmarkModel, LQRDesign, problem_key
from wmr_symbolic.studies.compare import (
    RHCRun,
    _scored_config,
    hold_function,
    rhc_closed_loop,
)
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.optimal_cost import optimal_cost

__all__ = ["HorizonStudyRow", "HorizonStudy", "horizon_study", "cached_rhc_run"]


@dataclass(frozen=True, kw_only=True)
class HorizonStudyRow:
    """One receding-horizon run of the horizon study.

    Attributes
    ----------
    horizon, sample : float
        Prediction horizon H and sample time h [s].
    status : str
        As :attr:`RHCRun.status`.
    failure : str or None
    cost : float or None
        ``J_NMPC`` (None when the run failed).
    ratio : float or None
        ``J_NMPC / J*``.
    iterations_mean : float
        Mean iterations per sample.
    """

    horizon: float
    sample: float
    status: str
    failure: str | None
    cost: float | None
    ratio: float | None
    iterations_mean: float

    def to_json(self) -> dict:
        """``{horizon_s, sample_s, status, failure, J_NMPC, ratio, iterations_mean}``."""
        return {"horizon_s": self.horizon, "sample_s": self.sample, "status": self.status,
                "failure": self.failure, "J_NMPC": self.cost, "ratio": self.ratio,
                "iterations_mean": self.iterations_mean}

    @classmethod
    def from_json(cls, d: dict) -> "HorizonStudyRow":
        """Inverse of :meth:`to_json`."""
        return cls(horizon=d["horizon_s"], sample=d["sample_s"], status=d["status"],
                   failure=d["failure"], cost=d["J_NMPC"], ratio=d["ratio"],
                   iterations_mean=d["iterations_mean"])


@dataclass(frozen=True, kw_only=True)
class HorizonStudy:
    """``J_NMPC / J*`` of the receding horizon against its horizon H and sample time h.

    Attributes
    ----------
    t_final : float
        Closed-loop horizon of the runs [s].
    mode : str
        ``RHCSettings.mode`` of the runs.
    j_star : float
        ``J*`` at the comparison's interval (the denominator of every ratio).
    j_star_by_sample : dict of str to float
        ``J*(h)`` of controls held for h, keyed by ``f"{h:g}"``.
    rows : tuple of HorizonStudyRow
        By sample time, then horizon (pairs with H a multiple of h).
    """

    t_final: float
    mode: str
    j_star: float
    j_star_by_sample: dict
    rows: tuple

    def to_json(self) -> dict:
        """The ``horizon_study`` entry of ``compare.json`` (and of the result cache)."""
        return {"t_final_s": self.t_final, "mode": self.mode, "J_star": self.j_star,
                "J_star_by_sample": dict(self.j_star_by_sample),
                "rows": [r.to_json() for r in self.rows]}

    @classmethod
    def from_json(cls, d: dict) -> "HorizonStudy":
        """Inverse of :meth:`to_json`."""
        return cls(t_final=d["t_final_s"], mode=d["mode"], j_star=d["J_star"],
                   j_star_by_sample=dict(d["J_star_by_sample"]),
                   rows=tuple(HorizonStudyRow.from_json(r) for r in d["rows"]))


#: Flat settings (:meth:`CompareSettings.to_json`) the horizon study depends on.
_STUDY_FIELDS = ("interval", "substeps", "tol", "solver", "eps", "rhc_mode", "study_horizons",
                 "study_samples", "study_t_final", "compile_j_star")
#: Flat settings the NMPC closed loop of the comparison depends on.
_RHC_FIELDS = ("interval", "substeps", "tol", "solver", "eps", "rhc_mode", "rhc_horizon")


def _study_inputs(c: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                  settings: CompareSettings, *, fields=_STUDY_FIELDS, samples=None,
                  memo: dict | None = None) -> dict:
    """What the horizon study depends on (its cache key): the benchmark problem, the initial
    state, the serialised prediction model and sampled plants (plant, disturbance, observer,
    compensation), the LQR design, the settings of the study, and the source of the modules
    that run it; not the critic's settings, which no run of the study uses.  With ``fields``
    and ``samples`` (sample times of the plants, default ``settings.grid.study_samples``) the
    same for another receding-horizon result (:func:`cached_rhc_run`).  ``memo`` (a dict)
    keeps the digests of the model and the sampled plants, which do not depend on the initial
    pose, for the next key of the same scenario: building and serialising a sampled plant
    costs more than an NMPC run from one pose."""
    import hashlib
    import sys

    from wmr_symbolic.core.cache import source_hash

    memo = {} if memo is None else memo

    def digest(key, make):
        if key not in memo:
            memo[key] = hashlib.sha256(make().serialize().encode()).hexdigest()
        return memo[key]

    samples = settings.grid.study_samples if samples is None else samples
    plain = replace(c, pose0=(0.0, 0.0, 0.0))   # the plants are the same from every pose
    d, ctrl = c.to_dict(), c.to_dict()["controller"]
    used = {"problem": problem_key(c), "t_final": d["t_final"], "dt": d["dt"],
            "pose0": d["pose0"], "wheel_speeds0": d["wheel_speeds0"], "d_hat0": d["d_hat0"],
            "disturbance": d["disturbance"], "plant_scale": d["plant_scale"],
            "torque_bound": ctrl["torque_bound"],
            "observer_gain": ctrl["observer_gain"],
            "compensate_nominal": ctrl["compensate_nominal"]}
    flat = settings.to_json()
    plants = {f"{h:g}": digest(("plant_digest", plain, f"{h:g}"),
                               lambda h=h: hold_function(c, sample=h, dt_sim=c.dt).hold)
              for h in samples}
    return {"config": used, "model": digest(("model_digest", bm), lambda: bm.F_w),
            "w": [float(v) for v in bm.w], "plants": plants,
            "K": np.asarray(design.K).tolist(), "P": np.asarray(design.P).tolist(),
            "settings": {k: flat[k] for k in fields}, "casadi": ca.__version__,
            "source": source_hash(sys.modules[__name__])}  # with all the code it imports


def cached_rhc_run(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                   settings: CompareSettings, pose0, cache: dict, store=None) -> RHCRun:
    """:func:`~wmr_symbolic.studies.compare.rhc_closed_loop` from ``pose0``, kept in ``store``
    (a :class:`~wmr_symbolic.core.cache.ResultCache`) and reused from it.

    Like the horizon study it does not depend on the critic (its gains and update law), only
    on the plant, the observer and compensation, the benchmark problem and the receding
    horizon's settings (:func:`_study_inputs` with the fields of the receding horizon), so
    after a change of a critic gain it is not run again.  The stored run is the computed one
    bit for bit (solve times included: those of the run that stored it).
    """
    if store is None:
        return rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose0,
                               cache=cache)
    inputs = _study_inputs(_scored_config(cfg, pose0=pose0), bm, design, settings,
                           fields=_RHC_FIELDS, samples=(settings.problem.interval,), memo=cache)
    hit = store.get("rhc_closed_loop", inputs)
    if hit is not None:
        return RHCRun.from_json(hit)
    run = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose0,
                          cache=cache, store=store)
    store.put("rhc_closed_loop", inputs, run.to_json())
    return run


def horizon_study(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                  settings: CompareSettings, solver_cache: dict | None = None,
                  store=None) -> HorizonStudy:
    """J_NMPC / J* of the receding horizon against its horizon H and sample time h.

    Every (H, h) of ``settings.grid.study_horizons`` x ``settings.grid.study_samples`` (H a
    multiple of h) runs the receding horizon of
    :func:`~wmr_symbolic.studies.compare.rhc_closed_loop` (mode ``settings.rhc.mode``) on the
    nominal plant from the scenario's own pose, over ``settings.grid.study_t_final`` seconds;
    its cost is divided by ``J*`` of the same horizon at the comparison's interval, and
    ``J*(h)`` (the optimum over controls held for h) is given beside it, so that the report
    separates what the slower hold costs from what the shorter horizon costs.  ``store`` (a
    :class:`~wmr_symbolic.core.cache.ResultCache`) keeps the study (and its ``J*`` solutions)
    across runs: it does not depend on the ADP or observer gains of the scenario's
    controllers, only on the plant, the benchmark problem and the settings of the study.

    Returns
    -------
    HorizonStudy
    """
    c = _scored_config(replace(cfg, t_final=settings.grid.study_t_final))
    inputs = None
    if store is not None:
        inputs = _study_inputs(c, bm, design, settings)
        hit = store.get("horizon_study", inputs)
        if hit is not None:
            return HorizonStudy.from_json(hit)
    study = _horizon_study(c, bm, design, settings, solver_cache, store)
    if store is not None:
        store.put("horizon_study", inputs, study.to_json())
    return study


def _horizon_study(c, bm, design, settings, solver_cache, store) -> HorizonStudy:
    grid, problem = settings.grid, settings.problem
    xp0 = np.r_[c.pose0, c.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    cache = {} if solver_cache is None else solver_cache
    js = {}
    for h in grid.study_samples:
        js[h] = optimal_cost(cfg=c, s0=s0, settings=replace(problem, interval=h, gap_check=False),
                             bm=bm, design=design, check_doubling=False, solver_cache=cache,
                             store=store).j_star.cost
    J = js[problem.interval] if problem.interval in js else optimal_cost(
        cfg=c, s0=s0, settings=replace(problem, gap_check=False), bm=bm, design=design,
        check_doubling=False, solver_cache=cache, store=store).j_star.cost
    rows, loops = [], {}
    for h in grid.study_samples:
        for H in grid.study_horizons:
            n = H / h
            if abs(n - round(n)) > 1e-9 * n or round(n) < 1:
                continue
            st = replace(settings, problem=replace(problem, interval=h),
                         rhc=replace(settings.rhc, horizon=H))
            # one compiled RTI stage serves every (H, h) and one sampled plant every H of an h
            run = rhc_closed_loop(cfg=c, bm=bm, design=design, settings=st, cache=loops,
                                  store=store)
            rows.append(HorizonStudyRow(horizon=H, sample=h, status=run.status,
                                        failure=run.failure, cost=run.cost,
                                        ratio=None if run.cost is None else run.cost / J,
                                        iterations_mean=float(run.iterations.mean())))
    return HorizonStudy(t_final=grid.study_t_final, mode=settings.rhc.mode, j_star=J,
                        j_star_by_sample={f"{h:g}": v for h, v in js.items()}, rows=tuple(rows))
