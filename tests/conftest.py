"""Shared test configuration.

Layers (README, "Tests"): ``tests/unit`` the pure cores, in-process, no subprocess and no
benchmark code; ``tests/tools`` the tools layer in-process (CLI, launcher pieces, benchmark
statistics) and repository checks (layers, lint); ``tests/integration`` real processes over
loopback Zenoh, marked ``integration``. Helpers live in ``tests/support`` and are imported as
``tests.support.<module>``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

INTEGRATION_DIR = Path(__file__).resolve().parent / "integration"


def pytest_collection_modifyitems(config, items):
    """Every test under tests/integration carries the ``integration`` marker."""
    for item in items:
        if INTEGRATION_DIR in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.integration)


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator (the same draws on every run)."""
    return np.random.default_rng(20261220)
