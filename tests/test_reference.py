"""The references are worth their name: the sampled plant *is* J*'s prediction model, and a
receding horizon on it reproduces J*.

These are the checks that would have caught the missing ``-Z^{-1} d_nominal`` in the NMPC
plant: they test the loop that is actually simulated, not the vector fields at a
few points, and they can fail in both directions (a cost too high as well as one below J*).
"""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.benchmark_problem import (
    benchmark_model,
    lqr_design,
    singularity_bound,
)
from wmr_symbolic.studies.compare import _scored_config, hold_function, rhc_closed_loop
from wmr_symbolic.studies.compare_settings import CompareSettings, ProblemSettings
from wmr_symbolic.studies.optimal_cost import optimal_cost


def _rk4(F, s, u, h, n):
    s = ca.DM(s)
    for _ in range(n):
        k1 = F(s, u)
        k2 = F(s + h / 2 * k1, u)
        k3 = F(s + h / 2 * k2, u)
        k4 = F(s + h * k3, u)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(s).ravel()


@pytest.mark.parametrize("kind", ["line", "circle", "switch"])
def test_reference_as_a_switch_at_its_phase_times_is_the_reference(kind):
    """The line, the circle and the switch written as one switch reference (symbolic phase
    times) give each reference's own values at its phase times: bit for bit, at times around
    the switch, before 0 and long after the horizon.  Another reference's phase times give
    other values (the check is not blind)."""
    ref = replace(BUILTIN["switch_nominal"].reference, kind=kind)
    t, ph = ca.SX.sym("t"), ca.SX.sym("phases", 2)
    own = ca.Function("own", [t], [ref.expression(t)])
    shared = ca.Function("shared", [t, ph], [ref.expression(t, phases=(ph[0], ph[1]))])
    times = [-0.05, 0.0, 0.013, 7.3, 14.999, 15.0, 15.001, 29.9, 61.7, 1e4]
    for tv in times:
        np.testing.assert_array_equal(np.array(shared(tv, ref.phase_times())),
                                      np.array(own(tv)), err_msg=f"{kind} at t = {tv}")
    other = {"line": "circle", "circle": "line", "switch": "line"}[kind]
    wrong = replace(ref, kind=other).phase_times()
    assert max(np.abs(np.array(shared(tv, wrong)) - np.array(own(tv))).max()
               for tv in times[1:]) > 0.1


def test_line_circle_and_switch_share_one_prediction_model(rng):
    """One F_w (so one compiled shooting interval and one RTI stage) for the three references;
    F is F_w at the scenario's phase times."""
    bms = {k: benchmark_model(BUILTIN[f"{k}_nominal"]) for k in ("line", "circle", "switch")}
    assert len({bm.F_w.serialize() for bm in bms.values()}) == 1
    assert len({tuple(bm.w) for bm in bms.values()}) == 3
    for bm in bms.values():
        for _ in range(3):
            s = np.r_[rng.uniform(-0.5, 0.5, 4), rng.uniform(-1, 1), rng.uniform(0, 30)]
            u = rng.uniform(-5, 5, 2)
            np.testing.assert_array_equal(np.array(bm.F(s, u)), np.array(bm.F_w(s, u, bm.w)))


