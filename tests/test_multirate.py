"""The critic updated at a lower rate than the control sample (``controller.critic_interval``).

With k = ``critic_interval`` > 1 the critic's weights are held over k control samples and
advanced by one Euler step of length k·dt (``WMRClosedLoop.critic_step``) at the samples
j = 0, k, 2k, ..., from the measurement of that sample and before its policy uses them.  What
could go wrong, and is checked here:

* k = 1 must stay the continuous law (W integrated by RK4 with the plant, no update input):
  the controller's ``W_dot`` is the engine's weight rate, not 0, and W moves at every sample;
* with k > 1 the controller step holds W (``W_dot = 0``), W changes exactly between samples
  j and j + 1 for j % k == 0, by exactly the critic step of length k·dt from sample j's
  measurement, and the policy of sample j already uses the updated weights (an off-by-one in
  the flags, an update after the policy, or h = dt instead of k·dt fail here);
* the batched loop (sample index carried in its state) and the pure-C example (its own
  counter calling ``wmr_critic_step``) do the same as the single loop;
* a bad interval is an error naming ``controller.critic_interval``.
"""

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import ParameterError
from wmr_symbolic.robot.scenarios import BUILTIN, PRESETS, scenario_from_mapping, with_preset

LINE = BUILTIN["line_nominal"]
K = 10


@pytest.fixture(scope="module")
def designed():
    """The designed preset (65 weights, nlms extrapolation, k = 10) over 0.1 s."""
    return replace(with_preset(LINE, "designed"), t_final=0.1)


def _interval(cfg, k):
    return replace(cfg, controller=replace(cfg.controller, critic_interval=k))


# ------------------------------------------------------------------------------ the setting
@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "10", None])
def test_bad_critic_interval_is_a_clear_error(bad):
    with pytest.raises(ParameterError, match=r"controller\.critic_interval: expected an integer "
                                             r">= 1.*found"):
        replace(LINE.controller, critic_interval=bad)
    with pytest.raises(ParameterError, match=r"controller\.critic_interval"):
        scenario_from_mapping({"controller": {"critic_interval": bad}} if bad is not None
                              else {"controller": {"critic_interval": 0}})


