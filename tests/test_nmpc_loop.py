"""The compiled NMPC closed loop (robot/nmpc_loop.py, studies/bench_nmpc.py) against the Python
receding-horizon loop of the comparison."""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.robot.batch_inputs import N_THETA
from wmr_symbolic.robot.held_plant import held_theta
from wmr_symbolic.robot.nmpc_loop import NMPCLoop
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.bench_nmpc import bench_nmpc, compiled_rhc_loop
from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design, lqr_guess
from wmr_symbolic.studies.compare import rhc_closed_loop
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.compare_study import cached_rhc_run

# the scenario and run length of ``wmr bench``'s NMPC figure (one library for both)
CFG = replace(BUILTIN["circle_disturbed"], t_final=10.0)
X0, Y0, TH0 = CFG.pose0


@pytest.fixture(scope="module")
def problem():
    return benchmark_model(CFG), lqr_design(CFG), CompareSettings()


@pytest.fixture(scope="module")
def compiled(problem, build_cache):
    bm, design, st = problem
    return compiled_rhc_loop(cfg=CFG, bm=bm, design=design, settings=st, width=4,
                             build_cache=build_cache)


def test_cost_equals_the_python_receding_horizon(problem, compiled):
    """The same closed loop two ways: cost, trajectory, outcome and convergence time of the
    compiled loop are those of ``cached_rhc_run`` from the same poses.

    Tolerance 1e-8 relative on the cost (seen: up to 4e-11): the only difference is HPIPM's
    stopping tolerance (1e-8 on its residuals) against the exact Riccati step, whose control
    differences (~1e-8 N m) the closed loop carries over 100 samples."""
    from wmr_symbolic.robot.outcome import convergence_time
    bm, design, st = problem
    poses = [CFG.pose0, (X0, Y0 - 1.0, TH0 + 1.5), (X0 + 1.0, Y0, TH0 + 3.14)]
    runs = compiled.run(poses)
    memo = {}
    for pose, run in zip(poses, runs):
        ref = cached_rhc_run(cfg=CFG, bm=bm, design=design, settings=st, pose0=pose, cache=memo)
        assert ref.status == run.status == "ok"
        assert abs(run.cost / ref.cost - 1.0) < 1e-8, (pose, run.cost, ref.cost)
        assert abs(run.running_cost / ref.running_cost - 1.0) < 1e-8
        np.testing.assert_allclose(run.x, ref.x, rtol=0, atol=1e-8)
        np.testing.assert_allclose(run.u_r, ref.u_r, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(run.t, ref.t)
        tc = convergence_time(ref.t, np.hypot(ref.x[:, 0], ref.x[:, 1]), finished=True)
        assert run.convergence_time == tc and run.outcome == "ok"
        assert run.final_error < 0.02
    assert len({round(r.cost, 6) for r in runs}) == 3    # three different runs


def test_saturated_actuator_runs_on_in_both_loops(problem, compiled):
    """A far pose whose torques exceed the bound: with the default ``"saturate"`` actuator
    neither loop stops; both finish with the same cost, the compiled loop's peak torque *is* the
    bound (clipped) and it reports the time spent there (> 0, at most the run)."""
    bm, design, st = problem
    pose = (X0, Y0 - 4.0, TH0 + 1.5)
    run = compiled.run([pose])[0]
    ref = rhc_closed_loop(cfg=CFG, bm=bm, design=design, settings=st, pose0=pose)
    assert CFG.controller.actuator == "saturate"
    assert run.status == ref.status == "ok"
    assert abs(run.cost / ref.cost - 1.0) < 1e-8
    assert run.peak_torque == CFG.controller.torque_bound
    assert 0.0 < run.saturation_time < CFG.t_final
    own = compiled.run([CFG.pose0])[0]
    assert own.saturation_time == 0.0 and own.peak_torque < CFG.controller.torque_bound


def test_torque_bound_stops_both_loops_alike_with_the_stop_actuator(problem):
    """``actuator = "stop"`` (virtual machine, 1 s): both loops stop at the same sample with the
    same message; no time counts as saturated."""
    bm, design, st = problem
    cfg = replace(CFG, t_final=1.0,
                  controller=replace(CFG.controller, actuator="stop"))
    pose = (X0, Y0 - 4.0, TH0 + 1.5)
    comp = compiled_rhc_loop(cfg=cfg, bm=bm, design=design, settings=st, compile=False)
    run = comp.run([pose])[0]
    ref = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=st, pose0=pose)
    assert run.status == ref.status == "torque_bound"
    assert run.failure == ref.failure
    assert run.cost is None and run.outcome == "torque_bound"
    assert len(run.x) == len(ref.x)
    assert run.saturation_time == 0.0


