"""The Gauss-Newton linearisation of one shooting interval, for the real-time iteration.

:func:`gauss_newton_stage` gives, at ``(x, u, w)``, the end state of the interval
(:func:`wmr_symbolic.engines.interval.interval_function`), its Jacobians ``A_k``, ``B_k`` and
the Gauss-Newton Hessian block and gradient of its running cost;
:class:`wmr_symbolic.engines.rti.RealTimeNMPC` maps it over the horizon to build its QP.

Gauss-Newton Hessian
--------------------
In :func:`~wmr_symbolic.engines.integrate.rk4_quadrature` the running cost of an interval is
``q = sum_s c_s l(X_s, u)`` over the RK4 stage states ``X_s`` (``x``, ``x + h/2 k1``,
``x + h/2 k2``, ``x + h k3`` of every substep) with weights ``c_s = h_sub/6 * (1, 2, 2, 1)``
and ``l(x, u) = x^T Q x + u^T R u``.  With ``Q = L_Q L_Q^T`` and ``R = L_R L_R^T``
(Cholesky) this is a sum of squares ``q = ||r||^2`` of the residual
``r = (sqrt(c_s) L_Q^T X_s, sqrt(c_s) L_R^T u)_s``, because every ``c_s > 0``.  The Gauss-Newton
Hessian ``2 J^T J`` (``J = dr/d(x, u)``) is therefore positive semidefinite, is exact when
``F`` is linear, and needs only first derivatives.  The code does not assume the weights: it
reads ``c_s`` and ``X_s`` off ``rk4_quadrature`` itself, and checks at construction that the
weights are positive and that ``||r||^2`` equals the quadrature ``q`` at a test point.  The
terminal block is ``2 P``.

Compilation
-----------
With ``compile=True`` (default) the per-interval Gauss-Newton stage
(:func:`gauss_newton_stage_with_length`: ``xf, A_k, B_k``, Gauss-Newton block and gradient,
with the interval length ``h`` as an input) is generated as C and compiled with ``cc``
(:data:`COMPILE_FLAGS`, :func:`wmr_symbolic.engines.build.compile_function`); a missing
compiler raises :class:`wmr_symbolic.engines.build.CompileError`.  The linearisation of
:class:`wmr_symbolic.engines.rti.RealTimeNMPC` (the stage mapped over ``N`` with ``.map(N)``,
the stacked QP matrices, the defects) is an MX Function around it.  Because ``h`` is an input
and ``N`` only maps the stage, one library serves every horizon and sampling time of a model
(the horizon study runs many of them on one).  The stage is built with one joint Jacobian
sweep and common-subexpression elimination; compiled, a linearisation is much faster than in
the virtual machine, and about as fast as compiling the whole linearisation per ``N`` and
``h``.
"""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np

from wmr_symbolic.core.cache import as_build_cache
from wmr_symbolic.core.checks import check_real, check_spd
from wmr_symbolic.core.errors import NumericalFailure, WMRTypeError
from wmr_symbolic.engines.build import compile_function
from wmr_symbolic.engines.integrate import rk4_quadrature
from wmr_symbolic.engines.interval import symbol_type
from wmr_symbolic.engines.lqr import Dynamics, _eval_dyn

__all__ = ["COMPILE_FLAGS", "gauss_newton_stage", "gauss_newton_stage_with_length",
           "stage_at_length", "compiled_stage", "check_stage"]

#: Compiler flags of the stage: on the WMR prediction model -O1 runs as fast as -O2 and
#: compiles sooner.
COMPILE_FLAGS = ("-O1",)


