"""The committed closed-loop reports are what `wmr all` writes today (staleness tests).

reports/simulate and reports/compare are checked without recomputing them whole, as
tests/test_roa.py checks reports/roa: (1) the committed data was made from what the current
code specifies, (2) the reports rendered now from the committed data equal the committed
reports, (3) a spread-out subset recomputed now equals the committed numbers; a test per
report shows that each of the three checks fails on a changed copy.  reports/sweep is still
regenerated whole (``-m slow``).  Files are compared by ``tests/staleness.py``: numbers to its
default tolerance (1e-9 relative: the same code on another CPU differs in the last bits, and
the JSON files round to ten digits), figures by their pixel size.
"""

from pathlib import Path

import pytest
from staleness import stale_files

ROOT = Path(__file__).resolve().parents[1]
RUN_DEPENDENT = ("timing.json", "result.npz", "result.json",
                 "excitation.npz")   # git-ignored, see .gitignore


def _tracked(root: Path) -> list[Path]:
    """The files git tracks below ``root``, relative to it."""
    import subprocess
    out = subprocess.run(["git", "ls-files", "-z", "--", "."], cwd=root, capture_output=True,
                         check=True).stdout.decode()
    return sorted(Path(f) for f in out.split("\0") if f)


def _json_stale(produced, committed, where: str, tmp: Path) -> str | None:
    """``compare_file`` of two JSON values (the staleness rules: numbers to REL; the keys in
    sorted order, as the committed JSON files of the runs have them)."""
    import json
    from staleness import compare_file
    tmp.mkdir(parents=True, exist_ok=True)
    a, b = tmp / f"{where}.produced.json", tmp / f"{where}.committed.json"
    a.write_text(json.dumps(produced, indent=1, sort_keys=True))
    b.write_text(json.dumps(committed, indent=1, sort_keys=True))
    bad = compare_file(a, b)
    return None if bad is None else f"{where}: {bad}"


def _tamper_row(text: str, row_start: str) -> str:
    """``text`` with the first decimal number of the first line that starts with
    ``row_start`` doubled."""
    import re
    lines = text.split("\n")
    i = next(i for i, line in enumerate(lines) if line.startswith(row_start))
    m = re.search(r"\d+\.\d+(e[-+]\d+)?", lines[i])
    lines[i] = lines[i][:m.start()] + f"{2 * float(m.group()):.6g}" + lines[i][m.end():]
    return "\n".join(lines)


def _folder_stale(produced: Path, committed: Path, files, *, others: bool = True) -> list[str]:
    """The committed files ``files`` (relative paths) that were not written again below
    ``produced`` or differ from what was, and with ``others`` the files written there that
    are not among them (run-dependent files aside)."""
    from staleness import compare_file
    files = [Path(f) for f in files]
    out = [f"{f}: committed, but no longer written" for f in files
           if not (produced / f).is_file()]
    out += [f"{f}: {bad}" for f in files if (produced / f).is_file()
            for bad in [compare_file(produced / f, committed / f)] if bad]
    if others:
        out += [f"{p.relative_to(produced)}: written, but not committed"
                for p in sorted(produced.rglob("*"))
                if p.is_file() and p.name not in RUN_DEPENDENT
                and p.relative_to(produced) not in files]
    return out


# ---------------------------------------------------------------------------------------------
# reports/simulate, reports/metrics.json, reports/summary.md
# ---------------------------------------------------------------------------------------------
#: The runs recomputed by the fast staleness test: each preset, each reference, nominal and
#: disturbed plant (circle_disturbed is also the tuning study's default row)
SIMULATE_SUBSET = ("circle_disturbed", "line_nominal_learned", "switch_disturbed_designed")


