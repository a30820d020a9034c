"""Tests of wmr_symbolic.studies.compare: the benchmark problem, J*, and the compare CLI."""

import subprocess
import sys

import numpy as np
import pytest

from wmr_symbolic.engines.lqr import lqr
from wmr_symbolic.engines.nmpc import NMPCSettings, example_lq_system, solve_open_loop


def test_lq_nmpc_cost_equals_care_and_riccati_residual():
    F, A, B = example_lq_system()
    Q, R = np.diag([20.0, 20.0, 1.0, 1.0]), np.diag([0.01, 0.01]) * 100
    res = lqr(A, B, Q, R)
    assert res.riccati_residual_relative < 1e-12
    x0 = np.array([0.2, 0.5, 0.7, 0.5])
    sol = solve_open_loop(F=F, x0=x0, Q=Q, R=R, P_terminal=res.P,
                          settings=NMPCSettings(horizon=10.0, intervals=200, substeps=2))
    assert sol.success
    ref = res.cost(x0)
    assert sol.cost >= ref * (1 - 1e-8)
    assert abs(sol.cost - ref) / ref < 5e-3


def test_cli_bad_scenario_exits_2_with_one_line():
    proc = subprocess.run([sys.executable, "-m", "wmr_symbolic", "compare", "--scenarios",
                           "no_such_scenario", "--out", "/tmp/wmr_cmp_never"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no_such_scenario" in lines[0]


@pytest.mark.slow
def test_wmr_no_closed_loop_below_j_star():
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.compare import (
        CompareSettings,
        _scored_config,
        benchmark_model,
        closed_loop_cost,
        lqr_design,
        optimal_cost,
    )
    cfg = BUILTIN["line_nominal"]
    st = CompareSettings()
    bm = benchmark_model(cfg)
    assert bm.consistency_error < 1e-10
    design = lqr_design(cfg)
    assert design.riccati_residual_relative < 1e-12
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    np.testing.assert_allclose(np.array(bm.plant_from_state(s0)).ravel(), xp0, atol=1e-12)
    js = optimal_cost(cfg=cfg, s0=s0, settings=st, bm=bm, design=design, check_doubling=False)
    J = js["J_star"].cost
    gap = J - js["J_star_half_h"].cost
    assert gap >= -1e-6          # finer hold can only help
    tol = 1e-6 * J + 2 * abs(gap)  # solver tolerance + stated discretisation gap (x2 margin)
    for c in (closed_loop_cost(cfg=_scored_config(cfg, learning=False), design=design,
                               policy=design.policy),
              closed_loop_cost(cfg=_scored_config(cfg), design=design)):
        assert c["status"] == "ok"
        assert c["cost"] >= J - tol
