"""The actuator of every closed loop: saturate (the default, as the guarded C controller) or stop.

``controller.actuator = "saturate"`` clips the controller's torque to ±torque_bound element-wise
(wmr_symbolic.robot.plant.saturate, the expression of the exported guard), feeds the plant and
the observer the applied torque and records the time at the bound; ``"stop"`` is the old rule
(a run stops with torque_bound).  The single loop, the batched loop, the NMPC's sampled plant
and the exported closed-loop step all apply it.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.robot.batch import BatchedClosedLoop
from wmr_symbolic.robot.closedloop import WMRClosedLoop
from wmr_symbolic.robot.plant import MONITOR_BLOCKS, applied_torque, measurement, saturate
from wmr_symbolic.robot.scenarios import ACTUATORS, BUILTIN, ControllerSettings, load_config


def _exceeding(actuator: str):
    """line_disturbed with a torque disturbance of 15 N m from t = 1 s and a bound of 14 N m:
    the controller's torque first exceeds the bound at t ~ 2.8 s (found with the loop)."""
    cfg = BUILTIN["line_disturbed"]
    cfg = replace(cfg, t_final=8.0, controller=replace(cfg.controller, torque_bound=14.0,
                                                       actuator=actuator))
    return replace(cfg, disturbance=replace(cfg.disturbance, tau_d=(15.0, 15.0), onset=1.0))


@pytest.fixture(scope="module")
def exceeding_runs():
    return {a: WMRClosedLoop(_exceeding(a), jit=False).simulate() for a in ACTUATORS}


def test_default_actuator_saturates_and_is_validated(tmp_path):
    assert ControllerSettings().actuator == "saturate"
    assert BUILTIN["line_nominal"].to_dict()["controller"]["actuator"] == "saturate"
    with pytest.raises(ConfigError, match=r"controller.actuator: expected one of saturate, stop, "
                                          r"found 'clip'"):
        ControllerSettings(actuator="clip")
    with pytest.raises(ConfigError, match="controller.actuator"):
        ControllerSettings(actuator=1)
    f = tmp_path / "stop.toml"
    f.write_text('[controller]\nactuator = "stop"\n')
    assert load_config(config=str(f)).controller.actuator == "stop"


def test_stop_stops_where_saturate_finishes_at_the_bound(exceeding_runs):
    """The same run: the stop rule ends it with torque_bound when the torque first exceeds
    14 N m; the saturating actuator carries on to t_final with the torque at the bound for a
    while, never above it (and reaching it: the clip returns the bound itself)."""
    stop, sat = exceeding_runs["stop"], exceeding_runs["saturate"]
    assert stop.status == "torque_bound" and 1.0 < stop.metrics["t_end"] < 8.0
    assert "exceeds torque_bound = 14 N m" in stop.metrics["failure"]
    assert stop.metrics["saturation_time"] == 0.0
    assert sat.status == "ok" and sat.metrics["t_end"] == pytest.approx(8.0)
    assert np.abs(sat.tau).max() == 14.0 == sat.metrics["peak_torque"]
    at_bound = np.abs(sat.tau[:-1]).max(axis=1) >= 14.0
    assert sat.metrics["saturation_time"] == pytest.approx(sat.config["dt"] * at_bound.sum())
    assert 0.5 < sat.metrics["saturation_time"] < 8.0
    # the same run until the first sample at the bound, where the stop rule ends it
    k = int(np.flatnonzero(at_bound)[0])
    assert stop.t.size == k
    np.testing.assert_array_equal(sat.xp[:k - 1], stop.xp[:k - 1])


