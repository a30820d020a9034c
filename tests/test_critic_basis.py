"""The critic's basis as a design choice through every layer (wmr_symbolic.robot.critic).

TOML ``[controller.critic]`` and its errors, the default initial weights of each basis, the
state layout of the closed loops, the 65-weight designed critic in the single loop (against the
frozen policy the comparison scored before), in the batched loop (against the single loop) and
in the C export (the pure-C closed loop against the Python one).
"""

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.robot.critic import (
    DEFAULT_W0,
    CriticSpec,
    basis_of,
    designed_critic,
    lqr_weights,
)
from wmr_symbolic.robot.plant import state_layout
from wmr_symbolic.robot.scenarios import BUILTIN, PRESETS, scenario_from_mapping, with_preset

LINE = BUILTIN["line_nominal"]


def _rich(**controller):
    """line_nominal with the degree 2-4 basis (65 weights) and the given controller changes."""
    return scenario_from_mapping({"controller": {"critic": {"degrees": [2, 3, 4]}, **controller}})


# ------------------------------------------------------------------------------ TOML, defaults
def test_default_is_the_quadratic_basis_in_its_order_with_todays_weights():
    """No [controller.critic]: 10 weights in quadratic_basis order and W0 = DEFAULT_W0 for the
    paper and learned presets; the same ten monomials as exponent rows are the same basis."""
    from wmr_symbolic.engines.basis import quadratic_basis
    spec = LINE.controller.critic
    assert spec.quadratic and spec.n_weights == 10 and spec.labels == quadratic_basis(4).labels
    for preset in ("paper", "learned"):
        assert with_preset(LINE, preset).W0 == DEFAULT_W0
    rows = [list(r) for r in (np.eye(4, dtype=int)[:, None] + np.eye(4, dtype=int)[None]
                               ).reshape(16, 4).tolist()]
    rows = [r for k, r in enumerate(rows) if k // 4 <= k % 4]    # (i, j), i <= j: its order
    cfg = scenario_from_mapping({"controller": {"critic": {"monomials": rows}}})
    assert cfg.controller.critic.quadratic and cfg.W0 == DEFAULT_W0
    # a reordered list is another basis (LQR weights by default), not the quadratic one
    other = scenario_from_mapping({"controller": {"critic": {"monomials": rows[::-1]}}})
    assert not other.controller.critic.quadratic and other.W0 != DEFAULT_W0


def test_toml_degrees_and_monomials_give_their_basis_and_lqr_weights():
    cfg = _rich()
    spec = cfg.controller.critic
    assert spec.n_weights == 65 == len(cfg.W0) == basis_of(spec).size
    assert spec.labels[:3] == ("x1^2", "x1*x2", "x1*x3") and spec.labels[-1] == "x4^4"
    # W0: the LQR weights on the quadratic part (P at the reference yaw rate), zero elsewhere
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    P = lqr_design(cfg).P
    np.testing.assert_allclose(cfg.W0[:10], basis_of(CriticSpec()).weights_from_matrix(P),
                               rtol=1e-12)
    assert not any(cfg.W0[10:])
    mono = scenario_from_mapping({"controller": {"critic": {
        "monomials": [[2, 0, 0, 0], [0, 0, 3, 0], [1, 1, 1, 1]]}}, "initial": {
        "weights": [1.0, 2.0, 3.0]}})
    assert mono.controller.critic.labels == ("x1^2", "x3^3", "x1*x2*x3*x4")
    assert mono.W0 == (1.0, 2.0, 3.0)
    # the monomial's index tuples are those of engines.basis
    assert basis_of(mono.controller.critic).monomials == ((0, 0), (2, 2, 2), (0, 1, 2, 3))


@pytest.mark.parametrize("table, error, message", [
    ({"degrees": [2], "monomials": [[2, 0, 0, 0]]}, ConfigError, "exactly one of"),
    ({"degrees": [1, 2]}, ParameterError, r"controller.critic.degrees: expected distinct "
                                          r"integers >= 2, found \[1, 2\]"),
    ({"degrees": [2, 2]}, ParameterError, "distinct"),
    ({"degrees": "2"}, WMRTypeError, "controller.critic.degrees: expected a list"),
    ({"degrees": [2.5]}, WMRTypeError, "list of integers"),
    ({"monomials": [[2, 0, 0]]}, ParameterError, r"monomials\[0\]: expected 4 exponents"),
    ({"monomials": [[1, 0, 0, 0]]}, ParameterError, "total degree >= 2"),
    ({"monomials": [[2, 0, 0, 0], [2, 0, 0, 0]]}, ParameterError, r"\[2, 0, 0, 0\] twice"),
    ({"design": 1}, WMRTypeError, "controller.critic.design: expected true or false"),
    ({"degree": [2]}, ConfigError, "degree"),
])
def test_bad_critic_tables_name_the_key(table, error, message):
    with pytest.raises(error, match=message) as info:
        scenario_from_mapping({"controller": {"critic": table}}, source="f.toml")
    assert "controller.critic" in str(info.value)


def test_weights_must_match_the_basis():
    with pytest.raises(ParameterError, match=r"initial.weights: expected 65 weights .* found 10"):
        scenario_from_mapping({"controller": {"critic": {"degrees": [2, 3, 4]}},
                               "initial": {"weights": list(DEFAULT_W0)}})
    with pytest.raises(ParameterError, match=r"expected 10 weights .* found 65"):
        replace(LINE, W0=(0.0,) * 65)
    # a basis without every quadratic monomial has no LQR default: the weights must be given
    with pytest.raises(ConfigError, match="quadratic monomial.*give \\[initial\\] weights"):
        scenario_from_mapping({"controller": {"critic": {"monomials": [[2, 0, 0, 0]]}}})


def test_preset_critic_is_overridden_key_by_key_and_sets_its_weights():
    """preset = "designed" with [controller.critic] degrees = [2, 3] keeps the preset's
    design = true (the weights are the design for that basis) and its extrapolation."""
    d = with_preset(LINE, "designed")
    assert d.controller.critic == PRESETS["designed"][1]["critic"] and len(d.W0) == 65
    np.testing.assert_array_equal(d.W0, designed_critic(d)[0].W)
    cfg = scenario_from_mapping({"preset": "designed", "controller": {"critic": {
        "degrees": [2, 3]}}})
    assert cfg.controller.critic == CriticSpec(degrees=(2, 3), design=True)
    assert cfg.controller.extrapolation == d.controller.extrapolation and len(cfg.W0) == 30
    np.testing.assert_array_equal(cfg.W0, designed_critic(cfg)[0].W)
    # back to the paper preset: the quadratic basis and its default weights
    assert with_preset(d, "paper").W0 == DEFAULT_W0
    # designing twice is one design (kept per process)
    assert designed_critic(with_preset(LINE, "designed")) is designed_critic(d)
    # a designed start differs from the LQR one on the rich part
    assert np.abs(np.array(d.W0[10:])).max() > 1e-3
    assert np.abs(lqr_weights(d, d.controller.critic)[10:]).max() == 0.0


def test_state_layout_of_10_and_65_weights():
    for n, nz in ((10, 18), (65, 73)):
        lay = state_layout(n)
        stops = [0] + [b.stop for b in lay.blocks.values()]
        assert [b.start for b in lay.blocks.values()] == stops[:-1] and stops[-1] == lay.nz == nz
        assert (lay.W.stop - lay.W.start, lay.eta.start, lay.J) == (n, 5 + n, 7 + n)
        assert len(lay.labels(["w"] * n)) == nz
    with pytest.raises(ParameterError, match="n_weights"):
        state_layout(0)


# ------------------------------------------------------------------------------ the closed loops
@pytest.fixture(scope="module")
def designed():
    return with_preset(LINE, "designed")


def test_frozen_designed_loop_equals_the_designed_policy_loop(designed, build_cache):
    """The 65-weight critic frozen at its designed W0 in the closed loop (W in the state) and
    its frozen policy (19) as a replacement policy in the quadratic loop are the same
    controller: the same scored cost to 1e-9 (a wrong weight order or basis gives another)."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    from wmr_symbolic.studies.designed_critic import design_critic
    cfg = replace(designed, t_final=5.0)
    lqr = lqr_design(cfg)
    frozen = _scored_config(cfg, learning=False)
    frozen = replace(frozen, controller=replace(frozen.controller, extrapolation=None))
    loop = WMRClosedLoop(frozen, build_cache=build_cache)
    assert loop.layout.nz == 73
    a = closed_loop_cost(loop=loop, design=lqr)
    dc = design_critic(cfg=cfg, design=lqr)
    quad = _scored_config(replace(LINE, t_final=5.0), learning=False)
    b = closed_loop_cost(loop=WMRClosedLoop(quad, policy=dc.policy, build_cache=build_cache),
                         design=lqr)
    assert a.status == b.status == "ok"
    assert a.cost == pytest.approx(b.cost, rel=1e-9)
    np.testing.assert_array_equal(a.final_weights, designed.W0)      # frozen: W unchanged
    # and it is not the LQR-started critic (the same loop from the LQR weights)
    c = closed_loop_cost(loop=loop.with_initial_state(
        W0=lqr_weights(cfg, cfg.controller.critic)), design=lqr)
    assert abs(c.cost - a.cost) > 1e-4 * a.cost


def test_batched_loop_equals_single_loop_with_65_weights(designed, build_cache):
    """The designed preset learning (gradient extrapolation, 65 weights in the state) in the
    batched loop, two runs with other gains and poses, against WMRClosedLoop."""
    from wmr_symbolic.robot.batch import BatchedClosedLoop
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    base = replace(designed, t_final=1.0)
    other = replace(base, pose0=(-0.3, -0.4, 0.2),
                    controller=replace(base.controller, alpha1=0.5, observer_gain=10.0))
    bl = BatchedClosedLoop(base, build_cache=build_cache, chunk=250)
    assert bl.layout.nz == 73
    res = bl.simulate(configs=[base, other])
    for i, c in enumerate((base, other)):
        ref = WMRClosedLoop(c, build_cache=build_cache).simulate()
        assert res.status[i] == ref.status == "ok"
        z_ref = np.r_[ref.xp[-1], ref.W[-1], ref.eta[-1], ref.J[-1]]
        np.testing.assert_allclose(res.z_final[i], z_ref, rtol=1e-9, atol=1e-12)
        assert np.abs(ref.W[-1] - np.array(c.W0)).max() > 1e-9    # the critic did learn
    with pytest.raises(Exception, match="W0"):
        bl.simulate(inputs={**res.inputs, "W0": np.zeros((2, 10))})


def test_c_export_of_a_65_weight_config_round_trips(designed, build_cache, tmp_path):
    """``write_codegen`` of the designed preset (checks every function against CasADi before
    writing); the pure-C closed loop of its example follows the Python loop, W of 65."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies import c_folder
    cfg = replace(designed, t_final=1.0)
    out = tmp_path / "generated"
    manifest = c_folder.write_codegen(out_dir=out, config=cfg, variants={}, cache=build_cache)
    ins = {e["name"]: e["shape"] for e in manifest["functions"]["wmr_controller_step"]["inputs"]}
    assert ins["W"] == [65, 1]
    exe = c_folder.build_example(generated_dir=out, out_dir=tmp_path / "example")
    C = c_folder.run_example(exe, out_csv=tmp_path / "trajectory.csv")
    res = WMRClosedLoop(cfg, build_cache=build_cache).simulate()
    assert C.shape == (cfg.steps + 1, 1 + 73)
    for name, cols in (("xp", slice(1, 6)), ("W", slice(6, 71)), ("eta", slice(71, 73))):
        assert np.abs(C[:, cols] - getattr(res, name)).max() <= 1e-9, name
    assert np.abs(C[:, 73] - res.J).max() <= 1e-9


def test_numpy_baseline_refuses_another_basis():
    from wmr_symbolic.robot.baseline import BaselineRHS
    with pytest.raises(ParameterError, match="quadratic critic basis.*65 weights"):
        BaselineRHS(_rich())
