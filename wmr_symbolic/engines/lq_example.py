"""A linear-quadratic test system for the optimal control engines (not WMR-specific)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.engines.lqr import dynamics_function

__all__ = ["example_lq_system"]


def example_lq_system(*, lam: float = 1.0):
    """A 4-state linear test system shaped like the paper's error model.

    ``x = (x1, x2)`` with ``x1, x2`` in R^2: ``x1' = -lam x1 + x2``, ``x2' = u`` (u in R^2).

    Parameters
    ----------
    lam : float
        Error-filter gain ``lambda`` [1/s] (> 0).

    Returns
    -------
    F : casadi.Function
        ``(x, u) -> xdot`` with x (4,), u (2,).
    A : numpy.ndarray, shape (4, 4)
    B : numpy.ndarray, shape (4, 2)
    """
    lam = check_real(lam, "lam", positive=True)
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    A = np.block([[-lam * I2, I2], [Z2, Z2]])
    B = np.vstack([Z2, I2])
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    F = dynamics_function(x=x, u=u, xdot=ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u),
                          name="lq_example")
    return F, A, B
