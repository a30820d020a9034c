"""Building and loading C libraries (wmr_symbolic.engines.build) and their build cache."""

import os
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.cache import BuildCache, CorruptEntryWarning, ResultCache, as_build_cache
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.engines import build
from wmr_symbolic.engines.build import CompileError, compile_function, run_compiler


def _toy(name="wmr_test_build", scale=3.0):
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.sin(x[0]) * scale + x[1] * x[0]], ["x"], ["y"])


def _library(folder: Path) -> Path:
    (lib,) = (folder / "lib").glob("wmr_test_build_*.so")
    return lib


def _replace_bytes(path: Path, data: bytes) -> None:
    """New content under the same name, as another process's write would leave it (a new
    file: a library this process has loaded keeps its own pages)."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _one_warning(fn):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        out = fn()
    corrupt = [w for w in seen if issubclass(w.category, CorruptEntryWarning)]
    assert len(corrupt) == 1, [str(w.message) for w in seen]
    return out, str(corrupt[0].message)


def test_run_compiler_raises_with_the_stderr_on_failure_missing_program_and_timeout(tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("int f(void) { return }\n")
    with pytest.raises(CompileError, match=r"compiling bad.c: expected exit status 0, found "
                                           r"[1-9]") as info:
        run_compiler(["cc", "-c", bad, "-o", tmp_path / "bad.o"], what="compiling bad.c")
    assert info.value.returncode not in (0, None) and "error" in info.value.stderr
    assert "compiler stderr:" in str(info.value)
    with pytest.raises(CompileError, match="expected the program 'no-such-cc' on PATH"):
        run_compiler(["no-such-cc", "--version"], what="asking")
    with pytest.raises(CompileError, match="timed out after 0.2 s"):
        run_compiler(["sleep", "5"], what="waiting", timeout=0.2)
    assert run_compiler(["cc", "--version"], what="asking").returncode == 0


def test_compile_function_without_a_folder_compiles_once_per_process():
    f = _toy(scale=1.25)
    first = compile_function(f, flags=("-O0",))
    assert compile_function(f, flags=("-O0",)) is first              # the process's memo
    assert compile_function(f, flags=("-O0",), build_cache=None) is first
    assert compile_function(f, flags=("-O1",)) is not first          # other flags: other key
    x = np.array([0.3, -1.2])
    assert float(first(x)) == float(f(x))
    assert first.name_in() == ["x"] and first.name_out() == ["y"]
    with pytest.raises(WMRTypeError, match="build_cache: expected a BuildCache"):
        compile_function(f, build_cache="folder")


def test_a_folder_keeps_the_library_with_its_hash_and_another_object_loads_it(tmp_path):
    f = _toy()
    a = compile_function(f, flags=("-O0",), build_cache=BuildCache(tmp_path))
    lib = _library(tmp_path)
    stamp = lib.stat().st_mtime_ns
    assert Path(str(lib) + ".sha256").is_file()
    b = compile_function(f, flags=("-O0",), build_cache=ResultCache(tmp_path))  # its build
    assert lib.stat().st_mtime_ns == stamp                                      # not rebuilt
    x = np.array([0.3, -1.2])
    assert float(a(x)) == float(b(x)) == float(f(x))
    assert not [p for p in (tmp_path / "lib").iterdir() if p.name.startswith(".tmp_")]


@pytest.mark.parametrize("damage", ["truncated", "wrong_hash", "no_hash"])
def test_a_damaged_library_is_recompiled_with_one_warning_not_loaded(tmp_path, damage):
    """A library cut short (which casadi.external would load and crash the process with a bus
    error), one whose recorded hash does not match and one without a hash: each is a miss,
    one warning names it, it is compiled again and replaced, and the result is the fresh one."""
    f = _toy()
    fresh = compile_function(f, flags=("-O0",), build_cache=BuildCache(tmp_path))
    lib = _library(tmp_path)
    good = lib.read_bytes()
    hash_file = Path(str(lib) + ".sha256")
    if damage == "truncated":
        _replace_bytes(lib, good[: len(good) // 3])
    elif damage == "wrong_hash":
        _replace_bytes(hash_file, b"0" * 64 + b"\n")
    else:
        hash_file.unlink()
    again, message = _one_warning(
        lambda: compile_function(f, flags=("-O0",), build_cache=BuildCache(tmp_path)))
    assert str(lib) in message and "\n" not in message
    assert lib.read_bytes() == good                                   # the same bits again
    assert BuildCache(tmp_path).checked_file(lib)
    x = np.array([0.7, 0.1])
    assert float(again(x)) == float(fresh(x)) == float(f(x))
    with warnings.catch_warnings():                                   # sound now: no warning
        warnings.simplefilter("error")
        compile_function(f, flags=("-O0",), build_cache=BuildCache(tmp_path))


def test_a_truncated_model_entry_is_derived_again(tmp_path, monkeypatch):
    """The derived model's entry of a build cache, truncated: derived again with one warning
    and stored anew (the derivation is stubbed: only the cache is under test)."""
    from wmr_symbolic.robot import model as M
    calls = []
    monkeypatch.setattr(M, "_derive_model", lambda: calls.append(1) or "derived")
    monkeypatch.setattr(M, "_model_to_json", lambda m: {"m": m})
    monkeypatch.setattr(M, "_model_from_json", lambda v: "loaded " + v["m"])
    cache = BuildCache(tmp_path)
    assert M._cached_model(cache) == "derived" and calls == [1]
    assert M._cached_model(cache) == "loaded derived" and calls == [1]
    (entry,) = (tmp_path / "model").glob("*.json")
    _replace_bytes(entry, entry.read_bytes()[:40])
    out, message = _one_warning(lambda: M._cached_model(BuildCache(tmp_path)))
    assert out == "derived" and calls == [1, 1] and str(entry) in message
    assert M._cached_model(cache) == "loaded derived"


def test_build_cache_without_a_folder_stores_nothing_and_pickles(tmp_path):
    import pickle
    c = BuildCache()
    assert c.get("model", {"a": 1}) is None and c.put("model", {"a": 1}, 2) is None
    assert c.misses == 1
    with c.lock("lib", "x", what="a library"):
        pass
    assert pickle.loads(pickle.dumps(c)).folder is None
    assert as_build_cache(ResultCache(tmp_path)).folder == tmp_path
    (tmp_path / "file").write_text("")
    from wmr_symbolic.core.cache import CacheError
    with pytest.raises(CacheError, match="build cache folder .*: expected a folder"):
        BuildCache(tmp_path / "file")


def test_every_compiler_run_goes_through_run_compiler():
    """The modules that compile do not run the compiler by themselves (one checked run)."""
    import inspect

    from wmr_symbolic.engines import codegen, cverify, nmpc, rti
    from wmr_symbolic.studies import bench_c, c_folder, c_guard
    for mod in (codegen, cverify, nmpc, rti, c_folder, c_guard, bench_c):
        src = inspect.getsource(mod)
        assert "run_tool(" not in src and "CompileError(f\"compiling" not in src, mod
    assert codegen.CompileError is build.CompileError
    assert codegen.compile_shared is build.compile_shared
