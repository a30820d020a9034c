"""The compile-once batched closed loop (wmr_symbolic.robot.batch) against WMRClosedLoop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import (
    ConfigError,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.robot.batch import (
    RUN_INPUTS,
    BatchedClosedLoop,
    compile_key,
    run_inputs,
)
from wmr_symbolic.robot.closedloop import WMRClosedLoop
from wmr_symbolic.robot.scenarios import BUILTIN, DisturbanceSpec

#: The stop rule of the actuator (a run stops with torque_bound where a torque exceeds the
#: bound), so that every status is exercised; the saturating actuator (the default) against the
#: single loop is in tests/test_actuator.py.
BASE = replace(BUILTIN["circle_disturbed"], t_final=2.0,
               controller=replace(BUILTIN["circle_disturbed"].controller, actuator="stop"))


def _cfg(*, pose0=None, scale=(), dist=None, **ctrl):
    c = replace(BASE, controller=replace(BASE.controller, **ctrl), plant_scale=tuple(scale))
    if pose0 is not None:
        c = replace(c, pose0=pose0)
    if dist is not None:
        c = replace(c, disturbance=dist)
    return c


#: Distinct run inputs (one compile key): nominal; every run input changed at once; a heading
#: that ends in torque_bound and one that ends in singular_kappa within 2 s (found with
#: WMRClosedLoop); a run that fails at step 0 (torque bound below the initial torque).
CASES = {
    "default": _cfg(),
    "all_inputs_changed": replace(
        _cfg(pose0=(-0.3, -0.7, 0.2), scale=(("m_G", 1.2), ("I_G", 0.8), ("I_w", 1.1)),
             dist=DisturbanceSpec(tau_d=(0.5, -0.9), tau_d_frequency=2.0, slip_long=(0.08, 0.05),
                                  slip_lat=0.04, slip_frequency=1.3, onset=0.4),
             alpha1=0.6, alpha2=0.05, observer_gain=8.0, kappa_margin=0.02),
        W0=(1.2, 0.1, 0.0, 0.0, 0.9, 0.0, 0.0, 1.1, 0.0, 1.0), wheel_speeds0=(0.5, -0.2),
        d_hat0=(0.2, -0.1)),
    "torque_bound": _cfg(pose0=(-0.5, -0.5, 2.5)),
    "singular_kappa": _cfg(pose0=(-0.5, -0.5, -2.5)),
    "fails_at_step_0": _cfg(torque_bound=0.5),
}

METRICS = ("t_end", "convergence_time", "final_error", "rms_error_after_convergence",
           "max_error_after_convergence", "running_cost", "peak_torque", "saturation_time",
           "observer_error_rms")


@pytest.fixture(scope="module")
def batched():
    loop = BatchedClosedLoop(BASE, width=4, chunk=250)
    return loop, loop.simulate(configs=list(CASES.values()))


@pytest.fixture(scope="module")
def reference():
    return {name: WMRClosedLoop(c, jit=False).simulate() for name, c in CASES.items()}


def test_batched_runs_equal_closed_loop_runs(batched, reference):
    """Same arithmetic up to rounding (the gains enter through the linear identities of the
    module docstring, the expression graph differs): over 2000 steps of a contracting loop
    1e-8 relative leaves margin for that and fails for any modelling difference (a wrong gain
    or signal changes the metrics in the third digit or earlier)."""
    _, res = batched
    assert res.n_runs == len(CASES) == 5
    for i, (name, ref) in enumerate(reference.items()):
        assert res.status[i] == ref.status, name
        m = ref.metrics
        for key in METRICS:
            want = m[key]
            got = res.metrics[key][i]
            if want is None:
                assert np.isnan(got), (name, key)
            else:
                np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12, err_msg=f"{name} {key}")
        if ref.status == "ok":
            z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
            np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-8, atol=1e-10, err_msg=name)
            assert np.isnan(res.failure_time[i])
        else:
            # the failure time is the sample at which check_failures fires (the same step)
            want_t = float(ref.metrics["failure"].split("at t = ")[1].split(" s")[0])
            assert res.failure_time[i] == pytest.approx(want_t, abs=1e-6), name
            assert res.failure_message(i).endswith(f", at t = {want_t:.6g} s")
            # the same words as check_failures (the sweep's error column)
            assert ref.metrics["failure"].split(":")[1].split(",")[0] in res.failure_message(i)
    assert list(res.status) == ["ok", "ok", "torque_bound", "singular_kappa", "torque_bound"]
    assert res.failure_time[4] == 0.0


def test_packing_of_the_runs_still_going_changes_no_result(batched):
    """After each chunk the stopped runs drop out and the rest are packed into fewer calls:
    the five cases stop at different chunks (step 0, within 2 s, never), so the batch, the
    batch in reverse order and each case alone are packed differently.  The columns of a call
    are independent, so every number must be the same bit for bit."""
    loop, res = batched
    cfgs = list(CASES.values())
    rev = loop.simulate(configs=cfgs[::-1])
    alone = [loop.simulate(configs=[c]) for c in cfgs]
    for i in range(len(cfgs)):
        for other, j in ((rev, len(cfgs) - 1 - i), (alone[i], 0)):
            assert other.status[j] == res.status[i]
            np.testing.assert_array_equal(other.z_final[j], res.z_final[i])
            for key in METRICS:
                np.testing.assert_array_equal(other.metrics[key][j], res.metrics[key][i],
                                              err_msg=key)


def test_sweep_status_adds_not_converged(batched):
    _, res = batched
    st = res.sweep_status()
    # 2 s is too short to settle below 0.02 m: the finished runs are not converged
    assert list(st[:2]) == ["not_converged", "not_converged"]
    assert "did not settle" in res.failure_message(0)
    assert res.failure_message(2).startswith("torque_bound: |tau| = 1")


def test_non_finite_state_is_detected_and_frozen():
    cfg = replace(BUILTIN["line_nominal"], t_final=3.0,
                  controller=replace(BUILTIN["line_nominal"].controller, observer_gain=1e7,
                                     torque_bound=1e300))
    ref = WMRClosedLoop(cfg, jit=False).simulate()
    assert ref.status == "non_finite_state"
    loop = BatchedClosedLoop(cfg, width=1, chunk=1000, jit=False, observer_error=False)
    res = loop.simulate(configs=[cfg])
    assert res.status[0] == "non_finite_state"
    assert np.all(np.isfinite(res.z_final)) and np.isfinite(res.metrics["running_cost"][0])
    assert res.metrics["t_end"][0] == pytest.approx(ref.metrics["t_end"], abs=1e-12)
    assert np.isnan(res.metrics["observer_error_rms"][0])   # switched off


def test_compile_key_separates_compile_time_from_run_inputs():
    a = _cfg(alpha1=0.9, observer_gain=3.0, pose0=(0.1, 0.2, 0.3), scale=(("m_G", 1.3),))
    assert compile_key(a) == compile_key(BASE)
    assert compile_key(replace(BASE, dt=0.002)) != compile_key(BASE)
    assert compile_key(_cfg(Q_diag=(1.0, 1.0, 1.0, 1.0))) != compile_key(BASE)


def test_bad_inputs_name_the_quantity(batched):
    loop, _ = batched
    good = run_inputs([BASE, BASE])
    with pytest.raises(ConfigError, match="missing 'alpha2'"):
        loop.simulate(inputs={k: v for k, v in good.items() if k != "alpha2"})
    with pytest.raises(ShapeError, match="p_plant"):
        loop.simulate(inputs={**good, "p_plant": good["p_plant"][:, :9]})
    with pytest.raises(ParameterError, match=r"observer_gain.*expected finite values >= 0.*run 1"):
        loop.simulate(inputs={**good, "observer_gain": np.array([[5.0], [-1.0]])})
    with pytest.raises(ParameterError, match=r"alpha1.*expected finite values > 0.*run 0"):
        loop.simulate(inputs={**good, "alpha1": np.array([[0.0], [0.5]])})
    with pytest.raises(ParameterError, match=r"compensate_nominal.*expected finite values 0 or "
                                             r"1, found \[0.5\] in run 1"):
        loop.simulate(inputs={**good, "compensate_nominal": np.array([[1.0], [0.5]])})
    with pytest.raises(WMRInputError, match=r"p_plant.*expected finite values"):
        loop.simulate(inputs={**good, "p_plant": np.full((2, 10), np.nan)})
    with pytest.raises(ParameterError, match=r"p_plant.*> 0 \(L >= 0\)"):
        loop.simulate(inputs={**good, "p_plant": -good["p_plant"]})
    with pytest.raises(ConfigError, match="controller.Q_diag"):
        loop.simulate(configs=[_cfg(Q_diag=(1.0, 1.0, 1.0, 1.0))])
    with pytest.raises(ParameterError, match="t_final"):
        loop.simulate(configs=[BASE], t_final=0.0015)
    with pytest.raises(ConfigError, match="exactly one of"):
        loop.simulate()
    with pytest.raises(ConfigError, match="weight_bound"):
        BatchedClosedLoop(_cfg(weight_bound=5.0))
    with pytest.raises(WMRTypeError, match="config"):
        BatchedClosedLoop("circle_disturbed")
    assert set(RUN_INPUTS) == set(good) and all(v.shape[0] == 2 for v in good.values())
    assert loop.layout.nz == 18 and good["W0"].shape == (2, 10)
    with pytest.raises(ShapeError, match="W0"):      # W0 of the loop's basis (10), not 65
        loop.simulate(inputs={**good, "W0": np.zeros((2, 65))})


def test_fixed_policy_with_nominal_compensation_equals_closed_loop():
    """The other compile-time branch: an LQR policy (critic frozen) and compensate_nominal, whose
    observer has the extra measured input d_nominal; two observer gains (the gain identity is
    exercised with that observer).  Same tolerance and reason as above."""
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    base = replace(BUILTIN["circle_disturbed"], t_final=1.5)
    base = replace(base, controller=replace(base.controller, compensate_nominal=True,
                                            learning=False))
    policy = lqr_design(base).policy
    cfgs = [replace(base, controller=replace(base.controller, observer_gain=k),
                    pose0=(-0.4, -0.6, th)) for k, th in ((20.0, 0.3), (6.0, -0.3))]
    res = BatchedClosedLoop(base, policy=policy, width=2, chunk=500).simulate(configs=cfgs)
    for i, c in enumerate(cfgs):
        ref = WMRClosedLoop(c, jit=False, policy=policy).simulate()
        assert res.status[i] == ref.status == "ok"
        z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
        np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-8, atol=1e-10)
        for key in ("running_cost", "peak_torque", "observer_error_rms", "final_error"):
            np.testing.assert_allclose(res.metrics[key][i], ref.metrics[key], rtol=1e-8,
                                       atol=1e-12, err_msg=key)


def test_bench_batch_reports_its_figures():
    """Smoke test of the benchmark function (its timings are measured, never asserted)."""
    from wmr_symbolic.studies.bench_loops import bench_batch
    out = bench_batch(n_runs=3, t_final=0.01, width=2)
    assert out["n_runs"] == 3 and out["steps"] == 10 and out["n_ok"] == 3
    assert out["runs_per_s"] > 0 and out["runs_per_cpu_s"] > 0 and out["compile_s"] >= 0
    assert out["single_simulate_cpu_s"] >= out["single_run_cpu_s"] > 0
    assert out["per_run_speedup"] == pytest.approx(
        out["single_run_cpu_s"] * out["runs_per_cpu_s"])
    with pytest.raises(ParameterError, match="n_runs"):
        bench_batch(n_runs=0)


def test_a_line_and_a_switch_share_one_loop_and_each_equals_its_closed_loop():
    """The phase times of the reference are a run input: one loop built for a line runs the
    line and a switch to the circle mid-run (at 1 s of 2 s), and each run equals the single
    closed loop of its own scenario (tolerance as test_batched_runs_equal_closed_loop_runs);
    the switch's cost differs from the line's, so a loop that ignored the phases fails."""
    line = replace(BUILTIN["line_disturbed"], t_final=2.0)
    switch = replace(BUILTIN["switch_disturbed"], t_final=2.0,
                     reference=replace(BUILTIN["switch_disturbed"].reference, switch_time=1.0))
    assert compile_key(line) == compile_key(switch)
    loop = BatchedClosedLoop(line, width=2, chunk=250, jit=False)
    res = loop.simulate(configs=[line, switch])
    costs = []
    for i, cfg in enumerate((line, switch)):
        ref = WMRClosedLoop(cfg, jit=False).simulate()
        assert res.status[i] == ref.status == "ok"
        np.testing.assert_allclose(res.metrics["running_cost"][i], ref.metrics["running_cost"],
                                   rtol=1e-8)
        z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
        np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-8, atol=1e-10)
        costs.append(ref.metrics["running_cost"])
    assert abs(costs[1] - costs[0]) > 1e-3 * costs[0]


def test_nominal_compensation_on_and_off_share_one_loop_and_each_equals_its_closed_loop(batched):
    """``compensate_nominal`` is a run input: the loop of BASE (compiled, built with it off)
    runs the paper's controller with it off and on, from two poses, and each run equals the
    single closed loop of its own configuration, whose observer, compensation and observer
    error are built with the setting at compile time (tolerance as
    test_batched_runs_equal_closed_loop_runs).  The two settings give costs and observer errors
    that differ in the third digit, so a loop that ignored the input fails."""
    from wmr_symbolic.robot.control import control_interface, controller_parts
    loop, _ = batched
    cfgs = [_cfg(pose0=pose, compensate_nominal=on)
            for pose in ((-0.5, -0.5, 0.0), (-0.3, -0.8, 0.4)) for on in (False, True)]
    assert len({compile_key(c) for c in cfgs}) == 1 and compile_key(cfgs[1]) == loop.key
    np.testing.assert_array_equal(run_inputs(cfgs)["compensate_nominal"].ravel(), [0, 1, 0, 1])
    res = loop.simulate(configs=cfgs)
    for i, c in enumerate(cfgs):
        ref = WMRClosedLoop(c, jit=False).simulate()
        assert res.status[i] == ref.status == "ok"
        z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
        np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-8, atol=1e-10)
        for key in METRICS:
            want, got = ref.metrics[key], res.metrics[key][i]
            if want is None:
                assert np.isnan(got), (i, key)
            else:
                np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12, err_msg=f"{i} {key}")
    for off, on in ((0, 1), (2, 3)):
        for key in ("running_cost", "observer_error_rms"):
            a, b = res.metrics[key][off], res.metrics[key][on]
            assert abs(b - a) > 1e-3 * abs(a), (key, a, b)
    # the switch needs the observer with the input d_nominal
    _, obs = controller_parts(BASE)
    with pytest.raises(ConfigError, match="compensation_input.*compensate_nominal = true"):
        control_interface(BASE, obs, compensation_input=True)
