"""The benchmark problem (9)-(10) and its references: the LQR design and the optimal cost J*.

This module *computes* the references of issue 4; the closed loops and the comparison are in
:mod:`wmr_symbolic.studies.compare`, the Markdown/JSON/plots in
:mod:`wmr_symbolic.studies.compare_report`.

The benchmark problem
---------------------
Minimise (10) ``J = int_0^T x^T Q x + u_r^T R u_r dt + x(T)^T P x(T)`` for system (9),
``xdot = f(x, omega) + g_u(x) u_r``: the *nominal* plant (no slip, ``tau_d = 0``, nominal
parameters) whose known disturbance part ``d_nominal`` is compensated exactly,
``tau = u_r - Z^{-1} d_nominal(xp, ref)``.  ``Q``, ``R``, ``lambda`` and the initial states are
those of the ADP runs; ``T`` is the scenario's ``t_final``; ``P`` is the LQR Riccati solution of
(9) linearised at ``x = 0`` (``omega = omega_ref``), so the tail cost beyond ``T`` is estimated
the same way for every controller.

Prediction model (closing system (9))
-------------------------------------
The error state ``x`` alone is not a closed system: ``f`` depends on the yaw rate ``omega``,
which depends on the wheel speeds, and those follow from ``x`` only together with the heading
``theta`` and the reference at time ``t``.  We therefore use the augmented state

    s = (x (4), theta, t),   sdot = (f(x, omega) + g_u(x) u_r,  omega,  1),

with ``omega = yaw_rate(xp(s))`` and ``xp(s)`` the exact inverse of
``(xp, t) -> (error_state(xp, ref(t)), theta, t)`` (``e_p`` is affine in the position and
``x2`` affine in the wheel speeds, so the inverse is two 2x2 linear solves, by CasADi AD).  This
*is* system (9) in plant coordinates: :func:`benchmark_model` checks numerically that ``xdot``
equals the plant's ``error_rate`` with ``tau = u_r - Z^{-1} d_nominal``.  The reference enters
through ``t`` (``ReferenceSpec.expression``), so it is exact inside each shooting interval
(no zero-order hold of the reference).  The generic OCP of :mod:`wmr_symbolic.engines.nmpc` needs an SPD
state weight, so ``theta`` and ``t`` get a weight ``eps`` (default 1e-9); the reported ``J*``
is re-integrated with ``eps = 0`` from the optimal nodes and controls (``regularization`` in
the JSON is the difference).

The optimal cost
----------------
``J*`` (:func:`optimal_cost`, :class:`OptimalCostSolver`) is the optimum of (10) over
piecewise-constant ``u_r`` (intervals ``h``), solved by IPOPT with multiple shooting; the
doubling check ``J*(2T)`` and the discretisation gap ``J*(h) - J*(h/2)`` bound its errors.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, WMRTypeError
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.lqr import dynamics_function, linearize, lqr
from wmr_symbolic.engines.nmpc import (
    AVAILABLE_SOLVERS,
    MultipleShootingOCP,
    NMPCSettings,
    OptimalControlResult,
    rk4_quadrature,
)
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["CompareSettings", "EXTRA_POSES", "BenchmarkModel", "benchmark_model",
           "reference_yaw_rate", "LQRDesign", "lqr_design", "OptimalCost", "OptimalCostSolver",
           "optimal_cost", "singularity_bound", "heading_guess", "problem_key", "lqr_rollout_function", "lqr_guess"]

#: Initial poses tried besides the scenario's own (x_M, y_M, theta) [m, m, rad].
EXTRA_POSES = ((0.4, -0.3, 0.3), (-0.3, 0.4, -0.4))


@dataclass(frozen=True, kw_only=True)
class CompareSettings:
    """Settings of the comparison (validated at construction).

    Attributes
    ----------
    interval : float
        Shooting interval ``h`` of ``J*`` and of the RHC (its sampling period) [s].
    substeps : int
        RK4 steps per interval in the prediction model.
    rhc_horizon : float
        Receding-horizon prediction horizon [s] (LQR terminal cost).
    rhc_mode : str
        Receding-horizon NMPC of the comparison: ``"rti"`` (default: the real-time iteration,
        one Gauss-Newton QP per sample, :mod:`wmr_symbolic.engines.rti`) or ``"exact"`` (the
        NLP of every sample solved to convergence by ``solver``).
    solver : str
        NLP solver of the ``"exact"`` RHC (``J*`` always uses IPOPT).
    tol : float
        NLP tolerance.
    eps : float
        Weight of ``theta`` and ``t`` in the OCP state weight (see module docstring).
    extra_poses : tuple of (float, float, float)
        Initial poses besides the scenario's own.
    hjb_samples : int
        Number of sampled states for the HJB residual statistics.
    slice_points : int
        Points per value-function slice (0 disables the slices).
    gap_check : bool
        Estimate the discretisation gap by a solve at ``h/2`` (scenario's own x0 only).
    seed : int
        Seed of the HJB sample set.
    study_scenario : str or None
        Scenario whose report gets the horizon and sample-time study of the NMPC
        (:func:`wmr_symbolic.studies.compare.horizon_study`); None: no study.
    study_horizons, study_samples : tuple of float
        Horizons H and sample times h of the study [s] (pairs with H a multiple of h).
    study_t_final : float
        Closed-loop horizon of the study runs [s].
    compile_j_star : bool
        Solve ``J*`` with the shooting interval and its derivatives compiled to C
        (:func:`wmr_symbolic.engines.nmpc.compiled_interval`, ~5 s once for the shared
        prediction model ``BenchmarkModel.F_w`` of every built-in scenario, kept in the cache)
        instead of CasADi's virtual machine: ~7x faster solves, so it pays from about five
        solves of the 300-interval problem on (a full ``wmr compare`` makes ~60).  The values
        agree to rounding (1e-16 relative), not bit for bit, so the choice is part of the
        ``J*`` cache key.
    """

    interval: float = 0.1
    substeps: int = 2
    rhc_horizon: float = 2.0
    rhc_mode: str = "rti"
    solver: str = "ipopt"
    tol: float = 1e-8
    eps: float = 1e-9
    extra_poses: tuple = EXTRA_POSES
    hjb_samples: int = 400
    slice_points: int = 7
    gap_check: bool = True
    seed: int = 0
    study_scenario: str | None = "line_nominal"
    study_horizons: tuple = (0.4, 1.0, 2.0, 4.0)
    study_samples: tuple = (0.05, 0.1, 0.2)
    study_t_final: float = 10.0
    compile_j_star: bool = True

    def __post_init__(self):
        for nm in ("interval", "rhc_horizon", "tol", "eps"):
            object.__setattr__(self, nm, check_real(getattr(self, nm), nm, positive=True))
        for nm in ("substeps", "hjb_samples"):
            object.__setattr__(self, nm, int(check_real(getattr(self, nm), nm, positive=True,
                                                        integer=True)))
        object.__setattr__(self, "slice_points", int(check_real(self.slice_points, "slice_points",
                                                                nonnegative=True, integer=True)))
        object.__setattr__(self, "seed", int(check_real(self.seed, "seed", nonnegative=True,
                                                        integer=True)))
        for nm in ("study_horizons", "study_samples"):
            vals = tuple(check_real(v, nm, positive=True) for v in getattr(self, nm))
            object.__setattr__(self, nm, vals)
        object.__setattr__(self, "study_t_final",
                           check_real(self.study_t_final, "study_t_final", positive=True))
        for h in self.study_samples:
            n = self.study_t_final / h
            if abs(n - round(n)) > 1e-9 * n:
                raise ParameterError(f"study_samples: expected divisors of study_t_final = "
                                     f"{self.study_t_final:g} s, found {h:g} s")
        if self.study_scenario is not None and not isinstance(self.study_scenario, str):
            raise WMRTypeError(f"study_scenario: expected a scenario name or None, found "
                               f"{self.study_scenario!r}")
        if self.rhc_mode not in ("rti", "exact"):
            raise ParameterError(f"rhc_mode: expected 'rti' or 'exact', found {self.rhc_mode!r}")
        if self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found {self.solver!r}")
        poses = []
        for i, pose in enumerate(self.extra_poses):
            poses.append(tuple(float(v) for v in as_array(pose, f"extra_poses[{i}]", (3,))))
        object.__setattr__(self, "extra_poses", tuple(poses))
        for nm in ("gap_check", "compile_j_star"):
            if not isinstance(getattr(self, nm), bool):
                raise WMRTypeError(f"{nm}: expected a bool, found {getattr(self, nm)!r}")
        n = self.rhc_horizon / self.interval
        if abs(n - round(n)) > 1e-9 * n:
            raise ParameterError(f"rhc_horizon: expected an integer multiple of interval = "
                                 f"{self.interval:g} s, found {self.rhc_horizon:g} s")


# ---------------------------------------------------------------------------------------------
# the prediction model
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class BenchmarkModel:
    """System (9) of one scenario closed by ``(theta, t)`` (see the module docstring).

    Attributes
    ----------
    F : casadi.Function
        ``(x, u) -> xdot`` with ``x`` = ``s`` = (x (4), theta, t) (6,), ``u`` = ``u_r`` (2,):
        ``F_w`` at ``w``.
    F_w : casadi.Function
        ``(x, u, w) -> xdot`` with ``w`` = the reference's ``(switch_time, circle_time)`` [s]:
        the same model for a line, a circle and a switch reference of the same speed, radius,
        heading and start (``ReferenceSpec.expression`` with symbolic phase times), so that
        the solvers compile one library for all three.  The solvers get ``F_w`` and ``w``.
    w : numpy.ndarray, shape (2,)
        ``ReferenceSpec.phase_times()`` of the scenario.
    state_from_plant : casadi.Function
        ``(xp, t) -> s``.
    plant_from_state : casadi.Function
        ``(s) -> xp``.
    omega_of_state : casadi.Function
        ``(s) -> omega``.
    Q_aug : numpy.ndarray, shape (6, 6)
        ``diag(Q, eps, eps)``.
    consistency_error : float
        Max |xdot(9) - error_rate(xp, u_r - Z^-1 d_nominal)| at random test points.
    """

    F: ca.Function
    F_w: ca.Function
    w: np.ndarray
    state_from_plant: ca.Function
    plant_from_state: ca.Function
    omega_of_state: ca.Function
    Q_aug: np.ndarray
    consistency_error: float


def benchmark_model(cfg: ScenarioConfig, *, eps: float = 1e-9) -> BenchmarkModel:
    """Build the closed prediction model of system (9) for scenario ``cfg``.

    Parameters
    ----------
    cfg : ScenarioConfig
        Scenario (reference, nominal parameters, Q).
    eps : float
        Weight of ``theta`` and ``t`` in ``Q_aug``.

    Returns
    -------
    BenchmarkModel
    """
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    eps = check_real(eps, "eps", positive=True)
    m = build_model()
    p = ca.DM(cfg.params.vector())
    z3 = ca.DM.zeros(3)
    s = ca.SX.sym("s", 6)
    t = s[5]
    theta = s[4]
    phases = ca.SX.sym("phases", 2)            # w of F_w: (switch_time, circle_time)
    w_value = np.array(cfg.reference.phase_times())
    w0 = ca.DM(w_value)
    ref = cfg.reference.expression(t, phases=(phases[0], phases[1]))
    # e_p is affine in (x_M, y_M), x2 affine in (phi_R', phi_L'): invert both exactly
    pos, vel = ca.SX.sym("pos", 2), ca.SX.sym("vel", 2)
    xp_sym = ca.vertcat(pos, theta, vel)
    e_fun = m.error(xp_sym, ref, p)
    A_pos = ca.jacobian(e_fun, pos)
    e0 = ca.substitute(e_fun, pos, ca.DM.zeros(2))
    pos_s = ca.solve(A_pos, s[0:2] - e0)
    xs_fun = m.error_state(ca.vertcat(pos_s, theta, vel), ref, z3, p)
    x2 = xs_fun[2:4]
    J_vel = ca.jacobian(x2, vel)
    x20 = ca.substitute(x2, vel, ca.DM.zeros(2))
    vel_s = ca.solve(J_vel, s[2:4] - x20)
    xp_s = ca.vertcat(pos_s, theta, vel_s)
    omega = m.yaw_rate(xp_s, z3, p)
    u = ca.SX.sym("u", 2)
    x = s[0:4]
    xdot = m.f(x, omega, p) + ca.mtimes(m.g_u(x, p), u)
    F_w = dynamics_function(x=s, u=u, w=phases, xdot=ca.vertcat(xdot, omega, 1),
                            name="system9_closed")
    F = ca.Function("system9_closed", [s, u], [F_w(s, u, w0)], ["x", "u"], ["xdot"])
    plant_from_state = ca.Function("plant_from_state", [s], [ca.substitute(xp_s, phases, w0)],
                                   ["s"], ["xp"])
    omega_of_state = ca.Function("omega_of_state", [s], [ca.substitute(omega, phases, w0)],
                                 ["s"], ["omega"])
    xp, tt = ca.SX.sym("xp", 5), ca.SX.sym("t")
    ref_t = cfg.reference.expression(tt)
    state_from_plant = ca.Function("state_from_plant", [xp, tt],
                                   [ca.vertcat(m.error_state(xp, ref_t, z3, p), xp[2], tt)],
                                   ["xp", "t"], ["s"])
    # consistency with the plant's error dynamics under exact nominal compensation
    rng = np.random.default_rng(1)
    err = 0.0
    for _ in range(5):
        xp0 = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1), rng.uniform(-2, 2, 2)]
        t0 = float(rng.uniform(0, 10))
        ur = rng.uniform(-1, 1, 2)
        s0 = np.array(state_from_plant(xp0, t0)).ravel()
        r0 = np.array(ca.Function("r", [tt], [ref_t])(t0)).ravel()
        xv = s0[0:4]
        tau = ur - np.linalg.solve(np.array(m.Z(xv, p)), np.array(m.d_nominal(xp0, r0, p)).ravel())
        xd_plant = np.array(m.error_rate(xp0, tau, r0, z3, z3, ca.DM.zeros(2), p)).ravel()
        xd_model = np.array(F(s0, ur)).ravel()
        err = max(err, float(np.abs(xd_plant - xd_model[0:4]).max()),
                  float(np.abs(np.array(plant_from_state(s0)).ravel() - xp0).max()))
    if not err < 1e-8:
        raise NumericalFailure("model_inconsistent", f"closed system (9) differs from the plant's "
                               f"error dynamics by {err:.3g}", where="compare.benchmark_model")
    Q_aug = np.diag(np.r_[cfg.controller.Q_diag, eps, eps])
    w_value.setflags(write=False)
    return BenchmarkModel(F=F, F_w=F_w, w=w_value, state_from_plant=state_from_plant,
                          plant_from_state=plant_from_state, omega_of_state=omega_of_state,
                          Q_aug=Q_aug, consistency_error=err)


# ---------------------------------------------------------------------------------------------
# LQR
# ---------------------------------------------------------------------------------------------
def reference_yaw_rate(cfg: ScenarioConfig) -> float:
    """Yaw rate of the reference at t = 0 [rad/s]: 0 on a line, v/R on a circle.

    ``switch`` scenarios start on the line, so they get 0 (the LQR of the first phase).
    """
    ref = cfg.reference
    return ref.speed / ref.radius if ref.kind == "circle" else 0.0


@dataclass(frozen=True, kw_only=True, eq=False)
class LQRDesign:
    """LQR of system (9) linearised at ``x = 0``, ``omega = omega_ref``.

    Attributes
    ----------
    omega_ref : float
        Yaw rate of the linearisation [rad/s].
    A, B : numpy.ndarray
        Jacobians (4x4, 4x2) of ``f(x, omega_ref) + g_u(x) u_r`` at ``(0, 0)``.
    K, P : numpy.ndarray
        Gain (2x4) and CARE solution (4x4).
    weights : numpy.ndarray, shape (10,)
        Quadratic-basis weights with ``W^T Phi(x) = x^T P x``.
    riccati_residual, riccati_residual_relative : float
    policy : casadi.Function
        ``(x) -> u_r = -K x``.
    """

    omega_ref: float
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    P: np.ndarray
    weights: np.ndarray
    riccati_residual: float
    riccati_residual_relative: float
    policy: ca.Function


def lqr_design(cfg: ScenarioConfig) -> LQRDesign:
    """LQR of the benchmark problem of scenario ``cfg`` (A, B by CasADi AD).

    Parameters
    ----------
    cfg : ScenarioConfig

    Returns
    -------
    LQRDesign
    """
    m = build_model()
    p = ca.DM(cfg.params.vector())
    om = reference_yaw_rate(cfg)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    F = dynamics_function(x=x, u=u, xdot=m.f(x, om, p) + ca.mtimes(m.g_u(x, p), u), name="sys9")
    A, B = linearize(F, x_eq=np.zeros(4), u_eq=np.zeros(2))
    res = lqr(A, B, cfg.controller.Q, cfg.controller.R)
    K = np.array(res.K)
    xs = ca.SX.sym("x", 4)
    policy = ca.Function("lqr_policy", [xs], [-ca.mtimes(ca.DM(K), xs)], ["x"], ["u_r"])
    return LQRDesign(omega_ref=om, A=A, B=B, K=K, P=np.array(res.P),
                     weights=quadratic_basis(4).weights_from_matrix(res.P),
                     riccati_residual=res.riccati_residual,
                     riccati_residual_relative=res.riccati_residual_relative, policy=policy)


# ---------------------------------------------------------------------------------------------
# J*
# ---------------------------------------------------------------------------------------------
def _exact_cost_fn(F: ca.Function, Q, R, dt, substeps) -> ca.Function:
    """``(s, u) -> q``: RK4 running cost of one interval with weight Q on x only (no eps)."""
    s, u = ca.SX.sym("s", 6), ca.SX.sym("u", 2)
    Qd, Rd = ca.DM(Q), ca.DM(R)

    def rhs(ss):
        return F(ss, u), ca.bilin(Qd, ss[0:4], ss[0:4]) + ca.bilin(Rd, u, u)

    _, q = rk4_quadrature(rhs, s, dt=dt, substeps=substeps)
    return ca.Function("exact_cost", [s, u], [q], ["s", "u"], ["q"])


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalCost:
    """``J*`` of the benchmark problem from one initial state.

    Attributes
    ----------
    cost : float
        ``J*`` over ``[0, T]`` + LQR terminal cost, ``eps`` part removed.
    running_cost, terminal_cost : float
    regularization : float
        ``eps`` part of the NLP objective that was removed.
    horizon : float
        ``T`` [s].
    interval : float
        ``h`` [s].
    status : str
    iterations : int
    solve_time : float
        IPOPT wall-clock time [s] (cold start, excluding the build).
    build_time : float
        NLP construction time [s].
    result : wmr_symbolic.engines.nmpc.OptimalControlResult
    """

    cost: float
    running_cost: float
    terminal_cost: float
    regularization: float
    horizon: float
    interval: float
    status: str
    iterations: int
    solve_time: float
    build_time: float
    result: object = field(repr=False)


class OptimalCostSolver:
    """A ``J*`` NLP built once for a horizon and interval, solved for many initial states.

    Parameters
    ----------
    cfg : ScenarioConfig
        Scenario (``R``, reference for the initial guess).
    bm : BenchmarkModel
    design : LQRDesign
        Terminal weight ``diag(P, 0, 0)``.
    horizon, interval : float
        ``T`` and ``h`` [s].
    substeps : int
    tol : float
    solver : str
    store : wmr_symbolic.core.cache.ResultCache, optional
        Where solutions are looked up before IPOPT runs, and stored after (kind ``"J_star"``,
        keyed by :meth:`cache_inputs`).  A reused solution is the stored one bit for bit, so
        reports do not depend on whether it was reused; its ``solve_time`` and ``build_time``
        are those of the run that computed it.  The compiled interval is kept there too.
    compile_interval : bool
        Evaluate the interval and its derivatives from compiled C
        (:func:`wmr_symbolic.engines.nmpc.compiled_interval`; default): one library per
        prediction model serves ``T``, ``2T`` and ``h/2``.  False: CasADi's virtual machine
        (~9x slower solves, no compiler needed).
    """

    def __init__(self, *, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                 horizon: float, interval: float, substeps: int = 2, tol: float = 1e-8,
                 solver: str = "ipopt", store=None, compile_interval: bool = True):
        from wmr_symbolic.core.cache import check_cache
        self.store = check_cache(store, "store")
        self._identity = None
        self.design = design
        self.cfg = cfg
        N = int(round(horizon / interval))
        self.settings = NMPCSettings(horizon=N * interval, intervals=N, substeps=substeps,
                                     solver=solver, tol=tol, max_iter=500, expand=False,
                                     compile_interval=compile_interval,
                                     x_lb=singularity_bound(cfg))
        P_aug = np.zeros((6, 6))
        P_aug[:4, :4] = design.P
        self.P_aug = P_aug
        self.R = cfg.controller.R
        self.bm = bm
        self.substeps = substeps
        self._built = None  # (ocp, build_time, exact cost, LQR rollout), built at the first solve
        self._memo: dict = {}

    def _build(self):
        if self._built is None:
            N, dt = self.settings.intervals, self.settings.dt
            t0 = time.perf_counter()
            ocp = MultipleShootingOCP(F=self.bm.F_w, Q=self.bm.Q_aug, R=self.R,
                                      settings=self.settings, P_terminal=self.P_aug,
                                      build_cache=self.store)
            build_time = time.perf_counter() - t0
            q = _exact_cost_fn(self.bm.F, self.bm.Q_aug[:4, :4], self.R, dt, self.substeps).map(N)
            rollout = lqr_rollout_function(self.bm, self.design, N=N, h=dt, substeps=self.substeps)
            self._built = (ocp, build_time, q, rollout)
        return self._built

    @property
    def ocp(self) -> MultipleShootingOCP:
        """The NLP (built at the first access: a solver whose solutions all come from the
        ``store`` never builds it)."""
        return self._build()[0]

    @property
    def build_time(self) -> float:
        """Construction time of :attr:`ocp` [s]."""
        return self._build()[1]

    def exact_parts(self, res) -> tuple[float, float]:
        """Running cost with ``eps = 0`` and terminal cost of an OCP solution."""
        q = np.array(self._build()[2](res.x[:-1].T, res.u.T)).ravel()
        xN = res.x[-1, :4]
        return float(q.sum()), float(xN @ self.P_aug[:4, :4] @ xN)

    def cache_inputs(self, s0) -> dict:
        """Everything the solution from ``s0`` (default initial guess) depends on, for the
        :class:`~wmr_symbolic.core.cache.ResultCache` key: the serialised prediction model,
        the weights, the LQR gain of the initial guess, the discretisation and solver settings,
        ``s0`` exactly, the CasADi version and the source of the modules that compute it."""
        if self._identity is None:
            import hashlib
            import sys

            from wmr_symbolic.core.cache import source_hash
            from wmr_symbolic.engines import lqr as lqr_mod
            from wmr_symbolic.engines import nmpc as nmpc_mod
            st = self.settings
            self._identity = {
                "model": hashlib.sha256(self.bm.F_w.serialize().encode()).hexdigest(),
                "w": [float(v) for v in self.bm.w],
                "Q_aug": self.bm.Q_aug.tolist(), "R": np.asarray(self.R).tolist(),
                "P_aug": self.P_aug.tolist(), "K_guess": np.asarray(self.design.K).tolist(),
                "intervals": st.intervals, "dt": st.dt, "substeps": st.substeps,
                "solver": st.solver, "tol": st.tol, "max_iter": st.max_iter,
                "compile_interval": st.compile_interval,
                "x_lb": [None if not np.isfinite(v) else float(v) for v in st.x_lb],
                "casadi": ca.__version__,
                "source": source_hash(sys.modules[__name__], nmpc_mod, lqr_mod)}
        return {**self._identity, "s0": [float(v) for v in s0]}

    def solve(self, s0, *, z0=None) -> OptimalCost:
        """Solve from ``s0`` (6,); raises ``NumericalFailure`` if IPOPT fails.

        Solutions from the default initial guess are remembered per ``s0``: the same problem
        from the same state (e.g. a nominal and a disturbed scenario, which share the
        benchmark problem) is solved once, and with a ``store`` once per cache folder.
        """
        s0 = as_array(s0, "s0", (6,))
        key = tuple(float(v) for v in s0)
        if z0 is None and key in self._memo:
            return self._memo[key]
        if z0 is None and self.store is not None:
            inputs = self.cache_inputs(s0)
            value = self.store.get("J_star", inputs)
            if value is not None:
                out = _cost_from_json(value)
            else:
                out = self._solve(s0)
                self.store.put("J_star", inputs, _cost_to_json(out))
        else:
            out = self._solve(s0, z0=z0)
        if z0 is None:
            self._memo[key] = out
        return out

    def _solve(self, s0, *, z0=None) -> OptimalCost:
        if z0 is None:  # warm start from the LQR closed loop on the prediction model
            z0 = self.ocp.pack(*lqr_guess(self._build()[3], s0, h=self.settings.dt,
                                          lower=singularity_bound(self.cfg)[0]))
        res, _ = self.ocp.solve(x0=s0, w=self.bm.w, z0=z0, raise_on_failure=True)
        run, term = self.exact_parts(res)
        return OptimalCost(cost=run + term, running_cost=run, terminal_cost=term,
                           regularization=res.cost - run - term, horizon=self.settings.horizon,
                           interval=self.settings.dt, status=res.status, iterations=res.iterations,
                           solve_time=res.solve_time, build_time=self.build_time, result=res)


_RESULT_ARRAYS = ("t", "x", "u")


def _cost_to_json(oc: OptimalCost) -> dict:
    """An :class:`OptimalCost` as JSON-ready values (floats round-trip exactly)."""
    def plain(v):
        return v.item() if isinstance(v, np.generic) else v

    r = oc.result
    res = {k: (np.asarray(getattr(r, k), dtype=float).tolist() if k in _RESULT_ARRAYS
               else plain(getattr(r, k)))
           for k in OptimalControlResult.__dataclass_fields__}
    out = {k: plain(getattr(oc, k)) for k in OptimalCost.__dataclass_fields__ if k != "result"}
    return {**out, "result": res}


def _cost_from_json(d: dict) -> OptimalCost:
    """Inverse of :func:`_cost_to_json`."""
    r = dict(d["result"])
    for k in _RESULT_ARRAYS:
        a = np.array(r[k], dtype=float)
        a.setflags(write=False)
        r[k] = a
    return OptimalCost(**{k: v for k, v in d.items() if k != "result"},
                       result=OptimalControlResult(**r))


def singularity_bound(cfg: ScenarioConfig) -> tuple:
    """Lower bounds on ``s = (x, theta, t)`` that keep the OCP away from κ's singular set.

    ``det κ = -r² (e_p1 + L) / (2b)`` vanishes on ``e_p1 + L = 0``, where the model (``κ⁻¹``,
    ``Z⁻¹``) is undefined.  The OCP and the receding horizon therefore bound the state
    component ``e_p1 = s[0]`` from below by ``kappa_margin - L`` (the margin at which a closed
    loop stops with ``singular_kappa``), on every node after the first; the solver keeps its
    iterates inside variable bounds, so no node is evaluated at the singularity.

    Returns
    -------
    tuple of float, length 6
        ``(kappa_margin - L, -inf, -inf, -inf, -inf, -inf)``.
    """
    lo = cfg.controller.kappa_margin - cfg.params.L
    return (lo,) + (-np.inf,) * 5


def lqr_rollout_function(bm: BenchmarkModel, design: LQRDesign, *, N: int, h: float,
                         substeps: int = 2) -> ca.Function:
    """``lqr_rollout(s0) -> (s (6 x N), u (2 x N))``: the LQR closed loop on the prediction model.

    ``u_k = -K x_k`` held over each interval of length ``h``, ``s`` integrated by RK4 with
    ``substeps`` steps per interval (the OCP's own discretisation), folded with ``mapaccum``.
    """
    s = ca.SX.sym("s", 6)
    u = -ca.mtimes(ca.DM(design.K), s[0:4])
    dt = h / substeps
    x = s
    for _ in range(substeps):
        k1 = bm.F(x, u)
        k2 = bm.F(x + dt / 2 * k1, u)
        k3 = bm.F(x + dt / 2 * k2, u)
        k4 = bm.F(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("lqr_interval", [s], [x, u], ["s"], ["s_next", "u"])
    return step.mapaccum("lqr_rollout", int(N), [0], [0])


def lqr_guess(rollout: ca.Function, s0, *, h: float, lower: float | None = None):
    """Initial guess of the OCP from the LQR closed loop (:func:`lqr_rollout_function`).

    Parameters
    ----------
    rollout : casadi.Function
        From :func:`lqr_rollout_function` (N intervals of ``h``).
    s0 : array_like, shape (6,)
        Initial augmented state (x, theta, t).
    h : float
        Interval length [s].
    lower : float, optional
        Lower bound of ``e_p1`` (:func:`singularity_bound`): where the LQR closed loop would
        cross it (or become non-finite) the guess holds the last state before it, with zero
        control, so that the solver starts where the model is defined.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Node states (N + 1, 6) and controls (N, 2).
    """
    s0 = as_array(s0, "s0", (6,))
    X, U = rollout(s0)
    X = np.hstack([s0[:, None], np.array(X)]).T
    U = np.array(U).T
    N = U.shape[0]
    bad = ~np.all(np.isfinite(X), axis=1)
    if lower is not None:
        bad |= X[:, 0] < lower
    if bad.any():
        k = max(int(np.argmax(bad)), 1)
        X[k:] = X[k - 1]
        X[k:, 5] = s0[5] + np.arange(k, N + 1) * h
        U[k - 1:] = 0.0
    return X, U


def problem_key(cfg: ScenarioConfig) -> str:
    """What the benchmark problem of ``cfg`` depends on, as a canonical JSON string.

    Two scenarios with the same key (e.g. ``line_nominal`` and ``line_disturbed``: the
    disturbance acts on the closed loops, not on system (9)) have the same prediction model,
    LQR design and ``J*`` for the same initial state.
    """
    d = cfg.to_dict()
    c = d["controller"]
    return json.dumps({"t_final": d["t_final"], "reference": d["reference"], "params": d["params"],
                       "Q_diag": c["Q_diag"], "R_diag": c["R_diag"],
                       "kappa_margin": c["kappa_margin"]}, sort_keys=True)


def heading_guess(bm: BenchmarkModel, cfg: ScenarioConfig, s0, N, h):
    """Initial guess: x decaying to 0, theta following the reference heading, t on the grid."""
    tt = s0[5] + np.arange(N + 1) * h
    v, R, psi = cfg.reference.speed, cfg.reference.radius, cfg.reference.heading
    if cfg.reference.kind == "circle":
        head = psi + v / R * (tt - s0[5])
    elif cfg.reference.kind == "switch":
        head = psi + np.where(tt < cfg.reference.switch_time, 0.0,
                              v / R * (tt - cfg.reference.switch_time))
    else:
        head = np.full(N + 1, psi)
    # unwrap the start heading to the reference branch nearest s0's theta, decay to the reference
    decay = np.exp(-2.0 * (tt - s0[5]))
    theta = head + (s0[4] - head[0]) * decay
    X = np.hstack([np.exp(-(tt - s0[5]))[:, None] * s0[:4], theta[:, None], tt[:, None]])
    return X


def optimal_cost(*, cfg: ScenarioConfig, s0, settings: CompareSettings | None = None,
                 horizon: float | None = None, bm: BenchmarkModel | None = None,
                 design: LQRDesign | None = None, check_doubling: bool = True,
                 solver_cache: dict | None = None, store=None) -> dict:
    """``J*`` from ``s0`` with the doubling check (and, if asked, the discretisation gap).

    Parameters
    ----------
    cfg : ScenarioConfig
    s0 : array_like, shape (6,)
        Initial augmented state (x, theta, t).
    settings : CompareSettings, optional
    horizon : float, optional
        ``T`` [s] (default ``cfg.t_final``).
    bm, design : optional
        Prebuilt model and LQR design.
    check_doubling : bool
        Also solve with ``2T`` and report the relative change.
    solver_cache : dict, optional
        ``(T, h) -> OptimalCostSolver`` reused between calls.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse and keep solutions across runs (:class:`OptimalCostSolver`); used by solvers
        this call creates.

    Returns
    -------
    dict
        ``J_star`` (OptimalCost), ``J_star_2T`` (OptimalCost or None),
        ``doubling_relative_change`` (float or None), ``J_star_half_h`` (OptimalCost or None).
    """
    settings = settings or CompareSettings()
    bm = bm or benchmark_model(cfg, eps=settings.eps)
    design = design or lqr_design(cfg)
    T = cfg.t_final if horizon is None else check_real(horizon, "horizon", positive=True)
    cache = {} if solver_cache is None else solver_cache
    s0 = as_array(s0, "s0", (6,))

    def solve(TT, h):
        key = (round(TT, 9), round(h, 9))
        if key not in cache:
            cache[key] = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=TT,
                                           interval=h, substeps=settings.substeps, tol=settings.tol,
                                           store=store, compile_interval=settings.compile_j_star)
        return cache[key].solve(s0)

    out = {"J_star": solve(T, settings.interval), "J_star_2T": None,
           "doubling_relative_change": None, "J_star_half_h": None}
    if check_doubling:
        j2 = solve(2 * T, settings.interval)
        out["J_star_2T"] = j2
        out["doubling_relative_change"] = abs(j2.cost - out["J_star"].cost) / abs(j2.cost)
    if settings.gap_check:
        out["J_star_half_h"] = solve(T, settings.interval / 2)
    return out
