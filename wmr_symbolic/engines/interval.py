"""One shooting interval of the multiple-shooting OCP: RK4 with the running-cost quadrature.

``Phi(x, u, w) -> (xf, q)`` is ``substeps`` classical RK4 steps of the dynamics over the
interval length ``h`` with ``u`` and ``w`` held, and ``q`` the running cost
``int x^T Q x + u^T R u dt`` integrated by the same steps
(:func:`wmr_symbolic.engines.integrate.rk4_quadrature`).  The OCP
(:class:`wmr_symbolic.engines.nmpc.MultipleShootingOCP`) and the real-time iteration
(:class:`wmr_symbolic.engines.rti.RealTimeNMPC`) build their problems from it.

Compiling the interval only
---------------------------
``NMPCSettings(compile_interval=True)`` (with ``expand=False``) compiles just the shooting
interval and the derivatives IPOPT's exact Hessian needs (:func:`compiled_interval`) and calls
them from the MX graph of the NLP.  The interval is written as an MX graph of calls to one SX
stage function with the interval length ``h`` as an input (:func:`interval_with_length`), so
its C is small (the SX derivatives of the whole interval are several times larger and take the
compiler much longer) and one library serves every ``N`` and ``h`` of a model.  On the WMR
``J*`` problem this makes the IPOPT solves several times faster than the virtual machine, for
one compilation per prediction model, with the same optimum to rounding.  ``J*`` uses it: a
``wmr compare`` solves it many times per model.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_spd
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.engines.build import load_library
from wmr_symbolic.engines.integrate import rk4_quadrature
from wmr_symbolic.engines.lqr import Dynamics, _eval_dyn

__all__ = ["ocp_weights", "symbol_type", "interval_function", "INTERVAL_FLAGS",
           "interval_with_length", "compiled_interval"]


def ocp_weights(Q, R, P_terminal, nx, nu):
    """The running weights ``Q`` (SPD, n x n), ``R`` (SPD, m x m) and the terminal weight
    ``P_terminal`` (symmetric PSD, zero if None), checked and symmetrised."""
    Q = check_spd(Q, "Q", nx)
    R = check_spd(R, "R", nu)
    if P_terminal is None:
        P = np.zeros((nx, nx))
    else:
        P = as_array(P_terminal, "P_terminal", (nx, nx))
        if not np.allclose(P, P.T, atol=1e-10 * max(1.0, np.abs(P).max())):
            raise WMRInputError("P_terminal: expected a symmetric matrix, found max |P - P^T| = "
                                f"{np.abs(P - P.T).max():.3g}")
        if np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-12 * max(1.0, np.abs(P).max()):
            raise WMRInputError("P_terminal: expected a positive semidefinite matrix, found "
                                f"smallest eigenvalue {np.linalg.eigvalsh(0.5 * (P + P.T)).min():.6g}")
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T), 0.5 * (P + P.T)


def symbol_type(dyn: Dynamics):
    """``casadi.SX`` if ``F`` can be called with SX symbols, else ``casadi.MX`` (MX-only
    dynamics, e.g. a LAPACK solve)."""
    try:
        _eval_dyn(dyn, ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu), ca.SX.sym("w", dyn.nw))
    except RuntimeError:
        return ca.MX
    return ca.SX


def interval_function(dyn: Dynamics, Q, R, dt, substeps) -> ca.Function:
    """``Phi(x, u, w) -> (xf, q)``: RK4 over one interval with the running-cost quadrature."""
    sym = symbol_type(dyn)
    x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)

    def rhs(xx):
        return _eval_dyn(dyn, xx, u, w), ca.bilin(ca.DM(Q), xx, xx) + ca.bilin(ca.DM(R), u, u)

    xf, q = rk4_quadrature(rhs, x, dt=dt, substeps=substeps)
    return ca.Function("interval", [x, u, w], [xf, q], ["x", "u", "w"], ["xf", "q"])


#: Compiler flags of :func:`compiled_interval` (-O1: as fast as -O2 here, compiles sooner).
INTERVAL_FLAGS: tuple = ("-O1",)


def interval_with_length(dyn: Dynamics, Q, R, substeps) -> ca.Function:
    """``Phi(x, u, w, h) -> (xf, q)``: the shooting interval with its length ``h`` as an input.

    The same arithmetic as :func:`interval_function` (``substeps`` RK4 steps of
    :func:`~wmr_symbolic.engines.integrate.rk4_quadrature`), written as an MX graph of calls to
    one SX function ``stage(x, u, w) -> (xdot, l)``.  Its derivatives are then graphs of calls
    to the small derivatives of ``stage``, whose C compiles quickly (the SX Hessian of the
    whole interval is tens of thousands of straight-line operations, slow for the compiler's
    register allocation).
    """
    sym = symbol_type(dyn)  # MX-only dynamics give an MX stage
    x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)
    stage = ca.Function("stage", [x, u, w],
                        [_eval_dyn(dyn, x, u, w),
                         ca.bilin(ca.DM(Q), x, x) + ca.bilin(ca.DM(R), u, u)],
                        ["x", "u", "w"], ["xdot", "l"])
    X, U, W = ca.MX.sym("x", dyn.nx), ca.MX.sym("u", dyn.nu), ca.MX.sym("w", dyn.nw)
    h = ca.MX.sym("h")
    xf, q = rk4_quadrature(lambda xx: stage(xx, U, W), X, dt=h, substeps=substeps)
    return ca.Function("wmr_ms_interval", [X, U, W, h], [xf, q], ["x", "u", "w", "h"],
                       ["xf", "q"])


def compiled_interval(dyn: Dynamics, Q, R, *, dt: float, substeps: int, build_cache=None,
                      compiler: str = "cc") -> ca.Function:
    """The shooting interval ``(x, u, w) -> (xf, q)`` evaluated from compiled C, with the
    derivatives an NLP solver asks for.

    :func:`interval_with_length` and the derivatives that IPOPT's exact Hessian needs (its
    Jacobian, its reverse derivative and the Jacobian of that) are generated as C, compiled
    (:data:`INTERVAL_FLAGS`) into one library and loaded with ``casadi.external``, which finds
    the derivatives by CasADi's naming convention (``jac_``, ``adj1_``).  The interval length
    is an input, so one library serves every ``N`` and ``h`` of a model.  The values are those
    of the virtual-machine interval (the same operations in the same order; compiled without
    ``-ffast-math``, so they agree bit for bit on x86-64).

    Parameters
    ----------
    dyn : wmr_symbolic.engines.lqr.Dynamics
    Q, R : numpy.ndarray
        Running weights.
    dt : float
        Interval length [s].
    substeps : int
        RK4 steps per interval.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep the library there (named by the SHA-256 of its C, the flags and the compiler) and
        load it from there the next time; without one it is compiled in a temporary folder,
        once per process (memoised by its C source).
    compiler : str

    Returns
    -------
    casadi.Function
        ``interval(x, u, w) -> (xf, q)``, an MX Function calling the library.

    Raises
    ------
    wmr_symbolic.engines.build.CompileError
        No working C compiler (there is no fallback to the virtual machine).
    """
    phi = interval_with_length(dyn, Q, R, substeps)
    adj = phi.reverse(1)
    ext = load_library([phi, phi.jacobian(), adj, adj.jacobian()], name="wmr_ms_interval",
                       flags=INTERVAL_FLAGS, build_cache=build_cache, compiler=compiler)
    x, u, w = ca.MX.sym("x", dyn.nx), ca.MX.sym("u", dyn.nu), ca.MX.sym("w", dyn.nw)
    xf, q = ext(x, u, w, float(dt))
    return ca.Function("interval", [x, u, w], [xf, q], ["x", "u", "w"], ["xf", "q"])
