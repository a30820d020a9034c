"""Generic open-loop optimal control by direct multiple shooting (not WMR-specific).

This module holds the optimal control problem (OCP): its solver settings
(:class:`NMPCSettings`, on the discretisation of
:class:`~wmr_symbolic.engines.discretisation.Discretisation`), the NLP built once and solved
for many initial states (:class:`MultipleShootingOCP`) and :func:`solve_open_loop`.  The
shooting interval is in :mod:`wmr_symbolic.engines.interval`, the results in
:mod:`wmr_symbolic.engines.ocp_result`, the horizon-doubling convergence check in
:mod:`wmr_symbolic.engines.convergence` and a linear test system in
:mod:`wmr_symbolic.engines.lq_example`.  The receding-horizon controller built on it is in
:mod:`wmr_symbolic.engines.rhc`.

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

Compiling the NLP
-----------------
``NMPCSettings(jit=True)`` compiles the NLP functions the solver evaluates (objective,
constraints, gradient, constraint Jacobian, Hessian of the Lagrangian) to C with the system
compiler and loads them from the library (:func:`~wmr_symbolic.engines.build.compiled_library`);
a missing or failing compiler raises :class:`wmr_symbolic.engines.build.CompileError`, never a
silent fallback to the virtual machine.  (CasADi's own ``nlpsol`` option ``jit`` is not used:
in CasADi 3.8.2 it writes the generated C into the working directory, leaves it there and
warns at exit.)

The expanded SX graph of the whole NLP is straight-line code without shared subexpressions:
it compiles far longer than its solves save.  The MX graph calls the interval Function and its
derivatives, so its C is small, compiles in a fraction of the time and gives the fastest
solves; ``-O1`` instead of ``-O2`` builds a long horizon in about half the time for the same
solve time.  Compiling the whole NLP pays only after hundreds of solves of the same NLP, so
the defaults stay ``expand=True``, ``jit=False``; use ``jit=True`` with ``expand=False``.

Compiling only the shooting interval (``NMPCSettings(compile_interval=True)``, with
``expand=False``) is described in :mod:`wmr_symbolic.engines.interval`.

Strict bounds
-------------
IPOPT keeps its iterates strictly inside the *variable* bounds, but of bounds relaxed by
``bound_relax_factor`` (default ``1e-8`` relative), so a trial point can lie slightly outside
``x_lb``/``x_ub``.  ``NMPCSettings(strict_bounds=True)`` sets ``bound_relax_factor = 0`` and
``honor_original_bounds = yes``, and projects the initial guess onto the bounds before the
solve, so that no point at which IPOPT evaluates the model violates ``x_lb``/``x_ub`` at the
nodes ``x_1..x_N`` (``x_0`` is the measured state, fixed by a linear equality that every
IPOPT iterate satisfies because the initial guess does).  Use it to keep the model away from
a singularity that a state bound excludes.  The RK4 *stage* states inside an interval are not
bounded: with a margin in the bound and a short interval they stay inside in practice, but the
bound does not guarantee it.  ``sqpmethod`` keeps bounds by construction (its QP bounds the
step); ``fatrop`` is rejected with ``strict_bounds``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, WMRTypeError
from wmr_symbolic.engines.build import compiled_library
from wmr_symbolic.engines.discretisation import (
    Discretisation,
    decision_bounds,
    positive_integer,
    w_trajectory,
)
from wmr_symbolic.engines.interval import compiled_interval, interval_function, ocp_weights
from wmr_symbolic.engines.lqr import check_dynamics, readonly_copy
from wmr_symbolic.engines.ocp_result import OptimalControlResult

__all__ = ["AVAILABLE_SOLVERS", "NMPCSettings", "MultipleShootingOCP", "solve_open_loop"]

AVAILABLE_SOLVERS: tuple[str, ...] = tuple(
    s for s in ("ipopt", "sqpmethod", "fatrop") if ca.has_nlpsol(s))
"""NLP solvers usable as ``NMPCSettings.solver`` in this CasADi build."""


@dataclass(frozen=True, kw_only=True)
class NMPCSettings(Discretisation):
    """Discretisation and NLP solver settings (validated at construction).

    The discretisation fields ``horizon``, ``intervals``, ``substeps``, ``u_lb``, ``u_ub``,
    ``x_lb``, ``x_ub`` and the property ``dt`` are those of
    :class:`~wmr_symbolic.engines.discretisation.Discretisation`.

    Attributes
    ----------
    solver : str
        ``"ipopt"``, ``"sqpmethod"`` (with ``qrqp``) or ``"fatrop"`` (if available).
    max_iter : int
        Maximum solver iterations.
    tol : float
        Solver optimality/feasibility tolerance (IPOPT ``tol``; sqpmethod ``tol_pr``/``tol_du``;
        fatrop ``tol``).
    sqp_convexify : str or None
        sqpmethod ``convexify_strategy`` (``"regularize"``, ``"eigen-reflect"``,
        ``"eigen-clip"``) for problems whose exact Lagrangian Hessian is indefinite (``qrqp``
        needs a convex QP); None (default) uses the exact Hessian unchanged.
    warm_start_duals : bool
        In :class:`wmr_symbolic.engines.rhc.RecedingHorizonNMPC`, also pass the shifted
        multipliers (IPOPT: ``warm_start_init_point``).
    expand : bool
        Build the NLP as one SX graph (default; fastest solves, best for receding horizon).
        False keeps an MX graph of interval-Function calls: much faster to build for long
        horizons, slower per solve.  MX-only dynamics fall back to MX.
    jit : bool
        Compile the NLP functions to C (objective, constraints, their derivatives, the
        Hessian of the Lagrangian; ``cc -O2``) and let the solver load them from the library
        (:func:`~wmr_symbolic.engines.build.compiled_library`); default False.  Use it with
        ``expand=False``: faster solves for a compilation that pays after many solves of the
        same NLP (expanded graphs compile far longer; see the module docstring).  ``ipopt`` and
        ``sqpmethod`` only.  A missing compiler raises
        :class:`wmr_symbolic.engines.build.CompileError`.
    compile_interval : bool
        Evaluate the shooting interval and its derivatives from compiled C
        (:func:`~wmr_symbolic.engines.interval.compiled_interval`) inside the MX graph of the
        NLP: several times faster IPOPT solves of a long horizon for one compilation per model
        and process (or per cache folder, with ``build_cache``).  Needs ``expand=False`` and
        ``ipopt`` or ``sqpmethod``; default False.
    strict_bounds : bool
        Never evaluate the model outside ``x_lb``/``x_ub`` at the nodes (IPOPT
        ``bound_relax_factor = 0``, ``honor_original_bounds = yes``; the initial guess is
        projected onto the bounds).  Not available with ``fatrop``.  Default False (IPOPT's
        default relaxation of 1e-8).
    verbose : bool
        Let the solver print.
    """

    solver: str = "ipopt"
    max_iter: int = 200
    tol: float = 1e-9
    sqp_convexify: str | None = None
    warm_start_duals: bool = True
    expand: bool = True
    jit: bool = False
    compile_interval: bool = False
    strict_bounds: bool = False
    verbose: bool = False

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "max_iter", positive_integer(self.max_iter, "max_iter"))
        check_real(self.tol, "tol", positive=True)
        if not isinstance(self.solver, str) or self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found {self.solver!r}")
        if self.sqp_convexify not in (None, "regularize", "eigen-reflect", "eigen-clip"):
            raise ParameterError("sqp_convexify: expected None, 'regularize', 'eigen-reflect' or "
                                 f"'eigen-clip', found {self.sqp_convexify!r}")
        for nm in ("warm_start_duals", "expand", "jit", "compile_interval", "strict_bounds",
                   "verbose"):
            if not isinstance(getattr(self, nm), bool):
                raise WMRTypeError(f"{nm}: expected a bool, found {getattr(self, nm)!r}")
        if self.jit and self.solver == "fatrop":
            raise ParameterError("jit: expected solver 'ipopt' or 'sqpmethod' (fatrop detects its "
                                 "structure from the symbolic NLP), found solver 'fatrop'")
        if self.compile_interval and (self.expand or self.solver == "fatrop"):
            raise ParameterError("compile_interval: expected expand=False and solver 'ipopt' or "
                                 "'sqpmethod' (the compiled interval is called from the MX graph "
                                 f"of the NLP), found expand={self.expand}, solver "
                                 f"{self.solver!r}")
        if self.strict_bounds and self.solver == "fatrop":
            raise ParameterError("strict_bounds: expected solver 'ipopt' or 'sqpmethod' (fatrop "
                                 "relaxes bounds), found solver 'fatrop'")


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
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        With ``settings.compile_interval``: where the compiled interval is kept and found
        again (:func:`~wmr_symbolic.engines.interval.compiled_interval`).
    """

    def __init__(self, *, F, Q, R, settings: NMPCSettings, P_terminal=None,
                 warm_start: bool = False, build_cache=None):
        from wmr_symbolic.core.cache import as_build_cache
        build = as_build_cache(build_cache, "build_cache")  # checked before any work
        self._warm_start = bool(warm_start)
        if not isinstance(settings, NMPCSettings):
            raise WMRTypeError(f"settings: expected NMPCSettings, found {type(settings).__name__}")
        self.dyn = check_dynamics(F)
        self.settings = settings
        n, m = self.dyn.nx, self.dyn.nu
        self.Q, self.R, self.P = ocp_weights(Q, R, P_terminal, n, m)
        settings.check_bound_lengths(nx=n, nu=m)
        if settings.compile_interval:
            self.interval = compiled_interval(self.dyn, self.Q, self.R, dt=settings.dt,
                                              substeps=settings.substeps, build_cache=build)
        else:
            self.interval = interval_function(self.dyn, self.Q, self.R, settings.dt,
                                              settings.substeps)
        self._build()

    # -- construction --------------------------------------------------------------------------
    def _build(self):
        s, dyn = self.settings, self.dyn
        n, m, nw, N = dyn.nx, dyn.nu, dyn.nw, s.intervals
        self.nz = N * (n + m) + n
        sym = ca.SX if (s.expand and self.interval.is_a("SXFunction")) else ca.MX
        z = sym.sym("z", self.nz)
        p = sym.sym("p", n + N * nw)
        xN = z[N * (n + m):]
        if s.solver == "fatrop":  # fatrop's structure detection reads one call per interval
            xs = [z[k * (n + m): k * (n + m) + n] for k in range(N)] + [xN]
            us = [z[k * (n + m) + n: (k + 1) * (n + m)] for k in range(N)]
            ws = [p[n + k * nw: n + (k + 1) * nw] for k in range(N)]
            g, J = [xs[0] - p[:n]], 0
            for k in range(N):
                xf, q = self.interval(xs[k], us[k], ws[k])
                g.append(xs[k + 1] - xf)  # this sign is required by fatrop structure detection
                J = J + q
            g = ca.vertcat(*g)
        else:  # one mapped call: the same g and J, built and differentiated N times faster
            Z = ca.reshape(z[:N * (n + m)], n + m, N)  # column k = (x_k, u_k)
            XF, q = self.interval.map(N)(Z[:n, :], Z[n:, :], ca.reshape(p[n:], nw, N))
            g = ca.vertcat(z[:n] - p[:n], ca.vec(ca.horzcat(Z[:n, 1:], xN) - XF))
            J = ca.sum2(q)
        Jt = ca.bilin(ca.DM(self.P), xN, xN)
        nlp = {"x": z, "p": p, "f": J + Jt, "g": g}
        self.ng = n * (N + 1)
        self._cost_parts = ca.Function("cost_parts", [z, p], [J, Jt], ["z", "p"], ["running", "terminal"])
        opts = self._solver_options()
        if s.expand and sym is ca.MX:
            try:  # MX dynamics: expand to SX if possible, else keep the MX graph
                self.solver = ca.nlpsol("ocp", s.solver, nlp, dict(opts, expand=True))
                self._cost_parts = self._cost_parts.expand()
            except RuntimeError:
                self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        else:
            self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        if s.jit:
            self.solver = self._compiled_solver(opts)
        self._lbx, self._ubx = decision_bounds(s, nx=n, nu=m)

    def _compiled_solver(self, opts) -> ca.Function:
        """The same solver with the NLP functions (f, g, gradients, Jacobian, Hessian of the
        Lagrangian) generated as C, compiled (-O2) and loaded from the library."""
        funcs = [self.solver.oracle()] + [self.solver.get_function(nm)
                                          for nm in self.solver.get_function()]
        with compiled_library(funcs, name="wmr_nmpc_nlp") as lib:
            return ca.nlpsol("ocp", self.settings.solver, lib, opts)

    def _solver_options(self) -> dict:
        s = self.settings
        opts: dict = {"print_time": s.verbose, "error_on_fail": False}
        if s.solver == "ipopt":
            opts["ipopt"] = {"print_level": 5 if s.verbose else 0, "sb": "yes",
                             "max_iter": s.max_iter, "tol": s.tol,
                             "constr_viol_tol": s.tol, "acceptable_iter": 0}
            if s.strict_bounds:
                opts["ipopt"].update({"bound_relax_factor": 0.0, "honor_original_bounds": "yes"})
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
        w : array_like, shape (nw,) or (N, nw)
            Exogenous parameters, constant or per interval (zero-order hold).
            Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
            otherwise); leave it out when it has none.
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
        w_traj = w_trajectory(dyn, w, N)
        p = np.concatenate([x0, w_traj.reshape(-1)])
        if z0 is None:
            z0 = self.pack(np.tile(x0, (N + 1, 1)), np.zeros((N, m)))
        else:
            z0 = as_array(z0, "z0", (self.nz,))
        if s.strict_bounds:  # the solver never evaluates the model outside the bounds
            z0 = np.clip(z0, self._lbx, self._ubx)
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
            t=readonly_copy(np.linspace(0.0, s.horizon, N + 1)), x=readonly_copy(xs),
            u=readonly_copy(us), status=status, success=success, iterations=iters,
            solve_time=solve_time, solver=s.solver, max_gap=float(np.abs(g).max()))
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
    w : array_like, shape (nw,) or (N, nw)
        Exogenous parameters (constant or per interval).
        Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
        otherwise); leave it out when it has none.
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
