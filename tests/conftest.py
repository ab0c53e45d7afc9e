"""Shared pytest fixtures: the real data beside the checkout, seeded random streams."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
#: The team's real files (labels, meshes, calibration, recordings): ``$FRESH_SHARED_DATA``,
#: else ``../shared/data`` beside the checkout. The tests that need them are skipped
#: without them, unless ``FRESH_REQUIRE_SHARED_DATA=1`` (CI) makes that a failure.
SHARED_DATA = Path(os.environ.get("FRESH_SHARED_DATA") or REPO.parent / "shared" / "data")
REQUIRE_SHARED_DATA = bool(os.environ.get("FRESH_REQUIRE_SHARED_DATA"))


def needs_shared(path: Path) -> pytest.MarkDecorator:
    """Skips a test when ``path`` (under :data:`SHARED_DATA`) is missing, with the reason;
    with ``FRESH_REQUIRE_SHARED_DATA`` set the test runs and fails instead."""
    return pytest.mark.skipif(
        not path.exists() and not REQUIRE_SHARED_DATA,
        reason=f"needs the shared data: {path} is missing (set FRESH_SHARED_DATA)",
    )


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """:data:`SHARED_DATA`; skips the test when it is missing (fails in CI)."""
    if not SHARED_DATA.is_dir():
        msg = f"the shared test data is missing: expected it at {SHARED_DATA} (FRESH_SHARED_DATA)"
        if REQUIRE_SHARED_DATA:
            pytest.fail(msg)
        pytest.skip(msg)
    return SHARED_DATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


def random_events(
    rng: np.random.Generator, n: int, width: int, height: int, t_start: int, t_end: int
) -> np.ndarray:
    import fresh.events as fe

    t = np.sort(rng.integers(t_start, t_end, n))
    return fe.make_events(
        t, rng.integers(0, width, n), rng.integers(0, height, n), rng.integers(0, 2, n)
    )
