"""Benchmark of the ADP controller against LQR, NMPC and the optimal cost J* (issue 4).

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

Apples to apples
----------------
Every closed-loop cost is ``int_0^T (x^T Q x + u_r^T R u_r) dt + x(T)^T P x(T)`` with the same
``T``, ``Q``, ``R``, ``P`` and initial plant state; ``J*`` is the optimum of the same functional
over piecewise-constant ``u_r`` (intervals ``h``).  Any closed loop on the nominal plant is a
feasible control of that problem, so up to the zero-order-hold restriction (the
*discretisation gap*, estimated as ``J*(h) - J*(h/2)`` and extrapolated) and the integrator
error no closed loop can be below ``J*``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import (
    ConfigError,
    NumericalFailure,
    ParameterError,
    WMRTypeError,
)
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.lqr import dynamics_function, linearize, lqr
from wmr_symbolic.engines.nmpc import (
    AVAILABLE_SOLVERS,
    MultipleShootingOCP,
    NMPCSettings,
    RecedingHorizonNMPC,
    rk4_quadrature,
)
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig

__all__ = ["CompareSettings", "BenchmarkModel", "benchmark_model", "LQRDesign", "lqr_design",
           "OptimalCost", "optimal_cost", "RHCRun", "rhc_closed_loop", "closed_loop_cost",
           "compare_scenario", "run_compare", "COMPARE_KEYS", "write_compare",
           "benchmark_problem_markdown", "bench_compare", "DEFAULT_SCENARIOS", "EXTRA_POSES"]

#: Scenarios compared by default: every built-in one.  For the disturbed ones the closed loops
#: run with slip and τ_d (same observer for every controller) while J* is the optimum of the
#: nominal benchmark problem, so their ratios are not bounded below by 1.
DEFAULT_SCENARIOS = tuple(BUILTIN)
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
    solver : str
        NLP solver of the RHC (``J*`` always uses IPOPT).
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
    """

    interval: float = 0.1
    substeps: int = 2
    rhc_horizon: float = 2.0
    solver: str = "ipopt"
    tol: float = 1e-8
    eps: float = 1e-9
    extra_poses: tuple = EXTRA_POSES
    hjb_samples: int = 400
    slice_points: int = 7
    gap_check: bool = True
    seed: int = 0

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
        if self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found {self.solver!r}")
        poses = []
        for i, pose in enumerate(self.extra_poses):
            poses.append(tuple(float(v) for v in as_array(pose, f"extra_poses[{i}]", (3,))))
        object.__setattr__(self, "extra_poses", tuple(poses))
        if not isinstance(self.gap_check, bool):
            raise WMRTypeError(f"gap_check: expected a bool, found {self.gap_check!r}")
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
        ``(x, u) -> xdot`` with ``x`` = ``s`` = (x (4), theta, t) (6,), ``u`` = ``u_r`` (2,).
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
    ref = cfg.reference.expression(t)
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
    F = dynamics_function(x=s, u=u, xdot=ca.vertcat(xdot, omega, 1), name="system9_closed")
    plant_from_state = ca.Function("plant_from_state", [s], [xp_s], ["s"], ["xp"])
    omega_of_state = ca.Function("omega_of_state", [s], [omega], ["s"], ["omega"])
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
    return BenchmarkModel(F=F, state_from_plant=state_from_plant, plant_from_state=plant_from_state,
                          omega_of_state=omega_of_state, Q_aug=Q_aug, consistency_error=err)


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
    """

    def __init__(self, *, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                 horizon: float, interval: float, substeps: int = 2, tol: float = 1e-8,
                 solver: str = "ipopt"):
        self.cfg = cfg
        N = int(round(horizon / interval))
        self.settings = NMPCSettings(horizon=N * interval, intervals=N, substeps=substeps,
                                     solver=solver, tol=tol, max_iter=500, expand=False)
        P_aug = np.zeros((6, 6))
        P_aug[:4, :4] = design.P
        self.P_aug = P_aug
        self.R = cfg.controller.R
        self.bm = bm
        t0 = time.perf_counter()
        self.ocp = MultipleShootingOCP(F=bm.F, Q=bm.Q_aug, R=self.R, settings=self.settings,
                                       P_terminal=P_aug)
        self.build_time = time.perf_counter() - t0
        self._q = _exact_cost_fn(bm.F, bm.Q_aug[:4, :4], self.R, self.settings.dt,
                                 substeps).map(N)

    def exact_parts(self, res) -> tuple[float, float]:
        """Running cost with ``eps = 0`` and terminal cost of an OCP solution."""
        q = np.array(self._q(res.x[:-1].T, res.u.T)).ravel()
        xN = res.x[-1, :4]
        return float(q.sum()), float(xN @ self.P_aug[:4, :4] @ xN)

    def solve(self, s0, *, z0=None) -> OptimalCost:
        """Solve from ``s0`` (6,); raises ``NumericalFailure`` if IPOPT fails."""
        s0 = as_array(s0, "s0", (6,))
        if z0 is None:
            N = self.settings.intervals
            z0 = self.ocp.pack(_heading_guess(self.bm, self.cfg, s0, N, self.settings.dt),
                               np.zeros((N, 2)))
        res, _ = self.ocp.solve(x0=s0, z0=z0, raise_on_failure=True)
        run, term = self.exact_parts(res)
        return OptimalCost(cost=run + term, running_cost=run, terminal_cost=term,
                           regularization=res.cost - run - term, horizon=self.settings.horizon,
                           interval=self.settings.dt, status=res.status, iterations=res.iterations,
                           solve_time=res.solve_time, build_time=self.build_time, result=res)


def _heading_guess(bm: BenchmarkModel, cfg: ScenarioConfig, s0, N, h):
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
                 solver_cache: dict | None = None) -> dict:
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
                                           interval=h, substeps=settings.substeps, tol=settings.tol)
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


# ---------------------------------------------------------------------------------------------
# closed loops
# ---------------------------------------------------------------------------------------------
def _scored_config(cfg: ScenarioConfig, *, pose0=None, W0=None, learning=None) -> ScenarioConfig:
    c = replace(cfg.controller, compensate_nominal=True)
    if learning is not None:
        c = replace(c, learning=learning)
    ch = {"controller": c}
    if pose0 is not None:
        ch["pose0"] = tuple(pose0)
    if W0 is not None:
        ch["W0"] = tuple(float(w) for w in W0)
    return replace(cfg, **ch)


def closed_loop_cost(*, cfg: ScenarioConfig, design: LQRDesign, policy=None, jit: bool = True) -> dict:
    """Run ``WMRClosedLoop`` (compensate_nominal=True) and score it.

    Parameters
    ----------
    cfg : ScenarioConfig
        Already prepared (pose0, W0, learning).
    design : LQRDesign
        Terminal weight ``P``.
    policy : casadi.Function, optional
        Replaces the critic (e.g. ``design.policy``).
    jit : bool

    Returns
    -------
    dict
        ``cost`` (running + terminal), ``running_cost``, ``terminal_cost``, ``status``,
        ``final_weights``, ``wall_time``, ``result`` (SimulationResult).
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loop = WMRClosedLoop(cfg, jit=jit, policy=policy)
    res = loop.simulate()
    xT = res.x[-1]
    run = float(res.metrics["cost"])
    term = float(xT @ design.P @ xT)
    return {"cost": run + term, "running_cost": run, "terminal_cost": term, "status": res.status,
            "failure": res.metrics["failure"], "final_weights": [float(w) for w in res.W[-1]],
            "wall_time": float(res.metrics["wall_time"]), "result": res, "loop": loop}


