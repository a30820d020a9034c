"""The single-precision controller cross-compiled for a Cortex-M4F and run on QEMU.

In CI (environment CI=true) a missing cross toolchain or emulator fails (``.ci/run`` installs
them); elsewhere these tests skip, naming the missing tool.
"""

import os

import numpy as np
import pytest

from wmr_symbolic.studies import c_target

MISSING = c_target.missing_tools()
if MISSING and os.environ.get("CI") == "true":
    raise RuntimeError(f"CI: expected {MISSING} (installed by .ci/run), found them missing")
# one worker for the module and tests/test_c_float.py (pytest-xdist --dist loadgroup): the float
# folder of the session (conftest.float_folder) is built once, and the 4-ulp record reads the
# emulator run of the test before it
pytestmark = [pytest.mark.skipif(bool(MISSING), reason=f"missing tools: {MISSING}"),
              pytest.mark.xdist_group("float_folder")]


@pytest.fixture(scope="module")
def objects(float_folder, tmp_path_factory):
    """The float folder's wmr.c compiled once for the Cortex-M4F (the object of cross_compile,
    which build_target_program links) and once for the host (host_object), and the
    cross-compiled report of every exported function and guarded entry point."""
    from concurrent.futures import ThreadPoolExecutor
    folder, m, funcs = float_folder
    out = tmp_path_factory.mktemp("objects")
    names = list(funcs) + [g["function"] for g in m["guard"].values()]
    with ThreadPoolExecutor(max_workers=1) as thread:   # the two compilers side by side
        host = thread.submit(c_target.host_object, folder, out_dir=out)
        report = c_target.cross_compile(folder, out_dir=out, functions=names)
        return {"arm": report["objects"]["wmr.c"], "report": report, "host": host.result()}


def test_soft_double_helpers_are_recognised():
    undefined = ["sinf", "__aeabi_dadd", "__aeabi_f2d", "sqrt", "memcpy", "__aeabi_fadd"]
    assert c_target.double_references(undefined) == ["__aeabi_dadd", "__aeabi_f2d", "sqrt"]


def test_cortex_m4f_build_has_no_double_and_fits(objects):
    r = objects["report"]
    assert r["double_references"] == []
    assert "sinf" in r["undefined"] and "sin" not in r["undefined"]
    for name in ("wmr_controller_step", "wmr_designed_controller_step"):
        step = r["functions"][name]
        assert step["text_bytes"] <= 4096 and step["stack_bytes"] <= 1024, (name, step)


@pytest.mark.xfail(strict=True, reason="finding: the learned step (Bellman-error extrapolation "
                   "at 24 points and a Cholesky solve, unrolled) is about 57 kB of code and 2 kB "
                   "of stack; its looped form is a tenth of that code but still above 4 kB "
                   "(tests/test_extrapolation_looped.py), so it is not exported")
def test_learned_step_fits(objects):
    step = objects["report"]["functions"]["wmr_learned_controller_step"]
    assert step["text_bytes"] <= 4096 and step["stack_bytes"] <= 1024


def test_double_code_for_the_m4f_calls_soft_double(tmp_path):
    """The check is not blind: the double wmr.c compiled for the M4F references __aeabi_d*
    (at -O0: what it references, not its size; -O2 takes five times as long)."""
    from pathlib import Path
    gen = Path(__file__).resolve().parents[1] / "generated"
    r = c_target.cross_compile(gen, out_dir=tmp_path, functions=["wmr_controller_step"],
                                strict=False, optimize="-O0")
    assert any(s.startswith("__aeabi_d") for s in r["double_references"])
    assert "-O0" in r["flags"] and "-O2" not in r["flags"]


def test_strict_build_is_at_the_stated_level(tmp_path):
    from wmr_symbolic.core.errors import WMRInputError
    for kwargs in ({"optimize": "-O0"}, {"strict": False, "optimize": "-Ofast"}):
        with pytest.raises(WMRInputError, match="optimize"):
            c_target.cross_compile(tmp_path, out_dir=tmp_path, functions=[], **kwargs)


