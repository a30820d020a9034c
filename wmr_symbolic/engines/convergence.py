"""The horizon-doubling convergence check of ``J*`` (not WMR-specific).

:func:`converged_cost` solves the multiple-shooting OCP
(:func:`wmr_symbolic.engines.nmpc.solve_open_loop`) for a horizon, doubles the horizon and the
number of intervals (the interval length stays fixed) and stops when ``J*`` changes by less
than a relative tolerance: the finite-horizon optimum then stands for the infinite-horizon cost
of paper eq. (10).
"""

from __future__ import annotations

import math
from dataclasses import replace

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure
from wmr_symbolic.engines.lqr import check_dynamics
from wmr_symbolic.engines.nmpc import NMPCSettings, solve_open_loop
from wmr_symbolic.engines.ocp_result import ConvergedCostResult

__all__ = ["converged_cost"]


def converged_cost(*, F, x0, Q, R, settings: NMPCSettings, P_terminal=None, w=None,
                   rel_tol: float = 1e-3, max_doublings: int = 6,
                   raise_on_failure: bool = True) -> ConvergedCostResult:
    """Double the horizon (at fixed interval length) until ``J*`` changes by less than ``rel_tol``.

    Parameters
    ----------
    F, x0, Q, R, P_terminal
        As in :func:`solve_open_loop`.
    settings : NMPCSettings
        Settings of the first (shortest) horizon; each doubling doubles ``horizon`` and
        ``intervals`` so the interval length ``h`` stays fixed.
    w : array_like, shape (nw,), optional
        Constant exogenous parameters (a per-interval ``w`` cannot be extended).
    rel_tol : float
        Relative change threshold (default 0.1 %).
    max_doublings : int
        Maximum number of doublings.
    raise_on_failure : bool
        Raise ``NumericalFailure("horizon_not_converged")`` if no doubling meets ``rel_tol``
        (solver failures always raise ``"solver_failed"`` when True); otherwise return with
        ``converged=False``.

    Returns
    -------
    wmr_symbolic.engines.ocp_result.ConvergedCostResult
    """
    check_real(rel_tol, "rel_tol", positive=True)
    max_doublings = check_real(max_doublings, "max_doublings", positive=True, integer=True)
    dyn = check_dynamics(F)
    if dyn.has_w and w is not None:
        w = as_array(w, "w", (dyn.nw,))
    horizons, costs = [], []
    s, res, rel = settings, None, math.inf
    for i in range(max_doublings + 1):
        res = solve_open_loop(F=F, x0=x0, Q=Q, R=R, settings=s, P_terminal=P_terminal, w=w,
                              raise_on_failure=True)
        horizons.append(s.horizon)
        costs.append(res.cost)
        if i > 0:
            rel = abs(costs[-1] - costs[-2]) / max(abs(costs[-1]), 1e-300)
            if rel < rel_tol:
                break
        s = replace(s, horizon=2 * s.horizon, intervals=2 * s.intervals)
    converged = rel < rel_tol
    if not converged and raise_on_failure:
        raise NumericalFailure("horizon_not_converged", f"J* changed by {rel:.3g} (> {rel_tol:g}) at "
                               f"the last doubling; horizons tried {horizons} s, costs {costs}",
                               where="nmpc", state=as_array(x0, "x0", (dyn.nx,)))
    return ConvergedCostResult(cost=costs[-1], horizons=tuple(horizons), costs=tuple(costs),
                               relative_change=rel, converged=converged, result=res)
