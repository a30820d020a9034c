"""A user's configuration: TOML semantics, and the comparison of exactly the configured controller.

Modules: wmr_symbolic.robot.scenarios (load_config, scenario_from_mapping, preset_name),
wmr_symbolic.studies.compare_run (compare_entries), wmr_symbolic.commands.compare.
"""

from pathlib import Path

import numpy as np
import pytest

from wmr_symbolic.cli import main
from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.robot.scenarios import (
    LEARNED_EXTRAPOLATION,
    load_config,
    preset_name,
    scenario_from_mapping,
)
from wmr_symbolic.studies.compare_run import compare_entries

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_extrapolation_table_overrides_the_preset_key_by_key():
    """``rate = 40`` alone keeps the preset's box, centre and points (it used to fall back to
    the defaults: radius 1, centre 0, 40 points)."""
    cfg = scenario_from_mapping({"base": "line_nominal", "preset": "learned",
                                 "controller": {"extrapolation": {"rate": 40.0}}})
    e = cfg.controller.extrapolation
    assert e.rate == 40.0
    assert (e.region, e.radius, e.n_points, e.symmetric) == (
        LEARNED_EXTRAPOLATION.region, LEARNED_EXTRAPOLATION.radius,
        LEARNED_EXTRAPOLATION.n_points, LEARNED_EXTRAPOLATION.symmetric)
    np.testing.assert_array_equal(e.centre, LEARNED_EXTRAPOLATION.centre)
    # without a preset that has one, the table starts from the defaults, as before
    e0 = scenario_from_mapping({"controller": {"extrapolation": {"rate": 40.0}}}
                               ).controller.extrapolation
    assert e0.rate == 40.0 and e0.radius != LEARNED_EXTRAPOLATION.radius


def test_params_and_plant_scale_tables_override_key_by_key():
    cfg = scenario_from_mapping({"params": {"m_G": 36.0}, "plant_scale": {"m_G": 1.1}})
    assert cfg.params.m_G == 36.0 and cfg.params.r == 0.15     # the rest stays the base's
    assert dict(cfg.plant_scale) == {"m_G": 1.1}


@pytest.mark.parametrize("extra", [{}, {"name": "my_run"}])
def test_a_preset_never_takes_another_presets_name(tmp_path, extra):
    """A TOML that sets ``name`` made ``--preset learned`` write into the paper run's folder."""
    f = tmp_path / "run.toml"
    f.write_text("".join(f'{k} = "{v}"\n' for k, v in {"base": "circle_nominal", **extra}.items()))
    paper, learned = load_config(config=f), load_config(config=f, preset="learned")
    assert learned.preset == "learned" and paper.preset == "paper"
    assert learned.name != paper.name
    assert learned.name == preset_name(paper.name, "learned") == f"{paper.name}_learned"
    # and back: a file that names its run after the learned preset runs as paper without it
    f.write_text('base = "circle_nominal"\nname = "mine_learned"\n')
    assert load_config(config=f).name == "mine"
    assert load_config(config=f, preset="learned").name == "mine_learned"


def test_examples_load_and_share_one_section():
    """The two example files are the two presets of one scenario: one section of the compare
    with both configured controllers, exactly as configured."""
    heavy, learned = EXAMPLES / "heavy.toml", EXAMPLES / "heavy_learned.toml"
    (entry,) = compare_entries(configs=[heavy, learned])
    assert entry.name == "heavy" and list(entry.controllers) == ["paper", "learned"]
    c = entry.controllers["learned"]
    assert c.name == "heavy_learned" and c.controller.alpha1 == 0.5
    assert c.controller.extrapolation.rate == 40.0
    assert c.controller.extrapolation.radius == LEARNED_EXTRAPOLATION.radius
    assert entry.controllers["paper"].controller.extrapolation is None
    assert entry.cfg.params.m_G == 36.0
    assert entry.source == f"{heavy}, {learned}"
    # a configuration is compared with its own controller only, a built-in with every preset
    (own,) = compare_entries(configs=[learned])
    assert list(own.controllers) == ["learned"] and own.controllers["learned"] is not None
    (b,) = compare_entries(scenarios=["line_nominal"])
    assert list(b.controllers) == ["paper", "learned", "designed"]


