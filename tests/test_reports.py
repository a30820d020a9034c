"""The committed closed-loop reports are what `wmr all` writes today (staleness test).

The regenerated files are compared with the committed ones by ``tests/staleness.py``: numbers
to its default tolerance (1e-9 relative: the same code on another CPU differs in the last bits,
and the JSON files round to ten digits), figures by their pixel size.
"""

from pathlib import Path

import pytest
from staleness import stale_files

ROOT = Path(__file__).resolve().parents[1]
RUN_DEPENDENT = ("timing.json", "result.npz", "result.json",
                 "excitation.npz")   # git-ignored, see .gitignore


@pytest.mark.slow
def test_committed_simulation_reports_are_fresh(tmp_path):
    from wmr_symbolic.studies.simulate import write_simulation_reports
    write_simulation_reports(out_dir=tmp_path, quiet=True)
    stale = stale_files(tmp_path, ROOT / "reports", skip=RUN_DEPENDENT)
    assert not stale, f"reports/ is stale, rerun `wmr all`: {stale}"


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


@pytest.mark.slow
def test_committed_compare_report_is_fresh(tmp_path, capfd, monkeypatch):
    from wmr_symbolic.cli import main
    monkeypatch.chdir(ROOT)   # `wmr all` passes --roa reports/roa: the header names it so
    assert main(["compare", "--quiet", "--no-cache", "--roa", "reports/roa",
                 "--out", str(tmp_path)]) == 0
    # no solver step evaluates the model at kappa's singularity (a state bound of every OCP):
    # CasADi printed "NaN detected" warnings here once; nothing else is printed
    err = capfd.readouterr().err
    assert "CasADi" not in err and "NaN" not in err, err[-2000:]
    stale = stale_files(tmp_path, ROOT / "reports" / "compare", skip=RUN_DEPENDENT + ("parts",))
    assert not stale, f"reports/compare is stale, rerun `wmr compare --out reports/compare`: {stale}"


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
