"""The looped form of the Bellman-error extrapolation in C: its work array and its size on a
Cortex-M4F (engines.extrapolation.looped_extrapolation_rate,
studies.c_export.looped_controller_function; its values against the SX form are
tests/test_codegen_looped.py)."""

import casadi as ca
import pytest

from wmr_symbolic.engines import codegen
from wmr_symbolic.engines.extrapolation import looped_extrapolation_rate
from wmr_symbolic.studies import c_export


@pytest.fixture(scope="module")
def learned():
    return c_export.variant_loops({"learned": c_export.default_variants(None)["learned"]})[
        "learned"]


def _generated_work(f, tmp_path, *, precision="double"):
    from wmr_symbolic.studies.c_float import FLOORS
    m = codegen.generate_c({"wmr_f": f}, out_dir=tmp_path, basename="wmr", prefix="wmr_",
                           precision=precision, floors=FLOORS if precision == "single" else None)
    return m["functions"]["wmr_f"]["sz_w"]


def test_sums_over_the_points_keep_no_copy_per_point(learned, tmp_path):
    """The generated C's work array holds the sums, not one contribution (or one copy of W)
    per point: fewer entries than P contributions of the lower triangle of S would take.  The
    map with summed outputs of CasADi's index form (``map(name, "serial", P, reduce_in,
    reduce_out)``) does keep them (its work array is above the bound: the bound can fail)."""
    adp = learned.adp
    P, N = len(adp.extrapolation_points), adp.N
    per_point = P * N * (N + 1) // 2
    F = looped_extrapolation_rate(adp.settings.extrapolation, system=adp.system,
                                  bellman_error_f=adp.bellman_error_f)
    assert 0 < _generated_work(F, tmp_path / "looped") < per_point / 2
    d, W, w = ca.SX.sym("d", 22), ca.SX.sym("W", N), ca.SX.sym("w")
    lower = ca.vertcat(*[d[i % 22] * W[j] for j in range(N) for i in range(j, N)])
    point = ca.Function("point", [d, W, w], [lower, W * w], ["d", "W", "w"], ["S_lower", "b"])
    indexed = point.map("points", "serial", P, [1, 2], [0, 1])
    x = [ca.MX.sym(n, indexed.sparsity_in(i)) for i, n in enumerate(("d", "W", "w"))]
    copies = ca.Function("wmr_f", x, indexed.call(x), ["d", "W", "w"], ["S_lower", "b"])
    assert _generated_work(copies, tmp_path / "indexed") >= per_point


def test_looped_step_on_the_cortex_m4f(learned, tmp_path):
    """The looped learned step in float for the Cortex-M4F: a small stack and a tenth of the
    unrolled step's code, but more than the 4 kB of code of the target (the reason the export
    keeps the unrolled form, c_export._controller_functions).  If the lower bound fails, the
    looped form may meet the target: measure it and export it."""
    from wmr_symbolic.studies import c_target
    missing = c_target.missing_tools()
    if missing:
        pytest.skip(f"missing tools: {missing}")
    step = c_export.looped_controller_function(learned, name="wmr_f")
    assert _generated_work(step, tmp_path / "f", precision="single") < 1024
    (tmp_path / "f" / "wmr_guard.c").write_text("typedef int wmr_guard_empty;\n")
    r = c_target.cross_compile(tmp_path / "f", out_dir=tmp_path / "obj", functions=["wmr_f"])
    size = r["functions"]["wmr_f"]
    assert r["double_references"] == []
    assert size["stack_bytes"] <= 1024
    # the unrolled step is about 57 kB (tests/test_c_target.py)
    assert 4096 < size["text_bytes"] <= 8192
