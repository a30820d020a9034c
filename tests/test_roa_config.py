"""`wmr roa --config` / `wmr sweep --config`: the maps, the Monte Carlo study and the sweeps run on
a user's scenario TOML with its controller exactly as configured; `roa.json` and
`load_roa_areas`; one wording of the outcome; readable figures."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.robot.outcome import OUTCOME_TEXT
from wmr_symbolic.studies import roa
from wmr_symbolic.studies import robustness as ws
from wmr_symbolic.studies.roa_report import (
    ROA_JSON_KEYS,
    load_roa_areas,
    write_montecarlo_report,
    write_roa_report,
)

#: one worker runs this module, so its module fixtures are built once (--dist loadgroup)
pytestmark = pytest.mark.xdist_group("roa")

#: the small, fast settings of tests/test_roa.py
TINY = dict(n_heading=4, n_lateral=3, t_final=2.0, mc_samples=16, mc_t_final=2.0,
            ablation_samples=4, ablation_scenarios=("circle_disturbed",), batch_size=8)

#: a 20 % heavier robot, and the same robot with other critic gains (the same LQR map)
HEAVY = 'base = "circle_nominal"\nname = "heavy"\n[plant_scale]\nm_G = 1.2\n'
HEAVY_GAINS = ('base = "circle_nominal"\nname = "heavy_gains"\n[plant_scale]\nm_G = 1.2\n'
               '[controller]\nalpha1 = 5.0\nalpha2 = 0.5\n')


def _write(folder: Path, name: str, text: str) -> str:
    path = folder / name
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("configs")
    return _write(folder, "heavy.toml", HEAVY), _write(folder, "heavy_gains.toml", HEAVY_GAINS)


@pytest.fixture(scope="module")
def study(tmp_path_factory, configs, build_cache):
    users = ws.load_user_scenarios(configs)
    settings = roa.ROASettings(**TINY, configs=users)
    out = tmp_path_factory.mktemp("roa_config")
    roa_res, mc_res, scen_res, abl_res = roa.write_roa_reports(
        out_dir=out, settings=settings, scheduler="serial", quiet=True, build_cache=build_cache)
    return out, settings, roa_res, mc_res, scen_res, abl_res


def test_maps_run_each_configuration_with_its_own_controller(study, configs):
    """Surprise: `wmr roa` mapped the built-in controllers only."""
    out, settings, roa_res, mc_res = study[:4]
    # one map per configuration (its own controller), LQR and NMPC once: both configurations
    # share robot and reference
    assert roa.roa_maps(settings) == [("heavy", "configured"), ("heavy_gains", "configured"),
                                      ("heavy", "lqr"), ("heavy", "nmpc")]
    # the paired Monte Carlo study: each configuration with its own controller, LQR and NMPC
    assert roa_res.counts["n_runs"] == 4 * 4 * 3 and mc_res.counts["n_runs"] == 2 * 3 * 16
    assert {r["scenario"] for r in roa_res.rows} == {"heavy", "heavy_gains"}
    doc = json.loads((out / "roa.json").read_text())
    maps = {(m["scenario"], m["controller"]): m for m in doc["maps"]}
    # the recorded settings are the configuration's, gains and plant model error included
    gains = maps[("heavy_gains", "configured")]["settings"]
    assert (gains["controller"]["alpha1"], gains["controller"]["alpha2"]) == (5.0, 0.5)
    assert gains["plant_scale"] == {"m_G": 1.2} and gains["name"] == "heavy_gains"
    assert maps[("heavy", "configured")]["settings"]["controller"]["alpha1"] == 0.25
    assert maps[("heavy", "lqr")]["settings"]["controller"]["learning"] is False
    assert maps[("heavy_gains", "configured")]["file"] == configs[1]
    # the gains change the map: the runs used the configured controller
    by_map = {}
    for r in roa_res.rows:
        by_map.setdefault((r["scenario"], r["controller"]), []).append(
            (r["heading_error0"], r["lateral_offset0"], r["status"], r["peak_torque"]))
    assert by_map[("heavy", "configured")] != by_map[("heavy_gains", "configured")]
    # the heavy robot's own map differs from the built-in paper map of the same reference
    builtin = ws.run_closed_loop_batch(
        [{k: r[k] for k in ("heading_error0", "lateral_offset0", "longitudinal_offset0",
                            "t_final")} | {"scenario": "circle_nominal", "controller": "paper"}
         for r in roa_res.rows if r["scenario"] == "heavy" and r["controller"] == "configured"])
    heavy = [r for r in roa_res.rows if r["scenario"] == "heavy" and r["controller"] == "configured"]
    assert [b["peak_torque"] for b in builtin] != [h["peak_torque"] for h in heavy]
    # the reports say which configuration ran
    md = (out / "roa.md").read_text()
    assert "User configurations (`--config`)" in md and configs[0] in md
    assert "| `configured` | `heavy_gains` |" in md and "| `lqr` | `heavy` |" in md
    mc = (out / "montecarlo.md").read_text()
    for name in ("heavy · configured", "heavy · lqr", "heavy · nmpc", "heavy_gains · configured"):
        assert f"## `{name}`" in mc
    paired_md = (out / "paired.md").read_text()
    assert "## Per controller: `heavy`" in paired_md and "| `configured` | `lqr` |" in paired_md
    assert "### The configurations from their own pose" in paired_md


def test_roa_json_round_trip_and_errors(study, tmp_path):
    out, settings, roa_res = study[:3]
    doc = json.loads((out / "roa.json").read_text())
    assert set(ROA_JSON_KEYS) <= set(doc) and doc["_keys"] == ROA_JSON_KEYS
    assert doc["_generated_by"] == "wmr roa" and len(doc["_inputs_sha256"]) == 64
    areas = load_roa_areas(out)
    assert areas == load_roa_areas(out / "roa.json")
    assert set(areas) == {("heavy", "configured"), ("heavy_gains", "configured"),
                          ("heavy", "lqr"), ("heavy", "nmpc")}
    md = (out / "roa.md").read_text()
    for (scen, ctrl), a in areas.items():
        ok = sum(1 for r in roa_res.rows
                 if (r["scenario"], r["controller"]) == (scen, ctrl) and r["status"] == "ok")
        assert a["fraction"] == ok / 12 and a["counts"]["ok"] == ok and a["n_points"] == 12
        assert a["area"] == pytest.approx(a["fraction"] * doc["grid"]["area"], rel=1e-15)
        assert f"| `{ctrl}` | `{scen}` | {a['area']:.3f} | {100 * a['fraction']:.1f} % |" in md
    # deterministic: the same tables give the same bytes
    write_roa_report(roa_res, tmp_path, settings=settings)
    assert (tmp_path / "roa.json").read_bytes() == (out / "roa.json").read_bytes()
    with pytest.raises(ConfigError, match="expected roa.json written by `wmr roa`, found no file"):
        load_roa_areas(tmp_path / "nothing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "roa.json").write_text("{not json")
    with pytest.raises(ConfigError, match="expected JSON"):
        load_roa_areas(tmp_path / "bad")
    (tmp_path / "bad" / "roa.json").write_text(json.dumps({"maps": [{"scenario": "x"}]}))
    with pytest.raises(ConfigError, match=r"maps\[0\]: expected scenario, controller, area"):
        load_roa_areas(tmp_path / "bad")


def test_builtin_study_writes_roa_json_with_effective_settings(tmp_path, build_cache):
    settings = roa.ROASettings(**TINY, controllers=("paper", "learned"))
    res = roa.write_roa_reports(out_dir=tmp_path, settings=settings, scheduler="serial",
                                quiet=True, build_cache=build_cache)[0]
    areas = load_roa_areas(tmp_path)
    assert set(areas) == {("circle_nominal", "paper"), ("circle_nominal", "learned")}
    doc = json.loads((tmp_path / "roa.json").read_text())
    learned = next(m for m in doc["maps"] if m["controller"] == "learned")
    assert learned["settings"]["controller"]["extrapolation"]["rate"] == 20.0
    assert learned["file"] is None


def test_cli_roa_config_runs_the_configuration(tmp_path, configs, monkeypatch, capsys):
    """`wmr roa --config FILE` (with the small settings): the configured study, not the
    built-in one."""
    from wmr_symbolic.cli import main

    @dataclass(frozen=True, kw_only=True)
    class Tiny(roa.ROASettings):           # the command's settings, with the small defaults
        n_heading: int = TINY["n_heading"]
        n_lateral: int = TINY["n_lateral"]
        t_final: float = TINY["t_final"]
        mc_samples: int = TINY["mc_samples"]
        mc_t_final: float = TINY["mc_t_final"]
        ablation_samples: int = TINY["ablation_samples"]
        batch_size: int = TINY["batch_size"]

    monkeypatch.setattr(roa, "ROASettings", Tiny)
    out = tmp_path / "roa"
    assert main(["roa", "--quiet", "--scheduler", "serial", "--config", configs[1],
                 "--out", str(out)]) == 0
    areas = load_roa_areas(out)
    assert set(areas) == {("heavy_gains", "configured"), ("heavy_gains", "lqr"),
                          ("heavy_gains", "nmpc")}
    assert f"`heavy_gains` (`{configs[1]}`)" in (out / "roa.md").read_text()
    # a map run reruns with the same --config (and not without it)
    from wmr_symbolic.engines.sweep import load_runs
    row = load_runs(out / "roa_runs").rows[0]
    assert main(["roa", "--quiet", "--out", str(out), "--rerun", row["run_id"], "--config",
                 configs[1]]) == 0
    assert (out / "rerun" / row["run_id"] / "metrics.json").is_file()
    capsys.readouterr()
    assert main(["roa", "--quiet", "--out", str(out), "--rerun", row["run_id"]]) == 2
    assert "pass --config" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["roa", "sweep"])
@pytest.mark.parametrize("body, message", [
    (None, "config file"),                                            # missing file
    ('base = "circle_nominal"\nspeed = 2.0\n', "speed"),              # unknown key
    ('base = "figure8"\n', "base: expected one of"),                  # unknown base
])
def test_bad_config_exits_2_one_line_nothing_written(tmp_path, capsys, command, body, message):
    from wmr_symbolic.cli import main
    path = tmp_path / "user.toml"
    if body is not None:
        path.write_text(body)
    out = tmp_path / "out"
    assert main([command, "--quiet", "--scheduler", "serial", "--config", str(path),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert not out.exists()


def test_two_configurations_with_one_name_are_rejected(tmp_path, capsys):
    from wmr_symbolic.cli import main
    a = _write(tmp_path, "a.toml", HEAVY)
    b = _write(tmp_path, "b.toml", HEAVY.replace("1.2", "1.3"))
    assert main(["roa", "--quiet", "--config", a, "--config", b,
                 "--out", str(tmp_path / "out")]) == 2
    assert "distinct names" in capsys.readouterr().err and not (tmp_path / "out").exists()


# ------------------------------------------------------------------ wmr sweep --config
SPEC = ('[sweep]\nname = "cfg"\nbatch_size = 4\n[grid]\nscenario = ["line_disturbed"]\n'
        'pose_theta0 = [0.0, 3.0]\n[fixed]\nt_final = 3.0\n')


def test_cli_sweep_config_replaces_the_base_scenarios(tmp_path, configs, capsys):
    """Surprise: `wmr sweep` swept the built-in scenarios only."""
    from wmr_symbolic.cli import main
    from wmr_symbolic.engines.sweep import load_runs
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    assert main(["sweep", "--quiet", "--scheduler", "serial", "--spec", str(spec),
                 "--config", configs[0], "--config", configs[1], "--out", str(out)]) == 0
    res = load_runs(out)
    assert [(r["scenario"], r["pose_theta0"]) for r in res.rows] == [
        ("heavy", 0.0), ("heavy", 3.0), ("heavy_gains", 0.0), ("heavy_gains", 3.0)]
    # the configured gains reached the runs: the two configurations differ
    assert (res.rows[0]["cost"], res.rows[0]["final_error"]) != (
        res.rows[2]["cost"], res.rows[2]["final_error"])
    md = (out / "sweep.md").read_text()
    assert "the user configurations `heavy`" in md
    assert "instead of the spec's scenario values line_disturbed" in md
    recorded = json.loads((out / "configs.json").read_text())["configs"]
    assert [c["name"] for c in recorded] == ["heavy", "heavy_gains"]
    assert recorded[1]["settings"]["controller"]["alpha1"] == 5.0
    # a folder made with other configurations is not resumed into
    other = _write(tmp_path, "other.toml", HEAVY.replace("1.2", "1.4"))
    capsys.readouterr()
    assert main(["sweep", "--quiet", "--scheduler", "serial", "--spec", str(spec),
                 "--config", other, "--out", str(out)]) == 2
    assert "holds results of run_fn" in capsys.readouterr().err


def test_sweep_config_rejects_a_preset_controller(tmp_path, configs, capsys):
    from wmr_symbolic.cli import main
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC + '[random]\nsamples = 1\ncontroller = {dist = "choice", '
                    'values = ["learned"]}\n')
    assert main(["sweep", "--quiet", "--scheduler", "serial", "--spec", str(spec),
                 "--config", configs[0], "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "its own controller, 'configured', 'lqr' or 'nmpc'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ one "ok"
def test_reports_use_the_one_definition_of_ok(study, tmp_path, build_cache):
    """Surprise: "ok" meant different things in summary.md and roa.md."""
    out, settings, roa_res, mc_res = study[:4]
    for name in ("roa.md", "montecarlo.md", "paired.md"):
        assert OUTCOME_TEXT in (out / name).read_text(), name
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    ws.write_sweep_reports(out_dir=tmp_path / "s", spec_path=spec, scheduler="serial",
                           quiet=True, build_cache=build_cache)
    for name in ("sweep.md", "failure_regions.md"):
        assert OUTCOME_TEXT in (tmp_path / "s" / name).read_text(), name


def test_a_stopped_run_shows_no_cost(tmp_path):
    """Surprise: a run stopped at the torque bound showed a cost (0) it never reached."""
    row = ws.run_closed_loop({"scenario": "line_nominal", "t_final": 2.0, "torque_bound": 0.5,
                              "actuator": "stop"})
    assert row["status"] == "torque_bound"
    assert row["cost"] is None and row["cost_ratio_lqr"] is None
    fake = type("R", (), {"rows": ({**row, "run_id": "0123456789abcdef", "run_index": 0,
                                    "controller": "paper",
                                    **{k: 1.0 for k in roa.MC_INPUTS}},) * 4})()
    write_montecarlo_report(fake, tmp_path,
                            settings=roa.ROASettings(**TINY, controllers=("paper",)),
                            inputs=roa.MC_INPUTS)
    md = (tmp_path / "montecarlo.md").read_text()
    assert "| `0123456789abcdef` | torque_bound | " in md
    line = next(x for x in md.splitlines() if x.startswith("| `0123456789abcdef`"))
    assert line.split(" | ")[3] == "—"          # cost_ratio_lqr of the stopped run


# ------------------------------------------------------------------ figures
def _overlap(ax, axis="x"):
    from wmr_symbolic.engines.sweep_report import tick_labels_overlap
    return tick_labels_overlap(ax, axis)


def _unit(label: str) -> bool:
    return label.endswith("]") and "[" in label


def test_roa_and_montecarlo_figures_are_labelled(study, tmp_path):
    """Surprise: figures without units, legends that miss lines, overlapping tick labels."""
    out, settings, roa_res, mc_res = study[:4]
    figs: list = []
    write_roa_report(roa_res, tmp_path, settings=replace(settings), figures=figs)
    write_montecarlo_report(mc_res, tmp_path, settings=settings, inputs=roa.MC_INPUTS,
                            figures=figs)
    (name, fig), (mc_name, mc_fig) = figs
    assert name == "roa_maps.png" and mc_name == "montecarlo_sensitivity.png"
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"ok", "not_converged", "boundary of the ok region",
            "singular set e_p1 + L = 0 (det κ = 0)"} <= set(legend)
    for ax in fig.axes:
        assert _unit(ax.get_xlabel()) and not _overlap(ax)
        assert [t.get_text() for t in ax.get_xticklabels()] == ["−π", "−π/2", "0", "π/2", "π"]
    assert _unit(fig.axes[0].get_ylabel())
    heat = mc_fig.axes[0]
    assert _unit(heat.get_xlabel()) and _unit(heat.get_ylabel())
    assert not _overlap(heat, "x") and not _overlap(heat, "y")
    assert any(_unit(a.get_ylabel()) for a in mc_fig.axes[1:])      # the colour bar
    # the pixel sizes of the built-in figures are kept (the staleness tests compare them)
    from PIL import Image
    builtin = roa.ROASettings(**TINY)
    assert Image.open(tmp_path / "roa_maps.png").size == (480 * 4, 440)
    write_montecarlo_report(mc_res, tmp_path / "b", settings=builtin, inputs=roa.MC_INPUTS)
    # one 530 px panel per controller that has rows (here lqr and nmpc of the configurations)
    panels = len({r["controller"] for r in mc_res.rows} & set(builtin.controllers))
    assert panels == 2
    assert Image.open(tmp_path / "b" / "montecarlo_sensitivity.png").size == (1020, 530 * panels)


def test_sweep_figures_are_labelled(tmp_path, build_cache):
    from wmr_symbolic.engines.sweep import load_runs
    from wmr_symbolic.engines.sweep_report import write_report
    from wmr_symbolic.studies.robustness_report import write_failure_regions
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nname = "fig"\nbatch_size = 8\nsampling = "sobol"\n'
                    '[grid]\nscenario = ["line_nominal"]\n[random]\nsamples = 16\n'
                    'pose_theta0 = {dist = "uniform", low = -3.0, high = 3.0}\n'
                    'alpha1 = {dist = "uniform", low = 0.05, high = 1.0}\n'
                    '[fixed]\nt_final = 10.0\n')
    ws.write_sweep_reports(out_dir=tmp_path / "s", spec_path=spec, scheduler="serial",
                           quiet=True, build_cache=build_cache)
    res = load_runs(tmp_path / "s")
    figs: list = []
    write_report(res, tmp_path / "r", metrics=["convergence_time", "peak_torque"],
                 units=ws.REPORT_UNITS, figures=figs)
    write_failure_regions(res, tmp_path / "r", units=ws.REPORT_UNITS, figures=figs)
    named = dict(figs)
    hist = named["hist_convergence_time.png"].axes[0]
    assert hist.get_xlabel() == "convergence_time [s]" and hist.get_ylabel() == "runs [count]"
    assert hist.get_legend() is not None
    assert named["hist_peak_torque.png"].axes[0].get_xlabel() == "peak_torque [N m]"
    bars = named["success_vs_pose_theta0.png"].axes[0]
    assert bars.get_xlabel() == "pose_theta0 [rad]" and not _overlap(bars)
    fmap = named["failure_map.png"]
    statuses = {r["status"] for r in res.rows}
    legend = {t.get_text().split(" (")[0] for t in fmap.legends[0].get_texts()}
    assert legend == statuses
    for ax in fmap.axes:
        assert _unit(ax.get_xlabel()) and _unit(ax.get_ylabel())
    for fname, fig in figs:
        w, h = fig.get_size_inches() * 100
        assert (round(w), round(h)) in ((600, 350), (460 * len(fmap.axes), 420)), fname
