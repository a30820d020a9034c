"""The committed closed-loop reports are what `wmr all` writes today (staleness test)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN_DEPENDENT = ("timing.json", "result.npz", "result.json",
                 "excitation.npz")   # git-ignored, see .gitignore


@pytest.mark.slow
def test_committed_simulation_reports_are_fresh(tmp_path):
    from wmr_symbolic.studies.simulate import write_simulation_reports
    write_simulation_reports(out_dir=tmp_path, quiet=True)
    produced = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")
                      if p.is_file() and p.name not in RUN_DEPENDENT)
    assert produced, "nothing was generated"
    stale = [str(rel) for rel in produced
             if not (ROOT / "reports" / rel).is_file()
             or (ROOT / "reports" / rel).read_bytes() != (tmp_path / rel).read_bytes()]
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


def _stale_files(produced_root, committed_root):
    produced = sorted(p.relative_to(produced_root) for p in produced_root.rglob("*")
                      if p.is_file() and p.name not in RUN_DEPENDENT and "parts" not in p.parts)
    assert produced, "nothing was generated"
    return [str(rel) for rel in produced
            if not (committed_root / rel).is_file()
            or (committed_root / rel).read_bytes() != (produced_root / rel).read_bytes()]


@pytest.mark.slow
def test_committed_compare_report_is_fresh(tmp_path, capfd):
    from wmr_symbolic.cli import main
    assert main(["compare", "--quiet", "--no-cache", "--out", str(tmp_path)]) == 0
    # no solver step evaluates the model at kappa's singularity (a state bound of every OCP):
    # CasADi printed "NaN detected" warnings here before (issue 10); nothing else is printed
    err = capfd.readouterr().err
    assert "CasADi" not in err and "NaN" not in err, err[-2000:]
    stale = _stale_files(tmp_path, ROOT / "reports" / "compare")
    assert not stale, f"reports/compare is stale, rerun `wmr compare --out reports/compare`: {stale}"


@pytest.mark.slow
def test_committed_sweep_report_is_fresh(tmp_path):
    from wmr_symbolic.cli import main
    assert main(["sweep", "--quiet", "--no-cache", "--out", str(tmp_path)]) == 0
    stale = _stale_files(tmp_path, ROOT / "reports" / "sweep")
    assert not stale, f"reports/sweep is stale, rerun `wmr sweep --out reports/sweep`: {stale}"


def test_numerical_kernels_are_pinned_in_the_test_process():
    """The staleness tests compare bytes: the kernels must be the pinned ones (docs/design.md,
    "Reproducible artifacts"); conftest imports wmr_symbolic before NumPy for that."""
    import os

    import wmr_symbolic
    for key, value in wmr_symbolic.KERNEL_PINS.items():
        assert os.environ.get(key) == value, (key, os.environ.get(key))
