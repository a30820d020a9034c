"""Shared fixtures: the derivation and the CasADi model are built once per test session."""

import wmr_symbolic  # noqa: F401, I001  first: pins the numerical kernels before NumPy loads
import numpy as np
import pytest

from wmr_symbolic.robot.params import WMRParams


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


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def pytest_collection_modifyitems(config, items):
    """Run the long tests (marked ``slow``: the staleness tests that regenerate the committed
    reports) first, so that with pytest-xdist they run side by side instead of last."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