@dataclass(frozen=True, kw_only=True, eq=False)
class RHCRun:
    """A receding-horizon NMPC closed loop over the plant.

    Attributes
    ----------
    cost, running_cost, terminal_cost : float
    status : str
        ``"ok"``, ``"solver_failed"`` (first failed solve ends the run; its cost is not used)
        or a plant failure cause.
    failure : str or None
    t : numpy.ndarray (K,)
    x : numpy.ndarray (K, 4)
    u_r : numpy.ndarray (K-1, 2)
    solve_times : numpy.ndarray
    iterations : numpy.ndarray
    statuses : tuple of str
    """

    cost: float | None
    running_cost: float | None
    terminal_cost: float | None
    status: str
    failure: str | None
    t: np.ndarray
    x: np.ndarray
    u_r: np.ndarray
    solve_times: np.ndarray
    iterations: np.ndarray
    statuses: tuple


def _hold_function(cfg: ScenarioConfig, *, sample: float, dt_sim: float) -> ca.Function:
    """``(z, u_r, t0) -> (z_next, x_end, tau_max)``: plant + observer + cost over one sample.

    ``z = (xp (5), eta (2), J (1))``; ``u_r`` is held, the compensation
    ``u_d = -Z^{-1}(d_nominal + d_hat)`` is continuous (as in :class:`WMRClosedLoop` with
    ``compensate_nominal=True``); fixed-step RK4 with ``dt_sim``.
    """
    from wmr_symbolic.robot.closedloop import controller_parts
    m = build_model()
    adp, obs = controller_parts(cfg)
    p_true = ca.DM(cfg.plant_params.vector())
    p_nom = ca.DM(cfg.params.vector())
    z, ur, t = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    ref = cfg.reference.expression(t)
    sr, sa, td = cfg.disturbance.expression(t)
    xp, eta = z[0:5], z[5:7]
    prate = m.pose_rate(xp, sr, p_true)
    x = m.error_state_from_pose(xp[0:3], prate, ref, p_nom)
    omega = prate[2]
    w_obs = ca.vertcat(omega, m.d_nominal(xp, ref, p_nom))
    d_hat = obs.d_hat(x, eta)
    tau = ur + obs.compensation(x, d_hat, w_obs)
    zdot = ca.vertcat(m.plant_rhs(xp, tau, td, sr, sa, p_true), obs.eta_rate(x, tau, eta, w_obs),
                      ca.bilin(ca.DM(cfg.controller.Q), x, x) + ca.bilin(ca.DM(cfg.controller.R), ur, ur))
    rhs = ca.Function("rhs", [z, ur, t], [zdot, x, ca.mmax(ca.fabs(tau))])
    h = ca.SX.sym("h")
    k1, _, tm = rhs(z, ur, t)
    k2 = rhs(z + h / 2 * k1, ur, t + h / 2)[0]
    k3 = rhs(z + h / 2 * k2, ur, t + h / 2)[0]
    k4 = rhs(z + h * k3, ur, t + h)[0]
    step = ca.Function("step", [z, ur, t, h], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), tm])
    n = int(round(sample / dt_sim))
    Z = ca.MX.sym("z", 8)
    U = ca.MX.sym("u_r", 2)
    T0 = ca.MX.sym("t0")
    zz, tmax = Z, 0
    for k in range(n):
        zz, tm = step(zz, U, T0 + k * dt_sim, dt_sim)
        tmax = ca.fmax(tmax, tm)
    x_end = rhs(zz, U, T0 + n * dt_sim)[1]
    meas_x = ca.Function("meas_x", [z, t], [x])
    return ca.Function("hold", [Z, U, T0], [zz, x_end, tmax], ["z", "u_r", "t0"],
                       ["z_next", "x", "tau_max"]).expand(), meas_x, obs


