"""The benchmark problem (9)-(10) and its references: the LQR design and the optimal cost J*.

This module defines the benchmark problem and its LQR reference; its optimum ``J*`` is in
:mod:`wmr_symbolic.studies.optimal_cost`, the closed loops scored on it in
:mod:`wmr_symbolic.studies.compare`, the comparison of one scenario in
:mod:`wmr_symbolic.studies.compare_scenario`, the Markdown/JSON/plots in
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
``J*`` (:func:`wmr_symbolic.studies.optimal_cost.optimal_cost`) is the optimum of (10) over
piecewise-constant ``u_r`` (intervals ``h``), solved by IPOPT with multiple shooting; the
doubling check ``J*(2T)`` and the discretisation gap ``J*(h) - J*(h/2)`` bound its errors.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure, WMRTypeError
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.integrate import rk4_step
from wmr_symbolic.engines.lqr import dynamics_function, linearize, lqr
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["BenchmarkModel", "benchmark_model", "reference_yaw_rate", "LQRDesign", "lqr_design",
           "singularity_bound", "heading_guess", "problem_key", "lqr_rollout_function",
           "lqr_guess"]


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

    def to_json(self) -> dict:
        """The ``lqr`` entry of ``compare.json``: ``omega_ref``, ``K``, ``P``, ``weights`` and
        the Riccati residuals (no policy)."""
        return {"omega_ref": self.omega_ref, "K": self.K.tolist(), "P": self.P.tolist(),
                "weights": self.weights.tolist(), "riccati_residual": self.riccati_residual,
                "riccati_residual_relative": self.riccati_residual_relative}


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
# the initial guess, the singular set, the problem key
# ---------------------------------------------------------------------------------------------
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
        x, _ = rk4_step(lambda xx: bm.F(xx, u), x, dt)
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
