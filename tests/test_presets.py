"""Controller presets: the ``learned`` critic reaches the LQR weights in the simulated
WMR closed loop, the ``paper`` critic does not, and presets are chosen by name everywhere."""

from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import ConfigError, ParameterError
from wmr_symbolic.robot.scenarios import (
    BUILTIN,
    LEARNED_EXTRAPOLATION,
    PRESETS,
    scenario_from_mapping,
    with_preset,
)
from wmr_symbolic.studies.benchmark_problem import lqr_design
from wmr_symbolic.studies.compare import _scored_config
from wmr_symbolic.studies.simulate import (
    excitation,
    load_config,
    run_config,
    small_box_config,
)


def test_presets_by_name_and_errors(tmp_path):
    assert list(PRESETS) == ["paper", "learned", "designed"]
    c = with_preset(BUILTIN["circle_disturbed"], "learned")
    assert (c.name, c.preset, c.controller.extrapolation) == (
        "circle_disturbed_learned", "learned", LEARNED_EXTRAPOLATION)
    back = with_preset(c, "paper")
    assert back.name == "circle_disturbed" and back.controller == BUILTIN["circle_disturbed"].controller
    assert c.to_dict()["controller"]["extrapolation"]["radius"] == 0.3
    assert c.to_dict()["controller"]["extrapolation"]["centre"] == [0.15, 0.0, 0.0, 0.0]
    assert BUILTIN["line_nominal"].to_dict()["controller"]["extrapolation"] is None
    with pytest.raises(ConfigError, match="^preset: expected one of paper, learned, designed, found 'fast'$"):
        with_preset(BUILTIN["line_nominal"], "fast")
    # TOML: preset first, then the file's overrides of the extrapolation table
    cfg = scenario_from_mapping({"base": "line_nominal", "preset": "learned",
                                 "controller": {"extrapolation": {"radius": 0.05,
                                                                  "n_points": 30}}})
    assert cfg.preset == "learned" and cfg.controller.extrapolation.radius == 0.05
    with pytest.raises(ParameterError, match=r"\[controller.extrapolation\]: n_points"):
        scenario_from_mapping({"controller": {"extrapolation": {"n_points": 0}}})
    with pytest.raises(ConfigError, match=r"unknown key.*'radious'; did you mean 'radius'\?"):
        scenario_from_mapping({"controller": {"extrapolation": {"radious": 1.0}}})
    with pytest.raises(ParameterError, match="rows of 4 error-state values"):
        scenario_from_mapping({"controller": {"extrapolation": {"points": [[0.1, 0.2]]}}})
    f = tmp_path / "s.toml"
    f.write_text('base = "switch_nominal"\npreset = "paper"\n')
    assert load_config(config=str(f), preset="learned").name == "switch_nominal_learned"
    with pytest.raises(ConfigError, match="^--preset: expected one of"):
        load_config(scenario="line_nominal", preset="nope")


@pytest.mark.parametrize("preset, learns", [("small_box", True), ("paper", False)])
def test_critic_reaches_lqr_weights_only_with_extrapolation(preset, learns):
    """The loop that is simulated: within 5 % of LQR's weights by t = 5 s (learned), or not.

    The limit is the LQR weights because the box (radius 0.02, ``SMALL_BOX``) is small: the
    best quadratic fit of the value function there is LQR's P up to ~2 % (see the
    adp-learning note).  The paper's law stays near W0 (about 90 % away), so the check fails
    in both directions.
    """
    base = (small_box_config() if preset == "small_box"
            else with_preset(BUILTIN["line_nominal"], preset))
    cfg = _scored_config(replace(base, t_final=5.0))
    res = run_config(cfg)
    assert res.status == "ok"
    summary, dg = excitation(res, cfg)
    W_lqr = lqr_design(cfg).weights
    err = np.linalg.norm(res.W[-1] - W_lqr) / np.linalg.norm(W_lqr)
    np.testing.assert_allclose(summary["weight_error_final"], err, rtol=1e-9)
    if learns:
        assert err < 0.05 and summary["time_within_5pct"] is not None
        assert summary["time_within_5pct"] < 1.0
        assert summary["extrapolation_min_eig_min"] > 0   # the rank condition held throughout
    else:
        assert err > 0.5 and summary["time_within_5pct"] is None
        assert summary["extrapolation_min_eig_min"] is None
