"""Generated C code of the WMR controller (``wmr codegen``: :mod:`wmr_symbolic.studies.c_export`,
:mod:`wmr_symbolic.studies.c_folder`, :mod:`wmr_symbolic.studies.c_guard`; timing:
:mod:`wmr_symbolic.studies.bench_c`).

Strict C99 compile of every generated C file, sanitizer run, external == in-memory on 1000
seeded random inputs to 1e-12, the pure-C closed loop == the Python fixed-step simulation to
1e-9, exactly the documented symbols, and the committed ``generated/`` is current; the rewritten
controller equals the simulator's to rounding; the guarded entry point against its Python
reference (random inputs, NaN/Inf, the κ singularity, saturation; also under the sanitizers);
a second controller configuration with its own prefix.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.cli import main as cli_main
from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.engines import build, codegen, cverify
from wmr_symbolic.studies import bench_c, c_check, c_export, c_folder, c_guard

#: one worker runs this module, so its module fixtures are built once (--dist loadgroup)
pytestmark = pytest.mark.xdist_group("codegen")

REPO = Path(__file__).resolve().parents[1]
GENERATED = REPO / "generated"
# files `wmr codegen` writes (build products in generated/example are git-ignored)
GENERATED_FILES = ("README.md", "wmr.c", "wmr.h", "wmr.json", "wmr_guard.c", "wmr_guard.h",
                   "example/main.c", "example/guarded.c", "example/scenario.h",
                   "example/signals.c", "example/signals.h", "example/Makefile")


@pytest.fixture(scope="module")
def loop():
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    return WMRClosedLoop(BUILTIN["line_nominal"], jit=False)


@pytest.fixture(scope="module")
def functions(loop, build_cache):
    return c_export.build_functions(loop=loop, cache=build_cache)


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory, loop):
    """``wmr codegen --out TMP`` through the CLI (the closed loop is rebuilt by the command)."""
    out = tmp_path_factory.mktemp("regen") / "generated"
    assert cli_main(["codegen", "--quiet", "--no-cache", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def shared_lib(tmp_path_factory, regenerated):
    """``wmr.c`` and ``wmr_guard.c`` as one library, strict flags (``-Werror``)."""
    return codegen.compile_shared(regenerated / "wmr.c", out_dir=tmp_path_factory.mktemp("lib"),
                                  extra_sources=[regenerated / "wmr_guard.c"])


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


def test_regeneration_in_process_is_byte_identical(tmp_path, loop, regenerated, build_cache):
    c_folder.write_codegen(out_dir=tmp_path, loop=loop, cache=build_cache)
    for rel in GENERATED_FILES:
        assert (tmp_path / rel).read_bytes() == (regenerated / rel).read_bytes(), rel


def test_manifest_lists_functions_parameters_options_and_hash(regenerated, functions):
    m = json.loads((regenerated / "wmr.json").read_text())
    assert list(m["functions"]) == sorted([*c_export.function_names(["learned", "designed"])]
                                          + ["wmr_designed_critic_step"])
    assert m["critic_interval"]["wmr_designed_"]["interval"] == 10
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
    assert m["parameters"]["rewritten"] == ["wmr_controller_step", "wmr_controller_update",
                                            "wmr_learned_controller_step",
                                            "wmr_learned_controller_update",
                                            "wmr_designed_controller_step",
                                            "wmr_designed_controller_update"]
    assert m["parameters"]["guard"] == {"tau_bound": 100.0, "kappa_margin": 0.01,
                                        "det_kappa_margin": 0.15 ** 2 * 0.01 / (2 * 0.75)}
    assert m["guard"]["wmr_"]["function"] == "wmr_controller_guarded"
    assert [m["status_codes"][c[0]]["value"] for c in c_guard.GUARD_STATUS] == list(range(7))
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


def test_text_templates_are_package_data_filled_exactly():
    """README, example and guard text come from ``wmr_symbolic/data/c/*.in`` (``@key@``)."""
    import tomllib
    mk = c_folder.fill_template("example_Makefile.in", header="# head\n")
    assert mk.startswith("# head\n# Builds the pure-C") and "@header@" not in mk
    assert "-o $@ main.c" in mk                        # make's own $@ is not a placeholder
    with pytest.raises(WMRInputError, match="placeholders"):
        c_folder.fill_template("example_Makefile.in")
    with pytest.raises(WMRInputError, match="placeholders"):
        c_folder.fill_template("example_Makefile.in", header="", scenario="x")
    folder = REPO / "wmr_symbolic" / "data" / "c"
    names = sorted(p.name for p in folder.iterdir())
    assert names and all(n.endswith(".in") for n in names)
    package_data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["wmr_symbolic"]
    assert "data/c/*.in" in package_data               # a non-editable install has them


def test_no_dynamic_allocation_and_stateless(regenerated):
    text = (regenerated / "wmr.c").read_text()
    assert not codegen._ALLOC.search(text)
    assert json.loads((regenerated / "wmr.json").read_text())["stateless"] is True


# ---------------------------------------------------------------------------------------------
# compilation, symbols, sanitizers
# ---------------------------------------------------------------------------------------------

def _cc(args, cwd):
    r = build.run_tool(["cc", *args], what="test compile")
    assert r.returncode == 0, r.stderr


def test_every_c_file_compiles_strict_c99(regenerated, tmp_path):
    flags = list(codegen.DEFAULT_FLAGS)      # -std=c99 -pedantic -Wall -Wextra -Werror
    _cc([*flags, "-O2", "-c", "-o", str(tmp_path / "wmr.o"), str(regenerated / "wmr.c")],
        tmp_path)
    for name in ("main", "guarded", "signals"):
        _cc([*flags, "-O2", "-I", str(regenerated), "-I", str(regenerated / "example"), "-c",
             "-o", str(tmp_path / f"{name}.o"), str(regenerated / "example" / f"{name}.c")],
            tmp_path)
    _cc([*flags, "-O2", "-I", str(regenerated), "-c", "-o", str(tmp_path / "guard.o"),
         str(regenerated / "wmr_guard.c")], tmp_path)
    hdr = tmp_path / "only_header.c"         # the header on its own
    hdr.write_text('#include "wmr.h"\nint main(void) { return (int)wmr_policy_n_in() - 3; }\n')
    _cc([*flags, "-I", str(regenerated), "-c", "-o", str(tmp_path / "h.o"), str(hdr)], tmp_path)
    ghdr = tmp_path / "only_guard_header.c"  # the guard header on its own (includes wmr.h)
    ghdr.write_text('#include "wmr_guard.h"\nint main(void) { return WMR_GUARD_OK; }\n')
    _cc([*flags, "-I", str(regenerated), "-c", "-o", str(tmp_path / "g.o"), str(ghdr)], tmp_path)


def test_exported_symbols_are_exactly_the_documented_ones(shared_lib, regenerated):
    # `wmr codegen` exports the paper controller and its learned and designed presets
    # (default_variants); the designed one's multi-rate critic has a critic step of its own
    names = [*c_export.function_names(["learned", "designed"]), "wmr_designed_critic_step"]
    documented = codegen.expected_symbols(names, prefix="wmr_")
    assert codegen.exported_symbols(shared_lib) == sorted(
        documented + ["wmr_controller_guarded", "wmr_learned_controller_guarded",
                      "wmr_designed_controller_guarded"])
    assert json.loads((regenerated / "wmr.json").read_text())["exported_symbols"] == documented
    readme = (regenerated / "README.md").read_text()
    for name in names:
        assert f"`{name}`" in readme
    for sym in ("wmr_casadi_version", "wmr_casadi_int_size", "wmr_casadi_real_size"):
        assert sym in readme


def _need_sanitizers():
    ok, why = cverify.sanitizer_available()
    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"CI: sanitizers unavailable: {why}")
        pytest.skip(f"sanitizers unavailable: {why}")


def test_sanitizers(with_variant, functions, tmp_path):
    """Every function of the paper configuration and of the learned variant, one ASan build.

    The folder with the variant holds the paper functions unchanged (checked in
    test_variant_differs_from_paper_only_in_its_settings), so one sanitized build covers both.
    """
    _need_sanitizers()
    out, _, funcs = with_variant
    ranges = {"meas": (-0.05, 0.05), "ref": (0.25, 0.35), "z": (-0.05, 0.05), "t": (0.0, 30.0),
              "dt": (0.0, 0.01), "x": (-0.2, 0.2), "wmr_plant_rhs.p": (0.2, 1.0),
              "tau_bound": (1.0, 100.0)}
    rep = cverify.sanitizer_check(out / "wmr.c", funcs, out_dir=tmp_path, n_samples=16,
                                  ranges=ranges)
    assert rep["passed"] and rep["max_rel_error"] <= 1e-12
    assert set(rep["functions"]) == set(functions) | {"wmr_learned_controller_step",
                                                       "wmr_learned_controller_update"}


# ---------------------------------------------------------------------------------------------
# numerics
# ---------------------------------------------------------------------------------------------

def test_external_matches_in_memory_on_1000_random_inputs(shared_lib, functions):
    rep = c_check.verify_functions(shared_lib, functions, n_samples=1000, seed=7,
                                    rtol=1e-12)
    assert rep["passed"]
    assert set(rep["functions"]) == set(c_export.FUNCTION_NAMES)
    for name, r in rep["functions"].items():
        assert r["max_rel_error"] <= 1e-12, name
        assert r["nonfinite_reference"] == 0, name


def test_sampling_ranges_avoid_the_kappa_singularity(functions):
    f = functions["wmr_controller_step"]
    args = c_check._sample(f, "wmr_controller_step", 1000, np.random.default_rng(7))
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


@pytest.fixture(scope="module")
def example_exe(tmp_path_factory, regenerated):
    """``example/main.c`` + ``wmr.c`` built once (``c_folder.build_example``, -O2, strict)."""
    return c_folder.build_example(generated_dir=regenerated,
                                  out_dir=tmp_path_factory.mktemp("example"))


def test_pure_c_closed_loop_matches_python_simulation(loop, example_exe, tmp_path):
    C = c_folder.run_example(example_exe, out_csv=tmp_path / "trajectory.csv")
    res = loop.simulate()
    assert res.status == "ok"
    assert C.shape == (loop.config.steps + 1, 1 + 18)
    np.testing.assert_array_equal(C[:, 0], res.t)
    for name, cols in (("xp", slice(1, 6)), ("W", slice(6, 16)), ("eta", slice(16, 18))):
        diff = np.abs(C[:, cols] - getattr(res, name)).max()
        assert diff <= 1e-9, (name, diff)
    assert np.abs(C[:, 18] - res.J).max() <= 1e-9


def test_example_writes_csv_to_stdout(example_exe):
    import subprocess
    exe = example_exe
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
    class Fake:
        jit = True

    with pytest.raises(WMRInputError):
        c_export.build_functions(loop=Fake())


def test_bench_codegen_reports_all_times(loop):
    r = bench_c.bench_codegen(n_calls=20000, n_python_calls=200, repeats=3, loop=loop)
    for key in ("c_ns_per_call", "c_ns_min", "c_update_ns_per_call", "c_guarded_ns_per_call",
                "python_ns_per_call", "python_external_ns_per_call", "codegen_s", "compile_s"):
        assert np.isfinite(r[key]) and r[key] > 0, key
    assert r["c_guarded_over_step"] == r["c_guarded_ns_per_call"] / r["c_ns_per_call"]
    assert len(r["c_ns_repeats"]) == 3 and r["c_ns_min"] == min(r["c_ns_repeats"])
    assert r["c_guarded_over_step_min"] == r["c_guarded_ns_min"] / r["c_ns_min"]
    assert r["c_update_ns_min"] <= r["c_update_ns_per_call"]
    assert r["c_guarded_ns_min"] <= r["c_guarded_ns_per_call"]
    assert r["c_ns_per_call"] < r["python_ns_per_call"]
    assert r["build_s"] is None
    # the designed preset's step (65 weights, W held) and its critic step, in the same run:
    # the critic step (the nlms update at 7 points) is much more work than the step
    d = r["designed"]
    assert d["n_weights"] == 65 and d["critic_interval"] == 10
    assert 0 < d["c_step_ns_per_call"] < d["c_critic_step_ns_per_call"]
    assert d["c_ns_per_sample_mean"] == pytest.approx(
        d["c_step_ns_per_call"] + d["c_critic_step_ns_per_call"] / 10, rel=1e-12)
    assert r["c_statements"] == r["c_instructions"] - 22      # 22 output nonzeros
    assert isinstance(ca.__version__, str)


def test_bench_codegen_options_table(loop):
    labels = ["cse, -O2 (previous default)", "rewritten, -O2 (default)"]
    r = bench_c.bench_codegen_options(n_calls=2000, rounds=2, variants=labels, loop=loop)
    assert list(r["rows"]) == labels
    old, new = (r["rows"][k] for k in labels)
    assert new["instructions"] < old["instructions"] == 510
    for row in (old, new):
        assert row["c_statements"] == row["instructions"] - 22
        assert np.isfinite(row["ns_median"]) and 0 < row["ns_min"] <= row["ns_median"]
    assert r["checksums_equal"] is True
    with pytest.raises(WMRInputError, match="variants"):
        bench_c.bench_codegen_options(variants=["nope"], loop=loop)


# ---------------------------------------------------------------------------------------------
# the rewritten controller (fewer operations)
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def unrewritten(loop):
    return c_export.build_functions(loop=loop, rewrite=False)


def test_rewritten_controller_equals_the_simulator_to_rounding(loop, functions, unrewritten):
    step, sim = functions["wmr_controller_step"], unrewritten["wmr_controller_step"]
    assert step.n_instructions() < sim.n_instructions() == 510        # the rewrite happened
    args = c_check._sample(step, "wmr_controller_step", 2000, np.random.default_rng(5))
    got, ref = step.map(2000)(*args), loop.controller.map(2000)(*args)
    rel = max(float((np.abs(np.array(a) - np.array(b)) / np.maximum(1, np.abs(np.array(b))))
                    .max()) for a, b in zip(got, ref))
    # reordered sums: rounding, not bitwise (measured 4.6e-13; the simulator's own graph is
    # 2.7e-13 off a 40-digit evaluation on these ranges, see the next test)
    assert 0 < rel <= 1e-11
    for name in ("wmr_policy", "wmr_observer", "wmr_closed_loop_step"):   # not rewritten
        assert functions[name].n_instructions() == unrewritten[name].n_instructions()


def _mp_eval(f, inputs):
    """Evaluate an SX function's instruction list with 40 significant digits (mpmath)."""
    import mpmath
    mpmath.mp.dps = 40
    unary = {ca.OP_NEG: lambda x: -x, ca.OP_SQ: lambda x: x * x, ca.OP_TWICE: lambda x: 2 * x,
             ca.OP_SIN: mpmath.sin, ca.OP_COS: mpmath.cos, ca.OP_INV: lambda x: 1 / x,
             ca.OP_FABS: abs}
    binary = {ca.OP_ADD: lambda x, y: x + y, ca.OP_SUB: lambda x, y: x - y,
              ca.OP_MUL: lambda x, y: x * y, ca.OP_DIV: lambda x, y: x / y,
              ca.OP_FMIN: min, ca.OP_FMAX: max}
    w, outs = {}, [[None] * f.nnz_out(j) for j in range(f.n_out())]
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            w[o[0]] = mpmath.mpf(float(f.instruction_constant(k)))
        elif op == ca.OP_INPUT:
            w[o[0]] = mpmath.mpf(float(inputs[i[0]][i[1]]))
        elif op == ca.OP_OUTPUT:
            outs[o[0]][o[1]] = w[i[0]]
        elif op in unary:
            w[o[0]] = unary[op](w[i[0]])
        else:
            w[o[0]] = binary[op](w[i[0]], w[i[1]])
    return [np.array([float(v) for v in out]) for out in outs]


def test_rewritten_controller_is_as_accurate_as_the_simulator(functions, unrewritten):
    """Error against a 40-digit evaluation of the simulator's graph, per output."""
    step, sim = functions["wmr_controller_step"], unrewritten["wmr_controller_step"]
    n = 40
    args = c_check._sample(step, "wmr_controller_step", n, np.random.default_rng(9))
    err_new, err_sim = np.zeros(step.n_out()), np.zeros(step.n_out())
    for s in range(n):
        xs = [a[:, s] for a in args]
        exact = _mp_eval(sim, xs)
        for j, (a, b) in enumerate(zip(step(*xs), sim(*xs))):
            scale = np.maximum(1, np.abs(exact[j]))
            err_new[j] = max(err_new[j], (np.abs(np.array(a).ravel() - exact[j]) / scale).max())
            err_sim[j] = max(err_sim[j], (np.abs(np.array(b).ravel() - exact[j]) / scale).max())
    # both are rounding errors of double arithmetic (measured 5e-17 .. 1e-13 for either): the
    # rewrite may be a few ulps worse per output than the simulator's graph, not more
    assert np.all(err_new <= 4 * err_sim + 1e-15), (err_new, err_sim)
    # the 40-digit reference does see the rounding of both graphs
    assert err_sim.max() > 1e-15 and err_new.max() > 1e-15


def test_operation_counts_reach_the_generated_code(regenerated, functions):
    m = json.loads((regenerated / "wmr.json").read_text())
    text = (regenerated / "wmr.c").read_text()
    for name, f in functions.items():
        ops = m["operations"][name]
        assert ops["instructions"] == f.n_instructions()
        # one C statement per instruction except the writes of the output nonzeros
        n_out = sum(f.nnz_out(j) for j in range(f.n_out()))
        assert ops["c_statements"] == codegen.count_c_statements(text, name) == (
            f.n_instructions() - n_out), name


# ---------------------------------------------------------------------------------------------
# the guarded entry point
# ---------------------------------------------------------------------------------------------

GUARD = {c[0]: c[1] for c in c_guard.GUARD_STATUS}


def _inputs(rng):
    """Controller inputs near the reference (the ranges of INPUT_RANGES)."""
    meas = np.r_[rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1, 3),
                 rng.uniform(-10, 10, 2)]
    ref = np.r_[rng.uniform(0.25, 0.35), rng.uniform(-0.05, 0.05), rng.uniform(-1, 1, 4)]
    return {"meas": meas, "ref": ref, "W": rng.uniform(-2, 2, 10), "eta": rng.uniform(-5, 5, 2),
            "t": rng.uniform(0, 30)}


def _special_cases(loop):
    """NaN/Inf in every input, the singular set, the margin, saturation, bad dt."""
    base = {"meas": np.array([-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2]),
            "ref": np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0]), "W": np.array(loop.config.W0),
            "eta": np.array([0.1, -0.1]), "t": 0.0}
    cases = [("ok", base, 1e-3)]
    for name, i in (("meas", 0), ("meas", 7), ("ref", 3), ("W", 5), ("eta", 1), ("t", 0)):
        for bad in (np.nan, np.inf, -np.inf):
            c = {k: np.array(v, dtype=float) for k, v in base.items()}
            c[name] = np.atleast_1d(c[name]).copy()
            c[name][i] = bad
            cases.append((f"nonfinite {name}[{i}]={bad}", c, 1e-3))
    for bad in (np.nan, np.inf):
        cases.append((f"nonfinite dt={bad}", base, bad))
    cases.append(("negative dt", base, -1e-3))
    # theta = 0, robot at the origin, reference point at M: e_p1 = -L exactly, det kappa = 0
    margin = loop.config.controller.kappa_margin
    sing = dict(base, meas=np.zeros(8), ref=np.zeros(6))
    cases.append(("singular", sing, 1e-3))
    for f, name in ((0.5, "inside margin"), (2.0, "outside margin")):
        cases.append((name, dict(sing, ref=np.array([f * margin, 0, 0, 0, 0, 0])), 1e-3))
    cases.append(("saturated", dict(base, ref=np.array([0.3, 0.0, 50.0, 0.0, 0.0, 0.0])), 1e-3))
    # finite inputs whose torque or next state overflows
    cases.append(("overflow W", dict(base, W=np.full(10, 1e300)), 1e-3))
    cases.append(("overflow dt", base, 1e308))
    # finite inputs whose sum overflows: the guard's one-sum check must look at them one by one
    # and not reject them as non-finite (here the next state then overflows)
    cases.append(("input sum overflows", dict(base, t=1e308), 1e308))
    far = dict(base, meas=base["meas"] + [0, 1e308, 0, 0, 0, 0, 0, 0],
               ref=base["ref"] + [0, 1e308, 0, 0, 0, 0])      # the same error state, far away
    cases.append(("input sum overflows, accepted", far, 1e-3))
    return cases


@pytest.fixture(scope="module")
def guard_driver(tmp_path_factory, regenerated, functions):
    return c_guard.build_guard_driver(generated_dir=regenerated,
                                      update=functions["wmr_controller_update"],
                                      out_dir=tmp_path_factory.mktemp("guard"))


def _check_against_reference(results, cases, update, settings):
    for (label, inputs, dt), got in zip(cases, results):
        want = c_guard.guarded_reference(update, inputs=inputs, dt=dt, settings=settings)
        assert got["status"] == want["status"], (label, got["status"], want["name"])
        assert np.all(np.isfinite(got["tau"])), label
        # same generated graph in C and in CasADi's virtual machine: rounding (measured 0)
        np.testing.assert_allclose(got["tau"], want["tau"], rtol=1e-12, atol=1e-12,
                                   err_msg=label)
        for n, v in want["states"].items():
            np.testing.assert_allclose(got["states"][n], v, rtol=1e-12, atol=1e-12,
                                       err_msg=f"{label}: {n}")


def test_guard_round_trip_on_random_inputs(guard_driver, functions, loop):
    update = functions["wmr_controller_update"]
    settings = c_guard.guard_settings(loop.config)
    rng = np.random.default_rng(21)
    cases = [(f"random {i}", _inputs(rng), rng.uniform(0, 0.01)) for i in range(400)]
    run = c_guard.run_guard_cases(guard_driver, [(c, dt) for _, c, dt in cases],
                                  update=update)
    _check_against_reference(run["results"], cases, update, settings)
    statuses = {r["status"] for r in run["results"]}
    # the ranges give both plain and saturated samples, nothing rejected
    assert statuses == {GUARD["WMR_GUARD_OK"], GUARD["WMR_GUARD_SATURATED"]}
    for (_, inputs, dt), r in zip(cases, run["results"]):
        assert np.all(np.abs(r["tau"]) <= settings.tau_bound)
        if r["status"] == GUARD["WMR_GUARD_SATURATED"]:
            assert np.abs(r["tau"]).max() == settings.tau_bound


def test_guard_special_inputs(guard_driver, functions, loop):
    update = functions["wmr_controller_update"]
    settings = c_guard.guard_settings(loop.config)
    cases = _special_cases(loop)
    run = c_guard.run_guard_cases(guard_driver, [(c, dt) for _, c, dt in cases], update=update)
    _check_against_reference(run["results"], cases, update, settings)
    by_label = {label: r for (label, _, _), r in zip(cases, run["results"])}
    want = {"ok": "WMR_GUARD_OK", "singular": "WMR_GUARD_SINGULAR_KAPPA",
            "inside margin": "WMR_GUARD_SINGULAR_KAPPA", "outside margin": "WMR_GUARD_OK",
            "saturated": "WMR_GUARD_SATURATED", "negative dt": "WMR_GUARD_BAD_ARGUMENT",
            "overflow W": "WMR_GUARD_NONFINITE_OUTPUT", "overflow dt": "WMR_GUARD_NONFINITE_OUTPUT",
            "input sum overflows": "WMR_GUARD_NONFINITE_OUTPUT",
            "input sum overflows, accepted": "WMR_GUARD_OK"}
    for label, r in by_label.items():
        name = want.get(label, "WMR_GUARD_NONFINITE_INPUT")
        assert r["status"] == GUARD[name], (label, r["status"])
        inputs = next(c for lab, c, _ in cases if lab == label)
        if GUARD[name] >= GUARD["WMR_GUARD_NONFINITE_INPUT"]:     # rejected: safe, unchanged
            assert np.all(r["tau"] == 0.0), label
            for n in ("W", "eta"):
                np.testing.assert_array_equal(r["states"][n], inputs[n], err_msg=label)
        else:                                                       # accepted: state moved
            assert not np.array_equal(r["states"]["W"], inputs["W"]), label
    assert np.all(np.abs(by_label["saturated"]["tau"]) <= settings.tau_bound)
    assert np.abs(by_label["saturated"]["tau"]).max() == settings.tau_bound
    assert run["null_input"][0] == GUARD["WMR_GUARD_BAD_ARGUMENT"]
    np.testing.assert_array_equal(run["null_input"][1], [0.0, 0.0])
    assert run["null_tau"] == GUARD["WMR_GUARD_BAD_ARGUMENT"]


def test_guard_under_the_sanitizers(tmp_path, regenerated, functions, loop):
    _need_sanitizers()
    update = functions["wmr_controller_update"]
    exe = c_guard.build_guard_driver(generated_dir=regenerated, update=update,
                                     out_dir=tmp_path, sanitize=True)
    rng = np.random.default_rng(4)
    cases = _special_cases(loop) + [(f"random {i}", _inputs(rng), 1e-3) for i in range(20)]
    run = c_guard.run_guard_cases(exe, [(c, dt) for _, c, dt in cases], update=update,
                                  sanitized=True)
    _check_against_reference(run["results"], cases, update, c_guard.guard_settings(loop.config))
    assert run["null_tau"] == GUARD["WMR_GUARD_BAD_ARGUMENT"]


def test_guard_documented(regenerated):
    readme = (regenerated / "README.md").read_text()
    assert "wmr_controller_guarded" in readme
    for name, value, _ in c_guard.GUARD_STATUS:
        assert f"| `{name}` | {value} |" in readme
    header = (regenerated / "wmr_guard.h").read_text()
    assert "#define WMR_TORQUE_BOUND 100.0" in header
    assert "#define WMR_DET_KAPPA_MARGIN 0.00015" in header


# ---------------------------------------------------------------------------------------------
# a second controller configuration
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def learned_cfg():
    from wmr_symbolic.robot.scenarios import BUILTIN
    base = BUILTIN["line_nominal"]
    return dataclasses.replace(base, controller=dataclasses.replace(base.controller, alpha1=1.0))


@pytest.fixture(scope="module")
def with_variant(tmp_path_factory, loop, learned_cfg, build_cache):
    out = tmp_path_factory.mktemp("variant") / "generated"
    m = c_folder.write_codegen(out_dir=out, loop=loop, variants={"learned": learned_cfg},
                               cache=build_cache)
    funcs = c_export.build_functions(loop=loop, variants={"learned": learned_cfg},
                                     cache=build_cache)
    return out, m, funcs


def test_variant_exports_its_own_prefix(with_variant, regenerated):
    out, m, funcs = with_variant
    names = c_export.function_names(["learned"])
    assert list(funcs) == list(names) == list(c_export.FUNCTION_NAMES) + [
        "wmr_learned_controller_step", "wmr_learned_controller_update"]
    assert sorted(m["functions"]) == sorted(names)
    assert m["parameters"]["variants"]["learned"]["prefix"] == "wmr_learned_"
    assert m["parameters"]["variants"]["learned"]["controller"]["alpha1"] == 1.0
    assert set(m["guard"]) == {"wmr_", "wmr_learned_"}
    # the paper functions are the same bytes with or without the variant
    assert m["exported_symbols"] == codegen.expected_symbols(names, prefix="wmr_")
    header = (out / "wmr_guard.h").read_text()
    assert "wmr_learned_controller_guarded(" in header and "WMR_LEARNED_TORQUE_BOUND" in header
    assert "wmr_learned_controller_step" in (out / "README.md").read_text()
    # strict compile of this folder: test_variant_round_trip (library and guard driver, -Werror)


def test_variant_differs_from_paper_only_in_its_settings(with_variant, functions):
    _, _, funcs = with_variant
    paper, learned = funcs["wmr_controller_step"], funcs["wmr_learned_controller_step"]
    args = c_check._sample(paper, "wmr_controller_step", 200, np.random.default_rng(2))
    a, b = paper.map(200)(*args), learned.map(200)(*args)
    np.testing.assert_array_equal(np.array(a[0]), np.array(b[0]))    # tau: same policy
    # W_dot scales with alpha1 (1.0 vs 0.25) in the learning term
    assert np.abs(np.array(a[1]) - np.array(b[1])).max() > 1e-3
    for name in ("wmr_controller_step", "wmr_policy", "wmr_closed_loop_step"):
        np.testing.assert_array_equal(
            np.array(funcs[name].map(5)(*c_check._sample(funcs[name], name, 5,
                                                          np.random.default_rng(1)))[0]),
            np.array(functions[name].map(5)(*c_check._sample(functions[name], name, 5,
                                                              np.random.default_rng(1)))[0]))


def test_variant_round_trip(with_variant, tmp_path, learned_cfg):
    """The learned functions against CasADi; its guard against the reference (sanitized
    builds: test_sanitizers, and test_guard_under_the_sanitizers for the guard template)."""
    out, _, funcs = with_variant
    so = codegen.compile_shared(out / "wmr.c", out_dir=tmp_path,
                                flags=codegen.DEFAULT_FLAGS)       # -std=c99 ... -Werror
    var = {k: f for k, f in funcs.items() if k.startswith("wmr_learned_")}
    rep = c_check.verify_functions(so, var, n_samples=1000, seed=3, rtol=1e-12)
    assert rep["passed"] and set(rep["functions"]) == set(var)
    update = var["wmr_learned_controller_update"]
    exe = c_guard.build_guard_driver(generated_dir=out, update=update, prefix="wmr_learned_",
                                     out_dir=tmp_path)
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    rng = np.random.default_rng(8)
    cases = _special_cases(WMRClosedLoop(learned_cfg, jit=False)) + [
        (f"random {i}", _inputs(rng), 1e-3) for i in range(100)]
    run = c_guard.run_guard_cases(exe, [(c, dt) for _, c, dt in cases], update=update)
    _check_against_reference(run["results"], cases, update,
                             c_guard.guard_settings(learned_cfg))
    assert {r["status"] for r in run["results"]} == set(range(6))   # all but EVAL_FAILED


def test_variant_names_are_fixed(loop, learned_cfg, tmp_path):
    for bad in ({"foo": learned_cfg}, {"paper": learned_cfg}):
        with pytest.raises(WMRInputError, match="variants"):
            c_export.build_functions(loop=loop, variants=bad)
    with pytest.raises(WMRTypeError, match="variants"):
        c_export.build_functions(loop=loop, variants={"learned": 3})
    with pytest.raises(WMRInputError, match="variants"):
        c_folder.write_codegen(out_dir=tmp_path / "x", loop=loop, variants={"x": learned_cfg})
    assert not (tmp_path / "x" / "wmr.c").exists()


# ---------------------------------------------------------------------------------------------
# the single-precision folder generated/float (wmr all: wmr codegen --precision single
# --cortex-m4f --out generated/float)
# ---------------------------------------------------------------------------------------------

FLOAT_FILES = ("README.md", "wmr.c", "wmr.h", "wmr.json", "wmr_guard.c", "wmr_guard.h",
               "example/control_loop.c")


@pytest.fixture(scope="module")
def regenerated_float(tmp_path_factory):
    """``wmr codegen --precision single [--cortex-m4f]`` through the CLI; without the cross
    toolchain (outside CI) the README's Cortex-M4F numbers cannot be compared and the README
    is left out of the comparison."""
    from wmr_symbolic.studies.c_target import missing_tools
    out = tmp_path_factory.mktemp("regen_float") / "float"
    target = [] if missing_tools() else ["--cortex-m4f"]
    assert cli_main(["codegen", "--quiet", "--precision", "single", *target,
                     "--out", str(out)]) == 0
    return out, bool(target)


@pytest.mark.slow
def test_float_folder_files_are_exactly_the_listed_ones(regenerated_float):
    out, _ = regenerated_float
    found = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert found == sorted(FLOAT_FILES)


@pytest.mark.slow
@pytest.mark.parametrize("rel", FLOAT_FILES)
def test_committed_float_folder_is_current(regenerated_float, rel):
    out, target = regenerated_float
    if rel == "README.md" and not target:
        pytest.skip("the README's Cortex-M4F numbers need arm-none-eabi-gcc and qemu-system-arm")
    committed = GENERATED / "float" / rel
    assert committed.is_file(), (f"generated/float/{rel} missing: run `wmr codegen --precision "
                                 f"single --cortex-m4f --out generated/float`")
    assert committed.read_bytes() == (out / rel).read_bytes(), (
        f"generated/float/{rel} is stale: run `wmr codegen --precision single --cortex-m4f "
        f"--out generated/float`")


def test_cortex_m4f_needs_single_precision(tmp_path, capsys):
    assert cli_main(["codegen", "--cortex-m4f", "--out", str(tmp_path / "g")]) == 2
    assert "--precision single" in capsys.readouterr().err and not (tmp_path / "g").exists()


@pytest.mark.parametrize("argv, message", [
    (["--workers", "2"], "--workers: expected --precision single"),
    (["--precision", "single", "--workers", "0"], "--workers: expected an integer >= 1, found 0")])
def test_float_workers_are_checked(tmp_path, capsys, argv, message):
    assert cli_main(["codegen", *argv, "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "g").exists()
