"""Receding-horizon NMPC on top of the multiple-shooting OCP of :mod:`wmr_symbolic.engines.nmpc`.

Controller
----------
:class:`RecedingHorizonNMPC` builds one :class:`~wmr_symbolic.engines.nmpc.MultipleShootingOCP`
(with the solver configured for warm starts) and, at every sampling instant, solves it from the
measured state and returns the first control ``u_0``, to be held for ``settings.dt`` seconds.
From the second step on, the previous solution shifted by one interval (and, if
``settings.warm_start_duals``, the shifted multipliers) is the initial guess; a failed solve is
never used as a warm start.  Every solve is recorded as a :class:`StepRecord` in ``history``.

Timing
------
:func:`benchmark_nmpc` times cold and warm-started solves on the linear test system
:func:`wmr_symbolic.engines.nmpc.example_lq_system` (the WMR benchmark problem is timed by
:func:`wmr_symbolic.studies.bench.bench_compare`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from wmr_symbolic.core.checks import as_array
from wmr_symbolic.core.errors import NumericalFailure, WMRInputError
from wmr_symbolic.engines.lqr import lqr
from wmr_symbolic.engines.nmpc import (
    AVAILABLE_SOLVERS,
    MultipleShootingOCP,
    NMPCSettings,
    OptimalControlResult,
    example_lq_system,
)

__all__ = ["StepRecord", "RecedingHorizonNMPC", "benchmark_nmpc"]


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    """Solver record of one receding-horizon step.

    Attributes
    ----------
    status : str
    success : bool
    iterations : int
    solve_time : float or None
        Wall-clock time of the solver call [s] (None if the solver raised).
    cost : float or None
        Predicted ``J*`` from the current state (None if the solver raised).
    warm_started : bool
    """

    status: str
    success: bool
    iterations: int
    solve_time: float | None
    cost: float | None
    warm_started: bool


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

    def reset(self) -> None:
        """Forget the warm start and the history."""
        self.history.clear()
        self.last_result = None
        self._raw = None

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
        w : array_like, shape (nw,) or (N, nw), optional
            Exogenous parameters over the horizon (constant or per interval).

        Returns
        -------
        numpy.ndarray, shape (m,)
            Control to apply during the next ``dt`` seconds.
        """
        warm = self._raw is not None
        z0, lam_g0, lam_x0 = self._shifted() if warm else (None, None, None)
        x = as_array(x, "x", (self.ocp.dyn.nx,))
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


def benchmark_nmpc(*, horizon: float = 10.0, intervals: int = 50, substeps: int = 4,
                   long_horizon: float = 20.0, steps: int = 20, x0=(1.0, -0.5, 0.5, 0.2),
                   solvers: tuple | None = None) -> dict:
    """Time NMPC solves on ``example_lq_system`` (Q = I4, R = I2, LQR terminal cost).

    The system is :func:`wmr_symbolic.engines.nmpc.example_lq_system`.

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

    Returns
    -------
    dict
        ``lqr_cost``, ``long_horizon_cost``, ``long_horizon_solve_time_s`` (ipopt, cold start,
        excluding build), ``build_time_s``, and per solver ``rhc_<solver>_step_time_mean_s``,
        ``..._max_s``, ``..._first_s`` (cold), ``..._iterations_mean``,
        ``..._closed_loop_cost`` (or ``rhc_<solver>_error``).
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
    return out
