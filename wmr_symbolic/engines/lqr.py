"""Generic linearisation and continuous-time LQR (not WMR-specific).

Dynamics convention (shared with :mod:`wmr_symbolic.engines.nmpc`)
-----------------------------------------------------------
A system ``xdot = F(x, u, w)`` is given as a :class:`casadi.Function` whose inputs are named
``"x"`` (n,), ``"u"`` (m,) and optionally ``"w"`` (nw,) -- an exogenous parameter vector
(e.g. a reference signal; it may be absent or empty) -- in that order, and whose **first**
output is ``xdot`` (n,).  Units are those of the caller's model (state units per second).
:func:`dynamics_function` builds such a Function from SX/MX expressions, and
:func:`check_dynamics` validates one and returns its dimensions.

Riccati convention
------------------
For ``xdot = A x + B u`` and the cost ``J = int_0^inf x^T Q x + u^T R u dt`` (paper eq. (10)),
:func:`lqr` returns ``K = R^{-1} B^T P`` (so ``u = -K x``) and the stabilising solution ``P`` of
``A^T P + P A - P B R^{-1} B^T P + Q = 0``; the optimal cost from ``x0`` is ``x0^T P x0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from wmr_symbolic.core.checks import as_array, check_spd
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)

__all__ = ["Dynamics", "dynamics_function", "check_dynamics", "linearize", "LQRResult", "lqr",
           "is_stabilizable", "is_detectable"]


@dataclass(frozen=True, kw_only=True)
class Dynamics:
    """Dimensions of a validated dynamics Function (see :func:`check_dynamics`).

    Attributes
    ----------
    F : casadi.Function
        The Function ``(x, u[, w]) -> xdot``.
    nx, nu, nw : int
        Lengths of ``x``, ``u`` and ``w`` (``nw = 0`` if ``F`` has no ``w`` input).
    has_w : bool
        Whether ``F`` takes a ``w`` input.
    """

    F: ca.Function
    nx: int
    nu: int
    nw: int
    has_w: bool


def dynamics_function(*, x, u, xdot, w=None, name: str = "F") -> ca.Function:
    """Build ``F(x, u[, w]) -> xdot`` from symbolic expressions.

    Parameters
    ----------
    x : casadi.SX or casadi.MX, shape (n, 1)
        Symbolic state.
    u : casadi.SX or casadi.MX, shape (m, 1)
        Symbolic control.
    xdot : casadi.SX or casadi.MX, shape (n, 1)
        Expression of the state derivative in ``x``, ``u`` (and ``w``).
    w : casadi.SX or casadi.MX, shape (nw, 1), optional
        Symbolic exogenous parameters; omitted means ``F`` has no ``w`` input.
    name : str
        Name of the Function.

    Returns
    -------
    casadi.Function
        Inputs ``("x", "u"[, "w"])``, output ``("xdot",)``.
    """
    for nm, val in (("x", x), ("u", u), ("xdot", xdot)) + ((("w", w),) if w is not None else ()):
        if not isinstance(val, (ca.SX, ca.MX)):
            raise WMRTypeError(f"{nm}: expected a casadi SX or MX expression, found {type(val).__name__}")
    if xdot.shape != (x.shape[0], 1) or x.shape[1] != 1:
        raise ShapeError(f"xdot: expected shape ({x.shape[0]}, 1) matching x, found {xdot.shape}")
    ins, names = [x, u], ["x", "u"]
    if w is not None:
        ins.append(w)
        names.append("w")
    return ca.Function(name, ins, [xdot], names, ["xdot"])


def check_dynamics(F) -> Dynamics:
    """Validate a dynamics Function and return its dimensions.

    Parameters
    ----------
    F : casadi.Function
        Inputs named ``"x"``, ``"u"`` and optionally ``"w"``, in that order; first output of the
        same length as ``x`` (``xdot``).

    Returns
    -------
    Dynamics
    """
    if not isinstance(F, ca.Function):
        raise WMRTypeError(f"F: expected a casadi.Function (x, u[, w]) -> xdot, found {type(F).__name__}")
    names = list(F.name_in())
    if names not in (["x", "u"], ["x", "u", "w"]):
        raise WMRInputError(f"F: expected inputs named ('x', 'u') or ('x', 'u', 'w'), found {tuple(names)}")
    for i, nm in enumerate(names):
        if F.size2_in(i) != 1:
            raise ShapeError(f"F input {nm}: expected a column vector, found shape {F.size_in(i)}")
    nx, nu = F.size1_in(0), F.size1_in(1)
    nw = F.size1_in(2) if len(names) == 3 else 0
    if F.n_out() < 1 or F.size_out(0) != (nx, 1):
        found = F.size_out(0) if F.n_out() else None
        raise ShapeError(f"F output xdot: expected shape ({nx}, 1), found {found}")
    if nx < 1 or nu < 1:
        raise ShapeError(f"F: expected at least one state and one control, found nx={nx}, nu={nu}")
    return Dynamics(F=F, nx=nx, nu=nu, nw=nw, has_w=len(names) == 3)


def _eval_dyn(dyn: Dynamics, x, u, w):
    args = [x, u] + ([w] if dyn.has_w else [])
    out = dyn.F(*args)
    return out[0] if isinstance(out, (tuple, list)) else out


def linearize(F, *, x_eq, u_eq, w=None, equilibrium_atol: float | None = 1e-8):
    """Jacobians ``A = dF/dx``, ``B = dF/du`` at ``(x_eq, u_eq, w)`` by CasADi AD.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot`` (see module docstring).
    x_eq : array_like, shape (n,)
        Linearisation state.
    u_eq : array_like, shape (m,)
        Linearisation control.
    w : array_like, shape (nw,), optional
        Exogenous parameters (zeros if omitted; must be omitted or empty if ``F`` has no ``w``).
    equilibrium_atol : float or None
        If not None, require ``max |F(x_eq, u_eq, w)| <= equilibrium_atol`` (an equilibrium);
        otherwise :class:`~wmr_symbolic.core.errors.WMRInputError` names the residual.  Pass ``None``
        to linearise about a non-equilibrium point (the affine term is then discarded).

    Returns
    -------
    A : numpy.ndarray, shape (n, n)
    B : numpy.ndarray, shape (n, m)
    """
    dyn = check_dynamics(F)
    x_eq = as_array(x_eq, "x_eq", (dyn.nx,))
    u_eq = as_array(u_eq, "u_eq", (dyn.nu,))
    w_val = _check_w(dyn, w)
    xs, us = ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu)
    try:
        f = _eval_dyn(dyn, xs, us, ca.DM(w_val))
    except RuntimeError:  # MX-only Function: use MX symbols
        xs, us = ca.MX.sym("x", dyn.nx), ca.MX.sym("u", dyn.nu)
        f = _eval_dyn(dyn, xs, us, ca.DM(w_val))
    jac = ca.Function("linearization", [xs, us], [f, ca.jacobian(f, xs), ca.jacobian(f, us)],
                      ["x", "u"], ["xdot", "A", "B"])
    f0, A, B = (np.array(v, dtype=float) for v in jac(x_eq, u_eq))
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(f0))):
        raise NumericalFailure("non_finite_jacobian", "F or its Jacobians are not finite at the "
                               "linearisation point", where="linearize", state=x_eq)
    if equilibrium_atol is not None and np.abs(f0).max() > equilibrium_atol:
        raise WMRInputError(f"x_eq, u_eq: expected an equilibrium (max |F| <= {equilibrium_atol:g}), "
                            f"found max |F| = {np.abs(f0).max():.3g}; pass equilibrium_atol=None "
                            "to linearise anyway")
    return A.reshape(dyn.nx, dyn.nx), B.reshape(dyn.nx, dyn.nu)


def _check_w(dyn: Dynamics, w):
    if not dyn.has_w:
        if w is not None and np.size(w) != 0:
            raise ShapeError(f"w: F has no 'w' input, expected None or empty, found size {np.size(w)}")
        return np.zeros(0)
    if w is None:
        return np.zeros(dyn.nw)
    return as_array(w, "w", (dyn.nw,))


def _pbh_rank_ok(A, B, *, unstable_only: bool, tol: float) -> tuple[bool, complex | None]:
    """PBH test: rank [A - lam I, B] = n for all eigenvalues lam (with Re lam >= 0 if asked)."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if unstable_only and lam.real < -tol:
            continue
        M = np.hstack([A - lam * np.eye(n), B.astype(complex)])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= tol * max(1.0, s[0]):
            return False, complex(lam)
    return True, None


