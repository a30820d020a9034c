"""Example 1: derive the robot model and print M and kappa.

The sympy derivation (:mod:`wmr_symbolic.robot.derivation`) is the single source of truth;
:func:`~wmr_symbolic.robot.model.build_model` turns it into named CasADi functions whose last
input is always the parameter vector ``p`` (Table 1 of the paper, ``WMRParams``).

Run: ``python examples/derive_model.py``
"""

import sympy as sp

from wmr_symbolic.robot.model import build_model, numeric
from wmr_symbolic.robot.params import WMRParams


def main() -> None:
    model = build_model()                  # sympy derivation -> casadi.Functions
    d = model.derivation                   # the sympy expressions themselves

    print("M (inertia matrix of (2)), symbolic:")
    for (i, j), entry in sorted(d.M.todok().items()):
        print(f"  M[{i},{j}] = {sp.factor(entry)}")
    print("det kappa, symbolic:", sp.factor(d.det_kappa))

    params = WMRParams()                   # Table 1, lam = 1 1/s, L = a
    p = params.vector()
    print("\nM with Table 1 [kg m^2]:")
    print(numeric(model.M, p=p))
    print("kappa at e_p = 0, e_p_dot + lam e_p = 0 [m/rad]:")
    print(numeric(model.kappa, x=[0.0, 0.0, 0.0, 0.0], p=p))
    print("kappa at e_p1 = -L (the singular set, det kappa = 0):")
    print(numeric(model.kappa, x=[-params.L, 0.0, 0.0, 0.0], p=p))


if __name__ == "__main__":
    main()
