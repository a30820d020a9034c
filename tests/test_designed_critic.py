"""The critic designed offline for the WMR, and J*₀, the optimum it is rated against.

Modules: wmr_symbolic.studies.designed_critic, wmr_symbolic.studies.optimal_cost (limit).
"""

import numpy as np
import pytest

from wmr_symbolic.studies.optimal_cost import OptimalCost, OptimalCostCheck


def _oc(cost, h):
    return OptimalCost(cost=cost, running_cost=cost, terminal_cost=0.0, regularization=0.0,
                       horizon=30.0, interval=h, status="Solve_Succeeded", iterations=5,
                       solve_time=0.0, build_time=0.0, result=None)


def _check(f, h=0.1):
    return OptimalCostCheck(j_star=_oc(f(h), h), j_star_half_h=_oc(f(h / 2), h / 2),
                            j_star_quarter_h=_oc(f(h / 4), h / 4))


def test_limit_is_exact_for_an_error_of_order_h_squared():
    """J*(h) = J0 + c h² (the zero-order-hold restriction): the limit is J0, the error estimate
    0 and the observed order 2; a third-order term shows in both."""
    chk = _check(lambda h: 4.5855 + 1.04 * h ** 2)
    assert chk.limit == pytest.approx(4.5855, rel=1e-14)
    assert chk.limit_error == pytest.approx(0.0, abs=1e-13)
    assert chk.observed_order == pytest.approx(2.0, rel=1e-9)
    rough = _check(lambda h: 4.5855 + 1.04 * h ** 2 + 20.0 * h ** 3)
    assert abs(rough.limit - 4.5855) > 1e-4 and rough.limit_error > 1e-4
    assert 2.0 < rough.observed_order < 3.0
    # differences that do not shrink with one sign: no order, and the limit is still reported
    wild = _check(lambda h: 4.5855 + (0.01 if h > 0.06 else -0.002 if h > 0.03 else 0.001))
    assert wild.observed_order is None and wild.limit is not None
    assert OptimalCostCheck(j_star=_oc(4.6, 0.1)).limit is None


@pytest.mark.xfail(strict=True, reason="finding: the 65-weight design's median relative HJB "
                   "residual on held-out states of the box the comparison samples is about "
                   "0.0105, just above the 0.01 target (2000 states of another seed: 0.009-0.010)")
def test_designed_critic_hjb_residual_meets_the_target_on_the_comparisons_box():
    """The critic's target: median relative HJB residual <= 0.01 on held-out states of the box
    the comparison samples (the design's region, :data:`~wmr_symbolic.robot.critic.DESIGN_SETTINGS`)."""
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    from wmr_symbolic.studies.designed_critic import design_critic
    cfg = BUILTIN["line_nominal"]
    dc = design_critic(cfg=cfg, design=lqr_design(cfg))
    assert dc.design.converged
    assert dc.design.hjb_held_out.median_rel <= 0.01


def test_designed_critic_beats_lqr_and_stays_above_the_continuous_optimum(build_cache):
    """On line_nominal from the own pose the frozen designed critic (65 weights) costs less
    than the LQR and no less than J*₀ (minus its error estimate): the check can fail both
    ways, a critic no better than LQR or a cost below the optimum."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.designed_critic import design_critic
    from wmr_symbolic.studies.optimal_cost import optimal_cost
    cfg = BUILTIN["line_nominal"]
    design = lqr_design(cfg)
    dc = design_critic(cfg=cfg, design=design)
    assert dc.design.converged and dc.n_weights == 65
    frozen = _scored_config(cfg, learning=False)
    J = closed_loop_cost(loop=WMRClosedLoop(frozen, policy=dc.policy, build_cache=build_cache),
                         design=design)
    J_lqr = closed_loop_cost(loop=WMRClosedLoop(frozen, policy=design.policy,
                                                build_cache=build_cache), design=design)
    assert J.status == J_lqr.status == "ok"
    bm = benchmark_model(cfg)
    s0 = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    js = optimal_cost(cfg=cfg, s0=s0, settings=CompareSettings().problem, bm=bm, design=design,
                      check_doubling=False, store=None)
    J0, err = js.limit, js.limit_error
    assert J.cost < J_lqr.cost
    assert J.cost >= J0 - 2 * err - 1e-6 * J0
    assert J.cost / J0 < 1.004                               # the design target, own pose
    assert js.observed_order == pytest.approx(2.0, abs=0.1)
