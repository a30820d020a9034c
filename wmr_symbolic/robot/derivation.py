"""Symbolic derivation of the WMR model (1)–(7) with sympy: the one source of truth.

Everything here is derived from the kinetic energy and the slip kinematics; no matrix of the
paper is typed in.  :func:`derive` returns a :class:`Derivation`, a plain container of sympy
symbols and expressions.  :mod:`wmr_symbolic.robot.model` converts it to named CasADi functions.

Conventions (also written to ``derivations/wmr_model.md``)
----------------------------------------------------------
* World frame (X, Y); heading unit vector e = (cos θ, sin θ), lateral unit vector
  n = (−sin θ, cos θ) pointing to the robot's left.
* M is the axle midpoint, G = M + a e the centre of mass of the platform; the right wheel centre
  is M − b n, the left one M + b n.
* Longitudinal slip μ_R, μ_L [m] is the distance the wheel centre has moved along e *beyond* pure
  rolling: the forward speed of a wheel centre is r φ̇ + μ̇ (μ̇ > 0: skid, μ̇ < 0: spin).
  Lateral slip δ [m] is the displacement of M along n.  Hence
  β = r(φ̇_R+φ̇_L)/2 + (μ̇_R+μ̇_L)/2 and ω = θ̇ = r(φ̇_R−φ̇_L)/(2b) + (μ̇_R−μ̇_L)/(2b).
* Slips are prescribed motions; the ground forces that enforce the three velocity constraints do
  no work on the virtual displacements δq = S δφ (d'Alembert), so the equations of motion are
  Sᵀ(Lagrange operator) = τ − τ_d.
* The velocity-dependent terms are all of the form ω · (linear in v, μ̇, δ̇); where ω appears
  squared, one factor is expressed by the kinematics ω = ω(v, μ̇).  This is the convention that
  yields the paper's B v with B ∝ ω and C δ̇ with C ∝ ω, and makes the μ̇ coupling B_μ μ̇ explicit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

# ---------------------------------------------------------------------------------------------
# symbols
# ---------------------------------------------------------------------------------------------
m_G, m_w, I_G, I_w, I_D, a, b, r = sp.symbols("m_G m_w I_G I_w I_D a b r", positive=True)
lam = sp.Symbol("lambda", positive=True)
L = sp.Symbol("L", nonnegative=True)
PARAMS = (m_G, m_w, I_G, I_w, I_D, a, b, r, lam, L)  # same order as params.PARAM_NAMES

# configuration and its rates
x_M, y_M, theta, phi_R, phi_L = sp.symbols("x_M y_M theta phi_R phi_L", real=True)
omega = sp.Symbol("omega", real=True)  # θ̇, the yaw rate
dphi_R, dphi_L = sp.symbols(r"\dot{\phi}_R \dot{\phi}_L", real=True)
ddphi_R, ddphi_L = sp.symbols(r"\ddot{\phi}_R \ddot{\phi}_L", real=True)
# slips: rates and accelerations (positions never appear)
dmu_R, dmu_L, ddelta = sp.symbols(r"\dot{\mu}_R \dot{\mu}_L \dot{\delta}", real=True)
ddmu_R, ddmu_L, dddelta = sp.symbols(r"\ddot{\mu}_R \ddot{\mu}_L \ddot{\delta}", real=True)
tau_R, tau_L, tau_dR, tau_dL = sp.symbols("tau_R tau_L tau_dR tau_dL", real=True)
# reference point T and its derivatives
x_T, y_T, dx_T, dy_T, ddx_T, ddy_T = sp.symbols(r"x_T y_T \dot{x}_T \dot{y}_T \ddot{x}_T \ddot{y}_T",
                                                   real=True)
e_p1, e_p2 = sp.symbols("e_p1 e_p2", real=True)
x2_1, x2_2 = sp.symbols("x_21 x_22", real=True)

v = sp.Matrix([dphi_R, dphi_L])
dv = sp.Matrix([ddphi_R, ddphi_L])
dmu = sp.Matrix([dmu_R, dmu_L])
ddmu = sp.Matrix([ddmu_R, ddmu_L])
tau = sp.Matrix([tau_R, tau_L])
tau_d = sp.Matrix([tau_dR, tau_dL])
e_p = sp.Matrix([e_p1, e_p2])
ref = sp.Matrix([x_T, y_T, dx_T, dy_T, ddx_T, ddy_T])
slip_rate = sp.Matrix([dmu_R, dmu_L, ddelta])
slip_acc = sp.Matrix([ddmu_R, ddmu_L, dddelta])
x_err = sp.Matrix([e_p1, e_p2, x2_1, x2_2])


def _simp(expr):
    """Canonical form used for every derived quantity: expand, cancel, pull out common factors.

    (Deterministic and much cheaper than ``sympy.simplify``; the entries here are rational in the
    parameters and polynomial in sin θ, cos θ, so this is a normal form.)
    """
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(_simp)
    return sp.factor_terms(sp.cancel(sp.expand(expr)))


def trig_normal(expr):
    """Normal form of an expression polynomial in sin θ, cos θ: sin²θ -> 1 − cos²θ, expanded.

    Replaces ``sympy.simplify`` where only sin² + cos² = 1 is needed: deterministic and fast
    (``simplify``'s run time depends on the hash seed and can explode).
    """
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(trig_normal)
    s = sp.sin(theta)

    def rule(e):
        return (1 - sp.cos(theta) ** 2) ** (e.exp // 2) * s ** (e.exp % 2)

    e = sp.expand(expr)
    e = e.replace(lambda a: a.is_Pow and a.base == s and a.exp.is_Integer and a.exp >= 2, rule)
    return sp.expand(e)


def reduces_to_zero(expr) -> bool:
    """True if ``expr`` (scalar or matrix) reduces to exactly 0 by :func:`trig_normal` + cancel.

    A deterministic proof of an identity (rational in the parameters, polynomial in sin θ and
    cos θ): the normal form of a zero expression is the literal 0.
    """
    if isinstance(expr, sp.MatrixBase):
        return all(reduces_to_zero(e) for e in expr)
    return sp.cancel(trig_normal(sp.together(sp.expand(expr)))) == 0


@dataclass(frozen=True)
class Derivation:
    """Container of the derived sympy quantities (see module docstring for conventions).

    Attributes (sympy expressions / matrices)
    -----------------------------------------
    T_kin : kinetic energy in generalized velocities (q̇ symbols ``qdot``).
    beta, omega_kin : forward speed of M and yaw rate from (1), in v and μ̇.
    pose_rate : (ẋ_M, ẏ_M, θ̇) of (1), 3×1.
    S : 5×2 map v ↦ q̇ (no-slip part), used for the projection.
    M : 2×2 inertia matrix of (2).  Q : 2×2 coefficient of μ̈.  G : 2×1 coefficient of δ̈.
    B : 2×2 with B v the Coriolis term (∝ ω).  C : 2×1 with C δ̇ (∝ ω).
    B_mu : 2×2 with B_mu μ̇ the Coriolis coupling on μ̇ that the paper's (2) omits (∝ ω).
    eom_residual : M v̇ + B v + B_mu μ̇ + Q μ̈ + C δ̇ + G δ̈ + τ_d − τ (with ω free), 2×1.
    e_p_expr : error (3) of the tracked point in terms of pose and reference, 2×1.
    kappa, xi1 : (4) ė_p = κ v + ξ1; functions of e_p, θ, slip rates and the reference.
    kappa_dot, xi1_dot, xi2, xi3, E1, E, Z, d : of (5)–(6).
    f, g_u, g_d : of (7), with x = (e_p, x2).
    v_of_x : v expressed by the error state, v = κ⁻¹(x2 − λ e_p − ξ1).
    """

    T_kin: sp.Expr
    qdot: sp.Matrix
    beta: sp.Expr
    omega_kin: sp.Expr
    pose_rate: sp.Matrix
    S: sp.Matrix
    M: sp.Matrix
    Q: sp.Matrix
    G: sp.Matrix
    B: sp.Matrix
    C: sp.Matrix
    B_mu: sp.Matrix
    eom_residual: sp.Matrix
    e_p_expr: sp.Matrix
    kappa: sp.Matrix
    det_kappa: sp.Expr
    xi1: sp.Matrix
    kappa_dot: sp.Matrix
    xi1_dot: sp.Matrix
    xi2: sp.Matrix
    xi3: sp.Matrix
    E1: sp.Matrix
    E: sp.Matrix
    Z: sp.Matrix
    d: sp.Matrix
    f: sp.Matrix
    g_u: sp.Matrix
    g_d: sp.Matrix
    v_of_x: sp.Matrix


def kinetic_energy(qdot):
    """Kinetic energy of platform + two wheels for generalized velocities ``qdot``.

    ``qdot`` = (ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L).  Platform: mass m_G at G = M + a e, inertia I_G about
    G.  Each wheel: mass m_w at its centre M ∓ b n, spin inertia I_w, inertia I_D about a
    diameter (vertical axis, turning with θ̇).
    """
    xd, yd, thd, phRd, phLd = qdot
    e = sp.Matrix([sp.cos(theta), sp.sin(theta)])
    n = sp.Matrix([-sp.sin(theta), sp.cos(theta)])
    vM = sp.Matrix([xd, yd])
    # d/dt of e is θ̇ n and of n is −θ̇ e
    vG = vM + a * thd * n
    vR = vM + b * thd * e      # right wheel at M − b n
    vL = vM - b * thd * e      # left wheel at M + b n
    T = (sp.Rational(1, 2) * m_G * vG.dot(vG) + sp.Rational(1, 2) * I_G * thd ** 2
         + sp.Rational(1, 2) * m_w * (vR.dot(vR) + vL.dot(vL))
         + sp.Rational(1, 2) * I_w * (phRd ** 2 + phLd ** 2) + I_D * thd ** 2)
    return sp.expand(T)


def _kinematics():
    beta = r * (dphi_R + dphi_L) / 2 + (dmu_R + dmu_L) / 2
    omega_kin = r * (dphi_R - dphi_L) / (2 * b) + (dmu_R - dmu_L) / (2 * b)
    return beta, omega_kin


def _lagrange_dynamics():
    """Projected Lagrange equations, split into M, Q, G, B, C, B_mu."""
    q = sp.Matrix([x_M, y_M, theta, phi_R, phi_L])
    qd = sp.Matrix(sp.symbols("qd0:5", real=True))
    qdd = sp.Matrix(sp.symbols("qdd0:5", real=True))
    T = kinetic_energy(qd)
    # Lagrange operator d/dt(∂T/∂q̇) − ∂T/∂q with q̇, q̈ as symbols (chain rule in time)
    lag = sp.zeros(5, 1)
    for i in range(5):
        p_i = sp.diff(T, qd[i])
        dt_p = sum(sp.diff(p_i, q[j]) * qd[j] + sp.diff(p_i, qd[j]) * qdd[j] for j in range(5))
        lag[i] = dt_p - sp.diff(T, q[i])
    beta, omega_kin = _kinematics()
    c, s = sp.cos(theta), sp.sin(theta)
    # q̇ with slip; θ̇ is kept as the symbol ω (see module docstring)
    qd_val = [beta * c - ddelta * s, beta * s + ddelta * c, omega, dphi_R, dphi_L]
    dbeta = r * (ddphi_R + ddphi_L) / 2 + (ddmu_R + ddmu_L) / 2
    domega = r * (ddphi_R - ddphi_L) / (2 * b) + (ddmu_R - ddmu_L) / (2 * b)
    qdd_val = [dbeta * c - beta * s * omega - dddelta * s - ddelta * c * omega,
               dbeta * s + beta * c * omega + dddelta * c - ddelta * s * omega,
               domega, ddphi_R, ddphi_L]
    subs = dict(zip(list(qd) + list(qdd), qd_val + qdd_val))
    lag = lag.subs(subs)
    # projection onto the virtual displacements δq = S δφ
    S = sp.Matrix([[r * c / 2, r * c / 2], [r * s / 2, r * s / 2], [r / (2 * b), -r / (2 * b)],
                   [1, 0], [0, 1]])
    proj = trig_normal(S.T * lag)
    accel = list(dv) + list(ddmu) + [dddelta]
    Mm = proj.jacobian(dv).applyfunc(_simp)
    Qm = proj.jacobian(ddmu).applyfunc(_simp)
    Gm = proj.jacobian(sp.Matrix([dddelta])).applyfunc(_simp)
    N = (proj - proj.jacobian(sp.Matrix(accel)) * sp.Matrix(accel)).applyfunc(sp.expand)
    # every velocity term carries ω; replace ω² by ω·ω(v, μ̇)
    N = N.applyfunc(lambda e: sp.expand(sp.Poly(e, omega).as_expr().subs(omega ** 2, omega * omega_kin)))
    Bm = N.jacobian(v).applyfunc(_simp)
    Bmu = N.jacobian(dmu).applyfunc(_simp)
    Cm = N.jacobian(sp.Matrix([ddelta])).applyfunc(_simp)
    rest = trig_normal(N - Bm * v - Bmu * dmu - Cm * ddelta).applyfunc(sp.cancel)
    if rest != sp.zeros(2, 1):  # pragma: no cover - a derivation bug, not user input
        raise RuntimeError(f"velocity terms not linear in (v, mu_dot, delta_dot): {rest}")
    for mat in (Mm, Qm, Gm):
        if any(sym in mat.free_symbols for sym in (theta, omega) + tuple(v) + tuple(dmu)):
            raise RuntimeError("inertia-type coefficient depends on the state")  # pragma: no cover
    T_kin = kinetic_energy(sp.Matrix(qd_val))
    residual = Mm * dv + Bm * v + Bmu * dmu + Qm * ddmu + Cm * ddelta + Gm * dddelta + tau_d - tau
    return T_kin, sp.Matrix(qd_val), S, Mm, Qm, Gm, Bm, Cm, Bmu, residual


def _error_model(Mm, Qm, Gm, Bm, Cm, Bmu):
    beta, omega_kin = _kinematics()
    c, s = sp.cos(theta), sp.sin(theta)
    H = sp.Matrix([[c, s], [-s, c]])
    P = sp.Matrix([x_M + L * c, y_M + L * s])
    e_p_expr = H * (sp.Matrix([x_T, y_T]) - P)
    # time derivative of e_p from the pose rates (1) and the reference rates
    pose_rate = sp.Matrix([beta * c - ddelta * s, beta * s + ddelta * c, omega_kin])
    d_e = (e_p_expr.jacobian(sp.Matrix([x_M, y_M, theta])) * pose_rate
           + e_p_expr.jacobian(sp.Matrix([x_T, y_T])) * sp.Matrix([dx_T, dy_T]))
    # express in e_p (eliminate x_M, y_M): x_T − x_P = Hᵀ e_p
    world_err = H.T * e_p
    d_e = d_e.subs({x_M: x_T - L * c - world_err[0], y_M: y_T - L * s - world_err[1]})
    d_e = trig_normal(d_e)
    kappa = d_e.jacobian(v).applyfunc(_simp)
    xi1 = (d_e - kappa * v).applyfunc(_simp)
    det_kappa = sp.factor(sp.cancel(trig_normal(kappa.det())))
    # time derivatives along the motion: chain rule over every time-varying symbol
    rates = {e_p1: d_e[0], e_p2: d_e[1], theta: omega_kin,
             dmu_R: ddmu_R, dmu_L: ddmu_L, ddelta: dddelta,
             dx_T: ddx_T, dy_T: ddy_T, x_T: dx_T, y_T: dy_T}

    def ddt(mat):
        return mat.applyfunc(lambda e: sum(sp.diff(e, k) * rv for k, rv in rates.items()))

    kappa_dot = ddt(kappa).applyfunc(_simp)
    xi1_dot = ddt(xi1).applyfunc(_simp)
    Minv = _simp(Mm.inv())
    # ξ2 collects everything of v̇ except M⁻¹τ − M⁻¹B v, including the μ̇ coupling
    xi2 = (-Minv * (Qm * ddmu + Cm * sp.Matrix([ddelta]) + Gm * sp.Matrix([dddelta]) + tau_d
                    + Bmu * dmu)).applyfunc(_simp)
    xi3 = kappa * xi2 + kappa_dot * v + xi1_dot + lam * kappa * v + lam * xi1
    E1 = (-kappa * Minv * Bm).applyfunc(_simp)
    kinv = _simp(kappa.inv())
    E = (E1 * kinv).applyfunc(_simp)
    Z = (kappa * Minv).applyfunc(_simp)
    d = xi3 - E1 * kinv * xi1
    x1 = sp.Matrix(x_err[:2])
    x2 = sp.Matrix(x_err[2:])
    f = sp.Matrix.vstack(x2 - lam * x1, E * x2 - E * lam * x1).applyfunc(sp.expand)
    g_u = sp.Matrix.vstack(sp.zeros(2, 2), Z)
    g_d = sp.Matrix.vstack(sp.zeros(2, 2), sp.eye(2))
    # e_p symbols in κ etc. are the error state's x1
    v_of_x = _simp(kinv * (x2 - lam * x1 - xi1))
    return (e_p_expr, pose_rate, kappa, det_kappa, xi1, kappa_dot, xi1_dot, xi2, xi3, E1, E, Z,
            d, f, g_u, g_d, v_of_x)


@lru_cache(maxsize=1)
def derive() -> Derivation:
    """Run the whole derivation (a few seconds; cached)."""
    T_kin, qdot, S, Mm, Qm, Gm, Bm, Cm, Bmu, residual = _lagrange_dynamics()
    beta, omega_kin = _kinematics()
    (e_p_expr, pose_rate, kappa, det_kappa, xi1, kappa_dot, xi1_dot, xi2, xi3, E1, E, Z, d, f,
     g_u, g_d, v_of_x) = _error_model(Mm, Qm, Gm, Bm, Cm, Bmu)
    return Derivation(T_kin=T_kin, qdot=qdot, beta=beta, omega_kin=omega_kin, pose_rate=pose_rate,
                      S=S, M=Mm, Q=Qm, G=Gm, B=Bm, C=Cm, B_mu=Bmu, eom_residual=residual,
                      e_p_expr=e_p_expr, kappa=kappa, det_kappa=det_kappa, xi1=xi1,
                      kappa_dot=kappa_dot, xi1_dot=xi1_dot, xi2=xi2, xi3=xi3, E1=E1, E=E, Z=Z,
                      d=d, f=f, g_u=g_u, g_d=g_d, v_of_x=v_of_x)
