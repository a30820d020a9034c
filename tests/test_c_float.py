"""Single-precision C: the text rewrite, the floor, the float build against double."""

import numpy as np
import pytest

from wmr_symbolic.engines import cfloat
from wmr_symbolic.engines.build import CodegenError, run_compiler
from wmr_symbolic.engines.extrapolation import REGULARIZATION_FLOORS

TEXT = """/* CasADi 3.8.2. */
#if __STDC_VERSION__ < 199901L
casadi_real casadi_fmax(casadi_real x, casadi_real y) { return fmax(x, y); }
#endif
static int f(const casadi_real** arg, casadi_real** res) {
  casadi_real a0, a1;
  a0=1.0000000000000001e-01;
  a1=sin(a0); a1=sqrt(a1); a0=casadi_fmax(a1,a0);
  a1=2.2250738585072014e-308;
  const char* s = "1.5 sin(";
  return 0;
}
"""


def test_float_functions_and_literals():
    out, stats = cfloat.single_precision_text(TEXT, floors={REGULARIZATION_FLOORS["double"]:
                                                            REGULARIZATION_FLOORS["single"]})
    assert "sinf(a0)" in out and "sqrtf(a1)" in out and "fmaxf(x, y)" in out
    assert "casadi_fmax(a1,a0)" in out            # an identifier ending in a name stays
    assert "a0=1.e-01f;" in out and "CasADi 3.8.2." in out and '"1.5 sin("' in out
    assert "e-308" not in out and stats["floors"] == {"2.2250738585072014e-308": "1.2924697e-26f"}


def test_constant_without_float_is_an_error():
    with pytest.raises(CodegenError, match="2.2250738585072014e-308"):
        cfloat.single_precision_text(TEXT)


def test_single_floor_keeps_eps_normal():
    """epsilon_S = eps * floor must be a normal float for the smallest allowed eps = 1e-12."""
    assert np.float32(1e-12) * np.float32(REGULARIZATION_FLOORS["single"]) >= np.finfo(
        np.float32).tiny
    assert REGULARIZATION_FLOORS["double"] == np.finfo(float).tiny   # the double graph's value


# the single-precision folder of the session (conftest.float_folder), with test_c_target's
# tests on one pytest-xdist worker (--dist loadgroup): the folder is built once
pytestmark = pytest.mark.xdist_group("float_folder")


@pytest.fixture
def single(float_folder):
    return float_folder


def test_float_code_compiles_under_double_promotion_warnings(single, tmp_path):
    folder, m, _ = single
    assert m["precision"] == "single" and m["options"]["casadi_int"] == "int"
    text = (folder / "wmr.c").read_text()
    assert "e-308" not in text and "sin(" not in text.replace("sinf(", "")
    for src in ("wmr.c", "wmr_guard.c"):
        run_compiler(["cc", "-std=c99", "-pedantic", "-Wall", "-Wextra", *cfloat.FLOAT_WARNINGS,
                      "-Werror", "-O2", f"-I{folder}", "-c", folder / src, "-o",
                      tmp_path / (src + ".o")], what=f"compiling {src}")


def test_float_torque_error_targets(single, tmp_path):
    from wmr_symbolic.studies.c_float import float_errors
    folder, m, funcs = single
    margins = {"wmr_": m["parameters"]["guard"]["det_kappa_margin"],
               "wmr_learned_": m["parameters"]["variants"]["learned"]["guard"]["det_kappa_margin"]}
    names = ("wmr_controller_step", "wmr_learned_controller_step", "wmr_controller_update")
    e = float_errors(folder, {n: funcs[n] for n in names} | {
        "wmr_learned_controller_update": funcs["wmr_learned_controller_update"]}, manifest=m,
        n_samples=2000, det_kappa_margin=margins)
    for n in ("wmr_controller_step", "wmr_learned_controller_step"):
        assert e[n]["tau"]["median"] <= 1e-6 and e[n]["tau"]["p99"] <= 1e-5
        assert e[n]["near_singular"]["n"] > 0          # the singular set is sampled, apart


