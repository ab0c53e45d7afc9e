"""Shared pytest fixtures: the real data beside the checkout, seeded random streams."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the repository (CI lays it there)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"the shared test data is missing: expected it at {SHARED_DATA}")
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