def _simulate_saved_stale(committed: Path, out: Path) -> list[str]:
    """(1) The committed run folders are the runs of the current scenario list and were made
    from its configurations, the tuning rows from its variants; (2) ``metrics.json`` and
    ``summary.md`` rendered from the committed runs equal the committed files."""
    import json

    from staleness import compare_file

    from wmr_symbolic.core.artifacts import Stage
    from wmr_symbolic.core.artifacts import round_floats as _round
    from wmr_symbolic.studies.simulate import TUNING, SavedRun, simulation_configs, write_summary
    cfgs = simulation_configs()
    folders = sorted({f.parts[1] for f in _tracked(committed) if f.parts[0] == "simulate"
                      and len(f.parts) > 2})
    if folders != sorted(c.name for c in cfgs):
        return [f"simulate/: run folders {folders} != {sorted(c.name for c in cfgs)}"]
    stale, runs = [], []
    for c in cfgs:
        run = SavedRun.load(committed / "simulate" / c.name)
        runs.append(run)
        bad = _json_stale(_round(c.to_dict()), run.config, f"{c.name}.config", out / "spec")
        if bad or run.name != c.name:
            stale.append(bad or f"{c.name}: name {run.name!r}")
    top = json.loads((committed / "metrics.json").read_text())
    tuning, conv = top["tuning"], top["convergence_check"]
    want = [[label, {k: list(v) if isinstance(v, tuple) else v for k, v in ch.items()}]
            for label, ch in TUNING]
    if [[t["label"], t["changes"]] for t in tuning] != want:
        stale.append(f"metrics.json: tuning variants {[t['label'] for t in tuning]} != "
                     f"{[w[0] for w in want]}")
    write_summary(Stage(out / "rendered"), runs=runs,
                  excitation={r.name: r.excitation for r in runs}, tuning=tuning, conv=conv,
                  command="wmr all")
    stale += [f"{f}: {bad}" for f in ("metrics.json", "summary.md")
              for bad in [compare_file(out / "rendered" / f, committed / f)] if bad]
    return stale


def _simulate_runs_stale(produced: Path, committed: Path, names) -> list[str]:
    """(3) The run folders ``produced/simulate/<name>/`` equal the committed ones, file by
    file (every committed file of the folder written again)."""
    tracked = _tracked(committed)
    out = []
    for name in names:
        files = [Path(*f.parts[2:]) for f in tracked if f.parts[:2] == ("simulate", name)]
        out += [f"simulate/{name}/{bad}" for bad in _folder_stale(
            produced / "simulate" / name, committed / "simulate" / name, files)]
    return out


def test_committed_simulation_reports_are_fresh(tmp_path, build_cache):
    """Fast staleness check of reports/simulate, reports/metrics.json and reports/summary.md.

    (1) the committed run folders are those of the current scenario list and each was made
    from the configuration the code builds now, the tuning rows from the current variants
    (spec change); (2) ``metrics.json`` and ``summary.md`` rendered from the committed runs
    match the committed files (``tests/staleness.py``; report-code change); (3) a spread-out
    subset of runs (:data:`SIMULATE_SUBSET`), run and written again by the per-run function
    of ``write_simulation_reports``, matches the committed folders file by file, and the
    tuning study's default row (the same run) its committed row (model, controller or loop
    change).  The other tuning variants and the CVODES convergence check are not recomputed.
    """
    import json

    from wmr_symbolic.core.artifacts import round_floats as _round
    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.robot.results import reached_metrics
    from wmr_symbolic.studies.simulate import TUNING, _run_and_write, simulation_configs
    build_model(cache=build_cache)   # the session's derived model, as `wmr all` loads it
    committed = ROOT / "reports"
    stale = _simulate_saved_stale(committed, tmp_path)
    assert not stale, f"reports/simulate is stale, rerun `wmr all`: {stale}"
    by_name = {c.name: c for c in simulation_configs()}
    results = {}
    for name in SIMULATE_SUBSET:
        results[name] = _run_and_write(by_name[name], root=str(tmp_path / "runs"),
                                       prefix=f"simulate/{name}/", command="wmr all",
                                       jit=True, build_cache=build_cache)[0]
    stale = _simulate_runs_stale(tmp_path / "runs", committed, SIMULATE_SUBSET)
    tuning = json.loads((committed / "metrics.json").read_text())["tuning"]
    (row,) = [t for t, (_, ch) in zip(tuning, TUNING) if not ch]   # the default tuning
    m = _round(reached_metrics(results["circle_disturbed"].metrics))
    bad = _json_stale({k: m[k] for k in row if k not in ("label", "changes")},
                      {k: v for k, v in row.items() if k not in ("label", "changes")},
                      "tuning_default", tmp_path / "tuning")
    stale += [bad] if bad else []
    assert not stale, f"reports/simulate is stale, rerun `wmr all`: {stale}"


