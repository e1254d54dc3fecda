"""Shared pytest fixtures. The functions behind them live in :mod:`helpers` (plain functions).

One import style for the test-side code: pytest puts ``tests/`` on ``sys.path`` (it has no
``__init__.py``), so test modules write ``from helpers import ...`` and ``import oracle`` /
``from oracle import ...``, never ``tests.helpers`` or ``tests.oracle``. Library scenes come from
:mod:`torchsurf.scenes`, which :func:`helpers.zero_set_points` wraps.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import DTYPE, float64_default, random_blob_cluster, zero_set_points


def pytest_configure(config):
    # until setup.cfg's [tool:pytest] registers it (a duplicate registration is harmless)
    config.addinivalue_line("markers", "slow: dominates the run time (deselect with -m 'not slow')")


@pytest.fixture
def float64():
    """Run the test with ``torch.get_default_dtype() == float64`` (restored afterwards)."""
    with float64_default():
        yield torch.float64


@pytest.fixture
def dtype64() -> torch.dtype:
    return DTYPE


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded NumPy generator (fresh per test)."""
    return np.random.default_rng(1234)


@pytest.fixture(params=[2, 3], ids=["2d", "3d"])
def dim(request) -> int:
    return request.param


@pytest.fixture
def blob_cluster(dim):
    """A moving, asymmetric float64 4-blob cluster in ``dim`` dimensions (seed 0)."""
    return random_blob_cluster(dim=dim, num=4, seed=0, moving=True)


@pytest.fixture
def make_blob_cluster():
    """Factory fixture: :func:`helpers.random_blob_cluster`."""
    return random_blob_cluster


@pytest.fixture
def surface_points():
    """Factory fixture: :func:`helpers.zero_set_points` ``(field, t, n, seed, ...)``."""
    return zero_set_points
