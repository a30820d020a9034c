"""Symbolic verification of the derivation: identities reduced to zero (sympy)."""

import sympy as sp

from wmr_symbolic.robot import derivation as D


def _zero(expr):
    return D.reduces_to_zero(expr)


def test_mass_matrix_closed_form(derivation):
    # model-facts: m = m_G + 2 m_w, I = I_G + m_G a^2 + 2 m_w b^2 + 2 I_D
    m = D.m_G + 2 * D.m_w
    inertia = D.I_G + D.m_G * D.a ** 2 + 2 * D.m_w * D.b ** 2 + 2 * D.I_D
    m11 = D.I_w + D.r ** 2 * (m * D.b ** 2 + inertia) / (4 * D.b ** 2)
    m12 = D.r ** 2 * (m * D.b ** 2 - inertia) / (4 * D.b ** 2)
    expected = sp.Matrix([[m11, m12], [m12, m11]])
    assert all(_zero(e) for e in derivation.M - expected)


def test_mass_matrix_table1_numbers(derivation):
    table1 = {D.m_G: 30, D.m_w: 1, D.I_G: sp.Rational(15625, 1000), D.I_w: sp.Rational(1, 10),
              D.I_D: sp.Rational(25, 10000), D.a: sp.Rational(3, 10), D.b: sp.Rational(3, 4),
              D.r: sp.Rational(15, 100)}
    Mnum = derivation.M.subs(table1)
    assert Mnum == sp.Matrix([[sp.Rational(47455, 100000), sp.Rational(-1455, 100000)],
                              [sp.Rational(-1455, 100000), sp.Rational(47455, 100000)]])


def test_coriolis_form_and_skew(derivation):
    c = D.r ** 2 * D.m_G * D.a * D.omega / (2 * D.b)
    assert _zero(derivation.B - c * sp.Matrix([[0, 1], [-1, 0]]))
    assert _zero(derivation.B + derivation.B.T)
    # the μ̇ coupling the paper's (2) omits: size m_G a ω (times r/(2b))
    cmu = D.r * D.m_G * D.a * D.omega / (2 * D.b)
    assert _zero(derivation.B_mu - cmu * sp.Matrix([[0, 1], [-1, 0]]))


def test_energy_balance_no_slip(derivation):
    """With no slip and τ_d = 0, d/dt T − τᵀv reduces to zero."""
    noslip = {s: 0 for s in list(D.slip_rate) + list(D.slip_acc) + list(D.tau_d)}
    om = derivation.omega_kin.subs(noslip)
    T = derivation.T_kin.subs(noslip).subs(D.omega, om)
    vdot = derivation.M.inv() * (D.tau - derivation.B.subs(D.omega, om) * D.v)
    dTdt = (sp.Matrix([T]).jacobian(D.v) * vdot)[0] + sp.diff(T, D.theta) * om
    assert _zero(dTdt - (D.tau.T * D.v)[0])


def test_newton_euler_agrees_with_lagrange(derivation):
    from wmr_symbolic.robot.newton_euler import torques
    tau_lag = (derivation.eom_residual + D.tau).subs(D.omega, derivation.omega_kin)
    assert _zero(tau_lag - torques())


def test_det_kappa_closed_form(derivation):
    assert _zero(derivation.det_kappa + D.r ** 2 * (D.e_p1 + D.L) / (2 * D.b))
    # literal mode L = 0: singular exactly on the reference e_p1 = 0
    assert derivation.det_kappa.subs({D.L: 0, D.e_p1: 0}) == 0


def test_g_d_equals_g_u_Z_inverse(derivation):
    assert _zero(derivation.g_u * derivation.Z.inv() - derivation.g_d)


def test_inertia_coefficients_constant(derivation):
    state = {D.theta, D.omega, *D.v, *D.slip_rate, *D.e_p}
    for name in ("M", "Q", "G"):
        assert not (getattr(derivation, name).free_symbols & state), name


def test_reduces_to_zero_is_not_vacuous():
    """The zero test must reject a non-identity (guards against a test that cannot fail)."""
    assert not _zero(sp.sin(D.theta) ** 2 - sp.cos(D.theta) ** 2)
    assert _zero(sp.sin(D.theta) ** 2 + sp.cos(D.theta) ** 2 - 1)
    assert not _zero(D.r ** 2 / (2 * D.b) - D.r / 2)