def gauss_newton_stage(dyn: Dynamics, Q, R, *, dt: float, substeps: int) -> ca.Function:
    """Linearisation of one shooting interval with its Gauss-Newton cost blocks.

    Parameters
    ----------
    dyn : Dynamics
        Validated dynamics (:func:`wmr_symbolic.engines.lqr.check_dynamics`).
    Q : numpy.ndarray, shape (n, n)
        Running state weight (SPD).
    R : numpy.ndarray, shape (m, m)
        Running control weight (SPD).
    dt : float
        Interval length [s].
    substeps : int
        RK4 steps per interval.

    Returns
    -------
    casadi.Function
        ``stage(x (n), u (m), w (nw)) -> (xf (n), A (n, n), B (n, m), H (n+m, n+m),
        g (n+m), q)``: ``xf = Phi(x, u, w)``, ``A = dxf/dx``, ``B = dxf/du``, the Gauss-Newton
        Hessian ``H = 2 J^T J`` and gradient ``g = 2 J^T r`` of the running cost
        ``q = ||r||^2`` with respect to ``(x, u)`` (see the module docstring).  All outputs are
        dense.  It evaluates :func:`gauss_newton_stage_with_length` at ``h = dt``.

    Raises
    ------
    NumericalFailure
        ``"not_sum_of_squares"`` if the quadrature of ``rk4_quadrature`` is not a positively
        weighted sum of stage costs (then the Gauss-Newton form would be wrong).
    """
    return stage_at_length(gauss_newton_stage_with_length(dyn, Q, R, dt=dt, substeps=substeps), dt)


def stage_at_length(stage_h: ca.Function, dt: float) -> ca.Function:
    """``(x, u, w) -> outputs`` of a stage Function ``(x, u, w, h)`` at ``h = dt``."""
    ins = [ca.MX.sym(nm, stage_h.sparsity_in(i)) for i, nm in enumerate(stage_h.name_in()[:3])]
    return ca.Function("rti_stage", ins, stage_h.call(ins + [ca.MX(float(dt))]),
                       stage_h.name_in()[:3], stage_h.name_out())


def gauss_newton_stage_with_length(dyn: Dynamics, Q, R, *, dt: float,
                                   substeps: int) -> ca.Function:
    """:func:`gauss_newton_stage` with the interval length ``h`` as a fourth input.

    ``stage(x, u, w, h) -> (xf, A, B, H, g, q)``: one Function, so one compiled library, for
    every horizon and sampling time of a model.  The quadrature weights are checked at
    ``h = dt`` (they are ``h / substeps / 6 * (1, 2, 2, 1)``, positive for every ``h > 0``).
    """
    if not isinstance(dyn, Dynamics):
        raise WMRTypeError(f"dyn: expected Dynamics (from check_dynamics), found "
                           f"{type(dyn).__name__}")
    n, m = dyn.nx, dyn.nu
    Q, R = check_spd(Q, "Q", n), check_spd(R, "R", m)
    dt = check_real(dt, "dt", positive=True)
    substeps = int(check_real(substeps, "substeps", positive=True, integer=True))
    try:  # built once per model and weights in a process (a study builds it for every (H, h))
        import hashlib
        key = (hashlib.sha256(dyn.F.serialize().encode()).hexdigest(), Q.tobytes(),
               R.tobytes(), substeps)
    except RuntimeError:  # a Function that cannot be serialised is built every time
        key = None
    if key is None or key not in _GN_STAGES:
        built = _build_gauss_newton_stage(dyn, Q, R, substeps)
        if key is None:
            return _checked(built, dt)
        _GN_STAGES[key] = built
    return _checked(_GN_STAGES[key], dt)


_GN_STAGES: dict = {}  # (model, Q, R, substeps) -> (stage, quadrature weights of h)


def compiled_stage(stage_h: ca.Function, build_cache) -> ca.Function:
    """The compiled stage (:func:`~wmr_symbolic.engines.build.compile_function`), remembered by
    the build cache (:meth:`~wmr_symbolic.core.cache.BuildCache.recall`) for a stage kept in
    this module's memo: a study asks for it for every (H, h), and generating its C to find the
    library again costs more than the lookup."""
    build = as_build_cache(build_cache)
    kept = any(stage_h is built[0] for built in _GN_STAGES.values())  # alive: its id is unique
    key = f"rti_stage:{id(stage_h)}"
    if kept and shutil.which("cc") is not None:  # without a compiler: compile_function's error
        ext = build.recall(key)
        if ext is not None and (build.folder is None or (build.folder / "lib").is_dir()):
            return ext
    ext = compile_function(stage_h, name="wmr_rti_stage", flags=COMPILE_FLAGS,
                           build_cache=build)
    if kept:
        build.remember(key, ext)
    return ext


