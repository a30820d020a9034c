"""Real-time NMPC by the SQP real-time iteration (RTI) on the multiple-shooting OCP.

Problem
-------
The same discrete problem as :class:`wmr_symbolic.engines.nmpc.MultipleShootingOCP`: dynamics
``F(x, u[, w])``, ``N`` intervals of ``h = T / N`` with ``substeps`` RK4 steps each (``Phi``),
the running cost ``q_k`` integrated by the same RK4 steps
(:func:`wmr_symbolic.engines.integrate.rk4_quadrature`), the terminal cost ``x_N^T P x_N``,
control bounds on ``u_0..u_{N-1}`` and state bounds on ``x_1..x_N``; the decision vector is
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

QP solver
---------
``qp_solver`` is ``"hpipm"`` (default), ``"osqp"``, ``"daqp"`` or ``"qrqp"``
(:data:`RTI_QP_SOLVERS`), all through ``casadi.conic`` on the sparse multiple-shooting QP.
For HPIPM the OCP structure is given explicitly (options ``N``, ``nx``, ``nu``, ``ng``; ``nu``
has ``N + 1`` entries, the last 0): it then solves the QP by a Riccati recursion, in a time
linear in ``N``.  Measured on random QPs of this shape and as the feedback phase of the RTI on
the WMR receding-horizon problem, HPIPM is the fastest, by a factor that grows with ``N``;
OSQP needs many ADMM iterations to reach the accuracy of an interior point; qrqp and DAQP
are general active-set methods (qrqp does well on the warm, nearly unchanged QPs of the RTI,
but scales badly with ``N``).  HPIPM needs finite bounds: infinite bounds of the step are
replaced by ``+-qp_inf`` and a step that reaches half of it is reported as a failure, not
applied; with ``qp_inf = 1e6`` and a tight ``qp_tol`` it stalls (maximum iterations), hence
the defaults ``qp_inf = 1e4``, ``qp_tol = 1e-8``.

The node states of the new iterate satisfy the box bounds ``x_lb``/``x_ub`` (up to the QP
tolerance), so the model is next evaluated inside them; the RK4 stage states inside an interval
are not bounded.

Linearisation
-------------
The QP data come from the Gauss-Newton stage of :mod:`wmr_symbolic.engines.gauss_newton`
(compiled by default, one library per model), mapped over the horizon.  The linearisation
hands its QP data to the QP solver as CasADi matrices (no NumPy round trip), so a sample costs
two calls and a few vector operations in Python.  (CasADi's buffer interface,
``Function.buffer``, would save the remaining call overhead, but with HPIPM in CasADi 3.8.2 it
returns stale solutions from the second call on, and calling the HPIPM conic inside an MX
Function crashes; both are avoided.)

Timing
------
:func:`wmr_symbolic.engines.rhc.benchmark_modes` times the RTI step (preparation and
feedback) against the warm-started IPOPT receding horizon on the same problem, with the
closed-loop cost of each; on the WMR receding-horizon problem the RTI step is more than an
order of magnitude faster for the same closed-loop cost to rounding.

Failure
-------
QP data that are not finite (a linearisation at a point where the model is NaN or infinite,
or a non-finite measured state) are not handed to the QP solver (HPIPM's interface rejects
them with an exception): the sample fails with the status ``"qp_non_finite_data"``.  A QP
that fails (infeasible, iteration limit, non-finite or artificially bounded step) is
recorded in :attr:`RealTimeNMPC.history` with ``success=False`` and a status that names the
solver's return code; the step is discarded (the iterate is not updated).  With
``raise_on_failure=True`` (default) :class:`~wmr_symbolic.core.errors.NumericalFailure`
(``"solver_failed"``) names the step; otherwise the first control of the shifted previous plan
is returned, so the caller must check ``history[-1].success``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from wmr_symbolic.core.cache import as_build_cache
from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, WMRTypeError
from wmr_symbolic.engines.discretisation import (
    Discretisation,
    decision_bounds,
    positive_integer,
    w_trajectory,
)
from wmr_symbolic.engines.gauss_newton import (
    check_stage,
    compiled_stage,
    gauss_newton_stage_with_length,
    stage_at_length,
)
from wmr_symbolic.engines.interval import interval_function, ocp_weights
from wmr_symbolic.engines.lqr import check_dynamics
from wmr_symbolic.engines.nmpc import NMPCSettings
from wmr_symbolic.engines.ocp_result import StepRecord

__all__ = ["RTI_QP_SOLVERS", "RTISettings", "RealTimeNMPC"]

RTI_QP_SOLVERS: tuple[str, ...] = tuple(
    s for s in ("hpipm", "osqp", "daqp", "qrqp") if ca.has_conic(s))
"""QP solvers usable as ``RTISettings.qp_solver`` in this CasADi build."""

_QP_MAX_ITER = {"hpipm": 100, "osqp": 10000, "qrqp": 1000}

_HPIPM_STATUS = {1: "maximum iterations", 2: "minimum step length", 3: "NaN in the solution",
                 4: "inconsistent equality constraints"}


@dataclass(frozen=True, kw_only=True)
class RTISettings(Discretisation):
    """Settings of :class:`RealTimeNMPC` (validated at construction).

    The discretisation fields ``horizon``, ``intervals`` (``dt = T / N`` is the sampling
    period), ``substeps``, ``u_lb``, ``u_ub``, ``x_lb``, ``x_ub`` are those of
    :class:`~wmr_symbolic.engines.discretisation.Discretisation`, shared with
    :class:`~wmr_symbolic.engines.nmpc.NMPCSettings`; :meth:`from_nmpc` copies them.

    Attributes
    ----------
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

    qp_solver: str = "hpipm"
    qp_tol: float = 1e-8
    qp_max_iter: int | None = None
    qp_inf: float = 1e4
    iterations_per_sample: int = 1
    cold_start_iterations: int = 10
    compile: bool = True

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.qp_solver, str) or self.qp_solver not in RTI_QP_SOLVERS:
            raise ParameterError(f"qp_solver: expected one of {RTI_QP_SOLVERS}, found "
                                 f"{self.qp_solver!r}")
        for nm in ("iterations_per_sample", "cold_start_iterations") + (
                ("qp_max_iter",) if self.qp_max_iter is not None else ()):
            object.__setattr__(self, nm, positive_integer(getattr(self, nm), nm))
        for nm in ("qp_tol", "qp_inf"):
            object.__setattr__(self, nm, check_real(getattr(self, nm), nm, positive=True))
        if not isinstance(self.compile, bool):
            raise WMRTypeError(f"compile: expected a bool, found {self.compile!r}")

    @classmethod
    def from_nmpc(cls, settings: NMPCSettings, **changes) -> "RTISettings":
        """RTI settings with the discretisation (horizon, intervals, substeps, bounds) of
        ``settings``.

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
        base = {f.name: getattr(settings, f.name) for f in fields(Discretisation)}
        return cls(**{**base, **changes})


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
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep the compiled stage there and reuse it when the same one is compiled again
        (:func:`~wmr_symbolic.engines.build.compile_function`; without it, once per process).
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
        The per-interval linearisation
        (:func:`~wmr_symbolic.engines.gauss_newton.gauss_newton_stage`).
    stage_function : casadi.Function
        ``(x, u, w, h) -> ...``: the same with the interval length as an input
        (:func:`~wmr_symbolic.engines.gauss_newton.gauss_newton_stage_with_length`; compiled,
        ``External``, if ``settings.compile``).
    linearization : casadi.Function
        ``(z, w) -> (h, a, g, b, f)``: QP data at ``z`` (an MX Function mapping
        :attr:`stage_function`).
    build_time : float
        Construction time [s] (including compilation).
    """

    def __init__(self, *, F, Q, R, settings, P_terminal=None, raise_on_failure: bool = True,
                 build_cache=None):
        t_build = time.perf_counter()
        as_build_cache(build_cache, "build_cache")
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
        self.Q, self.R, self.P = ocp_weights(Q, R, P_terminal, n, m)
        settings.check_bound_lengths(nx=n, nu=m)
        self.nz = N * (n + m) + n
        self.interval = interval_function(self.dyn, self.Q, self.R, settings.dt, settings.substeps)
        stage_h = gauss_newton_stage_with_length(self.dyn, self.Q, self.R, dt=settings.dt,
                                                 substeps=settings.substeps)
        if settings.compile:  # one library per model: h is an input, N only maps it
            stage_h = compiled_stage(stage_h, build_cache)
        self.stage_function = stage_h
        self.stage = stage_at_length(stage_h, settings.dt)
        check_stage(self.stage, self.interval, n, m, nw)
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
        """Shift, QP bounds and update as (uncompiled) CasADi Functions: a call costs less than
        a NumPy <-> DM conversion of the iterate."""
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
        # whether the QP data are finite (a sum keeps a NaN or an infinity; NaN < inf is false)
        sym = {nm: ca.MX.sym(nm, self.linearization.sparsity_out(nm))
               for nm in ("h", "a", "g", "b")}
        lb, ub = ca.MX.sym("lbx", self.nz), ca.MX.sym("ubx", self.nz)
        # the bounds are -inf/+inf where a variable is unbounded: only a NaN counts there
        bounds = [ca.if_else(ca.fabs(v) == np.inf, 0, v) for v in (lb, ub)]
        total = sum(ca.sum1(ca.sum2(ca.fabs(v))) for v in [*sym.values(), *bounds])
        self._finite_fn = ca.Function("rti_qp_data_finite", [*sym.values(), lb, ub],
                                      [total < np.inf], [*sym, "lbx", "ubx"], ["finite"])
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
            self._w = ca.DM(w_trajectory(self.dyn, w, self.settings.intervals).reshape(-1))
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
        if not bool(self._finite_fn(h, a, g, b, lbx, ubx)):
            return False, "qp_non_finite_data", None, None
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
        """One sample: :meth:`prepare` (with ``w``) then :meth:`feedback` (with ``x``).

        Parameters
        ----------
        x, w
            The measured state of :meth:`feedback` and the exogenous parameters of
            :meth:`prepare`.

        Returns
        -------
        numpy.ndarray, shape (m,)
            The control of :meth:`feedback`.
        """
        as_array(x, "x", (self.dyn.nx,))
        self.prepare(w=w)
        return self.feedback(x=x)
