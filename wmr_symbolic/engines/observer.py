"""Generic nonlinear disturbance observer (paper section 3.2, eqs. (21)-(22)).

For a system with a disturbance d ∈ Rˡ entering through g_d,

    ẋ = f(x, w) + g_u(x, w) u + g_d(x, w) d,

the observer (22) is

    d̂ = η + ρ(x),
    η̇ = −h(x) { g_d(x, w) [η + ρ(x)] + f(x, w) + g_u(x, w) u },      h(x) = ∂ρ/∂x  (l×n, by AD).

Along trajectories, d̃ = d − d̂ obeys  d̃̇ = ḋ − h(x) g_d(x, w) d̃, so for a constant d the error
decays with the eigenvalues of h g_d (which the designer makes positive definite / Hurwitz
after the sign change).

Default design (:func:`linear_rho`): ρ(x) = L x with a constant gain matrix L (l×n).  With
``DisturbanceObserver(..., rho=None, gain=k)`` and a constant g_d, the default is
L = k g_d⁺ = k (g_dᵀ g_d)⁻¹ g_dᵀ, so h g_d = k I: for the WMR (g_d = [0; I₂]) this is
ρ(x) = k x₂, the "k times the last block of x" observer, and every component of d̃ decays as
exp(−k t).

Compensation (21), generalized: u_d solves g_u u_d = −g_d d̂.  This requires a *matched*
disturbance, range(g_d) ⊆ range(g_u); with g_u = [0; Z], g_d = [0; I] it is u_d = −Z⁻¹ d̂.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_depends_only, check_real
from wmr_symbolic.core.errors import (
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.control_affine import ControlAffineSystem

__all__ = ["DisturbanceObserver", "UnmatchedDisturbanceError", "linear_rho"]


class UnmatchedDisturbanceError(WMRInputError):
    """The disturbance input g_d is not in the range of the control input g_u (not matched)."""


def linear_rho(x: ca.SX, gain_matrix) -> ca.SX:
    """Linear observer design vector ρ(x) = L x.

    Parameters
    ----------
    x : casadi.SX, shape (n, 1)
        State symbol.
    gain_matrix : array_like, shape (l, n)
        Constant gain L [units of d per unit of x]; then h(x) = L.

    Returns
    -------
    casadi.SX, shape (l, 1)
    """
    if not isinstance(x, ca.SX) or x.size2() != 1:
        raise WMRTypeError(f"x: expected a casadi.SX column, found {type(x).__name__} "
                           f"{getattr(x, 'shape', '')}")
    L = as_array(gain_matrix, "gain_matrix", (-1, x.size1()))
    return ca.mtimes(ca.DM(L), x)


def _zero_rows(M: ca.SX) -> list[bool]:
    return [all(M[i, j].is_zero() for j in range(M.size2())) for i in range(M.size1())]


class DisturbanceObserver:
    """Disturbance observer (22) and compensation (21) for a control-affine system.

    Parameters
    ----------
    system : ControlAffineSystem
        Nominal dynamics: ``system.f`` = f(x, w) (n×1), ``system.g`` = g_u(x, w) (n×m).
    g_d : casadi.SX or array_like, shape (n, l)
        Disturbance input matrix g_d(x, w) (may depend on x and w only).
    rho : casadi.SX, shape (l, 1), optional
        Design vector ρ(x) (depends on x only), e.g. ``linear_rho(system.x, L)``.
    gain : float, optional
        Used when ``rho`` is None: ρ(x) = gain · g_d⁺ x (requires a constant g_d of full column
        rank), giving h g_d = gain · I.
    match_tol : float
        Relative tolerance of the matched-disturbance check (see Raises).
    check_points : int
        Number of pseudo-random points (x, w) ~ N(0, I), seed 0, at which matching is checked
        when g_u or g_d are not constant (a constant pair is checked exactly once).

    Attributes (casadi.Function, ``wn`` = ``system.w_name``)
    ----------
    d_hat : ``(x, eta) -> d_hat``                       d̂ = η + ρ(x), shape (l, 1)
    eta_rate : ``(x, u, eta, wn) -> eta_dot``           η̇ of (22) (argument order of docs/design.md)
    compensation : ``(x, d_hat, wn) -> u_d``            u_d with g_u u_d = −g_d d̂
    h : ``(x) -> h``                                    observer gain h = ∂ρ/∂x, shape (l, n)
    error_gain : ``(x, wn) -> h_g_d``                   h g_d (l×l); d̃̇ = −h g_d d̃ for constant d
    rho_function : ``(x) -> rho``

    Raises
    ------
    UnmatchedDisturbanceError
        If g_d is not in the range of g_u: ‖(I − g_u g_u⁺) g_d‖ > match_tol · max(1, ‖g_d‖)
        at a check point.
    ShapeError, WMRInputError, WMRTypeError, ParameterError
        For wrong shapes, foreign symbols, or an unusable default design.
    """

    def __init__(self, *, system: ControlAffineSystem, g_d, rho: ca.SX | None = None,
                 gain: float | None = None, match_tol: float = 1e-9, check_points: int = 16):
        if not isinstance(system, ControlAffineSystem):
            raise WMRTypeError(f"system: expected ControlAffineSystem, found {type(system).__name__}")
        x, w, f, g_u = system.x, system.w, system.f, system.g
        n, m = system.n, system.m
        if not isinstance(g_d, ca.SX):
            if isinstance(g_d, ca.MX):
                raise WMRTypeError("g_d: expected casadi.SX or array_like, found MX")
            g_d = ca.SX(ca.DM(as_array(g_d, "g_d", (n, -1))))
        if g_d.size1() != n or g_d.size2() < 1:
            raise ShapeError(f"g_d: expected shape ({n}, l) with l >= 1, found {g_d.shape}")
        check_depends_only(g_d, [x, w], "g_d", "x and w")
        l = g_d.size2()
        match_tol = check_real(match_tol, "match_tol", positive=True)
        check_points = check_real(check_points, "check_points", positive=True, integer=True)
        g_d_const = not ca.depends_on(g_d, ca.vertcat(x, w)) if g_d.numel() else True
        if rho is None:
            if gain is None:
                raise ParameterError("rho: expected an expression rho(x) or a scalar gain for the "
                                     "default design, found neither")
            gain = check_real(gain, "gain", nonnegative=True)   # 0: the observer off, d̂ = η
            if not g_d_const:
                raise ParameterError("gain: the default rho(x) = gain * pinv(g_d) x needs a constant "
                                     "g_d, found g_d depending on x or w; pass rho explicitly")
            Gd = np.array(ca.evalf(g_d))
            if np.linalg.matrix_rank(Gd) < l:
                raise ParameterError(f"g_d: expected full column rank {l} for the default rho, found "
                                     f"rank {np.linalg.matrix_rank(Gd)}")
            rho = linear_rho(x, gain * np.linalg.pinv(Gd))
        else:
            if gain is not None:
                raise ParameterError("gain: expected None when rho is given, found "
                                     f"{gain!r}")
            if not isinstance(rho, ca.SX):
                raise WMRTypeError(f"rho: expected casadi.SX, found {type(rho).__name__}")
            if rho.shape != (l, 1):
                raise ShapeError(f"rho: expected shape ({l}, 1), found {rho.shape}")
            check_depends_only(rho, [x], "rho", "x")
        self.system, self.g_d, self.rho = system, g_d, rho
        self.n, self.m, self.l, self.k = n, m, l, system.k
        wn = system.w_name
        eta = ca.SX.sym("eta", l)
        u = ca.SX.sym("u", m)
        d_hat_sym = ca.SX.sym("d_hat", l)
        h = ca.jacobian(rho, x)
        d_hat = eta + rho
        eta_dot = -ca.mtimes(h, ca.mtimes(g_d, d_hat) + f + ca.mtimes(g_u, u))
        self._check_matched(x, w, g_u, g_d, match_tol, check_points)
        u_d = self._compensation_expr(g_u, g_d, d_hat_sym)
        self.rho_function = ca.Function("rho", [x], [rho], ["x"], ["rho"])
        self.h = ca.Function("h", [x], [h], ["x"], ["h"])
        self.d_hat = ca.Function("d_hat", [x, eta], [d_hat], ["x", "eta"], ["d_hat"])
        self.eta_rate = ca.Function("eta_rate", [x, u, eta, w], [eta_dot], ["x", "u", "eta", wn],
                                    ["eta_dot"])
        self.compensation = ca.Function("compensation", [x, d_hat_sym, w], [u_d],
                                        ["x", "d_hat", wn], ["u_d"])
        self.error_gain = ca.Function("error_gain", [x, w], [ca.mtimes(h, g_d)], ["x", wn],
                                      ["h_g_d"])

    @staticmethod
    def _check_matched(x, w, g_u, g_d, tol, npts):
        xw = ca.vertcat(x, w)
        G = ca.Function("G", [x, w], [g_u, g_d])
        const = not ca.depends_on(ca.vertcat(ca.vec(g_u), ca.vec(g_d)), xw)
        rng = np.random.default_rng(0)
        pts = [(np.zeros(x.size1()), np.zeros(w.size1()))] if const else [
            (rng.standard_normal(x.size1()), rng.standard_normal(w.size1())) for _ in range(npts)]
        for xv, wv in pts:
            Gu, Gd = (np.array(M, dtype=float) for M in G(xv, wv))
            if not (np.all(np.isfinite(Gu)) and np.all(np.isfinite(Gd))):
                continue
            resid = Gd - Gu @ np.linalg.lstsq(Gu, Gd, rcond=None)[0]
            r = float(np.linalg.norm(resid))
            if r > tol * max(1.0, float(np.linalg.norm(Gd))):
                raise UnmatchedDisturbanceError(
                    f"g_d: expected a matched disturbance (range(g_d) in range(g_u)), found "
                    f"||(I - g_u pinv(g_u)) g_d|| = {r:.3g} at x = {np.round(xv, 4).tolist()}")

    @staticmethod
    def _compensation_expr(g_u, g_d, d_hat):
        """u_d solving g_u u_d = −g_d d̂.

        If the structurally non-zero rows of g_u are exactly m rows and contain every non-zero row
        of g_d (e.g. g_u = [0; Z], g_d = [0; I]), solve that square block: u_d = −Z⁻¹(g_d d̂)_block.
        Otherwise use the least-squares solution u_d = −(g_uᵀg_u)⁻¹ g_uᵀ g_d d̂ (exact for a
        matched disturbance and g_u of full column rank).
        """
        m = g_u.size2()
        rhs = -ca.mtimes(g_d, d_hat)
        zu, zd = _zero_rows(g_u), _zero_rows(g_d)
        rows = [i for i, z in enumerate(zu) if not z]
        if len(rows) == m and all(zu[i] <= zd[i] for i in range(g_u.size1())):
            return ca.solve(g_u[rows, :], rhs[rows])
        return ca.solve(ca.mtimes(g_u.T, g_u), ca.mtimes(g_u.T, rhs))

    def eta0_for(self, *, x0, d_hat0=None) -> np.ndarray:
        """Initial observer state η(0) = d̂(0) − ρ(x(0)) giving the requested d̂(0).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        d_hat0 : array_like, shape (l,), optional
            Requested initial estimate [units of d]; default zeros.

        Returns
        -------
        numpy.ndarray, shape (l,)
        """
        x0 = as_array(x0, "x0", (self.n,))
        d0 = np.zeros(self.l) if d_hat0 is None else as_array(d_hat0, "d_hat0", (self.l,))
        return d0 - np.array(self.rho_function(x0), dtype=float).reshape(-1)
