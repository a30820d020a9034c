"""The optimum ``J*`` of the benchmark problem from one initial state, with its error checks.

``J*`` is the optimum of (10) over piecewise-constant ``u_r`` (intervals ``h``) for the closed
prediction model of :mod:`wmr_symbolic.studies.benchmark_problem`, solved by IPOPT with
multiple shooting (:class:`OptimalCostSolver`, one NLP per horizon and interval, solved for
many initial states); :func:`optimal_cost` adds the doubling check ``J*(2T)`` and the
discretisation gap ``J*(h) - J*(h/2)`` (:class:`OptimalCostCheck`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.engines.integrate import rk4_quadrature
from wmr_symbolic.engines.nmpc import MultipleShootingOCP, NMPCSettings
from wmr_symbolic.engines.ocp_result import OptimalControlResult
from wmr_symbolic.robot.scenarios import ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    LQRDesign,
    benchmark_model,
    lqr_design,
    lqr_guess,
    lqr_rollout_function,
    singularity_bound,
)
from wmr_symbolic.studies.compare_settings import ProblemSettings

__all__ = ["OptimalCost", "OptimalCostCheck", "OptimalCostSolver", "optimal_cost"]


def _exact_cost_fn(F: ca.Function, Q, R, dt, substeps) -> ca.Function:
    """``(s, u) -> q``: RK4 running cost of one interval with weight Q on x only (no eps)."""
    s, u = ca.SX.sym("s", 6), ca.SX.sym("u", 2)
    Qd, Rd = ca.DM(Q), ca.DM(R)

    def rhs(ss):
        return F(ss, u), ca.bilin(Qd, ss[0:4], ss[0:4]) + ca.bilin(Rd, u, u)

    _, q = rk4_quadrature(rhs, s, dt=dt, substeps=substeps)
    return ca.Function("exact_cost", [s, u], [q], ["s", "u"], ["q"])


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalCost:
    """``J*`` of the benchmark problem from one initial state.

    Attributes
    ----------
    cost : float
        ``J*`` over ``[0, T]`` + LQR terminal cost, ``eps`` part removed.
    running_cost, terminal_cost : float
    regularization : float
        ``eps`` part of the NLP objective that was removed.
    horizon : float
        ``T`` [s].
    interval : float
        ``h`` [s].
    status : str
    iterations : int
    solve_time : float
        IPOPT wall-clock time [s] (cold start, excluding the build).
    build_time : float
        NLP construction time [s].
    result : wmr_symbolic.engines.nmpc.OptimalControlResult
    """

    cost: float
    running_cost: float
    terminal_cost: float
    regularization: float
    horizon: float
    interval: float
    status: str
    iterations: int
    solve_time: float
    build_time: float
    result: object = field(repr=False)

    def to_json(self) -> dict:
        """All of it as JSON-ready values, the solution included (floats round-trip exactly;
        the form kept in the result cache)."""
        def plain(v):
            return v.item() if isinstance(v, np.generic) else v

        r = self.result
        res = {k: (np.asarray(getattr(r, k), dtype=float).tolist() if k in _RESULT_ARRAYS
                   else plain(getattr(r, k)))
               for k in OptimalControlResult.__dataclass_fields__}
        out = {k: plain(getattr(self, k)) for k in OptimalCost.__dataclass_fields__
               if k != "result"}
        return {**out, "result": res}

    @classmethod
    def from_json(cls, d: dict) -> "OptimalCost":
        """Inverse of :meth:`to_json`."""
        r = dict(d["result"])
        for k in _RESULT_ARRAYS:
            a = np.array(r[k], dtype=float)
            a.setflags(write=False)
            r[k] = a
        return cls(**{k: v for k, v in d.items() if k != "result"},
                   result=OptimalControlResult(**r))

    def to_report(self) -> dict:
        """The summary in ``compare.json`` (no solution; times with ``_s`` keys)."""
        return {"cost": self.cost, "running_cost": self.running_cost,
                "terminal_cost": self.terminal_cost, "regularization": self.regularization,
                "horizon_s": self.horizon, "interval_s": self.interval, "status": self.status,
                "iterations": self.iterations, "solve_time_s": self.solve_time,
                "build_time_s": self.build_time}


#: Arrays of the solution in :meth:`OptimalCost.to_json`.
_RESULT_ARRAYS = ("t", "x", "u")


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalCostCheck:
    """``J*`` from one initial state with its error checks (:func:`optimal_cost`).

    Attributes
    ----------
    j_star : OptimalCost
        ``J*`` over ``T`` at the interval ``h``.
    j_star_doubled : OptimalCost or None
        ``J*(2T)`` (the doubling check), if asked.
    doubling_relative_change : float or None
        ``|J*(2T) - J*(T)| / |J*(2T)|``.
    j_star_half_h : OptimalCost or None
        ``J*`` at the interval ``h/2`` (the discretisation gap), if asked.
    j_star_quarter_h : OptimalCost or None
        ``J*`` at the interval ``h/4`` (with ``h/2``, the limit ``h -> 0``), if asked.
    """

    j_star: OptimalCost
    j_star_doubled: OptimalCost | None = None
    doubling_relative_change: float | None = None
    j_star_half_h: OptimalCost | None = None
    j_star_quarter_h: OptimalCost | None = None

    @property
    def discretization_gap(self) -> float | None:
        """``J*(h) - J*(h/2)`` (cost units), None without the ``h/2`` solve."""
        return None if self.j_star_half_h is None else self.j_star.cost - self.j_star_half_h.cost

    @property
    def extrapolated(self) -> float | None:
        """Richardson extrapolation ``J*(h/2) - gap/3`` of ``J*(h -> 0)`` (O(h^2) error)."""
        gap = self.discretization_gap
        return None if gap is None else self.j_star_half_h.cost - gap / 3

    @property
    def limit(self) -> float | None:
        """``J*₀``, the optimum of a controller that acts continuously: the Richardson
        extrapolation ``J*(h/4) - (J*(h/2) - J*(h/4))/3`` from the finest pair (the
        zero-order-hold restriction costs O(h²)); None without the ``h/4`` solve."""
        if self.j_star_quarter_h is None:
            return None
        q, hh = self.j_star_quarter_h.cost, self.j_star_half_h.cost
        return q - (hh - q) / 3

    @property
    def limit_error(self) -> float | None:
        """Error estimate of :attr:`limit`: its distance from the extrapolation of the coarser
        pair (:attr:`extrapolated`), cost units."""
        return None if self.limit is None else abs(self.limit - self.extrapolated)

    @property
    def observed_order(self) -> float | None:
        """``log2((J*(h) - J*(h/2)) / (J*(h/2) - J*(h/4)))``: 2 where the error is O(h²), as
        :attr:`limit` assumes; None where the differences do not shrink with one sign."""
        if self.j_star_quarter_h is None:
            return None
        d1 = self.j_star.cost - self.j_star_half_h.cost
        d2 = self.j_star_half_h.cost - self.j_star_quarter_h.cost
        if d1 * d2 <= 0 or abs(d2) >= abs(d1):
            return None
        return float(np.log2(d1 / d2))

    def to_report(self) -> dict:
        """The ``J_star_check`` entry of ``compare.json``."""
        def summary(oc):
            return None if oc is None else oc.to_report()

        gap = self.discretization_gap
        return {"J_star": summary(self.j_star), "J_star_2T": summary(self.j_star_doubled),
                "doubling_relative_change": self.doubling_relative_change,
                "J_star_half_h": summary(self.j_star_half_h), "discretization_gap": gap,
                "J_star_extrapolated": self.extrapolated,
                "J_star_quarter_h": summary(self.j_star_quarter_h),
                "J_star_limit": self.limit, "J_star_limit_error": self.limit_error,
                "observed_order": self.observed_order}


class OptimalCostSolver:
    """A ``J*`` NLP built once for a horizon and interval, solved for many initial states.

    Parameters
    ----------
    cfg : ScenarioConfig
        Scenario (``R``, reference for the initial guess).
    bm : BenchmarkModel
    design : LQRDesign
        Terminal weight ``diag(P, 0, 0)``.
    horizon, interval : float
        ``T`` and ``h`` [s].
    substeps : int
    tol : float
    solver : str
    store : wmr_symbolic.core.cache.ResultCache, optional
        Where solutions are looked up before IPOPT runs, and stored after (kind ``"J_star"``,
        keyed by :meth:`cache_inputs`).  A reused solution is the stored one bit for bit, so
        reports do not depend on whether it was reused; its ``solve_time`` and ``build_time``
        are those of the run that computed it.  The compiled interval is kept there too.
    compile_interval : bool
        Evaluate the interval and its derivatives from compiled C
        (:func:`wmr_symbolic.engines.interval.compiled_interval`; default): one library per
        prediction model serves ``T``, ``2T`` and ``h/2``.  False: CasADi's virtual machine
        (slower solves, no compiler needed).
    """

    def __init__(self, *, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                 horizon: float, interval: float, substeps: int = 2, tol: float = 1e-8,
                 solver: str = "ipopt", store=None, compile_interval: bool = True):
        from wmr_symbolic.core.cache import check_cache
        self.store = check_cache(store, "store")
        self._identity = None
        self.design = design
        self.cfg = cfg
        N = int(round(horizon / interval))
        self.settings = NMPCSettings(horizon=N * interval, intervals=N, substeps=substeps,
                                     solver=solver, tol=tol, max_iter=500, expand=False,
                                     compile_interval=compile_interval,
                                     x_lb=singularity_bound(cfg))
        P_aug = np.zeros((6, 6))
        P_aug[:4, :4] = design.P
        self.P_aug = P_aug
        self.R = cfg.controller.R
        self.bm = bm
        self.substeps = substeps
        self._built = None  # (ocp, build_time, exact cost, LQR rollout), built at the first solve
        self._memo: dict = {}

    def _build(self):
        if self._built is None:
            N, dt = self.settings.intervals, self.settings.dt
            t0 = time.perf_counter()
            ocp = MultipleShootingOCP(F=self.bm.F_w, Q=self.bm.Q_aug, R=self.R,
                                      settings=self.settings, P_terminal=self.P_aug,
                                      build_cache=self.store)
            build_time = time.perf_counter() - t0
            q = _exact_cost_fn(self.bm.F, self.bm.Q_aug[:4, :4], self.R, dt, self.substeps).map(N)
            rollout = lqr_rollout_function(self.bm, self.design, N=N, h=dt, substeps=self.substeps)
            self._built = (ocp, build_time, q, rollout)
        return self._built

    @property
    def ocp(self) -> MultipleShootingOCP:
        """The NLP (built at the first access: a solver whose solutions all come from the
        ``store`` never builds it)."""
        return self._build()[0]

    @property
    def build_time(self) -> float:
        """Construction time of :attr:`ocp` [s]."""
        return self._build()[1]

    def exact_parts(self, res) -> tuple[float, float]:
        """Running cost with ``eps = 0`` and terminal cost of an OCP solution."""
        q = np.array(self._build()[2](res.x[:-1].T, res.u.T)).ravel()
        xN = res.x[-1, :4]
        return float(q.sum()), float(xN @ self.P_aug[:4, :4] @ xN)

    def cache_inputs(self, s0) -> dict:
        """Everything the solution from ``s0`` (default initial guess) depends on, for the
        :class:`~wmr_symbolic.core.cache.ResultCache` key: the serialised prediction model,
        the weights, the LQR gain of the initial guess, the discretisation and solver settings,
        ``s0`` exactly, the CasADi version and the source of the modules that compute it."""
        if self._identity is None:
            import hashlib
            import sys

            from wmr_symbolic.core.cache import source_hash
            st = self.settings
            self._identity = {
                "model": hashlib.sha256(self.bm.F_w.serialize().encode()).hexdigest(),
                "w": [float(v) for v in self.bm.w],
                "Q_aug": self.bm.Q_aug.tolist(), "R": np.asarray(self.R).tolist(),
                "P_aug": self.P_aug.tolist(), "K_guess": np.asarray(self.design.K).tolist(),
                "intervals": st.intervals, "dt": st.dt, "substeps": st.substeps,
                "solver": st.solver, "tol": st.tol, "max_iter": st.max_iter,
                "compile_interval": st.compile_interval,
                "x_lb": [None if not np.isfinite(v) else float(v) for v in st.x_lb],
                "casadi": ca.__version__,
                "source": source_hash(sys.modules[__name__])}  # with the code it imports
        return {**self._identity, "s0": [float(v) for v in s0]}

    def solve(self, s0, *, z0=None) -> OptimalCost:
        """Solve from ``s0`` (6,); raises ``NumericalFailure`` if IPOPT fails.

        Solutions from the default initial guess are remembered per ``s0``: the same problem
        from the same state (e.g. a nominal and a disturbed scenario, which share the
        benchmark problem) is solved once, and with a ``store`` once per cache folder.
        """
        s0 = as_array(s0, "s0", (6,))
        key = tuple(float(v) for v in s0)
        if z0 is None and key in self._memo:
            return self._memo[key]
        if z0 is None and self.store is not None:
            inputs = self.cache_inputs(s0)
            value = self.store.get("J_star", inputs)
            if value is not None:
                out = OptimalCost.from_json(value)
            else:
                out = self._solve(s0)
                self.store.put("J_star", inputs, out.to_json())
        else:
            out = self._solve(s0, z0=z0)
        if z0 is None:
            self._memo[key] = out
        return out

    def _solve(self, s0, *, z0=None) -> OptimalCost:
        if z0 is None:  # warm start from the LQR closed loop on the prediction model
            z0 = self.ocp.pack(*lqr_guess(self._build()[3], s0, h=self.settings.dt,
                                          lower=singularity_bound(self.cfg)[0]))
        res, _ = self.ocp.solve(x0=s0, w=self.bm.w, z0=z0, raise_on_failure=True)
        run, term = self.exact_parts(res)
        return OptimalCost(cost=run + term, running_cost=run, terminal_cost=term,
                           regularization=res.cost - run - term, horizon=self.settings.horizon,
                           interval=self.settings.dt, status=res.status, iterations=res.iterations,
                           solve_time=res.solve_time, build_time=self.build_time, result=res)


def optimal_cost(*, cfg: ScenarioConfig, s0, settings: ProblemSettings | None = None,
                 horizon: float | None = None, bm: BenchmarkModel | None = None,
                 design: LQRDesign | None = None, check_doubling: bool = True,
                 solver_cache: dict | None = None, store=None) -> OptimalCostCheck:
    """``J*`` from ``s0`` with the doubling check (and, if ``settings.gap_check``, the gap and
    the limit ``h -> 0`` from solves at ``h/2`` and ``h/4``).

    Parameters
    ----------
    cfg : ScenarioConfig
    s0 : array_like, shape (6,)
        Initial augmented state (x, theta, t).
    settings : ProblemSettings, optional
        The discretisation (``CompareSettings.problem``).
    horizon : float, optional
        ``T`` [s] (default ``cfg.t_final``).
    bm, design : optional
        Prebuilt model and LQR design.
    check_doubling : bool
        Also solve with ``2T`` and report the relative change.
    solver_cache : dict, optional
        ``(T, h) -> OptimalCostSolver`` reused between calls.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep solutions across runs (:class:`OptimalCostSolver`); used by solvers
        this call creates.

    Returns
    -------
    OptimalCostCheck
    """
    settings = ProblemSettings() if settings is None else settings
    if not isinstance(settings, ProblemSettings):
        raise WMRTypeError(f"settings: expected ProblemSettings, found {type(settings).__name__}")
    bm = bm or benchmark_model(cfg, eps=settings.eps)
    design = design or lqr_design(cfg)
    T = cfg.t_final if horizon is None else check_real(horizon, "horizon", positive=True)
    cache = {} if solver_cache is None else solver_cache
    s0 = as_array(s0, "s0", (6,))

    def solve(TT, h):
        key = (round(TT, 9), round(h, 9))
        if key not in cache:
            cache[key] = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=TT,
                                           interval=h, substeps=settings.substeps, tol=settings.tol,
                                           store=store, compile_interval=settings.compile_j_star)
        return cache[key].solve(s0)

    j_star = solve(T, settings.interval)
    doubled = change = half = quarter = None
    if check_doubling:
        doubled = solve(2 * T, settings.interval)
        change = abs(doubled.cost - j_star.cost) / abs(doubled.cost)
    if settings.gap_check:
        half = solve(T, settings.interval / 2)
        quarter = solve(T, settings.interval / 4)
    return OptimalCostCheck(j_star=j_star, j_star_doubled=doubled,
                            doubling_relative_change=change, j_star_half_h=half,
                            j_star_quarter_h=quarter)
