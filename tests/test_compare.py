"""Tests of the comparison: the benchmark problem, J*, the result object and the compare CLI.

Modules: wmr_symbolic.studies.benchmark_problem, .optimal_cost, .compare, .compare_settings,
.compare_run, .compare_result, .compare_report.
"""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.engines.lqr import lqr
from wmr_symbolic.engines.lq_example import example_lq_system
from wmr_symbolic.engines.nmpc import NMPCSettings, solve_open_loop
from wmr_symbolic.studies.compare_result import CompareResult
from wmr_symbolic.studies.compare_run import check_scenarios, progress_steps
from wmr_symbolic.studies.compare_scenario import COMPARE_KEYS
from wmr_symbolic.studies.compare_settings import (
    CompareSettings,
    ProblemSettings,
    RHCSettings,
    StudyGrid,
)


def test_lq_nmpc_cost_equals_care_and_riccati_residual():
    F, A, B = example_lq_system()
    Q, R = np.diag([20.0, 20.0, 1.0, 1.0]), np.diag([0.01, 0.01]) * 100
    res = lqr(A, B, Q, R)
    assert res.riccati_residual_relative < 1e-12
    x0 = np.array([0.2, 0.5, 0.7, 0.5])
    sol = solve_open_loop(F=F, x0=x0, Q=Q, R=R, P_terminal=res.P,
                          settings=NMPCSettings(horizon=10.0, intervals=200, substeps=2))
    assert sol.success
    ref = res.cost(x0)
    assert sol.cost >= ref * (1 - 1e-8)
    assert abs(sol.cost - ref) / ref < 5e-3


