"""Receding-horizon NMPC on top of the multiple-shooting OCP of :mod:`wmr_symbolic.engines.nmpc`.

Controller
----------
:class:`RecedingHorizonNMPC` builds one :class:`~wmr_symbolic.engines.nmpc.MultipleShootingOCP`
(with the solver configured for warm starts) and, at every sampling instant, solves it from the
measured state and returns the first control ``u_0``, to be held for ``settings.dt`` seconds.
From the second step on, the previous solution shifted by one interval (and, if
``settings.warm_start_duals``, the shifted multipliers) is the initial guess; a failed solve is
never used as a warm start.  Every solve is recorded as a :class:`StepRecord` in ``history``.

The real-time alternative, one QP per sample instead of a converged NLP, is
:class:`wmr_symbolic.engines.rti.RealTimeNMPC`; both record
:class:`~wmr_symbolic.engines.ocp_result.StepRecord`.

Timing
------
:func:`benchmark_modes` runs both modes, the IPOPT receding horizon and the RTI, on the same
problem in one run and reports the median and p95 step time of each, the ratio to the IPOPT
step and the closed-loop cost of each.  :func:`benchmark_nmpc` times cold and warm-started
solves of every NLP solver on the linear test system
:func:`wmr_symbolic.engines.lq_example.example_lq_system` and adds :func:`benchmark_modes` on it (the
WMR benchmark problem is timed by :func:`wmr_symbolic.studies.bench.bench_compare`).
"""

from __future__ import annotations

import time

import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.lq_example import example_lq_system
from wmr_symbolic.engines.lqr import check_dynamics, lqr
from wmr_symbolic.engines.nmpc import AVAILABLE_SOLVERS, MultipleShootingOCP, NMPCSettings
from wmr_symbolic.engines.ocp_result import OptimalControlResult, StepRecord
from wmr_symbolic.engines.rti import RealTimeNMPC, RTISettings

__all__ = ["RecedingHorizonNMPC", "benchmark_nmpc", "benchmark_modes"]


