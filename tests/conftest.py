"""Shared fixtures. Markers (slow, sim, hardware) are registered in pyproject.toml."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _no_global_numpy_seed_leak():
    """Tests must use their own Generator: the global NumPy state must not change."""
    before = np.random.get_state()[1][:4].copy()
    yield
    after = np.random.get_state()[1][:4]
    assert np.array_equal(before, after), "a test changed NumPy's global random state"
