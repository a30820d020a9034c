"""`wmr derive`: committed derivations are fresh, output is deterministic, bad input exits 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from staleness import compare_file

from wmr_symbolic.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_committed_derivations_are_fresh(tmp_path):
    assert main(["derive", "--quiet", "--no-cache", "--out", str(tmp_path)]) == 0
    for name in ("wmr_model.md", "model.json", "benchmark_problem.md"):
        bad = compare_file(tmp_path / name, ROOT / "derivations" / name)
        assert bad is None, f"derivations/{name} is stale ({bad}): rerun `wmr derive`"


def test_model_json_values(tmp_path):
    main(["derive", "--quiet", "--no-cache", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "model.json").read_text())
    assert data["M"] == [[0.47455, -0.01455], [-0.01455, 0.47455]]
    assert data["det_kappa_at_origin"] == pytest.approx(-0.15 ** 2 * 0.3 / 1.5, rel=1e-15)
    assert data["det_kappa"] == "-r**2*(L + e_p1)/(2*b)"
    assert set(data["_keys"]) == set(data)
    assert "timestamp" not in json.dumps(data).lower()


def test_params_file_changes_output(tmp_path):
    pfile = tmp_path / "p.toml"
    pfile.write_text("L = 0.0\nm_G = 40\n")
    out = tmp_path / "out"
    assert main(["derive", "--quiet", "--no-cache", "--params", str(pfile), "--out",
                 str(out)]) == 0
    data = json.loads((out / "model.json").read_text())
    assert data["det_kappa_at_origin"] == 0.0
    assert data["params"]["m_G"] == 40.0


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "wmr_symbolic", *args], capture_output=True,
                          text=True, cwd=ROOT)


@pytest.mark.parametrize("content, fragment", [
    ("m_G = -3\n", "m_G [kg]: expected a value > 0, found -3"),
    ("mass = 3\n", "unknown parameter key(s) 'mass'"),
    ("m_G = 'heavy'\n", "m_G: expected a real number, found str"),
    ("m_G = \n", "expected valid TOML"),
    ("L = -0.1\n", "L [m]: expected a value >= 0"),
])
def test_bad_parameter_file_exits_2(tmp_path, content, fragment):
    pfile = tmp_path / "bad.toml"
    pfile.write_text(content)
    out = tmp_path / "out"
    res = _run_cli("derive", "--no-cache", "--params", str(pfile), "--out", str(out))
    assert res.returncode == 2
    assert fragment in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr
    assert not out.exists()


def test_missing_parameter_file_exits_2(tmp_path):
    res = _run_cli("derive", "--params", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "expected an existing file" in res.stderr


def test_unwritable_output_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = _run_cli("derive", "--out", str(blocker / "sub"))
    assert res.returncode == 2
    assert res.stderr.startswith("wmr derive: error: output folder")
    assert len(res.stderr.strip().splitlines()) == 1


def test_failure_leaves_no_partial_output(tmp_path, monkeypatch):
    import wmr_symbolic.studies.derive as derive_mod
    out = tmp_path / "o"

    def boom(params, digest):   # a failure of the toolkit's own (exit 2) in the middle of the work
        from wmr_symbolic.core.errors import NumericalFailure
        raise NumericalFailure("injected", "injected failure")
    monkeypatch.setattr(derive_mod, "markdown", boom)
    assert main(["derive", "--quiet", "--no-cache", "--out", str(out)]) == 2
    assert not out.exists()


def test_derivations_are_reused_from_the_cache_only_for_the_same_inputs(tmp_path):
    """A cached derivation writes the same bytes; other parameters derive again."""
    from wmr_symbolic.core.cache import ResultCache
    from wmr_symbolic.robot.params import WMRParams
    from wmr_symbolic.studies.derive import write_derivations
    store = ResultCache(tmp_path / "cache")
    names = write_derivations(out_dir=tmp_path / "a", cache=store)
    assert (store.hits, store.misses) == (0, 1)
    write_derivations(out_dir=tmp_path / "b", cache=store)
    assert (store.hits, store.misses) == (1, 1)
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
        assert compare_file(tmp_path / "b" / name, ROOT / "derivations" / name) is None
    write_derivations(out_dir=tmp_path / "c", params=WMRParams(m_G=40.0), cache=store)
    assert (store.hits, store.misses) == (1, 2)
    data = json.loads((tmp_path / "c" / "model.json").read_text())
    assert data["params"]["m_G"] == 40.0


def test_tree_source_hash_sees_every_file(tmp_path):
    import types

    from wmr_symbolic.core.cache import tree_source_hash
    from wmr_symbolic.core.errors import WMRTypeError
    pkg = tmp_path / "pkg_for_hash"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "m.py").write_text("x = 1\n")
    mod = types.ModuleType("pkg_for_hash")
    mod.__file__ = str(pkg / "__init__.py")
    h0 = tree_source_hash(mod)
    (pkg / "sub" / "m.py").write_text("x = 2\n")       # an edit
    h1 = tree_source_hash(mod)
    (pkg / "sub" / "n.py").write_text("")              # a new file
    h2 = tree_source_hash(mod)
    (pkg / "sub" / "n.py").rename(pkg / "sub" / "o.py")  # a rename
    h3 = tree_source_hash(mod)
    assert len({h0, h1, h2, h3}) == 4 and tree_source_hash(mod) == h3
    with pytest.raises(WMRTypeError, match="expected a package module"):
        tree_source_hash(types)  # a module, not a package


# ------------------------------------------------------------------ what the CLI reports as a bug
@pytest.mark.parametrize("exc", [ValueError("a plain ValueError"), KeyError("no_such_key"),
                                 TypeError("a plain TypeError")])
def test_an_internal_error_is_a_bug_with_its_traceback_and_exit_1(tmp_path, monkeypatch, capsys,
                                                                   exc):
    """Only the toolkit's own errors are one line and exit 2; a plain ValueError, TypeError or
    KeyError raised inside a study is a bug: traceback, exit 1, nothing written."""
    import wmr_symbolic.studies.derive as derive

    def broken(**kwargs):
        raise exc
    monkeypatch.setattr(derive, "write_derivations", broken)
    assert main(["derive", "--quiet", "--no-cache", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and type(exc).__name__ in err
    assert "internal error" in err.splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_a_package_error_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    import wmr_symbolic.studies.derive as derive
    from wmr_symbolic.core.errors import ConfigError

    def bad_input(**kwargs):
        raise ConfigError("my.toml: [x] unknown key(s) 'y'; expected some of z")
    monkeypatch.setattr(derive, "write_derivations", bad_input)
    assert main(["derive", "--quiet", "--no-cache", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == "wmr derive: error: my.toml: [x] unknown key(s) 'y'; expected some of z\n"


def test_the_package_errors_share_one_base_class():
    from wmr_symbolic.core.artifacts import OutputError
    from wmr_symbolic.core.errors import NumericalFailure, WMRError, WMRInputError, WMRTypeError
    from wmr_symbolic.engines.codegen import CodegenError, CompileError
    for cls in (WMRInputError, WMRTypeError, NumericalFailure, OutputError, CodegenError,
                CompileError):
        assert issubclass(cls, WMRError), cls
    assert issubclass(WMRInputError, ValueError) and issubclass(WMRTypeError, TypeError)
    assert not issubclass(KeyError, WMRError)


def test_source_hash_follows_the_package_modules_a_module_imports(tmp_path, monkeypatch):
    """A cache key of a module changes with an edit of a helper it imports (also inside a
    function, also two imports away), and not with an edit of a module it does not import."""
    import importlib
    import sys

    from wmr_symbolic.core.cache import source_closure, source_hash
    pkg = tmp_path / "pkg_closure"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "top.py").write_text("def f():\n    from pkg_closure import mid\n    return mid\n")
    (pkg / "mid.py").write_text("from pkg_closure.leaf import x\n")
    (pkg / "leaf.py").write_text("x = 1\n")
    (pkg / "other.py").write_text("y = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    top = importlib.import_module("pkg_closure.top")
    try:
        assert {p.name for p in source_closure(top)} == {"top.py", "mid.py", "leaf.py",
                                                          "__init__.py"}
        h0 = source_hash(top)
        (pkg / "other.py").write_text("y = 2\n")
        assert source_hash(top) == h0
        (pkg / "leaf.py").write_text("x = 2\n")
        assert source_hash(top) != h0
    finally:
        for name in [n for n in sys.modules if n.startswith("pkg_closure")]:
            del sys.modules[name]
