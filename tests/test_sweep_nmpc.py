"""The NMPC's sweep rows (studies/sweep_nmpc.py) against single runs of the Python loop."""

from dataclasses import replace

import pytest

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.outcome import run_outcome
from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
from wmr_symbolic.studies.compare import rhc_closed_loop
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.robustness import OUTPUT_KEYS, scenario_config
from wmr_symbolic.studies.sweep_nmpc import NMPC_OUTPUT_KEYS, nmpc_configure, nmpc_rows


def _cfg(**keys):
    """A sweep run's configuration as the NMPC runs it (``scenario_config``, then
    ``nmpc_configure``); circle_disturbed over 10 s, the loop ``wmr bench`` compiles too."""
    cfg, _ = scenario_config({"scenario": "circle_disturbed", "t_final": 10.0, **keys})
    return nmpc_configure(cfg)


def test_rows_equal_single_python_runs_for_two_plant_draws(build_cache):
    """Two plant draws differing in mass (and one from another pose) in one call of the
    compiled loop: each row's status, cost, convergence time and final error are those of
    ``rhc_closed_loop`` on that configuration alone (HPIPM against the exact Riccati step: the
    tolerance of tests/test_nmpc_loop.py, 1e-8 relative), the rows do not depend on the batch,
    and the two masses give different costs (the plant input is not ignored)."""
    cfgs = [_cfg(mass_scale=0.8), _cfg(mass_scale=1.3),
            _cfg(mass_scale=1.3, pose_theta0=0.4, tau_d_scale=2.0)]
    rows = nmpc_rows(cfgs, build_cache=build_cache)
    st = CompareSettings()
    for cfg, row in zip(cfgs, rows):
        assert set(row) == {"status", "error"} | set(OUTPUT_KEYS) | set(NMPC_OUTPUT_KEYS)
        ref = rhc_closed_loop(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg),
                              settings=st)
        assert row["sim_status"] == ref.status == "ok" and row["status"] == "ok"
        assert row["error"] is None and row["converged"] is True
        assert abs(row["cost"] / ref.running_cost - 1.0) < 1e-8, (row["cost"], ref.running_cost)
        assert row["t_end"] == 10.0 and row["convergence_time"] is not None
        assert row["final_error"] == pytest.approx(
            float((ref.x[-1, 0] ** 2 + ref.x[-1, 1] ** 2) ** 0.5), rel=0, abs=1e-8)
        assert row["cost_ratio_lqr"] == pytest.approx(row["cost"] / row["j_lqr"], rel=1e-15)
        assert row["saturation_time"] == 0.0 and 0 < row["peak_torque"] < 100.0
    assert abs(rows[0]["cost"] / rows[1]["cost"] - 1.0) > 1e-3
    assert nmpc_rows(cfgs[1:2], build_cache=build_cache) == rows[1:2]


def test_failing_run_statuses(build_cache):
    """A pose beyond the OCP's singularity bound: ``solver_failed`` with the RTI's reason and no
    cost; in the virtual machine over 1 s, the own pose has not settled (``not_converged``, its
    cost kept) and, with the ``"stop"`` actuator, a far pose stops with ``torque_bound`` while
    the default saturating actuator runs on and counts its time at the bound."""
    beyond = nmpc_rows([_cfg(pose_x0=0.6)], build_cache=build_cache)[0]
    assert beyond["status"] == beyond["sim_status"] == "solver_failed"
    assert "bound_active" in beyond["error"] and beyond["error"].startswith("solver_failed: ")
    assert beyond["cost"] is None and beyond["cost_ratio_lqr"] is None
    assert beyond["converged"] is False and beyond["t_end"] == 0.0
    assert beyond["peak_torque"] is None
    short = [_cfg(t_final=1.0), _cfg(t_final=1.0, pose_y0=-4.0, pose_theta0=1.5)]
    stop = [replace(c, controller=replace(c.controller, actuator="stop")) for c in short]
    own, far, own_stop, far_stop = nmpc_rows(short + stop, compile=False)
    assert own["status"] == "not_converged" and own["sim_status"] == "ok"
    assert "did not settle" in own["error"] and own["cost"] is not None
    assert own_stop == own                     # below the bound the two actuators agree
    assert far_stop["status"] == run_outcome("torque_bound", None) == "torque_bound"
    assert far_stop["cost"] is None and far_stop["error"].startswith("torque_bound: |tau| = ")
    assert far_stop["t_end"] == 0.0 and far_stop["peak_torque"] is None   # its first sample
    assert far["sim_status"] == "ok" and far["peak_torque"] == 100.0
    assert 0.0 < far["saturation_time"] <= 1.0
    with pytest.raises(WMRTypeError, match="configs"):
        nmpc_rows([{"scenario": "circle_disturbed"}])
