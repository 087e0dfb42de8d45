"""Shared test configuration.

Layers (README, "Tests"): ``tests/unit`` the pure cores, in-process, no subprocess and no
benchmark code (the quick loop while editing); ``tests/validation`` the same rules, for the
slower statistical and real-geometry checks (Monte-Carlo spreads against predicted covariances,
global-registration success rates, near-symmetry detection and rendered hypothesis frames, the
shipped models' symmetries), marked ``validation``; ``tests/tools`` the tools layer in-process
(CLI, launcher pieces, benchmark statistics, the object pipeline) and repository checks (layers,
lint); ``tests/integration`` real processes over loopback Zenoh, marked ``integration``.
Helpers live in ``tests/support`` and are imported as ``tests.support.<module>``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

TESTS_DIR = Path(__file__).resolve().parent
TIER_MARKERS = {TESTS_DIR / "integration": "integration", TESTS_DIR / "validation": "validation"}


def pytest_collection_modifyitems(config, items):
    """Every test under tests/integration carries the ``integration`` marker, under
    tests/validation the ``validation`` marker."""
    for item in items:
        parents = Path(str(item.fspath)).resolve().parents
        for d, mark in TIER_MARKERS.items():
            if d in parents:
                item.add_marker(getattr(pytest.mark, mark))


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator (the same draws on every run)."""
    return np.random.default_rng(20261220)


@pytest.fixture(autouse=True)
def _objects_search_path_is_per_test(monkeypatch):
    """Every test starts with the default object search path and leaves it as it found it: the
    CLIs called in-process (``grasps generate --objects-dir``, node entry points) put their
    directories in front of ``$POSEGRASP_OBJECTS_PATH`` in this process's environment, as they do
    for the processes they start; without this a held-out directory leaked into later tests."""
    from messages.objects import OBJECTS_PATH_ENV

    monkeypatch.delenv(OBJECTS_PATH_ENV, raising=False)
