"""Example 3: the generic online ADP engine on a system that is not the WMR.

The engine (:mod:`wmr_symbolic.engines.adp`) takes any control-affine system
``x_dot = f(x) + g(x) u`` as CasADi expressions, a critic basis and the settings of the update
law (18).  Here: the nonlinear benchmark of Vamvoudakis & Lewis (Automatica 46, 2010),

    x1_dot = -x1 + x2
    x2_dot = -0.5 x1 - 0.5 x2 (1 - (cos(2 x1) + 2)^2) + (cos(2 x1) + 2) u,

with Q = I, R = 1, whose optimal value is known in closed form, V*(x) = 0.5 x1^2 + x2^2: with
the quadratic basis (x1^2, x1 x2, x2^2) the ideal critic weights are W* = (0.5, 0, 1).  The
critic starts at W0 = (1, 0, 1) (stabilizing) and learns from a probing signal (persistence of
excitation), with alpha1 = 20 and alpha2 = 0 instead of the paper's 0.25 / 0.01 (see
tests/test_adp_linear.py for why the paper's gains converge in minutes, not seconds).

Run: ``python examples/adp_other_system.py``
"""

import casadi as ca
import numpy as np

from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.adp_settings import ADPSettings
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.basis import quadratic_basis

W_STAR = np.array([0.5, 0.0, 1.0])


def make_adp() -> OnlineADP:
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    g = ca.vertcat(0, c)
    settings = ADPSettings(Q=np.eye(2), R=np.eye(1), alpha1=20.0, alpha2=0.0,
                           probe_amplitude=1.0, probe_frequencies=(1.0, 2.3, 3.7, 5.1),
                           probe_t_end=40.0)
    return OnlineADP(system=ControlAffineSystem(x=x, f=f, g=g), basis=quadratic_basis(2),
                     settings=settings)


def main() -> None:
    adp = make_adp()
    sim = adp.simulate(x0=[1.0, -1.0], W0=[1.0, 0.0, 1.0], t_final=60.0, dt=0.01)
    sim.raise_for_status()
    W = sim.W[-1]
    err = np.linalg.norm(W - W_STAR) / np.linalg.norm(W_STAR)
    print("basis:         ", adp.basis.labels)
    print("learned W(60 s):", np.array2string(W, precision=4))
    print("exact W*:      ", W_STAR)
    print(f"relative weight error: {err:.2e}")
    # the HJB residual of the exact weights is zero: V* solves the HJB equation of this system
    xs = np.random.default_rng(0).uniform(-1, 1, (5, 2))
    print("max |HJB residual| at W*:",
          f"{max(abs(float(adp.hjb_residual(xv, W_STAR, []))) for xv in xs):.1e}")


if __name__ == "__main__":
    main()