def test_plant_and_observer_get_the_applied_torque():
    """At a state whose controller torque exceeds the bound, the loop's rates are those of the
    plant and observer under the clipped torque (and not under the controller's)."""
    cfg = replace(BUILTIN["circle_disturbed"],
                  controller=replace(BUILTIN["circle_disturbed"].controller, torque_bound=5.0))
    loop = WMRClosedLoop(cfg, jit=False)
    lay, m = loop.layout, loop.model
    z, t = loop.z0(), 2.5
    z_dot, mon = (np.array(v).ravel() for v in loop.fns.rhs(z, t))
    ref, sr, sa, td = loop.fns.signals(t)
    p = cfg.plant_params.vector()
    meas = measurement(ca.DM(z[lay.xp]), sr, ca.DM(p))
    tau_raw, _, eta_dot_raw, _, _, x = loop.controller(meas, ref, z[lay.W], z[lay.eta], t)
    tau_raw = np.array(tau_raw).ravel()
    assert np.abs(tau_raw).max() > 5.0
    tau = np.clip(tau_raw, -5.0, 5.0)
    np.testing.assert_array_equal(mon[MONITOR_BLOCKS["tau"]], tau)
    xp_dot = np.array(m.plant_rhs(z[lay.xp], tau, td, sr, sa, p)).ravel()
    np.testing.assert_allclose(z_dot[lay.xp], xp_dot, rtol=1e-14, atol=1e-14)
    w_obs = loop.interface(meas, ref, z[lay.eta])[4]
    eta_dot = np.array(loop.observer.eta_rate(x, tau, z[lay.eta], w_obs)).ravel()
    np.testing.assert_allclose(z_dot[lay.eta], eta_dot, rtol=1e-14, atol=1e-14)
    assert np.abs(eta_dot - np.array(eta_dot_raw).ravel()).max() > 1e-3


def test_non_finite_torque_is_not_clipped_to_a_bound():
    t = ca.SX.sym("t", 2)
    f = ca.Function("f", [t], [applied_torque(t, actuator="saturate", torque_bound=10.0)])
    out = np.array(f([np.nan, 20.0])).ravel()
    assert np.isnan(out[0]) and out[1] == 10.0
    assert np.array(f([-np.inf, 3.0])).ravel().tolist() == [-np.inf, 3.0]
    with pytest.raises(ConfigError, match="controller.actuator"):
        applied_torque(t, actuator="clip", torque_bound=1.0)


#: Runs of the batched loop with the saturation active: saturated from step 0 for the whole
#: horizon (bound 0.5 N m), for a short while from the start (bound 10 N m; the initial torque
#: is 13.5 N m), and for 8 ms before the run ends at singular_kappa (heading 2.5 rad).
_BATCH_BASE = replace(BUILTIN["circle_disturbed"], t_final=2.0)


def _batch_cases():
    c = _BATCH_BASE.controller
    return [replace(_BATCH_BASE, controller=replace(c, torque_bound=0.5)),
            replace(_BATCH_BASE, controller=replace(c, torque_bound=10.0)),
            replace(_BATCH_BASE, pose0=(-0.5, -0.5, 2.5)),
            _BATCH_BASE]


def test_batched_loop_equals_single_loop_with_saturation():
    """Same statuses and metrics (the tolerance of tests/test_batch.py), the saturation time
    included, on runs that saturate for different lengths of time."""
    cfgs = _batch_cases()
    res = BatchedClosedLoop(_BATCH_BASE, width=2, chunk=500).simulate(configs=cfgs)
    sat = []
    for i, c in enumerate(cfgs):
        ref = WMRClosedLoop(c, jit=False).simulate()
        assert res.status[i] == ref.status, i
        for key in ("t_end", "final_error", "running_cost", "peak_torque", "saturation_time",
                    "observer_error_rms"):
            np.testing.assert_allclose(res.metrics[key][i], ref.metrics[key], rtol=1e-8,
                                       atol=1e-12, err_msg=f"{i} {key}")
        sat.append(ref.metrics["saturation_time"])
    assert list(res.status) == ["ok", "ok", "singular_kappa", "ok"]
    assert sat[0] == pytest.approx(2.0) and 0.0 < sat[1] < 1.0 and 0.0 < sat[2] < 0.1
    assert sat[3] == 0.0
    assert res.metrics["peak_torque"][0] == 0.5 and res.metrics["peak_torque"][1] == 10.0


