"""Generic open-loop optimal control by direct multiple shooting (not WMR-specific).

This module holds the optimal control problem (OCP): its settings, the NLP built once and
solved for many initial states, the horizon-doubling convergence check and a linear test
system.  The receding-horizon controller built on it is in :mod:`wmr_symbolic.engines.rhc`.

Problem
-------
For dynamics ``xdot = F(x, u, w)`` (a :class:`casadi.Function` with inputs ``"x"``, ``"u"`` and
optionally ``"w"``, see :mod:`wmr_symbolic.engines.lqr`) and a horizon ``T`` split into ``N`` intervals
of length ``h = T / N``, the discrete optimal control problem is

    min_{x_0..x_N, u_0..u_{N-1}}   J = sum_k q_k(x_k, u_k, w_k) + x_N^T P x_N
    s.t.  x_0 = x0,   x_{k+1} = Phi(x_k, u_k, w_k),   u_lb <= u_k <= u_ub,   x_lb <= x_k <= x_ub
                                                                              (k >= 1)

where ``u_k`` and ``w_k`` are held constant on interval ``k`` (zero-order hold), ``Phi`` is
``substeps`` classical RK4 steps of the dynamics over ``h`` and ``q_k`` is the running cost
``int_{kh}^{(k+1)h} x^T Q x + u^T R u dt`` integrated **with the same RK4 steps** (as an extra
quadrature state).  Hence ``J*`` is the integrated running cost (paper eq. (10)) of the
piecewise-constant optimal control, plus the terminal cost.  For a linear-quadratic problem with
the CARE solution as ``P``, ``J*`` is an upper bound of ``x0^T P x0`` that tends to it as
``h -> 0`` (only the zero-order-hold restriction and the RK4 error separate them).

Solvers: ``"ipopt"`` (default), ``"sqpmethod"`` with the ``"qrqp"`` QP solver and, if this
CasADi build has it (:data:`AVAILABLE_SOLVERS`), ``"fatrop"`` with automatic structure detection.
Solver printing is suppressed unless ``verbose=True``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real, check_spd
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.lqr import Dynamics, check_dynamics, dynamics_function

__all__ = ["AVAILABLE_SOLVERS", "NMPCSettings", "OptimalControlResult", "MultipleShootingOCP",
           "rk4_quadrature", "solve_open_loop", "ConvergedCostResult", "converged_cost",
           "example_lq_system"]

AVAILABLE_SOLVERS: tuple[str, ...] = tuple(
    s for s in ("ipopt", "sqpmethod", "fatrop") if ca.has_nlpsol(s))
"""NLP solvers usable as ``NMPCSettings.solver`` in this CasADi build."""


def _bounds_tuple(value, name):
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"{name}: expected a sequence of numbers, found {type(value).__name__}") from exc
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{name}: expected numbers or +-inf, found NaN")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True, kw_only=True)
class NMPCSettings:
    """Discretisation and solver settings (validated at construction).

    Attributes
    ----------
    horizon : float
        Prediction horizon ``T`` [s], > 0.
    intervals : int
        Number of shooting intervals ``N`` >= 1 (interval length ``h = T / N``).
    substeps : int
        RK4 steps per shooting interval (>= 1).
    solver : str
        ``"ipopt"``, ``"sqpmethod"`` (with ``qrqp``) or ``"fatrop"`` (if available).
    max_iter : int
        Maximum solver iterations.
    tol : float
        Solver optimality/feasibility tolerance (IPOPT ``tol``; sqpmethod ``tol_pr``/``tol_du``;
        fatrop ``tol``).
    u_lb, u_ub : tuple of float, optional
        Control bounds, length ``m`` (``+-inf`` allowed).
    x_lb, x_ub : tuple of float, optional
        State bounds on ``x_1..x_N`` (not on the measured ``x_0``), length ``n``.
    sqp_convexify : str or None
        sqpmethod ``convexify_strategy`` (``"regularize"``, ``"eigen-reflect"``,
        ``"eigen-clip"``) for problems whose exact Lagrangian Hessian is indefinite (``qrqp``
        needs a convex QP); None (default) uses the exact Hessian unchanged.
    warm_start_duals : bool
        In :class:`wmr_symbolic.engines.rhc.RecedingHorizonNMPC`, also pass the shifted
        multipliers (IPOPT: ``warm_start_init_point``).
    expand : bool
        Build the NLP as one SX graph (default; fastest solves, best for receding horizon).
        False keeps an MX graph of interval-Function calls: ~4x faster to build for long
        horizons (e.g. N = 400), ~2x slower per solve.  MX-only dynamics fall back to MX.
    verbose : bool
        Let the solver print.
    """

    horizon: float
    intervals: int
    substeps: int = 4
    solver: str = "ipopt"
    max_iter: int = 200
    tol: float = 1e-9
    u_lb: tuple | None = None
    u_ub: tuple | None = None
    x_lb: tuple | None = None
    x_ub: tuple | None = None
    sqp_convexify: str | None = None
    warm_start_duals: bool = True
    expand: bool = True
    verbose: bool = False

    def __post_init__(self):
        check_real(self.horizon, "horizon", positive=True)
        for nm in ("intervals", "substeps", "max_iter"):
            if check_real(getattr(self, nm), nm, positive=True, integer=True) < 1:
                raise ParameterError(f"{nm}: expected an integer >= 1, found {getattr(self, nm)!r}")
            object.__setattr__(self, nm, int(getattr(self, nm)))
        check_real(self.tol, "tol", positive=True)
        if not isinstance(self.solver, str) or self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found {self.solver!r}")
        for nm in ("u_lb", "u_ub", "x_lb", "x_ub"):
            object.__setattr__(self, nm, _bounds_tuple(getattr(self, nm), nm))
        for lo, hi in (("u_lb", "u_ub"), ("x_lb", "x_ub")):
            a, b = getattr(self, lo), getattr(self, hi)
            if a is not None and b is not None:
                if len(a) != len(b):
                    raise ShapeError(f"{lo}, {hi}: expected equal lengths, found {len(a)} and {len(b)}")
                if any(x > y for x, y in zip(a, b)):
                    raise ParameterError(f"{lo}, {hi}: expected {lo} <= {hi}, found {a} and {b}")
        if self.sqp_convexify not in (None, "regularize", "eigen-reflect", "eigen-clip"):
            raise ParameterError("sqp_convexify: expected None, 'regularize', 'eigen-reflect' or "
                                 f"'eigen-clip', found {self.sqp_convexify!r}")
        for nm in ("warm_start_duals", "expand", "verbose"):
            if not isinstance(getattr(self, nm), bool):
                raise WMRTypeError(f"{nm}: expected a bool, found {getattr(self, nm)!r}")

    @property
    def dt(self) -> float:
        """Shooting interval length ``h = T / N`` [s]."""
        return self.horizon / self.intervals


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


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


def _as_weights(Q, R, P_terminal, nx, nu):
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


def _interval_function(dyn: Dynamics, Q, R, dt, substeps) -> ca.Function:
    """``Phi(x, u, w) -> (xf, q)``: RK4 over one interval with the running-cost quadrature."""
    sym = ca.SX
    x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)

    def rhs(xx):
        args = [xx, u] + ([w] if dyn.has_w else [])
        out = dyn.F(*args)
        out = out[0] if isinstance(out, (tuple, list)) else out
        return out, ca.bilin(ca.DM(Q), xx, xx) + ca.bilin(ca.DM(R), u, u)

    try:
        rhs(x)
    except RuntimeError:  # MX-only dynamics
        sym = ca.MX
        x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)
    xf, q = rk4_quadrature(rhs, x, dt=dt, substeps=substeps)
    return ca.Function("interval", [x, u, w], [xf, q], ["x", "u", "w"], ["xf", "q"])


def rk4_quadrature(rhs, x, *, dt, substeps):
    """``substeps`` RK4 steps over ``dt`` of a state and its running-cost integral.

    Parameters
    ----------
    rhs : callable
        ``rhs(x) -> (xdot, l)``: state derivative and running cost (CasADi expressions).
    x : casadi.SX or casadi.MX
        Initial state of the interval.
    dt : float
        Interval length [s].
    substeps : int
        Number of RK4 steps.

    Returns
    -------
    (xf, q)
        State at the end of the interval and the integral of ``l`` over it.
    """
    h = dt / substeps
    xf, q = x, 0
    for _ in range(substeps):
        k1, l1 = rhs(xf)
        k2, l2 = rhs(xf + h / 2 * k1)
        k3, l3 = rhs(xf + h / 2 * k2)
        k4, l4 = rhs(xf + h * k3)
        xf = xf + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = q + h / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
    return xf, q


def _check_w_traj(dyn: Dynamics, w, N) -> np.ndarray:
    """Return ``w`` as (N, nw): accepts None, (nw,) (constant) or (N, nw) (per interval)."""
    if not dyn.has_w:
        if w is not None and np.size(w) != 0:
            raise ShapeError(f"w: F has no 'w' input, expected None or empty, found size {np.size(w)}")
        return np.zeros((N, 0))
    if w is None:
        return np.zeros((N, dyn.nw))
    try:
        arr = np.array(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"w: expected a numeric array, found {type(w).__name__}") from exc
    if arr.ndim == 2 and arr.shape == (N, dyn.nw):
        return as_array(arr, "w", (N, dyn.nw))
    if arr.ndim == 1 or (arr.ndim == 2 and 1 in arr.shape and arr.size == dyn.nw):
        return np.tile(as_array(arr, "w", (dyn.nw,)), (N, 1))
    raise ShapeError(f"w: expected shape ({dyn.nw},) or ({N}, {dyn.nw}), found {arr.shape}")


class MultipleShootingOCP:
    """A multiple-shooting NLP built once and solved for many ``(x0, w)``.

    Decision vector ``z = [x_0, u_0, x_1, u_1, ..., u_{N-1}, x_N]``; constraints
    ``g = [x_0 - x0, x_1 - Phi(x_0, u_0, w_0), ...]`` (all equalities); parameters
    ``p = [x0, w_0, ..., w_{N-1}]``.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot``.
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : NMPCSettings
    P_terminal : array_like, shape (n, n), optional
        Terminal weight (symmetric PSD), e.g. ``lqr(...).P``; zero if omitted.
    warm_start : bool
        Configure the solver for warm starts from given multipliers (IPOPT
        ``warm_start_init_point``, if ``settings.warm_start_duals``).
    """

    def __init__(self, *, F, Q, R, settings: NMPCSettings, P_terminal=None,
                 warm_start: bool = False):
        self._warm_start = bool(warm_start)
        if not isinstance(settings, NMPCSettings):
            raise WMRTypeError(f"settings: expected NMPCSettings, found {type(settings).__name__}")
        self.dyn = check_dynamics(F)
        self.settings = settings
        n, m = self.dyn.nx, self.dyn.nu
        self.Q, self.R, self.P = _as_weights(Q, R, P_terminal, n, m)
        for nm, length in (("u_lb", m), ("u_ub", m), ("x_lb", n), ("x_ub", n)):
            val = getattr(settings, nm)
            if val is not None and len(val) != length:
                raise ShapeError(f"settings.{nm}: expected length {length}, found {len(val)}")
        self.interval = _interval_function(self.dyn, self.Q, self.R, settings.dt, settings.substeps)
        self._build()

    # -- construction --------------------------------------------------------------------------
    def _build(self):
        s, dyn = self.settings, self.dyn
        n, m, nw, N = dyn.nx, dyn.nu, dyn.nw, s.intervals
        self.nz = N * (n + m) + n
        sym = ca.SX if (s.expand and self.interval.is_a("SXFunction")) else ca.MX
        z = sym.sym("z", self.nz)
        p = sym.sym("p", n + N * nw)
        xs = [z[k * (n + m): k * (n + m) + n] for k in range(N + 1)]
        us = [z[k * (n + m) + n: (k + 1) * (n + m)] for k in range(N)]
        ws = [p[n + k * nw: n + (k + 1) * nw] for k in range(N)]
        g, J = [xs[0] - p[:n]], 0
        for k in range(N):
            xf, q = self.interval(xs[k], us[k], ws[k])
            g.append(xs[k + 1] - xf)  # this sign is required by fatrop structure detection
            J = J + q
        Jt = ca.bilin(ca.DM(self.P), xs[N], xs[N])
        nlp = {"x": z, "p": p, "f": J + Jt, "g": ca.vertcat(*g)}
        self.ng = n * (N + 1)
        self._cost_parts = ca.Function("cost_parts", [z, p], [J, Jt], ["z", "p"], ["running", "terminal"])
        opts = self._solver_options()
        if s.expand and sym is ca.MX:
            try:
                self.solver = ca.nlpsol("ocp", s.solver, nlp, dict(opts, expand=True))
                self._cost_parts = self._cost_parts.expand()
            except RuntimeError:
                self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        else:
            self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        inf = np.inf
        lbx, ubx = np.full(self.nz, -inf), np.full(self.nz, inf)
        for k in range(N + 1):
            i = k * (n + m)
            if k >= 1:
                if s.x_lb is not None:
                    lbx[i:i + n] = s.x_lb
                if s.x_ub is not None:
                    ubx[i:i + n] = s.x_ub
            if k < N:
                if s.u_lb is not None:
                    lbx[i + n:i + n + m] = s.u_lb
                if s.u_ub is not None:
                    ubx[i + n:i + n + m] = s.u_ub
        self._lbx, self._ubx = lbx, ubx

    def _solver_options(self) -> dict:
        s = self.settings
        opts: dict = {"print_time": s.verbose, "error_on_fail": False}
        if s.solver == "ipopt":
            opts["ipopt"] = {"print_level": 5 if s.verbose else 0, "sb": "yes",
                             "max_iter": s.max_iter, "tol": s.tol,
                             "constr_viol_tol": s.tol, "acceptable_iter": 0}
            if self._warm_start and s.warm_start_duals:
                opts["ipopt"].update({"warm_start_init_point": "yes",
                                      "warm_start_bound_push": 1e-6,
                                      "warm_start_mult_bound_push": 1e-6})
        elif s.solver == "sqpmethod":
            opts.update({"qpsol": "qrqp", "max_iter": s.max_iter, "tol_pr": s.tol, "tol_du": s.tol,
                         "print_header": s.verbose, "print_iteration": s.verbose,
                         "print_status": s.verbose,
                         "qpsol_options": {"print_iter": False, "print_header": False,
                                           "print_info": False, "error_on_fail": False}})
            if s.sqp_convexify is not None:
                opts["convexify_strategy"] = s.sqp_convexify
        elif s.solver == "fatrop":
            opts.update({"structure_detection": "auto", "equality": [True] * self.ng,
                         "fatrop": {"print_level": 5 if s.verbose else 0, "max_iter": s.max_iter,
                                    "tol": s.tol}})
        return opts

    # -- solving -------------------------------------------------------------------------------
    def pack(self, x, u) -> np.ndarray:
        """Pack node states (N+1, n) and controls (N, m) into the decision vector (nz,)."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        x = as_array(x, "initial x guess", (N + 1, n))
        u = as_array(u, "initial u guess", (N, m))
        return np.concatenate([np.concatenate([x[k], u[k]]) for k in range(N)] + [x[N]])

    def unpack(self, z) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`pack`: return ``x`` (N+1, n) and ``u`` (N, m)."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        z = np.asarray(z, dtype=float).reshape(-1)
        x = np.stack([z[k * (n + m): k * (n + m) + n] for k in range(N + 1)])
        u = np.stack([z[k * (n + m) + n: (k + 1) * (n + m)] for k in range(N)])
        return x, u

    def solve(self, *, x0, w=None, z0=None, lam_g0=None, lam_x0=None,
              raise_on_failure: bool = True) -> tuple[OptimalControlResult, dict]:
        """Solve for initial state ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        w : array_like, shape (nw,) or (N, nw), optional
            Exogenous parameters, constant or per interval (zero-order hold).
        z0 : array_like, shape (nz,), optional
            Primal initial guess (default: ``x0`` at every node, zero controls).
        lam_g0, lam_x0 : array_like, optional
            Multiplier initial guesses (used for warm starts).
        raise_on_failure : bool
            Raise :class:`NumericalFailure` (cause ``"solver_failed"``) if the solver does not
            report success; otherwise return the result with ``success=False``.

        Returns
        -------
        result : OptimalControlResult
        raw : dict
            ``{"z", "lam_g", "lam_x"}`` numpy arrays (for warm starting).
        """
        s, dyn = self.settings, self.dyn
        n, m, N = dyn.nx, dyn.nu, s.intervals
        x0 = as_array(x0, "x0", (n,))
        w_traj = _check_w_traj(dyn, w, N)
        p = np.concatenate([x0, w_traj.reshape(-1)])
        if z0 is None:
            z0 = self.pack(np.tile(x0, (N + 1, 1)), np.zeros((N, m)))
        else:
            z0 = as_array(z0, "z0", (self.nz,))
        args = {"x0": z0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": 0.0, "ubg": 0.0}
        if lam_g0 is not None:
            args["lam_g0"] = as_array(lam_g0, "lam_g0", (self.ng,))
        if lam_x0 is not None:
            args["lam_x0"] = as_array(lam_x0, "lam_x0", (self.nz,))
        t_start = time.perf_counter()
        try:
            sol = self.solver(**args)
        except RuntimeError as exc:
            raise NumericalFailure("solver_failed", f"{s.solver} raised: {exc}", where="nmpc",
                                   state=x0) from exc
        solve_time = time.perf_counter() - t_start
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False))
        if s.solver == "fatrop":  # fatrop reports an integer return code
            status = "Solve_Succeeded" if success else f"fatrop_return_code_{status}"
        iters = int(stats.get("iter_count", -1))
        z = np.array(sol["x"], dtype=float).reshape(-1)
        if not np.all(np.isfinite(z)):
            raise NumericalFailure("solver_failed", f"{s.solver} returned non-finite iterates "
                                   f"(status {status})", where="nmpc", state=x0)
        if not success and raise_on_failure:
            raise NumericalFailure("solver_failed", f"{s.solver} returned status {status!r} after "
                                   f"{iters} iterations", where="nmpc", state=x0)
        run, term = (float(v) for v in self._cost_parts(z, p))
        g = np.array(sol["g"], dtype=float).reshape(-1)
        xs, us = self.unpack(z)
        res = OptimalControlResult(
            cost=run + term, running_cost=run, terminal_cost=term,
            t=_readonly(np.linspace(0.0, s.horizon, N + 1)), x=_readonly(xs), u=_readonly(us),
            status=status, success=success, iterations=iters, solve_time=solve_time,
            solver=s.solver, max_gap=float(np.abs(g).max()))
        raw = {"z": z, "lam_g": np.array(sol["lam_g"], dtype=float).reshape(-1),
               "lam_x": np.array(sol["lam_x"], dtype=float).reshape(-1)}
        return res, raw