def test_qemu_outputs_equal_host_float_build(float_folder, objects, tmp_path):
    folder, m, funcs = float_folder
    from wmr_symbolic.engines import build
    from wmr_symbolic.studies.c_float import _samples
    rng = np.random.default_rng(3)
    cases = {}
    for name in ("wmr_controller_step", "wmr_controller_update"):
        ins = _samples(funcs[name], name, 16, rng, False)
        cases[name] = [[a[k] for a in ins] for k in range(16)]
    src = c_target.target_program_source(cases, layout=m["functions"], repeats=200)
    elf = c_target.build_target_program(folder, source=src, out_dir=tmp_path,
                                        wmr_object=objects["arm"])
    host = c_target.build_host_program(folder, source=src, out_dir=tmp_path,
                                       wmr_object=objects["host"])
    got = c_target.parse_outputs(c_target.run_on_qemu(elf))
    ref = c_target.parse_outputs(build.run_compiler([host], what="host program").stdout)
    assert set(got["values"]) == set(ref["values"]) and len(ref["values"]) == 32
    # The basic float operations are the same IEEE operations on both sides
    # (-ffp-contract=off): outputs that pass through no libm call (W_next of the update) are
    # bit-identical.  sinf/cosf come from newlib on the target and glibc on the host and may
    # differ by an ulp, which cancellation amplifies to more than 4 ulp of small outputs (a
    # finding: measured up to ~5e3 ulp of values near 0); their difference stays below 1e-5
    # relative to max(1, |b|).
    e = m["functions"]["wmr_controller_update"]["outputs"]
    names = [o["name"] for o in e]
    start = sum(o["nnz"] for o in e[:names.index("W_next")])
    for k in range(16):
        a = got["values"][("wmr_controller_update", k)][start:start + 10]
        b = ref["values"][("wmr_controller_update", k)][start:start + 10]
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32))
    counts = c_target.instruction_counts(got["ticks"], repeats=200)
    assert 100 < counts["wmr_controller_step"] < 20000
    _QEMU_RUN.update(got=got, ref=ref)


_QEMU_RUN = {}


@pytest.mark.xfail(strict=True, reason="finding: QEMU (newlib sinf/cosf) and the host float "
                   "build (glibc) differ by more than 4 ulp on outputs near 0; the whole "
                   "difference is the math library (test_qemu_difference_is_the_math_library)")
def test_qemu_outputs_within_4_ulp_of_host():
    if not _QEMU_RUN:
        pytest.skip("needs test_qemu_outputs_equal_host_float_build first")
    got, ref = _QEMU_RUN["got"], _QEMU_RUN["ref"]
    ulps = max(int(np.abs(got["values"][k].view(np.int32).astype(np.int64)
                          - ref["values"][k].view(np.int32).astype(np.int64)).max())
               for k in ref["values"])
    assert ulps <= 4


def test_qemu_difference_is_the_math_library(float_folder, objects, tmp_path):
    """The emulator's outputs differ from the host float build only through sinf/cosf (newlib
    against glibc): (a) the two libraries give other values for some of the headings the
    controller takes sin and cos of; (b) a host build whose sinf/cosf return the target's
    values reproduces the emulator's outputs bit for bit."""
    from wmr_symbolic.engines import build
    from wmr_symbolic.studies.c_float import _samples
    folder, m, funcs = float_folder
    rng = np.random.default_rng(3)
    cases = {}
    for name in ("wmr_controller_step", "wmr_controller_update"):
        ins = _samples(funcs[name], name, 16, rng, False)
        cases[name] = [[a[k] for a in ins] for k in range(16)]
    theta = np.array([s[0][2] for c in cases.values() for s in c], dtype=np.float32)
    # the target's sinf and cosf of every heading, through a program of the same kind
    probe = ("#include <math.h>\n#include <string.h>\n#include \"wmr_target.h\"\n"
             "static const float th[] = {" + ", ".join(f"{float(v)!r}f" for v in theta)
             + "};\nstatic void hex(float v) { unsigned int b, i; char s[10]; memcpy(&b, &v, 4);"
             " for (i = 0; i < 8; ++i) s[i] = \"0123456789abcdef\"[(b >> (28 - 4 * i)) & 15u];"
             " s[8] = ' '; s[9] = 0; wmr_target_write(s); }\n"
             "int main(void) { unsigned int k; for (k = 0; k < " + str(theta.size)
             + "u; ++k) { hex(sinf(th[k])); hex(cosf(th[k])); wmr_target_write(\"\\n\"); }"
             " return 0; }\n")
    assert np.array_equal(np.array([float(f"{float(v)!r}") for v in theta], np.float32), theta)
    elf = c_target.build_target_program(folder, source=probe, out_dir=tmp_path, name="probe",
                                        wmr_object=objects["arm"])
    lines = [ln.split() for ln in c_target.run_on_qemu(elf, icount=False).splitlines()
             if len(ln.split()) == 2]
    target = np.array([[int(h, 16) for h in ln] for ln in lines], np.uint32).view(np.float32)
    host = np.stack([np.sin(theta.astype(np.float64)), np.cos(theta.astype(np.float64))], 1)
    assert target.shape == (theta.size, 2)
    # (a) newlib is not correctly rounded everywhere: it differs from the rounded double sin/cos
    assert np.any(target != host.astype(np.float32))
    table = ("#include <string.h>\n#include <stdlib.h>\nstatic const unsigned int tab[][3] = {"
             + ", ".join(f"{{0x{a:08x}u, 0x{b:08x}u, 0x{c:08x}u}}" for a, (b, c) in
                         zip(theta.view(np.uint32), target.view(np.uint32)))
             + "};\nstatic float look(float x, int k) { unsigned int b, i; float r; "
             "memcpy(&b, &x, 4); for (i = 0; i < sizeof tab / sizeof tab[0]; ++i) "
             "if (tab[i][0] == b) { memcpy(&r, &tab[i][k], 4); return r; } abort(); }\n"
             "float wmr_math_sinf(float x) { return look(x, 1); }\n"
             "float wmr_math_cosf(float x) { return look(x, 2); }\n")
    src = c_target.target_program_source(cases, layout=m["functions"])
    elf = c_target.build_target_program(folder, source=src, out_dir=tmp_path,
                                        wmr_object=objects["arm"])
    got = c_target.parse_outputs(c_target.run_on_qemu(elf, icount=False))["values"]
    plain = c_target.build_host_program(folder, source=src, out_dir=tmp_path, name="plain",
                                        wmr_object=objects["host"])
    ref = c_target.parse_outputs(build.run_compiler([plain], what="host").stdout)["values"]
    subst = c_target.build_host_program(folder, source=src, out_dir=tmp_path, name="subst",
                                        math_source=table)
    same = c_target.parse_outputs(build.run_compiler([subst], what="host").stdout)["values"]
    assert max(c_target.ulp_differences(got, ref).values()) > 4      # the raw difference
    assert max(c_target.ulp_differences(got, same).values()) == 0    # all of it is sinf/cosf


