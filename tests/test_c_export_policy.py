"""The policy (19) as the exported steps evaluate it: ∇V̂ = Φ_xᵀ W first, then gᵀ and R⁻¹
(engines.adp).  The same values as the matrix product of the formula to rounding, with a
fraction of the operations for the designed preset's 65-weight basis (what keeps
``wmr_designed_controller_step`` within 4 kB of Cortex-M4F code, tests/test_c_target.py)."""

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.studies import c_export


@pytest.fixture(scope="module")
def designed():
    return c_export.variant_loops({"designed": c_export.default_variants(None)["designed"]})[
        "designed"]


def _formula_order(adp):
    """u_r = -½ R⁻¹ gᵀ Φ_xᵀ W multiplied left to right (the m×N matrix R⁻¹ gᵀ Φ_xᵀ first)."""
    sysm = adp.system
    x, w = sysm.x, sysm.w
    W = ca.SX.sym("W", adp.N)
    Phi_x = ca.jacobian(adp.basis.function(x), x)
    Rinv = ca.DM(np.linalg.inv(adp.settings.R))
    u = -0.5 * ca.mtimes([Rinv, sysm.g.T, Phi_x.T, W])
    return ca.Function("formula", [x, W, w], [u], {"cse": True})


def test_policy_equals_the_formula_with_fewer_operations(designed):
    adp = designed.adp
    assert adp.N == 65
    ref = _formula_order(adp)
    pol = ca.Function("policy", adp.policy.sx_in(), adp.policy.call(adp.policy.sx_in()),
                      {"cse": True})
    # the vector products first: under 0.7 of the instructions of the matrix product (both
    # count the 70 input and 2 output instructions; measured 304 against 488)
    assert pol.n_instructions() < 0.7 * ref.n_instructions()
    rng = np.random.default_rng(11)
    n = 500
    # the verification ranges of wmr_policy (c_export.INPUT_RANGES)
    x = np.vstack([rng.uniform(-0.2, 0.2, (2, n)), rng.uniform(-2, 2, (2, n))])
    W = rng.uniform(-2, 2, (65, n))
    omega = rng.uniform(-2, 2, (1, n))
    a, b = np.array(pol.map(n)(x, W, omega)), np.array(ref.map(n)(x, W, omega))
    assert np.abs(b).max() > 1.0                         # torques to compare, not zeros
    rel = np.abs(a - b) / np.maximum(1.0, np.abs(b))
    # other sums of the same products: rounding of a cubic polynomial with 53 weights and
    # |x| up to 2, results up to ~1e3 (measured 1.2e-13)
    assert 0 < rel.max() <= 1e-12, rel.max()