def rhc_closed_loop(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                    settings: CompareSettings, pose0=None, progress=None) -> RHCRun:
    """Receding-horizon NMPC over the plant at ``1/settings.interval`` Hz (zero-order hold).

    The plant (with the scenario's disturbance, if any) and the observer are integrated with
    RK4 at the scenario's ``dt`` between samples (:func:`_hold_function`); at each sample the
    controller measures ``s = (x, theta, t)`` and solves the OCP of horizon
    ``settings.rhc_horizon`` (warm started by shifting).  A failed solve ends the run with
    status ``solver_failed``; its control is never applied.

    Returns
    -------
    RHCRun
    """
    cfg = _scored_config(cfg, pose0=pose0)
    h = settings.interval
    N = int(round(settings.rhc_horizon / h))
    steps = int(round(cfg.t_final / h))
    if abs(steps * h - cfg.t_final) > 1e-9 * cfg.t_final:
        raise ParameterError(f"interval: expected t_final = {cfg.t_final:g} s to be a multiple of "
                             f"{h:g} s")
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    ctrl = RecedingHorizonNMPC(F=bm.F, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                               settings=NMPCSettings(horizon=N * h, intervals=N,
                                                     substeps=settings.substeps,
                                                     solver=settings.solver, tol=settings.tol),
                               raise_on_failure=False)
    hold, meas_x, obs = _hold_function(cfg, sample=h, dt_sim=cfg.dt)
    m = build_model()
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    x0 = np.array(meas_x(np.r_[xp0, 0, 0, 0], 0.0)).ravel()
    eta0 = np.ravel(obs.eta0_for(x0=x0, d_hat0=np.array(cfg.d_hat0)))
    z = np.r_[xp0, eta0, 0.0]
    xs, us = [x0], []
    status, failure = "ok", None
    for k in range(steps):
        t = k * h
        s = np.r_[np.array(meas_x(z, t)).ravel(), z[2], t]
        if k == 0:
            N_ = ctrl.settings.intervals
            ctrl._raw = None
            z0 = ctrl.ocp.pack(_heading_guess(bm, cfg, s, N_, h), np.zeros((N_, 2)))
            res, raw = ctrl.ocp.solve(x0=s, z0=z0, raise_on_failure=False)
            from wmr_symbolic.engines.nmpc import StepRecord
            ctrl.history.append(StepRecord(status=res.status, success=res.success,
                                           iterations=res.iterations, solve_time=res.solve_time,
                                           cost=res.cost, warm_started=False))
            if res.success:
                ctrl._raw = raw
            u = np.array(res.u[0])
        else:
            u = ctrl.step(x=s)
        rec = ctrl.history[-1]
        if not rec.success:
            status = "solver_failed"
            failure = (f"{settings.solver} returned {rec.status!r} after {rec.iterations} "
                       f"iterations at t = {t:.3g} s")
            break
        zn, xe, tmax = hold(z, u, t)
        zn = np.array(zn).ravel()
        if not np.all(np.isfinite(zn)):
            status, failure = "non_finite_state", f"plant state non-finite at t = {t + h:.3g} s"
            break
        if float(tmax) > cfg.controller.torque_bound:
            status, failure = "torque_bound", f"|tau| = {float(tmax):.3g} N m at t ~ {t:.3g} s"
            break
        z = zn
        xs.append(np.array(xe).ravel())
        us.append(u)
        if progress is not None:
            progress(k + 1, steps)
    x_arr = np.array(xs)
    hist = ctrl.history
    if status == "ok":
        run = float(z[7])
        term = float(x_arr[-1] @ design.P @ x_arr[-1])
        cost = run + term
    else:
        run = term = cost = None
    return RHCRun(cost=cost, running_cost=run, terminal_cost=term, status=status, failure=failure,
                  t=np.arange(len(xs)) * h, x=x_arr, u_r=np.array(us).reshape(-1, 2),
                  solve_times=np.array([r.solve_time if r.solve_time is not None else -1.0
                                        for r in hist]),
                  iterations=np.array([r.iterations for r in hist]),
                  statuses=tuple(r.status for r in hist))


