"""NumpyFunction: a casadi.Function evaluated on numpy buffers gives the DM call's numbers."""

import shutil

import casadi as ca
import numpy as np
import pytest

from wmr_symbolic.core.errors import (
    ConfigError,
    NumericalFailure,
    ShapeError,
    WMRTypeError,
)
from wmr_symbolic.engines.evaluate import NumpyFunction


def _function():
    x = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 2, 3)
    s = ca.SX.sym("s")
    return ca.Function("f", [x, A, s], [ca.mtimes(A, x) * ca.sin(s), ca.exp(A.T) + s, ca.sumsqr(x)],
                       ["x", "A", "s"], ["y", "B", "n"])


def test_same_numbers_as_the_dm_call_bit_for_bit():
    f, rng = _function(), np.random.default_rng(3)
    g = NumpyFunction(f)
    for _ in range(20):
        x, A, s = rng.normal(size=3), rng.normal(size=(2, 3)), rng.normal()
        got = g(x, A, s)
        want = [np.array(v) for v in f(x, A, s)]
        assert [a.shape for a in got] == [(2, 1), (3, 2), (1, 1)]
        for a, b in zip(got, want):
            assert np.array_equal(a, b)


def test_a_fold_over_many_steps_matches_and_outputs_are_new_arrays():
    z, t = ca.SX.sym("z", 2), ca.SX.sym("t")
    step = ca.Function("step", [z, t], [z + 0.01 * ca.vertcat(z[1], -ca.sin(z[0]) + ca.cos(t)),
                                        z[0] * t], ["z", "t"], ["z_next", "m"])
    fold = step.mapaccum("fold", 700, [0], [0])
    g = NumpyFunction(fold)
    tgrid = np.arange(700) * 0.01
    Z1, M1 = g([0.3, -0.1], tgrid)
    want = [np.array(v) for v in fold([0.3, -0.1], ca.DM(tgrid).T)]
    assert np.array_equal(Z1, want[0]) and np.array_equal(M1, want[1])
    Z2, _ = g([1.0, 0.0], tgrid)      # another call does not change the first one's arrays
    assert np.array_equal(Z1, want[0]) and not np.array_equal(Z1, Z2)


def test_a_sparse_output_comes_back_dense_with_zeros():
    x = ca.SX.sym("x", 2)
    out = ca.vertcat(x[0] ** 2, ca.SX(1, 1), x[1])   # a structural zero in the middle
    f = ca.Function("f", [x], [out, ca.diag(x)], ["x"], ["v", "D"])
    assert not f.sparsity_out(0).is_dense()
    got = NumpyFunction(f)([2.0, -3.0])
    assert np.array_equal(got[0], np.array([[4.0], [0.0], [-3.0]]))
    assert np.array_equal(got[1], np.array([[2.0, 0.0], [0.0, -3.0]]))


def test_scalars_broadcast_and_vectors_take_either_orientation():
    x = ca.SX.sym("x", 1, 4)
    f = ca.Function("f", [x], [2 * x])
    g = NumpyFunction(f)
    assert np.array_equal(g(1.5)[0], np.full((1, 4), 3.0))
    assert np.array_equal(g(np.arange(4.0))[0], 2 * np.arange(4.0)[None, :])
    assert np.array_equal(g(np.arange(4.0)[None, :])[0], 2 * np.arange(4.0)[None, :])


def test_bad_input_names_the_quantity_and_what_was_expected():
    g = NumpyFunction(_function())
    with pytest.raises(ShapeError, match=r"f input 'A': expected shape \(2, 3\), found \(3, 2\)"):
        g(np.zeros(3), np.zeros((3, 2)), 0.0)
    with pytest.raises(ShapeError, match=r"input 'x': expected shape \(3, 1\), found \(4,\)"):
        g(np.zeros(4), np.zeros((2, 3)), 0.0)
    with pytest.raises(ConfigError, match=r"f: expected 3 inputs \['x', 'A', 's'\], found 2"):
        g(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(WMRTypeError, match="expected a casadi.Function, found ndarray"):
        NumpyFunction(np.zeros(3))
    x = ca.SX.sym("x", ca.Sparsity.diag(2))
    with pytest.raises(ConfigError, match=r"input 'i0': expected a dense 2x2 pattern, found 2 "
                                          r"nonzeros"):
        NumpyFunction(ca.Function("d", [x], [x]))


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_a_function_that_reports_failure_raises(tmp_path):
    """A compiled function that returns nonzero (evaluation failed) stops with a status."""
    from wmr_symbolic.engines.codegen import compile_shared
    x = ca.SX.sym("x")
    f = ca.Function("wmr_fails", [x], [2 * x])
    gen = ca.CodeGenerator("wmr_fails.c", {"with_header": False})
    gen.add(f)
    call = "return casadi_f0(arg, res, iw, w, mem);"
    src = gen.dump()
    assert src.count(call) == 1
    c_file = tmp_path / "wmr_fails.c"
    c_file.write_text(src.replace(call, "casadi_f0(arg, res, iw, w, mem); return 1;"))
    lib = compile_shared(c_file, out_dir=tmp_path, flags=("-std=c99",), hide_internal=False)
    g = NumpyFunction(ca.external("wmr_fails", str(lib)))
    with pytest.raises(NumericalFailure, match="wmr_fails returned 1") as info:
        g(1.0)
    assert info.value.cause == "evaluation_failed"


def test_threads_do_not_share_buffers():
    """Two threads calling one object concurrently each get the results of their own inputs."""
    from concurrent.futures import ThreadPoolExecutor
    z, t = ca.SX.sym("z", 2), ca.SX.sym("t")
    step = ca.Function("step", [z, t], [z + 0.01 * ca.vertcat(z[1], -ca.sin(z[0]) + t)])
    fold = step.mapaccum("fold", 2000, [0], [0])
    g = NumpyFunction(fold)
    tgrid = np.arange(2000) * 0.01
    starts = [np.array([0.1 * k, -0.05 * k]) for k in range(16)]
    want = [np.array(fold(s, ca.DM(tgrid).T)) for s in starts]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda s: g(s, tgrid)[0], starts * 4))
    for k, a in enumerate(got):
        assert np.array_equal(a, want[k % 16])


def test_pickles_and_binds_new_buffers():
    import pickle
    f = _function()
    g = NumpyFunction(f)
    x, A, s = np.arange(3.0), np.ones((2, 3)), 0.5
    first = g(x, A, s)
    h = pickle.loads(pickle.dumps(g))
    for a, b in zip(first, h(x, A, s)):
        assert np.array_equal(a, b)
    assert h(2 * x, A, s)[0][0, 0] != first[0][0, 0]