def test_float_loop_harness_with_the_double_controller_is_the_simulator(build_cache):
    """The harness of the float closed loop (measurement, plant, cost, RK4 around a controller
    function) given the double controller reproduces WMRClosedLoop to rounding."""
    import dataclasses

    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN, with_preset
    from wmr_symbolic.studies.c_float import _loop_with_controller
    cfg = dataclasses.replace(with_preset(BUILTIN["switch_disturbed"], "learned"), t_final=2.0)
    loop = WMRClosedLoop(cfg, build_cache=build_cache)
    Z1, M1, _ = loop.trajectory()
    Z2, M2, _ = _loop_with_controller(loop, loop.controller).trajectory()
    assert Z1.shape == Z2.shape and np.abs(Z1 - Z2).max() < 1e-10 and np.abs(M1 - M2).max() < 1e-9


def test_float_loop_harness_with_a_multirate_critic_is_the_simulator(build_cache):
    """The same harness with the double controller and the loop's double critic step on the
    designed preset (multi-rate critic: W advanced by the critic step at its samples, held in
    between) reproduces WMRClosedLoop to rounding, W included."""
    import dataclasses

    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN, with_preset
    from wmr_symbolic.studies.c_float import _loop_with_controller
    cfg = dataclasses.replace(with_preset(BUILTIN["switch_disturbed"], "designed"), t_final=2.0)
    loop = WMRClosedLoop(cfg, build_cache=build_cache)
    assert loop.multirate
    Z1, M1, _ = loop.trajectory()
    Z2, M2, _ = _loop_with_controller(loop, loop.controller,
                                      critic_step=loop.critic_step).trajectory()
    W = loop.layout.W
    assert np.abs(Z1[W, -1] - Z1[W, 0]).max() > 1e-6    # the critic really learned
    assert Z1.shape == Z2.shape and np.abs(Z1 - Z2).max() < 1e-10 and np.abs(M1 - M2).max() < 1e-9


@pytest.fixture
def designed_library(single, build_cache):
    """The float library of the designed preset (multi-rate critic) and a short disturbed
    switch with that preset."""
    import dataclasses

    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN, with_preset
    from wmr_symbolic.studies.c_export import default_variants, export_config
    from wmr_symbolic.studies.c_float_steps import float_library
    folder, m, _ = single
    exported = default_variants(with_preset(export_config(None), "paper"))["designed"]
    fl = float_library(folder, manifest=m, configs={"wmr_designed_": exported},
                       build_cache=build_cache)
    cfg = dataclasses.replace(with_preset(BUILTIN["switch_disturbed"], "designed"), t_final=0.5)
    return fl, WMRClosedLoop(cfg, build_cache=build_cache)


def test_float_loops_advance_w_by_the_float_critic_step(designed_library):
    """Both float closed loops of a multi-rate critic advance W by the float build's
    critic_step: W after the first sample (a critic update at t = 0, W held by the step) is
    the float critic step's output exactly, which differs from the double critic step's."""
    import casadi as ca

    from wmr_symbolic.robot.plant import measurement
    from wmr_symbolic.studies.c_float_host import run_step
    fl, loop = designed_library
    lay, cfg = loop.layout, loop.config
    z0 = loop.z0()
    ref, sr = loop.fns.signals(0.0)[:2]
    meas = measurement(ca.DM(z0[lay.xp]), sr, ca.DM(cfg.plant_params.vector()))
    args = (meas, ref, z0[lay.W], z0[lay.eta], loop.critic_interval * cfg.dt)
    w_float = np.array(fl["wmr_designed_critic_step"](*args)).ravel()
    w_double = np.array(loop.critic_step(*args)).ravel()
    assert np.abs(w_float - w_double).max() > 0            # the two steps are distinguishable
    assert np.abs(w_float - w_double).max() < 1e-5 * np.abs(w_double).max()
    for step in ("float_rk4_step", "float_sampled_step"):
        res = run_step(loop, fl["wmr_designed_" + step], method=step)
        assert res.status == "ok"
        assert np.array_equal(res.W[1], w_float), step
        # held until the next update sample, then advanced again
        k = loop.critic_interval
        assert np.array_equal(res.W[k], w_float) and not np.array_equal(res.W[k + 1], w_float)