# ---------------------------------------------------------------------------------------------
# one scenario, the report
# ---------------------------------------------------------------------------------------------
#: Documented keys of ``compare.json`` (per scenario unless marked).
COMPARE_KEYS = {
    "horizon_s": "T = the scenario's t_final [s]; every cost is int_0^T (x'Qx + u_r'R u_r) dt "
                 "+ x(T)' P x(T) with the LQR P",
    "interval_s": "shooting interval h of J* and sampling period of the RHC [s]",
    "lqr": "K (2x4), P (4x4), weights (quadratic basis), omega_ref [rad/s], Riccati residuals",
    "initial_states": "list, one entry per initial pose: pose0, s0 = (x, theta, t), costs "
                      "{J_star, J_ADP, J_ADP_frozen, J_LQR, J_NMPC, J_LQR_quadratic}, ratios "
                      "(cost / J_star), critic value W'Phi(x0) (learned) and x0'Px0, statuses; "
                      "null = not computed (the reason is in 'notes')",
    "J_star_check": "own x0 only: J*(2T) and the relative change of the doubling; J*(h/2) and the "
                    "discretisation-gap estimate J*(h) - J*(h/2) and the Richardson "
                    "extrapolation J*(h/2) - gap/3 (O(h^2) zero-order-hold error)",
    "rhc": "own x0 only: status, solve-time median/max [s], mean iterations, number of failed "
           "solves (a failed solve ends the run and its cost is null)",
    "hjb_residual": "statistics of adp.hjb_residual(x, W, omega_ref) on sampled states for the "
                    "learned weights and for the LQR weights: mean |r|, median |r|, p95 |r|, max |r|, "
                    "and the same relative to x'Qx + u_r'R u_r",
    "weights": "learned (final, own x0) and LQR quadratic-basis weights, and their labels",
    "notes": "strings: what was not computed and why; caveats",
}


def _oc_dict(oc: OptimalCost | None):
    if oc is None:
        return None
    return {"cost": oc.cost, "running_cost": oc.running_cost, "terminal_cost": oc.terminal_cost,
            "regularization": oc.regularization, "horizon_s": oc.horizon, "interval_s": oc.interval,
            "status": oc.status, "iterations": oc.iterations, "solve_time_s": oc.solve_time,
            "build_time_s": oc.build_time}


def _stats(a):
    a = np.abs(np.asarray(a, dtype=float))
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _hjb_stats(cfg, design, W_learned, *, samples, seed):
    from wmr_symbolic.robot.closedloop import controller_parts
    adp, _ = controller_parts(_scored_config(cfg))
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.2, 0.5, samples), rng.uniform(-0.5, 0.5, samples),
                         rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.5, 0.5, samples)])
    Q, R = cfg.controller.Q, cfg.controller.R
    out, raw = {}, {}
    pol = adp.policy.map(samples)
    res_f = adp.hjb_residual.map(samples)
    for name, W in (("learned", np.asarray(W_learned)), ("lqr", design.weights)):
        r = np.array(res_f(X.T, W, design.omega_ref)).ravel()
        u = np.array(pol(X.T, W, design.omega_ref)).T
        scale = np.einsum("ij,jk,ik->i", X, Q, X) + np.einsum("ij,jk,ik->i", u, R, u)
        out[name] = {"absolute": _stats(r), "relative": _stats(r / scale)}
        raw[name] = r / scale
    return out, raw