def test_sections_of_different_scenarios_stay_apart(tmp_path):
    a = tmp_path / "a.toml"
    a.write_text('base = "line_nominal"\nname = "mine"\n[controller]\nobserver_gain = 10.0\n')
    b = tmp_path / "b.toml"    # same name, other observer: not one scenario, an error
    b.write_text('base = "line_nominal"\nname = "mine"\n')
    with pytest.raises(ConfigError, match="'mine'.*one section per name"):
        compare_entries(configs=[a, b])
    with pytest.raises(ConfigError, match="at least one"):
        compare_entries()


def test_compare_cli_names_the_config_route(tmp_path, capsys):
    """``--scenarios heavy.toml`` points to --config; a bad --config file is one line, exit 2,
    and nothing is written."""
    out = tmp_path / "out"
    assert main(["compare", "--scenarios", "heavy.toml", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--config FILE" in err[0]
    assert main(["compare", "--config", str(tmp_path / "missing.toml"), "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.toml" in err[0]
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "line_nominal"\n[controller.extrapolation]\nrat = 40.0\n')
    assert main(["compare", "--config", str(bad), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'rat'" in err[0] and "rate" in err[0]
    assert not out.exists()


def test_compare_scores_exactly_the_configured_controller(tmp_path, build_cache):
    """A custom extrapolation (radius 0.1) is the one scored: the compare used to keep alpha1
    but put the preset's extrapolation back.  The report has J*, the NMPC, the LQR and the
    configured ADP, opens with the verdict and records the effective settings."""
    import json

    from wmr_symbolic.studies.benchmark_problem import lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    from wmr_symbolic.studies.compare_report import write_compare
    from wmr_symbolic.studies.compare_run import run_compare
    from wmr_symbolic.studies.compare_settings import CompareSettings, StudyGrid
    f = tmp_path / "mine.toml"
    f.write_text('base = "line_nominal"\nname = "mine"\npreset = "learned"\nt_final = 10.0\n'
                 '[controller]\nalpha1 = 0.3\n[controller.extrapolation]\nradius = 0.1\n')
    cfg = load_config(config=f)
    settings = CompareSettings(grid=StudyGrid(extra_poses=(), slice_points=0,
                                              study_scenario=None, hjb_samples=20))
    res = run_compare(configs=[f], settings=settings, build_cache=build_cache)
    rep = res.report["scenarios"]["mine"]
    ctrl = rep["controllers"]["learned"]
    assert ctrl["name"] == "mine_learned" and ctrl["source"] == str(f)
    assert ctrl["controller"]["extrapolation"]["radius"] == 0.1
    assert ctrl["controller"]["alpha1"] == 0.3
    costs = rep["initial_states"][0]["costs"]
    assert set(costs) == {"J_star", "J_star_0", "J_ADP_learned", "J_ADP_learned_frozen",
                          "J_designed", "J_LQR", "J_NMPC", "J_LQR_quadratic"}
    assert all(v is not None for v in costs.values())
    design = lqr_design(cfg)
    own = closed_loop_cost(cfg=_scored_config(cfg), design=design)
    assert costs["J_ADP_learned"] == own.cost
    from wmr_symbolic.robot.scenarios import with_preset
    preset = closed_loop_cost(cfg=_scored_config(with_preset(cfg, "learned")), design=design)
    assert abs(preset.cost - own.cost) > 1e-6 * own.cost   # the radius matters, so it was used
    write_compare(out_dir=tmp_path / "out", result=res, command="wmr compare --config mine.toml")
    md = (tmp_path / "out" / "compare.md").read_text()
    head = md[:md.index("\n## mine")]
    assert "## Verdict" in head
    for label in ("ADP mine_learned", "ADP mine_learned frozen", "designed critic", "LQR",
                  "NMPC"):
        assert f"| mine | {label} |" in head
    assert "x0'Px0 is the LQR value" in md    # the columns are explained
    back = json.loads((tmp_path / "out" / "compare.json").read_text())
    assert back["scenarios"]["mine"]["controllers"]["learned"]["controller"]["alpha1"] == 0.3
