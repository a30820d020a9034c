"""Real-time NMPC by the SQP real-time iteration (RTI) on the multiple-shooting OCP.

Problem
-------
The same discrete problem as :class:`wmr_symbolic.engines.nmpc.MultipleShootingOCP`: dynamics
``F(x, u[, w])``, ``N`` intervals of ``h = T / N`` with ``substeps`` RK4 steps each (``Phi``),
the running cost ``q_k`` integrated by the same RK4 steps
(:func:`wmr_symbolic.engines.nmpc.rk4_quadrature`), the terminal cost ``x_N^T P x_N``, control
bounds on ``u_0..u_{N-1}`` and state bounds on ``x_1..x_N``; the decision vector is
``z = [x_0, u_0, x_1, ..., u_{N-1}, x_N]``.

Real-time iteration
-------------------
:class:`RealTimeNMPC` keeps an iterate ``zbar``.  At each sample it solves **one** quadratic
program in the step ``dz``, linearised at ``zbar``::

    min  1/2 dz^T H dz + g^T dz
    s.t. dx_0 = x - xbar_0                        (the measured state)
         dx_{k+1} = A_k dx_k + B_k du_k + d_k,    d_k = Phi(xbar_k, ubar_k, w_k) - xbar_{k+1}
         bounds - zbar  on  du_k, dx_{k+1}

applies ``u_0 = ubar_0 + du_0`` and shifts ``zbar + dz`` by one interval as the next iterate
(the last node and control are repeated).  ``A_k, B_k`` are the exact Jacobians of ``Phi``.

The work splits into a **preparation** that needs only ``zbar`` and ``w``
(:meth:`RealTimeNMPC.prepare`: the linearisation, all of the QP data) and a **feedback** that
needs the measured state (:meth:`RealTimeNMPC.feedback`: one QP solve); a caller can run the
preparation while it waits for the next measurement.  :meth:`RealTimeNMPC.step` does both.
With ``iterations_per_sample > 1`` the step takes that many full SQP steps (no globalisation).
A sample without an iterate (the first one, unless :meth:`RealTimeNMPC.initialize` gave one)
starts from the measured state at every node and zero controls and takes up to
``cold_start_iterations`` (default 10) full steps, so that the first plan is converged.

Gauss-Newton Hessian
--------------------
In :func:`~wmr_symbolic.engines.nmpc.rk4_quadrature` the running cost of an interval is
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

QP solver
---------
``qp_solver`` is ``"hpipm"`` (default), ``"osqp"``, ``"daqp"`` or ``"qrqp"``
(:data:`RTI_QP_SOLVERS`), all through ``casadi.conic`` on the sparse multiple-shooting QP.
For HPIPM the OCP structure is given explicitly (options ``N``, ``nx``, ``nu``, ``ng``; ``nu``
has ``N + 1`` entries, the last 0): it then solves the QP by a Riccati recursion.  Measured on
random QPs of this shape (6 states, 2 controls, control bounds, tolerance 1e-8, 2 cores, median
of repeated calls), and as the feedback phase of the RTI on the WMR receding-horizon problem
(6 states, 2 controls, ``N = 20``, 300 samples of ``line_nominal``):

============  ==============  ===============  =========================
solver        QP, N = 20      QP, N = 300      RTI feedback, WMR N = 20
============  ==============  ===============  =========================
hpipm         0.36 ms         29 ms            0.26 ms
osqp          0.77 ms         630 ms           0.68 ms
qrqp          2.3 ms          (minutes)        0.49 ms
daqp          2.7 ms          --               --
============  ==============  ===============  =========================

HPIPM is the fastest, by 2x at ``N = 20`` and 20x at ``N = 300`` (it is linear in ``N``);
OSQP needs many ADMM iterations to reach the accuracy of an interior point; qrqp and DAQP
are general active-set methods (qrqp does well on the warm, nearly unchanged QPs of the RTI,
but scales badly with ``N``).  HPIPM needs finite bounds: infinite bounds of the step are
replaced by ``+-qp_inf`` and a step that reaches half of it is reported as a failure, not
applied; with ``qp_inf = 1e6`` and a tight ``qp_tol`` it stalls (maximum iterations), hence
the defaults ``qp_inf = 1e4``, ``qp_tol = 1e-8``.

The node states of the new iterate satisfy the box bounds ``x_lb``/``x_ub`` (up to the QP
tolerance), so the model is next evaluated inside them; the RK4 stage states inside an interval
are not bounded.

Compilation
-----------
With ``compile=True`` (default) the per-interval Gauss-Newton stage
(:func:`gauss_newton_stage_with_length`: ``xf, A_k, B_k``, Gauss-Newton block and gradient,
with the interval length ``h`` as an input) is generated as C and compiled with ``cc``
(:data:`COMPILE_FLAGS`, :func:`wmr_symbolic.engines.nmpc.compile_function`); a missing
compiler raises :class:`wmr_symbolic.engines.codegen.CompileError`.  The linearisation (the
stage mapped over ``N`` with ``.map(N)``, the stacked QP matrices, the defects) is an MX
Function around it.  Because ``h`` is an input and ``N`` only maps the stage, one library
serves every horizon and sampling time of a model (the horizon study runs 12 of them on one).
On the WMR prediction model (25k operations per interval after one joint Jacobian sweep and
common-subexpression elimination) a linearisation at ``N = 20`` takes 0.23 ms against 2.4 ms
in the virtual machine (0.22 ms when the whole linearisation was compiled, per ``N`` and
``h``), and compiling the stage 3.3 s.  The linearisation hands its QP data to the
QP solver as CasADi matrices (no NumPy round trip), so a sample costs two calls and a
few vector operations in Python.  (CasADi's buffer interface, ``Function.buffer``, would save
the remaining call overhead, but with HPIPM in CasADi 3.8.2 it returns stale solutions from
the second call on, and calling the HPIPM conic inside an MX Function crashes; both are
avoided.)

Timing
------
Measured by :func:`wmr_symbolic.engines.rhc.benchmark_modes` on the WMR receding-horizon
problem (6 states, 2 controls, ``N = 20``, 2 substeps, ``line_nominal``, 300 samples on the
prediction model, 2 cores, one run): RTI step 0.53-0.66 ms median, 0.80-0.86 ms p95
(preparation 0.18-0.23 ms, feedback 0.33-0.40 ms), against 16.8 ms median, 26.6 ms p95 for the
warm-started IPOPT receding horizon (25-32x), with the same closed-loop cost to 1e-12.

Failure
-------
A QP that fails (infeasible, iteration limit, non-finite or artificially bounded step) is
recorded in :attr:`RealTimeNMPC.history` with ``success=False`` and a status that names the
solver's return code; the step is discarded (the iterate is not updated).  With
``raise_on_failure=True`` (default) :class:`~wmr_symbolic.core.errors.NumericalFailure`
(``"solver_failed"``) names the step; otherwise the first control of the shifted previous plan
is returned, so the caller must check ``history[-1].success``.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real, check_spd
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    WMRTypeError,
)
from wmr_symbolic.engines.lqr import Dynamics, _eval_dyn, check_dynamics
from wmr_symbolic.engines.nmpc import (
    NMPCSettings,
    StepRecord,
    _as_weights,
    _check_bound_lengths,
    _check_w_traj,
    _interval_function,
    _symbol_type,
    _validate_bounds,
    compile_function,
    decision_bounds,
    rk4_quadrature,
)

__all__ = ["RTI_QP_SOLVERS", "COMPILE_FLAGS", "RTISettings", "RealTimeNMPC",
           "gauss_newton_stage", "gauss_newton_stage_with_length"]

RTI_QP_SOLVERS: tuple[str, ...] = tuple(
    s for s in ("hpipm", "osqp", "daqp", "qrqp") if ca.has_conic(s))
"""QP solvers usable as ``RTISettings.qp_solver`` in this CasADi build."""

#: Compiler flags of the stage: on the WMR prediction model (25k operations per interval) -O1
#: runs as fast as -O2 and compiles in 2.8-3.3 s, not 4.6 s.
COMPILE_FLAGS = ("-O1",)

_QP_MAX_ITER = {"hpipm": 100, "osqp": 10000, "qrqp": 1000}

_HPIPM_STATUS = {1: "maximum iterations", 2: "minimum step length", 3: "NaN in the solution",
                 4: "inconsistent equality constraints"}


@dataclass(frozen=True, kw_only=True)
class RTISettings:
    """Settings of :class:`RealTimeNMPC` (validated at construction).

    The discretisation and bound fields have the names and meaning of
    :class:`wmr_symbolic.engines.nmpc.NMPCSettings`; :meth:`from_nmpc` copies them.

    Attributes
    ----------
    horizon : float
        Prediction horizon ``T`` [s], > 0.
    intervals : int
        Number of shooting intervals ``N`` >= 1; ``dt = T / N`` is the sampling period.
    substeps : int
        RK4 steps per interval (>= 1).
    u_lb, u_ub : tuple of float, optional
        Control bounds, length ``m`` (``+-inf`` allowed).
    x_lb, x_ub : tuple of float, optional
        State bounds on ``x_1..x_N``, length ``n``.
    qp_solver : str
        One of :data:`RTI_QP_SOLVERS` (default ``"hpipm"``, see the module docstring).
    qp_tol : float
        QP tolerance (HPIPM residuals ``res_g/b/d/m_max``; OSQP ``eps_abs``/``eps_rel``;
        qrqp ``constr_viol_tol``/``dual_inf_tol``; DAQP uses its own defaults).
    qp_max_iter : int, optional
        QP iteration limit (default per solver: HPIPM 100, OSQP 10000, qrqp 1000; DAQP its own).
    qp_inf : float
        Bound that replaces an infinite bound of the step ``dz`` (HPIPM needs finite bounds);
        a step with ``|dz| >= qp_inf / 2`` is reported as a failure.
    iterations_per_sample : int
        SQP iterations (QPs) per sample; 1 is the real-time iteration.
    cold_start_iterations : int
        SQP iterations of a sample that starts without an iterate (the first after
        construction or :meth:`RealTimeNMPC.reset`, unless :meth:`RealTimeNMPC.initialize` was
        called); they stop early once ``max |dz| <= 10 qp_tol``.  The first sample is usually not
        time critical, and a converged first plan is what the shifted warm starts rely on.
    compile : bool
        Compile the linearisation to C (default True).
    """

    horizon: float
    intervals: int
    substeps: int = 4
    u_lb: tuple | None = None
    u_ub: tuple | None = None
    x_lb: tuple | None = None
    x_ub: tuple | None = None
    qp_solver: str = "hpipm"
    qp_tol: float = 1e-8
    qp_max_iter: int | None = None
    qp_inf: float = 1e4
    iterations_per_sample: int = 1
    cold_start_iterations: int = 10
    compile: bool = True

    def __post_init__(self):
        check_real(self.horizon, "horizon", positive=True)
        object.__setattr__(self, "horizon", float(self.horizon))
        if not isinstance(self.qp_solver, str) or self.qp_solver not in RTI_QP_SOLVERS:
            raise ParameterError(f"qp_solver: expected one of {RTI_QP_SOLVERS}, found "
                                 f"{self.qp_solver!r}")
        for nm in ("intervals", "substeps", "iterations_per_sample", "cold_start_iterations") + (
                ("qp_max_iter",) if self.qp_max_iter is not None else ()):
            if check_real(getattr(self, nm), nm, positive=True, integer=True) < 1:
                raise ParameterError(f"{nm}: expected an integer >= 1, found {getattr(self, nm)!r}")
            object.__setattr__(self, nm, int(getattr(self, nm)))
        for nm in ("qp_tol", "qp_inf"):
            object.__setattr__(self, nm, check_real(getattr(self, nm), nm, positive=True))
        if not isinstance(self.compile, bool):
            raise WMRTypeError(f"compile: expected a bool, found {self.compile!r}")
        _validate_bounds(self)

    @property
    def dt(self) -> float:
        """Interval length and sampling period ``h = T / N`` [s]."""
        return self.horizon / self.intervals

    @classmethod
    def from_nmpc(cls, settings: NMPCSettings, **changes) -> "RTISettings":
        """RTI settings with the horizon, intervals, substeps and bounds of ``settings``.

        Parameters
        ----------
        settings : NMPCSettings
        **changes
            Any :class:`RTISettings` field to set as well (e.g. ``qp_solver="osqp"``).
        """
        if not isinstance(settings, NMPCSettings):
            raise WMRTypeError(f"settings: expected NMPCSettings, found {type(settings).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ParameterError(f"changes: expected RTISettings fields, found {unknown}")
        base = {nm: getattr(settings, nm) for nm in
                ("horizon", "intervals", "substeps", "u_lb", "u_ub", "x_lb", "x_ub")}
        return cls(**{**base, **changes})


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
    return _at_length(gauss_newton_stage_with_length(dyn, Q, R, dt=dt, substeps=substeps), dt)


def _at_length(stage_h: ca.Function, dt: float) -> ca.Function:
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
_COMPILED_STAGES: dict = {}  # (id of a stage kept in _GN_STAGES, cache folder) -> compiled


def _compiled_stage(stage_h: ca.Function, build_cache) -> ca.Function:
    """The compiled stage (:func:`~wmr_symbolic.engines.nmpc.compile_function`), once per
    memoised stage and cache folder in a process (a study asks for it for every (H, h))."""
    kept = any(stage_h is built[0] for built in _GN_STAGES.values())
    key = (id(stage_h), None if build_cache is None else str(build_cache.folder))
    if kept and key in _COMPILED_STAGES and shutil.which("cc") is not None:  # else: its error
        if build_cache is None or (build_cache.folder / "lib").is_dir():
            return _COMPILED_STAGES[key]
    ext = compile_function(stage_h, name="wmr_rti_stage", flags=COMPILE_FLAGS, cache=build_cache)
    if kept:
        _COMPILED_STAGES[key] = ext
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
    sym = _symbol_type(dyn)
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


def _self_check(stage: ca.Function, interval: ca.Function, n, m, nw) -> None:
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


class RealTimeNMPC:
    """Real-time NMPC: one Gauss-Newton SQP iteration (one QP) per sample, warm started.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot`` (see :mod:`wmr_symbolic.engines.lqr`).
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : RTISettings or NMPCSettings
        An ``NMPCSettings`` is converted with :meth:`RTISettings.from_nmpc` (RTI defaults for
        the rest).
    P_terminal : array_like, shape (n, n), optional
        Terminal weight (symmetric PSD); zero if omitted.
    build_cache : wmr_symbolic.core.cache.ResultCache, optional
        Keep the compiled stage there and reuse it when the same one is compiled again
        (:func:`~wmr_symbolic.engines.nmpc.compile_function`; without it, once per process).
    raise_on_failure : bool
        If True (default) a failed QP raises ``NumericalFailure("solver_failed")`` naming the
        step; if False the failure is recorded in :attr:`history` and the first control of the
        shifted previous plan is returned.

    Attributes
    ----------
    history : list of StepRecord
        One record per sample (:meth:`feedback`).
    interval : casadi.Function
        ``(x, u, w) -> (xf, q)``: the prediction model over one interval with its running cost,
        the same as ``MultipleShootingOCP.interval`` (to simulate the nominal closed loop).
    stage : casadi.Function
        The per-interval linearisation (:func:`gauss_newton_stage`).
    stage_function : casadi.Function
        ``(x, u, w, h) -> ...``: the same with the interval length as an input
        (:func:`gauss_newton_stage_with_length`; compiled, ``External``, if
        ``settings.compile``).
    linearization : casadi.Function
        ``(z, w) -> (h, a, g, b, f)``: QP data at ``z`` (an MX Function mapping
        :attr:`stage_function`).
    build_time : float
        Construction time [s] (including compilation).
    """

    def __init__(self, *, F, Q, R, settings, P_terminal=None, raise_on_failure: bool = True,
                 build_cache=None):
        t_build = time.perf_counter()
        from wmr_symbolic.core.cache import check_cache
        check_cache(build_cache, "build_cache")
        if isinstance(settings, NMPCSettings):
            settings = RTISettings.from_nmpc(settings)
        if not isinstance(settings, RTISettings):
            raise WMRTypeError("settings: expected RTISettings or NMPCSettings, found "
                               f"{type(settings).__name__}")
        if not isinstance(raise_on_failure, bool):
            raise WMRTypeError(f"raise_on_failure: expected a bool, found {raise_on_failure!r}")
        self.settings = settings
        self.raise_on_failure = raise_on_failure
        self.dyn = check_dynamics(F)
        n, m, nw, N = self.dyn.nx, self.dyn.nu, self.dyn.nw, settings.intervals
        self.Q, self.R, self.P = _as_weights(Q, R, P_terminal, n, m)
        _check_bound_lengths(settings, n, m)
        self.nz = N * (n + m) + n
        self.interval = _interval_function(self.dyn, self.Q, self.R, settings.dt, settings.substeps)
        stage_h = gauss_newton_stage_with_length(self.dyn, self.Q, self.R, dt=settings.dt,
                                                 substeps=settings.substeps)
        if settings.compile:  # one library per model: h is an input, N only maps it
            stage_h = _compiled_stage(stage_h, build_cache)
        self.stage_function = stage_h
        self.stage = _at_length(stage_h, settings.dt)
        _self_check(self.stage, self.interval, n, m, nw)
        self._lb_abs, self._ub_abs = decision_bounds(self.settings, nx=self.dyn.nx, nu=self.dyn.nu)
        self.linearization = self._linearization_function()
        self.qp = self._qp_solver(self.linearization.sparsity_out("h"),
                                  self.linearization.sparsity_out("a"))
        self._small_functions()
        self._w = ca.DM.zeros(N * nw, 1)
        self._zdm = ca.DM.zeros(self.nz, 1)       # the iterate zbar (linearisation point)
        self._z = np.zeros(self.nz)               # the same as a NumPy array
        self._qp_data: tuple | None = None        # QP data at zbar (DM)
        self.history: list[StepRecord] = []
        self.reset()
        self.build_time = time.perf_counter() - t_build

    # -- construction --------------------------------------------------------------------------
    def _linearization_function(self) -> ca.Function:
        n, m, nw, N = self.dyn.nx, self.dyn.nu, self.dyn.nw, self.settings.intervals
        z, wv = ca.MX.sym("z", self.nz), ca.MX.sym("w", N * nw)
        XU = ca.reshape(z[:N * (n + m)], n + m, N)
        Xk, Uk = XU[:n, :], XU[n:, :]
        Xnext = ca.horzcat(XU[:n, 1:], z[N * (n + m):]) if N > 1 else z[N * (n + m):]
        W = ca.reshape(wv, nw, N)
        # the stage Function itself is mapped (h repeated): no wrapper call per interval
        xf, A, B, H, g, q = self.stage_function.map(N)(Xk, Uk, W,
                                                        ca.DM.ones(1, N) * self.settings.dt)
        defect = xf - Xnext
        AB = [ca.horzcat(a, b) for a, b in zip(ca.horzsplit(A, n), ca.horzsplit(B, m))]
        Hblocks = ca.horzsplit(H, n + m) + [ca.MX(ca.DM(2 * self.P))]
        Hqp = ca.diagcat(*Hblocks)
        rows, cols = [], []
        for k in range(N):
            for i in range(n):
                rows.append(k * n + i)
                cols.append((k + 1) * (n + m) + i)
        eye = ca.DM(ca.Sparsity.triplet(N * n, self.nz, rows, cols), -1.0)
        Aqp = ca.horzcat(ca.diagcat(*AB), ca.MX(N * n, n)) + eye
        xN = z[N * (n + m):]
        gqp = ca.vertcat(ca.vec(g), 2 * ca.mtimes(ca.DM(self.P), xN))
        f = ca.sum2(q) + ca.bilin(ca.DM(self.P), xN, xN)
        return ca.Function("rti_linearization", [z, wv],
                           [Hqp, Aqp, gqp, -ca.vec(defect), f],
                           ["z", "w"], ["h", "a", "g", "b", "f"])

    def _small_functions(self) -> None:
        """Shift, QP bounds and update as (uncompiled) CasADi Functions: a call costs a few
        microseconds, a NumPy <-> DM conversion of the iterate several times more."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        z, dz, x, k = (ca.MX.sym("z", self.nz), ca.MX.sym("dz", self.nz), ca.MX.sym("x", n),
                       n + m)
        # (x_k, u_k) <- (x_{k+1}, u_{k+1}); x_{N-1} <- x_N; u_{N-1} and x_N repeated
        zs = ca.vertcat(z[k:N * k], z[N * k:], z[(N - 1) * k + n:N * k], z[N * k:])
        self._shift_fn = ca.Function("rti_shift", [z], [zs], ["z"], ["z_shifted"])
        # step bounds: dx_0 = x - xbar_0; -inf - z = -inf
        d0 = x - z[:n]
        lbx = ca.vertcat(d0, ca.DM(self._lb_abs[n:]) - z[n:])
        ubx = ca.vertcat(d0, ca.DM(self._ub_abs[n:]) - z[n:])
        self._bounds_fn = ca.Function("rti_bounds", [z, x], [lbx, ubx], ["z", "x"],
                                      ["lbx", "ubx"])
        # new iterate; x_0 = x exactly, not xbar_0 + (x - xbar_0) in floating point
        self._update_fn = ca.Function("rti_update", [z, dz, x],
                                      [ca.vertcat(x, z[n:] + dz[n:])], ["z", "dz", "x"],
                                      ["z_new"])

    def _qp_solver(self, hsp: ca.Sparsity, asp: ca.Sparsity) -> ca.Function:
        s = self.settings
        n, m, N = self.dyn.nx, self.dyn.nu, s.intervals
        opts: dict = {"error_on_fail": False, "print_time": False}
        max_iter = s.qp_max_iter if s.qp_max_iter is not None else _QP_MAX_ITER.get(s.qp_solver)
        if s.qp_solver == "hpipm":
            tol = s.qp_tol
            opts.update({"N": N, "nx": [n] * (N + 1), "nu": [m] * N + [0], "ng": [0] * (N + 1),
                         "inf": s.qp_inf,
                         "hpipm": {"mode": "speed", "iter_max": max_iter, "res_g_max": tol,
                                   "res_b_max": tol, "res_d_max": tol, "res_m_max": tol}})
        elif s.qp_solver == "osqp":
            opts["osqp"] = {"verbose": False, "eps_abs": s.qp_tol, "eps_rel": s.qp_tol,
                            "max_iter": max_iter, "polish": True}
        elif s.qp_solver == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "print_info": False,
                         "max_iter": max_iter, "constr_viol_tol": s.qp_tol,
                         "dual_inf_tol": s.qp_tol})
        return ca.conic("rti_qp", s.qp_solver, {"h": hsp, "a": asp}, opts)

    def _set_iterate(self, z) -> None:
        self._zdm = ca.DM(z) if not isinstance(z, ca.DM) else z
        self._z = np.array(self._zdm.nonzeros())

    def _linearize(self) -> None:
        self._qp_data = self.linearization(self._zdm, self._w)

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the iterate (the next sample starts cold) and the history."""
        self.history.clear()
        self._have_iterate = False
        self._shift_pending = False
        self._prepared = False
        self._prepare_time = 0.0
        self._last_step = math.inf

    def initialize(self, *, x, u) -> None:
        """Set the iterate of the next sample (e.g. an LQR closed loop or an IPOPT solution).

        Parameters
        ----------
        x : array_like, shape (N+1, n)
            Node states, ``x[0]`` at the coming sample.
        u : array_like, shape (N, m)
            Controls on each interval.
        """
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        x = as_array(x, "x", (N + 1, n))
        u = as_array(u, "u", (N, m))
        self._set_iterate(np.concatenate([np.hstack([x[:N], u]).reshape(-1), x[N]]))
        self._have_iterate, self._shift_pending, self._prepared = True, False, False

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """The current iterate: node states (N+1, n) and controls (N, m) (copies).

        After a sample this is the plan computed at that sample (not yet shifted).
        """
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        XU = self._z[:N * (n + m)].reshape(N, n + m)
        x = np.vstack([XU[:, :n], self._z[N * (n + m):][None, :]])
        return x.copy(), XU[:, n:].copy()

    # -- one sample ----------------------------------------------------------------------------
    def prepare(self, *, w=None) -> None:
        """Preparation phase: shift the iterate and build the QP at it (no measurement needed).

        Parameters
        ----------
        w : array_like, shape (nw,) or (N, nw)
            Exogenous parameters over the coming horizon (constant or per interval).
            Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
            otherwise); leave it out when it has none.

        Notes
        -----
        Without an iterate (first sample, no :meth:`initialize`) the linearisation needs the
        measured state, so it is deferred to :meth:`feedback`.
        """
        t0 = time.perf_counter()
        if w is not None or self.dyn.nw:
            self._w = ca.DM(_check_w_traj(self.dyn, w, self.settings.intervals).reshape(-1))
        if not self._have_iterate:
            self._prepared = False
            self._prepare_time = time.perf_counter() - t0
            return
        if self._shift_pending:
            self._set_iterate(self._shift_fn(self._zdm))
            self._shift_pending = False
        self._linearize()
        self._prepared = True
        self._prepare_time = time.perf_counter() - t0

    def feedback(self, *, x) -> np.ndarray:
        """Feedback phase: solve the prepared QP from the measured state and return ``u_0``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state.

        Returns
        -------
        numpy.ndarray, shape (m,)
            Control to apply during the next ``dt`` seconds.
        """
        n, m = self.dyn.nx, self.dyn.nu
        x = as_array(x, "x", (n,))
        t0 = time.perf_counter()
        prep = self._prepare_time
        warm = self._have_iterate
        if not self._have_iterate:  # cold start: x at every node, zero controls
            N = self.settings.intervals
            self._set_iterate(np.concatenate([np.tile(np.concatenate([x, np.zeros(m)]), N), x]))
            self._have_iterate = True
            self._linearize()
        elif not self._prepared:
            raise ParameterError("feedback: expected a QP prepared by prepare() for this sample, "
                                 "found none (call prepare() or step())")
        z_before = self._zdm
        iters, ok, status, cost = 0, True, "qp_solved", None
        n_it = self.settings.iterations_per_sample if warm else self.settings.cold_start_iterations
        for it in range(n_it):
            if it > 0:
                self._linearize()
            ok, status, dz, qp_cost = self._solve_qp(x)
            if not ok:
                break
            iters += 1
            cost = float(self._qp_data[4]) + qp_cost
            self._set_iterate(self._update_fn(self._zdm, dz, x))
            if not warm and self._last_step <= 10 * self.settings.qp_tol:
                break
        if not ok:  # discard the whole sample's steps
            self._set_iterate(z_before)
        fb = time.perf_counter() - t0
        self._prepared = False
        self._shift_pending = True
        k = len(self.history)
        self.history.append(StepRecord(status=status, success=ok, iterations=iters,
                                       solve_time=prep + fb, cost=cost if ok else None,
                                       warm_started=warm, prepare_time=prep, feedback_time=fb))
        if not ok and self.raise_on_failure:
            raise NumericalFailure("solver_failed", f"RTI QP ({self.settings.qp_solver}) failed at "
                                   f"step {k}: {status}", where="rti", state=x)
        # on failure the iterate is unchanged: its first control is the shifted previous plan's
        return self._z[n:n + m].copy()

    def _solve_qp(self, x):
        """Solve the QP at the iterate from state ``x``: ``(ok, status, dz, model cost change)``."""
        h, a, g, b, _ = self._qp_data
        lbx, ubx = self._bounds_fn(self._zdm, x)
        sol = self.qp(h=h, g=g, a=a, lba=b, uba=b, lbx=lbx, ubx=ubx)
        stats = self.qp.stats()
        if not stats.get("success", False):
            code = stats.get("return_status", stats.get("unified_return_status", "unknown"))
            if self.settings.qp_solver == "hpipm" and code in _HPIPM_STATUS:
                code = f"{code} ({_HPIPM_STATUS[code]})"
            return False, f"qp_failed: {self.settings.qp_solver} return status {code}", None, None
        dz = sol["x"]
        big = float(np.abs(np.array(dz.nonzeros())).max())  # NaN propagates
        self._last_step = big
        if not math.isfinite(big):
            return False, "qp_non_finite_step", None, None
        if big >= 0.5 * self.settings.qp_inf:
            return False, (f"qp_step_at_artificial_bound: |dz| = {big:.3g} >= qp_inf / 2 = "
                           f"{0.5 * self.settings.qp_inf:.3g}"), None, None
        return True, "qp_solved", dz, float(sol["cost"])

    def step(self, *, x, w=None) -> np.ndarray:
        """One sample: :meth:`prepare` then :meth:`feedback`.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state.
        w : array_like, shape (nw,) or (N, nw)
            Exogenous parameters over the horizon (constant or per interval).
            Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
            otherwise); leave it out when it has none.

        Returns
        -------
        numpy.ndarray, shape (m,)
            Control to apply during the next ``dt`` seconds.
        """
        as_array(x, "x", (self.dyn.nx,))
        self.prepare(w=w)
        return self.feedback(x=x)