def test_guarded_controller_applies_the_simulated_actuator():
    """The exported controller_update (what wmr_guard.c wraps) returns the torque the
    simulated actuator applies at the same state, bit for bit."""
    from wmr_symbolic.studies.c_export import controller_update_function
    cfg = replace(BUILTIN["circle_disturbed"],
                  controller=replace(BUILTIN["circle_disturbed"].controller, torque_bound=5.0))
    loop = WMRClosedLoop(cfg, jit=False)
    update = controller_update_function(loop)
    lay = loop.layout
    rng = np.random.default_rng(4)
    clipped = 0
    for _ in range(20):
        z = loop.z0() + np.r_[rng.uniform(-0.05, 0.05, 5), rng.uniform(-0.3, 0.3, lay.nz - 5)]
        t = rng.uniform(0.0, 10.0)
        ref, sr, _, _ = loop.fns.signals(t)
        meas = measurement(ca.DM(z[lay.xp]), sr, ca.DM(cfg.plant_params.vector()))
        tau = np.array(update(meas, ref, z[lay.W], z[lay.eta], t, 0.001, 5.0)[0]).ravel()
        mon = np.array(loop.fns.rhs(z, t)[1]).ravel()
        np.testing.assert_array_equal(tau, mon[MONITOR_BLOCKS["tau"]])
        clipped += int(np.abs(tau).max() == 5.0)
    assert clipped >= 5


def test_exported_closed_loop_step_round_trips_with_saturation():
    """c_check's comparison of the compiled wmr_closed_loop_step with the in-memory one, for a
    bound at which the sampled states saturate."""
    from wmr_symbolic.engines.build import compiled_library
    from wmr_symbolic.studies.c_check import _sample, verify_functions
    from wmr_symbolic.studies.c_export import closed_loop_step_function
    cfg = replace(BUILTIN["circle_disturbed"],
                  controller=replace(BUILTIN["circle_disturbed"].controller, torque_bound=3.0))
    step = closed_loop_step_function(WMRClosedLoop(cfg, jit=False))
    args = _sample(step, "wmr_closed_loop_step", 200, np.random.default_rng(0))
    mon = np.array(step.map(200)(*args)[1])
    assert (np.abs(mon[MONITOR_BLOCKS["tau"]]).max(axis=0) == 3.0).sum() >= 20
    with compiled_library([step], name="wmr_saturated_step") as so:
        report = verify_functions(so, {"wmr_closed_loop_step": step}, n_samples=200)
    assert report["passed"]


def test_sampled_plant_of_the_nmpc_applies_the_actuator():
    """hold_function: with a large held u_r the torque maximum is the bound (saturate) or above
    it (stop, where rhc_closed_loop stops the run)."""
    from wmr_symbolic.studies.compare import hold_function
    out = {}
    for a in ACTUATORS:
        cfg = replace(BUILTIN["line_nominal"],
                      controller=replace(BUILTIN["line_nominal"].controller, torque_bound=20.0,
                                         actuator=a))
        held = hold_function(cfg, sample=0.01, dt_sim=0.001)
        z0 = np.r_[cfg.pose0, cfg.wheel_speeds0, 0.0, 0.0, 0.0]
        out[a] = held.hold(z0, [50.0, -50.0], 0.0)
    assert float(out["saturate"][2]) == 20.0
    assert float(out["stop"][2]) > 40.0
    assert not np.allclose(np.array(out["saturate"][0]), np.array(out["stop"][0]))


def test_saturate_is_the_guard_expression():
    t, b = ca.SX.sym("t", 2), ca.SX.sym("b")
    f = ca.Function("f", [t, b], [saturate(t, b)])
    np.testing.assert_array_equal(np.array(f([3.0, -7.0], 5.0)).ravel(), [3.0, -5.0])
    np.testing.assert_array_equal(np.array(f([6.0, 1e300], 5.0)).ravel(), [5.0, 5.0])