def test_compiled_float_loop_is_the_uncompiled_harness(designed_library):
    """The compiled loop step of the library (float controller and critic step, double plant)
    gives the run of the same step evaluated by CasADi's virtual machine."""
    from wmr_symbolic.studies.c_float import _loop_with_controller
    from wmr_symbolic.studies.c_float_host import scenario_step
    from wmr_symbolic.studies.c_float_loop import sampled_step
    fl, loop = designed_library
    Z1, M1, _ = _loop_with_controller(loop, fl["wmr_designed_controller_step"],
                                      critic_step=fl["wmr_designed_critic_step"]).trajectory()
    for generic, vm in (("float_rk4_step", Z1), ("float_sampled_step", None)):
        other = __import__("copy").copy(loop)
        other.__dict__.pop("horizon", None)
        from wmr_symbolic.robot.closedloop import StepFunctions
        other.fns = StepFunctions(rhs=loop.fns.rhs, signals=loop.fns.signals,
                                  step=scenario_step(loop, fl["wmr_designed_" + generic]))
        Z, _, _ = other.trajectory()
        if vm is None:
            other.fns = StepFunctions(rhs=loop.fns.rhs, signals=loop.fns.signals,
                                      step=sampled_step(
                                          loop, update=fl["wmr_designed_controller_update"],
                                          step=fl["wmr_designed_controller_step"],
                                          critic_step=fl["wmr_designed_critic_step"]))
            vm = other.trajectory()[0]
        assert Z.shape == vm.shape and np.abs(Z - vm).max() <= 1e-12 * max(1, np.abs(vm).max())
        assert np.abs(Z[:, -1] - Z[:, 0]).max() > 1e-3      # the loop really ran


def test_float_closed_loop_targets(single, build_cache):
    """The float controller driving the double plant: same status and outcome, cost within
    1e-3 relative, final tracking error within 0.1 mm (the three presets, the disturbed
    switch; the designed preset with the float critic step)."""
    from wmr_symbolic.studies.c_export import default_variants, export_config
    from wmr_symbolic.robot.scenarios import with_preset
    from wmr_symbolic.studies.c_float import LOOP_TARGETS, closed_loop_table
    folder, m, _ = single
    cfg = with_preset(export_config(None), "paper")
    variants = default_variants(cfg)
    rows = closed_loop_table(folder, manifest=m, configs={
        "wmr_": cfg, "wmr_learned_": variants["learned"],
        "wmr_designed_": variants["designed"]},
        scenarios=["switch_disturbed"], build_cache=build_cache)
    assert [r["preset"] for r in rows] == ["paper", "learned", "designed"]
    for r in rows:
        assert r["status"] == ("ok", "ok") and r["outcome"][0] == r["outcome"][1]
        assert r["cost_rel"] <= LOOP_TARGETS["cost_rtol"]
        assert r["final_error_diff"] <= LOOP_TARGETS["final_error_atol"]
        assert r["cost_rel"] > 0      # the float controller really ran (not the double one)
        assert r["met"]


def test_float_sampled_loop_targets(single, build_cache):
    """The float controller_update once per sample (torque held, float W and eta carried from
    call to call) against the same sampled loop with the double controller_update: the targets
    of the float closed loop (the three presets, the disturbed switch); and the double sampled loop
    against the simulator's double run: the same status, the cost and the final error within
    the zero-order-hold difference (measured: 2.5e-4 and 8.4e-4 relative, ~1 um), not equal
    (the torque is really held, W and eta really updated once per sample)."""
    from wmr_symbolic.robot.scenarios import with_preset
    from wmr_symbolic.studies.c_export import default_variants, export_config
    from wmr_symbolic.studies.c_float_loop import SAMPLED_TARGETS, sampled_table
    folder, m, _ = single
    cfg = with_preset(export_config(None), "paper")
    variants = default_variants(cfg)
    rows = sampled_table(folder, manifest=m, configs={
        "wmr_": cfg, "wmr_learned_": variants["learned"],
        "wmr_designed_": variants["designed"]},
        scenarios=["switch_disturbed"], build_cache=build_cache)
    assert [r["preset"] for r in rows] == ["paper", "learned", "designed"]
    for r in rows:
        assert r["status"] == ("ok", "ok") and r["outcome"][0] == r["outcome"][1]
        assert r["cost_rel"] <= SAMPLED_TARGETS["cost_rtol"]
        assert r["final_error_diff"] <= SAMPLED_TARGETS["final_error_atol"]
        assert r["cost_rel"] > 0      # the float controller really ran (not the double one)
        assert r["met"]
        assert r["simulator_status"] == r["status"][0]
        assert 1e-5 < r["hold_cost_rel"] <= 2e-3
        assert r["hold_final_error_diff"] <= 1e-5