def solve_open_loop(*, F, x0, Q, R, settings: NMPCSettings, P_terminal=None, w=None,
                    raise_on_failure: bool = True) -> OptimalControlResult:
    """Solve one open-loop optimal control problem by multiple shooting.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot`` (see :mod:`wmr_symbolic.engines.lqr`).
    x0 : array_like, shape (n,)
        Initial state.
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : NMPCSettings
        Horizon ``T`` [s], intervals ``N``, RK4 substeps, solver, bounds.
    P_terminal : array_like, shape (n, n), optional
        Terminal weight ``x_N^T P x_N`` (e.g. the LQR ``P``); zero if omitted.
    w : array_like, shape (nw,) or (N, nw), optional
        Exogenous parameters (constant or per interval).
    raise_on_failure : bool
        If True (default) an unsuccessful solve raises ``NumericalFailure("solver_failed")``;
        if False it is returned with ``success=False``.

    Returns
    -------
    OptimalControlResult
        ``cost`` is ``J*`` = RK4-integrated ``int_0^T x^T Q x + u^T R u dt`` + ``x_N^T P x_N``.
    """
    ocp = MultipleShootingOCP(F=F, Q=Q, R=R, settings=settings, P_terminal=P_terminal)
    return ocp.solve(x0=x0, w=w, raise_on_failure=raise_on_failure)[0]


@dataclass(frozen=True, kw_only=True, eq=False)
class ConvergedCostResult:
    """Outcome of :func:`converged_cost`.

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
    ConvergedCostResult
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
