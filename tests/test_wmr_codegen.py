"""Generated C code of the WMR controller (``wmr codegen``: :mod:`wmr_symbolic.studies.c_export`
and :mod:`wmr_symbolic.studies.c_folder`).

Strict C99 compile of every generated C file, sanitizer run, external == in-memory on 1000
seeded random inputs to 1e-12, the pure-C closed loop == the Python fixed-step simulation to
1e-9, exactly the documented symbols, and the committed ``generated/`` is current.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.cli import main as cli_main
from wmr_symbolic.engines import codegen, cverify
from wmr_symbolic.studies import c_export, c_folder

REPO = Path(__file__).resolve().parents[1]
GENERATED = REPO / "generated"
# files `wmr codegen` writes (build products in generated/example are git-ignored)
GENERATED_FILES = ("README.md", "wmr.c", "wmr.h", "wmr.json", "example/main.c",
                   "example/Makefile")


@pytest.fixture(scope="module")
def loop():
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    return WMRClosedLoop(BUILTIN["line_nominal"], jit=False)


@pytest.fixture(scope="module")
def functions(loop):
    return c_export.build_functions(loop=loop)


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory, loop):
    """``wmr codegen --out TMP`` through the CLI (the closed loop is rebuilt by the command)."""
    out = tmp_path_factory.mktemp("regen") / "generated"
    assert cli_main(["codegen", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def shared_lib(tmp_path_factory, regenerated):
    return codegen.compile_shared(regenerated / "wmr.c",
                                  out_dir=tmp_path_factory.mktemp("lib"))


# ---------------------------------------------------------------------------------------------
# files, determinism, staleness
# ---------------------------------------------------------------------------------------------

def test_regenerated_files_are_exactly_the_listed_ones(regenerated):
    found = sorted(str(p.relative_to(regenerated)) for p in regenerated.rglob("*") if p.is_file())
    assert found == sorted(GENERATED_FILES)


@pytest.mark.parametrize("rel", GENERATED_FILES)
def test_committed_generated_folder_is_current(regenerated, rel):
    committed = GENERATED / rel
    assert committed.is_file(), f"generated/{rel} missing: run `python -m wmr_symbolic codegen`"
    assert committed.read_bytes() == (regenerated / rel).read_bytes(), (
        f"generated/{rel} is stale: run `python -m wmr_symbolic codegen`")


def test_regeneration_in_process_is_byte_identical(tmp_path, loop, regenerated):
    c_folder.write_codegen(out_dir=tmp_path, loop=loop)
    for rel in GENERATED_FILES:
        assert (tmp_path / rel).read_bytes() == (regenerated / rel).read_bytes(), rel


def test_manifest_lists_functions_parameters_options_and_hash(regenerated, functions):
    m = json.loads((regenerated / "wmr.json").read_text())
    assert list(m["functions"]) == sorted(c_export.FUNCTION_NAMES)
    for name, f in functions.items():
        e = m["functions"][name]
        assert [i["name"] for i in e["inputs"]] == list(f.name_in())
        assert [o["name"] for o in e["outputs"]] == list(f.name_out())
        assert [i["shape"] for i in e["inputs"]] == [list(f.size_in(i)) for i in range(f.n_in())]
        assert [o["shape"] for o in e["outputs"]] == [list(f.size_out(i))
                                                       for i in range(f.n_out())]
        for key in ("sz_arg", "sz_res", "sz_iw", "sz_w"):
            assert isinstance(e[key], int) and e[key] >= 0
    assert m["options"]["casadi_real"] == "double"
    assert m["options"]["casadi_int"] == "long long int"
    assert m["parameters"]["nominal_params"]["m_G"] == 30.0
    assert m["parameters"]["function_options"] == {"cse": True}
    assert m["signal_stages"] == ["t", "t + dt/2", "t + dt"]
    digest = m["inputs_sha256"]
    assert len(digest) == 64
    for rel in GENERATED_FILES:
        if rel != "wmr.json":
            assert digest in (regenerated / rel).read_text(), rel
    # the C step signature matches the documented vocabulary
    step = m["functions"]["wmr_closed_loop_step"]
    assert [i["shape"] for i in step["inputs"]] == [[18, 1], [1, 1], [1, 1], [6, 3], [3, 3],
                                                    [3, 3], [2, 3]]


def test_no_dynamic_allocation_and_stateless(regenerated):
    text = (regenerated / "wmr.c").read_text()
    assert not codegen._ALLOC.search(text)
    assert json.loads((regenerated / "wmr.json").read_text())["stateless"] is True


# ---------------------------------------------------------------------------------------------
# compilation, symbols, sanitizers
# ---------------------------------------------------------------------------------------------

def _cc(args, cwd):
    r = codegen.run_tool(["cc", *args], what="test compile")
    assert r.returncode == 0, r.stderr


def test_every_c_file_compiles_strict_c99(regenerated, tmp_path):
    flags = list(codegen.DEFAULT_FLAGS)      # -std=c99 -pedantic -Wall -Wextra -Werror
    _cc([*flags, "-O2", "-c", "-o", str(tmp_path / "wmr.o"), str(regenerated / "wmr.c")],
        tmp_path)
    _cc([*flags, "-O2", "-I", str(regenerated), "-c", "-o", str(tmp_path / "main.o"),
         str(regenerated / "example" / "main.c")], tmp_path)
    hdr = tmp_path / "only_header.c"         # the header on its own
    hdr.write_text('#include "wmr.h"\nint main(void) { return (int)wmr_policy_n_in() - 3; }\n')
    _cc([*flags, "-I", str(regenerated), "-c", "-o", str(tmp_path / "h.o"), str(hdr)], tmp_path)


def test_exported_symbols_are_exactly_the_documented_ones(shared_lib, regenerated):
    documented = codegen.expected_symbols(c_export.FUNCTION_NAMES, prefix="wmr_")
    assert codegen.exported_symbols(shared_lib) == documented
    assert json.loads((regenerated / "wmr.json").read_text())["exported_symbols"] == documented
    readme = (regenerated / "README.md").read_text()
    for name in c_export.FUNCTION_NAMES:
        assert f"`{name}`" in readme
    for sym in ("wmr_casadi_version", "wmr_casadi_int_size", "wmr_casadi_real_size"):
        assert sym in readme


def test_sanitizers(regenerated, functions, tmp_path):
    ok, why = cverify.sanitizer_available()
    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"CI: sanitizers unavailable: {why}")
        pytest.skip(f"sanitizers unavailable: {why}")
    ranges = {"meas": (-0.05, 0.05), "ref": (0.25, 0.35), "z": (-0.05, 0.05), "t": (0.0, 30.0),
              "dt": (0.0, 0.01), "x": (-0.2, 0.2), "wmr_plant_rhs.p": (0.2, 1.0)}
    rep = cverify.sanitizer_check(regenerated / "wmr.c", functions, out_dir=tmp_path,
                                  n_samples=16, ranges=ranges)
    assert rep["passed"] and rep["max_rel_error"] <= 1e-12


# ---------------------------------------------------------------------------------------------
# numerics
# ---------------------------------------------------------------------------------------------

def test_external_matches_in_memory_on_1000_random_inputs(shared_lib, functions):
    rep = c_export.verify_functions(shared_lib, functions, n_samples=1000, seed=7,
                                    rtol=1e-12)
    assert rep["passed"]
    assert set(rep["functions"]) == set(c_export.FUNCTION_NAMES)
    for name, r in rep["functions"].items():
        assert r["max_rel_error"] <= 1e-12, name
        assert r["nonfinite_reference"] == 0, name


def test_sampling_ranges_avoid_the_kappa_singularity(functions):
    f = functions["wmr_controller_step"]
    args = c_export._sample(f, "wmr_controller_step", 1000, np.random.default_rng(7))
    x = np.array(f.map(1000)(*args)[5])
    assert np.abs(x[0] + 0.3).min() > 0.05       # |e_p1 + L|, L = 0.3 m


def test_exported_functions_equal_the_closed_loop_parts(loop, functions):
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(-0.2, 0.2, 4)
        W = rng.uniform(-2, 2, 10)
        eta = rng.uniform(-1, 1, 2)
        tau = rng.uniform(-5, 5, 2)
        om = rng.uniform(-1, 1)
        np.testing.assert_array_equal(functions["wmr_policy"](x, W, om), loop.adp.policy(x, W, om))
        np.testing.assert_array_equal(functions["wmr_critic_value"](x, W),
                                      loop.adp.critic_value(x, W))
        d_hat, eta_dot = functions["wmr_observer"](x, tau, eta, om)
        np.testing.assert_array_equal(d_hat, loop.observer.d_hat(x, eta))
        np.testing.assert_array_equal(eta_dot, loop.observer.eta_rate(x, tau, eta, om))


def test_closed_loop_step_equals_python_step_with_signals_at_stage_times(loop, functions):
    """Same RK4 formulation as WMRClosedLoop.fns.step when fed its signals at t, t+dt/2, t+dt."""
    step, sig = functions["wmr_closed_loop_step"], loop.fns.signals
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(50):
        z = rng.uniform(-0.05, 0.05, 18)
        t, dt = rng.uniform(0, 30), rng.uniform(0, 0.01)
        s = [sig(tt) for tt in (t, t + dt / 2, t + dt)]
        cols = [np.hstack([np.array(si[j]) for si in s]) for j in range(4)]
        got = step(z, t, dt, *cols)
        ref = loop.fns.step(z, t, dt)
        for a, b in zip(got, ref):
            worst = max(worst, float(np.abs(np.array(a) - np.array(b)).max()))
    assert worst <= 1e-13


def test_pure_c_closed_loop_matches_python_simulation(loop, regenerated, tmp_path):
    exe = c_folder.build_example(generated_dir=regenerated, out_dir=tmp_path)
    C = c_folder.run_example(exe, out_csv=tmp_path / "trajectory.csv")
    res = loop.simulate()
    assert res.status == "ok"
    assert C.shape == (loop.config.steps + 1, 1 + 18)
    np.testing.assert_array_equal(C[:, 0], res.t)
    for name, cols in (("xp", slice(1, 6)), ("W", slice(6, 16)), ("eta", slice(16, 18))):
        diff = np.abs(C[:, cols] - getattr(res, name)).max()
        assert diff <= 1e-9, (name, diff)
    assert np.abs(C[:, 18] - res.J).max() <= 1e-9


def test_example_writes_csv_to_stdout(regenerated, tmp_path):
    import subprocess
    exe = c_folder.build_example(generated_dir=regenerated, out_dir=tmp_path)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0
    lines = r.stdout.splitlines()
    assert lines[0].startswith("t,x_M,y_M,theta")
    assert len(lines) == 30001 + 1
    bad = subprocess.run([str(exe), "a", "b"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2


def test_makefile_builds_the_example(regenerated, tmp_path):
    import shutil
    import subprocess
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    work = tmp_path / "g"
    shutil.copytree(regenerated, work)
    r = subprocess.run(["make", "-C", str(work / "example")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert (work / "example" / "wmr_example").is_file()


# ---------------------------------------------------------------------------------------------
# CLI and benchmark
# ---------------------------------------------------------------------------------------------

def test_cli_bad_out_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli_main(["codegen", "--quiet", "--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wmr codegen: error:")


def test_build_functions_rejects_a_jit_loop():
    from wmr_symbolic.core.errors import WMRInputError

    class Fake:
        jit = True

    with pytest.raises(WMRInputError):
        c_export.build_functions(loop=Fake())


def test_bench_codegen_reports_all_times(loop):
    r = c_folder.bench_codegen(n_calls=20000, n_python_calls=200, loop=loop)
    for key in ("c_ns_per_call", "python_ns_per_call", "python_external_ns_per_call",
                "codegen_s", "compile_s"):
        assert np.isfinite(r[key]) and r[key] > 0, key
    assert r["c_ns_per_call"] < r["python_ns_per_call"]
    assert r["build_s"] is None
    assert isinstance(ca.__version__, str)
