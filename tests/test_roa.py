"""Region-of-attraction maps and the Monte Carlo study (wmr_symbolic.studies.roa, roa_report)."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from staleness import compare_file

from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.engines.sweep import load_runs
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies import roa
from wmr_symbolic.studies.roa_report import (
    singular_set,
    write_montecarlo_report,
    write_roa_report,
)
from wmr_symbolic.studies.robustness import (
    CONTROLLERS,
    relative_pose,
    run_closed_loop_batch,
)
from wmr_symbolic.studies.robustness_report import write_paired_report

#: one worker runs this module, so its module fixtures are built once (--dist loadgroup)
pytestmark = pytest.mark.xdist_group("roa")

ROOT = Path(__file__).resolve().parents[1]
#: 4 x 3 map points per controller, 16 paired Monte Carlo samples, 4 ablation samples, short
#: horizons.
TINY = roa.ROASettings(n_heading=4, n_lateral=3, t_final=2.0, mc_samples=16, mc_t_final=2.0,
                       ablation_samples=4, ablation_scenarios=("circle_disturbed",), batch_size=8)
REPORT_FILES = ("roa.md", "roa_maps.png", "montecarlo.md", "montecarlo_sensitivity.png",
                "paired.md", "paired.json", "paired_cost_ecdf.png")


@pytest.fixture(scope="module")
def results(tmp_path_factory, build_cache):
    """A result cache of the module (the paired report's J* solves, solved once) on the
    session's build cache (the compiled loops and the interval library, compiled once)."""
    from wmr_symbolic.core.cache import ResultCache
    return ResultCache(tmp_path_factory.mktemp("results"), build=build_cache)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, results):
    out = tmp_path_factory.mktemp("roa")
    roa_res, mc_res, scen_res, abl_res = roa.write_roa_reports(
        out_dir=out, settings=TINY, scheduler="serial", quiet=True, build_cache=results)
    return out, roa_res, mc_res, scen_res, abl_res


def test_settings_are_validated():
    assert roa.ROASettings().controllers == tuple(CONTROLLERS)      # data-driven list
    d = roa.ROASettings()
    # the paired study runs every sample with every controller: 256 samples x 5 controllers
    # (1024 samples of the paper's controller alone before)
    assert d.n_heading >= 25 and d.n_lateral >= 25 and d.mc_samples >= 256
    assert d.ablation_samples >= 32
    with pytest.raises(ConfigError, match="controllers: expected distinct names"):
        roa.ROASettings(controllers=("paper", "pid"))
    with pytest.raises(WMRTypeError, match="controllers"):
        roa.ROASettings(controllers="paper")
    with pytest.raises(ConfigError, match="n_heading: expected an integer >= 2, found 1"):
        roa.ROASettings(n_heading=1)
    with pytest.raises(ConfigError, match="scenario: expected one of"):
        roa.ROASettings(scenario="figure8")
    with pytest.raises(ValueError, match="lateral_max"):
        roa.ROASettings(lateral_max=0.0)


def test_grids_cover_the_stated_ranges():
    hs = roa.heading_grid(32)
    assert len(hs) == 32 and hs[-1] == pytest.approx(math.pi) and min(hs) > -math.pi
    assert 0.0 in hs
    ls = roa.lateral_grid(25, 1.0)
    assert ls[0] == -1.0 and ls[-1] == 1.0 and ls[12] == 0.0


def test_relative_pose_places_the_tracked_point():
    """The model's e_p of the constructed pose is the offset rotated into the robot frame:
    e_p1 = -(lat sin h + lon cos h), e_p2 = -(lat cos h - lon sin h) (exact up to rounding)."""
    from wmr_symbolic.robot.model import build_model
    cfg = BUILTIN["circle_nominal"]
    L = cfg.params.L
    t = ca.SX.sym("t")
    ref0 = np.array(ca.Function("r", [t], [cfg.reference.expression(t)])(0.0)).ravel()
    for h, lat, lon in ((0.3, 0.5, 0.2), (-2.0, -0.7, 0.1), (3.0, 0.2, -0.4)):
        pose = relative_pose(cfg.reference, L, h, lat, lon)
        assert pose[2] == pytest.approx(h)          # the reference starts with heading 0
        e = np.array(build_model().error(np.r_[pose, 0, 0], ref0, cfg.params.vector())).ravel()
        np.testing.assert_allclose(e, [-(lat * np.sin(h) + lon * np.cos(h)),
                                       -(lat * np.cos(h) - lon * np.sin(h))], atol=1e-12)
    H, Y, V = singular_set(TINY, n=41)
    # on the singular set lat sin h = L (lon = 0): e.g. h = pi/2, lat = L
    i, j = np.argmin(np.abs(H[:, 0] - math.pi / 2)), np.argmin(np.abs(Y[0] - L))
    assert abs(V[i, j]) < 0.06 and V[i, 0] > 0 > V[i, -1]