def test_sizes_follow_the_calls(tmp_path):
    """A function's code, stack and tables include what it calls in its object (an MX
    function's code is spread over several static functions, not one body)."""
    folder = tmp_path / "src"
    folder.mkdir()
    (folder / "wmr.c").write_text(
        "static const float table[64] = {1.0f, 2.0f};\n"
        "__attribute__((noinline)) static float leaf(const float* x) {\n"
        "  volatile float buf[32]; int i; float s = 0.0f;\n"
        "  for (i = 0; i < 32; ++i) buf[i] = x[i] * table[i];\n"
        "  for (i = 0; i < 32; ++i) s += buf[i];\n  return s;\n}\n"
        "__attribute__((noinline)) static float middle(const float* x) {\n"
        "  return leaf(x) + leaf(x + 1);\n}\n"
        "float wmr_top(const float* x);\n"
        "float wmr_top(const float* x) { return middle(x) * 2.0f; }\n"
        "float wmr_alone(float x);\nfloat wmr_alone(float x) { return x + 1.0f; }\n")
    (folder / "wmr_guard.c").write_text("typedef int wmr_guard_empty;\n")
    r = c_target.cross_compile(folder, out_dir=tmp_path / "obj",
                               functions=["wmr_top", "wmr_alone"])
    top, alone = r["functions"]["wmr_top"], r["functions"]["wmr_alone"]
    # the leaf's 32-float buffer is on the stack of the chain top -> middle -> leaf
    assert top["stack_bytes"] >= 128 > alone["stack_bytes"]
    assert top["rodata_bytes"] == 256 and alone["rodata_bytes"] == 0
    # three functions of code against one
    assert top["text_bytes"] > 3 * alone["text_bytes"]


def test_objects_are_checked(float_folder, objects, tmp_path):
    """A precompiled wmr.c must exist and be an object; a host build whose math header changes
    wmr.c cannot take the plain object."""
    from wmr_symbolic.core.errors import WMRInputError
    folder = float_folder[0]
    with pytest.raises(WMRInputError, match="wmr_object"):
        c_target.build_target_program(folder, source="int main(void) { return 0; }\n",
                                      out_dir=tmp_path, wmr_object=tmp_path / "missing.o")
    with pytest.raises(WMRInputError, match="math_source"):
        c_target.build_host_program(folder, source="int main(void) { return 0; }\n",
                                    out_dir=tmp_path, wmr_object=objects["host"],
                                    math_source="float wmr_math_sinf(float x);\n")
