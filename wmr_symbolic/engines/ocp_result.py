"""Results of the multiple-shooting optimal control problem and of the controllers built on it.

:class:`OptimalControlResult` is one solution of the OCP
(:meth:`wmr_symbolic.engines.nmpc.MultipleShootingOCP.solve`); :class:`StepRecord` is the
solver record of one step of a receding-horizon controller or of the real-time iteration;
:class:`ConvergedCostResult` is the outcome of the horizon-doubling check
(:func:`wmr_symbolic.engines.convergence.converged_cost`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OptimalControlResult", "StepRecord", "ConvergedCostResult"]


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalControlResult:
    """Solution of one discrete optimal control problem (arrays are read-only).

    Attributes
    ----------
    cost : float
        ``J*`` = RK4-integrated running cost over ``[0, T]`` + terminal cost (cost units).
    running_cost, terminal_cost : float
        The two parts of ``cost``.
    t : numpy.ndarray, shape (N+1,)
        Node times [s] (relative to the start of the horizon).
    x : numpy.ndarray, shape (N+1, n)
        State at the nodes.
    u : numpy.ndarray, shape (N, m)
        Piecewise-constant control on each interval.
    status : str
        Solver return status (e.g. ``"Solve_Succeeded"``).
    success : bool
        Whether the solver reports success.  Never use a result with ``success=False`` as an
        optimum.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall-clock time of the solver call [s].
    solver : str
        NLP solver name.
    max_gap : float
        Largest absolute equality-constraint violation (initial condition and continuity).
    """

    cost: float
    running_cost: float
    terminal_cost: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_time: float
    solver: str
    max_gap: float


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    """Solver record of one controller step (receding horizon or real-time iteration).

    Shared by :class:`wmr_symbolic.engines.rhc.RecedingHorizonNMPC` and
    :class:`wmr_symbolic.engines.rti.RealTimeNMPC`.

    Attributes
    ----------
    status : str
        Solver status (IPOPT's ``return_status``; for the RTI ``"qp_solved"`` or the QP
        solver's failure).
    success : bool
    iterations : int
        NLP solver iterations (receding horizon) or SQP iterations, i.e. QPs solved (RTI).
    solve_time : float or None
        Wall-clock time of the step's solver work [s]: the NLP solver call, or for the RTI the
        preparation (linearisation) plus the feedback (QP) of the sample (None if the solver
        raised).
    cost : float or None
        Predicted ``J`` from the current state (None if the solver raised); for the RTI the
        Gauss-Newton model of ``J`` at the new iterate (exact for linear dynamics).
    warm_started : bool
    prepare_time, feedback_time : float or None
        RTI only: the two parts of ``solve_time`` [s] (None for the receding horizon).
    """

    status: str
    success: bool
    iterations: int
    solve_time: float | None
    cost: float | None
    warm_started: bool
    prepare_time: float | None = None
    feedback_time: float | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class ConvergedCostResult:
    """Outcome of :func:`~wmr_symbolic.engines.convergence.converged_cost`.

    Attributes
    ----------
    cost : float
        ``J*`` at the longest horizon tried.
    horizons : tuple of float
        Horizons tried [s].
    costs : tuple of float
        ``J*`` for each horizon.
    relative_change : float
        ``|J(T_last) - J(T_prev)| / |J(T_last)|`` of the last doubling.
    converged : bool
        Whether ``relative_change < rel_tol``.
    result : OptimalControlResult
        Solution at the longest horizon.
    """

    cost: float
    horizons: tuple
    costs: tuple
    relative_change: float
    converged: bool
    result: OptimalControlResult