def test_tiny_study_writes_maps_table_and_monte_carlo(tiny):
    out, roa_res, mc_res = tiny[:3]
    assert all((out / f).is_file() for f in REPORT_FILES)
    assert roa_res.counts["n_runs"] == 4 * 3 * len(CONTROLLERS)
    assert mc_res.counts["n_runs"] == 16 * len(CONTROLLERS)
    # 16 distinct samples (no reuse), each run by every controller
    assert len({tuple(r[k] for k in roa.MC_INPUTS) for r in mc_res.rows}) == 16
    md = (out / "roa.md").read_text()
    for c in CONTROLLERS:
        assert f"| `{c}` |" in md
    text = md + (out / "montecarlo.md").read_text()
    assert "nan" not in text.lower() and "inf " not in text.lower()
    mc = (out / "montecarlo.md").read_text()
    assert "95 % Wilson" in mc and "## Sensitivities" in mc and "## Worst cases" in mc
    for c in CONTROLLERS:
        assert f"## `{c}`" in mc
        n_ok = sum(r["status"] == "ok" for r in mc_res.rows if r["controller"] == c)
        if n_ok:
            assert f"| `ok` | {n_ok} | {100 * n_ok / 16:.1f} % [" in mc
    # statuses are the closed loops' classification (the NMPC's own: solver_failed)
    allowed = {"ok", "not_converged", "singular_kappa", "torque_bound", "non_finite_state"}
    assert {r["status"] for r in roa_res.rows if r["controller"] != "nmpc"} <= allowed
    assert {r["status"] for r in roa_res.rows if r["controller"] == "nmpc"} <= allowed | {
        "solver_failed"}


def test_reports_regenerate_byte_identical_and_resume_skips(tiny, tmp_path, results):
    out, roa_res, mc_res, scen_res, abl_res = tiny
    write_roa_report(roa_res, tmp_path, settings=TINY)
    write_montecarlo_report(mc_res, tmp_path, settings=TINY, inputs=roa.MC_INPUTS)
    write_paired_report(mc_res, scen_res, abl_res, tmp_path, settings=TINY, inputs=roa.MC_INPUTS,
                        variants=roa.ABLATION_VARIANTS, store=results)
    for f in REPORT_FILES:
        assert (tmp_path / f).read_bytes() == (out / f).read_bytes(), f
    again = roa.write_roa_reports(out_dir=out, settings=TINY, scheduler="serial", quiet=True,
                                  build_cache=results)
    assert again[0].counts["n_skipped"] == again[0].counts["n_runs"]
    assert all(a.counts["n_executed"] == 0 for a in again[1:])
    assert [r["status"] for r in again[0].rows] == [r["status"] for r in roa_res.rows]


def test_bad_scheduler_arguments_fail_before_writing(tmp_path):
    with pytest.raises(ConfigError, match="--workers"):
        roa.write_roa_reports(out_dir=tmp_path / "x", settings=TINY, scheduler="serial",
                              workers=2, quiet=True)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ConfigError, match="--rerun"):
        roa.rerun_report(out_dir=tmp_path, run_id="0123456789abcdef", quiet=True)


