"""The paired study's cost ratio to the nominal J*₀ of the runs' initial state
(wmr_symbolic.studies.mc_optimum).

One J* solve family (h, h/2, h/4 over the 30 s of circle_nominal from its own pose), the case
`wmr compare` already scores: its J_star_0 and J_LQR are in reports/compare/compare.json; and
one over 1 s from the same pose, where the runs' terminal cost x(T)'Px(T) is not negligible,
scored against compare's own scoring functions (closed_loop_cost, rhc_closed_loop).
"""

from __future__ import annotations

import json
from pathlib import Path

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.cache import ResultCache
from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.robot.batch_inputs import lqr_reference, terminal_weight
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.benchmark_problem import lqr_design
from wmr_symbolic.studies.mc_optimum import nominal_optimum, paired_optima, with_jstar_ratio
from wmr_symbolic.studies.robustness import run_closed_loop, run_closed_loop_batch, scenario_config

ROOT = Path(__file__).resolve().parents[1]


def _compare_entry(scenario: str) -> dict:
    doc = json.loads((ROOT / "reports" / "compare" / "compare.json").read_text())
    scen = doc["scenarios"]
    scen = scen[scenario] if isinstance(scen, dict) else next(
        s for s in scen if s["scenario"] == scenario)
    return scen


@pytest.fixture(scope="module")
def store(tmp_path_factory, build_cache):
    return ResultCache(tmp_path_factory.mktemp("jstar"), build=build_cache)


@pytest.fixture(scope="module")
def optimum(store):
    cfg = BUILTIN["circle_nominal"]
    return nominal_optimum(cfg=cfg, horizon=cfg.t_final, store=store)


@pytest.fixture(scope="module")
def lqr_row():
    """The sweeps' LQR run of circle_nominal from its own pose over its own horizon, with
    d_nominal compensated as `wmr compare` scores it."""
    return run_closed_loop({"scenario": "circle_nominal", "controller": "lqr",
                            "compensate_nominal": True})


def test_jstar0_of_a_pose_is_the_one_compare_reports(optimum):
    """Surprise: the paired study divided by x0ᵀPx0 and called it the optimal cost."""
    scen = _compare_entry("circle_nominal")
    own = scen["initial_states"][0]
    check = own.get("J_star_check") or scen.get("J_star_check")
    assert optimum.failure is None
    assert list(optimum.pose0) == own["pose0"]
    assert list(optimum.s0) == pytest.approx(own["s0"], abs=1e-12)
    assert optimum.horizon == scen["horizon_s"] and optimum.interval == scen["interval_s"]
    # compare.json prints 10 significant digits
    assert optimum.j_star_0 == pytest.approx(own["costs"]["J_star_0"], rel=2e-10)
    assert optimum.j_star == pytest.approx(own["costs"]["J_star"], rel=2e-10)
    assert optimum.error == pytest.approx(check["J_star_limit_error"], rel=1e-6)
    # the reference the sweep rows carry, and it is not J*₀ (else the test below proves nothing)
    assert optimum.j_lqr == pytest.approx(4.837250786709481, rel=1e-9)
    assert abs(optimum.j_lqr / optimum.j_star_0 - 1) > 0.03


def test_disturbed_twin_has_the_nominal_optimum(optimum, store):
    """The disturbance acts on the closed loop, not on the nominal problem: same J*₀ (here
    from the stored solves of the nominal scenario)."""
    cfg = BUILTIN["circle_disturbed"]
    twin = nominal_optimum(cfg=cfg, horizon=cfg.t_final, store=store)
    assert (twin.j_star_0, twin.error, twin.s0) == (optimum.j_star_0, optimum.error, optimum.s0)


def test_lqr_run_ratio_is_compares_and_not_the_lqr_prediction(optimum, lqr_row):
    """The LQR run's (running + terminal) cost over J*₀ is at least 1 (to J*₀'s error) and is
    what `wmr compare` reports for the same run; divided by x0ᵀPx0 it would be about 4 %
    lower."""
    assert lqr_row["status"] == "ok" and lqr_row["t_end"] == pytest.approx(30.0)
    (row,) = with_jstar_ratio([lqr_row], optimum)
    ratio = row["cost_ratio_jstar"]
    assert ratio == (lqr_row["cost"] + lqr_row["terminal_cost"]) / optimum.j_star_0
    assert ratio >= 1 - optimum.error / optimum.j_star_0
    want = _compare_entry("circle_nominal")["initial_states"][0]["ratios"]["J_LQR"]
    # after 30 s the terminal term x(T)'Px(T) is ~1e-17: the short horizon below tests it
    assert ratio == pytest.approx(want, rel=1e-8)
    assert abs(lqr_row["cost_ratio_lqr"] - want) > 0.03       # x0'Px0 would not give it
    assert "cost_ratio_jstar" not in lqr_row                  # the row is not changed


#: A horizon after which the circle_nominal runs from their own pose have not settled, so that
#: the terminal cost x(T)'Px(T) is a sizeable share of the cost.
SHORT_T = 1.0


@pytest.fixture(scope="module")
def short_optimum(store):
    return nominal_optimum(cfg=BUILTIN["circle_nominal"], horizon=SHORT_T, store=store)


