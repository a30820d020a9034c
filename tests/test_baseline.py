"""The numpy/scipy baseline (wmr_symbolic.robot.baseline) is the same closed loop as WMRClosedLoop.

Tolerance of the trajectory comparison
--------------------------------------
Both sides integrate the same ODE with different methods:

* WMRClosedLoop: fixed-step RK4 at dt = 1 ms.  Its global error on these 3 s runs is about
  2e-10 (measured against DOP853 at rtol = 1e-12, atol = 1e-13).
* baseline: adaptive RK45 at rtol = 1e-8, atol = 1e-10 (the defaults).  Its global error is the
  dominant one: up to about 7e-8 absolute, on the wheel speeds (|φ̇| up to 8 rad/s) and the
  observer state (|η| up to 14).

So the trajectories must agree to ~1e-7; the test allows 1e-6 · max(1, max|z_i|) per state
component (more than 10x margin).  A modelling difference (a wrong term, sign, parameter set or
signal) shows at 1e-3 or more.  The right-hand sides themselves are compared to 1e-10.
"""

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.robot.baseline import BaselineRHS, signals, simulate_baseline
from wmr_symbolic.robot.scenarios import BUILTIN

T_SHORT = 3.0
TRAJ_RTOL = 1e-6
SCENARIOS = ("line_disturbed", "circle_disturbed")


@pytest.fixture(scope="module")
def runs():
    """CasADi (VM, RK4 1 kHz) and baseline runs of the short scenarios, computed once."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    out = {}
    for name in SCENARIOS:
        cfg = replace(BUILTIN[name], t_final=T_SHORT)
        loop = WMRClosedLoop(cfg, jit=False)
        res = loop.simulate()
        base = simulate_baseline(cfg, t_eval=res.t)
        out[name] = (cfg, loop, res, base)
    return out


def _z(res):
    return np.hstack([res.xp, res.W, res.eta, res.J[:, None]])


@pytest.mark.parametrize("name", SCENARIOS)
def test_trajectory_agrees_with_casadi_loop(runs, name):
    cfg, _, res, base = runs[name]
    assert res.status == "ok" and base["status"] == "ok", base["message"]
    np.testing.assert_array_equal(base["t"], res.t)
    zc = _z(res)
    scale = np.maximum(1.0, np.abs(zc).max(axis=0))
    err = np.abs(base["z"] - zc) / scale
    worst = int(np.argmax(err.max(axis=0)))
    assert err.max() < TRAJ_RTOL, f"state {worst}: scaled error {err.max():.3g}"
    # the blocks the brief names, as SimulationResult exposes them
    np.testing.assert_allclose(base["xp"], res.xp, rtol=0, atol=TRAJ_RTOL * 10)
    np.testing.assert_allclose(base["W"], res.W, rtol=0, atol=TRAJ_RTOL * 2)
    np.testing.assert_allclose(base["eta"], res.eta, rtol=0, atol=TRAJ_RTOL * 15)
    np.testing.assert_allclose(base["J"], res.J, rtol=0, atol=TRAJ_RTOL * 10)
    assert base["nfev"] > 0 and base["wall_time"] > 0


@pytest.mark.parametrize("name", SCENARIOS)
def test_signals_and_rhs_match_casadi(runs, name):
    cfg, loop, res, _ = runs[name]
    rhs = BaselineRHS(cfg)
    np.testing.assert_allclose(rhs.z0(), loop.z0(), rtol=0, atol=1e-13)
    zc = _z(res)
    for k in (0, 1000, 1999, 2000, 2001, 2999):   # around the disturbance onset at 2 s
        t = float(res.t[k])
        for a, b in zip(signals(cfg, t), loop.fns.signals(t)):
            np.testing.assert_allclose(a, np.ravel(np.array(b)), rtol=0, atol=1e-13)
        ref = np.ravel(np.array(loop.fns.rhs(zc[k], t)[0]))
        np.testing.assert_allclose(rhs(t, zc[k]), ref, rtol=1e-10, atol=1e-10)


def test_rhs_with_model_error_matches_casadi():
    """Plant parameters differing from the controller's (r, b, m_G): the measured error state
    uses the true kinematics r, b and the nominal L, as the CasADi controller does."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    cfg = replace(BUILTIN["circle_disturbed"], t_final=0.01,
                  plant_scale=(("r", 1.1), ("b", 0.9), ("m_G", 1.2)))
    loop = WMRClosedLoop(cfg, jit=False)
    rhs = BaselineRHS(cfg)
    rng = np.random.default_rng(7)
    z0 = loop.z0()
    for t in (0.0, 2.5, 7.0):
        z = z0 + 0.1 * rng.standard_normal(z0.size)
        ref = np.ravel(np.array(loop.fns.rhs(z, t)[0]))
        np.testing.assert_allclose(rhs(t, z), ref, rtol=1e-10, atol=1e-10)


def test_switch_reference_signals():
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    cfg = replace(BUILTIN["switch_disturbed"], t_final=0.01)
    loop = WMRClosedLoop(cfg, jit=False)
    for t in (0.0, 14.9, 15.0, 15.3, 29.0):
        for a, b in zip(signals(cfg, t), loop.fns.signals(t)):
            np.testing.assert_allclose(a, np.ravel(np.array(b)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("change", [dict(compensate_nominal=True),
                                    dict(probe_amplitude=0.1, probe_frequencies=(1.0,),
                                         probe_t_end=1.0),
                                    dict(stabilizing_switch=True),
                                    dict(weight_bound=10.0)])
def test_unsupported_controller_options_raise(change):
    cfg = replace(BUILTIN["line_nominal"], t_final=0.01,
                  controller=replace(BUILTIN["line_nominal"].controller, **change))
    with pytest.raises(ParameterError, match="only the default controller options"):
        simulate_baseline(cfg)


def test_bad_input_raises():
    with pytest.raises(WMRTypeError, match="config"):
        simulate_baseline("line_nominal")
    cfg = replace(BUILTIN["line_nominal"], t_final=0.01)
    with pytest.raises(ParameterError, match="t_eval"):
        simulate_baseline(cfg, t_eval=[0.0, 1.0])
    with pytest.raises(ParameterError, match="rtol"):
        simulate_baseline(cfg, rtol=0.0)