def test_committed_roa_report_is_fresh(tmp_path, build_cache):
    """Fast staleness check of reports/roa (without recomputing the full study).

    It catches each way the report can go stale without recomputing all of it: (1) the
    committed tables were made from the specs the current settings build (spec change);
    (2) the reports rendered from the committed tables match the committed reports
    (``tests/staleness.py``: numbers to 1e-9 relative, figures by size; report-code change); (3) a spread-out subset of runs recomputed now equals the
    committed rows (model, controller or loop change).
    """
    from wmr_symbolic.core.cache import ResultCache
    committed = ROOT / "reports" / "roa"
    if not (committed / "roa.md").is_file():
        pytest.skip("reports/roa not generated yet: run `wmr roa --out reports/roa`")
    settings = roa.ROASettings()
    tables = dict(zip(roa.RUN_FOLDERS, (roa.roa_spec(settings), roa.montecarlo_spec(settings),
                                        *roa.ablation_specs(settings))))
    results = {}
    import json
    for sub, spec in tables.items():
        meta = json.loads((committed / sub / "runs.json").read_text())
        assert meta["spec"] == json.loads(json.dumps(spec.to_dict())), \
            f"reports/roa/{sub} was made from another spec: rerun `wmr roa --out reports/roa`"
        results[sub] = load_runs(committed / sub)
    write_roa_report(results["roa_runs"], tmp_path, settings=settings)
    write_montecarlo_report(results["montecarlo_runs"], tmp_path, settings=settings,
                            inputs=roa.MC_INPUTS)
    write_paired_report(results["montecarlo_runs"], results["ablation_scenario_runs"],
                        results["ablation_runs"], tmp_path, settings=settings,
                        inputs=roa.MC_INPUTS, variants=roa.ABLATION_VARIANTS,
                        store=ResultCache(tmp_path / "results", build=build_cache))
    stale = [f"{f}: {bad}" for f in REPORT_FILES
             for bad in [compare_file(tmp_path / f, committed / f)] if bad]
    assert not stale, f"reports/roa is stale, rerun `wmr roa --out reports/roa`: {stale}"
    for sub, res in results.items():
        rows = list(res.rows)
        pick = rows[:: max(len(rows) // 6, 1)][:6]
        fresh = run_closed_loop_batch([{k: r[k] for k in res.input_keys} for r in pick],
                                      build_cache=build_cache)
        for r, f in zip(pick, fresh):
            for k, v in f.items():
                want = r.get(k)
                if isinstance(v, float) and want is not None:
                    assert v == pytest.approx(want, rel=1e-9, abs=1e-12), (sub, r["run_id"], k)
                else:
                    assert v == want, (sub, r["run_id"], k)


def test_rerun_writes_the_trajectory_of_one_run(tiny):
    import json
    out, roa_res = tiny[:2]
    row = next(r for r in roa_res.rows if r["status"] not in ("ok", "not_converged"))
    folder = roa.rerun_report(out_dir=out, run_id=row["run_id"], quiet=True)
    m = json.loads((folder / "metrics.json").read_text())["metrics"]
    assert m["status"] == row["sim_status"] and m["t_end"] == pytest.approx(row["t_end"])
    assert (folder / "trajectory.png").is_file()


def test_rerun_of_an_nmpc_row_has_the_rows_metrics(tiny):
    """Surprise: `wmr roa --rerun` of an NMPC row exited with an error.  It reruns the row's
    compiled NMPC loop and holds its controls over the same plant at every RK4 step (in the
    virtual machine): the same files as the other reruns, and the row's status, horizon,
    running cost, final error, peak torque and saturation time to 1e-9 relative (compiled
    code against the virtual machine: rounding only); the convergence time is taken every
    dt instead of at the NMPC's 0.1 s samples, so it may differ by up to one sample."""
    import json
    out, _, mc_res = tiny[:3]
    rows = [r for r in mc_res.rows if r["controller"] == "nmpc" and r["sim_status"] == "ok"]
    assert rows
    row = max(rows, key=lambda r: r["peak_torque"])
    folder = roa.rerun_report(out_dir=out, run_id=row["run_id"], quiet=True)
    doc = json.loads((folder / "metrics.json").read_text())
    m = doc["metrics"]
    assert doc["name"] == "circle_disturbed" and m["status"] == row["sim_status"] == "ok"
    assert m["outcome"] == row["status"] and m["t_end"] == pytest.approx(row["t_end"], abs=1e-12)
    for key, rkey in (("running_cost", "cost"), ("final_error", "final_error"),
                      ("peak_torque", "peak_torque")):
        assert m[key] == pytest.approx(row[rkey], rel=1e-9), key
    assert m["saturation_time"] == pytest.approx(row["saturation_time"], abs=1e-12)
    assert m["final_weights"] == []                                   # no critic
    if row["convergence_time"] is None:
        assert m["convergence_time"] is None
    else:
        assert abs(m["convergence_time"] - row["convergence_time"]) <= 0.1 + 1e-9
    for name in ("trajectory", "position_errors", "velocity_errors", "weights", "disturbance",
                 "torques"):
        assert (folder / f"{name}.png").is_file(), name
    # the same plant draw: another sample's controls would not give this row's cost
    other = next(r for r in rows if r["cost"] != row["cost"])
    assert abs(other["cost"] / row["cost"] - 1) > 1e-6


def test_paired_study_has_every_controller_on_the_same_samples(tiny):
    """Surprise: the Monte Carlo study ran the paper's controller only; "A is better than B"
    had no interval."""
    import json
    from wmr_symbolic.studies.paired import metric_values, pair_rows
    out, _, mc_res, scen_res, abl_res = tiny
    doc = json.loads((out / "paired.json").read_text())
    (group,) = doc["groups"]
    assert sorted(group["controllers"]) == sorted(CONTROLLERS)
    # exact pairing: sample i of every controller has the same draw and the same initial state
    by_sample: dict = {}
    for r in mc_res.rows:
        by_sample.setdefault(r["sample"], []).append(r)
    assert len(by_sample) == 16
    for rows in by_sample.values():
        assert sorted(r["controller"] for r in rows) == sorted(CONTROLLERS)
        assert len({tuple(r[k] for k in roa.MC_INPUTS) for r in rows}) == 1
        assert len({r["j_lqr"] for r in rows}) == 1
    # every difference is computed from the paired differences of the rows
    aligned = pair_rows(mc_res.rows, controllers=tuple(CONTROLLERS), inputs=list(roa.MC_INPUTS))
    n_pairs = len(CONTROLLERS) * (len(CONTROLLERS) - 1) // 2
    assert len(group["differences"]) == n_pairs
    # the cost differences are of cost / J*_0 of the samples' initial state over mc_t_final
    (opt,) = [o for o in doc["optima"] if o["horizon"] == TINY.mc_t_final]
    assert opt["scenario"] == TINY.mc_scenario and group["scenario"] == TINY.mc_scenario
    j0 = opt["j_star_0"]
    assert doc["pose"][TINY.mc_scenario]["j_star_0"] == j0 and opt["error"] < 1e-3 * j0
    for d in group["differences"]:
        # the run's cost with its terminal term x(T)'Px(T), J*_0's functional
        a, b = ((metric_values(aligned[k], "cost") + metric_values(aligned[k], "terminal_cost"))
                / j0 for k in (d["a"], d["b"]))
        both = np.isfinite(a) & np.isfinite(b)
        diff = a[both] - b[both]
        cm = d["cost_ratio_jstar"]["mean"]
        assert cm["n"] == both.sum() and cm["estimate"] == pytest.approx(diff.mean(), rel=1e-12)
        assert cm["low"] <= cm["estimate"] <= cm["high"]
        assert d["cost_ratio_jstar"]["a_lower"] == int((diff < 0).sum())
        if np.ptp(diff) > 0:
            assert cm["low"] < cm["high"]
    # the lqr ratio stays beside it
    lq = group["controllers"]["paper"]["cost_lqr"]["estimate"]
    assert lq == pytest.approx(np.median(metric_values(aligned["paper"], "cost_ratio_lqr")[
        np.isfinite(metric_values(aligned["paper"], "cost_ratio_lqr"))]), rel=1e-12)
    md = (out / "paired.md").read_text()
    assert "Wilcoxon" in md and "bootstrap" in md and "why this range" in md
    assert "(-0.5, -0.5, 0)" in md                       # the pose every sample starts from
    # the ablation: every controller with every variant, on the design and on the scenario
    variants = {(r["controller"], r["observer"], r["compensate_nominal"]) for r in abl_res.rows}
    assert variants == {(c, o, n) for c in CONTROLLERS for o, n in roa.ABLATION_VARIANTS.values()}
    assert len({r["sample"] for r in abl_res.rows}) == 4
    assert scen_res.counts["n_runs"] == len(CONTROLLERS) * len(roa.ABLATION_VARIANTS)
    assert {(e["controller"], e["variant"]) for e in doc["ablation"]["montecarlo"]} == {
        (c, v) for c in CONTROLLERS for v in roa.ABLATION_VARIANTS}


def test_cli_sample_counts_are_settings(tmp_path, capsys, monkeypatch):
    """`wmr roa --mc-samples N --ablation-samples M` sizes the designs; a bad size exits 2 with
    one line and writes nothing."""
    from wmr_symbolic.cli import main
    out = tmp_path / "out"
    assert main(["roa", "--quiet", "--mc-samples", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "mc_samples: expected an integer >= 1" in err
    assert not out.exists()
    seen = {}

    def fake(**kw):
        seen.update(kw)
    monkeypatch.setattr(roa, "write_roa_reports", fake)
    assert main(["roa", "--quiet", "--mc-samples", "32", "--ablation-samples", "8",
                 "--out", str(out)]) == 0
    assert (seen["settings"].mc_samples, seen["settings"].ablation_samples) == (32, 8)
    assert roa.montecarlo_spec(seen["settings"]).n_runs == 32 * len(CONTROLLERS)