def is_stabilizable(A, B, *, tol: float = 1e-9) -> bool:
    """PBH stabilizability of ``(A, B)``: rank [A - lam I, B] = n for every Re lam >= 0.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    tol : float
        Relative singular-value threshold of the rank test (eigenvalues with
        Re lam >= -tol count as not asymptotically stable).
    """
    A = as_array(A, "A", (-1, -1))
    B = as_array(B, "B", (A.shape[0], -1))
    return _pbh_rank_ok(A, B, unstable_only=True, tol=tol)[0]


def is_detectable(A, C, *, tol: float = 1e-9) -> bool:
    """PBH detectability of ``(C, A)`` (the dual of stabilizability of ``(A^T, C^T)``)."""
    A = as_array(A, "A", (-1, -1))
    C = as_array(C, "C", (-1, A.shape[0]))
    return _pbh_rank_ok(A.T, C.T, unstable_only=True, tol=tol)[0]


def readonly_copy(a) -> np.ndarray:
    """A read-only copy of ``a`` (the arrays of the engines' result objects)."""
    a = np.array(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class LQRResult:
    """Continuous-time LQR solution (arrays are read-only).

    Attributes
    ----------
    K : numpy.ndarray, shape (m, n)
        Optimal gain, ``u = -K x`` (``K = R^{-1} B^T P``).
    P : numpy.ndarray, shape (n, n)
        Stabilising symmetric positive (semi)definite CARE solution; cost-to-go ``x^T P x``
        (cost units).
    closed_loop_eigenvalues : numpy.ndarray, shape (n,), complex
        Eigenvalues of ``A - B K`` [1/s]; all have negative real part.
    riccati_residual : float
        Frobenius norm of ``A^T P + P A - P B R^{-1} B^T P + Q``.
    riccati_residual_relative : float
        ``riccati_residual`` divided by the sum of the Frobenius norms of the four terms
        (dimensionless, ~ machine precision times conditioning for a backward-stable solve).
    """

    K: np.ndarray
    P: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    riccati_residual: float
    riccati_residual_relative: float

    def cost(self, x0) -> float:
        """Optimal infinite-horizon cost ``x0^T P x0`` from ``x0`` (shape (n,))."""
        x0 = as_array(x0, "x0", (self.P.shape[0],))
        return float(x0 @ self.P @ x0)


def lqr(A, B, Q, R) -> LQRResult:
    """Solve the continuous algebraic Riccati equation (CARE) for ``xdot = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix [1/s].
    B : array_like, shape (n, m)
        Input matrix.
    Q : array_like, shape (n, n)
        State weight, symmetric positive definite.
    R : array_like, shape (m, m)
        Control weight, symmetric positive definite.

    Returns
    -------
    LQRResult

    Raises
    ------
    ShapeError, WMRInputError
        Bad shapes, non-SPD ``Q`` or ``R``, or ``(A, B)`` not stabilizable (the message names the
        uncontrollable eigenvalue with Re >= 0).
    NumericalFailure
        ``cause="riccati_failed"`` if scipy's CARE solver fails or the result is not stabilising.
    """
    A = as_array(A, "A", (-1, -1))
    n = A.shape[0]
    if A.shape != (n, n) or n < 1:
        raise ShapeError(f"A: expected a square matrix (n, n), found {A.shape}")
    B = as_array(B, "B", (n, -1))
    m = B.shape[1]
    if m < 1:
        raise ShapeError(f"B: expected shape ({n}, m) with m >= 1, found {B.shape}")
    Q = check_spd(Q, "Q", n)
    R = check_spd(R, "R", m)
    Q, R = 0.5 * (Q + Q.T), 0.5 * (R + R.T)
    ok, lam = _pbh_rank_ok(A, B, unstable_only=True, tol=1e-9)
    if not ok:
        raise WMRInputError(f"(A, B): expected a stabilizable pair, found an uncontrollable mode with "
                            f"eigenvalue {lam:.6g} (Re >= 0)")
    # Q SPD implies (Q^{1/2}, A) observable, hence detectable; checked for completeness.
    ok, lam = _pbh_rank_ok(A.T, np.linalg.cholesky(Q), unstable_only=True, tol=1e-9)
    if not ok:  # pragma: no cover - impossible for SPD Q
        raise WMRInputError(f"(Q^(1/2), A): expected a detectable pair, found unobservable mode {lam:.6g}")
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NumericalFailure("riccati_failed", f"solve_continuous_are failed: {exc}",
                               where="lqr") from exc
    if not np.all(np.isfinite(P)):
        raise NumericalFailure("riccati_failed", "CARE solution is not finite", where="lqr")
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R, B.T @ P)
    eig = np.linalg.eigvals(A - B @ K)
    if eig.real.max() >= 0:
        raise NumericalFailure("riccati_failed", f"CARE solution is not stabilising (max Re eig = "
                               f"{eig.real.max():.3g})", where="lqr")
    terms = (A.T @ P, P @ A, P @ B @ K, Q)
    res = terms[0] + terms[1] - terms[2] + terms[3]
    res_norm = float(np.linalg.norm(res))
    scale = float(sum(np.linalg.norm(t) for t in terms))
    return LQRResult(K=readonly_copy(K), P=readonly_copy(P),
                     closed_loop_eigenvalues=readonly_copy(eig), riccati_residual=res_norm,
                     riccati_residual_relative=res_norm / scale)
