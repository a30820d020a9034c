"""An independent Newton–Euler derivation of the same robot, used to check the Lagrange one.

Nothing here reuses :mod:`wmr_symbolic.robot.derivation`'s projection or its ω-convention: positions of
the bodies are written as functions of time, differentiated by sympy, and the balance of linear
momentum along the heading and of angular momentum about the vertical give the two equations
for the wheel torques, after the ground forces are eliminated with the wheels' spin equations.
Only the symbols (and the slip kinematics (1), which define the problem) are shared.
"""

from __future__ import annotations

from functools import lru_cache

import sympy as sp

from wmr_symbolic.robot import derivation as D


@lru_cache(maxsize=1)
def torques() -> sp.Matrix:
    """Wheel torques τ = (τ_R, τ_L) required for given v̇, slip accelerations and velocities.

    Returns a 2×1 sympy matrix in the symbols of :mod:`wmr_symbolic.robot.derivation` (v, v̇, slip
    rates/accelerations, τ_d, θ and the parameters), with θ̇ given by the kinematics (1).
    """
    t = sp.Symbol("t", real=True)
    xM, yM, th = (sp.Function(n, real=True)(t) for n in ("xM", "yM", "th"))
    e = sp.Matrix([sp.cos(th), sp.sin(th)])
    n = sp.Matrix([-sp.sin(th), sp.cos(th)])
    M = sp.Matrix([xM, yM])
    bodies = [(D.m_G, M + D.a * e), (D.m_w, M - D.b * n), (D.m_w, M + D.b * n)]
    vel = [(m, pos, pos.diff(t)) for m, pos in bodies]
    P = sum((m * vv for m, _, vv in vel), sp.zeros(2, 1))
    cross = lambda u, w: u[0] * w[1] - u[1] * w[0]  # noqa: E731 - planar cross product (z)
    H_O = sum(m * cross(pos, vv) for m, pos, vv in vel) + (D.I_G + 2 * D.I_D) * th.diff(t)
    dP = P.diff(t)
    eq_forward = dP.dot(e)                         # = F_R + F_L
    eq_yaw = H_O.diff(t) - cross(M, dP)            # = b (F_R − F_L)
    # kinematics (1): replace time derivatives, highest order first
    beta, om = D._kinematics()
    dbeta = D.r * (D.ddphi_R + D.ddphi_L) / 2 + (D.ddmu_R + D.ddmu_L) / 2
    dom = D.r * (D.ddphi_R - D.ddphi_L) / (2 * D.b) + (D.ddmu_R - D.ddmu_L) / (2 * D.b)
    c, s = sp.cos(D.theta), sp.sin(D.theta)
    xd = beta * c - D.ddelta * s
    yd = beta * s + D.ddelta * c
    xdd = dbeta * c - beta * s * om - D.dddelta * s - D.ddelta * c * om
    ydd = dbeta * s + beta * c * om + D.dddelta * c - D.ddelta * s * om
    rep = [(th.diff(t, 2), dom), (xM.diff(t, 2), xdd), (yM.diff(t, 2), ydd),
           (th.diff(t), om), (xM.diff(t), xd), (yM.diff(t), yd),
           (th, D.theta), (xM, D.x_M), (yM, D.y_M)]
    for old, new in rep:
        eq_forward = eq_forward.subs(old, new)
        eq_yaw = eq_yaw.subs(old, new)
    # ground forces from the spin equations I_w φ̈ = τ − τ_d − r F
    F_R = (D.tau_R - D.tau_dR - D.I_w * D.ddphi_R) / D.r
    F_L = (D.tau_L - D.tau_dL - D.I_w * D.ddphi_L) / D.r
    sol = sp.solve([sp.Eq(F_R + F_L, eq_forward), sp.Eq(D.b * (F_R - F_L), eq_yaw)],
                   [D.tau_R, D.tau_L], dict=True)[0]
    return D.trig_normal(sp.Matrix([sp.cancel(sol[D.tau_R]), sp.cancel(sol[D.tau_L])]))