def test_simulate_staleness_check_sees_each_kind_of_change(tmp_path, build_cache):
    """The checks of the test above fail on a copy of the committed reports with a changed
    configuration (1), a changed summary number (2) and a changed run number (3)."""
    import json
    import shutil

    from wmr_symbolic.robot.model import build_model
    build_model(cache=build_cache)   # the designed preset's critic is designed on it
    committed = ROOT / "reports"
    copy = tmp_path / "reports"
    for f in _tracked(committed):
        if f.parts[0] == "simulate" or len(f.parts) == 1:
            (copy / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(committed / f, copy / f)
    import subprocess   # git ls-files lists the committed files: the copy is a repository
    subprocess.run(["git", "init", "-q"], cwd=copy, check=True)
    subprocess.run(["git", "add", "-A"], cwd=copy, check=True)
    assert _simulate_saved_stale(copy, tmp_path / "a") == []
    assert _simulate_runs_stale(committed, copy, SIMULATE_SUBSET) == []
    run = copy / "simulate" / "switch_disturbed_designed" / "metrics.json"
    doc = json.loads(run.read_text())
    doc["config"]["t_final"] += 1.0                                         # (1)
    run.write_text(json.dumps(doc))
    assert any("switch_disturbed_designed.config" in s
               for s in _simulate_saved_stale(copy, tmp_path / "b"))
    shutil.copy(committed / run.relative_to(copy), run)
    summary = copy / "summary.md"
    summary.write_text(_tamper_row(summary.read_text(), "| line_nominal |"))
    assert [s for s in _simulate_saved_stale(copy, tmp_path / "c")
            if s.startswith("summary.md")]                                   # (2)
    doc = json.loads(run.read_text())
    doc["metrics"]["running_cost"] *= 1 + 1e-6                               # (3)
    run.write_text(json.dumps(doc, sort_keys=True, indent=2) + "\n")
    bad = _simulate_runs_stale(committed, copy, SIMULATE_SUBSET)
    assert len(bad) == 1 and "switch_disturbed_designed/metrics.json" in bad[0], bad


def _reject(constant):
    raise ValueError(f"non-finite JSON constant {constant}")


def test_reports_contain_no_nan():
    """No NaN/Infinity number in any committed JSON, CSV cell or Markdown table cell."""
    import json
    import re
    cell = re.compile(r"(^|[|,])\s*[-+]?(nan|inf|infinity)\s*($|[|,])", re.IGNORECASE | re.MULTILINE)
    checked = 0
    for path in (ROOT / "reports").rglob("*"):
        if path.suffix == ".json":
            json.loads(path.read_text(), parse_constant=_reject)
            checked += 1
        elif path.suffix in (".md", ".csv"):
            assert not cell.search(path.read_text()), path
            checked += 1
    assert checked > 10


# ---------------------------------------------------------------------------------------------
# reports/compare
# ---------------------------------------------------------------------------------------------
#: The scenarios recomputed by the fast staleness test, from their own pose: a problem with a
#: turning reference (omega_ref != 0) on the nominal plant and its disturbed twin (J* with the
#: doubling and gap checks, every ADP preset learning and frozen, the designed critic, LQR,
#: the NMPC, the HJB residuals, the value-function slices)
COMPARE_SUBSET = ("circle_nominal", "circle_disturbed")
COMPARE_COMMAND = "wmr compare --scenarios {} --roa reports/roa"   # what `wmr all` runs


def _compare_saved_stale(committed: Path, out: Path) -> list[str]:
    """(1) The committed ``compare.json`` was made from the settings, scenarios and
    controllers the code builds now; (2) ``compare.md``, ``compare.json`` and the report's
    figures rendered from it equal the committed files, and the committed figures are those
    the report has."""
    import hashlib
    import json

    from staleness import compare_file

    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import problem_key
    from wmr_symbolic.studies.compare_report import figure_files, render_compare
    from wmr_symbolic.studies.compare_run import DEFAULT_SCENARIOS
    from wmr_symbolic.studies.compare_scenario import (
        COMPARE_KEYS,
        controller_settings,
        default_controllers,
    )
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.roa_report import load_roa_areas
    report = json.loads((committed / "compare.json").read_text())
    if list(report["scenarios"]) != list(DEFAULT_SCENARIOS):
        return [f"compare.json: scenarios {list(report['scenarios'])} != {DEFAULT_SCENARIOS}"]
    stale = [bad for bad in [
        _json_stale(CompareSettings().to_json(), report["settings"], "settings", out / "spec"),
        _json_stale(COMPARE_KEYS, report["keys"], "keys", out / "spec")] if bad]
    for name, rep in report["scenarios"].items():
        cfg = BUILTIN[name]
        want = {"controllers": {p: controller_settings(c, source="built-in")
                                for p, c in default_controllers(cfg).items()},
                "problem": hashlib.sha256(problem_key(cfg).encode()).hexdigest(),
                "horizon_s": cfg.t_final, "dt_s": cfg.dt}
        bad = _json_stale(json.loads(json.dumps(want)), {k: rep[k] for k in want},
                          f"{name}.spec", out / "spec")
        stale += [bad] if bad else []
    roa = load_roa_areas(ROOT / "reports" / "roa" / "roa.json")
    files = render_compare(out_dir=out / "rendered", report=report, workers=1, roa=roa,
                           command=COMPARE_COMMAND.format(" ".join(DEFAULT_SCENARIOS)))
    stale += [f"{f}: {bad}" for f in files if f != "timing.json"
              for bad in [compare_file(out / "rendered" / f, committed / f)] if bad]
    figures = sorted(f for fs in figure_files(report).values() for f in fs)
    pngs = sorted(str(f) for f in _tracked(committed) if f.suffix == ".png")
    if figures != pngs:
        stale.append(f"figures: committed {pngs} != the report's {figures}")
    return stale


def _compare_subset_stale(fresh: dict, committed: dict, out: Path) -> list[str]:
    """(3) The scenario reports ``fresh`` (own pose only, as :func:`_compare_subset` computes
    them, without timings) equal the committed ones: every key, the own pose's entry; the
    extra poses are left out (``pose_checks`` and ``initial_states[1:]``)."""
    stale = []
    for name, rep in fresh.items():
        want = {**committed[name], "initial_states": committed[name]["initial_states"][:1],
                "pose_checks": []}
        bad = _json_stale(rep, want, name, out)
        stale += [bad] if bad else []
    return stale


def test_committed_compare_report_is_fresh(tmp_path, capfd, build_cache):
    """Fast staleness check of reports/compare (without recomputing the whole comparison).

    (1) ``compare.json`` was made from the settings, scenario list, controllers and
    benchmark problems the code builds now (spec change); (2) ``compare.md``, ``compare.json``
    and the report's figures rendered now from the committed ``compare.json``
    (``render_compare``, the path of ``wmr compare``) match the committed files
    (``tests/staleness.py``; report-code change); (3) :data:`COMPARE_SUBSET` compared again
    from its own pose, and written by ``write_compare`` (the figures of the plot arrays too),
    equals the committed reports of those scenarios (model, controller, NMPC, J* or HJB
    change).  The extra poses and the horizon study are not recomputed here.
    """
    import json
    from dataclasses import replace

    from wmr_symbolic.core.artifacts import round_floats
    from wmr_symbolic.core.cache import ResultCache
    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.compare_report import split_timing, write_compare
    from wmr_symbolic.studies.compare_result import CompareResult
    from wmr_symbolic.studies.compare_scenario import COMPARE_KEYS, compare_scenario
    from wmr_symbolic.studies.compare_settings import CompareSettings
    build_model(cache=build_cache)   # the session's derived model, as `wmr compare` loads it
    committed = ROOT / "reports" / "compare"
    stale = _compare_saved_stale(committed, tmp_path / "saved")
    assert not stale, f"reports/compare is stale, rerun `wmr compare --out reports/compare`: {stale}"
    full = CompareSettings()
    settings = replace(full, grid=replace(full.grid, extra_poses=()))   # own poses only
    store = ResultCache(tmp_path / "cache", build=build_cache)   # nothing reused but builds
    shared: dict = {}   # the twins share J*, as in `wmr compare`
    comps = {n: compare_scenario(cfg=BUILTIN[n], settings=settings, store=store,
                                 problem_cache=shared, with_study=False)
             for n in COMPARE_SUBSET}
    # no solver step evaluates the model at kappa's singularity (a state bound of every OCP):
    # CasADi printed "NaN detected" warnings here once; nothing else is printed
    err = capfd.readouterr().err
    assert "CasADi" not in err and "NaN" not in err, err[-2000:]
    result = CompareResult(report={"settings": settings.to_json(),
                                   "scenarios": {n: c.to_json() for n, c in comps.items()},
                                   "keys": COMPARE_KEYS},
                           arrays={n: c.arrays() for n, c in comps.items()})
    files = write_compare(out_dir=tmp_path / "subset", result=result, command="subset")
    report = json.loads((committed / "compare.json").read_text())
    fresh = {n: round_floats(split_timing(r)[0]) for n, r in result.report["scenarios"].items()}
    stale = _compare_subset_stale(fresh, report["scenarios"], tmp_path / "fresh")
    stale += _folder_stale(tmp_path / "subset", committed,
                           [f for f in files if f.endswith(".png")], others=False)
    assert not stale, f"reports/compare is stale, rerun `wmr compare --out reports/compare`: {stale}"


def test_compare_staleness_check_sees_each_kind_of_change(tmp_path, build_cache):
    """The checks of the test above fail on a copy of reports/compare with a changed setting
    (1), a changed number of compare.md (2) and a changed number of a recomputed
    scenario's report (3)."""
    import copy
    import json
    import shutil
    import subprocess

    from wmr_symbolic.robot.model import build_model
    build_model(cache=build_cache)   # the designed preset's critic is designed on it
    committed = ROOT / "reports" / "compare"
    dup = tmp_path / "compare"
    dup.mkdir()
    for f in _tracked(committed):
        shutil.copy(committed / f, dup / f)
    subprocess.run(["git", "init", "-q"], cwd=dup, check=True)
    subprocess.run(["git", "add", "-A"], cwd=dup, check=True)
    report = json.loads((committed / "compare.json").read_text())
    doc = json.loads((dup / "compare.json").read_text())
    doc["settings"]["hjb_samples"] += 1                                      # (1)
    (dup / "compare.json").write_text(json.dumps(doc, indent=2) + "\n")
    assert any(s.startswith("settings") for s in _compare_saved_stale(dup, tmp_path / "a"))
    shutil.copy(committed / "compare.json", dup / "compare.json")
    md = (dup / "compare.md").read_text()
    (dup / "compare.md").write_text(_tamper_row(md, "| line_nominal (→ line_disturbed) | ADP"))   # (2)
    assert [s for s in _compare_saved_stale(dup, tmp_path / "b") if s.startswith("compare.md")]
    fresh = copy.deepcopy({n: {**report["scenarios"][n], "pose_checks": [],
                               "initial_states": report["scenarios"][n]["initial_states"][:1]}
                           for n in COMPARE_SUBSET})
    assert _compare_subset_stale(fresh, report["scenarios"], tmp_path / "c") == []
    own = fresh["circle_disturbed"]["initial_states"][0]
    own["costs"]["J_NMPC"] *= 1 + 1e-6                                        # (3)
    bad = _compare_subset_stale(fresh, report["scenarios"], tmp_path / "d")
    assert len(bad) == 1 and "J_NMPC" in bad[0], bad


@pytest.mark.slow
def test_committed_sweep_report_is_fresh(tmp_path):
    from wmr_symbolic.cli import main
    assert main(["sweep", "--quiet", "--no-cache", "--out", str(tmp_path)]) == 0
    stale = stale_files(tmp_path, ROOT / "reports" / "sweep", skip=RUN_DEPENDENT + ("parts",))
    assert not stale, f"reports/sweep is stale, rerun `wmr sweep --out reports/sweep`: {stale}"


def test_numerical_kernels_are_pinned_in_the_test_process():
    """conftest pins the kernels before NumPy loads, so that the suite's processes (this one,
    the CLI subprocesses, the Dask workers) compute alike (docs/design.md, "Reproducible
    artifacts"); a variable the caller set is kept."""
    import os

    from wmr_symbolic.core.process import KERNEL_PINS
    for key, value in KERNEL_PINS.items():
        assert os.environ.get(key) == value, (key, os.environ.get(key))


def test_staleness_comparison_sees_a_changed_number_and_keeps_a_rounding(tmp_path):
    """The shared comparison of the staleness tests fails on a real change and passes a
    last-digit rounding of a printed figure."""
    from staleness import compare_file
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "t.md").write_text("| ok | 93.8 % | 1024 | 0.1234 |\n")
    (b / "t.md").write_text("| ok | 93.8 % | 1024 | 0.1235 |\n")
    assert compare_file(a / "t.md", b / "t.md") is None              # one unit of the last digit
    (b / "t.md").write_text("| ok | 93.8 % | 1023 | 0.1234 |\n")
    assert "1024 != 1023" in compare_file(a / "t.md", b / "t.md")  # a count is exact
    (b / "t.md").write_text("| ok | 93.8 % | 1024 | 0.1237 |\n")
    assert compare_file(a / "t.md", b / "t.md")
    (a / "r.json").write_text('{"x": 1.0000000001, "s": "a"}')
    (b / "r.json").write_text('{"x": 1.0, "s": "a"}')
    assert compare_file(a / "r.json", b / "r.json") is None
    (b / "r.json").write_text('{"x": 1.00001, "s": "a"}')
    assert "r.json.x" in compare_file(a / "r.json", b / "r.json")
    (a / "r.csv").write_text("k,v\nx,0.5\n")
    (b / "r.csv").write_text("k,v\nx,0.5000001\n")
    assert "column 'v'" in compare_file(a / "r.csv", b / "r.csv")
