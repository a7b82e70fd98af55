"""Shared fixtures: seeded generators and small simulated logs."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest


@pytest.fixture
def rng():
    """A fresh seeded generator per test (deterministic, independent)."""
    return np.random.default_rng(20261214)