def test_cli_bad_scenario_exits_2_with_one_line():
    proc = subprocess.run([sys.executable, "-m", "wmr_symbolic", "compare", "--scenarios",
                           "no_such_scenario", "--out", "/tmp/wmr_cmp_never"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no_such_scenario" in lines[0]


@pytest.mark.slow
def test_wmr_no_closed_loop_below_j_star():
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    from wmr_symbolic.studies.optimal_cost import optimal_cost
    cfg = BUILTIN["line_nominal"]
    st = CompareSettings()
    bm = benchmark_model(cfg)
    assert bm.consistency_error < 1e-10
    design = lqr_design(cfg)
    assert design.riccati_residual_relative < 1e-12
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    np.testing.assert_allclose(np.array(bm.plant_from_state(s0)).ravel(), xp0, atol=1e-12)
    js = optimal_cost(cfg=cfg, s0=s0, settings=st.problem, bm=bm, design=design,
                      check_doubling=False)
    J = js.j_star.cost
    gap = J - js.j_star_half_h.cost
    assert gap == js.discretization_gap
    assert gap >= -1e-6          # finer hold can only help
    tol = 1e-6 * J + 2 * abs(gap)  # solver tolerance + stated discretisation gap (x2 margin)
    for c in (closed_loop_cost(cfg=_scored_config(cfg, learning=False), design=design,
                               policy=design.policy),
              closed_loop_cost(cfg=_scored_config(cfg), design=design)):
        assert c.status == "ok"
        assert c.cost >= J - tol


def test_scenario_names_and_progress_steps():
    assert check_scenarios(scenarios=["line_nominal"]) == ("line_nominal",)
    with pytest.raises(ConfigError, match=r"^--scenarios: expected names among .*found 'nope'$"):
        check_scenarios(scenarios=["line_nominal", "nope"], name="--scenarios")
    with pytest.raises(ConfigError, match="found none"):
        check_scenarios(scenarios=[])
    # nominal: poses x (J*, closed loops, NMPC) + HJB + 2 slices + horizon study; disturbed:
    # no slices, no study
    from wmr_symbolic.studies.compare_settings import EXTRA_POSES
    n = 1 + len(EXTRA_POSES)
    assert progress_steps(scenarios=["line_nominal"]) == 3 * n + 4
    assert progress_steps(scenarios=["line_nominal"], with_rhc=False) == 2 * n + 3
    assert progress_steps(scenarios=["line_nominal", "circle_disturbed"],
                          settings=CompareSettings()) == 3 * n + 4 + 3 * n + 1


def _oc(cost, horizon, interval):
    return {"cost": cost, "running_cost": cost, "terminal_cost": 1e-40, "regularization": 9e-6,
            "horizon_s": horizon, "interval_s": interval, "status": "Solve_Succeeded",
            "iterations": 4, "solve_time_s": 0.5, "build_time_s": 0.8}


def _scenario_report(name, *, with_rhc):
    """A scenario report with the keys and types of compare_scenario's (made-up numbers)."""
    labels = ["x1^2", "x1*x2", "x1*x3", "x1*x4", "x2^2", "x2*x3", "x2*x4", "x3^2", "x3*x4", "x4^2"]
    W = [1.0 + 0.1 * i for i in range(10)]
    costs = {"J_star": 4.6, "J_ADP": 7.5, "J_ADP_frozen": None, "J_ADP_learned": 4.7,
             "J_ADP_learned_frozen": 4.66, "J_LQR": 4.64,
             "J_NMPC": 4.6 if with_rhc else None, "J_LQR_quadratic": 4.84}
    own = {"pose0": [-0.5, -0.5, 0.0], "s0": [0.2, 0.5, 0.7, 0.5, 0.0, 0.0], "costs": costs,
           "ratios": {k: None if v is None else v / 4.6 for k, v in costs.items() if k != "J_star"},
           "critic_value": {"paper": 1.25, "learned": 4.8},
           "statuses": {"ADP": "ok", "ADP_frozen": "torque_bound", "ADP_learned": "ok",
                        "ADP_learned_frozen": "ok", "LQR": "ok",
                        "NMPC": "ok" if with_rhc else None, "J_star": "Solve_Succeeded"},
           "final_weights": {"paper": W, "learned": W},
           "J_star_check": {"J_star": _oc(4.6, 30.0, 0.1), "J_star_2T": _oc(4.6, 60.0, 0.1),
                            "doubling_relative_change": 9e-14,
                            "J_star_half_h": _oc(4.59, 30.0, 0.05), "discretization_gap": 0.0078,
                            "J_star_extrapolated": 4.585}}
    if with_rhc:
        own["rhc"] = {"status": "ok", "failure": None, "solver": "ipopt", "horizon_s": 2.0,
                      "sample_s": 0.1, "solve_time_median_s": 0.016, "solve_time_max_s": 0.049,
                      "first_solve_time_s": 0.049, "iterations_mean": 1.58, "failed_solves": 0,
                      "steps": 300}
    stats = {"mean": 2.1, "median": 1.9, "p95": 5.1, "max": 8.0}
    return {"scenario": name, "horizon_s": 30.0, "interval_s": 0.1, "disturbed": not with_rhc,
            "lqr": {"omega_ref": 0.0, "K": [[1.0, 0.0, 2.0, 0.0], [0.0, 1.0, 0.0, 2.0]],
                    "P": np.eye(4).tolist(), "weights": W, "riccati_residual": 1e-15,
                    "riccati_residual_relative": 1e-16},
            "initial_states": [own], "hjb_residual": {
                "paper": {"absolute": stats, "relative": stats},
                "learned": {"absolute": stats, "relative": stats},
                "lqr": {"absolute": stats, "relative": stats}},
            "weights": {"labels": labels, "paper": W, "learned": W, "lqr": W},
            "presets": {"paper": "the paper's law", "learned": "extrapolation"},
            "controllers": {p: {"name": name if p == "paper" else f"{name}_{p}", "preset": p,
                                "source": "built-in", "description": d, "controller": {},
                                "W0": W, "d_hat0": [0.0, 0.0]}
                            for p, d in (("paper", "the paper's law"),
                                         ("learned", "extrapolation"))},
            "source": "built-in", "problem": name.split("_")[0],
            "pose_checks": [{"pose": [0.4, -0.3, 0.3], "verified": False,
                             "status": "beyond_singular_set", "reason": "made up"}],
            "operations": {"ADP": 900, "ADP_frozen": 440, "ADP_learned": 7700,
                           "ADP_learned_frozen": 440, "LQR": 390}, "dt_s": 0.001,
            "model_consistency_error": 1e-15, "notes": ["a note"]}


@pytest.fixture
def small_result():
    rng = np.random.default_rng(0)
    a = np.linspace(-0.2, 0.5, 3)
    slices = {0: {"a": a, "J_star": np.array([1.0, np.nan, 2.0]), "ADP paper": a ** 2,
                  "ADP learned": 1.5 * a ** 2, "LQR": 2 * a ** 2},
              1: {"a": a, "J_star": a ** 2, "ADP paper": a ** 2, "ADP learned": a ** 2,
                  "LQR": a ** 2}}
    settings = CompareSettings()
    report = {"settings": settings.to_json(),
              "scenarios": {"line_nominal": _scenario_report("line_nominal", with_rhc=True),
                            "circle_disturbed": _scenario_report("circle_disturbed",
                                                                 with_rhc=False)},
              "keys": COMPARE_KEYS}
    arrays = {"line_nominal": {"slices": slices, "hjb": {"paper": rng.normal(size=5),
                                                         "learned": rng.normal(size=5),
                                                         "lqr": rng.normal(size=5)}},
              "circle_disturbed": {"slices": {}, "hjb": {"paper": rng.normal(size=4),
                                                         "learned": rng.normal(size=4),
                                                         "lqr": rng.normal(size=4)}}}
    return CompareResult(report=report, arrays=arrays)


def _assert_trees_equal(a, b):
    assert list(a) == list(b)   # same keys, same types (int slice index), same order
    for k in a:
        if isinstance(a[k], dict):
            _assert_trees_equal(a[k], b[k])
        else:
            assert a[k].dtype == b[k].dtype
            np.testing.assert_array_equal(a[k], b[k])   # NaN == NaN here


def test_compare_result_round_trip(small_result, tmp_path):
    res = small_result
    from wmr_symbolic.studies.compare_settings import EXTRA_POSES
    assert res.report["settings"]["extra_poses"] == [list(p) for p in EXTRA_POSES]
    npz, js = res.save(tmp_path / "cmp")
    assert (npz.name, js.name) == ("cmp.npz", "cmp.json")
    back = CompareResult.load(tmp_path / "cmp.json")
    assert back.report == res.report
    assert list(back.report["scenarios"]) == ["line_nominal", "circle_disturbed"]
    _assert_trees_equal(back.arrays, res.arrays)
    with np.load(npz, allow_pickle=False) as data:   # plain arrays, no pickle
        assert "line_nominal/slices/0/J_star" in data.files


def test_compare_result_rejects_bad_input(small_result, tmp_path):
    with pytest.raises(WMRTypeError, match=r"report\['x'\]: expected a JSON value"):
        CompareResult(report={"x": object()}, arrays={})
    with pytest.raises(WMRTypeError, match="arrays"):
        CompareResult(report={}, arrays={"s": {"hjb": ["a", "b"]}})
    with pytest.raises(ParameterError, match="report: expected finite numbers"):
        CompareResult(report={"x": float("nan")}, arrays={}).save(tmp_path / "nan")
    with pytest.raises(ConfigError, match="expected file"):
        CompareResult.load(tmp_path / "missing")


def test_write_compare_from_loaded_result(small_result, tmp_path):
    from wmr_symbolic.studies.compare_report import write_compare
    small_result.save(tmp_path / "cmp")
    back = CompareResult.load(tmp_path / "cmp")
    files = write_compare(out_dir=tmp_path / "a", result=small_result, command="wmr compare")
    # the loaded result, with the figures drawn by two forked processes: the same files
    assert write_compare(out_dir=tmp_path / "b", result=back, command="wmr compare",
                         workers=2) == files
    assert files[:3] == ["compare.md", "compare.json", "timing.json"]
    assert "line_nominal_value_slices.png" in files
    assert "circle_disturbed_value_slices.png" not in files
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    with pytest.raises(ParameterError, match="workers"):
        write_compare(out_dir=tmp_path / "d", result=back, command="wmr compare", workers=0)
    assert not (tmp_path / "d").exists()
    md = (tmp_path / "a" / "compare.md").read_text()
    assert "## circle_disturbed" in md and "| 7.5 (1.630) | — |" in md
    with pytest.raises(WMRTypeError, match="result: expected CompareResult"):
        write_compare(out_dir=tmp_path / "c", result=small_result.report, command="wmr compare")


def test_closed_loop_cost_scores_the_run_as_simulate_does():
    """The lightweight scoring of compare equals SimulationResult's, for a run that finishes
    and one that stops (torque bound: the actuator's stop rule), bit for bit (same samples,
    same failure check)."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    base = BUILTIN["line_disturbed"]
    cfg = _scored_config(replace(base, t_final=5.0,
                                 controller=replace(base.controller, actuator="stop")))
    design = lqr_design(cfg)
    loop = WMRClosedLoop(cfg)
    statuses = []
    for pose in (cfg.pose0, (0.4, -0.3, 0.3)):
        one = loop.with_initial_state(pose0=pose)
        a, r = closed_loop_cost(loop=one, design=design), one.simulate()
        xT = r.x[-1]
        assert a.status == r.status and a.failure == r.metrics["failure"]
        assert a.cost == float(r.metrics["running_cost"]) + float(xT @ design.P @ xT)
        assert a.final_weights == tuple(float(w) for w in r.W[-1])
        assert a.ok_cost == (a.cost if a.status == "ok" else None)
        statuses.append(a.status)
    assert statuses == ["ok", "torque_bound"]


def test_compare_settings_reject_bad_nmpc_and_study_settings():
    with pytest.raises(ParameterError, match="^mode: expected 'rti' or 'exact', found 'fast'$"):
        RHCSettings(mode="fast")
    with pytest.raises(ParameterError, match="study_samples: expected divisors of study_t_final"):
        StudyGrid(study_samples=(0.3,))
    with pytest.raises(ParameterError, match="study_horizons"):
        StudyGrid(study_horizons=(-1.0,))
    with pytest.raises(WMRTypeError, match="^compile_j_star: expected a bool, found 1$"):
        ProblemSettings(compile_j_star=1)
    with pytest.raises(ParameterError, match="^rhc.horizon: expected an integer multiple of "
                                             "problem.interval = 0.3 s, found 2 s$"):
        CompareSettings(problem=ProblemSettings(interval=0.3))
    with pytest.raises(WMRTypeError, match="^grid: expected StudyGrid, found dict$"):
        CompareSettings(grid={})
    assert CompareSettings().rhc.mode == "rti" and CompareSettings().problem.compile_j_star


def test_compare_settings_flat_names_round_trip():
    """compare.json keeps the flat names of the settings; from_json inverts to_json."""
    import json
    st = CompareSettings(problem=ProblemSettings(interval=0.05, gap_check=False),
                         rhc=RHCSettings(horizon=1.0, mode="exact"),
                         grid=StudyGrid(extra_poses=((0.1, 0.2, 0.3),), study_scenario=None))
    flat = st.to_json()
    assert list(flat)[:5] == ["interval", "substeps", "rhc_horizon", "rhc_mode", "solver"]
    assert (flat["interval"], flat["rhc_horizon"], flat["rhc_mode"]) == (0.05, 1.0, "exact")
    assert CompareSettings.from_json(json.loads(json.dumps(flat))) == st
    assert CompareSettings.from_json({"slice_points": 0}).grid.slice_points == 0
    with pytest.raises(ConfigError, match="did you mean 'interval'"):
        CompareSettings.from_json({"intervall": 0.1})


def _report_twice(progress, name):
    progress.update(1, f"{name} half")
    progress.update(1, f"{name} done")
    return name


def test_progress_is_one_reporter_in_the_parent_and_in_forked_workers():
    """A task in a worker reports through the reporter it is given (no module-level queue);
    the parent's reporter gets every update; a bool or a bare function is no reporter."""
    import io

    from wmr_symbolic.core.parallel import ForkedPool, in_forked_processes
    from wmr_symbolic.core.progress import Prefixed, Progress, check_progress

    class Notes:
        def __init__(self):
            self.seen = []

        def update(self, n=1, note=""):
            self.seen.append((n, note))

    notes = Notes()
    with ForkedPool(workers=2, progress=Prefixed(notes, "run")) as pool:
        futures = [pool.submit(_report_twice, pool.reporter, name) for name in ("a", "b")]
        while not all(f.done() for f in futures):
            pool.forward(timeout=0.05)
    assert [f.result() for f in futures] == ["a", "b"]
    assert sorted(notes.seen) == [(1, "run: a done"), (1, "run: a half"), (1, "run: b done"),
                                  (1, "run: b half")]
    counted = Notes()
    assert in_forked_processes([(str, (i,), {}, f"call {i}") for i in range(3)], workers=2,
                               progress=counted) == ["0", "1", "2"]
    assert counted.seen == [(1, "call 0"), (1, "call 1"), (1, "call 2")]
    for bad in (True, print):
        with pytest.raises(WMRTypeError, match="progress: expected a reporter"):
            check_progress(bad)
    out = io.StringIO()
    messages = Progress(None, "wmr x", stream=out)
    messages.update(0, "first")
    messages.update(0, "second")
    assert out.getvalue() == "wmr x: first\nwmr x: second\n"


def test_compare_md_folds_twins_and_reports_a_rejected_pose_once(small_result, tmp_path):
    """A disturbed twin (same problem, poses and controllers) is a subsection of its nominal
    scenario, not a section of its own; a pose left out is said once, in the pose set."""
    import copy

    from wmr_symbolic.studies.compare_report import write_compare
    rep = copy.deepcopy(small_result.report)
    nominal = rep["scenarios"]["line_nominal"]
    twin = copy.deepcopy(nominal)
    twin.update(scenario="line_disturbed", disturbed=True, notes=["disturbed plant"])
    twin["initial_states"][0]["costs"]["J_ADP"] = 7.6
    twin["initial_states"][0]["ratios"]["J_ADP"] = 7.6 / 4.6
    rep["scenarios"] = {"line_nominal": nominal, "line_disturbed": twin}
    arrays = {"line_nominal": small_result.arrays["line_nominal"],
              "line_disturbed": {"slices": {}, "hjb": small_result.arrays["line_nominal"]["hjb"]}}
    write_compare(out_dir=tmp_path / "o", result=CompareResult(report=rep, arrays=arrays),
                  command="wmr compare")
    md = (tmp_path / "o" / "compare.md").read_text()
    assert md.index("## Verdict") < md.index("## Pose set") < md.index("## line_nominal")
    assert "## line_disturbed" not in md
    assert "### With slip and disturbance: line_disturbed" in md
    assert "| line_nominal (→ line_disturbed) | ADP paper | 1.6304 → 1.6522 |" in md
    assert "+2.2e-02" in md                      # the twin as a difference from nominal
    assert md.count("made up") == 1              # the rejected pose's reason, once
    assert "| line_nominal | line_disturbed |" not in md   # the twin shares the checks


def test_compare_figures_name_what_they_draw(small_result):
    """The cost bars have one readable label per controller (no overlapping ticks) and no
    zero bar for a stopped run; the slice plot calls J* the optimum, not the NMPC."""
    from wmr_symbolic.studies import compare_figures
    from wmr_symbolic.studies.compare_markdown import controller_rows
    figs = []
    real = compare_figures._save
    try:
        compare_figures._save = lambda fig, path: figs.append(fig)
        rep = small_result.report["scenarios"]["line_nominal"]
        compare_figures.plot_costs("x.png", name="line_nominal", rep=rep)
        compare_figures.plot_value_slices("y.png",
                                          slices=small_result.arrays["line_nominal"]["slices"])
    finally:
        compare_figures._save = real
    bars, slices = figs
    ax = bars.axes[0]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == [r[0] for r in controller_rows(rep)]
    assert ax.get_xlabel() == "cost / J*(h) [–]"     # the made-up report has no J*₀
    widths = sorted(p.get_width() for p in ax.patches)
    assert 0.0 not in widths and len(widths) == len(labels) - 1     # the stopped run: no bar
    assert any("torque_bound" in t.get_text() for t in ax.texts)
    bars.canvas.draw()
    boxes = [t.get_window_extent() for t in ax.get_yticklabels()]
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
    for axx in slices.axes:
        legend = [t.get_text() for t in axx.get_legend().get_texts()]
        assert "J* (optimal cost)" in legend and not any("NMPC" in t for t in legend)
        assert axx.get_xlabel().startswith("x") and "[m" in axx.get_xlabel()
        assert axx.get_ylabel()


def test_verdict_takes_the_roa_area_of_each_map(small_result, tmp_path):
    """``--roa``: a built-in scenario's map is (scenario, preset) or (scenario, lqr); a
    configuration's own map is (its name, configured) and its robot's LQR (name, lqr)."""
    import copy

    from wmr_symbolic.studies.compare_markdown import compare_markdown
    rep = copy.deepcopy(small_result.report)
    roa = {("line_nominal", "paper"): {"area": 1.111}, ("line_nominal", "lqr"): {"area": 2.222}}
    md = compare_markdown(report=rep, header="", roa=roa)
    assert "| line_nominal | ADP paper | " in md
    def area(md, label):   # the ROA column of a verdict row
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| line_nominal | {label} |"))
        return row.split("|")[7].strip()
    assert area(md, "ADP paper") == "1.111" and area(md, "LQR") == "2.222"
    assert area(md, "ADP learned") == "—" and area(md, "ADP paper frozen") == "—"
    mine = rep["scenarios"]["line_nominal"]
    mine["controllers"]["learned"].update(name="mine_learned", source="mine.toml")
    mine["controllers"]["paper"].update(name="mine", source="mine.toml")
    roa = {("mine_learned", "configured"): {"area": 3.333}, ("mine", "lqr"): {"area": 4.444}}
    md = compare_markdown(report=rep, header="", roa=roa)
    assert area(md, "ADP mine_learned") == "3.333" and area(md, "LQR") == "4.444"
    assert area(md, "ADP mine") == "—"          # no map of this one


def test_nmpc_is_scored_from_every_pose_with_the_cost_of_that_pose(tmp_path, build_cache):
    """The NMPC ran from the own pose only, so its mean and max were missing from the verdict.
    Now every pose scored has J_NMPC and an outcome (robot/outcome.py), and the cost is the one
    *from that pose*: the RTI with a 2 s horizon reproduces J*(h) of each pose (the own pose's
    run reused elsewhere would be off by the difference of the poses' J*, 4.596 against
    0.714); one progress step per pose for it, as progress_steps counts."""
    from wmr_symbolic.core.cache import ResultCache
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.compare_run import _steps_of
    from wmr_symbolic.studies.compare_scenario import compare_scenario

    class Count:
        def __init__(self):
            self.n, self.notes = 0, []

        def update(self, n=1, note=""):
            self.n += n
            self.notes.append(note)

    cfg = BUILTIN["line_nominal"]
    extra = ((-0.45, 0.0, 0.0),)
    st = CompareSettings(grid=StudyGrid(extra_poses=extra, slice_points=0, hjb_samples=10,
                                        study_scenario=None))
    count = Count()
    res = compare_scenario(cfg=cfg, controllers={"paper": cfg}, settings=st, progress=count,
                           store=ResultCache(tmp_path, build=build_cache)).to_json()
    states = res["initial_states"]
    assert [tuple(e["pose0"]) for e in states] == [tuple(cfg.pose0), *extra]
    ratios = []
    for e in states:
        assert e["statuses"]["NMPC"] == "ok", e["pose0"]
        assert e["costs"]["J_NMPC"] is not None, e["pose0"]
        ratios.append(e["costs"]["J_NMPC"] / e["costs"]["J_star"])
    # measured 1.000025 (own pose) and 0.999995: the integration error of the prediction
    # model and the 2 s horizon (1.0018 from (-0.15, 0.3, 0.4), where the horizon is short
    # for the turn); the poses differ in J* by 6x, so a cost from another pose fails by far
    np.testing.assert_allclose(ratios, 1.0, atol=1e-4)
    assert "rhc" in states[0] and not any("rhc" in e for e in states[1:])
    assert count.notes.count("line_nominal: NMPC") == len(states)
    assert count.n == _steps_of(st, len(states), True, False, cfg.name)


def test_verdict_gives_the_nmpc_mean_and_max_over_every_pose(small_result):
    """The NMPC row said "own pose only" for its mean and max.  With a run from every pose it
    has them like every other row; a report where it ran from fewer poses than scored says so
    instead of averaging the poses it has."""
    import copy

    from wmr_symbolic.studies.compare_markdown import compare_markdown
    rep = copy.deepcopy(small_result.report)
    line = rep["scenarios"]["line_nominal"]
    other = copy.deepcopy(line["initial_states"][0])
    for k in ("rhc", "J_star_check"):
        other.pop(k)
    other["pose0"] = [-0.45, 0.0, 0.0]
    other["costs"]["J_NMPC"], other["ratios"]["J_NMPC"] = 4.8, 4.8 / 4.6
    line["initial_states"].append(other)

    def nmpc_cells(md):
        row = next(ln for ln in md.splitlines() if ln.startswith("| line_nominal | NMPC |"))
        return [c.strip() for c in row.split("|")[3:6]]
    md = compare_markdown(report=rep, header="", roa=None)
    assert nmpc_cells(md) == ["1.0000", f"{(1 + 4.8 / 4.6) / 2:.4f}", f"{4.8 / 4.6:.4f}"]
    assert "NMPC** (the real-time NMPC): 1.0000–1.0435 × J*(h) (mean 1.0217) over 2 poses" in md
    other["statuses"]["NMPC"] = None
    other["costs"]["J_NMPC"] = other["ratios"]["J_NMPC"] = None
    md = compare_markdown(report=rep, header="", roa=None)
    assert nmpc_cells(md) == ["1.0000", "ran from 1 of 2 poses", "ran from 1 of 2 poses"]