def test_qp_failures_stop_the_run(problem, compiled):
    """A pose beyond the singularity bound of the OCP (e_p1 < kappa_margin - L at t = 0): the
    bounded QP has another solution than the Riccati step, so the run stops with
    ``solver_failed`` (``bound_active``) at the first sample, its control never applied.  A pose
    where the linearisation is not finite stops with ``qp_non_finite_data`` in both loops (the
    Python loop's HPIPM raised a RuntimeError there)."""
    bm, design, st = problem
    beyond, nan = (X0 + 0.6, Y0, TH0), (X0, Y0 - 4.0, TH0)
    ok = compiled.run([CFG.pose0])[0]
    r1, r2 = compiled.run([beyond, nan])
    assert ok.status == "ok"
    assert r1.status == "solver_failed" and "'bound_active' at t = 0 s" in r1.failure
    assert r2.status == "solver_failed" and "'qp_non_finite_data'" in r2.failure
    for r in (r1, r2):
        assert r.cost is None and r.outcome == "solver_failed"
        assert r.x.shape == (1, 4) and r.u_r.shape == (0, 2)
    py = rhc_closed_loop(cfg=CFG, bm=bm, design=design, settings=st, pose0=nan)
    assert py.status == "solver_failed" and "'qp_non_finite_data'" in py.failure
    assert py.cost is None and len(py.x) == 1


def test_non_finite_plant_state_and_run_inputs():
    """The loop in the virtual machine with a run input of ``rhs`` after ``theta``: ``p = 1``
    makes the plant state infinite from t = 0.45 s, so the run stops with ``non_finite_state``
    after the sample from 0.4 s; ``p = 0`` is the scenario's plant and finishes."""
    cfg = replace(CFG, t_final=1.0)
    bm, design, st = benchmark_model(cfg), lqr_design(cfg), CompareSettings()
    base = compiled_rhc_loop(cfg=cfg, bm=bm, design=design, settings=st, compile=False)
    z, u, t, p = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t"), ca.SX.sym("p")
    th = ca.SX.sym("theta", N_THETA)
    zd, x, tm, ex = base.plant.rhs(z, u, t, th)
    bad = zd + ca.if_else(ca.logic_and(p > 0, t > 0.45), np.inf, 0.0) * ca.DM.ones(8)
    rhs = ca.Function("bad_rhs", [z, u, t, th, p], [bad, x, tm, ex],
                      ["z", "u_r", "t", "theta", "p"], ["z_dot", "x", "tau_max", "tau_excess"])
    lp = base.loop
    loop = NMPCLoop(rti=lp.rti, rhs=rhs, w=bm.w, P=design.P, sample=0.1, dt_sim=cfg.dt,
                    t_final=1.0, actuator="saturate", width=2, compile=False)
    ref = base.run([cfg.pose0])[0]
    theta = held_theta(base.config)
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    z0, x0 = (np.array(a).ravel() for a in base.plant.initial(xp0, cfg.d_hat0, theta))
    s0 = loop.measured_state(z0, [theta, np.zeros(1)])
    np.testing.assert_allclose(s0[:4], x0, rtol=0, atol=1e-14)
    X, U = lqr_guess(base.rollout, s0, h=0.1, lower=base.lower)
    zbar0 = lp.rti.iterate(x=X, u=U)
    good, broken = loop.run(z0=np.vstack([z0, z0]), zbar0=np.vstack([zbar0, zbar0]),
                            params=[np.vstack([theta, theta]), np.array([[0.0], [1.0]])])
    assert good.status == "ok" and good.cost == pytest.approx(ref.cost, rel=1e-12)
    assert broken.status == "non_finite_state"
    assert broken.failure == "plant state non-finite at t = 0.5 s"
    assert len(broken.x) == 5 and np.all(np.isfinite(broken.x))


