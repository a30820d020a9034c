"""Example 6: a critic that learns, checked against a value function known in closed form.

The same nonlinear benchmark as ``adp_other_system.py`` (Vamvoudakis & Lewis, Automatica 46,
2010),

    x1_dot = -x1 + x2
    x2_dot = -0.5 x1 - 0.5 x2 (1 - (cos(2 x1) + 2)^2) + (cos(2 x1) + 2) u,

with Q = I, R = 1 and the exact optimal value V*(x) = 0.5 x1^2 + x2^2, i.e. the ideal weights
W* = (0.5, 0, 1) of the quadratic basis (x1^2, x1 x2, x2^2).

Two critics start at W0 = (1, 0, 1) and run for 10 s of simulated time without any probing:

* the paper's law (18) alone (alpha1 = 20, alpha2 = 0): it only sees the Bellman error along the
  one trajectory, which settles at the origin within seconds, so the critic stops learning;
* the same law plus model-based Bellman-error extrapolation with the normalised Gauss-Newton
  gain (the engine's defaults: 40 seeded points in mirror pairs in the unit box, rate 2 1/s):
  the Bellman error is evaluated at those states too, from the model's f and g and the current
  policy, so the critic keeps learning after the state has settled.

The script prints, for each, the weights at 10 s, their relative error to W* and the first time
after which the error stays below 0.1 %, and the excitation diagnostics that explain the
difference.

Run: ``python examples/adp_exact_value.py``
"""

import casadi as ca
import numpy as np

from wmr_symbolic.engines.adp import OnlineADP
from wmr_symbolic.engines.adp_settings import ADPSettings
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.excitation import excitation_diagnostics
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings
from wmr_symbolic.engines.basis import quadratic_basis

W_STAR = np.array([0.5, 0.0, 1.0])
W0 = np.array([1.0, 0.0, 1.0])
X0 = np.array([1.0, -1.0])
T_FINAL, DT = 10.0, 0.01


def make_adp(extrapolation: ExtrapolationSettings | None) -> OnlineADP:
    """The benchmark system with law (18) (alpha1 = 20, alpha2 = 0) and optional extrapolation."""
    x = ca.SX.sym("x", 2)
    c = ca.cos(2 * x[0]) + 2
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    g = ca.vertcat(0, c)
    settings = ADPSettings(Q=np.eye(2), R=np.eye(1), alpha1=20.0, alpha2=0.0,
                           extrapolation=extrapolation)
    return OnlineADP(system=ControlAffineSystem(x=x, f=f, g=g), basis=quadratic_basis(2),
                     settings=settings)


def time_to_stay_below(t, err, level) -> float | None:
    """First sample time after which ``err`` stays below ``level`` (None if it does not)."""
    above = np.nonzero(err >= level)[0]
    if above.size == 0:
        return float(t[0])
    return None if above[-1] + 1 >= t.size else float(t[above[-1] + 1])


def main() -> None:
    for label, ext in (("paper's law (18) alone", None),
                       ("(18) + extrapolation, Gauss-Newton", ExtrapolationSettings())):
        adp = make_adp(ext)
        sim = adp.simulate(x0=X0, W0=W0, t_final=T_FINAL, dt=DT).raise_for_status()
        diag = excitation_diagnostics(adp, t=sim.t, x=sim.x, W=sim.W, W_ref=W_STAR)
        err = diag.weight_error
        t01 = time_to_stay_below(sim.t, err, 1e-3)
        print(f"== {label}")
        print("   W(10 s):", np.array2string(sim.W[-1], precision=6))
        print(f"   relative weight error at 10 s: {err[-1]:.3e}")
        print("   stays within 0.1 % from t =", "never" if t01 is None else f"{t01:.2f} s")
        i1 = int(round(1.0 / DT))
        print(f"   lambda_min of the trajectory information at 1 s and 10 s: "
              f"{diag.trajectory_min_eig[i1]:.3e}, {diag.trajectory_min_eig[-1]:.3e}")
        if diag.extrapolation_min_eig is not None:
            print(f"   lambda_min over the extrapolation states, smallest over the run: "
                  f"{diag.extrapolation_min_eig.min():.3e}")
    print("exact W*:", W_STAR)


if __name__ == "__main__":
    main()