def _checked(built, dt: float) -> ca.Function:
    """The stage of ``built = (stage, weights)`` after checking its quadrature weights at dt."""
    stage, weights = built
    c = np.array(weights(dt), dtype=float).reshape(-1)
    if np.any(c <= 0) or abs(c.sum() - dt) > 1e-12 * dt:
        raise NumericalFailure("not_sum_of_squares", "rk4_quadrature: expected positive stage "
                               f"weights summing to dt = {dt:g}, found {c.tolist()}", where="rti")
    return stage


def _build_gauss_newton_stage(dyn: Dynamics, Q, R, substeps: int) -> tuple:
    n, m, nw = dyn.nx, dyn.nu, dyn.nw
    sym = symbol_type(dyn)
    x, u, w, h = sym.sym("x", n), sym.sym("u", m), sym.sym("w", nw), sym.sym("h")
    stage_states, stage_costs = [], []

    def rhs(xx):  # record what rk4_quadrature evaluates the running cost at, and how it weighs it
        out = _eval_dyn(dyn, xx, u, w)
        stage_states.append(xx)
        stage_costs.append(sym.sym(f"l{len(stage_costs)}"))
        return out, stage_costs[-1]

    xf, q_lin = rk4_quadrature(rhs, x, dt=h, substeps=substeps)
    lsym = ca.vertcat(*stage_costs)
    weights_expr = ca.jacobian(q_lin, lsym)
    if ca.depends_on(weights_expr, ca.vertcat(x, u, w, lsym)):
        raise NumericalFailure("not_sum_of_squares", "rk4_quadrature: expected the running cost "
                               "to be a constant-weighted sum of stage costs, found weights that "
                               "depend on the state", where="rti")
    weights = ca.Function("weights", [h], [weights_expr])
    LQ = np.linalg.cholesky(Q)
    LR = np.linalg.cholesky(R)
    res = []
    for i, xs in enumerate(stage_states):
        root = ca.sqrt(weights_expr[i])
        res.append(root * ca.mtimes(ca.DM(LQ.T), xs))
        res.append(root * ca.mtimes(ca.DM(LR.T), u))
    r = ca.vertcat(*res)
    xu = ca.vertcat(x, u)
    # one Jacobian of (xf, r): the stage states are intermediate values of xf, so a joint
    # sweep shares their derivatives (half the operations of two separate Jacobians)
    Jall = ca.densify(ca.jacobian(ca.vertcat(xf, r), xu))
    A, B, J = Jall[:n, :n], Jall[:n, n:], Jall[n:, :]
    H = 2 * ca.mtimes(J.T, J)
    g = 2 * ca.mtimes(J.T, r)
    q = ca.dot(r, r)
    outs = [ca.densify(e) for e in (xf, A, B, H, g, q)]
    if sym is ca.SX:
        outs = ca.cse(outs)
    return ca.Function("wmr_rti_stage", [x, u, w, h], outs,
                       ["x", "u", "w", "h"], ["xf", "A", "B", "H", "g", "q"]), weights


def check_stage(stage: ca.Function, interval: ca.Function, n, m, nw) -> None:
    """``||r||^2`` of the Gauss-Newton stage equals the quadrature of the interval function."""
    rng = np.random.default_rng(0)
    # a small state: near the origin, where a model is usually regular
    x, u, w = 0.1 * rng.standard_normal(n), rng.standard_normal(m), rng.standard_normal(nw)
    xf_a, *_, q_a = stage(x, u, w)
    xf_b, q_b = interval(x, u, w)
    q_a, q_b = float(q_a), float(q_b)
    # 1e-10 relative: both are the same few hundred floating-point operations, reordered
    if abs(q_a - q_b) > 1e-10 * max(1.0, abs(q_b)) or \
            float(ca.norm_inf(xf_a - xf_b)) > 1e-10 * max(1.0, float(ca.norm_inf(xf_b))):
        raise NumericalFailure("not_sum_of_squares", f"Gauss-Newton residual: ||r||^2 = {q_a!r}, "
                               f"expected the RK4 quadrature q = {q_b!r}", where="rti")
