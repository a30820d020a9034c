"""Shared fixtures: the derivation and the CasADi model are built once per test session.

The numerical kernels are pinned here, before NumPy loads (``wmr_symbolic.core.process``; the
package itself no longer touches the environment): the test processes, the CLI subprocesses and
the Dask workers then compute with the kernels the committed artifacts were made with.  The
staleness tests compare numbers to a stated tolerance (``tests/staleness.py``), so they do not
depend on it; the pins keep the suite's processes consistent with each other.
"""

from wmr_symbolic.core.process import pin_kernels

pin_kernels()

import numpy as np  # noqa: E402  (after the pins)
import pytest  # noqa: E402

from wmr_symbolic.robot.params import WMRParams  # noqa: E402


@pytest.fixture(scope="session")
def derivation():
    from wmr_symbolic.robot.derivation import derive
    return derive()


@pytest.fixture(scope="session")
def model():
    from wmr_symbolic.robot.model import build_model
    return build_model()


@pytest.fixture(scope="session")
def p_table1():
    return WMRParams().vector()


@pytest.fixture(scope="session")
def build_cache():
    """The session's build cache (the folder of ``WMR_BUILD_CACHE`` set below), for the API
    calls of the tests: passed explicitly, as the ``wmr`` command passes its own, so that the
    test processes, the CLI subprocesses and the Dask workers compile each library once."""
    import os

    from wmr_symbolic.core.cache import BUILD_CACHE_ENV, BuildCache
    return BuildCache(os.environ[BUILD_CACHE_ENV])


@pytest.fixture(scope="session")
def float_folder(tmp_path_factory, build_cache):
    """The single-precision folder (``write_codegen_single`` without its README) once per test
    process, for the tests that read or compile a float folder (tests/test_c_float.py,
    tests/test_c_target.py, both in the xdist group ``float_folder``): ``(folder, manifest,
    {name: double casadi.Function})``.  The committed generated/float is regenerated and
    compared by tests/test_wmr_codegen.py, not here."""
    from wmr_symbolic.studies.c_float import write_codegen_single
    out = tmp_path_factory.mktemp("float")
    m = write_codegen_single(out_dir=out, cache=build_cache, readme=False)
    return out, m, m.pop("_functions")


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def pytest_configure(config):
    """One build cache for the session (``WMR_BUILD_CACHE``, see wmr_symbolic.core.cache): the
    test processes, the CLI subprocesses and the Dask workers compile each library and derive
    the model once.  Set in the controlling process, before pytest-xdist starts its workers,
    and removed at the end; a cache the caller already set is used as it is."""
    import os
    import tempfile

    from wmr_symbolic.core.cache import BUILD_CACHE_ENV
    if hasattr(config, "workerinput") or os.environ.get(BUILD_CACHE_ENV):
        return
    config._wmr_build_cache = tempfile.mkdtemp(prefix="wmr-test-build-")
    os.environ[BUILD_CACHE_ENV] = config._wmr_build_cache


def pytest_unconfigure(config):
    import os
    import shutil

    from wmr_symbolic.core.cache import BUILD_CACHE_ENV
    folder = getattr(config, "_wmr_build_cache", None)
    if folder is not None:
        os.environ.pop(BUILD_CACHE_ENV, None)
        shutil.rmtree(folder, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """Run the long tests (marked ``slow``: the staleness tests that regenerate the committed
    reports) first, so that with pytest-xdist they run side by side instead of last."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