def compare_scenario(*, cfg: ScenarioConfig, settings: CompareSettings | None = None,
                     progress=None, with_rhc: bool = True) -> tuple[dict, dict]:
    """Compare ADP, frozen ADP, LQR, NMPC and J* on one scenario.

    Parameters
    ----------
    cfg : ScenarioConfig
    settings : CompareSettings, optional
    progress : callable, optional
        ``progress(note)`` called after each unit of work.
    with_rhc : bool
        Run the receding-horizon closed loop (own initial state only).

    Returns
    -------
    report : dict
        JSON-ready, see :data:`COMPARE_KEYS`.
    arrays : dict
        Data for the plots (slices, residuals).
    """
    settings = settings or CompareSettings()
    tick = progress or (lambda note: None)
    disturbed = cfg.disturbance.active or bool(cfg.plant_scale)
    bm = benchmark_model(cfg, eps=settings.eps)
    design = lqr_design(cfg)
    notes = []
    if disturbed:
        notes.append("disturbed plant: J* is the optimum of the *nominal* benchmark problem and "
                     "is no lower bound here; ratios only show how far the disturbance pushes "
                     "each controller (all use the same observer and compensation)")
    cache: dict = {}
    poses = [tuple(cfg.pose0)] + [p for p in settings.extra_poses if tuple(p) != tuple(cfg.pose0)]
    entries, W_own = [], None
    for i, pose in enumerate(poses):
        own = i == 0
        xp0 = np.r_[pose, cfg.wheel_speeds0]
        s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
        try:
            js = optimal_cost(cfg=cfg, s0=s0,
                              settings=replace(settings, gap_check=settings.gap_check and own),
                              bm=bm, design=design, check_doubling=own, solver_cache=cache)
        except NumericalFailure as exc:
            if own:
                raise
            notes.append(f"pose {list(pose)}: J* solve failed ({exc}); pose skipped, not used")
            tick("J* failed")
            tick("skipped")
            continue
        tick("J*")
        adp = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose), design=design)
        W = adp["final_weights"]
        frozen = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose, W0=W, learning=False),
                                  design=design)
        lq = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose, learning=False), design=design,
                              policy=design.policy)
        tick("closed loops")
        rhc = None
        if with_rhc and own:
            rhc = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose)
            tick("RHC")
        if own:
            W_own = W
        J = js["J_star"].cost
        costs = {"J_star": J,
                 "J_ADP": adp["cost"] if adp["status"] == "ok" else None,
                 "J_ADP_frozen": frozen["cost"] if frozen["status"] == "ok" else None,
                 "J_LQR": lq["cost"] if lq["status"] == "ok" else None,
                 "J_NMPC": rhc.cost if rhc is not None else None,
                 "J_LQR_quadratic": float(s0[:4] @ design.P @ s0[:4])}
        ratios = {k: (None if v is None else v / J) for k, v in costs.items() if k != "J_star"}
        from wmr_symbolic.robot.closedloop import controller_parts
        adp_parts, _ = controller_parts(_scored_config(cfg))
        entry = {"pose0": list(pose), "s0": [float(v) for v in s0], "costs": costs, "ratios": ratios,
                 "critic_value_learned": float(adp_parts.critic_value(s0[:4], W)),
                 "statuses": {"ADP": adp["status"], "ADP_frozen": frozen["status"],
                              "LQR": lq["status"], "NMPC": None if rhc is None else rhc.status,
                              "J_star": js["J_star"].status},
                 "final_weights": W}
        if own:
            e_half = js["J_star_half_h"]
            gap = None if e_half is None else J - e_half.cost
            entry["J_star_check"] = {
                "J_star": _oc_dict(js["J_star"]), "J_star_2T": _oc_dict(js["J_star_2T"]),
                "doubling_relative_change": js["doubling_relative_change"],
                "J_star_half_h": _oc_dict(e_half), "discretization_gap": gap,
                "J_star_extrapolated": None if gap is None else e_half.cost - gap / 3}
            if rhc is not None:
                ok = rhc.solve_times[rhc.solve_times >= 0]
                entry["rhc"] = {"status": rhc.status, "failure": rhc.failure,
                                "solver": settings.solver, "horizon_s": settings.rhc_horizon,
                                "sample_s": settings.interval,
                                "solve_time_median_s": float(np.median(ok[1:] if ok.size > 1 else ok)),
                                "solve_time_max_s": float(ok.max()),
                                "first_solve_time_s": float(ok[0]),
                                "iterations_mean": float(rhc.iterations.mean()),
                                "failed_solves": int(sum(s not in ("Solve_Succeeded",)
                                                         for s in rhc.statuses)),
                                "steps": int(len(rhc.statuses))}
        else:
            notes.append(f"pose {list(pose)}: NMPC closed loop, J*(2T) and J*(h/2) computed for "
                         "the scenario's own initial state only (run time)")
        entries.append(entry)
    hjb, hjb_raw = _hjb_stats(cfg, design, W_own, samples=settings.hjb_samples, seed=settings.seed)
    tick("HJB")
    # value-function slices through the own x0 direction: x0 = a * e_i (theta = 0, t = 0)
    slices = {}
    if settings.slice_points and not disturbed:
        from wmr_symbolic.robot.closedloop import controller_parts
        adp_parts, _ = controller_parts(_scored_config(cfg))
        for idx, lo, hi in ((0, -0.2, 0.5), (1, -0.5, 0.5)):
            a = np.linspace(lo, hi, settings.slice_points)
            js_v, adp_v, lqr_v = [], [], []
            for ai in a:
                s0 = np.zeros(6)
                s0[idx] = ai
                s0[4] = cfg.reference.heading
                try:
                    js_v.append(optimal_cost(cfg=cfg, s0=s0, settings=replace(settings, gap_check=False),
                                             bm=bm, design=design, check_doubling=False,
                                             solver_cache=cache)["J_star"].cost)
                except NumericalFailure as exc:
                    notes.append(f"slice x[{idx}] = {ai:.3g}: J* solve failed ({exc}); plotted as gap")
                    js_v.append(np.nan)  # plot only; never written to JSON
                adp_v.append(float(adp_parts.critic_value(s0[:4], W_own)))
                lqr_v.append(float(s0[:4] @ design.P @ s0[:4]))
            slices[idx] = {"a": a, "J_star": np.array(js_v), "ADP": np.array(adp_v),
                           "LQR": np.array(lqr_v)}
            tick("slice")
    report = {"scenario": cfg.name, "horizon_s": cfg.t_final, "interval_s": settings.interval,
              "disturbed": disturbed,
              "lqr": {"omega_ref": design.omega_ref, "K": design.K.tolist(), "P": design.P.tolist(),
                      "weights": design.weights.tolist(),
                      "riccati_residual": design.riccati_residual,
                      "riccati_residual_relative": design.riccati_residual_relative},
              "initial_states": entries, "hjb_residual": hjb,
              "weights": {"labels": list(quadratic_basis(4).labels), "learned": W_own,
                          "lqr": design.weights.tolist()},
              "model_consistency_error": bm.consistency_error, "notes": notes}
    return report, {"slices": slices, "hjb": hjb_raw}