def test_bad_critic_interval_in_a_file_exits_2_and_names_it(tmp_path, capsys):
    from wmr_symbolic.cli import main
    f = tmp_path / "bad.toml"
    f.write_text('preset = "designed"\n[controller]\ncritic_interval = 0\n')
    out = tmp_path / "out"
    assert main(["simulate", "--quiet", "--config", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.critic_interval" in err[0]
    assert not out.exists()


def test_presets_and_toml_set_the_interval_and_to_dict_records_it():
    assert LINE.controller.critic_interval == 1
    assert PRESETS["designed"][1]["critic_interval"] == K
    d = with_preset(LINE, "designed")
    assert d.controller.critic_interval == K and d.to_dict()["controller"]["critic_interval"] == K
    # another preset resets it, a file overrides it key by key over the preset
    assert with_preset(d, "learned").controller.critic_interval == 1
    c = scenario_from_mapping({"preset": "designed", "controller": {"critic_interval": 4}})
    assert c.controller.critic_interval == 4 and c.controller.extrapolation.gain == "nlms"
    e = d.controller.extrapolation
    assert e.region is None and e.offsets.shape == (7, 4) and not e.trajectory_term
    assert np.all(e.offsets[:, 0] >= 0)        # no -e1 offset (kappa's singular set)


# ------------------------------------------------------------------------------ single loop
def test_interval_1_is_the_continuous_law(designed):
    """k = 1: no update input, W_dot of the controller is the engine's weight rate (nonzero),
    and W moves at every sample; k = 10: the controller holds W."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    one = WMRClosedLoop(_interval(designed, 1), jit=False)
    ten = WMRClosedLoop(designed, jit=False)
    assert one.fns.step.n_in() == 3 and one.critic_step is None and not one.multirate
    assert ten.fns.step.n_in() == 4 and ten.critic_step is not None and ten.multirate
    rng = np.random.default_rng(1)
    meas = np.r_[0.02, -0.03, 0.1, 0.4, 0.05, 0.2, 1.5, 1.4]
    ref = np.r_[0.3, 0.0, 0.5, 0.0, 0.0, 0.0]
    W = np.array(designed.W0) + 0.01 * rng.standard_normal(65)
    eta = np.r_[0.1, -0.2]
    out1 = dict(zip(one.controller.name_out(), one.controller(meas, ref, W, eta, 0.0)))
    out10 = dict(zip(ten.controller.name_out(), ten.controller(meas, ref, W, eta, 0.0)))
    x = np.array(out1["x"]).ravel()
    omega = meas[5]
    rate = np.array(one.adp.weight_rate(x, W, omega)).ravel()
    assert np.abs(rate).max() > 1e-6
    np.testing.assert_array_equal(np.array(out1["W_dot"]).ravel(), rate)
    np.testing.assert_array_equal(np.array(out10["W_dot"]).ravel(), np.zeros(65))
    np.testing.assert_array_equal(np.array(out10["tau"]), np.array(out1["tau"]))
    res = one.simulate()
    moved = np.abs(np.diff(res.W, axis=0)).max(axis=1) > 0
    assert moved.all()


def test_weights_are_held_between_updates_and_stepped_at_the_update_samples(designed,
                                                                            build_cache):
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loop = WMRClosedLoop(designed, build_cache=build_cache)       # the compiled step
    res = loop.simulate()
    assert res.status == "ok"
    steps = designed.steps
    changed = np.abs(np.diff(res.W, axis=0)).max(axis=1) > 0     # W[j + 1] != W[j]
    np.testing.assert_array_equal(np.nonzero(changed)[0], np.arange(0, steps, K))
    # each update is the critic step of length K dt from that sample's measurement
    p_true = designed.plant_params.vector()
    for j in (0, K, 5 * K):
        ref, sr, _, _ = loop.fns.signals(j * designed.dt)
        meas = np.r_[res.xp[j, 0:3],
                     np.array(loop.model.pose_rate(res.xp[j], sr, p_true)).ravel(),
                     res.xp[j, 3:5]]
        W_next = np.array(loop.critic_step(meas, ref, res.W[j], res.eta[j],
                                           K * designed.dt)).ravel()
        np.testing.assert_allclose(res.W[j + 1], W_next, rtol=1e-13, atol=1e-15)
        # a step of dt instead of K dt is far from it
        W_short = np.array(loop.critic_step(meas, ref, res.W[j], res.eta[j],
                                            designed.dt)).ravel()
        assert np.abs(W_short - res.W[j + 1]).max() > 1e-3 * np.abs(res.W[j + 1] - res.W[j]).max()
        # the policy of sample j uses the updated weights, not those before
        u_new = np.array(loop.adp.policy(res.x[j], res.W[j + 1], meas[5])).ravel()
        u_old = np.array(loop.adp.policy(res.x[j], res.W[j], meas[5])).ravel()
        np.testing.assert_allclose(res.u_r[j], u_new, rtol=1e-12, atol=1e-14)
        assert np.abs(u_old - u_new).max() > 1e3 * np.abs(res.u_r[j] - u_new).max()


def test_compiled_step_equals_virtual_machine(designed, build_cache):
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    a = WMRClosedLoop(designed, build_cache=build_cache).simulate()
    b = WMRClosedLoop(designed, jit=False).simulate()
    np.testing.assert_array_equal(a.W, b.W)
    np.testing.assert_array_equal(a.xp, b.xp)


# ------------------------------------------------------------------------------ batched loop
def test_batched_loop_equals_single_loop_with_interval_10(designed, build_cache):
    """Two runs (own gains and poses) of the batched loop, compiled and on the virtual
    machine, against WMRClosedLoop with k = 10, and they did learn."""
    from wmr_symbolic.robot.batch import BatchedClosedLoop
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    base = replace(designed, t_final=0.2)
    other = replace(base, pose0=(-0.3, -0.4, 0.2),
                    controller=replace(base.controller, observer_gain=10.0))
    refs = [WMRClosedLoop(c, build_cache=build_cache).simulate() for c in (base, other)]
    for jit in (False, True):
        bl = BatchedClosedLoop(base, jit=jit, chunk=50, build_cache=build_cache)
        res = bl.simulate(configs=[base, other])
        for i, ref in enumerate(refs):
            assert res.status[i] == ref.status == "ok"
            z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
            np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-12, atol=1e-14)
            assert res.metrics["running_cost"][i] == pytest.approx(
                ref.metrics["running_cost"], rel=1e-12)
            assert np.abs(ref.W[-1] - np.array(base.W0)).max() > 1e-3
    # the batched loop of k = 1 is another loop (the continuous law): not the same weights
    one = BatchedClosedLoop(_interval(base, 1), jit=False, chunk=50).simulate(
        configs=[_interval(base, 1)])
    assert np.abs(one.z_final[0, 5:70] - res.z_final[0, 5:70]).max() > 1e-6


# ------------------------------------------------------------------------------ C export
def test_c_example_loop_equals_python_loop_with_interval_10(designed, build_cache, tmp_path):
    """``wmr codegen`` of the designed preset exports ``wmr_critic_step`` (and records the
    interval); its pure-C closed loop calls it every 10th sample and follows the Python loop;
    the guarded example runs the same plant."""
    import json

    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies import c_folder
    out = tmp_path / "generated"
    # the round-trip check of every function (check=True) is tested with the default folder;
    # here the closed loop of the C example is the check
    manifest = c_folder.write_codegen(out_dir=out, config=designed, variants={},
                                      cache=build_cache, check=False)
    assert "wmr_critic_step" in manifest["functions"]
    written = json.loads((out / "wmr.json").read_text())
    assert written["critic_interval"]["wmr_"] == {"interval": K, "function": "wmr_critic_step"}
    ins = [e["name"] for e in manifest["functions"]["wmr_critic_step"]["inputs"]]
    assert ins == ["meas", "ref", "W", "eta", "h"]
    res = WMRClosedLoop(designed, build_cache=build_cache).simulate()
    exe = c_folder.build_example(generated_dir=out, out_dir=tmp_path / "example")
    C = c_folder.run_example(exe, out_csv=tmp_path / "trajectory.csv")
    assert C.shape == (designed.steps + 1, 1 + 73)
    for name, cols in (("xp", slice(1, 6)), ("W", slice(6, 71)), ("eta", slice(71, 73))):
        assert np.abs(C[:, cols] - getattr(res, name)).max() <= 1e-9, name
    assert np.abs(C[:, 73] - res.J).max() <= 1e-9
    changed = np.abs(np.diff(C[:, 6:71], axis=0)).max(axis=1) > 0
    np.testing.assert_array_equal(np.nonzero(changed)[0], np.arange(0, designed.steps, K))
    g = c_folder.build_guarded_example(generated_dir=out, out_dir=tmp_path / "guarded")
    G = c_folder.run_example(g, out_csv=tmp_path / "guarded.csv")
    assert G.shape[0] == designed.steps and set(np.unique(G[:, -1])) <= {0.0}
    src = (out / "example" / "guarded.c").read_text()
    assert src.count("k % CRITIC_INTERVAL == 0 && critic_update(meas, ref, W, eta)") == 1


def test_c_export_of_interval_1_has_no_critic_step():
    from wmr_symbolic.studies import c_export
    from wmr_symbolic.studies.c_folder import example_source
    loop = c_export.export_loop(replace(LINE, t_final=0.1))
    funcs = c_export.build_functions(loop=loop, variants={}, rewrite=False)
    assert list(funcs) == list(c_export.FUNCTION_NAMES)
    src = example_source(loop=loop, digest="0" * 64)
    assert "critic_update" not in src and "CRITIC_INTERVAL" not in src