class RecedingHorizonNMPC:
    """Receding-horizon NMPC with a solver built once and shifted warm starts.

    Parameters
    ----------
    F, Q, R, P_terminal
        As in :func:`wmr_symbolic.engines.nmpc.solve_open_loop`.
    settings : NMPCSettings
        ``settings.dt`` is the intended sampling period (the first control is applied for
        ``dt`` seconds).
    raise_on_failure : bool
        If True (default) a failed solve raises ``NumericalFailure("solver_failed")``; if False
        the (non-optimal) first control is returned and the failure is recorded in
        :attr:`history`.
    """

    def __init__(self, *, F, Q, R, settings: NMPCSettings, P_terminal=None,
                 raise_on_failure: bool = True):
        self.ocp = MultipleShootingOCP(F=F, Q=Q, R=R, settings=settings, P_terminal=P_terminal,
                                       warm_start=True)
        self.settings = settings
        self.raise_on_failure = bool(raise_on_failure)
        self.history: list[StepRecord] = []
        self.last_result: OptimalControlResult | None = None
        self._raw: dict | None = None
        self._guess: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start, a pending :meth:`initialize` and the history."""
        self.history.clear()
        self.last_result = None
        self._raw = None
        self._guess = None

    def initialize(self, *, x, u) -> None:
        """Use a given trajectory as the initial guess of the next solve (primal only).

        Parameters
        ----------
        x : array_like, shape (N+1, n)
            Node states (``x[0]`` is replaced by the measured state), e.g. an LQR closed loop.
        u : array_like, shape (N, m)
            Controls on each interval.
        """
        self._guess = self.ocp.pack(x, u)

    def _shifted(self):
        n, m, N = self.ocp.dyn.nx, self.ocp.dyn.nu, self.settings.intervals
        x, u = self.ocp.unpack(self._raw["z"])
        x_new = np.vstack([x[1:], x[-1:]])
        u_new = np.vstack([u[1:], u[-1:]])
        z0 = self.ocp.pack(x_new, u_new)
        if not self.settings.warm_start_duals:
            return z0, None, None
        lg = self._raw["lam_g"].reshape(N + 1, n)
        lam_g = np.vstack([lg[1:], lg[-1:]]).reshape(-1)
        lx = self._raw["lam_x"]
        lam_x = np.concatenate([lx[n + m:], lx[-(n + m):-n], lx[-n:]])  # shift one stage
        return z0, lam_g, lam_x

    def step(self, *, x, w=None) -> np.ndarray:
        """Solve from the measured state and return the first control.

        Parameters
        ----------
        x : array_like, shape (n,)
            Current state.
        w : array_like, shape (nw,) or (N, nw)
            Exogenous parameters over the horizon (constant or per interval).
            Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
            otherwise); leave it out when it has none.

        Returns
        -------
        numpy.ndarray, shape (m,)
            Control to apply during the next ``dt`` seconds.
        """
        x = as_array(x, "x", (self.ocp.dyn.nx,))
        if self._guess is not None:  # initialize() wins over the shifted previous solution
            z0, lam_g0, lam_x0 = self._guess, None, None
            self._guess, warm = None, True
        else:
            warm = self._raw is not None
            z0, lam_g0, lam_x0 = self._shifted() if warm else (None, None, None)
        if warm:
            n = self.ocp.dyn.nx
            z0[:n] = x
        try:
            res, raw = self.ocp.solve(x0=x, w=w, z0=z0, lam_g0=lam_g0, lam_x0=lam_x0,
                                      raise_on_failure=False)
        except NumericalFailure:
            self.history.append(StepRecord(status="exception", success=False, iterations=-1,
                                           solve_time=None, cost=None, warm_started=warm))
            self._raw = None
            raise
        self.history.append(StepRecord(status=res.status, success=res.success,
                                       iterations=res.iterations, solve_time=res.solve_time,
                                       cost=res.cost, warm_started=warm))
        if not res.success and self.raise_on_failure:
            raise NumericalFailure("solver_failed", f"{res.solver} returned status {res.status!r} "
                                   f"after {res.iterations} iterations at step "
                                   f"{len(self.history) - 1}", where="nmpc", state=x)
        self.last_result = res
        self._raw = raw if res.success else None  # never warm start from a failed solve
        return np.array(res.u[0])


def _closed_loop_cost(ctrl: RecedingHorizonNMPC, x0, steps, w=None):
    """Apply ``ctrl`` for ``steps`` sampling periods (same RK4 as the OCP); return (cost, x_end)."""
    x, J = np.array(x0, dtype=float), 0.0
    ww = np.zeros(ctrl.ocp.dyn.nw) if w is None else w
    for _ in range(steps):
        u = ctrl.step(x=x, w=w)
        xf, q = ctrl.ocp.interval(x, u, ww)
        x, J = np.array(xf, dtype=float).reshape(-1), J + float(q)
    return J, x


def _step_stats(times) -> dict:
    t = np.asarray(times[1:] if len(times) > 1 else times, dtype=float)
    return {"step_median_s": float(np.median(t)), "step_p95_s": float(np.percentile(t, 95)),
            "step_max_s": float(t.max()), "first_step_s": float(times[0])}


def benchmark_modes(*, F, Q, R, settings: NMPCSettings, x0, steps: int, P_terminal=None,
                    w=None, rti_settings: RTISettings | None = None, plant=None,
                    rti_init: str = "ipopt") -> dict:
    """Time the IPOPT receding horizon and the RTI on the same problem, in one run.

    Both controllers close the loop for ``steps`` sampling periods from ``x0`` on the same
    plant; each ``step()`` call is timed by wall clock (Python overhead included, the same for
    both).  Medians and 95th percentiles exclude the first (cold) step.

    Parameters
    ----------
    F, Q, R, P_terminal
        As in :func:`wmr_symbolic.engines.nmpc.solve_open_loop`.
    settings : NMPCSettings
        Problem and IPOPT settings of the receding horizon (``settings.dt`` is the sample time;
        ``solver`` must be ``"ipopt"``).
    x0 : array_like, shape (n,)
        Initial state.
    steps : int
        Closed-loop samples (>= 2).
    w : array_like, shape (nw,)
        Constant exogenous parameters; required when ``F`` has a ``w`` input (no default),
        left out when it has none.
    rti_settings : RTISettings, optional
        Default ``RTISettings.from_nmpc(settings)``; horizon and intervals must match.
    plant : callable, optional
        ``plant(x, u) -> (x_next, cost)``: one sample of the plant and the running cost
        accrued on it.  Default: the prediction model itself (RK4 of the OCP with its
        quadrature), so that both closed-loop costs are those of the OCP's own model.
    rti_init : str
        ``"ipopt"`` (default): the RTI starts from the converged IPOPT solution of the first
        sample (an offline solve, not timed as an RTI step); ``"cold"``: from ``x0`` at every
        node and zero controls.

    Returns
    -------
    dict
        ``dt_s``, ``steps``, and for ``mode`` in ``ipopt``, ``rti``: ``<mode>_build_s``,
        ``<mode>_step_median_s``, ``<mode>_step_p95_s``, ``<mode>_step_max_s``,
        ``<mode>_first_step_s``, ``<mode>_closed_loop_cost`` (running cost over the loop plus
        ``x_end^T P x_end``), ``<mode>_failures`` (unsuccessful steps), ``<mode>_x_end``;
        ``ipopt_iterations_mean``, ``rti_prepare_median_s``, ``rti_feedback_median_s``;
        ``rti_ratio_median`` and ``rti_ratio_p95`` (RTI step time / IPOPT step time),
        ``rti_speedup_median`` (the inverse) and ``rti_cost_ratio`` (RTI / IPOPT closed-loop
        cost).  A mode that raises records ``<mode>_error`` instead.
    """
    if not isinstance(settings, NMPCSettings):
        raise WMRTypeError(f"settings: expected NMPCSettings, found {type(settings).__name__}")
    if settings.solver != "ipopt":
        raise ParameterError("settings.solver: expected 'ipopt' (the converged reference mode), "
                             f"found {settings.solver!r}")
    steps = check_real(steps, "steps", positive=True, integer=True)
    if steps < 2:
        raise ParameterError(f"steps: expected an integer >= 2, found {steps}")
    if rti_init not in ("ipopt", "cold"):
        raise ParameterError(f"rti_init: expected 'ipopt' or 'cold', found {rti_init!r}")
    dyn = check_dynamics(F)
    x0 = as_array(x0, "x0", (dyn.nx,))
    if rti_settings is None:
        rti_settings = RTISettings.from_nmpc(settings)
    if not isinstance(rti_settings, RTISettings):
        raise WMRTypeError(f"rti_settings: expected RTISettings, found "
                           f"{type(rti_settings).__name__}")
    if (rti_settings.horizon, rti_settings.intervals) != (settings.horizon, settings.intervals):
        raise ParameterError("rti_settings: expected the horizon and intervals of settings "
                             f"({settings.horizon:g} s, {settings.intervals}), found "
                             f"({rti_settings.horizon:g} s, {rti_settings.intervals})")
    P = np.zeros((dyn.nx, dyn.nx)) if P_terminal is None else as_array(
        P_terminal, "P_terminal", (dyn.nx, dyn.nx))
    out: dict = {"dt_s": settings.dt, "steps": steps}
    t0 = time.perf_counter()
    ipopt = RecedingHorizonNMPC(F=F, Q=Q, R=R, settings=settings, P_terminal=P_terminal,
                                raise_on_failure=False)
    out["ipopt_build_s"] = time.perf_counter() - t0
    ww = np.zeros(dyn.nw) if w is None else as_array(w, "w", (dyn.nw,))
    if plant is None:
        def plant(x, u):
            xf, q = ipopt.ocp.interval(x, u, ww)
            return np.array(xf, dtype=float).reshape(-1), float(q)
    elif not callable(plant):
        raise WMRTypeError(f"plant: expected a callable (x, u) -> (x_next, cost), found "
                           f"{type(plant).__name__}")

    def loop(ctrl, label):
        x, J, times = x0.copy(), 0.0, []
        for _ in range(steps):
            t = time.perf_counter()
            u = ctrl.step(x=x, w=w)
            times.append(time.perf_counter() - t)
            x, q = plant(x, u)
            x = as_array(x, f"plant x_next ({label})", (dyn.nx,))
            J += float(q)
        J += float(x @ P @ x)
        out.update({f"{label}_{k}": v for k, v in _step_stats(times).items()})
        out[f"{label}_closed_loop_cost"] = J
        out[f"{label}_failures"] = sum(not h.success for h in ctrl.history)
        out[f"{label}_x_end"] = x.tolist()

    first = None
    try:
        loop(ipopt, "ipopt")
        out["ipopt_iterations_mean"] = float(np.mean([h.iterations for h in ipopt.history[1:]]))
        ipopt.reset()
        ipopt.step(x=x0, w=w)  # the converged solution of the first sample, for rti_init
        first = ipopt.last_result if ipopt.history[-1].success else None
    except (NumericalFailure, WMRInputError, RuntimeError) as exc:
        out["ipopt_error"] = " ".join(str(exc).split())
    try:
        t0 = time.perf_counter()
        rti = RealTimeNMPC(F=F, Q=Q, R=R, settings=rti_settings, P_terminal=P_terminal,
                           raise_on_failure=False)
        out["rti_build_s"] = time.perf_counter() - t0
        if rti_init == "ipopt" and first is not None:
            rti.initialize(x=first.x, u=first.u)
        out["rti_init"] = rti_init if (rti_init == "cold" or first is not None) else "cold"
        loop(rti, "rti")
        out["rti_prepare_median_s"] = float(np.median([h.prepare_time for h in rti.history[1:]]))
        out["rti_feedback_median_s"] = float(np.median([h.feedback_time for h in rti.history[1:]]))
    except (NumericalFailure, WMRInputError, RuntimeError) as exc:
        out["rti_error"] = " ".join(str(exc).split())
    if "ipopt_step_median_s" in out and "rti_step_median_s" in out:
        out["rti_ratio_median"] = out["rti_step_median_s"] / out["ipopt_step_median_s"]
        out["rti_ratio_p95"] = out["rti_step_p95_s"] / out["ipopt_step_p95_s"]
        out["rti_speedup_median"] = 1.0 / out["rti_ratio_median"]
        out["rti_cost_ratio"] = out["rti_closed_loop_cost"] / out["ipopt_closed_loop_cost"]
    return out


def benchmark_nmpc(*, horizon: float = 10.0, intervals: int = 50, substeps: int = 4,
                   long_horizon: float = 20.0, steps: int = 20, x0=(1.0, -0.5, 0.5, 0.2),
                   solvers: tuple | None = None, modes: bool = True) -> dict:
    """Time NMPC solves on ``example_lq_system`` (Q = I4, R = I2, LQR terminal cost).

    The system is :func:`wmr_symbolic.engines.lq_example.example_lq_system`.

    Parameters
    ----------
    horizon : float
        RHC horizon [s].
    intervals : int
        RHC intervals (the long-horizon solve uses the same interval length).
    substeps : int
        RK4 steps per interval.
    long_horizon : float
        Horizon of the open-loop ``J*`` solve [s].
    steps : int
        Number of closed-loop RHC steps timed per solver.
    x0 : sequence of float, length 4
        Initial state.
    solvers : tuple of str, optional
        Solvers to time (default: all of :data:`AVAILABLE_SOLVERS`).
    modes : bool
        Also run :func:`benchmark_modes` (IPOPT receding horizon against the RTI, same
        settings and ``steps``); its keys are added with the prefix ``modes_``.

    Returns
    -------
    dict
        ``lqr_cost``, ``long_horizon_cost``, ``long_horizon_solve_time_s`` (ipopt, cold start,
        excluding build), ``build_time_s``, and per solver ``rhc_<solver>_step_time_mean_s``,
        ``..._max_s``, ``..._first_s`` (cold), ``..._iterations_mean``,
        ``..._closed_loop_cost`` (or ``rhc_<solver>_error``); ``modes_*`` if ``modes``.
    """
    F, A, B = example_lq_system()
    Q, R = np.eye(4), np.eye(2)
    lq = lqr(A, B, Q, R)
    dt = horizon / intervals
    out: dict = {"lqr_cost": lq.cost(x0), "dt_s": dt, "substeps": substeps, "steps": steps}
    t0 = time.perf_counter()
    long = MultipleShootingOCP(F=F, Q=Q, R=R, P_terminal=lq.P,
                               settings=NMPCSettings(horizon=long_horizon,
                                                     intervals=int(round(long_horizon / dt)),
                                                     substeps=substeps))
    out["build_time_s"] = time.perf_counter() - t0
    res = long.solve(x0=x0)[0]
    out["long_horizon_cost"] = res.cost
    out["long_horizon_solve_time_s"] = res.solve_time
    for solver in (solvers or AVAILABLE_SOLVERS):
        key = f"rhc_{solver}"
        try:
            ctrl = RecedingHorizonNMPC(F=F, Q=Q, R=R, P_terminal=lq.P, settings=NMPCSettings(
                horizon=horizon, intervals=intervals, substeps=substeps, solver=solver))
            J, _ = _closed_loop_cost(ctrl, x0, steps)
        except (NumericalFailure, WMRInputError, RuntimeError) as exc:
            out[f"{key}_error"] = str(exc)
            continue
        times = [h.solve_time for h in ctrl.history]
        out[f"{key}_first_s"] = times[0]
        out[f"{key}_step_time_mean_s"] = float(np.mean(times[1:])) if len(times) > 1 else times[0]
        out[f"{key}_step_time_max_s"] = float(np.max(times[1:])) if len(times) > 1 else times[0]
        out[f"{key}_iterations_mean"] = float(np.mean([h.iterations for h in ctrl.history[1:]] or [0]))
        out[f"{key}_closed_loop_cost"] = J
    if modes:
        res = benchmark_modes(F=F, Q=Q, R=R, P_terminal=lq.P, x0=x0, steps=max(int(steps), 2),
                              settings=NMPCSettings(horizon=horizon, intervals=intervals,
                                                    substeps=substeps))
        out.update({f"modes_{k}": v for k, v in res.items()})
    return out