def test_terminal_weight_is_the_one_of_jstars_problem():
    """The rows' terminal weight is J*'s (lqr_design, at the reference's yaw rate), which on a
    circle is not the sweeps' reference P of x0'Px0 (omega = 0)."""
    for name in ("circle_nominal", "line_nominal", "switch_disturbed"):
        cfg = BUILTIN[name]
        np.testing.assert_array_equal(terminal_weight(cfg), lqr_design(cfg).P)
    circle = BUILTIN["circle_nominal"]
    assert np.max(np.abs(terminal_weight(circle) - lqr_reference(circle))) > 1e-3


def test_short_horizon_lqr_ratio_is_compares_with_its_terminal_term(short_optimum, build_cache):
    """Surprise: the paired ratio left out the run's terminal cost that J*₀ includes.  Over 1 s
    the LQR run (batched loop) scored as `wmr compare` scores it (closed_loop_cost: running
    cost + x(T)'Px(T) of the single compiled loop, d_nominal compensated) gives the same ratio
    to J*₀, to the batched/single loop agreement of tests/test_batch.py (1e-8 relative); the
    terminal term is more than 0.1 % of J*₀ there (10⁵ times that tolerance), so the running
    cost alone would fail."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies.compare import closed_loop_cost
    from wmr_symbolic.studies.compare_scenario import _frozen_config, _quadratic_config
    cfg = replace(BUILTIN["circle_nominal"], t_final=SHORT_T)
    design = lqr_design(cfg)
    loop = WMRClosedLoop(_quadratic_config(_frozen_config(cfg)), policy=design.policy,
                         build_cache=build_cache)
    lq = closed_loop_cost(loop=loop, design=design)
    assert lq.status == "ok" and short_optimum.failure is None
    want = lq.cost / short_optimum.j_star_0
    (row,) = run_closed_loop_batch([{"scenario": "circle_nominal", "controller": "lqr",
                                     "compensate_nominal": True, "t_final": SHORT_T}],
                                   build_cache=build_cache)
    assert row["sim_status"] == "ok" and row["t_end"] == pytest.approx(SHORT_T)
    assert row["terminal_cost"] == pytest.approx(lq.terminal_cost, rel=1e-8)
    assert row["cost"] == pytest.approx(lq.running_cost, rel=1e-8)
    ratio = with_jstar_ratio([row], short_optimum)[0]["cost_ratio_jstar"]
    assert ratio == pytest.approx(want, rel=1e-8)
    assert lq.terminal_cost / short_optimum.j_star_0 > 1e-3
    assert abs(row["cost"] / short_optimum.j_star_0 - want) > 1e-3 * want
    assert ratio >= 1 - short_optimum.error / short_optimum.j_star_0


def test_short_horizon_nmpc_ratio_is_compares_with_its_terminal_term(short_optimum):
    """The NMPC's row (the compiled loop, here in CasADi's virtual machine) over the same 1 s:
    (cost + terminal_cost) / J*₀ is the ratio of rhc_closed_loop's scored J (the Python RTI
    loop of `wmr compare`), to the HPIPM/Riccati agreement of tests/test_sweep_nmpc.py (1e-8
    relative), and its terminal term is the loop's own."""
    from wmr_symbolic.studies.benchmark_problem import benchmark_model
    from wmr_symbolic.studies.compare import rhc_closed_loop
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.sweep_nmpc import nmpc_rows
    inputs = {"scenario": "circle_nominal", "controller": "nmpc", "t_final": SHORT_T}
    cfg, _ = scenario_config(inputs)
    (row,) = nmpc_rows([cfg], compile=False)
    ref = rhc_closed_loop(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg),
                          settings=CompareSettings())
    assert row["sim_status"] == ref.status == "ok"
    assert row["terminal_cost"] == pytest.approx(ref.terminal_cost, rel=1e-8)
    ratio = with_jstar_ratio([row], short_optimum)[0]["cost_ratio_jstar"]
    assert ratio == pytest.approx(ref.cost / short_optimum.j_star_0, rel=1e-8)
    assert ref.terminal_cost / short_optimum.j_star_0 > 1e-3


def test_rows_from_another_state_or_horizon_are_refused(optimum, lqr_row):
    with pytest.raises(ConfigError, match="initial state"):
        with_jstar_ratio([{**lqr_row, "j_lqr": lqr_row["j_lqr"] * 1.01}], optimum)
    with pytest.raises(ConfigError, match="horizon"):
        with_jstar_ratio([{**lqr_row, "t_end": 10.0}], optimum)
    stopped = {**lqr_row, "cost": None, "terminal_cost": None, "t_end": 3.0,
               "status": "torque_bound"}
    assert with_jstar_ratio([stopped], optimum)[0]["cost_ratio_jstar"] is None
    # a finished run without its terminal cost (an older table) is not given a ratio
    old = {k: v for k, v in lqr_row.items() if k != "terminal_cost"}
    with pytest.raises(ConfigError, match="terminal cost"):
        with_jstar_ratio([old], optimum)


def test_study_optima_are_one_per_scenario_and_horizon(store):
    """The Monte Carlo group over mc_t_final, each ablation scenario over its own horizon."""
    from wmr_symbolic.studies.roa import ROASettings
    s = ROASettings(mc_scenario="circle_nominal", mc_t_final=30.0,
                    ablation_scenarios=("circle_disturbed", "circle_nominal"))
    opt = paired_optima(s, store=store)
    assert sorted(opt) == [("circle_disturbed", 30.0), ("circle_nominal", 30.0)]
    assert opt[("circle_nominal", 30.0)].j_star_0 == opt[("circle_disturbed", 30.0)].j_star_0