def _progress_steps(settings, n_poses, with_rhc, disturbed):
    n = 2 * n_poses + (1 if with_rhc else 0) + 1
    if settings.slice_points and not disturbed:
        n += 2
    return n


def run_compare(*, scenarios=DEFAULT_SCENARIOS, settings: CompareSettings | None = None,
                progress=None) -> tuple[dict, dict]:
    """Run :func:`compare_scenario` for several built-in scenarios.

    Parameters
    ----------
    scenarios : sequence of str
        Names in :data:`wmr_symbolic.robot.scenarios.BUILTIN`.
    settings : CompareSettings, optional
    progress : wmr_symbolic.core.progress.Progress, optional

    Returns
    -------
    report : dict
        ``{"settings": ..., "scenarios": {name: report}}``.
    arrays : dict
        ``{name: arrays}`` for the plots.
    """
    settings = settings or CompareSettings()
    names = list(scenarios)
    bad = [n for n in names if n not in BUILTIN]
    if bad or not names:
        raise ConfigError(f"scenarios: expected names among {', '.join(BUILTIN)}, found "
                          f"{', '.join(map(repr, bad)) or 'none'}")
    rep = {"settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
           "scenarios": {}, "keys": COMPARE_KEYS}
    arrays = {}
    for name in names:
        cfg = BUILTIN[name]
        def tick(note, _n=name):
            if progress is not None:
                progress.update(1, f"{_n}: {note}")
        rep["scenarios"][name], arrays[name] = compare_scenario(cfg=cfg, settings=settings,
                                                                progress=tick)
    return rep, arrays


# ---------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------
def _fmt(v, spec=".4g"):
    return "—" if v is None else format(v, spec)