@pytest.mark.parametrize("name", ["line_nominal", "circle_nominal", "switch_nominal"])
def test_one_sample_of_the_plant_matches_the_prediction_model(name, rng):
    """Over one sample under a held u_r, plant + observer + compensation = system (9).

    Both sides are RK4 at the plant's dt over the same 0.1 s, one in plant coordinates and
    one in the error coordinates of the prediction model; RK4 is not coordinate invariant, but
    at dt = 1 ms its local error (~dt^5) and rounding stay far below 1e-8, while the bug this
    catches (no d_nominal compensation) made them differ by 3e-2.
    """
    cfg = _scored_config(BUILTIN[name])
    bm = benchmark_model(cfg)
    sample = 0.1
    n = int(round(sample / cfg.dt))
    held = hold_function(cfg, sample=sample, dt_sim=cfg.dt)
    hold, meas_x, obs = held.hold, held.meas_x, held.observer
    for pose, u, t0 in [(cfg.pose0, (24.75, 3.28), 0.0)] + [
            (rng.uniform([-0.5, -0.5, -0.8], [0.5, 0.5, 0.8]), rng.uniform(-20, 20, 2),
             float(rng.uniform(0, 20))) for _ in range(3)]:
        xp0 = np.r_[pose, rng.uniform(-1, 1, 2) if t0 else cfg.wheel_speeds0]
        s0 = np.array(bm.state_from_plant(xp0, t0)).ravel()
        x0 = s0[:4]
        eta0 = np.ravel(obs.eta0_for(x0=x0, d_hat0=np.zeros(2)))
        _, x_plant, _ = hold(np.r_[xp0, eta0, 0.0], np.asarray(u), t0)
        # the model the solvers get: F_w at the scenario's phase times
        s_pred = _rk4(lambda s, u: bm.F_w(s, u, bm.w), s0, np.asarray(u), cfg.dt, n)
        err = np.abs(np.array(x_plant).ravel() - s_pred[:4]).max()
        assert err <= 1e-8, (name, pose, u, t0, err)
        # and the check is not blind: the uncompensated plant is far from the model
    cfg_raw = replace(cfg, controller=replace(cfg.controller, compensate_nominal=False))
    held_raw = hold_function(cfg_raw, sample=sample, dt_sim=cfg.dt)
    hold_raw, obs_raw = held_raw.hold, held_raw.observer
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    eta0 = np.ravel(obs_raw.eta0_for(x0=s0[:4], d_hat0=np.zeros(2)))
    _, x_raw, _ = hold_raw(np.r_[xp0, eta0, 0.0], np.array([24.75, 3.28]), 0.0)
    s_pred = _rk4(bm.F, s0, np.array([24.75, 3.28]), cfg.dt, n)
    assert np.abs(np.array(x_raw).ravel() - s_pred[:4]).max() > 1e-3


@pytest.mark.parametrize("name", ["circle_disturbed", "switch_nominal"])
def test_the_compiled_sampled_plant_is_the_virtual_machine_one(name, rng):
    """The RHC loop's plant (compile=True, chained calls to a compiled RK4 step) gives the
    expanded virtual-machine sample's values to rounding, with and without a disturbance.

    Tolerance 1e-12 relative to the state's size: 100 RK4 steps of an 8-state system whose
    values agree operation by operation; a wrong time, step length or held control shows at
    1e-3 and more.
    """
    cfg = _scored_config(BUILTIN[name])
    vm = hold_function(cfg, sample=0.1, dt_sim=cfg.dt).hold
    compiled = hold_function(cfg, sample=0.1, dt_sim=cfg.dt, compile=True).hold
    assert vm.is_a("SXFunction") and not compiled.is_a("SXFunction")
    for _ in range(5):
        z = np.r_[rng.uniform(-0.5, 0.5, 3), rng.uniform(2, 4, 2), rng.uniform(-1, 1, 2), 0.0]
        u, t0 = rng.uniform(-20, 20, 2), float(rng.uniform(0, 20))
        for a, b in zip(vm(z, u, t0), compiled(z, u, t0)):
            a, b = np.array(a).ravel(), np.array(b).ravel()
            assert np.all(np.isfinite(a))
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(a).max()), (name, a, b)
    # not blind: the sample from a later time differs
    assert np.abs(np.array(compiled(z, u, t0 + 0.01)[0]) - np.array(vm(z, u, t0)[0])).max() > 1e-6


def test_receding_horizon_on_the_nominal_plant_reproduces_j_star():
    """J_NMPC / J* = 1 within what separates the two, from above *and* from below.

    J* (h = 0.1 s, RK4 with 2 substeps per interval) and the closed loop (the same held
    controls, RK4 at 1 ms on the plant) differ by the prediction model's integration error;
    a 2 s horizon with the LQR tail is long enough on the line (J_NMPC / J* = 1.0000 was measured).
    Tolerance 1e-4 relative: 40x the integration error seen (~6e-7 at T = 30 s, scaled up
    for safety), and 1000x below the bug's 1.105.
    """
    cfg = replace(BUILTIN["line_nominal"], t_final=6.0)
    # one short J*: the VM
    st = CompareSettings(problem=ProblemSettings(gap_check=False, compile_j_star=False))
    bm = benchmark_model(cfg)
    design = lqr_design(cfg)
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    J = optimal_cost(cfg=cfg, s0=s0, settings=st.problem, bm=bm, design=design,
                     check_doubling=False).j_star.cost
    run = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=st)
    assert run.status == "ok"
    assert abs(run.cost / J - 1.0) < 1e-4, run.cost / J
    # the singular set is a constraint of the OCP: the closed loop stayed on its side
    assert np.all(run.x[:, 0] >= singularity_bound(cfg)[0])
