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

#: one worker runs this module, so its module fixtures are built once (--dist loadgroup)
pytestmark = pytest.mark.xdist_group("roa")

ROOT = Path(__file__).resolve().parents[1]
#: 4 x 3 map points per controller, 16 Monte Carlo samples, short horizons: a few seconds.
TINY = roa.ROASettings(n_heading=4, n_lateral=3, t_final=2.0, mc_samples=16, mc_t_final=2.0,
                       batch_size=8)
REPORT_FILES = ("roa.md", "roa_maps.png", "montecarlo.md", "montecarlo_sensitivity.png")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, build_cache):
    out = tmp_path_factory.mktemp("roa")
    roa_res, mc_res = roa.write_roa_reports(out_dir=out, settings=TINY, scheduler="serial",
                                            quiet=True, build_cache=build_cache)
    return out, roa_res, mc_res


def test_settings_are_validated():
    assert roa.ROASettings().controllers == tuple(CONTROLLERS)      # data-driven list
    d = roa.ROASettings()
    assert d.n_heading >= 25 and d.n_lateral >= 25 and d.mc_samples >= 1000
    with pytest.raises(ConfigError, match="controllers: expected distinct names"):
        roa.ROASettings(controllers=("paper", "nmpc"))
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
    out, roa_res, mc_res = tiny
    assert all((out / f).is_file() for f in REPORT_FILES)
    assert roa_res.counts["n_runs"] == 4 * 3 * len(CONTROLLERS)
    assert mc_res.counts["n_runs"] == 16
    # 16 distinct samples (no reuse)
    assert len({tuple(r[k] for k in roa.MC_INPUTS) for r in mc_res.rows}) == 16
    md = (out / "roa.md").read_text()
    for c in CONTROLLERS:
        assert f"| `{c}` |" in md
    text = md + (out / "montecarlo.md").read_text()
    assert "nan" not in text.lower() and "inf " not in text.lower()
    mc = (out / "montecarlo.md").read_text()
    assert "95 % Wilson" in mc and "## Sensitivities" in mc and "## Worst cases" in mc
    n_ok = mc_res.counts["n_ok"]
    if n_ok:
        assert f"| `ok` | {n_ok} | {100 * n_ok / 16:.1f} % [" in mc
    # statuses are the closed loop's classification
    allowed = {"ok", "not_converged", "singular_kappa", "torque_bound", "non_finite_state"}
    assert {r["status"] for r in roa_res.rows} <= allowed


def test_reports_regenerate_byte_identical_and_resume_skips(tiny, tmp_path, build_cache):
    out, roa_res, mc_res = tiny
    write_roa_report(roa_res, tmp_path, settings=TINY)
    write_montecarlo_report(mc_res, tmp_path, settings=TINY, inputs=roa.MC_INPUTS)
    for f in REPORT_FILES:
        assert (tmp_path / f).read_bytes() == (out / f).read_bytes(), f
    again = roa.write_roa_reports(out_dir=out, settings=TINY, scheduler="serial", quiet=True,
                                  build_cache=build_cache)
    assert again[0].counts["n_skipped"] == again[0].counts["n_runs"]
    assert again[1].counts["n_executed"] == 0
    assert [r["status"] for r in again[0].rows] == [r["status"] for r in roa_res.rows]


def test_bad_scheduler_arguments_fail_before_writing(tmp_path):
    with pytest.raises(ConfigError, match="--workers"):
        roa.write_roa_reports(out_dir=tmp_path / "x", settings=TINY, scheduler="serial",
                              workers=2, quiet=True)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ConfigError, match="--rerun"):
        roa.rerun_report(out_dir=tmp_path, run_id="0123456789abcdef", quiet=True)


def test_committed_roa_report_is_fresh(tmp_path):
    """Fast staleness check of reports/roa (without recomputing the full study).

    It catches each way the report can go stale without recomputing all of it: (1) the
    committed tables were made from the specs the current settings build (spec change);
    (2) the reports rendered from the committed tables match the committed reports
    (``tests/staleness.py``: numbers to 1e-9 relative, figures by size; report-code change); (3) a spread-out subset of runs recomputed now equals the
    committed rows (model, controller or loop change).
    """
    committed = ROOT / "reports" / "roa"
    if not (committed / "roa.md").is_file():
        pytest.skip("reports/roa not generated yet: run `wmr roa --out reports/roa`")
    settings = roa.ROASettings()
    tables = {"roa_runs": roa.roa_spec(settings), "montecarlo_runs": roa.montecarlo_spec(settings)}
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
    stale = [f"{f}: {bad}" for f in REPORT_FILES
             for bad in [compare_file(tmp_path / f, committed / f)] if bad]
    assert not stale, f"reports/roa is stale, rerun `wmr roa --out reports/roa`: {stale}"
    for sub, res in results.items():
        rows = list(res.rows)
        pick = rows[:: max(len(rows) // 6, 1)][:6]
        fresh = run_closed_loop_batch([{k: r[k] for k in res.input_keys} for r in pick])
        for r, f in zip(pick, fresh):
            for k, v in f.items():
                want = r.get(k)
                if isinstance(v, float) and want is not None:
                    assert v == pytest.approx(want, rel=1e-9, abs=1e-12), (sub, r["run_id"], k)
                else:
                    assert v == want, (sub, r["run_id"], k)


def test_rerun_writes_the_trajectory_of_one_run(tiny):
    import json
    out, roa_res, _ = tiny
    row = next(r for r in roa_res.rows if r["status"] not in ("ok", "not_converged"))
    folder = roa.rerun_report(out_dir=out, run_id=row["run_id"], quiet=True)
    m = json.loads((folder / "metrics.json").read_text())["metrics"]
    assert m["status"] == row["sim_status"] and m["t_end"] == pytest.approx(row["t_end"])
    assert (folder / "trajectory.png").is_file()