def test_loop_arguments_are_checked(compiled):
    lp = compiled.loop
    with pytest.raises(ParameterError, match="t_final"):
        NMPCLoop(rti=lp.rti, rhs=lp.rhs, w=lp.w[:2], P=lp.P, sample=0.1, dt_sim=lp.dt_sim,
                 t_final=1.05, actuator="saturate", compile=False)
    with pytest.raises(ParameterError, match="sample"):
        NMPCLoop(rti=lp.rti, rhs=lp.rhs, w=lp.w[:2], P=lp.P, sample=0.2, dt_sim=lp.dt_sim,
                 t_final=1.0, actuator="saturate", compile=False)
    with pytest.raises(ConfigError, match="actuator"):
        NMPCLoop(rti=lp.rti, rhs=lp.rhs, w=lp.w[:2], P=lp.P, sample=0.1, dt_sim=lp.dt_sim,
                 t_final=1.0, actuator="clip", compile=False)
    with pytest.raises(WMRTypeError, match="rhs"):
        NMPCLoop(rti=lp.rti, rhs=compiled.plant.observer.d_hat, w=lp.w[:2], P=lp.P,
                 sample=0.1, dt_sim=lp.dt_sim, t_final=1.0, actuator="stop", compile=False)


def test_bench_reports_both_loops(build_cache):
    """The benchmark runs both loops on the same poses: the costs agree (the same tolerance as
    above) and the figures are rates, not a timing assertion."""
    r = bench_nmpc(n_runs=2, width=4, build_cache=build_cache)
    assert r["statuses"]["python"] == r["statuses"]["compiled"] == ["ok", "ok"]
    assert r["cost_rel_diff_max"] < 1e-8
    assert r["samples"] == 100 and r["compiled"]["runs_per_cpu_s"] > 0


def test_nominal_compensation_on_and_off_share_one_loop(problem, compiled, monkeypatch):
    """``compensate_nominal`` is a run input of the held plant: the one compiled loop (built for
    the scored scenario) runs it on and off from one pose.  On is ``compiled.run`` of the
    scenario bit for bit; off equals the Python receding horizon of the uncompensated
    configuration (``rhc_closed_loop`` with its forcing of the compensation taken out, so
    that its sampled plant, ``hold_function``, is built with the setting off at compile time)
    to the tolerance of test_cost_equals_the_python_receding_horizon; the two costs differ in
    the second digit, so a loop that ignored the input fails."""
    from wmr_symbolic.studies import compare
    from wmr_symbolic.studies.bench_nmpc import nmpc_compile_key
    bm, design, st = problem
    pose = (X0, Y0 - 0.5, TH0 + 0.5)
    on = replace(compiled.config, pose0=pose)
    off = replace(on, controller=replace(on.controller, compensate_nominal=False))
    assert on.controller.compensate_nominal
    assert nmpc_compile_key(on) == nmpc_compile_key(off)
    r_on, r_off = compiled.run_configs([on, off])
    own = compiled.run([pose])[0]
    assert r_on.cost == own.cost and np.array_equal(r_on.x, own.x)
    monkeypatch.setattr(compare, "_scored_config",
                        lambda cfg, *, pose0=None: replace(cfg, pose0=tuple(pose0)))
    ref = compare.rhc_closed_loop(cfg=off, bm=bm, design=design, settings=st, pose0=pose)
    assert ref.status == r_off.status == r_on.status == "ok"
    assert abs(r_off.cost / ref.cost - 1.0) < 1e-8, (r_off.cost, ref.cost)
    np.testing.assert_allclose(r_off.x, ref.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(r_off.u_r, ref.u_r, rtol=0, atol=1e-6)
    assert abs(r_off.cost / r_on.cost - 1.0) > 1e-2, (r_off.cost, r_on.cost)