def write_compare(*, out_dir, report: dict, arrays: dict, command: str) -> list[str]:
    """Write ``compare.md``, ``compare.json`` and the plots (all-or-nothing).

    Parameters
    ----------
    out_dir : str or path
    report, arrays : dict
        From :func:`run_compare`.
    command : str
        Command line for the header.

    Returns
    -------
    list of str
        Files written (relative to ``out_dir``).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wmr_symbolic.core.artifacts import (
        commented_header,
        inputs_hash,
        json_text,
        round_floats,
        staged_output,
    )
    digest = inputs_hash({"settings": report["settings"], "scenarios": list(report["scenarios"])})
    md = [commented_header(command, digest, "md"), "# Controller comparison on the benchmark problem\n",
          "All costs are `int_0^T (x'Qx + u_r'R u_r) dt + x(T)' P x(T)` over the scenario's "
          "`T = t_final`, with the scenario's Q, R, lambda, the same initial plant state and the "
          "LQR `P` as tail estimate; every closed loop runs with `compensate_nominal = true` (the "
          "ADP runs keep the scenario's other settings).  `J*` is the optimum of the same "
          "functional over piecewise-constant `u_r` (interval h, IPOPT, multiple shooting) for "
          "system (9) closed by (theta, t) — see `wmr_symbolic.studies.compare`.  On the nominal plant no "
          "closed loop can be below `J*` except by the discretisation gap (estimated below).  "
          "Ratios are cost / J*.  NMPC = receding horizon at 1/h Hz, zero-order hold over the "
          "plant (RK4 at the scenario dt) with the same observer.\n"]
    files = []
    with staged_output(out_dir) as st:
        for name, rep in report["scenarios"].items():
            md.append(f"\n## {name}\n")
            md.append(f"T = {rep['horizon_s']:g} s, h = {rep['interval_s']:g} s, "
                      f"omega_ref = {rep['lqr']['omega_ref']:.4g} rad/s; Riccati residual "
                      f"(relative) {rep['lqr']['riccati_residual_relative']:.2e}.\n")
            md.append("| pose0 | J* | J_ADP | J_ADP-frozen | J_LQR | J_NMPC | x0'Px0 | W'Phi(x0) |")
            md.append("|---|---|---|---|---|---|---|---|")
            for e in rep["initial_states"]:
                c, r = e["costs"], e["ratios"]
                cell = lambda k: f"{_fmt(c[k])} ({_fmt(r[k], '.3f')})" if c[k] is not None else "—"
                md.append(f"| {tuple(round(v, 2) for v in e['pose0'])} | {c['J_star']:.4g} | "
                          f"{cell('J_ADP')} | {cell('J_ADP_frozen')} | {cell('J_LQR')} | "
                          f"{cell('J_NMPC')} | {cell('J_LQR_quadratic')} | "
                          f"{e['critic_value_learned']:.4g} |")
            own = rep["initial_states"][0]
            chk = own["J_star_check"]
            md.append(f"\nJ* check (own x0): J*(T) = {chk['J_star']['cost']:.6g} "
                      f"({chk['J_star']['iterations']} iterations); "
                      f"J*(2T) = {_fmt(chk['J_star_2T'] and chk['J_star_2T']['cost'], '.6g')}, relative "
                      f"change {_fmt(chk['doubling_relative_change'], '.2e')}; J*(h/2) = "
                      f"{_fmt(chk['J_star_half_h'] and chk['J_star_half_h']['cost'], '.6g')}, "
                      f"discretisation gap J*(h) - J*(h/2) = {_fmt(chk['discretization_gap'], '.3e')}, "
                      f"extrapolated J*(h -> 0) = {_fmt(chk['J_star_extrapolated'], '.6g')}.\n")
            if "rhc" in own:
                rh = own["rhc"]
                md.append(f"RHC ({rh['solver']}, horizon {rh['horizon_s']:g} s, sample "
                          f"{rh['sample_s']:g} s): status {rh['status']}, {rh['steps']} solves, "
                          f"{rh['failed_solves']} failed, mean iterations "
                          f"{rh['iterations_mean']:.2f} (solve times: timing.json, `wmr bench`).\n")
            h = rep["hjb_residual"]
            md.append("HJB residual on sampled states (relative to x'Qx + u_r'Ru_r): learned "
                      f"median {h['learned']['relative']['median']:.3g}, p95 "
                      f"{h['learned']['relative']['p95']:.3g}; LQR weights median "
                      f"{h['lqr']['relative']['median']:.3g}, p95 {h['lqr']['relative']['p95']:.3g}.\n")
            md.append("| weight | " + " | ".join(rep["weights"]["labels"]) + " |")
            md.append("|---|" + "---|" * len(rep["weights"]["labels"]))
            md.append("| learned | " + " | ".join(f"{w:.3g}" for w in rep["weights"]["learned"]) + " |")
            md.append("| LQR | " + " | ".join(f"{w:.3g}" for w in rep["weights"]["lqr"]) + " |")
            for n in rep["notes"]:
                md.append(f"\n- {n}")
            # plots
            fig, ax = plt.subplots(figsize=(6, 3))
            keys = ["J_ADP", "J_ADP_frozen", "J_LQR", "J_NMPC"]
            vals = [own["ratios"][k] if own["ratios"][k] is not None else 0.0 for k in keys]
            ax.bar(keys, vals)
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_ylabel("cost / J*")
            ax.set_title(f"{name}: own x0")
            fig.tight_layout()
            fig.savefig(st.path(f"{name}_costs.png"), dpi=100)
            plt.close(fig)
            files.append(f"{name}_costs.png")
            sl = arrays[name]["slices"]
            if sl:
                fig, axs = plt.subplots(1, len(sl), figsize=(9, 3))
                for axx, (idx, d) in zip(np.atleast_1d(axs), sl.items()):
                    axx.plot(d["a"], d["J_star"], "o-", label="J* (NMPC)")
                    axx.plot(d["a"], d["ADP"], "s--", label="ADP critic")
                    axx.plot(d["a"], d["LQR"], ":", label="x'Px (LQR)")
                    axx.set_xlabel(f"x[{idx}] (other x = 0, theta = heading, t = 0)")
                    axx.legend(fontsize=7)
                fig.tight_layout()
                fig.savefig(st.path(f"{name}_value_slices.png"), dpi=100)
                plt.close(fig)
                files.append(f"{name}_value_slices.png")
            fig, ax = plt.subplots(figsize=(6, 3))
            for lab, r in arrays[name]["hjb"].items():
                ax.hist(np.clip(r, -5, 5), bins=40, alpha=0.6, label=lab)
            ax.set_xlabel("HJB residual / (x'Qx + u'Ru), clipped to [-5, 5]")
            ax.legend()
            fig.tight_layout()
            fig.savefig(st.path(f"{name}_hjb_residual.png"), dpi=100)
            plt.close(fig)
            files.append(f"{name}_hjb_residual.png")
            md.append("\n" + " ".join(f"![{f}]({f})" for f in files if f.startswith(name)) + "\n")
        st.write_text("compare.md", "\n".join(md) + "\n")
        clean, timing = split_timing(report)
        st.write_text("compare.json", json_text(round_floats(clean)))
        st.write_text("timing.json", json_text(timing))   # run-dependent, not committed
    return ["compare.md", "compare.json", "timing.json"] + files


def _is_timing_key(key: str) -> bool:
    return "time" in key and key.endswith("_s")


def split_timing(obj):
    """Split a report into its deterministic part and its wall-clock timings (``*time*_s`` keys)."""
    if isinstance(obj, dict):
        clean, timing = {}, {}
        for k, v in obj.items():
            if _is_timing_key(str(k)):
                timing[k] = v
                continue
            c, t = split_timing(v)
            clean[k] = c
            if t not in (None, {}, []):
                timing[k] = t
        return clean, timing
    if isinstance(obj, list):
        pairs = [split_timing(v) for v in obj]
        ts = [t for _, t in pairs]
        return [c for c, _ in pairs], (ts if any(t not in (None, {}, []) for t in ts) else None)
    return obj, None




def benchmark_problem_markdown(params, *, cfg: ScenarioConfig | None = None) -> str:
    """Markdown description of the benchmark problem (for ``derivations/benchmark_problem.md``).

    Parameters
    ----------
    params : wmr_symbolic.robot.params.WMRParams
        Nominal parameters (lambda, L).
    cfg : ScenarioConfig, optional
        Scenario for Q, R, the reference and the LQR numbers (default ``line_nominal`` with
        ``params``).

    Returns
    -------
    str
        Markdown without the artifacts header (the caller adds it).
    """
    cfg = replace(cfg or BUILTIN["line_nominal"], params=params)
    lines = ["# The benchmark problem", "",
             "Minimise (10) `J = int_0^T x'Qx + u_r'R u_r dt + x(T)'P x(T)` for system (9), "
             "`xdot = f(x, omega) + g_u(x) u_r`: the nominal plant (no slip, tau_d = 0) with the "
             "model-known disturbance part compensated exactly, `tau = u_r - Z(x)^-1 d_nominal(xp, ref)`.",
             "", "Closed prediction model: `s = (x, theta, t)`, "
             "`sdot = (f(x, omega) + g_u(x) u_r, omega, 1)`, `omega = yaw_rate(xp(s))` with `xp(s)` "
             "the exact inverse of `(xp, t) -> (error_state(xp, ref(t)), theta, t)` (two 2x2 linear "
             "solves).  The error state alone is not closed because f depends on omega and omega "
             "on the wheel speeds, which follow from x only with theta and ref(t).", "",
             f"lambda = {params.lam:g} 1/s, L = {params.L:g} m, Q = diag{cfg.controller.Q_diag}, "
             f"R = diag{cfg.controller.R_diag}.", ""]
    for name in ("line_nominal", "circle_nominal"):
        c = replace(BUILTIN[name], params=params)
        d = lqr_design(c)
        lines += [f"## LQR at x = 0, omega_ref = {d.omega_ref:.4g} rad/s ({name})", "",
                  "K = " + np.array2string(d.K, precision=4, suppress_small=True).replace("\n", " "),
                  "", "P = " + np.array2string(d.P, precision=4, suppress_small=True).replace("\n", " "),
                  "", f"Riccati residual (relative) = {d.riccati_residual_relative:.2e}", ""]
    return "\n".join(lines) + "\n"


def bench_compare(*, scenario: str = "line_nominal", steps: int = 20) -> dict:
    """Timings for ``wmr bench``: long-horizon ``J*`` and warm-started RHC steps.

    Parameters
    ----------
    scenario : str
        Built-in scenario.
    steps : int
        RHC steps timed per solver (on the prediction model itself).

    Returns
    -------
    dict
        ``J_star_horizon_s``, ``J_star_intervals``, ``J_star_build_time_s``,
        ``J_star_solve_time_s`` (target <= 1 s), ``J_star``, and per solver
        ``rhc_<solver>_step_time_median_s`` (target <= 20 ms for ipopt), ``..._max_s``,
        ``..._iterations_mean``, ``..._build_time_s`` or ``rhc_<solver>_error``.
    """
    if scenario not in BUILTIN:
        raise ConfigError(f"scenario: expected one of {', '.join(BUILTIN)}, found {scenario!r}")
    cfg = BUILTIN[scenario]
    st = CompareSettings()
    bm = benchmark_model(cfg, eps=st.eps)
    design = lqr_design(cfg)
    s0 = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    sol = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=cfg.t_final,
                            interval=st.interval, substeps=st.substeps, tol=st.tol)
    oc = sol.solve(s0)
    out = {"J_star_horizon_s": cfg.t_final, "J_star_intervals": sol.settings.intervals,
           "J_star_build_time_s": sol.build_time, "J_star_solve_time_s": oc.solve_time,
           "J_star": oc.cost, "rhc_horizon_s": st.rhc_horizon, "rhc_sample_s": st.interval}
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    N = int(round(st.rhc_horizon / st.interval))
    for solver in AVAILABLE_SOLVERS:
        key = f"rhc_{solver}"
        try:
            t0 = time.perf_counter()
            ctrl = RecedingHorizonNMPC(F=bm.F, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                                       settings=NMPCSettings(horizon=N * st.interval, intervals=N,
                                                             substeps=st.substeps, solver=solver,
                                                             tol=st.tol, sqp_convexify=(
                                                                 "regularize" if solver == "sqpmethod"
                                                                 else None)))
            out[f"{key}_build_time_s"] = time.perf_counter() - t0
            s = s0.copy()
            for _ in range(steps):
                u = ctrl.step(x=s)
                s = np.array(ctrl.ocp.interval(s, u, np.zeros(0))[0]).ravel()
        except (NumericalFailure, RuntimeError, ValueError) as exc:
            out[f"{key}_error"] = " ".join(str(exc).split())
            continue
        times = np.array([h.solve_time for h in ctrl.history])
        out[f"{key}_first_s"] = float(times[0])
        out[f"{key}_step_time_median_s"] = float(np.median(times[1:]))
        out[f"{key}_step_time_max_s"] = float(times[1:].max())
        out[f"{key}_iterations_mean"] = float(np.mean([h.iterations for h in ctrl.history[1:]]))
    return out
